//! CDR (the DDS wire format rosbag2 stores) decoding and encoding of the few message layouts a
//! car-like robot logs, written by hand.
//!
//! A CDR buffer opens with a 4-byte encapsulation header (`00 01` little endian, `00 00` big
//! endian for classic CDR; `00 07` / `00 06` for plain CDR2), then the fields in declaration
//! order, each aligned to its size counted from the end of the header. Classic CDR aligns
//! `float64` to 8 bytes, CDR2 to at most 4. Strings are a `uint32` length that counts the
//! terminating NUL, then the bytes.

use crate::error::RecordingError;

/// The message types read, by their ROS 2 names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageType {
    /// `nav_msgs/msg/Odometry`: header, child frame, pose with covariance, twist with covariance.
    Odometry,
    /// `geometry_msgs/msg/PoseStamped`: header, pose.
    PoseStamped,
    /// `ackermann_msgs/msg/AckermannDriveStamped`: header, then `float32` steering_angle,
    /// steering_angle_velocity, speed, acceleration, jerk.
    AckermannDriveStamped,
    /// `geometry_msgs/msg/Twist`: linear and angular `Vector3` (no header: log time is used).
    Twist,
    /// `geometry_msgs/msg/TwistStamped`: header, twist.
    TwistStamped,
}

/// Supported pose types, for error messages.
pub const POSE_TYPES: &str = "nav_msgs/msg/Odometry, geometry_msgs/msg/PoseStamped";
/// Supported command types, for error messages.
pub const COMMAND_TYPES: &str = "ackermann_msgs/msg/AckermannDriveStamped, geometry_msgs/msg/Twist, geometry_msgs/msg/TwistStamped";

impl MessageType {
    /// The type of a ROS 2 schema name (`nav_msgs/msg/Odometry`; the ROS 1 style
    /// `nav_msgs/Odometry` is accepted too), or `None` for any other.
    pub fn from_name(name: &str) -> Option<Self> {
        let normalised = name.replace("/msg/", "/");
        match normalised.as_str() {
            "nav_msgs/Odometry" => Some(Self::Odometry),
            "geometry_msgs/PoseStamped" => Some(Self::PoseStamped),
            "ackermann_msgs/AckermannDriveStamped" => Some(Self::AckermannDriveStamped),
            "geometry_msgs/Twist" => Some(Self::Twist),
            "geometry_msgs/TwistStamped" => Some(Self::TwistStamped),
            _ => None,
        }
    }

    /// The ROS 2 name, `package/msg/Type`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Odometry => "nav_msgs/msg/Odometry",
            Self::PoseStamped => "geometry_msgs/msg/PoseStamped",
            Self::AckermannDriveStamped => "ackermann_msgs/msg/AckermannDriveStamped",
            Self::Twist => "geometry_msgs/msg/Twist",
            Self::TwistStamped => "geometry_msgs/msg/TwistStamped",
        }
    }

    /// Whether the type carries a pose.
    pub fn is_pose(self) -> bool {
        matches!(self, Self::Odometry | Self::PoseStamped)
    }

    /// Whether the type carries a command.
    pub fn is_command(self) -> bool {
        !self.is_pose()
    }

    /// Whether the type has a `std_msgs/Header` (and so a stamp).
    pub fn has_header(self) -> bool {
        !matches!(self, Self::Twist)
    }
}

/// A decoded pose message: the header stamp (s; `None` when the type has no header or the
/// stamp is zero, which publishers leave when they do not fill it), the position and the
/// quaternion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseMessage {
    /// Header stamp, s.
    pub stamp: Option<f64>,
    /// Position x, m.
    pub x: f64,
    /// Position y, m.
    pub y: f64,
    /// Orientation quaternion `(x, y, z, w)`.
    pub orientation: [f64; 4],
}

/// What the turning field of a command message is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Turn {
    /// A steering angle, rad (AckermannDrive's `steering_angle`).
    SteeringAngle(f64),
    /// A Twist's `angular.z`, rad/s or rad depending on the logger (see
    /// [`crate::TwistAngular`]).
    AngularZ(f64),
}

/// A decoded command message: the header stamp (as for [`PoseMessage`]), the speed (m/s) and
/// the turning field.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandMessage {
    /// Header stamp, s.
    pub stamp: Option<f64>,
    /// Speed, m/s (AckermannDrive's `speed`, a Twist's `linear.x`).
    pub speed: f64,
    /// The turning field.
    pub turn: Turn,
}

/// Yaw of a quaternion `(x, y, z, w)`, rad: `atan2(2 (w z + x y), w^2 + x^2 - y^2 - z^2)`,
/// which equals `atan2(2 (w z + x y), 1 - 2 (y^2 + z^2))` for a unit quaternion and does not
/// depend on the quaternion's scale.
pub fn yaw_from_quaternion(orientation: [f64; 4]) -> f64 {
    let [x, y, z, w] = orientation;
    (2.0 * (w * z + x * y)).atan2(w * w + x * x - y * y - z * z)
}

