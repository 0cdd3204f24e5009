//! Reference trajectories: the paper's straight line, the double shift of eq. (53), a circle,
//! and a smooth path through given points, each followed at constant speed along its arc
//! length and extrapolated straight past its end.

use crate::error::{VehicleError, positive};
use serde::{Deserialize, Serialize};
use tracking_core::CoreError;
use tracking_core::{Command, Pose, ReferenceSample, unwrap_angle};

/// Constants of the double shift, eq. (53) (Falcone et al. 2007).
mod double_shift {
    pub const DX1: f64 = 25.0;
    pub const DX2: f64 = 21.95;
    pub const DY1: f64 = 4.05;
    pub const DY2: f64 = 5.7;
    pub const X1: f64 = 27.19;
    pub const X2: f64 = 56.46;
}

/// Which way a circle turns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TurnDirection {
    /// Counter-clockwise (positive curvature).
    #[default]
    Left,
    /// Clockwise (negative curvature).
    Right,
}

fn default_speed() -> f64 {
    5.0
}

fn default_line_start() -> [f64; 2] {
    [0.0, 5.0]
}

fn default_shift_end() -> f64 {
    200.0
}

/// A reference trajectory's configuration (serde tag `kind`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ReferenceConfig {
    /// A straight line from `start` along `heading`; the paper's `y = 5` is the default
    /// (start `(0, 5)`, heading 0, i.e. +x at lateral offset 5 from a robot at the origin).
    Line {
        /// Start point, m.
        #[serde(default = "default_line_start")]
        start: [f64; 2],
        /// Heading, rad.
        #[serde(default)]
        heading: f64,
        /// Speed along the path, m/s.
        #[serde(default = "default_speed")]
        speed: f64,
    },
    /// The double shift of eq. (53) for `X` from `x_start` to `x_end` (m).
    DoubleShift {
        /// First `X`, m (default 0).
        #[serde(default)]
        x_start: f64,
        /// Last `X`, m (default 200); beyond it the reference goes straight.
        #[serde(default = "default_shift_end")]
        x_end: f64,
        /// Speed along the path, m/s.
        #[serde(default = "default_speed")]
        speed: f64,
    },
    /// A circle of radius `radius` entered at `start = (x, y, heading)`.
    Circle {
        /// Start pose `(x, y, heading)`, m and rad.
        #[serde(default)]
        start: [f64; 3],
        /// Radius, m.
        radius: f64,
        /// Turning direction.
        #[serde(default)]
        direction: TurnDirection,
        /// Speed along the path, m/s.
        #[serde(default = "default_speed")]
        speed: f64,
    },
    /// A natural cubic spline through `points` (chord-length parametrised).
    Path {
        /// Points `(x, y)`, m; at least two, consecutive points distinct.
        points: Vec<[f64; 2]>,
        /// Speed along the path, m/s.
        #[serde(default = "default_speed")]
        speed: f64,
    },
}

impl Default for ReferenceConfig {
    /// The paper's line `y = 5` at 5 m/s.
    fn default() -> Self {
        Self::Line {
            start: default_line_start(),
            heading: 0.0,
            speed: default_speed(),
        }
    }
}

