//! The error type of the crate.

use tracking_core::CoreError;

/// The workspace's one finiteness check and one length check, re-exported for the crate's
/// modules.
pub(crate) use tracking_core::{check_finite, check_len};

/// Everything that can go wrong when building a lifting, fitting, predicting, evaluating or
/// loading a model. Numerical outcomes that still give a usable model (an unstable `A`) are
/// warnings in the fit diagnostics, not errors.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum KoopmanError {
    /// A shape, finiteness or range check failed (wrong lengths, NaN/inf, a bad scalar).
    #[error(transparent)]
    Core(#[from] CoreError),
    /// A specification or configuration setting is invalid. Unlike
    /// [`CoreError::InvalidParameter`] it names a field by its path in the spec
    /// (`observables[2].width`) and gives the offending value inside the reason.
    #[error("invalid parameter {name}: {reason}")]
    InvalidSetting {
        /// Parameter name, e.g. `observables[2].width`.
        name: String,
        /// Why it is invalid, with the offending value.
        reason: String,
    },
    /// Fewer usable snapshot pairs than regressor columns.
    #[error(
        "too few samples: {samples} snapshot pairs for {columns} regressor columns (lifted \
         dimension plus inputs); use more data or a smaller lifting"
    )]
    TooFewSamples {
        /// Usable snapshot pairs.
        samples: usize,
        /// Columns of the regressor.
        columns: usize,
    },
    /// The regressor does not have full column rank and no ridge was asked for.
    #[error(
        "rank-deficient regressor: rank {rank} of {columns} columns{detail}; set a ridge \
         lambda > 0 (e.g. --ridge 1e-6) or remove the redundant observables"
    )]
    RankDeficient {
        /// Numerical rank.
        rank: usize,
        /// Number of columns.
        columns: usize,
        /// What was found redundant (e.g. a constant input column), or empty.
        detail: String,
    },
    /// A model-input column does not vary over the training data, so its effect on the state
    /// cannot be identified (its regressor column duplicates the constant direction).
    #[error(
        "model input {index} is constant ({value}) over the training data: its effect cannot \
         be identified (rank-deficient regressor); vary it in the data (a ridge would only \
         hide the deficiency)"
    )]
    ConstantInput {
        /// Model input index (after the input transform).
        index: usize,
        /// Its value.
        value: f64,
    },
    /// A linear-algebra routine failed (no convergence, not positive definite).
    #[error("numerical failure in {what}")]
    Numerical {
        /// The routine.
        what: &'static str,
    },
    /// The prediction window is shorter than the model's history.
    #[error("window has {got} past samples but the model needs {needed}")]
    WindowTooShort {
        /// Past samples the model needs.
        needed: usize,
        /// Past samples given.
        got: usize,
    },
    /// A model under evaluation failed to predict.
    #[error("prediction failed at run {run}, start {start}: {reason}")]
    Prediction {
        /// Run index.
        run: usize,
        /// Start index.
        start: usize,
        /// The model's message.
        reason: String,
    },
    /// A model file is shorter than its header.
    #[error("model file truncated: {len} bytes, the header alone needs {needed}")]
    FileTooShort {
        /// Bytes given.
        len: usize,
        /// Bytes needed.
        needed: usize,
    },
    /// A model file does not start with this crate's magic bytes.
    #[error("not a koopman-edmd model file: magic bytes {found:?}")]
    BadMagic {
        /// The first bytes found.
        found: Vec<u8>,
    },
    /// A model file was written by a newer (or unknown) format version.
    #[error("model file format version {found} is not supported (this build reads {supported})")]
    UnsupportedVersion {
        /// Version found in the file.
        found: u32,
        /// Version this build reads.
        supported: u32,
    },
    /// A model file's payload is not as long as its header declares (truncated or extended).
    #[error("model file payload is {found} bytes, its header declares {declared}")]
    PayloadLength {
        /// Payload length in the header.
        declared: u64,
        /// Payload bytes present.
        found: u64,
    },
    /// A model file's payload does not match the checksum in its header (corrupted).
    #[error("model file checksum mismatch: header {stored:#010x}, payload {computed:#010x}")]
    ChecksumMismatch {
        /// CRC-32 in the header.
        stored: u32,
        /// CRC-32 of the payload read.
        computed: u32,
    },
    /// A model file's payload could not be decoded (truncated, corrupted, or declaring sizes
    /// over the decoding limit).
    #[error("model file payload cannot be decoded: {reason}")]
    Decode {
        /// The decoder's message.
        reason: String,
    },
    /// A model could not be encoded.
    #[error("model cannot be encoded: {reason}")]
    Encode {
        /// The encoder's message.
        reason: String,
    },
    /// A decoded model is inconsistent (matrix sizes that do not match its lifting).
    #[error("invalid model: {reason}")]
    InvalidModel {
        /// What does not match.
        reason: String,
    },
}

/// A parameter error.
pub(crate) fn invalid(name: impl Into<String>, reason: impl Into<String>) -> KoopmanError {
    KoopmanError::InvalidSetting {
        name: name.into(),
        reason: reason.into(),
    }
}
