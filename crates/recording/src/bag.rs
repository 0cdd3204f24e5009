//! rosbag2 MCAP import: the pose and command topics of a bag, decoded from CDR and resampled.

use crate::cdr::{COMMAND_TYPES, MessageType, POSE_TYPES, Turn, decode_command, decode_pose};
use crate::cdr::{PoseMessage, yaw_from_quaternion};
use crate::error::{RecordingError, positive_finite};
use crate::report::{ImportReport, StampSource, StreamReport, TopicCount};
use crate::resample::{ResampleConfig, TimedCommand, TimedPose, resample};
use std::collections::BTreeMap;
use tracking_core::Dataset;

/// The MCAP magic that opens (and closes) every file.
pub const MCAP_MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// What a Twist's `angular.z` means. ROS means a yaw rate; some Ackermann robots send the
/// steering angle in it. The default (and [`BagImportConfig::new`]'s) is the steering angle,
/// which reads a yaw-rate Twist wrongly without a word: a caller whose user did not say
/// which should refuse a Twist topic ([`check_twist_options`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TwistAngular {
    /// The steering angle itself, rad (common for Ackermann robots driven by a Twist).
    #[default]
    SteeringAngle,
    /// A yaw rate, rad/s, turned into `delta = atan(L omega / v)` (the kinematic bicycle's
    /// `omega = v tan(delta) / L`) with the wheelbase `L`.
    YawRate,
}

/// Settings of a bag import.
#[derive(Debug, Clone, PartialEq)]
pub struct BagImportConfig {
    /// Topic of the pose (Odometry or PoseStamped).
    pub pose_topic: String,
    /// Topic of the command (AckermannDriveStamped, Twist or TwistStamped).
    pub command_topic: String,
    /// What a Twist's `angular.z` means (ignored for Ackermann commands).
    pub twist_angular: TwistAngular,
    /// Wheelbase `L`, m, needed for [`TwistAngular::YawRate`].
    pub wheelbase: Option<f64>,
    /// Below this speed (m/s) a yaw rate says nothing about the steering angle, and the
    /// previous angle is held (0 before the first). Default 0.05 m/s.
    pub min_speed: f64,
    /// Grid and gap rule.
    pub resample: ResampleConfig,
}

impl BagImportConfig {
    /// Settings for two topics, with the defaults for the rest.
    pub fn new(pose_topic: &str, command_topic: &str) -> Self {
        Self {
            pose_topic: pose_topic.to_owned(),
            command_topic: command_topic.to_owned(),
            twist_angular: TwistAngular::default(),
            wheelbase: None,
            min_speed: 0.05,
            resample: ResampleConfig::default(),
        }
    }

    /// Checks the settings.
    ///
    /// # Errors
    /// [`RecordingError::InvalidSetting`] for a non-positive wheelbase, negative minimum speed
    /// or a bad grid.
    pub fn validate(&self) -> Result<(), RecordingError> {
        self.resample.validate()?;
        if let Some(wheelbase) = self.wheelbase {
            positive_finite("wheelbase", wheelbase)?;
        }
        if !(self.min_speed.is_finite() && self.min_speed >= 0.0) {
            return Err(RecordingError::InvalidSetting {
                name: "min_speed",
                value: self.min_speed,
                reason: "must be non-negative and finite",
            });
        }
        Ok(())
    }
}

/// An imported recording: the data set (outputs `(x, y, yaw)`, inputs `(v, delta)`) and the
/// report of what was read.
#[derive(Debug, Clone, PartialEq)]
pub struct Import {
    /// The resampled runs.
    pub dataset: Dataset,
    /// What was read and produced.
    pub report: ImportReport,
}

/// Messages of one selected topic.
struct Selected<T> {
    message_type: Option<MessageType>,
    samples: Vec<T>,
    header_stamps: usize,
}

impl<T> Selected<T> {
    fn new() -> Self {
        Self {
            message_type: None,
            samples: Vec::new(),
            header_stamps: 0,
        }
    }

