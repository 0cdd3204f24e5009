//! Planar pose (x, y, yaw), frame changes, and angle wrapping.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(angle: f64) -> f64 {
    let wrapped = (angle + PI).rem_euclid(2.0 * PI) - PI;
    // rem_euclid maps pi to -pi; the convention here is (-pi, pi].
    if wrapped <= -PI {
        wrapped + 2.0 * PI
    } else {
        wrapped
    }
}

/// Returns the angle equal to `angle` modulo 2 pi that is closest to `previous`, so that a
/// sequence of angles stays continuous (no jumps of 2 pi).
pub fn unwrap_angle(previous: f64, angle: f64) -> f64 {
    previous + wrap_angle(angle - previous)
}

/// A planar pose: position in metres, yaw in radians (counter-clockwise from the x axis).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose {
    /// Position along the world x axis, m.
    pub x: f64,
    /// Position along the world y axis, m.
    pub y: f64,
    /// Heading, rad; continuous (not wrapped) along a trajectory.
    pub yaw: f64,
}

impl Pose {
    /// A pose from its three components.
    pub const fn new(x: f64, y: f64, yaw: f64) -> Self {
        Self { x, y, yaw }
    }

    /// The pose as the output vector `[x, y, yaw]`.
    pub fn to_vec(self) -> Vec<f64> {
        vec![self.x, self.y, self.yaw]
    }

    /// The pose as an array `[x, y, yaw]`.
    pub fn to_array(self) -> [f64; 3] {
        [self.x, self.y, self.yaw]
    }

    /// A pose from the first three entries of an output vector; `None` if it is shorter.
    pub fn from_slice(values: &[f64]) -> Option<Self> {
        match values {
            [x, y, yaw, ..] => Some(Self::new(*x, *y, *yaw)),
            _ => None,
        }
    }

    /// This pose expressed in the frame whose origin is `origin` (translation by the origin's
    /// position, rotation by minus its yaw). Yaw is relative and not wrapped.
    pub fn to_frame(self, origin: Pose) -> Pose {
        PoseFrame::new(origin).to_frame(self)
    }

    /// The inverse of [`Pose::to_frame`]: a pose given in the frame of `origin`, back in the
    /// world frame.
    pub fn from_frame(self, origin: Pose) -> Pose {
        PoseFrame::new(origin).from_frame(self)
    }

    /// Rotates a world-frame vector `(dx, dy)` into the frame of this pose (no translation).
    pub fn rotate_into(self, dx: f64, dy: f64) -> (f64, f64) {
        let (sin, cos) = self.yaw.sin_cos();
        (cos * dx + sin * dy, -sin * dx + cos * dy)
    }

    /// Rotates a vector `(dx, dy)` given in the frame of this pose into the world frame.
    pub fn rotate_out_of(self, dx: f64, dy: f64) -> (f64, f64) {
        let (sin, cos) = self.yaw.sin_cos();
        (cos * dx - sin * dy, sin * dx + cos * dy)
    }

    /// Lateral (cross-track) and heading errors of this pose against a reference pose: the
    /// lateral error is the offset to the left of the reference heading, in m; the heading
    /// error is wrapped to (-pi, pi].
    pub fn tracking_errors(self, reference: Pose) -> (f64, f64) {
        let local = self.to_frame(reference);
        (local.y, wrap_angle(self.yaw - reference.yaw))
    }
}

/// The frame of a pose with its heading's sine and cosine computed once: for moving many
/// poses into or out of one frame (a window, a reference, a plan), with the same arithmetic
/// as [`Pose::to_frame`] and [`Pose::from_frame`], so the results are the same to the bit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseFrame {
    origin: Pose,
    sin: f64,
    cos: f64,
}

impl PoseFrame {
    /// The frame of `origin`.
    pub fn new(origin: Pose) -> Self {
        let (sin, cos) = origin.yaw.sin_cos();
        Self { origin, sin, cos }
    }

