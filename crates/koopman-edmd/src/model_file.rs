//! Model files: the binary `.bin` format (magic header, format version, bincode 2 payload with
//! a decoding limit) and the `.json` form for people and other languages. This is the only
//! module that knows the encoder, so another one can replace it without touching callers.

use crate::error::KoopmanError;
use crate::lifting::Lifting;
use crate::model::{KoopmanModel, TrainingMetadata};
use crate::spec::ModelSpec;
use faer::Mat;
use serde::{Deserialize, Serialize};

/// The first bytes of every binary model file.
pub const MAGIC: &[u8; 8] = b"KOOPEDMD";

/// The binary format version this build writes and reads (2 added the spec's
/// `input_rate_limits`; files of version 1 are refused and need a new `train`).
pub const FORMAT_VERSION: u32 = 2;

/// Largest payload the decoder will allocate for, bytes: a file declaring larger sizes is
/// refused before allocating (a 200-coordinate bilinear model is about 1 MB).
pub const DECODE_LIMIT: usize = 64 << 20;

const HEADER_LEN: usize = MAGIC.len() + 4;

fn config() -> impl bincode::config::Config {
    bincode::config::standard()
        .with_little_endian()
        .with_limit::<DECODE_LIMIT>()
}

/// A matrix as stored in the binary payload: shape and row-major values.
#[derive(Serialize, Deserialize)]
struct BinaryMatrix {
    rows: u64,
    cols: u64,
    values: Vec<f64>,
}

impl BinaryMatrix {
    fn from_mat(matrix: &Mat<f64>) -> Self {
        Self {
            rows: matrix.nrows() as u64,
            cols: matrix.ncols() as u64,
            values: (0..matrix.nrows())
                .flat_map(|i| (0..matrix.ncols()).map(move |j| matrix[(i, j)]))
                .collect(),
        }
    }

    fn to_mat(&self, name: &str) -> Result<Mat<f64>, KoopmanError> {
        let (rows, cols) = (self.rows as usize, self.cols as usize);
        if rows.checked_mul(cols) != Some(self.values.len()) {
            return Err(KoopmanError::Decode {
                reason: format!(
                    "{name} declares {rows} x {cols} but holds {} values",
                    self.values.len()
                ),
            });
        }
        Ok(Mat::from_fn(rows, cols, |i, j| self.values[i * cols + j]))
    }
}

/// The descriptive part of a model (lifting, spec, training metadata), embedded in the binary
/// payload as JSON text (floats are written and parsed exactly).
#[derive(Serialize, Deserialize)]
struct Description {
    lifting: Lifting,
    spec: ModelSpec,
    training: TrainingMetadata,
}

/// The binary payload.
#[derive(Serialize, Deserialize)]
struct BinaryModel {
    a: BinaryMatrix,
    b: BinaryMatrix,
    c: BinaryMatrix,
    n: Vec<BinaryMatrix>,
    description: String,
}

impl KoopmanModel {
    /// Encodes the model: `MAGIC`, the format version (u32, little endian), then the bincode
    /// payload. Decoding the bytes gives a bit-identical model.
    ///
    /// # Errors
    /// [`KoopmanError::Encode`] when the encoder fails.
    pub fn to_bytes(&self) -> Result<Vec<u8>, KoopmanError> {
        let description = serde_json::to_string(&Description {
            lifting: self.lifting.clone(),
            spec: self.spec.clone(),
            training: self.training.clone(),
        })
        .map_err(|error| KoopmanError::Encode {
            reason: error.to_string(),
        })?;
        let binary = BinaryModel {
            a: BinaryMatrix::from_mat(&self.a),
            b: BinaryMatrix::from_mat(&self.b),
            c: BinaryMatrix::from_mat(&self.c),
            n: self.n.iter().map(BinaryMatrix::from_mat).collect(),
            description,
        };
        let payload = bincode::serde::encode_to_vec(&binary, config()).map_err(|error| {
            KoopmanError::Encode {
                reason: error.to_string(),
            }
        })?;
        let mut bytes = Vec::with_capacity(HEADER_LEN + payload.len());
        bytes.extend_from_slice(MAGIC);
        bytes.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        bytes.extend_from_slice(&payload);
        Ok(bytes)
    }

