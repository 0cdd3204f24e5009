//! Reference trajectories: the paper's straight line, the double shift of eq. (53), a circle,
//! and a smooth path through given points, each followed at constant speed along its arc
//! length and extrapolated straight past its end.

use crate::error::{VehicleError, finite, positive};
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
    /// Width in `X` of a cell of the arc-length grid, m.
    pub const CELL: f64 = 0.5;
}

/// Most cells of the arc-length grid a double shift is tabulated on, 1,000,000: as many as the
/// control steps of the longest run the scenario loader accepts (`MAX_RUN_STEPS` of
/// `tracking::scenario`, 28 hours at 0.1 s). At a cell per 0.5 m of `X` that admits
/// `x_end - x_start` up to 500 km, what the longest run covers at the default 5 m/s and 0.1 s
/// step (0.5 m a step), in a table of 24 MB (three `f64` a cell). The grid grows with the
/// range, so a longer one is refused before the table is allocated. A path's grid has eight
/// cells a segment: it grows with the points given, not with a length, and is not capped.
pub const MAX_DOUBLE_SHIFT_CELLS: usize = 1_000_000;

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
        /// Points `(x, y)`, m; at least two, consecutive points distinct. May be left out of
        /// a scenario file whose `reference_file` gives them.
        #[serde(default)]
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
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) for a non-positive speed, radius or wheelbase, an
    /// empty `X` range or one of more than [`MAX_DOUBLE_SHIFT_CELLS`] grid cells (500 km), or a
    /// circle whose points or curvature are beyond the range of `f64`;
    /// [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite); [`VehicleError::InvalidPath`]
    /// for fewer than two points, repeated consecutive points, or points so far apart or so
    /// unevenly spaced that the path's length or its spline's arithmetic overflows (naming the
    /// points).
    pub fn build(&self, wheelbase: f64) -> Result<Reference, VehicleError> {
        let wheelbase = positive("wheelbase", wheelbase)?;
        let (shape, speed) = match self {
            Self::Line {
                start,
                heading,
                speed,
            } => {
                for v in [start[0], start[1], *heading] {
                    finite("line start", v)?;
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
                finite("x_start", *x_start)?;
                finite("x_end", *x_end)?;
                if x_end <= x_start {
                    return Err(VehicleError::Core(CoreError::InvalidParameter {
                        name: "x_end",
                        value: *x_end,
                        reason: "must exceed x_start",
                    }));
                }
                // `x_end - x_start` may even overflow to infinity; either way the grid would
                // hold more cells than a run can use, or than memory holds.
                let cells = ArcTable::cell_count(*x_start, *x_end, double_shift::CELL);
                if cells > MAX_DOUBLE_SHIFT_CELLS as f64 {
                    return Err(VehicleError::Core(CoreError::InvalidParameter {
                        name: "x_end",
                        value: *x_end,
                        reason: DOUBLE_SHIFT_TOO_LONG,
                    }));
                }
                let table = ArcTable::new(Curve::DoubleShift, *x_start, *x_end, double_shift::CELL);
                // A range of at most 500 km above `x_start` exists only for `|x_start|` below
                // about 2e21 (past it the spacing of `f64` exceeds the range), where the grid and
                // eq. (53) are finite (tanh saturates, sech^2 underflows to 0). But from 2^52
                // (about 4.5e15) that spacing reaches 1 m and swallows the 0.5 m cells.
                if table.first_unusable().is_some() {
                    return Err(VehicleError::Core(CoreError::InvalidParameter {
                        name: "x_start",
                        value: *x_start,
                        reason: "is too large in magnitude: the double shift's grid cells of \
                                 0.5 m in X are lost in rounding",
                    }));
                }
                (Shape::Curve(table), *speed)
            }
            Self::Circle {
                start,
                radius,
                direction,
                speed,
            } => {
                for v in start {
                    finite("circle start", *v)?;
                }
                let start = Pose::new(start[0], start[1], start[2]);
                let radius = positive("radius", *radius)?;
                let sign = match direction {
                    TurnDirection::Left => 1.0,
                    TurnDirection::Right => -1.0,
                };
                check_circle_in_range(start, radius, sign)?;
                (
                    Shape::Circle {
                        start,
                        radius,
                        sign,
                    },
                    *speed,
                )
            }
            Self::Path { points, speed } => {
                let spline = Spline::new(points)?;
                let end = spline.knots[spline.knots.len() - 1];
                let cell = end / (8.0 * (points.len() - 1) as f64);
                let table = ArcTable::new(Curve::Spline(spline), 0.0, end, cell);
                // The spline's checks leave one overflow: a length within a factor of the
                // cell count of `f64::MAX` overflows the grid's arithmetic, whose NaN or
                // infinite parameters would reach `f64::clamp` as bounds when sampled.
                if let (Some(index), Curve::Spline(spline)) = (table.first_unusable(), &table.curve)
                {
                    let segment = spline.segment(table.grid[index.saturating_sub(1)]);
                    return Err(VehicleError::InvalidPath {
                        reason: format!(
                            "the arc-length table is not finite and increasing between points \
                             {segment} and {}: the path's length, {end:e} m, is too large to \
                             tabulate",
                            segment + 1
                        ),
                    });
                }
                (Shape::Curve(table), *speed)
            }
        };
        Ok(Reference {
            shape,
            speed: positive("speed", speed)?,
            wheelbase,
        })
    }
}

