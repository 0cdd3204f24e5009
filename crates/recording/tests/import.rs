//! The recording crate against numbers from outside it: hand-built CDR buffers, quaternions of
//! known yaw, a circle driven at constant speed (closed form) recorded with jittered stamps,
//! and every bad input as its typed error.

use recording::cdr::{
    CdrWriter, MessageType, Turn, decode_command, decode_pose, encode_ackermann, encode_odometry,
    encode_pose_stamped, encode_twist,
};
use recording::synthetic::{CircleDrive, circle_bag, fixture_drive, recording_fixtures};
use recording::{
    BagCompression, BagImportConfig, BagWriter, ColumnMapping, Import, RecordingError,
    ResampleConfig, TimedCommand, TimedPose, TwistAngular, check_twist_options, import_csv,
    import_mcap, resample, yaw_from_quaternion,
};
use std::path::{Path, PathBuf};

fn repository_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn fixture(name: &str) -> Vec<u8> {
    std::fs::read(repository_root().join("fixtures/recordings").join(name)).unwrap()
}

fn config(dt: f64) -> BagImportConfig {
    BagImportConfig {
        resample: ResampleConfig {
            dt,
            max_gap_steps: 5,
        },
        ..BagImportConfig::new("/odom", "/cmd")
    }
}

// ---------------------------------------------------------------- decoding

#[test]
fn yaw_of_a_quaternion_with_roll_is_the_yaw_it_was_built_from() {
    // q = q_yaw(psi) * q_roll(phi), multiplied out by hand: (cz sx, sz sx, cx sz, cz cx) with
    // cz = cos(psi/2), sz = sin(psi/2), cx = cos(phi/2), sx = sin(phi/2). Its ZYX yaw is psi.
    let (psi, phi) = (2.5_f64, 0.4_f64);
    let (sz, cz) = (psi / 2.0).sin_cos();
    let (sx, cx) = (phi / 2.0).sin_cos();
    let q = [cz * sx, sz * sx, cx * sz, cz * cx];
    assert!((yaw_from_quaternion(q) - psi).abs() < 1e-12);
    // The yaw does not depend on the quaternion's scale.
    assert!((yaw_from_quaternion(q.map(|c| 3.0 * c)) - psi).abs() < 1e-12);
    // A yaw past pi comes back wrapped: -2.5 rad about z.
    let (s, c) = (-1.25_f64).sin_cos();
    assert!((yaw_from_quaternion([0.0, 0.0, s, c]) + 2.5).abs() < 1e-12);
}

/// A PoseStamped written byte by byte: stamp 1700000000.5 s, frame "map", position
/// (1.5, -2.25, 0), yaw 0.5 rad.
fn hand_built_pose_stamped(little_endian: bool) -> Vec<u8> {
    let u32_bytes = |v: u32| {
        if little_endian {
            v.to_le_bytes()
        } else {
            v.to_be_bytes()
        }
    };
    let f64_bytes = |v: f64| {
        if little_endian {
            v.to_le_bytes()
        } else {
            v.to_be_bytes()
        }
    };
    let mut bytes = vec![0x00, if little_endian { 0x01 } else { 0x00 }, 0x00, 0x00];
    bytes.extend_from_slice(&u32_bytes(1_700_000_000)); // stamp.sec (int32)
    bytes.extend_from_slice(&u32_bytes(500_000_000)); // stamp.nanosec
    bytes.extend_from_slice(&u32_bytes(4)); // frame_id length incl. NUL
    bytes.extend_from_slice(b"map\0"); // body offset now 16: aligned for float64
    for value in [1.5, -2.25, 0.0] {
        bytes.extend_from_slice(&f64_bytes(value));
    }
    let (s, c) = 0.25_f64.sin_cos();
    for value in [0.0, 0.0, s, c] {
        bytes.extend_from_slice(&f64_bytes(value));
    }
    bytes
}

#[test]
fn a_hand_built_pose_stamped_decodes_in_both_byte_orders() {
    for little_endian in [true, false] {
        let bytes = hand_built_pose_stamped(little_endian);
        let pose = decode_pose(MessageType::PoseStamped, &bytes).unwrap();
        assert_eq!(pose.stamp, Some(1_700_000_000.5));
        assert_eq!((pose.x, pose.y), (1.5, -2.25));
        assert!((yaw_from_quaternion(pose.orientation) - 0.5).abs() < 1e-15);
    }
    // The writer used by the fixtures produces the same bytes.
    assert_eq!(
        encode_pose_stamped(1_700_000_000.5, 1.5, -2.25, 0.5),
        hand_built_pose_stamped(true)
    );
}

#[test]
fn a_hand_built_odometry_pads_after_both_frame_names() {
    // "odom" (5 with NUL) ends the header at body offset 17; child "base_link" (10) needs its
    // length at 20 and ends at 34; the first float64 is at 40.
    let mut bytes = vec![0, 1, 0, 0];
    bytes.extend_from_slice(&12i32.to_le_bytes());
    bytes.extend_from_slice(&0u32.to_le_bytes());
    bytes.extend_from_slice(&5u32.to_le_bytes());
    bytes.extend_from_slice(b"odom\0");
    bytes.extend_from_slice(&[0, 0, 0]);
    bytes.extend_from_slice(&10u32.to_le_bytes());
    bytes.extend_from_slice(b"base_link\0");
    bytes.extend_from_slice(&[0; 6]);
    assert_eq!(bytes.len() - 4, 40);
    for value in [3.0, 4.0, 0.0, 0.0, 0.0, 1.0, 0.0] {
        bytes.extend_from_slice(&f64::to_le_bytes(value));
    }
    let pose = decode_pose(MessageType::Odometry, &bytes).unwrap();
    assert_eq!(pose.stamp, Some(12.0));
    assert_eq!((pose.x, pose.y), (3.0, 4.0));
    assert!((yaw_from_quaternion(pose.orientation) - std::f64::consts::PI).abs() < 1e-15);
    // The full message written by the encoder decodes to the same numbers.
    let full = encode_odometry(12.0, 3.0, 4.0, std::f64::consts::PI, 1.0);
    assert_eq!(&full[..bytes.len() - 8 * 4], &bytes[..bytes.len() - 8 * 4]);
}

#[test]
fn a_hand_built_ackermann_drive_reads_speed_and_steering() {
    // Header: stamp 8 bytes, length 4, "ab\0" 3 bytes: 15, one byte of padding for float32.
    let mut bytes = vec![0, 1, 0, 0];
    bytes.extend_from_slice(&7i32.to_le_bytes());
    bytes.extend_from_slice(&250_000_000u32.to_le_bytes());
    bytes.extend_from_slice(&3u32.to_le_bytes());
    bytes.extend_from_slice(b"ab\0");
    bytes.push(0);
    for value in [0.125f32, 9.0, 1.75, 0.0, 0.0] {
        bytes.extend_from_slice(&value.to_le_bytes());
    }
    let command = decode_command(MessageType::AckermannDriveStamped, &bytes).unwrap();
    assert_eq!(command.stamp, Some(7.25));
    assert_eq!(command.speed, 1.75);
    assert_eq!(command.turn, Turn::SteeringAngle(0.125));
    // A Twist has no header: linear.x and angular.z at body offsets 0 and 40.
    let twist = decode_command(MessageType::Twist, &encode_twist(1.5, -0.2)).unwrap();
    assert_eq!((twist.stamp, twist.speed), (None, 1.5));
    assert_eq!(twist.turn, Turn::AngularZ(-0.2));
    assert_eq!(
        encode_ackermann(7.25, 1.75, 0.125)[..4 + 16 + 4],
        {
            let mut writer = CdrWriter::new();
            writer.header(7.25, "base_link").f32(0.125);
            writer.finish()
        }[..4 + 16 + 4]
    );
}

