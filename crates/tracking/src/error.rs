//! The facade's error type: its own problems (scenario files, I/O, unknown names) and the
//! wrapped errors of the crates it composes.

use std::path::PathBuf;

/// Errors of the `tracking` facade.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrackingError {
    /// A scenario file or value is invalid.
    #[error("invalid scenario: {reason}")]
    Scenario {
        /// What is wrong.
        reason: String,
    },
    /// A value of the scenario file `path` that the crate checking it rejected (its own
    /// error, typed, is `source`).
    #[error("{path}: {source}")]
    InScenarioFile {
        /// The scenario file.
        path: PathBuf,
        /// What the checking crate said.
        #[source]
        source: Box<TrackingError>,
    },
    /// An unknown controller name.
    #[error(
        "unknown controller {name:?}: expected one of mpc, apet-mpc, rbf-mpc, rbf-apet-mpc, kf-mpc, kf-apet-mpc"
    )]
    UnknownController {
        /// The name given.
        name: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// An output exists and overwriting was not asked for.
    #[error("{path} exists; pass --force to overwrite it")]
    OutputExists {
        /// The file.
        path: PathBuf,
    },
    /// A measurement handed to the step API ([`crate::live`]) holds a NaN or infinite value.
    #[error("non-finite {what} in the measurement: {value}")]
    NonFiniteMeasurement {
        /// Which value (`time stamp`, `x`, `y`, `yaw`, `speed`).
        what: &'static str,
        /// The value.
        value: f64,
    },
    /// A measurement's time stamp repeats the previous one.
    #[error("time stamp {t} s repeats the previous one: stamps must increase")]
    StampRepeated {
        /// The stamp, s.
        t: f64,
    },
    /// A measurement's time stamp is earlier than the previous one.
    #[error("time stamp {t} s goes back from {previous} s: stamps must increase")]
    StampBackwards {
        /// The previous stamp, s.
        previous: f64,
        /// The stamp given, s.
        t: f64,
    },
    /// A model file could not be decoded (not a model file, corrupted, another format).
    #[error("model file {path}: {source}")]
    ModelFile {
        /// The file.
        path: PathBuf,
        /// The model crate's error.
        #[source]
        source: koopman_edmd::KoopmanError,
    },
    /// The model does not fit the controller's loop (sample time, dimensions).
    #[error("the model does not fit the loop: {reason}")]
    ModelMismatch {
        /// What does not fit.
        reason: String,
    },
    /// A reference given as samples is invalid.
    #[error("invalid reference: {reason}")]
    Reference {
        /// What is wrong.
        reason: String,
    },
    /// A line of a pose stream (`t,x,y,yaw[,v]`) is malformed.
    #[error("pose line {line}: {reason}")]
    PoseLine {
        /// Line number, from 1.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// A pose stream could not be read or its commands written.
    #[error("pose stream: {0}")]
    PoseStream(#[source] std::io::Error),
    /// A pose stream ended without a pose: empty, or only a header, blank lines and
    /// comments.
    #[error("the pose stream holds no pose (lines read: {lines}); expected t,x,y,yaw[,v] lines")]
    NoPoses {
        /// Lines read.
        lines: usize,
    },
    /// A setting of the step API is out of its range.
    #[error("invalid live setting {name} = {value}: {reason}")]
    LiveSetting {
        /// The setting.
        name: &'static str,
        /// The value given.
        value: f64,
        /// The range.
        reason: &'static str,
    },
    /// The vehicle simulator rejected a configuration.
    #[error(transparent)]
    Vehicle(#[from] vehicle_sim::VehicleError),
    /// The MPC rejected a configuration or model.
    #[error(transparent)]
    Mpc(#[from] mpc_qp::MpcError),
    /// The event trigger rejected a configuration.
    #[error(transparent)]
    Trigger(#[from] event_trigger::TriggerError),
    /// The observer rejected a configuration or model.
    #[error(transparent)]
    Observer(#[from] rbf_observer::ObserverError),
    /// The state estimator rejected the model or its settings.
    #[error(transparent)]
    Estimator(#[from] lifted_estimator::EstimatorError),
    /// The Koopman crate rejected a model or data.
    #[error(transparent)]
    Koopman(#[from] koopman_edmd::KoopmanError),
    /// A data set file is invalid.
    #[error(transparent)]
    DatasetCsv(#[from] crate::dataset_csv::DatasetCsvError),
    /// A figure could not be drawn or written.
    #[error(transparent)]
    Plot(#[from] crate::plot::PlotError),
    /// A CSV log could not be written.
    #[error("csv: {0}")]
    Csv(#[from] csv::Error),
    /// JSON could not be written.
    #[error("json: {0}")]
    Json(#[from] serde_json::Error),
}
