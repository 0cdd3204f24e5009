//! Recordings in: rosbag2 MCAP bags (CDR-encoded Odometry, PoseStamped,
//! AckermannDriveStamped, Twist, TwistStamped) and logger CSV files, resampled onto a uniform
//! grid as a [`tracking_core::Dataset`] of runs (outputs `(x, y, yaw)`, inputs `(v, delta)`),
//! with a report of what was read.
//!
//! The crate takes bytes and readers, never paths: only `tracking` and `xtask` touch files.
//!
//! ```
//! use recording::{BagImportConfig, import_mcap};
//! use recording::synthetic::{CircleDrive, circle_bag};
//! use recording::{BagCompression, MessageType, TwistAngular};
//!
//! let drive = CircleDrive { duration: 2.0, ..CircleDrive::default() };
//! let bag = circle_bag(&drive, MessageType::Odometry, MessageType::AckermannDriveStamped,
//!     TwistAngular::SteeringAngle, BagCompression::Zstd)?;
//! let import = import_mcap(&bag, &BagImportConfig::new("/odom", "/cmd"))?;
//! assert_eq!(import.dataset.runs.len(), 1);
//! println!("{}", import.report);
//! # Ok::<(), recording::RecordingError>(())
//! ```

mod bag;
pub mod cdr;
mod csv_import;
mod error;
mod report;
mod resample;
pub mod synthetic;
mod writer;

pub use bag::{
    BagImportConfig, Import, MCAP_MAGIC, MCAP_RECORD_LIMIT, TwistAngular, check_twist_options,
    import_mcap,
};
pub use cdr::{MessageType, yaw_from_quaternion};
pub use csv_import::{ColumnMapping, MAPPING_KEYS, import_csv};
pub use error::RecordingError;
pub use report::{ImportReport, StampSource, StreamReport, TopicCount};
pub use resample::{
    Gap, ResampleConfig, ResampleSummary, RunSpan, StreamStats, TimedCommand, TimedPose, resample,
};
pub use writer::{BagCompression, BagWriter};

/// The README's examples, compiled and run as doctests so that they stay true to the API.
#[doc = include_str!("../README.md")]
#[cfg(doctest)]
pub struct ReadmeDoctests;
