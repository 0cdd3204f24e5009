//! The experiments' error type: their own problems and the wrapped errors of the crates they
//! run, with the step that failed.

use std::path::PathBuf;

/// Errors of the experiments.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExperimentsError {
    /// A step of an experiment failed; `cause` says why.
    #[error("{step}: {cause}")]
    Step {
        /// What was being done, e.g. `evaluating the Koopman model`.
        step: String,
        /// Why it failed (shown in the message, so not also a `source`).
        cause: Box<ExperimentsError>,
    },
    /// A lifting spec (TOML) does not parse.
    #[error("unreadable lifting spec: {reason}")]
    ModelSpec {
        /// What is wrong.
        reason: String,
    },
    /// The test data cannot be brought to the model's sample time.
    #[error("model sample time {model_dt} s is not a multiple of the data's {data_dt} s")]
    SampleTime {
        /// The model's sample time, s.
        model_dt: f64,
        /// The data's sample time, s.
        data_dt: f64,
    },
    /// A parameter is out of its range.
    #[error("{name} must be {expected}, got {}", tracking::tracking_core::ReadableNumber(*.value))]
    InvalidParameter {
        /// The parameter.
        name: &'static str,
        /// What it must be.
        expected: &'static str,
        /// The value given.
        value: f64,
    },
    /// A count or a seed outside the range a run can take: too large to finish, or one whose
    /// derived values would overflow.
    #[error("{name} must be {expected}, got {value}")]
    OutOfRange {
        /// The option, as the command line spells it (`--seeds`).
        name: &'static str,
        /// The range it takes, and why.
        expected: String,
        /// The value given.
        value: u64,
    },
    /// An output that cannot be written where it was asked for, found before the work that
    /// makes it.
    #[error("output {}: {reason}", path.display())]
    OutputLocation {
        /// The output file or folder given.
        path: PathBuf,
        /// What is wrong with the place.
        reason: String,
    },
    /// A text value (rate candidates, a shard) does not parse.
    #[error("{what} {text:?}: {reason}")]
    Parse {
        /// What the text should be.
        what: &'static str,
        /// The text given.
        text: String,
        /// What is wrong.
        reason: String,
    },
    /// Sweep files of different experiments were merged.
    #[error("{path} is {found}, the others {expected}")]
    SweepMismatch {
        /// The file that differs.
        path: PathBuf,
        /// Its controller and scenario.
        found: String,
        /// Those of the files before it.
        expected: String,
    },
    /// Two robustness-suite results that do not hold the same cases and controllers.
    #[error("the two suite results differ: {reason}")]
    SuiteMismatch {
        /// Which pair is missing, or how many each has.
        reason: String,
    },
    /// The shards of a merge are not the shards of one run.
    #[error("cannot merge: {}: {reason}", path.display())]
    ShardMismatch {
        /// The file (or the missing shard).
        path: std::path::PathBuf,
        /// How it differs.
        reason: String,
    },
    /// A merge was asked for without files.
    #[error("a merge needs at least one sweep file")]
    NothingToMerge,
    /// A run of a sweep ended before its end (the plant stopped it), so it has no result.
    #[error("seed {seed}: the run ended early, after {steps} steps: {event}")]
    RunStopped {
        /// The seed.
        seed: u64,
        /// Steps recorded before the stop.
        steps: usize,
        /// The event that stopped it.
        event: String,
    },
    /// A model failed to predict.
    #[error("prediction failed: {0}")]
    Prediction(#[source] tracking::tracking_core::DynError),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// An option's value that is none of the known ones.
    #[error("unknown {option} {value:?} ({expected})")]
    UnknownOption {
        /// The option, as the command line spells it.
        option: &'static str,
        /// The value given.
        value: String,
        /// The values it takes (`expected mcap or csv`).
        expected: &'static str,
    },
    /// A recording whose name says neither format.
    #[error(
        "cannot tell the format of {} from its name: pass --format mcap or --format csv",
        path.display()
    )]
    UnknownFormat {
        /// The recording.
        path: PathBuf,
    },
    /// A rosbag2 folder without exactly one `.mcap` file.
    #[error("{}", mcap_folder_message(path, *found))]
    McapFolder {
        /// The folder.
        path: PathBuf,
        /// How many `.mcap` files it holds.
        found: usize,
    },
    /// A file or folder that cannot be read, opened or created (the cause is the error's
    /// source).
    #[error("cannot {action} {}", path.display())]
    CannotAccess {
        /// What was tried: `read`, `read folder`, `open input file`, `create`, ...
        action: &'static str,
        /// The path.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// An integration whose state became NaN or infinite.
    #[error("the state became non-finite at t = {t}")]
    Diverged {
        /// Simulation time, s.
        t: f64,
    },
    /// A JSON file that is not what it should be (the cause is the error's source).
    #[error("{} is not a {what}", path.display())]
    NotA {
        /// What it should be (`sweep file`, `robustness run file`).
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// The parser's error.
        #[source]
        source: serde_json::Error,
    },
    /// The facade failed (scenario, controller, output files).
    #[error(transparent)]
    Tracking(#[from] tracking::TrackingError),
    /// The Koopman crate rejected a model or data.
    #[error(transparent)]
    Koopman(#[from] tracking::koopman_edmd::KoopmanError),
    /// The recording crate rejected a bag or a setting.
    #[error(transparent)]
    Recording(#[from] tracking::recording::RecordingError),
    /// The simulator failed.
    #[error(transparent)]
    Vehicle(#[from] tracking::vehicle_sim::VehicleError),
    /// A shared check of the core types failed.
    #[error(transparent)]
    Core(#[from] tracking::tracking_core::CoreError),
    /// A data set file is invalid.
    #[error(transparent)]
    DatasetCsv(#[from] tracking::dataset_csv::DatasetCsvError),
    /// A figure could not be drawn or written.
    #[error(transparent)]
    Plot(#[from] tracking::plot::PlotError),
    /// JSON could not be read or written.
    #[error("json: {0}")]
    Json(#[from] serde_json::Error),
}

fn mcap_folder_message(path: &std::path::Path, found: usize) -> String {
    if found == 0 {
        format!("folder {} holds no .mcap file", path.display())
    } else {
        format!(
            "folder {} holds {found} .mcap files: name one of them",
            path.display()
        )
    }
}

/// Names the step a fallible call belongs to.
pub trait StepContext<T> {
    /// On error, wraps it in [`ExperimentsError::Step`] with the step `step()` names.
    ///
    /// # Errors
    /// The wrapped error.
    fn step(self, step: impl FnOnce() -> String) -> Result<T, ExperimentsError>;
}

impl<T, E: Into<ExperimentsError>> StepContext<T> for Result<T, E> {
    fn step(self, step: impl FnOnce() -> String) -> Result<T, ExperimentsError> {
        self.map_err(|error| ExperimentsError::Step {
            step: step(),
            cause: Box::new(error.into()),
        })
    }
}