/// Reads fields from a CDR buffer.
struct CdrReader<'a> {
    body: &'a [u8],
    position: usize,
    little_endian: bool,
    max_alignment: usize,
    message_type: &'static str,
}

impl<'a> CdrReader<'a> {
    fn new(bytes: &'a [u8], message_type: &'static str) -> Result<Self, RecordingError> {
        if bytes.len() < 4 {
            return Err(RecordingError::MalformedCdr {
                message_type,
                reason: format!(
                    "{} byte(s), shorter than the 4-byte encapsulation header",
                    bytes.len()
                ),
            });
        }
        let (little_endian, max_alignment) = match (bytes[0], bytes[1]) {
            (0, 0) => (false, 8),
            (0, 1) => (true, 8),
            (0, 6) => (false, 4),
            (0, 7) => (true, 4),
            (high, low) => {
                return Err(RecordingError::MalformedCdr {
                    message_type,
                    reason: format!(
                        "unknown encapsulation {high:02x} {low:02x} (expected plain cdr: 00 00, 00 01, 00 06 or 00 07)"
                    ),
                });
            }
        };
        Ok(Self {
            body: &bytes[4..],
            position: 0,
            little_endian,
            max_alignment,
            message_type,
        })
    }

    fn take<const N: usize>(&mut self, field: &str) -> Result<[u8; N], RecordingError> {
        let alignment = N.min(self.max_alignment);
        let start = self.position.div_ceil(alignment) * alignment;
        let end = start + N;
        let bytes = self
            .body
            .get(start..end)
            .ok_or_else(|| self.short(field, end))?;
        self.position = end;
        let mut array = [0u8; N];
        array.copy_from_slice(bytes);
        if self.little_endian != cfg!(target_endian = "little") {
            array.reverse();
        }
        Ok(array)
    }

    fn short(&self, field: &str, needed: usize) -> RecordingError {
        RecordingError::MalformedCdr {
            message_type: self.message_type,
            reason: format!(
                "buffer ends at byte {} of the body, {field} needs {needed}",
                self.body.len()
            ),
        }
    }

    fn f64(&mut self, field: &str) -> Result<f64, RecordingError> {
        Ok(f64::from_ne_bytes(self.take::<8>(field)?))
    }

    fn f32(&mut self, field: &str) -> Result<f64, RecordingError> {
        Ok(f64::from(f32::from_ne_bytes(self.take::<4>(field)?)))
    }

    fn u32(&mut self, field: &str) -> Result<u32, RecordingError> {
        Ok(u32::from_ne_bytes(self.take::<4>(field)?))
    }

    fn i32(&mut self, field: &str) -> Result<i32, RecordingError> {
        Ok(i32::from_ne_bytes(self.take::<4>(field)?))
    }

    /// Skips a string (length including the NUL, then the bytes).
    fn skip_string(&mut self, field: &str) -> Result<(), RecordingError> {
        let length = self.u32(field)? as usize;
        let end = self
            .position
            .checked_add(length)
            .filter(|end| *end <= self.body.len())
            .ok_or_else(|| self.short(field, self.position.saturating_add(length)))?;
        self.position = end;
        Ok(())
    }

    /// A `std_msgs/Header`: the stamp (`None` when zero), the frame id skipped.
    fn header(&mut self) -> Result<Option<f64>, RecordingError> {
        let seconds = self.i32("header.stamp.sec")?;
        let nanoseconds = self.u32("header.stamp.nanosec")?;
        // A builtin_interfaces/Time keeps nanosec below one second; a larger one is damage,
        // not a carry into the seconds.
        if nanoseconds >= 1_000_000_000 {
            return Err(RecordingError::MalformedCdr {
                message_type: self.message_type,
                reason: format!(
                    "header.stamp.nanosec = {nanoseconds} is not below 1000000000 (a builtin_interfaces/Time holds nanosec < 1e9)"
                ),
            });
        }
        self.skip_string("header.frame_id")?;
        if seconds == 0 && nanoseconds == 0 {
            Ok(None)
        } else {
            Ok(Some(f64::from(seconds) + f64::from(nanoseconds) * 1e-9))
        }
    }

    fn pose(&mut self, stamp: Option<f64>) -> Result<PoseMessage, RecordingError> {
        let x = self.f64("pose.position.x")?;
        let y = self.f64("pose.position.y")?;
        let _z = self.f64("pose.position.z")?;
        let orientation = [
            self.f64("pose.orientation.x")?,
            self.f64("pose.orientation.y")?,
            self.f64("pose.orientation.z")?,
            self.f64("pose.orientation.w")?,
        ];
        Ok(PoseMessage {
            stamp,
            x,
            y,
            orientation,
        })
    }

