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