#[test]
fn short_or_foreign_cdr_buffers_are_typed_errors() {
    let bytes = hand_built_pose_stamped(true);
    let cut = decode_pose(MessageType::PoseStamped, &bytes[..40]);
    assert!(
        matches!(cut, Err(RecordingError::MalformedCdr { .. })),
        "{cut:?}"
    );
    let mut foreign = bytes.clone();
    foreign[1] = 0x0a;
    let foreign = decode_pose(MessageType::PoseStamped, &foreign);
    assert!(
        matches!(foreign, Err(RecordingError::MalformedCdr { .. })),
        "{foreign:?}"
    );
    let tiny = decode_command(MessageType::Twist, &[0, 1]);
    assert!(
        matches!(tiny, Err(RecordingError::MalformedCdr { .. })),
        "{tiny:?}"
    );
}

// ---------------------------------------------------------------- resampling

/// Every output of every run against the drive's closed form at the grid times. Linear
/// interpolation between samples `h` apart on a circle of radius R misses the arc by at most
/// `R (1 - cos(omega h / 2)) <= v^2 h^2 / (8 R)`; yaw is linear in time, so interpolated
/// exactly. Returns the largest position error.
fn check_against_circle(import: &Import, drive: &CircleDrive, max_period: f64) -> f64 {
    let bound = drive.speed * drive.speed * max_period * max_period / (8.0 * drive.radius());
    let mut worst: f64 = 0.0;
    for (run, span) in import.dataset.runs.iter().zip(&import.report.resample.runs) {
        assert_eq!(run.outputs.len(), span.samples);
        for (k, output) in run.outputs.iter().enumerate() {
            let t = span.start + k as f64 * run.dt;
            let [x, y, yaw] = drive.pose_at(t);
            let error = (output[0] - x).hypot(output[1] - y);
            assert!(
                error <= bound + 1e-9,
                "t {t}: position error {error} > {bound}"
            );
            assert!(
                (output[2] - yaw).abs() < 1e-9,
                "t {t}: yaw {} vs {yaw}",
                output[2]
            );
            worst = worst.max(error);
        }
    }
    worst
}

#[test]
fn a_jittered_circle_bag_resamples_onto_the_closed_form() {
    let drive = fixture_drive();
    let import = import_mcap(&fixture("circle_odometry_ackermann.mcap"), &config(0.1)).unwrap();
    let report = &import.report;
    assert_eq!(import.dataset.runs.len(), 1);
    assert_eq!(report.pose.stats.samples, 501);
    assert_eq!(report.command.stats.samples, 201);
    assert!((report.pose.stats.rate_hz() - 50.0).abs() < 0.1);
    assert!((report.command.stats.rate_hz() - 20.0).abs() < 0.1);
    // 10 s less at most two jitters: 100 steps, or 99 when the last pose came early.
    let samples = report.samples();
    assert!((100..=101).contains(&samples), "{samples} samples");
    assert!(report.resample.gaps.is_empty());
    let worst = check_against_circle(&import, &drive, report.pose.stats.max_period);
    assert!(
        worst > 0.0,
        "the interpolation error cannot be exactly zero on a circle"
    );
    // Ackermann fields are float32: the commands are the drive's, rounded to f32.
    for input in &import.dataset.runs[0].inputs {
        assert_eq!(input[0], f64::from(drive.speed as f32));
        assert_eq!(input[1], f64::from(drive.steering as f32));
    }
    // Yaw goes past pi (omega = 0.2476 rad/s over 10 s) and stays continuous.
    let last_yaw = import.dataset.runs[0].outputs.last().unwrap()[2];
    assert!(last_yaw > std::f64::consts::PI / 2.0 + 0.8);
}

#[test]
fn a_twist_yaw_rate_becomes_the_steering_angle_with_the_wheelbase() {
    let drive = fixture_drive();
    let bytes = fixture("circle_pose_twist_yaw_rate.mcap");
    let config = BagImportConfig {
        twist_angular: TwistAngular::YawRate,
        wheelbase: Some(drive.wheelbase),
        ..config(0.1)
    };
    let import = import_mcap(&bytes, &config).unwrap();
    check_against_circle(&import, &drive, import.report.pose.stats.max_period);
    for input in &import.dataset.runs[0].inputs {
        assert_eq!(input[0], drive.speed);
        // atan(L omega / v) = atan(tan(delta)) = delta.
        assert!((input[1] - drive.steering).abs() < 1e-12, "{}", input[1]);
    }
    assert_eq!(
        import.report.command.stamps,
        recording::StampSource::LogTime
    );
    assert_eq!(import.report.pose.stamps, recording::StampSource::Header);
    // Without the wheelbase the yaw rate cannot be read.
    let missing = import_mcap(
        &bytes,
        &BagImportConfig {
            wheelbase: None,
            ..config
        },
    );
    assert!(
        matches!(missing, Err(RecordingError::MissingWheelbase)),
        "{missing:?}"
    );
}

#[test]
fn a_logger_csv_with_other_names_and_an_extra_column_resamples_the_same() {
    let drive = fixture_drive();
    let mapping =
        ColumnMapping::parse("t=stamp, x=pos_x, y=pos_y, yaw=heading, v=speed, delta=steer")
            .unwrap();
    let text = fixture("circle_logger.csv");
    let import = import_csv(text.as_slice(), &mapping, &ResampleConfig::default()).unwrap();
    assert!(import.report.topics.is_empty());
    check_against_circle(&import, &drive, import.report.pose.stats.max_period);
    for input in &import.dataset.runs[0].inputs {
        assert_eq!(input, &vec![drive.speed, drive.steering]);
    }
}

#[test]
fn the_committed_recordings_are_what_the_generator_makes() {
    for fixture in recording_fixtures().unwrap() {
        let committed = std::fs::read(repository_root().join(fixture.path)).unwrap();
        assert!(
            committed == fixture.bytes,
            "{} is stale: run `cargo xtask import --write-fixtures`",
            fixture.path
        );
    }
}

