//! How a lifted state given in the frame of one pose is expressed in the frame of another:
//! [`FrameMap`], the affine map `z' = J(m) z + o(m)` for a rigid motion `m` of the frame, as a
//! lifting whose observables are poses, angles, rotating vectors and frame-free values
//! defines it.

use crate::error::CoreError;
use crate::pose::{Pose, PoseFrame};
use faer::MatMut;

/// How one group of lifted coordinates moves when the frame moves. Indices are into `z`;
/// `scale` is the divisor the lifting applies (`z_i = raw_i / scale_i`), so that the map is
/// exact in the scaled coordinates the model works in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FrameEntry {
    /// The position `(x, y)` of a pose in the frame: translated and rotated.
    Position {
        /// Index of `x`.
        x: usize,
        /// Index of `y`.
        y: usize,
        /// Scale of `x`.
        x_scale: f64,
        /// Scale of `y`.
        y_scale: f64,
    },
    /// A vector `(x, y)` in the frame (a difference of positions, `(cos, sin)` of the yaw, a
    /// speed along the heading): rotated only.
    Vector {
        /// Index of the first component.
        x: usize,
        /// Index of the second component.
        y: usize,
        /// Scale of the first component.
        x_scale: f64,
        /// Scale of the second component.
        y_scale: f64,
    },
    /// The unit vector `(cos, sin)` of an angle in the frame (the `sin_cos` of the yaw):
    /// rotated like a vector; its length is 1 by construction, which an estimator may
    /// restore ([`FrameMap::normalise_headings`]).
    Heading {
        /// Index of the cosine.
        cos: usize,
        /// Index of the sine.
        sin: usize,
        /// Scale of the cosine.
        cos_scale: f64,
        /// Scale of the sine.
        sin_scale: f64,
    },
    /// An angle in the frame (a yaw): shifted by the rotation.
    Angle {
        /// Index of the angle.
        index: usize,
        /// Its scale.
        scale: f64,
    },
}

impl FrameEntry {
    /// The coordinates an entry names with their scales: two for a position, a vector or a
    /// heading (`(x, y)`, `(cos, sin)`), one for an angle.
    fn coordinates(&self) -> ([(usize, f64); 2], usize) {
        match *self {
            FrameEntry::Position {
                x,
                y,
                x_scale,
                y_scale,
            }
            | FrameEntry::Vector {
                x,
                y,
                x_scale,
                y_scale,
            }
            | FrameEntry::Heading {
                cos: x,
                sin: y,
                cos_scale: x_scale,
                sin_scale: y_scale,
            } => ([(x, x_scale), (y, y_scale)], 2),
            FrameEntry::Angle { index, scale } => ([(index, scale), (index, scale)], 1),
        }
    }
}

/// The map of a lifted state between frames: every coordinate not named by an entry is
/// frame-free (inputs, their delays and filters, the constant, outputs beyond the pose).
#[derive(Debug, Clone, PartialEq)]
pub struct FrameMap {
    dim: usize,
    entries: Vec<FrameEntry>,
    input_only: Vec<usize>,
}

impl FrameMap {
    /// The map of a state of length `dim` whose first three coordinates are the pose
    /// `(x, y, yaw)` unscaled, with the unscaled `(cos, sin)` of the yaw at `heading` when
    /// given; every other coordinate frame-free (a hand-written [`crate::MatrixModel`] on
    /// `z = (x, y, yaw, ...)`).
    ///
    /// # Errors
    /// As [`FrameMap::new`]: `dim < 3`, or a heading index outside `dim` or among the pose's.
    pub fn unscaled_pose(dim: usize, heading: Option<(usize, usize)>) -> Result<Self, CoreError> {
        let mut entries = vec![
            FrameEntry::Position {
                x: 0,
                y: 1,
                x_scale: 1.0,
                y_scale: 1.0,
            },
            FrameEntry::Angle {
                index: 2,
                scale: 1.0,
            },
        ];
        if let Some((cos, sin)) = heading {
            entries.push(FrameEntry::Heading {
                cos,
                sin,
                cos_scale: 1.0,
                sin_scale: 1.0,
            });
        }
        Self::new(dim, entries)
    }