/// Why a double shift's `x_end` is refused when its grid would exceed
/// [`MAX_DOUBLE_SHIFT_CELLS`] cells of `double_shift::CELL`.
const DOUBLE_SHIFT_TOO_LONG: &str = "must be at most 500000 m past x_start: the double shift is \
     tabulated on a grid of 0.5 m cells in X, at most 1000000 of them";

/// Checks that every point of the circle entered at `start` with `radius` (turning by `sign`)
/// and its curvature are finite: a finite start and radius can still put the far side of the
/// circle, or `1 / radius`, beyond the range of `f64`.
fn check_circle_in_range(start: Pose, radius: f64, sign: f64) -> Result<(), VehicleError> {
    let (sin, cos) = start.yaw.sin_cos();
    // The centre as `Reference::at_arc_length` computes it; every point lies within `radius`
    // of it in each coordinate.
    let centre = [start.x - sign * radius * sin, start.y + sign * radius * cos];
    let reach = centre.map(|c| c.abs() + radius);
    let reason = if !(reach[0].is_finite() && reach[1].is_finite()) {
        "puts points of the circle beyond the range of f64 (|centre| + radius must be finite)"
    } else if !(1.0 / radius).is_finite() {
        "is too small: the curvature 1 / radius is not finite"
    } else {
        return Ok(());
    };
    Err(VehicleError::Core(CoreError::InvalidParameter {
        name: "radius",
        value: radius,
        reason,
    }))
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
                finite("path point", *v)?;
            }
            let chord = (pair[1][0] - pair[0][0]).hypot(pair[1][1] - pair[0][1]);
            if chord < 1e-9 {
                return Err(VehicleError::InvalidPath {
                    reason: format!("points {index} and {} coincide", index + 1),
                });
            }
            // Finite coordinates of opposite signs near `f64::MAX` differ by more than it.
            if !chord.is_finite() {
                return Err(VehicleError::InvalidPath {
                    reason: format!(
                        "the distance between points {index} and {} is not finite",
                        index + 1
                    ),
                });
            }
            let knot = knots[index] + chord;
            if !knot.is_finite() {
                return Err(VehicleError::InvalidPath {
                    reason: format!(
                        "the path's length up to point {} is not finite: {:e} m up to point \
                         {index}, then {chord:e} m",
                        index + 1,
                        knots[index]
                    ),
                });
            }
            // A chord under half the spacing of `f64` at the length so far leaves two equal
            // knots, a segment of no parameter length that the spline divides by. A knot step
            // that survives is close to its chord (at least about 2/3 of it), so the slopes
            // `(y1 - y0) / h` stay within about 1.5 and the moments, the solution of a
            // diagonally dominant system with those slopes on the right, stay finite. What can
            // still overflow is the arc-length table over the whole length, which
            // `ReferenceConfig::build` checks.
            if knot <= knots[index] {
                return Err(VehicleError::InvalidPath {
                    reason: format!(
                        "points {index} and {} are {chord:e} m apart, which is lost in rounding \
                         against the path's length {:e} m up to point {index}",
                        index + 1,
                        knots[index]
                    ),
                });
            }
            knots.push(knot);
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

    /// The segment (index of its first point) that [`Spline::eval`] evaluates at `u`.
    fn segment(&self, u: f64) -> usize {
        let last = self.knots.len() - 2;
        match self.knots.binary_search_by(|k| k.total_cmp(&u)) {
            Ok(i) => i.min(last),
            Err(i) => i.saturating_sub(1).min(last),
        }
    }

    fn eval(&self, u: f64) -> CurvePoint {
        let segment = self.segment(u);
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
    /// The number of grid cells [`ArcTable::new`] makes, before its conversion to `usize` (so
    /// that a caller can refuse a count too large to allocate; infinite for an infinite range).
    fn cell_count(u_start: f64, u_end: f64, cell: f64) -> f64 {
        ((u_end - u_start) / cell).ceil().max(1.0)
    }

    fn new(curve: Curve, u_start: f64, u_end: f64, cell: f64) -> Self {
        let cells = Self::cell_count(u_start, u_end, cell) as usize;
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

    /// The first grid index whose parameter, arc length or heading is not finite, or whose
    /// parameter or arc length does not exceed the previous one's. [`ArcTable::parameter`]
    /// clamps to the grid's parameters, which panics on a NaN bound, and divides by a cell's
    /// arc length, which gives NaN samples for an empty cell.
    fn first_unusable(&self) -> Option<usize> {
        (0..self.grid.len()).find(|&i| {
            let all_finite =
                self.grid[i].is_finite() && self.arc[i].is_finite() && self.heading[i].is_finite();
            let increasing =
                i == 0 || (self.grid[i] > self.grid[i - 1] && self.arc[i] > self.arc[i - 1]);
            !(all_finite && increasing)
        })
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

    /// The reason of the `InvalidPath` error of a path through `points`.
    fn path_error(points: &[[f64; 2]]) -> String {
        let config = ReferenceConfig::Path {
            points: points.to_vec(),
            speed: 1.0,
        };
        match config.build(2.6) {
            Err(VehicleError::InvalidPath { reason }) => reason,
            other => panic!("{points:?}: {other:?}"),
        }
    }

    /// The reference of a path through `points` at 1 m/s, for a wheelbase of 2.6 m.
    fn path(points: &[[f64; 2]]) -> Reference {
        ReferenceConfig::Path {
            points: points.to_vec(),
            speed: 1.0,
        }
        .build(2.6)
        .unwrap()
    }

    /// Whether the pose and curvature at `count + 1` even arc lengths over the whole path are
    /// all finite.
    fn finite_along(reference: &Reference, count: usize) -> bool {
        (0..=count).all(|k| {
            // The fraction first: `length * k` may overflow for a length near `f64::MAX`.
            let (pose, curvature) =
                reference.at_arc_length(reference.length() * (k as f64 / count as f64));
            [pose.x, pose.y, pose.yaw, curvature]
                .iter()
                .all(|v| v.is_finite())
        })
    }

    #[test]
    fn paths_whose_arithmetic_overflows_are_refused_naming_the_points() {
        // A point at 1e308 among ordinary ones (this used to panic in `f64::clamp` on a NaN
        // bound): each chord is finite, but the length after the next one is 2e308.
        let reason = path_error(&[[0.0, 0.0], [1.0, 0.0], [1e308, 0.0], [2.0, 0.0]]);
        assert!(
            reason.contains("length up to point 3 is not finite"),
            "{reason}"
        );
        let reason = path_error(&[[0.0, 0.0], [1e308, 0.0], [0.0, 1.0]]);
        assert!(
            reason.contains("length up to point 2 is not finite"),
            "{reason}"
        );
        // Finite coordinates whose difference is not.
        let reason = path_error(&[[-1e308, 0.0], [1e308, 0.0]]);
        assert!(
            reason.contains("distance between points 0 and 1 is not finite"),
            "{reason}"
        );
        // A 5 m chord after 2e154 m adds nothing: two equal knots, which used to give NaN
        // samples.
        let reason = path_error(&[[0.0, 0.0], [1e154, 0.0], [0.0, 1.0], [5.0, 1.0]]);
        assert!(
            reason.contains("points 2 and 3 are 5e0 m apart, which is lost in rounding"),
            "{reason}"
        );
        // A finite length of 1e308 m on 16 grid cells: the grid's `length * i` overflows.
        let reason = path_error(&[[0.0, 0.0], [5e307, 0.0], [0.0, 1.0]]);
        assert!(
            reason.contains("arc-length table is not finite and increasing between points 0 and 1")
                && reason.contains("1e308 m"),
            "{reason}"
        );
    }

    #[test]
    fn paths_of_huge_but_finite_arithmetic_are_scaled_copies() {
        // Chord-length splines scale with their points: the path through the points times
        // 1e200 is the unit path times 1e200, to rounding.
        let unit = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [3.0, 2.0]];
        let scale = 1e200;
        let huge: Vec<[f64; 2]> = unit.iter().map(|p| [p[0] * scale, p[1] * scale]).collect();
        let (unit, huge) = (path(&unit), path(&huge));
        assert!((huge.length() / scale - unit.length()).abs() < 1e-12 * unit.length());
        for k in 0..=100 {
            let s = unit.length() * k as f64 / 100.0;
            let (small, kappa) = unit.at_arc_length(s);
            let (large, huge_kappa) = huge.at_arc_length(s * scale);
            assert!((large.x / scale - small.x).abs() < 1e-9, "{k}");
            assert!((large.y / scale - small.y).abs() < 1e-9, "{k}");
            assert!((large.yaw - small.yaw).abs() < 1e-9, "{k}");
            assert!(
                (huge_kappa * scale - kappa).abs() < 1e-9 * (1.0 + kappa.abs()),
                "{k}"
            );
        }
        // One point at 1e200 among ordinary ones, as in the 1e308 case that is refused.
        let mixed = path(&[[0.0, 0.0], [1.0, 0.0], [1e200, 0.0], [2.0, 0.0]]);
        assert!(mixed.length() > 1.9e200 && mixed.length().is_finite());
        assert!(finite_along(&mixed, 1000));
    }

    #[test]
    fn a_path_just_inside_the_grid_arithmetic_works() {
        // Two points give 8 grid cells, whose `length * i` reaches 8 x length: 2e307 m fits,
        // 2.5e307 m does not.
        let long = path(&[[0.0, 0.0], [2e307, 0.0]]);
        assert_eq!(long.length(), 2e307);
        assert!(finite_along(&long, 1000));
        let (middle, _) = long.at_arc_length(1e307);
        assert!((middle.x - 1e307).abs() < 1e-12 * 1e307 && middle.y == 0.0);
        let reason = path_error(&[[0.0, 0.0], [2.5e307, 0.0]]);
        assert!(reason.contains("between points 0 and 1"), "{reason}");
    }

    /// The double shift over `[x_start, x_end]` at 5 m/s, for a wheelbase of 2.6 m.
    fn double_shift(x_start: f64, x_end: f64) -> Result<Reference, VehicleError> {
        ReferenceConfig::DoubleShift {
            x_start,
            x_end,
            speed: 5.0,
        }
        .build(2.6)
    }

    #[test]
    fn a_double_shift_longer_than_its_grid_cap_is_refused_before_allocating() {
        // 1e308 used to overflow the capacity, 1e11 to abort on a 1.6 TB allocation, 1e9 to
        // take 18 GB; an infinite range (1e308 - -1e308) is refused the same way.
        for (x_start, x_end) in [
            (0.0, 1e308),
            (0.0, 1e11),
            (0.0, 1e9),
            (-1e308, 1e308),
            (0.0, 500_000.5),
        ] {
            match double_shift(x_start, x_end) {
                Err(VehicleError::Core(
                    error @ CoreError::InvalidParameter { name: "x_end", .. },
                )) => {
                    let message = error.to_string();
                    assert!(
                        message.contains("x_end") && message.contains("500000 m past x_start"),
                        "{message}"
                    );
                }
                other => panic!("{x_start} to {x_end}: {other:?}"),
            }
        }
        // The reason quotes the cap and the cell width.
        assert!(DOUBLE_SHIFT_TOO_LONG.contains(&MAX_DOUBLE_SHIFT_CELLS.to_string()));
        let range = MAX_DOUBLE_SHIFT_CELLS as f64 * double_shift::CELL;
        assert!(DOUBLE_SHIFT_TOO_LONG.contains(&format!("at most {range} m")));
        assert!(DOUBLE_SHIFT_TOO_LONG.contains(&format!("{} m cells", double_shift::CELL)));
    }

    #[test]
    fn a_double_shift_at_its_grid_cap_follows_the_default_one() {
        // 500 km is exactly the cap, 1,000,000 cells of 0.5 m; the grid and the arc length
        // over the first 200 m are those of the default double shift, so are its samples.
        let longest = double_shift(0.0, 500_000.0).unwrap();
        let default = double_shift(0.0, 200.0).unwrap();
        assert!(longest.length() > 500_000.0 && longest.length() < 500_001.0);
        for k in 0..=400 {
            let t = 0.1 * k as f64;
            assert_eq!(longest.sample(t), default.sample(t), "t = {t}");
        }
        let end = longest.sample(longest.length() / 5.0);
        assert!((end.pose.x - longest.length()).abs() < 1.0 && end.pose.yaw.abs() < 1e-12);
    }

    #[test]
    fn a_double_shift_far_out_in_x_keeps_or_refuses_its_grid() {
        // At 1e15 the spacing of `f64` is 0.125 m, fine for the 0.5 m cells. Eq. (53) is
        // fixed in X, so far past its shifts it is the straight line Y = dy1 - dy2.
        let far = double_shift(1e15, 1e15 + 200.0).unwrap();
        assert!((far.length() - 200.0).abs() < 1e-9, "{}", far.length());
        for k in 0..=40 {
            let pose = far.sample(k as f64).pose;
            let along = 5.0 * k as f64;
            assert!((pose.x - (1e15 + along)).abs() <= 0.125, "{k}: {pose:?}");
            let y = double_shift::DY1 - double_shift::DY2;
            assert!(
                (pose.y - y).abs() < 1e-12 && pose.yaw == 0.0,
                "{k}: {pose:?}"
            );
        }
        // At 1e16 it is 2 m: the cells collapse into empty ones, which gave a NaN pose at the
        // end of the table and so at every sample past it.
        match double_shift(1e16, 1e16 + 1000.0) {
            Err(VehicleError::Core(
                error @ CoreError::InvalidParameter {
                    name: "x_start",
                    value,
                    ..
                },
            )) => {
                assert_eq!(value, 1e16);
                let message = error.to_string();
                assert!(
                    message.contains("x_start") && message.contains("lost in rounding"),
                    "{message}"
                );
            }
            other => panic!("{other:?}"),
        }
    }

    /// The circle entered at `start` with `radius`, turning left at 1 m/s.
    fn circle(start: [f64; 3], radius: f64) -> Result<Reference, VehicleError> {
        ReferenceConfig::Circle {
            start,
            radius,
            direction: TurnDirection::Left,
            speed: 1.0,
        }
        .build(2.6)
    }

    #[test]
    fn circles_beyond_the_range_of_f64_are_refused() {
        // From the origin heading +x, a left circle of radius 1e308 has its centre at
        // y = 1e308 and its far side at 2e308; from x = 1e308 heading -y, its centre is at
        // x = 2e308.
        for (start, radius, words) in [
            ([0.0, 0.0, 0.0], 1e308, "beyond the range of f64"),
            (
                [1e308, 0.0, -std::f64::consts::FRAC_PI_2],
                1e308,
                "beyond the range of f64",
            ),
            (
                [0.0, 0.0, 0.0],
                5e-324,
                "curvature 1 / radius is not finite",
            ),
        ] {
            match circle(start, radius) {
                Err(VehicleError::Core(
                    error @ CoreError::InvalidParameter { name: "radius", .. },
                )) => {
                    let message = error.to_string();
                    assert!(
                        message.contains("radius") && message.contains(words),
                        "{message}"
                    );
                }
                other => panic!("{start:?}, {radius}: {other:?}"),
            }
        }
        // 1e300 is far inside: every sample is finite and on the circle.
        let huge = circle([0.0, 0.0, 0.0], 1e300).unwrap();
        for k in 0..100 {
            let pose = huge.sample(k as f64 * 1e299).pose;
            let distance = pose.x.hypot(pose.y - 1e300);
            assert!((distance / 1e300 - 1.0).abs() < 1e-12, "{k}: {pose:?}");
        }
    }
}