impl ReferenceConfig {
    /// Builds the reference for a vehicle of wheelbase `wheelbase` (used for
    /// `delta_r = atan(L kappa)`).
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) for a non-positive speed, radius or wheelbase, or an
    /// empty `X` range; [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite); [`VehicleError::InvalidPath`] for fewer than
    /// two points or repeated consecutive points.
    pub fn build(&self, wheelbase: f64) -> Result<Reference, VehicleError> {
        let wheelbase = positive("wheelbase", wheelbase)?;
        let (shape, speed) = match self {
            Self::Line {
                start,
                heading,
                speed,
            } => {
                for v in [start[0], start[1], *heading] {
                    crate::error::finite("line start", v)?;
                }
                (
                    Shape::Line {
                        start: Pose::new(start[0], start[1], *heading),
                    },
                    *speed,
                )
            }
            Self::DoubleShift {
                x_start,
                x_end,
                speed,
            } => {
                crate::error::finite("x_start", *x_start)?;
                crate::error::finite("x_end", *x_end)?;
                if x_end <= x_start {
                    return Err(VehicleError::Core(CoreError::InvalidParameter {
                        name: "x_end",
                        value: *x_end,
                        reason: "must exceed x_start",
                    }));
                }
                let curve = Curve::DoubleShift;
                (
                    Shape::Curve(ArcTable::new(curve, *x_start, *x_end, 0.5)),
                    *speed,
                )
            }
            Self::Circle {
                start,
                radius,
                direction,
                speed,
            } => {
                for v in start {
                    crate::error::finite("circle start", *v)?;
                }
                (
                    Shape::Circle {
                        start: Pose::new(start[0], start[1], start[2]),
                        radius: positive("radius", *radius)?,
                        sign: match direction {
                            TurnDirection::Left => 1.0,
                            TurnDirection::Right => -1.0,
                        },
                    },
                    *speed,
                )
            }
            Self::Path { points, speed } => {
                let spline = Spline::new(points)?;
                let end = spline.knots[spline.knots.len() - 1];
                let cell = end / (8.0 * (points.len() - 1) as f64);
                (
                    Shape::Curve(ArcTable::new(Curve::Spline(spline), 0.0, end, cell)),
                    *speed,
                )
            }
        };
        Ok(Reference {
            shape,
            speed: positive("speed", speed)?,
            wheelbase,
        })
    }
}

/// Point, first and second derivative of a parametric curve.
#[derive(Debug, Clone, Copy)]
struct CurvePoint {
    p: [f64; 2],
    d1: [f64; 2],
    d2: [f64; 2],
}

/// A natural cubic spline `x(u)`, `y(u)` through points at chord-length parameters.
#[derive(Debug, Clone, PartialEq)]
struct Spline {
    knots: Vec<f64>,
    points: Vec<[f64; 2]>,
    /// Second derivatives at the knots, per coordinate.
    moments: Vec<[f64; 2]>,
}

impl Spline {
    fn new(points: &[[f64; 2]]) -> Result<Self, VehicleError> {
        if points.len() < 2 {
            return Err(VehicleError::InvalidPath {
                reason: format!("{} point(s) given, at least 2 needed", points.len()),
            });
        }
        let mut knots = vec![0.0];
        for (index, pair) in points.windows(2).enumerate() {
            for v in pair[1].iter().chain(pair[0].iter()) {
                crate::error::finite("path point", *v)?;
            }
            let chord = (pair[1][0] - pair[0][0]).hypot(pair[1][1] - pair[0][1]);
            if chord < 1e-9 {
                return Err(VehicleError::InvalidPath {
                    reason: format!("points {index} and {} coincide", index + 1),
                });
            }
            knots.push(knots[index] + chord);
        }
        // Natural spline: tridiagonal system for the interior moments (Thomas algorithm).
        let n = points.len();
        let mut moments = vec![[0.0; 2]; n];
        if n > 2 {
            for coordinate in 0..2 {
                let m = n - 2;
                let mut diag = vec![0.0; m];
                let mut upper = vec![0.0; m];
                let mut rhs = vec![0.0; m];
                for i in 1..n - 1 {
                    let h0 = knots[i] - knots[i - 1];
                    let h1 = knots[i + 1] - knots[i];
                    diag[i - 1] = 2.0 * (h0 + h1);
                    upper[i - 1] = h1;
                    rhs[i - 1] = 6.0
                        * ((points[i + 1][coordinate] - points[i][coordinate]) / h1
                            - (points[i][coordinate] - points[i - 1][coordinate]) / h0);
                }
                for i in 1..m {
                    let lower = knots[i + 1] - knots[i];
                    let factor = lower / diag[i - 1];
                    diag[i] -= factor * upper[i - 1];
                    rhs[i] -= factor * rhs[i - 1];
                }
                let mut solution = vec![0.0; m];
                for i in (0..m).rev() {
                    let next = if i + 1 < m { solution[i + 1] } else { 0.0 };
                    solution[i] = (rhs[i] - upper[i] * next) / diag[i];
                }
                for i in 0..m {
                    moments[i + 1][coordinate] = solution[i];
                }
            }
        }
        Ok(Self {
            knots,
            points: points.to_vec(),
            moments,
        })
    }