    /// A map of a lifted state of length `dim` with `entries`.
    ///
    /// # Errors
    /// [`CoreError::Dimension`] for an index outside `dim` or an index named twice;
    /// [`CoreError::InvalidParameter`] for a scale that is not finite and positive.
    pub fn new(dim: usize, entries: Vec<FrameEntry>) -> Result<Self, CoreError> {
        let mut seen = vec![false; dim];
        for entry in &entries {
            let (coordinates, count) = entry.coordinates();
            for &(index, scale) in &coordinates[..count] {
                if index >= dim || seen[index] {
                    return Err(CoreError::Dimension {
                        what: "frame map index (inside the lifted state, named once)",
                        expected: dim,
                        got: index,
                    });
                }
                seen[index] = true;
                if !(scale.is_finite() && scale > 0.0) {
                    return Err(CoreError::InvalidParameter {
                        name: "frame map scale",
                        value: scale,
                        reason: "must be finite and positive",
                    });
                }
            }
        }
        Ok(Self {
            dim,
            entries,
            input_only: Vec::new(),
        })
    }

    /// The same map, stating which coordinates are functions of the past inputs alone (the
    /// constant, input delays, filtered inputs): known exactly from the commands sent, so that
    /// an estimator need not estimate them.
    ///
    /// # Errors
    /// [`CoreError::Dimension`] for an index outside the lifted state or one that an entry
    /// moves with the frame.
    pub fn with_input_only(mut self, input_only: Vec<usize>) -> Result<Self, CoreError> {
        let moved = |index: usize| {
            self.entries.iter().any(|entry| {
                let (coordinates, count) = entry.coordinates();
                coordinates[..count].iter().any(|&(i, _)| i == index)
            })
        };
        if let Some(&bad) = input_only.iter().find(|&&i| i >= self.dim || moved(i)) {
            return Err(CoreError::Dimension {
                what: "input-only coordinate (inside the lifted state, frame-free)",
                expected: self.dim,
                got: bad,
            });
        }
        self.input_only = input_only;
        Ok(self)
    }

    /// Coordinates that are functions of the past inputs alone.
    pub fn input_only(&self) -> &[usize] {
        &self.input_only
    }

    /// Length of the lifted state.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// The entries.
    pub fn entries(&self) -> &[FrameEntry] {
        &self.entries
    }

    /// Moves `z`, given in the frame of a pose `o1`, into the frame of `o2`, where `motion` is
    /// `o2` expressed in the frame of `o1` (`o2.to_frame(o1)`): positions become
    /// `Pose::to_frame(motion)` of themselves, vectors are rotated by `-motion.yaw`, angles
    /// shifted by it.
    ///
    /// # Errors
    /// [`CoreError::Dimension`] when `z` is not of length [`FrameMap::dim`].
    pub fn apply(&self, motion: Pose, z: &mut [f64]) -> Result<(), CoreError> {
        if z.len() != self.dim {
            return Err(CoreError::Dimension {
                what: "lifted state to move to another frame",
                expected: self.dim,
                got: z.len(),
            });
        }
        let (sin, cos) = motion.yaw.sin_cos();
        let frame = PoseFrame::new(motion);
        for entry in &self.entries {
            // An angle names its one coordinate as `x` (and again as `y`).
            let ([(x, x_scale), (y, y_scale)], _) = entry.coordinates();
            match entry {
                FrameEntry::Position { .. } => {
                    let moved = frame.to_frame(Pose::new(z[x] * x_scale, z[y] * y_scale, 0.0));
                    z[x] = moved.x / x_scale;
                    z[y] = moved.y / y_scale;
                }
                FrameEntry::Vector { .. } | FrameEntry::Heading { .. } => {
                    let (rx, ry) = (z[x] * x_scale, z[y] * y_scale);
                    z[x] = (cos * rx + sin * ry) / x_scale;
                    z[y] = (-sin * rx + cos * ry) / y_scale;
                }
                FrameEntry::Angle { .. } => {
                    z[x] = (z[x] * x_scale - motion.yaw) / x_scale;
                }
            }
        }
        Ok(())
    }

    /// The derivative of the lifted state with respect to the yaw of a vehicle at the frame's
    /// origin, on its headings: every [`FrameEntry::Heading`] is `(1, 0)` there, so its sine
    /// moves by `1 / sin_scale` per radian (in the scaled coordinates) and its cosine not at
    /// all. Yields `(index of the sine, derivative)`: how a yaw drift turns the headings, which
    /// a disturbance model that enters the drift into the lifted state adds to its yaw
    /// column.
    pub fn heading_yaw_derivatives_at_origin(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        self.entries.iter().filter_map(|entry| match *entry {
            FrameEntry::Heading { sin, sin_scale, .. } => Some((sin, 1.0 / sin_scale)),
            _ => None,
        })
    }