#[test]
fn a_long_gap_splits_the_recording_and_a_short_one_is_bridged() {
    let drive = CircleDrive {
        jitter: 0.0,
        ..fixture_drive()
    };
    let stamps = drive.pose_stamps();
    let cut = |from: f64, to: f64| -> Vec<TimedPose> {
        stamps
            .iter()
            .filter(|t| !(**t > drive.start_stamp + from && **t < drive.start_stamp + to))
            .map(|&t| {
                let [x, y, yaw] = drive.pose_at(t);
                TimedPose { t, x, y, yaw }
            })
            .collect()
    };
    let commands: Vec<TimedCommand> = drive
        .command_stamps()
        .into_iter()
        .map(|t| TimedCommand {
            t,
            v: drive.speed,
            delta: drive.steering,
        })
        .collect();
    let grid = ResampleConfig {
        dt: 0.1,
        max_gap_steps: 5,
    };
    // 1 s without poses (4 s to 5 s) is over 5 steps: two runs, 0..4 s and 5..10 s.
    let (data, summary) = resample("pose", &cut(4.0, 5.0), "command", &commands, &grid).unwrap();
    assert_eq!(data.runs.len(), 2);
    assert_eq!(summary.gaps.len(), 1);
    assert!((summary.gaps[0].end - summary.gaps[0].start - 1.0).abs() < 1e-6);
    assert_eq!(summary.runs[0].samples, 41);
    assert_eq!(summary.runs[1].samples, 51);
    assert_eq!(summary.dropped_poses, 0);
    // 0.3 s without poses is bridged by interpolation: one run, within the chord bound.
    let (data, summary) = resample("pose", &cut(4.0, 4.3), "command", &commands, &grid).unwrap();
    assert_eq!(data.runs.len(), 1);
    assert_eq!(summary.runs[0].samples, 101);
    let bound = drive.speed.powi(2) * 0.32_f64.powi(2) / (8.0 * drive.radius());
    for (k, output) in data.runs[0].outputs.iter().enumerate() {
        let [x, y, _] = drive.pose_at(summary.runs[0].start + k as f64 * 0.1);
        assert!((output[0] - x).hypot(output[1] - y) <= bound + 1e-9);
    }
    // Commands stop at 5.95 s until 8 s: a command gap over 5 steps; the last command stays in
    // force one command period (0.05 s), to 6.0 s, and the poses from 6 s to 8 s are dropped.
    let early: Vec<TimedCommand> = commands
        .iter()
        .copied()
        .filter(|c| c.t <= drive.start_stamp + 5.97 || c.t >= drive.start_stamp + 8.0 - 1e-6)
        .collect();
    let (data, summary) = resample("pose", &cut(0.0, 0.0), "command", &early, &grid).unwrap();
    assert_eq!(data.runs.len(), 2);
    assert_eq!(summary.gaps.len(), 1);
    assert_eq!(summary.gaps[0].stream, "command");
    // Steps whose middle is at most 6.0 s: k = 0..=59, so 61 samples from 0 s to 6 s; then
    // steps from 8 s (middle 8.05 s) to 10 s.
    assert_eq!(summary.runs[0].samples, 61);
    assert_eq!(summary.runs[1].samples, 21);
    assert!(summary.dropped_poses > 0);
}

#[test]
fn commands_are_held_and_read_at_the_middle_of_each_step() {
    let poses: Vec<TimedPose> = (0..=30)
        .map(|k| TimedPose {
            t: k as f64 * 0.1,
            x: k as f64,
            y: 0.0,
            yaw: 0.0,
        })
        .collect();
    // A steering step stamped 3 ms late for the step starting at 1.0 s, and one at 2.07 s.
    let commands = [
        TimedCommand {
            t: 0.0,
            v: 1.0,
            delta: 0.0,
        },
        TimedCommand {
            t: 1.003,
            v: 1.0,
            delta: 0.2,
        },
        TimedCommand {
            t: 2.07,
            v: 1.0,
            delta: -0.1,
        },
    ];
    let grid = ResampleConfig {
        dt: 0.1,
        max_gap_steps: 15,
    };
    let (data, _) = resample("pose", &poses, "command", &commands, &grid).unwrap();
    let deltas: Vec<f64> = data.runs[0].inputs.iter().map(|u| u[1]).collect();
    assert_eq!(deltas[9], 0.0);
    assert_eq!(deltas[10], 0.2);
    // 2.07 is after the middle of the step from 2.0 (2.05), so that step keeps 0.2.
    assert_eq!(deltas[20], 0.2);
    assert_eq!(deltas[21], -0.1);
}

#[test]
fn yaw_is_unwrapped_before_interpolation() {
    let poses = [
        TimedPose {
            t: 0.0,
            x: 0.0,
            y: 0.0,
            yaw: 3.1,
        },
        TimedPose {
            t: 0.2,
            x: 0.0,
            y: 0.0,
            yaw: -3.1,
        },
    ];
    let commands: Vec<TimedCommand> = (0..3)
        .map(|k| TimedCommand {
            t: k as f64 * 0.1,
            v: 0.0,
            delta: 0.0,
        })
        .collect();
    let grid = ResampleConfig {
        dt: 0.1,
        max_gap_steps: 5,
    };
    let (data, _) = resample("pose", &poses, "command", &commands, &grid).unwrap();
    // Halfway from 3.1 to 2 pi - 3.1 is pi, not 0.
    let middle = data.runs[0].outputs[1][2];
    assert!((middle - std::f64::consts::PI).abs() < 1e-12, "{middle}");
}

#[test]
fn a_yaw_rate_at_standstill_holds_the_previous_steering_angle() {
    let mut writer = BagWriter::new(BagCompression::None).unwrap();
    let pose = writer.add_topic("/odom", MessageType::PoseStamped).unwrap();
    let cmd = writer.add_topic("/cmd", MessageType::Twist).unwrap();
    let wheelbase = 2.0;
    for k in 0..=20u64 {
        let t = 1.0 + k as f64 * 0.1;
        writer
            .write(
                pose,
                k * 100_000_000 + 1_000_000_000,
                &encode_pose_stamped(t, 0.0, 0.0, 0.0),
            )
            .unwrap();
        // Moving at 1 m/s with omega = 0.5 until 1.5 s, then stopped with a spurious omega.
        let (speed, omega) = if k < 5 { (1.0, 0.5) } else { (0.0, 0.3) };
        writer
            .write(
                cmd,
                k * 100_000_000 + 1_000_000_000,
                &encode_twist(speed, omega),
            )
            .unwrap();
    }
    let bytes = writer.finish().unwrap();
    let config = BagImportConfig {
        twist_angular: TwistAngular::YawRate,
        wheelbase: Some(wheelbase),
        ..config(0.1)
    };
    let import = import_mcap(&bytes, &config).unwrap();
    let moving = (wheelbase * 0.5_f64 / 1.0).atan();
    for (k, input) in import.dataset.runs[0].inputs.iter().enumerate() {
        assert!((input[1] - moving).abs() < 1e-12, "step {k}: {}", input[1]);
    }
}

// ---------------------------------------------------------------- bad input