    /// A Twist: `(linear.x, angular.z)`.
    fn twist(&mut self) -> Result<(f64, f64), RecordingError> {
        let linear_x = self.f64("twist.linear.x")?;
        let _linear_y = self.f64("twist.linear.y")?;
        let _linear_z = self.f64("twist.linear.z")?;
        let _angular_x = self.f64("twist.angular.x")?;
        let _angular_y = self.f64("twist.angular.y")?;
        let angular_z = self.f64("twist.angular.z")?;
        Ok((linear_x, angular_z))
    }
}

/// Decodes a pose message (Odometry or PoseStamped) from its CDR bytes.
///
/// # Errors
/// [`RecordingError::MalformedCdr`] for a buffer too short for the fields read, an unknown
/// encapsulation or a header stamp whose `nanosec` is not below 1e9;
/// [`RecordingError::UnknownMessageType`] when `message_type` is a command type.
pub fn decode_pose(message_type: MessageType, bytes: &[u8]) -> Result<PoseMessage, RecordingError> {
    let mut reader = CdrReader::new(bytes, message_type.name())?;
    match message_type {
        MessageType::Odometry => {
            let stamp = reader.header()?;
            reader.skip_string("child_frame_id")?;
            reader.pose(stamp)
        }
        MessageType::PoseStamped => {
            let stamp = reader.header()?;
            reader.pose(stamp)
        }
        other => Err(RecordingError::UnknownMessageType {
            topic: String::new(),
            message_type: other.name().to_owned(),
            role: "pose",
            supported: POSE_TYPES,
        }),
    }
}

/// Decodes a command message (AckermannDriveStamped, Twist, TwistStamped) from its CDR bytes.
///
/// # Errors
/// As [`decode_pose`], with a pose type being the wrong role.
pub fn decode_command(
    message_type: MessageType,
    bytes: &[u8],
) -> Result<CommandMessage, RecordingError> {
    let mut reader = CdrReader::new(bytes, message_type.name())?;
    match message_type {
        MessageType::AckermannDriveStamped => {
            let stamp = reader.header()?;
            let steering_angle = reader.f32("drive.steering_angle")?;
            let _steering_angle_velocity = reader.f32("drive.steering_angle_velocity")?;
            let speed = reader.f32("drive.speed")?;
            Ok(CommandMessage {
                stamp,
                speed,
                turn: Turn::SteeringAngle(steering_angle),
            })
        }
        MessageType::Twist => {
            let (speed, angular_z) = reader.twist()?;
            Ok(CommandMessage {
                stamp: None,
                speed,
                turn: Turn::AngularZ(angular_z),
            })
        }
        MessageType::TwistStamped => {
            let stamp = reader.header()?;
            let (speed, angular_z) = reader.twist()?;
            Ok(CommandMessage {
                stamp,
                speed,
                turn: Turn::AngularZ(angular_z),
            })
        }
        other => Err(RecordingError::UnknownMessageType {
            topic: String::new(),
            message_type: other.name().to_owned(),
            role: "command",
            supported: COMMAND_TYPES,
        }),
    }
}

/// Writes classic little-endian CDR (`00 01 00 00` header), the layout rosbag2 records; used
/// to build test recordings and fixtures.
#[derive(Debug, Clone, Default)]
pub struct CdrWriter {
    bytes: Vec<u8>,
}

impl CdrWriter {
    /// An empty buffer with the encapsulation header.
    pub fn new() -> Self {
        Self {
            bytes: vec![0, 1, 0, 0],
        }
    }

    fn align(&mut self, alignment: usize) {
        while (self.bytes.len() - 4) % alignment != 0 {
            self.bytes.push(0);
        }
    }

    /// Appends a primitive's little-endian bytes at its CDR alignment.
    fn aligned(&mut self, alignment: usize, bytes: &[u8]) -> &mut Self {
        self.align(alignment);
        self.bytes.extend_from_slice(bytes);
        self
    }

    /// Appends a `float64`.
    pub fn f64(&mut self, value: f64) -> &mut Self {
        self.aligned(8, &value.to_le_bytes())
    }

    /// Appends a `float32`.
    pub fn f32(&mut self, value: f32) -> &mut Self {
        self.aligned(4, &value.to_le_bytes())
    }

    /// Appends a `uint32`.
    pub fn u32(&mut self, value: u32) -> &mut Self {
        self.aligned(4, &value.to_le_bytes())
    }

    /// Appends an `int32`.
    pub fn i32(&mut self, value: i32) -> &mut Self {
        self.aligned(4, &value.to_le_bytes())
    }