    fn eval(&self, u: f64) -> CurvePoint {
        let last = self.knots.len() - 2;
        let segment = match self.knots.binary_search_by(|k| k.total_cmp(&u)) {
            Ok(i) => i.min(last),
            Err(i) => i.saturating_sub(1).min(last),
        };
        let (u0, u1) = (self.knots[segment], self.knots[segment + 1]);
        let h = u1 - u0;
        let (a, b) = ((u1 - u) / h, (u - u0) / h);
        let mut point = CurvePoint {
            p: [0.0; 2],
            d1: [0.0; 2],
            d2: [0.0; 2],
        };
        for c in 0..2 {
            let (y0, y1) = (self.points[segment][c], self.points[segment + 1][c]);
            let (m0, m1) = (self.moments[segment][c], self.moments[segment + 1][c]);
            point.p[c] =
                a * y0 + b * y1 + ((a * a * a - a) * m0 + (b * b * b - b) * m1) * h * h / 6.0;
            point.d1[c] = (y1 - y0) / h - (3.0 * a * a - 1.0) / 6.0 * h * m0
                + (3.0 * b * b - 1.0) / 6.0 * h * m1;
            point.d2[c] = a * m0 + b * m1;
        }
        point
    }
}

/// A curve with a parameter `u`.
#[derive(Debug, Clone, PartialEq)]
enum Curve {
    /// Eq. (53), parameter `X`.
    DoubleShift,
    /// Cubic spline, parameter chord length.
    Spline(Spline),
}

/// `Y(X)`, `Y'(X)`, `Y''(X)` of the double shift, eq. (53a).
pub fn double_shift_y(x: f64) -> (f64, f64, f64) {
    use double_shift::*;
    let z1 = 2.4 * (x - X1) / DX1 - 1.2;
    let z2 = 2.4 * (x - X2) / DX2 - 1.2;
    let (t1, t2) = (z1.tanh(), z2.tanh());
    let (s1, s2) = (1.0 / z1.cosh().powi(2), 1.0 / z2.cosh().powi(2));
    let y = DY1 / 2.0 * (1.0 + t1) - DY2 / 2.0 * (1.0 + t2);
    // dY/dX = dy1 sech^2(z1) (1.2 / dx1) - dy2 sech^2(z2) (1.2 / dx2), whose arctangent is
    // eq. (53b).
    let dy = DY1 * s1 * (1.2 / DX1) - DY2 * s2 * (1.2 / DX2);
    let ddy = DY1 * (1.2 / DX1) * (-2.0 * s1 * t1) * (2.4 / DX1)
        - DY2 * (1.2 / DX2) * (-2.0 * s2 * t2) * (2.4 / DX2);
    (y, dy, ddy)
}

impl Curve {
    fn eval(&self, u: f64) -> CurvePoint {
        match self {
            Self::DoubleShift => {
                let (y, dy, ddy) = double_shift_y(u);
                CurvePoint {
                    p: [u, y],
                    d1: [1.0, dy],
                    d2: [0.0, ddy],
                }
            }
            Self::Spline(spline) => spline.eval(u),
        }
    }

    fn speed(&self, u: f64) -> f64 {
        let d = self.eval(u).d1;
        d[0].hypot(d[1])
    }
}

/// Five-point Gauss-Legendre nodes and weights on [-1, 1].
const GAUSS_NODES: [f64; 5] = [
    0.0,
    -0.538_469_310_105_683_1,
    0.538_469_310_105_683_1,
    -0.906_179_845_938_664,
    0.906_179_845_938_664,
];
const GAUSS_WEIGHTS: [f64; 5] = [
    0.568_888_888_888_888_9,
    0.478_628_670_499_366_47,
    0.478_628_670_499_366_47,
    0.236_926_885_056_189_08,
    0.236_926_885_056_189_08,
];

/// A curve with a table of arc length on a grid of its parameter, for `s -> u` inversion.
#[derive(Debug, Clone, PartialEq)]
struct ArcTable {
    curve: Curve,
    grid: Vec<f64>,
    arc: Vec<f64>,
    /// Unwrapped heading at each grid point, so headings stay continuous.
    heading: Vec<f64>,
}