fn small_bag() -> Vec<u8> {
    let drive = CircleDrive {
        duration: 2.0,
        ..fixture_drive()
    };
    circle_bag(
        &drive,
        MessageType::Odometry,
        MessageType::AckermannDriveStamped,
        TwistAngular::SteeringAngle,
        BagCompression::Zstd,
    )
    .unwrap()
}

#[test]
fn a_missing_topic_names_the_topics_there_are() {
    let result = import_mcap(&small_bag(), &BagImportConfig::new("/odom", "/ackermann"));
    match result {
        Err(RecordingError::MissingTopic { topic, available }) => {
            assert_eq!(topic, "/ackermann");
            assert!(available.contains("/cmd (ackermann_msgs/msg/AckermannDriveStamped)"));
        }
        other => panic!("expected MissingTopic, got {other:?}"),
    }
}

#[test]
fn an_unknown_message_type_or_encoding_is_refused() {
    let mut writer = BagWriter::new(BagCompression::None).unwrap();
    let imu = writer
        .add_topic_named("/odom", "sensor_msgs/msg/Imu", "", "cdr")
        .unwrap();
    writer.write(imu, 1, &[0, 1, 0, 0]).unwrap();
    let bytes = writer.finish().unwrap();
    let result = import_mcap(&bytes, &config(0.1));
    assert!(
        matches!(&result, Err(RecordingError::UnknownMessageType { message_type, role: "pose", .. }) if message_type == "sensor_msgs/msg/Imu"),
        "{result:?}"
    );
    // Topics swapped: whichever comes first in the file is the wrong role for its type.
    let swapped = import_mcap(&small_bag(), &BagImportConfig::new("/cmd", "/odom"));
    assert!(
        matches!(&swapped, Err(RecordingError::UnknownMessageType { role: "command", message_type, .. }) if message_type == "nav_msgs/msg/Odometry")
            || matches!(&swapped, Err(RecordingError::UnknownMessageType { role: "pose", message_type, .. }) if message_type == "ackermann_msgs/msg/AckermannDriveStamped"),
        "{swapped:?}"
    );
    let mut writer = BagWriter::new(BagCompression::None).unwrap();
    let json = writer
        .add_topic_named("/odom", "nav_msgs/msg/Odometry", "", "json")
        .unwrap();
    writer.write(json, 1, b"{}").unwrap();
    let result = import_mcap(&writer.finish().unwrap(), &config(0.1));
    assert!(
        matches!(result, Err(RecordingError::UnknownEncoding { .. })),
        "{result:?}"
    );
}

/// A bag of PoseStamped on /odom and Ackermann on /cmd from explicit stamps and poses.
fn bag_of(poses: &[(f64, f64)], command_stamps: &[f64]) -> Vec<u8> {
    let mut writer = BagWriter::new(BagCompression::Zstd).unwrap();
    let pose = writer.add_topic("/odom", MessageType::PoseStamped).unwrap();
    let cmd = writer
        .add_topic("/cmd", MessageType::AckermannDriveStamped)
        .unwrap();
    for (index, &(t, x)) in poses.iter().enumerate() {
        writer
            .write(
                pose,
                1_000 + index as u64,
                &encode_pose_stamped(t, x, 0.0, 0.0),
            )
            .unwrap();
    }
    for (index, &t) in command_stamps.iter().enumerate() {
        writer
            .write(cmd, 1_000 + index as u64, &encode_ackermann(t, 1.0, 0.0))
            .unwrap();
    }
    writer.finish().unwrap()
}

#[test]
fn stamps_going_backwards_name_the_topic_and_sample() {
    let bytes = bag_of(
        &[(10.0, 0.0), (10.1, 0.1), (10.05, 0.2), (10.3, 0.3)],
        &[10.0, 10.1, 10.2],
    );
    match import_mcap(&bytes, &config(0.1)) {
        Err(RecordingError::StampsBackwards {
            stream,
            index,
            stamp,
            previous,
        }) => {
            assert_eq!((stream.as_str(), index), ("/odom", 2));
            assert!((stamp - 10.05).abs() < 1e-6 && (previous - 10.1).abs() < 1e-6);
        }
        other => panic!("expected StampsBackwards, got {other:?}"),
    }
}

#[test]
fn nan_in_a_message_is_a_typed_error() {
    let bytes = bag_of(&[(10.0, 0.0), (10.1, f64::NAN), (10.2, 0.2)], &[10.0]);
    let result = import_mcap(&bytes, &config(0.1));
    assert!(
        matches!(&result, Err(RecordingError::NonFinite { stream, index: 1, field: "x", .. }) if stream == "/odom"),
        "{result:?}"
    );
    let text = "t,x,y,yaw,v,delta\n0,0,0,0,1,0\n0.1,NaN,0,0,1,0\n";
    let result = import_csv(
        text.as_bytes(),
        &ColumnMapping::default(),
        &ResampleConfig::default(),
    );
    assert!(
        matches!(&result, Err(RecordingError::CsvNonFinite { line: 3, column, key: "x", .. }) if column == "x"),
        "{result:?}"
    );
    // A zero quaternion has no yaw.
    let mut writer = BagWriter::new(BagCompression::None).unwrap();
    let pose = writer.add_topic("/odom", MessageType::PoseStamped).unwrap();
    let mut zero = CdrWriter::new();
    zero.header(1.0, "map");
    for _ in 0..7 {
        zero.f64(0.0);
    }
    writer.write(pose, 1, &zero.finish()).unwrap();
    let result = import_mcap(&writer.finish().unwrap(), &config(0.1));
    assert!(
        matches!(result, Err(RecordingError::ZeroQuaternion { .. })),
        "{result:?}"
    );
}

#[test]
fn empty_truncated_and_foreign_files_are_typed_errors() {
    let mut writer = BagWriter::new(BagCompression::Zstd).unwrap();
    writer.add_topic("/odom", MessageType::Odometry).unwrap();
    let empty = import_mcap(&writer.finish().unwrap(), &config(0.1));
    assert!(
        matches!(empty, Err(RecordingError::Empty { .. })),
        "{empty:?}"
    );

    let bag = fixture("circle_odometry_ackermann.mcap");
    for cut in [9, bag.len() / 2, bag.len() - 3] {
        let result = import_mcap(&bag[..cut], &config(0.1));
        assert!(
            matches!(result, Err(RecordingError::Truncated { .. })),
            "cut at {cut}: {result:?}"
        );
    }
    let csv = fixture("circle_logger.csv");
    for bytes in [&csv[..], &[][..], &bag[..5]] {
        let result = import_mcap(bytes, &config(0.1));
        assert!(
            matches!(result, Err(RecordingError::NotMcap { .. })),
            "{result:?}"
        );
    }
    // A message cut inside its CDR body.
    let mut writer = BagWriter::new(BagCompression::None).unwrap();
    let pose = writer.add_topic("/odom", MessageType::PoseStamped).unwrap();
    let short = encode_pose_stamped(1.0, 0.0, 0.0, 0.0);
    writer.write(pose, 1, &short[..30]).unwrap();
    let result = import_mcap(&writer.finish().unwrap(), &config(0.1));
    assert!(
        matches!(
            result,
            Err(RecordingError::MalformedMessage { index: 0, .. })
        ),
        "{result:?}"
    );
}