    /// Decodes the `index`-th message of the topic (`index` = samples so far) with `decode`,
    /// the topic's type fixed by its channel at the first message, and counts a header
    /// stamp; returns the decoded message and its time (the header stamp, else `log_time`).
    fn decode<M>(
        &mut self,
        channel: &mcap::Channel<'_>,
        role: &'static str,
        data: &[u8],
        log_time: f64,
        decode: fn(MessageType, &[u8]) -> Result<M, RecordingError>,
        stamp: fn(&M) -> Option<f64>,
    ) -> Result<(M, f64), RecordingError> {
        let message_type = match self.message_type {
            Some(message_type) => message_type,
            None => *self.message_type.insert(channel_type(channel, role)?),
        };
        let decoded =
            decode(message_type, data).map_err(|error| RecordingError::MalformedMessage {
                topic: channel.topic.clone(),
                index: self.samples.len(),
                reason: error.to_string(),
            })?;
        let header_stamp = stamp(&decoded);
        self.header_stamps += usize::from(header_stamp.is_some());
        Ok((decoded, header_stamp.unwrap_or(log_time)))
    }

    fn stamp_source(&self) -> StampSource {
        if self.header_stamps == self.samples.len() {
            StampSource::Header
        } else if self.header_stamps == 0 {
            StampSource::LogTime
        } else {
            StampSource::Mixed
        }
    }
}

/// The message type of a channel for a role, or the error naming it.
fn channel_type(
    channel: &mcap::Channel<'_>,
    role: &'static str,
) -> Result<MessageType, RecordingError> {
    if channel.message_encoding != "cdr" {
        return Err(RecordingError::UnknownEncoding {
            topic: channel.topic.clone(),
            encoding: channel.message_encoding.clone(),
        });
    }
    let name = channel
        .schema
        .as_ref()
        .map_or(String::new(), |s| s.name.clone());
    let (supported, fits): (&'static str, fn(MessageType) -> bool) = if role == "pose" {
        (POSE_TYPES, MessageType::is_pose)
    } else {
        (COMMAND_TYPES, MessageType::is_command)
    };
    match MessageType::from_name(&name) {
        Some(message_type) if fits(message_type) => Ok(message_type),
        _ => Err(RecordingError::UnknownMessageType {
            topic: channel.topic.clone(),
            message_type: name,
            role,
            supported,
        }),
    }
}

/// A pose message as a sample, with the quaternion checked.
fn pose_sample(
    topic: &str,
    index: usize,
    message: PoseMessage,
    t: f64,
) -> Result<TimedPose, RecordingError> {
    let [x, y, z, w] = message.orientation;
    for (field, value) in [
        ("orientation.x", x),
        ("orientation.y", y),
        ("orientation.z", z),
        ("orientation.w", w),
    ] {
        if !value.is_finite() {
            return Err(RecordingError::NonFinite {
                stream: topic.to_owned(),
                index,
                field,
                value,
            });
        }
    }
    if x * x + y * y + z * z + w * w < 1e-12 {
        return Err(RecordingError::ZeroQuaternion {
            stream: topic.to_owned(),
            index,
            x,
            y,
            z,
            w,
        });
    }
    Ok(TimedPose {
        t,
        x: message.x,
        y: message.y,
        yaw: yaw_from_quaternion(message.orientation),
    })
}

/// Every topic of a bag counted, and the messages of the two selected topics decoded.
struct SelectedStreams {
    topics: BTreeMap<String, TopicCount>,
    poses: Selected<TimedPose>,
    commands: Selected<(f64, f64, Turn)>,
}

