//! Error type of the recording crate.

use tracking_core::CoreError;

/// Everything that can be wrong with a recording, its configuration or a column mapping.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecordingError {
    /// The bytes do not start with the MCAP magic `\x89MCAP0\r\n`.
    #[error("not an mcap file: {reason}")]
    NotMcap {
        /// What was found instead.
        reason: String,
    },
    /// The MCAP file ends early or a record cannot be parsed (a cut-off or damaged bag).
    #[error("truncated or corrupt mcap file: {reason}")]
    Truncated {
        /// The reader's message.
        reason: String,
    },
    /// A valid MCAP file without any message.
    #[error("empty recording: {reason}")]
    Empty {
        /// What is missing.
        reason: String,
    },
    /// The topic asked for is not in the bag, or has no message.
    #[error("topic {topic:?} not found in the bag (topics: {available})")]
    MissingTopic {
        /// The topic asked for.
        topic: String,
        /// The topics the bag has, comma-separated.
        available: String,
    },
    /// The topic's schema is not one of the message types this crate decodes for its role.
    #[error(
        "topic {topic:?} has message type {message_type:?}, which is not a {role} type (supported: {supported})"
    )]
    UnknownMessageType {
        /// The topic.
        topic: String,
        /// The schema name found (empty when the channel has no schema).
        message_type: String,
        /// `pose` or `command`.
        role: &'static str,
        /// The supported types for that role.
        supported: &'static str,
    },
    /// The channel's message encoding is not CDR.
    #[error("topic {topic:?} has message encoding {encoding:?}; only \"cdr\" (rosbag2) is read")]
    UnknownEncoding {
        /// The topic.
        topic: String,
        /// The encoding found.
        encoding: String,
    },
    /// A CDR buffer that is too short, has an unknown encapsulation or a field out of its range.
    #[error("malformed {message_type} message: {reason}")]
    MalformedCdr {
        /// The message type being decoded.
        message_type: &'static str,
        /// What is wrong, with the offset.
        reason: String,
    },
    /// A message of the bag that does not decode.
    #[error("topic {topic:?}, message {index}: {reason}")]
    MalformedMessage {
        /// The topic.
        topic: String,
        /// Index of the message within the topic, from 0.
        index: usize,
        /// The decoder's message.
        reason: String,
    },
    /// Time stamps that go backwards within one stream.
    #[error(
        "{stream}: sample {index} has stamp {stamp} s, before the previous one {previous} s (stamps must not go backwards)"
    )]
    StampsBackwards {
        /// The topic or the CSV stream.
        stream: String,
        /// Index of the sample within the stream, from 0.
        index: usize,
        /// Its stamp, s.
        stamp: f64,
        /// The previous stamp, s.
        previous: f64,
    },
    /// A NaN or infinite value in a sample.
    #[error("{stream}: sample {index}: non-finite {field} = {value}")]
    NonFinite {
        /// The topic or the CSV stream.
        stream: String,
        /// Index of the sample within the stream, from 0.
        index: usize,
        /// The field.
        field: &'static str,
        /// The value.
        value: f64,
    },
    /// A quaternion of (near) zero norm, which has no yaw.
    #[error(
        "{stream}: sample {index}: quaternion ({x}, {y}, {z}, {w}) has no orientation (zero norm)"
    )]
    ZeroQuaternion {
        /// The topic.
        stream: String,
        /// Index of the sample within the stream, from 0.
        index: usize,
        /// Components.
        x: f64,
        /// Components.
        y: f64,
        /// Components.
        z: f64,
        /// Components.
        w: f64,
    },
    /// A setting outside its valid range.
    #[error("invalid setting {name} = {}: {reason}", tracking_core::ReadableNumber(*.value))]
    InvalidSetting {
        /// The setting.
        name: &'static str,
        /// Its value.
        value: f64,
        /// Why it is invalid.
        reason: &'static str,
    },
    /// A yaw-rate interpretation of a Twist without a wheelbase.
    #[error("a twist's angular.z read as a yaw rate needs the wheelbase (--wheelbase)")]
    MissingWheelbase,
    /// A Twist command topic whose `angular.z` reading was not stated: ROS means a yaw rate,
    /// some Ackermann robots send the steering angle, and the two give different data sets.
    #[error(
        "command topic {topic:?} is {message_type}, whose angular.z is a yaw rate by ROS convention or a steering angle on some robots: say which with --twist-angular yaw-rate (with --wheelbase) or --twist-angular steering"
    )]
    TwistReadingUnstated {
        /// The command topic.
        topic: String,
        /// Its message type.
        message_type: &'static str,
    },
    /// A Twist reading option given for a command type that has no `angular.z`.
    #[error(
        "{options} given, but command topic {topic:?} is {message_type}, whose steering_angle is read as it is: drop {options}"
    )]
    TwistOptionsForAckermann {
        /// The options given (`--twist-angular`, `--wheelbase`, or both).
        options: &'static str,
        /// The command topic.
        topic: String,
        /// Its message type.
        message_type: &'static str,
    },
    /// A wheelbase given for a Twist read as a steering angle, which needs none.
    #[error(
        "--wheelbase given, but command topic {topic:?} is read as a steering angle (--twist-angular steering), which needs none: drop --wheelbase, or read a yaw rate with --twist-angular yaw-rate"
    )]
    WheelbaseForSteeringAngle {
        /// The command topic.
        topic: String,
    },
    /// Nothing survives the resampling: every stretch is shorter than two grid samples.
    #[error("no run left after resampling: {reason}")]
    NoRuns {
        /// Why, with the figures.
        reason: String,
    },
    /// A column mapping that cannot be parsed or names an unknown key.
    #[error("column mapping: {reason}")]
    BadMapping {
        /// What is wrong.
        reason: String,
    },
    /// A mapping key that is not one of `t, x, y, yaw, v, delta`.
    #[error("column mapping: unknown key {key:?} (keys: t, x, y, yaw, v, delta)")]
    UnknownMappingKey {
        /// The key found.
        key: String,
    },
    /// The CSV header lacks a column the mapping names.
    #[error("csv: column {column:?} (mapped to {key}) is not in the header, which reads {header}")]
    MissingColumn {
        /// The CSV column.
        column: String,
        /// The mapping key.
        key: &'static str,
        /// The header's fields as read (the first few, each cut short), with a hint when they
        /// look like a comment line or another separator.
        header: String,
    },
    /// A mapped column's name appears more than once in the header.
    #[error(
        "csv: column {column:?} (mapped to {key}) appears more than once in the header: rename one"
    )]
    RepeatedColumn {
        /// The CSV column.
        column: String,
        /// The mapping key.
        key: &'static str,
    },
    /// Malformed CSV (a row with the wrong number of fields, bad UTF-8, no header).
    #[error("csv line {line}: {reason}")]
    Csv {
        /// Line of the problem, from 1 (the header).
        line: u64,
        /// What is wrong.
        reason: String,
    },
    /// A CSV field that is not a number.
    #[error("csv line {line}, column {column:?}: malformed number {value:?}")]
    MalformedNumber {
        /// Line of the problem.
        line: u64,
        /// The CSV column.
        column: String,
        /// The text found.
        value: String,
    },
    /// A NaN or infinite value in a CSV row.
    #[error("csv line {line}, column {column:?}: non-finite {key} = {value}")]
    CsvNonFinite {
        /// Line of the row in the file, from 1 (the header).
        line: u64,
        /// The CSV column.
        column: String,
        /// The mapping key it is read as.
        key: &'static str,
        /// The value.
        value: f64,
    },
    /// CSV time stamps that go backwards.
    #[error(
        "csv line {line}, column {column:?}: stamp {stamp} s is before an earlier row's {previous} s (stamps must not go backwards)"
    )]
    CsvStampsBackwards {
        /// Line of the row in the file, from 1 (the header).
        line: u64,
        /// The time column.
        column: String,
        /// Its stamp, s.
        stamp: f64,
        /// The previous stamp of the same stream, s.
        previous: f64,
    },
    /// A CSV whose time column looks like another unit than seconds, refused by the grid.
    #[error("{error}; hint: {hint}")]
    CsvTimeUnit {
        /// What the grid refused.
        error: Box<RecordingError>,
        /// The unit the stamps look like, and why.
        hint: String,
    },
    /// Writing a bag failed (the `mcap` writer's message).
    #[error("cannot write mcap: {reason}")]
    Write {
        /// The writer's message.
        reason: String,
    },
    /// A helper of the shared crate rejected the data.
    #[error(transparent)]
    Core(#[from] CoreError),
}

pub(crate) fn positive_finite(name: &'static str, value: f64) -> Result<(), RecordingError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(RecordingError::InvalidSetting {
            name,
            value,
            reason: "must be positive and finite",
        })
    }
}