#[test]
fn malformed_csv_and_mappings_are_typed_errors() {
    let grid = ResampleConfig::default();
    let default = ColumnMapping::default();
    type IsExpected = fn(&RecordingError) -> bool;
    let cases: [(&str, IsExpected); 6] = [
        ("t,x,y,yaw,v,delta\n0,0,0,0,1\n", |e| {
            matches!(e, RecordingError::Csv { line: 2, .. })
        }),
        ("t,x,y,yaw,v\n0,0,0,0,1\n", |e| {
            matches!(e, RecordingError::MissingColumn { key: "delta", .. })
        }),
        // A logger's battery column also named `v`: which one is the speed cannot be told.
        ("t,x,y,yaw,v,v,delta\n0,0,0,0,1,24.0,0\n", |e| {
            matches!(e, RecordingError::RepeatedColumn { key: "v", .. })
        }),
        ("t,x,y,yaw,v,delta\n0,0,zero,0,1,0\n", |e| {
            matches!(e, RecordingError::MalformedNumber { line: 2, .. })
        }),
        ("", |e| matches!(e, RecordingError::Empty { .. })),
        ("t,x,y,yaw,v,delta\n", |e| {
            matches!(e, RecordingError::Empty { .. })
        }),
    ];
    for (text, expected) in cases {
        let result = import_csv(text.as_bytes(), &default, &grid);
        match result {
            Err(error) => assert!(expected(&error), "{text:?}: {error:?}"),
            Ok(_) => panic!("{text:?} was accepted"),
        }
    }
    let backwards = "t,x,y,yaw,v,delta\n0,0,0,0,1,0\n0.1,0,0,0,1,0\n0.05,0,0,0,1,0\n";
    let result = import_csv(backwards.as_bytes(), &default, &grid);
    assert!(
        matches!(
            result,
            Err(RecordingError::CsvStampsBackwards { line: 4, .. })
        ),
        "{result:?}"
    );

    let unknown = ColumnMapping::parse("t=stamp,heading=yaw_deg");
    assert!(
        matches!(&unknown, Err(RecordingError::UnknownMappingKey { key }) if key == "heading"),
        "{unknown:?}"
    );
    for bad in ["t", "t=", "t=a,t=b", "x=y"] {
        let result = ColumnMapping::parse(bad);
        assert!(
            matches!(result, Err(RecordingError::BadMapping { .. })),
            "{bad:?}: {result:?}"
        );
    }
}

#[test]
fn bad_settings_and_too_short_recordings_are_typed_errors() {
    let bag = small_bag();
    for dt in [0.0, -0.1, f64::NAN] {
        let result = import_mcap(&bag, &config(dt));
        assert!(
            matches!(
                result,
                Err(RecordingError::InvalidSetting { name: "dt", .. })
            ),
            "{result:?}"
        );
    }
    let result = import_mcap(
        &bag,
        &BagImportConfig {
            wheelbase: Some(-1.0),
            ..config(0.1)
        },
    );
    assert!(matches!(
        result,
        Err(RecordingError::InvalidSetting {
            name: "wheelbase",
            ..
        })
    ));
    // A 2 s recording on a 5 s grid has no step.
    let result = import_mcap(&bag, &config(5.0));
    assert!(
        matches!(result, Err(RecordingError::NoRuns { .. })),
        "{result:?}"
    );
}

/// A small deterministic generator for the mutation test (xorshift64*), so the test needs no
/// random-number crate and every run mutates the same way.
struct Mutator(u64);

impl Mutator {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }

    /// `bag` with one of: up to four bytes flipped, a truncation, up to 16 random bytes
    /// inserted, or up to 16 bytes deleted.
    fn mutate(&mut self, bag: &[u8]) -> Vec<u8> {
        let mut bytes = bag.to_vec();
        match self.below(4) {
            0 => {
                for _ in 0..=self.below(4) {
                    let at = self.below(bytes.len());
                    bytes[at] ^= (1 + self.below(255)) as u8;
                }
            }
            1 => bytes.truncate(self.below(bytes.len())),
            2 => {
                let at = self.below(bytes.len());
                let inserted: Vec<u8> = (0..=self.below(16)).map(|_| self.next() as u8).collect();
                bytes.splice(at..at, inserted);
            }
            _ => {
                let at = self.below(bytes.len());
                let end = (at + 1 + self.below(16)).min(bytes.len());
                bytes.drain(at..end);
            }
        }
        bytes
    }
}

#[test]
fn ten_thousand_damaged_bags_are_refused_or_read_as_the_original() {
    // A damaged length field used to make the mcap reader allocate what the file declared (a
    // capacity-overflow panic or an aborted allocation) and a flipped message byte was imported
    // as data; now every chunk's CRC and every record length is checked first.
    let mut mutator = Mutator(0x9e37_79b9_7f4a_7c15);
    let mut refused = 0;
    for compression in [BagCompression::Zstd, BagCompression::None] {
        let drive = CircleDrive {
            duration: 1.0,
            ..fixture_drive()
        };
        let bag = circle_bag(
            &drive,
            MessageType::Odometry,
            MessageType::AckermannDriveStamped,
            TwistAngular::SteeringAngle,
            compression,
        )
        .unwrap();
        let original = import_mcap(&bag, &config(0.1)).unwrap();
        for _ in 0..5_000 {
            let damaged = mutator.mutate(&bag);
            match import_mcap(&damaged, &config(0.1)) {
                Ok(import) => assert_eq!(
                    import.dataset, original.dataset,
                    "a damaged bag was read as other data"
                ),
                Err(_) => refused += 1,
            }
        }
    }
    // Most damage is refused; what is read (a byte of the summary or of padding) is the original.
    assert!(refused > 9_000, "only {refused} of 10,000 refused");
}

// ---------------------------------------------------------------- grid size

/// The message of `result`'s error, asserting it is the setting `dt` refused.
fn refused_dt<T: std::fmt::Debug>(result: Result<T, RecordingError>) -> String {
    match result {
        Err(error @ RecordingError::InvalidSetting { name: "dt", .. }) => error.to_string(),
        other => panic!("expected dt refused, got {other:?}"),
    }
}

fn logger_mapping() -> ColumnMapping {
    ColumnMapping::parse("t=stamp, x=pos_x, y=pos_y, yaw=heading, v=speed, delta=steer").unwrap()
}

