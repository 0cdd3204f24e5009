//! Synthetic recordings with a closed form: a car-like robot driving a circle at constant
//! speed and steering, sampled at jittered times, written as rosbag2 MCAP or as a logger CSV.
//! They make the committed fixtures under `fixtures/recordings/`, the tests and the bench.

use crate::bag::TwistAngular;
use crate::cdr::{
    MessageType, encode_ackermann, encode_odometry, encode_pose_stamped, encode_twist,
    encode_twist_stamped,
};
use crate::error::RecordingError;
use crate::writer::{BagCompression, BagWriter};
use std::fmt::Write as _;
use tracking_core::wrap_angle;

/// A circle driven at constant speed `v` and steering `delta` by a kinematic bicycle of
/// wheelbase `L`: yaw rate `omega = v tan(delta) / L`, radius `R = L / tan(delta)`, and from
/// the origin heading along x, `x = R sin(omega s)`, `y = R (1 - cos(omega s))`,
/// `yaw = omega s` with `s = t - start_stamp`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CircleDrive {
    /// Speed, m/s.
    pub speed: f64,
    /// Steering angle, rad (non-zero).
    pub steering: f64,
    /// Wheelbase, m.
    pub wheelbase: f64,
    /// Length of the recording, s.
    pub duration: f64,
    /// Pose rate, Hz.
    pub pose_rate_hz: f64,
    /// Command rate, Hz.
    pub command_rate_hz: f64,
    /// Each stamp is moved by a uniform draw in `[-jitter, jitter]`, s.
    pub jitter: f64,
    /// Stamp of the start, s (a ROS time, seconds since 1970).
    pub start_stamp: f64,
    /// Seed of the jitter.
    pub seed: u64,
}

impl Default for CircleDrive {
    /// 2 m/s, 0.3 rad, L = 2.5 m, 10 s; poses at 50 Hz, commands at 20 Hz; 2 ms jitter.
    fn default() -> Self {
        Self {
            speed: 2.0,
            steering: 0.3,
            wheelbase: 2.5,
            duration: 10.0,
            pose_rate_hz: 50.0,
            command_rate_hz: 20.0,
            jitter: 0.002,
            start_stamp: 1_765_000_000.0,
            seed: 14,
        }
    }
}

/// splitmix64: a small deterministic generator, so fixtures do not depend on a crate's
/// stream staying the same.
struct SplitMix(u64);

impl SplitMix {
    fn next_unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in `[-half_width, half_width]`.
    fn symmetric(&mut self, half_width: f64) -> f64 {
        (2.0 * self.next_unit() - 1.0) * half_width
    }
}

impl CircleDrive {
    /// Yaw rate `v tan(delta) / L`, rad/s.
    pub fn yaw_rate(&self) -> f64 {
        self.speed * self.steering.tan() / self.wheelbase
    }

    /// Radius `L / tan(delta)`, m.
    pub fn radius(&self) -> f64 {
        self.wheelbase / self.steering.tan()
    }

    /// The exact pose `(x, y, yaw)` at stamp `t` (yaw continuous, not wrapped).
    pub fn pose_at(&self, t: f64) -> [f64; 3] {
        let phase = self.yaw_rate() * (t - self.start_stamp);
        let radius = self.radius();
        [radius * phase.sin(), radius * (1.0 - phase.cos()), phase]
    }

    fn stamps(&self, rate_hz: f64, seed: u64) -> Vec<f64> {
        let mut random = SplitMix(seed);
        let count = (self.duration * rate_hz).round() as usize + 1;
        (0..count)
            .map(|k| self.start_stamp + k as f64 / rate_hz + random.symmetric(self.jitter))
            .collect()
    }

    /// Jittered pose stamps, s.
    pub fn pose_stamps(&self) -> Vec<f64> {
        self.stamps(self.pose_rate_hz, self.seed)
    }

    /// Jittered command stamps, s.
    pub fn command_stamps(&self) -> Vec<f64> {
        self.stamps(self.command_rate_hz, self.seed ^ 0x5eed)
    }
}

/// Nanoseconds of a stamp (for log times), rounded.
fn nanoseconds(t: f64) -> u64 {
    (t * 1e9).round() as u64
}

