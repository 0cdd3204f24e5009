//! Writing rosbag2-style MCAP recordings (ros2msg schemas, CDR messages) in memory, for tests,
//! fixtures and benches: the same layout `ros2 bag record` produces, through the `mcap`
//! crate's writer.

use crate::cdr::MessageType;
use crate::error::RecordingError;
use std::collections::BTreeMap;
use std::io::Cursor;

/// Chunk compression of a written bag.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BagCompression {
    /// Chunks stored as they are.
    None,
    /// zstd-compressed chunks (rosbag2's usual choice).
    Zstd,
}

/// A rosbag2-style MCAP file being written into memory.
pub struct BagWriter {
    writer: mcap::Writer<Cursor<Vec<u8>>>,
    sequences: BTreeMap<u16, u32>,
}

impl std::fmt::Debug for BagWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BagWriter")
            .field("channels", &self.sequences.len())
            .finish_non_exhaustive()
    }
}

fn write_error(error: mcap::McapError) -> RecordingError {
    RecordingError::Write {
        reason: error.to_string(),
    }
}

/// The `.msg` text of a type, stored as its schema (readers here only use the name).
fn definition(message_type: MessageType) -> &'static str {
    match message_type {
        MessageType::Odometry => {
            "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n"
        }
        MessageType::PoseStamped => "std_msgs/Header header\ngeometry_msgs/Pose pose\n",
        MessageType::AckermannDriveStamped => "std_msgs/Header header\nAckermannDrive drive\n",
        MessageType::Twist => "Vector3 linear\nVector3 angular\n",
        MessageType::TwistStamped => "std_msgs/Header header\nTwist twist\n",
    }
}

impl BagWriter {
    /// A new bag with the `ros2` profile. Chunks of 256 KiB; zstd at its default level, on
    /// one thread so that the bytes do not depend on the machine.
    ///
    /// # Errors
    /// [`RecordingError::Write`] if the writer cannot start.
    pub fn new(compression: BagCompression) -> Result<Self, RecordingError> {
        let options = mcap::WriteOptions::new()
            .profile("ros2")
            .library("recording")
            .chunk_size(Some(256 * 1024))
            .compression(match compression {
                BagCompression::None => None,
                BagCompression::Zstd => Some(mcap::Compression::Zstd),
            })
            .compression_threads(0);
        let writer = options
            .create(Cursor::new(Vec::new()))
            .map_err(write_error)?;
        Ok(Self {
            writer,
            sequences: BTreeMap::new(),
        })
    }

    /// Adds a topic of a message type with CDR encoding; returns its channel id.
    ///
    /// # Errors
    /// [`RecordingError::Write`].
    pub fn add_topic(
        &mut self,
        topic: &str,
        message_type: MessageType,
    ) -> Result<u16, RecordingError> {
        self.add_topic_named(topic, message_type.name(), definition(message_type), "cdr")
    }

    /// Adds a topic with any schema name, schema text and message encoding (to build bags
    /// this crate must refuse).
    ///
    /// # Errors
    /// [`RecordingError::Write`].
    pub fn add_topic_named(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema_text: &str,
        message_encoding: &str,
    ) -> Result<u16, RecordingError> {
        let schema = self
            .writer
            .add_schema(schema_name, "ros2msg", schema_text.as_bytes())
            .map_err(write_error)?;
        let mut metadata = BTreeMap::new();
        metadata.insert("offered_qos_profiles".to_owned(), String::new());
        let channel = self
            .writer
            .add_channel(schema, topic, message_encoding, &metadata)
            .map_err(write_error)?;
        self.sequences.insert(channel, 0);
        Ok(channel)
    }

    /// Writes one message on a channel at a log time, ns.
    ///
    /// # Errors
    /// [`RecordingError::Write`], also for a channel not added.
    pub fn write(
        &mut self,
        channel: u16,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<(), RecordingError> {
        let sequence = self
            .sequences
            .get_mut(&channel)
            .ok_or_else(|| RecordingError::Write {
                reason: format!("channel {channel} was not added"),
            })?;
        *sequence += 1;
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: *sequence,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(write_error)
    }

    /// Finishes the file (summary, footer, magic) and returns its bytes.
    ///
    /// # Errors
    /// [`RecordingError::Write`].
    pub fn finish(mut self) -> Result<Vec<u8>, RecordingError> {
        self.writer.finish().map_err(write_error)?;
        Ok(self.writer.into_inner().into_inner())
    }
}