    /// Scales every [`FrameEntry::Heading`] of `z` back to unit length (its direction kept),
    /// the value a lift gives it; a zero vector is left alone.
    ///
    /// # Errors
    /// [`CoreError::Dimension`] when `z` is not of length [`FrameMap::dim`].
    pub fn normalise_headings(&self, z: &mut [f64]) -> Result<(), CoreError> {
        if z.len() != self.dim {
            return Err(CoreError::Dimension {
                what: "lifted state whose headings to normalise",
                expected: self.dim,
                got: z.len(),
            });
        }
        for entry in &self.entries {
            if let FrameEntry::Heading {
                cos,
                sin,
                cos_scale,
                sin_scale,
            } = *entry
            {
                let (c, s) = (z[cos] * cos_scale, z[sin] * sin_scale);
                let length = c.hypot(s);
                if length > 0.0 && length.is_finite() {
                    z[cos] = c / length / cos_scale;
                    z[sin] = s / length / sin_scale;
                }
            }
        }
        Ok(())
    }

    /// Writes the Jacobian `J(motion)` of [`FrameMap::apply`] (a constant matrix for a fixed
    /// motion: the map is affine in `z`) into `jacobian`, `dim x dim`, so that a covariance
    /// moves as `J P J'`.
    ///
    /// # Errors
    /// [`CoreError::Dimension`] when `jacobian` is not `dim x dim`.
    pub fn jacobian_into(
        &self,
        motion: Pose,
        mut jacobian: MatMut<'_, f64>,
    ) -> Result<(), CoreError> {
        if jacobian.nrows() != self.dim || jacobian.ncols() != self.dim {
            return Err(CoreError::Dimension {
                what: "frame map Jacobian (dim x dim)",
                expected: self.dim,
                got: if jacobian.nrows() == self.dim {
                    jacobian.ncols()
                } else {
                    jacobian.nrows()
                },
            });
        }
        jacobian.fill(0.0);
        for i in 0..self.dim {
            jacobian[(i, i)] = 1.0;
        }
        let (sin, cos) = motion.yaw.sin_cos();
        for entry in &self.entries {
            // Positions, vectors and headings turn alike; an angle's derivative is 1.
            if let ([(x, x_scale), (y, y_scale)], 2) = entry.coordinates() {
                jacobian[(x, x)] = cos;
                jacobian[(x, y)] = sin * y_scale / x_scale;
                jacobian[(y, x)] = -sin * x_scale / y_scale;
                jacobian[(y, y)] = cos;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::Mat;

    /// A lifting of `[x, y, yaw, 1, sin yaw, cos yaw, u]` with scales.
    fn map() -> FrameMap {
        FrameMap::new(
            7,
            vec![
                FrameEntry::Position {
                    x: 0,
                    y: 1,
                    x_scale: 2.0,
                    y_scale: 0.5,
                },
                FrameEntry::Angle {
                    index: 2,
                    scale: 3.0,
                },
                FrameEntry::Heading {
                    cos: 5,
                    sin: 4,
                    cos_scale: 1.0,
                    sin_scale: 1.0,
                },
            ],
        )
        .expect("map")
    }

    fn lift(pose: Pose, origin: Pose) -> Vec<f64> {
        let p = pose.to_frame(origin);
        vec![
            p.x / 2.0,
            p.y / 0.5,
            p.yaw / 3.0,
            1.0,
            p.yaw.sin(),
            p.yaw.cos(),
            0.7,
        ]
    }

    #[test]
    fn moving_a_lift_between_frames_equals_lifting_in_the_new_frame() {
        let pose = Pose::new(3.0, -1.0, 0.4);
        let (o1, o2) = (Pose::new(1.0, 2.0, 0.3), Pose::new(-0.5, 0.7, -1.1));
        let mut z = lift(pose, o1);
        map().apply(o2.to_frame(o1), &mut z).expect("apply");
        let expected = lift(pose, o2);
        for (a, b) in z.iter().zip(&expected) {
            assert!((a - b).abs() < 1e-12, "{z:?} vs {expected:?}");
        }
    }

    #[test]
    fn the_jacobian_matches_finite_differences_of_the_map() {
        let motion = Pose::new(0.3, -0.2, 0.7);
        let map = map();
        let mut jacobian = Mat::<f64>::zeros(7, 7);
        map.jacobian_into(motion, jacobian.as_mut())
            .expect("jacobian");
        let base = lift(Pose::new(1.0, 0.5, 0.2), Pose::default());
        let mut moved = base.clone();
        map.apply(motion, &mut moved).expect("apply");
        for j in 0..7 {
            let mut shifted = base.clone();
            shifted[j] += 1e-6;
            map.apply(motion, &mut shifted).expect("apply");
            for i in 0..7 {
                let derivative = (shifted[i] - moved[i]) / 1e-6;
                assert!((derivative - jacobian[(i, j)]).abs() < 1e-8, "({i}, {j})");
            }
        }
    }

    #[test]
    fn normalising_restores_the_unit_heading_of_the_same_direction() {
        let mut z = lift(Pose::new(1.0, 0.5, 0.7), Pose::default());
        z[4] *= 1.3;
        z[5] *= 1.3;
        map().normalise_headings(&mut z).expect("normalise");
        assert!((z[4] - 0.7f64.sin()).abs() < 1e-12);
        assert!((z[5] - 0.7f64.cos()).abs() < 1e-12);
    }

    /// Against the lift itself: a vehicle at the origin turned by a small yaw `e` lifts with
    /// its sine `sin(e) / sin_scale`, so the central difference of the lift in the yaw is the
    /// derivative the map yields (here `sin_scale = 1`; scaled by 4 on a second map).
    #[test]
    fn the_headings_derivative_at_the_origin_is_the_lifts() {
        let e = 1e-5;
        let turned = |yaw: f64| lift(Pose::new(0.0, 0.0, yaw), Pose::default());
        let (plus, minus) = (turned(e), turned(-e));
        let derivatives: Vec<(usize, f64)> = map().heading_yaw_derivatives_at_origin().collect();
        assert_eq!(derivatives.len(), 1);
        let (sin, derivative) = derivatives[0];
        assert_eq!(sin, 4);
        assert!(((plus[4] - minus[4]) / (2.0 * e) - derivative).abs() < 1e-9);
        // The cosine does not move to first order.
        assert!(((plus[5] - minus[5]) / (2.0 * e)).abs() < 1e-9);
        let scaled = FrameMap::new(
            2,
            vec![FrameEntry::Heading {
                cos: 0,
                sin: 1,
                cos_scale: 1.0,
                sin_scale: 0.25,
            }],
        )
        .expect("map");
        let derivatives: Vec<(usize, f64)> = scaled.heading_yaw_derivatives_at_origin().collect();
        assert_eq!(derivatives, vec![(1, 4.0)]);
    }

    /// The unscaled pose map moves `(x, y, yaw, cos, sin, 1)` as the pose itself moves between
    /// frames, and leaves the constant; a heading on a pose coordinate is refused.
    #[test]
    fn the_unscaled_pose_map_moves_the_pose_as_the_pose_moves() {
        let map = FrameMap::unscaled_pose(6, Some((3, 4))).expect("map");
        let (pose, origin, new_origin) = (
            Pose::new(3.0, -1.0, 0.4),
            Pose::new(1.0, 2.0, -0.3),
            Pose::new(0.5, 2.5, 0.2),
        );
        let lift = |origin: Pose| {
            let p = pose.to_frame(origin);
            vec![p.x, p.y, p.yaw, p.yaw.cos(), p.yaw.sin(), 1.0]
        };
        let mut z = lift(origin);
        map.apply(new_origin.to_frame(origin), &mut z)
            .expect("apply");
        for (got, want) in z.iter().zip(lift(new_origin)) {
            assert!((got - want).abs() < 1e-12, "{z:?}");
        }
        assert!(matches!(
            FrameMap::unscaled_pose(6, Some((2, 4))),
            Err(CoreError::Dimension { .. })
        ));
        assert!(FrameMap::unscaled_pose(2, None).is_err());
    }

    #[test]
    fn bad_maps_are_refused() {
        let twice = FrameMap::new(
            3,
            vec![
                FrameEntry::Angle {
                    index: 1,
                    scale: 1.0,
                },
                FrameEntry::Angle {
                    index: 1,
                    scale: 1.0,
                },
            ],
        );
        assert!(matches!(twice, Err(CoreError::Dimension { .. })));
        let outside = FrameMap::new(
            2,
            vec![FrameEntry::Angle {
                index: 2,
                scale: 1.0,
            }],
        );
        assert!(matches!(outside, Err(CoreError::Dimension { .. })));
        let scale = FrameMap::new(
            2,
            vec![FrameEntry::Angle {
                index: 0,
                scale: 0.0,
            }],
        );
        assert!(matches!(scale, Err(CoreError::InvalidParameter { .. })));
        let mut short = vec![0.0; 1];
        assert!(map().apply(Pose::default(), &mut short).is_err());
    }
}