    /// The pose whose frame this is.
    pub fn origin(&self) -> Pose {
        self.origin
    }

    /// `pose` (world frame) in this frame: [`Pose::to_frame`].
    #[inline]
    pub fn to_frame(&self, pose: Pose) -> Pose {
        let (sin, cos, origin) = (self.sin, self.cos, self.origin);
        let dx = pose.x - origin.x;
        let dy = pose.y - origin.y;
        Pose::new(
            cos * dx + sin * dy,
            -sin * dx + cos * dy,
            pose.yaw - origin.yaw,
        )
    }

    /// `pose` (given in this frame) in the world frame: [`Pose::from_frame`].
    #[inline]
    pub fn from_frame(&self, pose: Pose) -> Pose {
        let (sin, cos, origin) = (self.sin, self.cos, self.origin);
        Pose::new(
            origin.x + cos * pose.x - sin * pose.y,
            origin.y + sin * pose.x + cos * pose.y,
            origin.yaw + pose.yaw,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    #[test]
    fn wrap_angle_maps_to_half_open_interval() {
        assert_abs_diff_eq!(wrap_angle(PI), PI, epsilon = 1e-15);
        assert_abs_diff_eq!(wrap_angle(-PI), PI, epsilon = 1e-15);
        assert_abs_diff_eq!(wrap_angle(3.0 * PI / 2.0), -PI / 2.0, epsilon = 1e-12);
        assert_abs_diff_eq!(wrap_angle(0.25 + 6.0 * PI), 0.25, epsilon = 1e-12);
    }

    #[test]
    fn unwrap_keeps_sequence_continuous() {
        let previous = 3.1;
        let next = unwrap_angle(previous, -3.1);
        assert_abs_diff_eq!(next, 2.0 * PI - 3.1, epsilon = 1e-12);
    }

    #[test]
    fn frame_round_trip_and_known_values() {
        let origin = Pose::new(1.0, 2.0, PI / 2.0);
        let point = Pose::new(1.0, 3.0, PI / 2.0 + 0.1);
        let local = point.to_frame(origin);
        // One metre ahead along the origin's heading.
        assert_abs_diff_eq!(local.x, 1.0, epsilon = 1e-12);
        assert_abs_diff_eq!(local.y, 0.0, epsilon = 1e-12);
        assert_abs_diff_eq!(local.yaw, 0.1, epsilon = 1e-12);
        let back = local.from_frame(origin);
        assert_abs_diff_eq!(back.x, point.x, epsilon = 1e-12);
        assert_abs_diff_eq!(back.y, point.y, epsilon = 1e-12);
        assert_abs_diff_eq!(back.yaw, point.yaw, epsilon = 1e-12);
        // The same frame, once, for several poses: one metre to the left of the origin.
        let frame = PoseFrame::new(origin);
        assert_eq!(frame.origin(), origin);
        let left = frame.to_frame(Pose::new(0.0, 2.0, PI / 2.0));
        assert_abs_diff_eq!(left.x, 0.0, epsilon = 1e-12);
        assert_abs_diff_eq!(left.y, 1.0, epsilon = 1e-12);
        assert_abs_diff_eq!(left.yaw, 0.0, epsilon = 1e-12);
        let world = frame.from_frame(left);
        assert_abs_diff_eq!(world.x, 0.0, epsilon = 1e-12);
        assert_abs_diff_eq!(world.y, 2.0, epsilon = 1e-12);
    }

    #[test]
    fn lateral_error_is_left_positive() {
        let reference = Pose::new(0.0, 5.0, 0.0);
        let (lateral, heading) = Pose::new(3.0, 0.0, 0.2).tracking_errors(reference);
        assert_abs_diff_eq!(lateral, -5.0, epsilon = 1e-12);
        assert_abs_diff_eq!(heading, 0.2, epsilon = 1e-12);
    }
}