impl ArcTable {
    fn new(curve: Curve, u_start: f64, u_end: f64, cell: f64) -> Self {
        let cells = ((u_end - u_start) / cell).ceil().max(1.0) as usize;
        let grid: Vec<f64> = (0..=cells)
            .map(|i| u_start + (u_end - u_start) * i as f64 / cells as f64)
            .collect();
        let mut arc = vec![0.0];
        let mut heading = Vec::with_capacity(grid.len());
        let mut previous: Option<f64> = None;
        for (i, &u) in grid.iter().enumerate() {
            if i > 0 {
                let segment = gauss_length(&curve, grid[i - 1], u);
                arc.push(arc[i - 1] + segment);
            }
            let d = curve.eval(u).d1;
            let raw = d[1].atan2(d[0]);
            let yaw = previous.map_or(raw, |p| unwrap_angle(p, raw));
            heading.push(yaw);
            previous = Some(yaw);
        }
        Self {
            curve,
            grid,
            arc,
            heading,
        }
    }

    fn length(&self) -> f64 {
        self.arc[self.arc.len() - 1]
    }

    /// Parameter `u` at arc length `s` in `[0, length]`, with its cell index.
    fn parameter(&self, s: f64) -> (f64, usize) {
        let cell = match self.arc.binary_search_by(|a| a.total_cmp(&s)) {
            Ok(i) => i.min(self.grid.len() - 2),
            Err(i) => i.saturating_sub(1).min(self.grid.len() - 2),
        };
        let (u0, u1) = (self.grid[cell], self.grid[cell + 1]);
        let (s0, s1) = (self.arc[cell], self.arc[cell + 1]);
        let mut u = u0 + (u1 - u0) * ((s - s0) / (s1 - s0)).clamp(0.0, 1.0);
        // Newton on S(u) - s = 0, with S'(u) = |c'(u)|.
        for _ in 0..20 {
            let residual = s0 + gauss_length(&self.curve, u0, u) - s;
            let step = residual / self.curve.speed(u);
            u = (u - step).clamp(u0, u1);
            if step.abs() < 1e-14 * (1.0 + u.abs()) {
                break;
            }
        }
        (u, cell)
    }

    /// Pose and curvature at arc length `s` in `[0, length]`.
    fn at(&self, s: f64) -> (Pose, f64) {
        let (u, cell) = self.parameter(s);
        let point = self.curve.eval(u);
        let raw = point.d1[1].atan2(point.d1[0]);
        let yaw = unwrap_angle(self.heading[cell], raw);
        let norm = point.d1[0].hypot(point.d1[1]);
        let curvature =
            (point.d1[0] * point.d2[1] - point.d1[1] * point.d2[0]) / (norm * norm * norm);
        (Pose::new(point.p[0], point.p[1], yaw), curvature)
    }
}

fn gauss_length(curve: &Curve, a: f64, b: f64) -> f64 {
    let (mid, half) = (0.5 * (a + b), 0.5 * (b - a));
    GAUSS_NODES
        .iter()
        .zip(GAUSS_WEIGHTS)
        .map(|(node, weight)| weight * curve.speed(mid + half * node))
        .sum::<f64>()
        * half
}

#[derive(Debug, Clone, PartialEq)]
enum Shape {
    Line { start: Pose },
    Circle { start: Pose, radius: f64, sign: f64 },
    Curve(ArcTable),
}

/// A reference trajectory moving at constant speed along its path's arc length: the pose at
/// time `t` is the point at arc length `s = speed t`; past the end of a finite path it keeps
/// going straight along the last heading (curvature 0). Yaw is continuous everywhere.
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    shape: Shape,
    speed: f64,
    wheelbase: f64,
}

impl Reference {
    /// Speed along the path, m/s.
    pub fn speed(&self) -> f64 {
        self.speed
    }

    /// Length of the path, m (infinite for the line and the circle).
    pub fn length(&self) -> f64 {
        match &self.shape {
            Shape::Line { .. } | Shape::Circle { .. } => f64::INFINITY,
            Shape::Curve(table) => table.length(),
        }
    }