impl SelectedStreams {
    /// Counts `message` under its topic and decodes it when its topic is selected.
    fn take(
        &mut self,
        message: &mcap::Message<'_>,
        config: &BagImportConfig,
    ) -> Result<(), RecordingError> {
        let channel = &message.channel;
        let entry = self
            .topics
            .entry(channel.topic.clone())
            .or_insert_with(|| TopicCount {
                topic: channel.topic.clone(),
                message_type: channel
                    .schema
                    .as_ref()
                    .map_or(String::new(), |s| s.name.clone()),
                messages: 0,
            });
        entry.messages += 1;
        let log_time = message.log_time as f64 * 1e-9;
        if channel.topic == config.pose_topic {
            let index = self.poses.samples.len();
            let (decoded, t) =
                self.poses
                    .decode(channel, "pose", &message.data, log_time, decode_pose, |m| {
                        m.stamp
                    })?;
            let sample = pose_sample(&channel.topic, index, decoded, t)?;
            self.poses.samples.push(sample);
        }
        // Not `else`: a topic given as both pose and command is decoded for each role, so that
        // the role its type does not fit is refused naming the type (with `else` the command
        // side saw no message and said only that it had no sample).
        if channel.topic == config.command_topic {
            let (decoded, t) = self.commands.decode(
                channel,
                "command",
                &message.data,
                log_time,
                decode_command,
                |m| m.stamp,
            )?;
            self.commands.samples.push((t, decoded.speed, decoded.turn));
        }
        Ok(())
    }
}

/// Longest record, and longest decompressed chunk, that [`import_mcap`] reads: 256 MiB. A
/// rosbag2 recording's chunks are a few MiB and its messages smaller; a length beyond this is a
/// damaged file.
pub const MCAP_RECORD_LIMIT: usize = 1 << 28;

/// Walks every record of `bytes` with the record and decompressed chunk lengths capped at
/// [`MCAP_RECORD_LIMIT`] and each chunk's CRC (when it has one) checked before its records are
/// read. The `mcap` crate's `MessageStream` sizes its buffers from the lengths the file
/// declares, so a corrupted length would otherwise make it allocate without bound (a capacity
/// overflow panic, or an aborted allocation) instead of reporting the damage.
fn check_record_lengths(bytes: &[u8]) -> Result<(), mcap::McapError> {
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_record_length_limit(MCAP_RECORD_LIMIT)
            .with_prevalidate_chunk_crcs(true),
    );
    let mut rest = bytes;
    while let Some(event) = reader.next_event() {
        if let LinearReadEvent::ReadRequest(need) = event? {
            let len = need.min(rest.len());
            reader.insert(len).copy_from_slice(&rest[..len]);
            reader.notify_read(len);
            rest = &rest[len..];
        }
    }
    Ok(())
}

/// Length of a record's framing: opcode `u8`, then the body's length `u64`.
const RECORD_FRAMING: usize = 9;

/// What a file that ended early lacks, when it ends exactly between two top-level records
/// (walked by their framing from the opening magic): its footer (a recording that was not
/// closed: the recorder stopped before writing the summary), or, after the footer, the closing
/// magic. `None` when it ends inside a record or the magic, whose message the reader's is.
fn end_between_records(bytes: &[u8]) -> Option<String> {
    let mut start = MCAP_MAGIC.len();
    loop {
        if start == bytes.len() {
            let after = if start == MCAP_MAGIC.len() {
                "right after the opening magic"
            } else {
                "between two whole records"
            };
            return Some(format!(
                "the file ends at byte {start}, {after}, without its footer \
                 (a recording that was not closed: cut short or its recorder stopped)"
            ));
        }
        let framing = bytes.get(start..start.checked_add(RECORD_FRAMING)?)?;
        let length = u64::from_le_bytes(framing[1..].try_into().ok()?);
        let end = usize::try_from(length)
            .ok()?
            .checked_add(start + RECORD_FRAMING)
            .filter(|end| *end <= bytes.len())?;
        if framing[0] == mcap::records::op::FOOTER {
            return (end == bytes.len()).then(|| {
                format!(
                    "the file ends at byte {end}, after its footer, without the closing magic \
                     (a recording that was not closed: cut short)"
                )
            });
        }
        start = end;
    }
}