    /// Appends a string (length with the NUL, bytes, NUL).
    pub fn string(&mut self, value: &str) -> &mut Self {
        self.u32(value.len() as u32 + 1);
        self.bytes.extend_from_slice(value.as_bytes());
        self.bytes.push(0);
        self
    }

    /// Appends a `std_msgs/Header` with a stamp in seconds (split into whole seconds and
    /// nanoseconds) and a frame id.
    pub fn header(&mut self, stamp: f64, frame_id: &str) -> &mut Self {
        let seconds = stamp.floor();
        let nanoseconds = ((stamp - seconds) * 1e9).round().min(999_999_999.0);
        self.i32(seconds as i32)
            .u32(nanoseconds as u32)
            .string(frame_id)
    }

    /// Appends a `geometry_msgs/Pose` in the plane: position `(x, y, 0)` and the quaternion
    /// of a rotation by `yaw` about z.
    fn planar_pose(&mut self, x: f64, y: f64, yaw: f64) -> &mut Self {
        self.f64(x).f64(y).f64(0.0);
        for component in quaternion_from_yaw(yaw) {
            self.f64(component);
        }
        self
    }

    /// Appends a `geometry_msgs/Twist` with `linear = (linear_x, 0, 0)` and
    /// `angular = (0, 0, angular_z)`.
    fn planar_twist(&mut self, linear_x: f64, angular_z: f64) -> &mut Self {
        self.f64(linear_x)
            .f64(0.0)
            .f64(0.0)
            .f64(0.0)
            .f64(0.0)
            .f64(angular_z)
    }

    /// Appends a 6x6 covariance of zeros (36 `float64`s, row-major).
    fn zero_covariance(&mut self) -> &mut Self {
        for _ in 0..36 {
            self.f64(0.0);
        }
        self
    }

    /// The finished buffer.
    pub fn finish(self) -> Vec<u8> {
        self.bytes
    }
}

/// The quaternion of a rotation by `yaw` about z: `(0, 0, sin(yaw/2), cos(yaw/2))`.
pub fn quaternion_from_yaw(yaw: f64) -> [f64; 4] {
    let (sin, cos) = (0.5 * yaw).sin_cos();
    [0.0, 0.0, sin, cos]
}

/// CDR bytes of a `nav_msgs/msg/Odometry` at pose `(x, y, yaw)` with the given stamp (s) and
/// speed in `twist.linear.x`; covariances zero.
pub fn encode_odometry(stamp: f64, x: f64, y: f64, yaw: f64, speed: f64) -> Vec<u8> {
    let mut writer = CdrWriter::new();
    writer
        .header(stamp, "odom")
        .string("base_link")
        .planar_pose(x, y, yaw)
        .zero_covariance()
        .planar_twist(speed, 0.0)
        .zero_covariance();
    writer.finish()
}

/// CDR bytes of a `geometry_msgs/msg/PoseStamped`.
pub fn encode_pose_stamped(stamp: f64, x: f64, y: f64, yaw: f64) -> Vec<u8> {
    let mut writer = CdrWriter::new();
    writer.header(stamp, "map").planar_pose(x, y, yaw);
    writer.finish()
}

/// CDR bytes of an `ackermann_msgs/msg/AckermannDriveStamped` with the given speed (m/s) and
/// steering angle (rad), other drive fields zero.
pub fn encode_ackermann(stamp: f64, speed: f64, steering_angle: f64) -> Vec<u8> {
    let mut writer = CdrWriter::new();
    writer.header(stamp, "base_link");
    writer
        .f32(steering_angle as f32)
        .f32(0.0)
        .f32(speed as f32)
        .f32(0.0)
        .f32(0.0);
    writer.finish()
}

/// CDR bytes of a `geometry_msgs/msg/Twist` with `linear.x = speed`, `angular.z`.
pub fn encode_twist(speed: f64, angular_z: f64) -> Vec<u8> {
    let mut writer = CdrWriter::new();
    writer.planar_twist(speed, angular_z);
    writer.finish()
}

/// CDR bytes of a `geometry_msgs/msg/TwistStamped`.
pub fn encode_twist_stamped(stamp: f64, speed: f64, angular_z: f64) -> Vec<u8> {
    let mut writer = CdrWriter::new();
    writer
        .header(stamp, "base_link")
        .planar_twist(speed, angular_z);
    writer.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_counts_from_the_end_of_the_header() {
        // Header with frame "ab" (length 3 incl. NUL): stamp 8 bytes, length 4, 3 bytes = 15,
        // so the first float64 is padded to offset 16 of the body.
        let mut writer = CdrWriter::new();
        writer.header(1.5, "ab").f64(2.0);
        let bytes = writer.finish();
        assert_eq!(bytes.len(), 4 + 16 + 8);
        assert_eq!(&bytes[4 + 16..], &2.0f64.to_le_bytes());
    }
}