#[test]
fn a_dt_finer_than_the_stamps_carry_is_refused_naming_dt() {
    // 1e-300 overflowed `steps + 1` in the resampler, 1e-20 aborted allocating, 1e-15 grew to
    // 24 GB, and 1e-12 read the logger CSV as 500 runs: every pose spacing was a gap, and the
    // 1 ns time tolerance gave each lone pose some 1000 steps. At a 2025 stamp an f64
    // resolves 0.4 us, so the least dt is 40 us.
    let bag = fixture("circle_odometry_ackermann.mcap");
    let csv = fixture("circle_logger.csv");
    for dt in [1e-300, 1e-20, 1e-15, 1e-12, 1e-6, 3e-5] {
        let message = refused_dt(import_mcap(&bag, &config(dt)));
        assert!(message.contains("dt = "), "{message}");
        assert!(message.contains("finer than the stamps"), "{message}");
        let grid = ResampleConfig {
            dt,
            max_gap_steps: 5,
        };
        refused_dt(import_csv(csv.as_slice(), &logger_mapping(), &grid));
    }
    // Near t = 0 the 1 ns tolerance bounds the resolution: a step of 100 ns at least.
    let poses = [0.0, 1.0].map(|t| TimedPose {
        t,
        x: t,
        y: 0.0,
        yaw: 0.0,
    });
    let commands = [TimedCommand {
        t: 0.0,
        v: 1.0,
        delta: 0.0,
    }];
    let grid = ResampleConfig {
        dt: 5e-8,
        max_gap_steps: 5,
    };
    refused_dt(resample("pose", &poses, "command", &commands, &grid));
}

#[test]
fn an_ordinary_fine_dt_still_resamples() {
    // 1 kHz is as fine as a car-like robot's control goes: 25 times the floor at a 2025 stamp
    // (gaps over 100 steps, so that 50 Hz poses and 20 Hz commands are bridged).
    let drive = fixture_drive();
    let config = BagImportConfig {
        resample: ResampleConfig {
            dt: 0.001,
            max_gap_steps: 100,
        },
        ..config(0.001)
    };
    let import = import_mcap(&fixture("circle_odometry_ackermann.mcap"), &config).unwrap();
    assert_eq!(import.dataset.runs.len(), 1);
    let samples = import.report.samples();
    assert!((9_990..=10_001).contains(&samples), "{samples} samples");
    // Grid times near 1.765e9 s are rounded to 0.24 us, which the 0.25 rad/s turn makes
    // 6e-8 rad of yaw: 0.02 % of this step, within the 1 % the floor on dt allows.
    let span = import.report.resample.runs[0];
    for (k, output) in import.dataset.runs[0].outputs.iter().enumerate() {
        let yaw = drive.pose_at(span.start + k as f64 * 0.001)[2];
        assert!((output[2] - yaw).abs() < 1e-6, "step {k}: {}", output[2]);
    }
}

/// Poses `(t, x = t)` and commands at `stamps`, on a grid of `dt` bridging any spacing up to
/// `max_gap_steps` steps.
fn grid_of(
    stamps: &[f64],
    dt: f64,
    max_gap_steps: usize,
) -> Result<(tracking_core::Dataset, recording::ResampleSummary), RecordingError> {
    let poses: Vec<TimedPose> = stamps
        .iter()
        .map(|&t| TimedPose {
            t,
            x: t,
            y: 0.0,
            yaw: 0.0,
        })
        .collect();
    let commands: Vec<TimedCommand> = stamps
        .iter()
        .map(|&t| TimedCommand {
            t,
            v: 1.0,
            delta: 0.0,
        })
        .collect();
    let config = ResampleConfig { dt, max_gap_steps };
    resample("pose", &poses, "command", &commands, &config)
}

#[test]
fn a_grid_of_too_many_steps_is_refused_naming_dt_before_it_is_allocated() {
    // A span that is not finite (stamps of opposite sign near f64::MAX): no step count.
    let message = refused_dt(grid_of(&[-1.5e308, 1.5e308], 1e300, usize::MAX));
    assert!(message.contains("1000000 grid steps"), "{message}");
    // One stretch of 2,000,000 steps: twice what a run takes.
    let message = refused_dt(grid_of(&[0.0, 2e5], 0.1, 10_000_000));
    assert!(message.contains("1000000 grid steps"), "{message}");
    assert!(message.contains("dt = 0.1"), "{message}");
    // Eleven stretches of 1,000,000 steps each, split by gaps: 11,000,000 in all (this used
    // to allocate some 2 GB).
    let stamps: Vec<f64> = (0..11)
        .flat_map(|k| {
            let start = k as f64 * 3e5;
            [start, start + 1e5]
        })
        .collect();
    let message = refused_dt(grid_of(&stamps, 0.1, 1_000_001));
    assert!(message.contains("10000000 grid steps in all"), "{message}");
}

#[test]
fn a_long_stretch_within_the_caps_still_resamples() {
    // Two poses 10,000 s apart bridged by the gap rule: 100,000 steps, one run.
    let (dataset, summary) = grid_of(&[0.0, 1e4], 0.1, 200_000).unwrap();
    assert_eq!(dataset.runs.len(), 1);
    assert_eq!(summary.runs[0].samples, 100_001);
    let last = dataset.runs[0].outputs.last().unwrap();
    assert!((last[0] - 1e4).abs() < 1e-6, "{last:?}");
}

// ---------------------------------------------------------------- bad input, reviewed

/// Start offset and opcode of every top-level record of an MCAP file, read from the record
/// framing (opcode `u8`, length `u64` little endian, body) after the opening magic, up to and
/// including the footer.
fn top_level_records(bytes: &[u8]) -> Vec<(usize, u8)> {
    let mut records = Vec::new();
    let mut start = 8;
    while start + 9 <= bytes.len() {
        let opcode = bytes[start];
        let length = u64::from_le_bytes(bytes[start + 1..start + 9].try_into().unwrap());
        records.push((start, opcode));
        if opcode == 0x02 {
            break;
        }
        start += 9 + length as usize;
    }
    records
}

#[test]
fn a_bag_cut_between_two_records_is_said_to_lack_its_footer() {
    // A recorder killed before it closes the bag leaves whole records and no footer; this was
    // reported as a file that "ended in the middle of a record".
    for bag in [small_bag(), fixture("circle_odometry_ackermann.mcap")] {
        let records = top_level_records(&bag);
        let footer = records.last().copied().unwrap();
        assert_eq!(footer.1, 0x02, "the last record read is the footer");
        assert!(records.len() > 3, "{records:?}");
        for &(start, opcode) in &records {
            let result = import_mcap(&bag[..start], &config(0.1));
            let message = match result {
                Err(error @ RecordingError::Truncated { .. }) => error.to_string(),
                other => panic!("cut before record {opcode:#04x} at {start}: {other:?}"),
            };
            assert!(message.contains("without its footer"), "{message}");
            assert!(message.contains(&format!("byte {start}")), "{message}");
            assert!(message.contains("not closed"), "{message}");
            assert!(!message.contains('\n'), "one line: {message}");
        }
        // Cut after the footer record, before the closing magic.
        let end = bag.len() - 8;
        let message = match import_mcap(&bag[..end], &config(0.1)) {
            Err(error @ RecordingError::Truncated { .. }) => error.to_string(),
            other => panic!("cut before the closing magic: {other:?}"),
        };
        assert!(message.contains("closing magic"), "{message}");
        assert!(message.contains(&format!("byte {end}")), "{message}");
        // Every other cut keeps the reader's message: inside a record's framing or body, or
        // inside the closing magic.
        let inside: Vec<usize> = records
            .iter()
            .flat_map(|&(start, _)| [start + 1, start + 9, start + 12])
            .chain([bag.len() - 3])
            .collect();
        for cut in inside {
            match import_mcap(&bag[..cut], &config(0.1)) {
                Err(error @ RecordingError::Truncated { .. }) => {
                    let message = error.to_string();
                    assert!(!message.contains("footer"), "cut at {cut}: {message}");
                }
                other => panic!("cut at {cut}: {other:?}"),
            }
        }
        // The whole file still reads.
        import_mcap(&bag, &config(0.1)).unwrap();
    }
}