/// Reads a rosbag2 MCAP recording (chunked or not, uncompressed or zstd) from its bytes, and
/// resamples the pose and command topics into a data set.
///
/// Stamps are the header stamps where the message type has a header and the stamp is not
/// zero, the log time otherwise. Messages are read in file order; each topic's stamps must
/// not go backwards.
///
/// # Errors
/// [`RecordingError::NotMcap`] for bytes without the MCAP magic; [`RecordingError::Truncated`]
/// for a file that ends early (one that ends between two records, without its footer, is told
/// so with the byte it ends at) or does not parse, a chunk whose CRC does not match its records,
/// or a record or decompressed chunk longer than [`MCAP_RECORD_LIMIT`];
/// [`RecordingError::Empty`] for a bag without messages; [`RecordingError::MissingTopic`];
/// [`RecordingError::UnknownMessageType`] and [`RecordingError::UnknownEncoding`] for a topic
/// that is not a supported pose or command;
/// [`RecordingError::MalformedMessage`] for a message that does not decode;
/// [`RecordingError::MissingWheelbase`]; and every error of [`resample`].
pub fn import_mcap(bytes: &[u8], config: &BagImportConfig) -> Result<Import, RecordingError> {
    config.validate()?;
    if bytes.len() < MCAP_MAGIC.len() || &bytes[..MCAP_MAGIC.len()] != MCAP_MAGIC {
        let shown: Vec<String> = bytes.iter().take(8).map(|b| format!("{b:02x}")).collect();
        return Err(RecordingError::NotMcap {
            reason: format!(
                "{} byte(s) starting {:?}, expected the magic 89 4d 43 41 50 30 0d 0a",
                bytes.len(),
                shown.join(" ")
            ),
        });
    }
    let truncated = |error: mcap::McapError| RecordingError::Truncated {
        reason: error.to_string(),
    };
    check_record_lengths(bytes).map_err(|error| match error {
        // The reader says "ended in the middle of a record" for any early end; a file whose
        // records are all whole is a recording that was not closed, which the user should hear.
        mcap::McapError::UnexpectedEof => match end_between_records(bytes) {
            Some(reason) => RecordingError::Truncated { reason },
            None => truncated(error),
        },
        other => truncated(other),
    })?;
    let stream = mcap::MessageStream::new(bytes).map_err(truncated)?;
    let mut streams = SelectedStreams {
        topics: BTreeMap::new(),
        poses: Selected::new(),
        commands: Selected::new(),
    };
    for message in stream {
        streams.take(&message.map_err(truncated)?, config)?;
    }
    let SelectedStreams {
        topics,
        poses,
        commands,
    } = streams;
    if topics.is_empty() {
        return Err(RecordingError::Empty {
            reason: "the bag has no messages".to_owned(),
        });
    }
    let available = || {
        topics
            .values()
            .map(|t| format!("{} ({})", t.topic, t.message_type))
            .collect::<Vec<_>>()
            .join(", ")
    };
    for topic in [&config.pose_topic, &config.command_topic] {
        if !topics.contains_key(topic.as_str()) {
            return Err(RecordingError::MissingTopic {
                topic: topic.clone(),
                available: available(),
            });
        }
    }
    let command_type = commands.message_type.unwrap_or(MessageType::Twist);
    let timed_commands = steering_commands(&config.command_topic, &commands.samples, config)?;
    let (dataset, summary) = resample(
        &config.pose_topic,
        &poses.samples,
        &config.command_topic,
        &timed_commands,
        &config.resample,
    )?;
    let report = ImportReport {
        topics: topics.into_values().collect(),
        pose: StreamReport {
            name: config.pose_topic.clone(),
            message_type: poses
                .message_type
                .unwrap_or(MessageType::Odometry)
                .name()
                .to_owned(),
            stamps: poses.stamp_source(),
            stats: summary.pose,
        },
        command: StreamReport {
            name: config.command_topic.clone(),
            message_type: command_type.name().to_owned(),
            stamps: commands.stamp_source(),
            stats: summary.command,
        },
        resample: summary,
    };
    Ok(Import { dataset, report })
}