    /// Decodes a model written by [`KoopmanModel::to_bytes`] and checks its consistency.
    ///
    /// # Errors
    /// [`KoopmanError::FileTooShort`], [`KoopmanError::BadMagic`],
    /// [`KoopmanError::UnsupportedVersion`], [`KoopmanError::Decode`] (truncated or corrupted
    /// payload, trailing bytes, or sizes over [`DECODE_LIMIT`]),
    /// [`KoopmanError::InvalidModel`] (matrices that do not match the lifting).
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, KoopmanError> {
        if bytes.len() < HEADER_LEN {
            if !bytes.is_empty() && !MAGIC.starts_with(&bytes[..bytes.len().min(MAGIC.len())]) {
                return Err(KoopmanError::BadMagic {
                    found: bytes[..bytes.len().min(MAGIC.len())].to_vec(),
                });
            }
            return Err(KoopmanError::FileTooShort {
                len: bytes.len(),
                needed: HEADER_LEN,
            });
        }
        if &bytes[..MAGIC.len()] != MAGIC {
            return Err(KoopmanError::BadMagic {
                found: bytes[..MAGIC.len()].to_vec(),
            });
        }
        let mut version = [0u8; 4];
        version.copy_from_slice(&bytes[MAGIC.len()..HEADER_LEN]);
        let version = u32::from_le_bytes(version);
        if version != FORMAT_VERSION {
            return Err(KoopmanError::UnsupportedVersion {
                found: version,
                supported: FORMAT_VERSION,
            });
        }
        let payload = &bytes[HEADER_LEN..];
        let (binary, read): (BinaryModel, usize) =
            bincode::serde::decode_from_slice(payload, config()).map_err(|error| {
                KoopmanError::Decode {
                    reason: error.to_string(),
                }
            })?;
        if read != payload.len() {
            return Err(KoopmanError::Decode {
                reason: format!("{} trailing bytes after the model", payload.len() - read),
            });
        }
        let description: Description =
            serde_json::from_str(&binary.description).map_err(|error| KoopmanError::Decode {
                reason: format!("model description: {error}"),
            })?;
        let model = Self {
            a: binary.a.to_mat("A")?,
            b: binary.b.to_mat("B")?,
            c: binary.c.to_mat("C")?,
            n: binary
                .n
                .iter()
                .map(|ni| ni.to_mat("N_i"))
                .collect::<Result<_, _>>()?,
            lifting: description.lifting,
            spec: description.spec,
            training: description.training,
        };
        model.check_consistency()?;
        Ok(model)
    }

    /// The model as pretty JSON: `"A"`, `"B"`, `"C"` and `"N"` as row-major nested arrays,
    /// `"lifting"` (observables with centres and widths, scaling, frame, input transform,
    /// sample time), `"spec"` and `"training"`.
    ///
    /// # Errors
    /// [`KoopmanError::Encode`] (non-finite numbers cannot be written as JSON).
    pub fn to_json(&self) -> Result<String, KoopmanError> {
        serde_json::to_string_pretty(self).map_err(|error| KoopmanError::Encode {
            reason: error.to_string(),
        })
    }

    /// Reads a model from its JSON form and checks its consistency.
    ///
    /// # Errors
    /// [`KoopmanError::Decode`] for malformed JSON, [`KoopmanError::InvalidModel`] for an
    /// inconsistent model.
    pub fn from_json(text: &str) -> Result<Self, KoopmanError> {
        let model: Self = serde_json::from_str(text).map_err(|error| KoopmanError::Decode {
            reason: error.to_string(),
        })?;
        model.check_consistency()?;
        Ok(model)
    }
}