/// A PoseStamped at the origin whose header stamp is `sec`, `nanosec` as written.
fn pose_stamped_with_stamp(sec: i32, nanosec: u32) -> Vec<u8> {
    let mut writer = CdrWriter::new();
    writer.i32(sec).u32(nanosec).string("map");
    for value in [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0] {
        writer.f64(value);
    }
    writer.finish()
}

#[test]
fn a_header_nanosec_of_a_second_or_more_is_refused_naming_the_field() {
    // A builtin_interfaces/Time has nanosec < 1e9; 2e9 used to be carried into the seconds.
    let valid = decode_pose(
        MessageType::PoseStamped,
        &pose_stamped_with_stamp(3, 999_999_999),
    )
    .unwrap();
    assert_eq!(valid.stamp, Some(3.0 + 999_999_999e-9));
    for nanosec in [1_000_000_000, 2_000_000_000, u32::MAX] {
        let result = decode_pose(
            MessageType::PoseStamped,
            &pose_stamped_with_stamp(3, nanosec),
        );
        let message = match result {
            Err(error @ RecordingError::MalformedCdr { .. }) => error.to_string(),
            other => panic!("nanosec {nanosec}: {other:?}"),
        };
        assert!(message.contains("header.stamp.nanosec"), "{message}");
        assert!(message.contains(&nanosec.to_string()), "{message}");
    }
    // The same for a command with a header.
    let mut ackermann = CdrWriter::new();
    ackermann.i32(3).u32(2_000_000_000).string("base_link");
    for value in [0.0f32; 5] {
        ackermann.f32(value);
    }
    let result = decode_command(MessageType::AckermannDriveStamped, &ackermann.finish());
    assert!(
        matches!(result, Err(RecordingError::MalformedCdr { .. })),
        "{result:?}"
    );

    // In a bag, the error names the topic and the message's index.
    let mut writer = BagWriter::new(BagCompression::None).unwrap();
    let pose = writer.add_topic("/odom", MessageType::PoseStamped).unwrap();
    writer
        .write(pose, 1, &pose_stamped_with_stamp(1, 0))
        .unwrap();
    writer
        .write(pose, 2, &pose_stamped_with_stamp(1, 100_000_000))
        .unwrap();
    writer
        .write(pose, 3, &pose_stamped_with_stamp(1, 2_000_000_000))
        .unwrap();
    let result = import_mcap(&writer.finish().unwrap(), &config(0.1));
    match result {
        Err(error @ RecordingError::MalformedMessage { index: 2, .. }) => {
            let message = error.to_string();
            assert!(message.contains("\"/odom\""), "{message}");
            assert!(message.contains("header.stamp.nanosec"), "{message}");
            assert!(!message.contains('\n'), "one line: {message}");
        }
        other => panic!("{other:?}"),
    }
}

// ---------------------------------------------------------------- import review: messages

/// The one-line message of `result`'s error.
fn message<T: std::fmt::Debug>(result: Result<T, RecordingError>) -> String {
    result.expect_err("the input was accepted").to_string()
}

#[test]
fn a_twist_command_needs_its_reading_said_and_an_ackermann_one_takes_no_twist_option() {
    let drive = fixture_drive();
    let twist = import_mcap(
        &fixture("circle_pose_twist_yaw_rate.mcap"),
        &BagImportConfig {
            twist_angular: TwistAngular::YawRate,
            wheelbase: Some(drive.wheelbase),
            ..config(0.1)
        },
    )
    .unwrap()
    .report
    .command;
    assert_eq!(
        message(check_twist_options(&twist, None, None)),
        "command topic \"/cmd\" is geometry_msgs/msg/Twist, whose angular.z is a yaw rate by ROS \
         convention or a steering angle on some robots: say which with --twist-angular yaw-rate \
         (with --wheelbase) or --twist-angular steering"
    );
    // A wheelbase alone does not say it either.
    assert!(matches!(
        check_twist_options(&twist, None, Some(2.5)),
        Err(RecordingError::TwistReadingUnstated { .. })
    ));
    assert!(check_twist_options(&twist, Some(TwistAngular::YawRate), Some(2.5)).is_ok());
    assert!(check_twist_options(&twist, Some(TwistAngular::SteeringAngle), None).is_ok());
    // A TwistStamped is read the same way.
    let short = CircleDrive {
        duration: 2.0,
        ..drive
    };
    let stamped_bag = circle_bag(
        &short,
        MessageType::Odometry,
        MessageType::TwistStamped,
        TwistAngular::SteeringAngle,
        BagCompression::None,
    )
    .unwrap();
    let stamped = import_mcap(&stamped_bag, &config(0.1))
        .unwrap()
        .report
        .command;
    assert!(
        matches!(check_twist_options(&stamped, None, None), Err(RecordingError::TwistReadingUnstated { message_type, .. }) if message_type == "geometry_msgs/msg/TwistStamped")
    );

    let ackermann = import_mcap(&fixture("circle_odometry_ackermann.mcap"), &config(0.1))
        .unwrap()
        .report
        .command;
    assert!(check_twist_options(&ackermann, None, None).is_ok());
    assert_eq!(
        message(check_twist_options(
            &ackermann,
            Some(TwistAngular::SteeringAngle),
            None
        )),
        "--twist-angular given, but command topic \"/cmd\" is \
         ackermann_msgs/msg/AckermannDriveStamped, whose steering_angle is read as it is: drop \
         --twist-angular"
    );
    for (twist_angular, wheelbase, options) in [
        (None, Some(2.5), "--wheelbase"),
        (
            Some(TwistAngular::YawRate),
            Some(2.5),
            "--twist-angular and --wheelbase",
        ),
    ] {
        let result = check_twist_options(&ackermann, twist_angular, wheelbase);
        assert!(
            matches!(&result, Err(RecordingError::TwistOptionsForAckermann { options: found, .. }) if *found == options),
            "{result:?}"
        );
    }
    // A CSV has no command type to check.
    let csv = import_csv(
        fixture("circle_logger.csv").as_slice(),
        &logger_mapping(),
        &ResampleConfig::default(),
    )
    .unwrap()
    .report
    .command;
    assert!(check_twist_options(&csv, None, Some(2.5)).is_ok());
}