/// Checks a command line's options for reading a Twist's `angular.z` against the command
/// topic's type, which the import found (`command`, the report's command stream): a Twist
/// needs its reading stated, since `angular.z` is a yaw rate by ROS convention but a steering
/// angle on some Ackermann robots and the two give different data sets; an
/// AckermannDriveStamped has no `angular.z`, so options for it would be silently ignored.
/// `twist_angular` and `wheelbase` are what was given (`None`: not given). A stream that is no
/// bag topic (a CSV's) passes.
///
/// # Errors
/// [`RecordingError::TwistReadingUnstated`] for a Twist or TwistStamped without
/// `twist_angular`; [`RecordingError::WheelbaseForSteeringAngle`] for a Twist read as a
/// steering angle with a wheelbase; [`RecordingError::TwistOptionsForAckermann`] for an
/// AckermannDriveStamped with either option.
pub fn check_twist_options(
    command: &StreamReport,
    twist_angular: Option<TwistAngular>,
    wheelbase: Option<f64>,
) -> Result<(), RecordingError> {
    let Some(message_type) = MessageType::from_name(&command.message_type) else {
        return Ok(());
    };
    match message_type {
        MessageType::Twist | MessageType::TwistStamped if twist_angular.is_none() => {
            Err(RecordingError::TwistReadingUnstated {
                topic: command.name.clone(),
                message_type: message_type.name(),
            })
        }
        // An angle needs no wheelbase: one given would be ignored in silence.
        MessageType::Twist | MessageType::TwistStamped
            if twist_angular == Some(TwistAngular::SteeringAngle) && wheelbase.is_some() =>
        {
            Err(RecordingError::WheelbaseForSteeringAngle {
                topic: command.name.clone(),
            })
        }
        MessageType::AckermannDriveStamped => {
            let options = match (twist_angular.is_some(), wheelbase.is_some()) {
                (false, false) => return Ok(()),
                (true, false) => "--twist-angular",
                (false, true) => "--wheelbase",
                (true, true) => "--twist-angular and --wheelbase",
            };
            Err(RecordingError::TwistOptionsForAckermann {
                options,
                topic: command.name.clone(),
                message_type: message_type.name(),
            })
        }
        _ => Ok(()),
    }
}

/// The commands as `(t, v, delta)`: an Ackermann angle as it is, a Twist's `angular.z` as the
/// configuration says.
fn steering_commands(
    topic: &str,
    samples: &[(f64, f64, Turn)],
    config: &BagImportConfig,
) -> Result<Vec<TimedCommand>, RecordingError> {
    let yaw_rate = config.twist_angular == TwistAngular::YawRate
        && samples
            .iter()
            .any(|(_, _, turn)| matches!(turn, Turn::AngularZ(_)));
    let wheelbase = match (yaw_rate, config.wheelbase) {
        (true, None) => return Err(RecordingError::MissingWheelbase),
        (_, wheelbase) => wheelbase.unwrap_or(0.0),
    };
    let mut previous_delta = 0.0;
    let mut out = Vec::with_capacity(samples.len());
    for (index, &(t, v, turn)) in samples.iter().enumerate() {
        let delta = match turn {
            Turn::SteeringAngle(delta) => delta,
            Turn::AngularZ(z) if config.twist_angular == TwistAngular::SteeringAngle => z,
            Turn::AngularZ(omega) => {
                if !omega.is_finite() {
                    return Err(RecordingError::NonFinite {
                        stream: topic.to_owned(),
                        index,
                        field: "angular.z",
                        value: omega,
                    });
                }
                if v.abs() >= config.min_speed && v.abs() > 0.0 {
                    (wheelbase * omega / v).atan()
                } else {
                    previous_delta
                }
            }
        };
        previous_delta = delta;
        out.push(TimedCommand { t, v, delta });
    }
    Ok(out)
}