/// The drive as a rosbag2 MCAP: `pose_type` (Odometry or PoseStamped) on `/odom`,
/// `command_type` on `/cmd`. Header stamps are the jittered sample times; log times are 1 ms
/// later (the transport). A Twist carries `angular.z` as the steering angle or the yaw rate
/// `v tan(delta) / L`, as `twist_angular` says; a Twist without header is logged at its
/// sample time, so its log time is its stamp.
///
/// # Errors
/// [`RecordingError::Write`]; [`RecordingError::UnknownMessageType`] when `pose_type` is not a
/// pose type or `command_type` not a command type.
pub fn circle_bag(
    drive: &CircleDrive,
    pose_type: MessageType,
    command_type: MessageType,
    twist_angular: TwistAngular,
    compression: BagCompression,
) -> Result<Vec<u8>, RecordingError> {
    if !pose_type.is_pose() || !command_type.is_command() {
        return Err(RecordingError::UnknownMessageType {
            topic: String::new(),
            message_type: format!("{} / {}", pose_type.name(), command_type.name()),
            role: "pose / command",
            supported: "a pose type and a command type",
        });
    }
    let mut writer = BagWriter::new(compression)?;
    let pose_channel = writer.add_topic("/odom", pose_type)?;
    let command_channel = writer.add_topic("/cmd", command_type)?;
    let latency = 0.001;
    let mut messages: Vec<(u64, u16, Vec<u8>)> = Vec::new();
    for t in drive.pose_stamps() {
        let [x, y, yaw] = drive.pose_at(t);
        let data = match pose_type {
            MessageType::Odometry => encode_odometry(t, x, y, wrap_angle(yaw), drive.speed),
            _ => encode_pose_stamped(t, x, y, wrap_angle(yaw)),
        };
        messages.push((nanoseconds(t + latency), pose_channel, data));
    }
    let angular_z = match twist_angular {
        TwistAngular::SteeringAngle => drive.steering,
        TwistAngular::YawRate => drive.yaw_rate(),
    };
    for t in drive.command_stamps() {
        let (log_time, data) = match command_type {
            MessageType::AckermannDriveStamped => (
                t + latency,
                encode_ackermann(t, drive.speed, drive.steering),
            ),
            MessageType::TwistStamped => {
                (t + latency, encode_twist_stamped(t, drive.speed, angular_z))
            }
            _ => (t, encode_twist(drive.speed, angular_z)),
        };
        messages.push((nanoseconds(log_time), command_channel, data));
    }
    // A recorder writes in arrival order.
    messages.sort_by_key(|(log_time, channel, _)| (*log_time, *channel));
    for (log_time, channel, data) in &messages {
        writer.write(*channel, *log_time, data)?;
    }
    writer.finish()
}

/// The drive as a logger's CSV, one row per pose sample:
/// `stamp,pos_x,pos_y,heading,battery,speed,steer`, heading wrapped to (-pi, pi], an extra
/// `battery` column, the command in force at the row (the latest command stamp at or before
/// it; empty before the first).
pub fn circle_csv(drive: &CircleDrive) -> String {
    let mut text = String::from("stamp,pos_x,pos_y,heading,battery,speed,steer\n");
    let commands = drive.command_stamps();
    for (index, t) in drive.pose_stamps().into_iter().enumerate() {
        let [x, y, yaw] = drive.pose_at(t);
        let battery = 24.0 - 0.001 * index as f64;
        let command_in_force = commands.first().is_some_and(|first| *first <= t);
        if command_in_force {
            let _ = writeln!(
                text,
                "{t},{x},{y},{},{battery},{},{}",
                wrap_angle(yaw),
                drive.speed,
                drive.steering
            );
        } else {
            let _ = writeln!(text, "{t},{x},{y},{},{battery},,", wrap_angle(yaw));
        }
    }
    text
}

/// A fixture: its path under the repository root and its bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordingFixture {
    /// Path relative to the repository root.
    pub path: &'static str,
    /// Contents.
    pub bytes: Vec<u8>,
}

/// The drive of the committed fixtures: the default circle, 10 s.
pub fn fixture_drive() -> CircleDrive {
    CircleDrive::default()
}

/// Every file under `fixtures/recordings/`:
/// - `circle_odometry_ackermann.mcap`: Odometry at 50 Hz and AckermannDriveStamped at 20 Hz,
///   zstd chunks;
/// - `circle_pose_twist_yaw_rate.mcap`: PoseStamped at 50 Hz and a Twist at 20 Hz whose
///   `angular.z` is the yaw rate, stamped by log time, uncompressed;
/// - `circle_logger.csv`: the same drive as a logger's CSV with other column names and an
///   extra column.
///
/// # Errors
/// [`RecordingError::Write`].
pub fn recording_fixtures() -> Result<Vec<RecordingFixture>, RecordingError> {
    let drive = fixture_drive();
    Ok(vec![
        RecordingFixture {
            path: "fixtures/recordings/circle_odometry_ackermann.mcap",
            bytes: circle_bag(
                &drive,
                MessageType::Odometry,
                MessageType::AckermannDriveStamped,
                TwistAngular::SteeringAngle,
                BagCompression::Zstd,
            )?,
        },
        RecordingFixture {
            path: "fixtures/recordings/circle_pose_twist_yaw_rate.mcap",
            bytes: circle_bag(
                &drive,
                MessageType::PoseStamped,
                MessageType::Twist,
                TwistAngular::YawRate,
                BagCompression::None,
            )?,
        },
        RecordingFixture {
            path: "fixtures/recordings/circle_logger.csv",
            bytes: circle_csv(&drive).into_bytes(),
        },
    ])
}