#[test]
fn a_pose_topic_given_as_the_command_topic_names_its_type() {
    // The pose topic is /odom as well: its messages went to the pose side only, and the
    // command side said "empty recording: no command sample in /odom".
    let result = import_mcap(
        &fixture("circle_odometry_ackermann.mcap"),
        &BagImportConfig::new("/odom", "/odom"),
    );
    assert_eq!(
        message(result),
        "topic \"/odom\" has message type \"nav_msgs/msg/Odometry\", which is not a command type \
         (supported: ackermann_msgs/msg/AckermannDriveStamped, geometry_msgs/msg/Twist, \
         geometry_msgs/msg/TwistStamped)"
    );
    // A command topic given as the pose topic too is refused on the pose side.
    let result = import_mcap(
        &fixture("circle_pose_twist_yaw_rate.mcap"),
        &BagImportConfig::new("/cmd", "/cmd"),
    );
    assert!(
        matches!(&result, Err(RecordingError::UnknownMessageType { role: "pose", message_type, .. }) if message_type == "geometry_msgs/msg/Twist"),
        "{result:?}"
    );
}

/// The committed logger CSV with its time column (the first) rewritten by `stamp`.
fn logger_csv_with_stamps(stamp: impl Fn(f64) -> String) -> String {
    let text = String::from_utf8(fixture("circle_logger.csv")).unwrap();
    let mut lines = text.lines();
    let mut out = format!("{}\n", lines.next().unwrap());
    for line in lines {
        let (t, rest) = line.split_once(',').unwrap();
        out.push_str(&format!("{},{rest}\n", stamp(t.parse().unwrap())));
    }
    out
}

#[test]
fn a_csv_time_column_in_milliseconds_or_nanoseconds_is_named() {
    let grid = ResampleConfig::default();
    let start = fixture_drive().start_stamp;
    // Milliseconds since the start: every 20 ms step is a gap of 200 grid steps.
    let millis = logger_csv_with_stamps(|t| format!("{:.0}", (t - start) * 1e3));
    let result = import_csv(millis.as_bytes(), &logger_mapping(), &grid);
    let text = message(result);
    assert!(text.starts_with("no run left after resampling: "), "{text}");
    assert!(
        text.ends_with(
            "; hint: the time column's median step is 20, 200 grid steps: are the stamps \
             milliseconds? the time column must be in seconds"
        ),
        "{text}"
    );
    // Epoch nanoseconds: a 0.1 s grid is finer than stamps near 1.8e18 can carry.
    let nanos = logger_csv_with_stamps(|t| format!("{:.0}", t * 1e9));
    let result = import_csv(nanos.as_bytes(), &logger_mapping(), &grid);
    assert!(
        matches!(&result, Err(RecordingError::CsvTimeUnit { error, .. }) if matches!(**error, RecordingError::InvalidSetting { name: "dt", .. })),
        "{result:?}"
    );
    let text = message(result);
    assert!(
        text.ends_with(
            "; hint: the time column's median step is 2e7, 2e8 grid steps: are the stamps \
             nanoseconds? the time column must be in seconds"
        ),
        "{text}"
    );
    // One row has no step: its size says epoch nanoseconds.
    let single = "t,x,y,yaw,v,delta\n1765000000000000000,0,0,0,1,0\n";
    let text = message(import_csv(
        single.as_bytes(),
        &ColumnMapping::default(),
        &grid,
    ));
    assert!(
        text.ends_with(
            "; hint: the stamps reach 1.8e18: are they nanoseconds since the epoch? the time \
             column must be in seconds"
        ),
        "{text}"
    );
    // Seconds that the grid refuses get no hint: too fine a dt, too short a file.
    for (text, dt) in [
        (fixture("circle_logger.csv"), 3e-5),
        (fixture("circle_logger.csv"), 20.0),
    ] {
        let grid = ResampleConfig {
            dt,
            max_gap_steps: 5,
        };
        let result = import_csv(text.as_slice(), &logger_mapping(), &grid);
        assert!(
            matches!(
                result,
                Err(RecordingError::InvalidSetting { name: "dt", .. }
                    | RecordingError::NoRuns { .. })
            ),
            "dt {dt}: {result:?}"
        );
    }
}

#[test]
fn a_csv_header_that_is_not_the_columns_is_shown_as_read() {
    let logger = String::from_utf8(fixture("circle_logger.csv")).unwrap();
    let grid = ResampleConfig::default();
    let commented = format!("# logger v2\n{logger}");
    assert_eq!(
        message(import_csv(commented.as_bytes(), &logger_mapping(), &grid)),
        "csv: column \"stamp\" (mapped to t) is not in the header, which reads 1 field: \
         \"# logger v2\" (a comment line? the header must be the file's first line)"
    );
    let semicolons = logger.replace(',', ";");
    assert_eq!(
        message(import_csv(semicolons.as_bytes(), &logger_mapping(), &grid)),
        "csv: column \"stamp\" (mapped to t) is not in the header, which reads 1 field: \
         \"stamp;pos_x;pos_y;heading;battery;speed;\"... (separated by ';'? the fields must be \
         separated by commas)"
    );
    // A wide header shows its first eight fields, each cut at 40 characters.
    let long = "a".repeat(50);
    let wide = format!("{long},b,c,d,e,f,g,h,i,j\n1,2,3,4,5,6,7,8,9,10\n");
    let text = message(import_csv(
        wide.as_bytes(),
        &ColumnMapping::default(),
        &grid,
    ));
    assert!(
        text.ends_with(&format!(
            "which reads 10 fields: \"{}\"..., \"b\", \"c\", \"d\", \"e\", \"f\", \"g\", \"h\", and 2 more",
            "a".repeat(40)
        )),
        "{text}"
    );
}

#[test]
fn a_nan_or_backwards_stamp_in_a_csv_names_its_file_line() {
    let logger = String::from_utf8(fixture("circle_logger.csv")).unwrap();
    let grid = ResampleConfig::default();
    // `line` (from 1, the header) with its field `field` (from 0) replaced by `value`.
    let with_field = |line: usize, field: usize, value: &str| {
        let mut lines: Vec<String> = logger.lines().map(str::to_owned).collect();
        let mut fields: Vec<&str> = lines[line - 1].split(',').collect();
        fields[field] = value;
        lines[line - 1] = fields.join(",");
        lines.join("\n") + "\n"
    };
    let cases = [
        // The 99th data row: the review's "sample 98" of the pose stream.
        (
            with_field(100, 1, "NaN"),
            "csv line 100, column \"pos_x\": non-finite x = NaN",
        ),
        (
            with_field(50, 6, "inf"),
            "csv line 50, column \"steer\": non-finite delta = inf",
        ),
        (
            with_field(10, 0, "-inf"),
            "csv line 10, column \"stamp\": non-finite t = -inf",
        ),
        (
            with_field(20, 0, "1765000000"),
            "csv line 20, column \"stamp\": stamp 1765000000 s is before an earlier row's \
             1765000000.3411012 s (stamps must not go backwards)",
        ),
    ];
    for (text, expected) in cases {
        assert_eq!(
            message(import_csv(text.as_bytes(), &logger_mapping(), &grid)),
            expected
        );
    }
}