    /// Pose and curvature at arc length `s` (m).
    pub fn at_arc_length(&self, s: f64) -> (Pose, f64) {
        match &self.shape {
            Shape::Line { start } => (straight(*start, s), 0.0),
            Shape::Circle {
                start,
                radius,
                sign,
            } => {
                let (sin0, cos0) = start.yaw.sin_cos();
                let center = (
                    start.x - sign * radius * sin0,
                    start.y + sign * radius * cos0,
                );
                let yaw = start.yaw + sign * s / radius;
                let (sin, cos) = yaw.sin_cos();
                (
                    Pose::new(
                        center.0 + sign * radius * sin,
                        center.1 - sign * radius * cos,
                        yaw,
                    ),
                    sign / radius,
                )
            }
            Shape::Curve(table) => {
                let length = table.length();
                if s > length {
                    let (end, _) = table.at(length);
                    (straight(end, s - length), 0.0)
                } else if s < 0.0 {
                    let (begin, _) = table.at(0.0);
                    (straight(begin, s), 0.0)
                } else {
                    table.at(s)
                }
            }
        }
    }

    /// The reference sample at time `t` (s): pose, command `(v_r, atan(L kappa))`, curvature.
    pub fn sample(&self, t: f64) -> ReferenceSample {
        let (pose, curvature) = self.at_arc_length(self.speed * t);
        ReferenceSample {
            t,
            pose,
            command: Command::new(self.speed, (self.wheelbase * curvature).atan()),
            curvature,
        }
    }

    /// `count` samples at `t0, t0 + dt, ...`.
    pub fn samples(&self, t0: f64, dt: f64, count: usize) -> Vec<ReferenceSample> {
        (0..count)
            .map(|k| self.sample(t0 + k as f64 * dt))
            .collect()
    }
}

fn straight(start: Pose, s: f64) -> Pose {
    let (sin, cos) = start.yaw.sin_cos();
    Pose::new(start.x + s * cos, start.y + s * sin, start.yaw)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn circle_is_at_constant_distance_from_its_centre() {
        let reference = ReferenceConfig::Circle {
            start: [1.0, 2.0, 0.5],
            radius: 10.0,
            direction: TurnDirection::Right,
            speed: 2.0,
        }
        .build(2.6)
        .unwrap();
        let centre = (1.0 + 10.0 * 0.5f64.sin(), 2.0 - 10.0 * 0.5f64.cos());
        let start = reference.sample(0.0);
        assert!((start.pose.x - 1.0).abs() < 1e-12 && (start.pose.y - 2.0).abs() < 1e-12);
        for k in 0..50 {
            let sample = reference.sample(k as f64 * 0.7);
            let r = (sample.pose.x - centre.0).hypot(sample.pose.y - centre.1);
            assert!((r - 10.0).abs() < 1e-9);
            assert!((sample.pose.yaw - (0.5 - 2.0 * k as f64 * 0.7 / 10.0)).abs() < 1e-12);
            assert!((sample.command.delta - (-2.6f64 / 10.0).atan()).abs() < 1e-15);
        }
    }

    #[test]
    fn spline_through_collinear_points_is_the_line() {
        let reference = ReferenceConfig::Path {
            points: vec![[0.0, 0.0], [1.0, 1.0], [3.0, 3.0]],
            speed: 1.0,
        }
        .build(2.6)
        .unwrap();
        assert!((reference.length() - 3.0 * 2f64.sqrt()).abs() < 1e-12);
        let sample = reference.sample(2.0);
        assert!((sample.pose.x - 2f64.sqrt()).abs() < 1e-9);
        assert!((sample.pose.yaw - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
        assert!(sample.curvature.abs() < 1e-12);
    }

    #[test]
    fn bad_paths_are_typed() {
        let repeated = ReferenceConfig::Path {
            points: vec![[0.0, 0.0], [0.0, 0.0]],
            speed: 1.0,
        };
        assert!(matches!(
            repeated.build(1.0),
            Err(VehicleError::InvalidPath { .. })
        ));
        let single = ReferenceConfig::Path {
            points: vec![[0.0, 0.0]],
            speed: 1.0,
        };
        assert!(matches!(
            single.build(1.0),
            Err(VehicleError::InvalidPath { .. })
        ));
    }
}
