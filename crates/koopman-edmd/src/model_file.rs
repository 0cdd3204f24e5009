//! Model files: the binary `.bin` format (magic header, format version, payload length, CRC-32
//! of the payload, bincode 2 payload with a decoding limit) and the `.json` form for people and
//! other languages. This is the only module that knows the encoder, so another one can replace
//! it without touching callers.
//!
//! A binary file is refused unless its header, length and checksum match, every decoded value
//! is finite and every shape agrees with the lifting: a damaged file is a typed error, never a
//! model with wrong numbers.

use crate::error::KoopmanError;
use crate::lifting::Lifting;
use crate::model::{KoopmanModel, TrainingMetadata};
use crate::spec::ModelSpec;
use faer::{Mat, MatRef};
use serde::{Deserialize, Serialize};

/// The first bytes of every binary model file.
pub const MAGIC: &[u8; 8] = b"KOOPEDMD";

/// The binary format version this build writes and reads. Version 2 added the spec's
/// `input_rate_limits`; version 3 the payload length, the CRC-32 of the payload and the
/// optional residual covariance. Files of older versions are refused
/// ([`KoopmanError::UnsupportedVersion`]) and need a new `train`: a version-2 file has no
/// checksum, so its numbers could not be trusted.
pub const FORMAT_VERSION: u32 = 3;

/// Largest payload the decoder will allocate for, bytes: a file declaring larger sizes is
/// refused before allocating (a 200-coordinate bilinear model is about 1 MB).
pub const DECODE_LIMIT: usize = 64 << 20;

/// Magic, version (u32), payload length (u64), CRC-32 of the payload (u32).
const HEADER_LEN: usize = MAGIC.len() + 4 + 8 + 4;

/// Relative asymmetry tolerated in a stored residual covariance.
const COVARIANCE_SYMMETRY_TOLERANCE: f64 = 1e-9;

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
    fn from_mat(matrix: MatRef<'_, f64>) -> Self {
        Self {
            rows: matrix.nrows() as u64,
            cols: matrix.ncols() as u64,
            values: (0..matrix.nrows())
                .flat_map(|i| (0..matrix.ncols()).map(move |j| matrix[(i, j)]))
                .collect(),
        }
    }

    /// The matrix, refused when the declared shape does not match the values or a value is
    /// not finite.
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
        if let Some(index) = self.values.iter().position(|v| !v.is_finite()) {
            return Err(KoopmanError::InvalidModel {
                reason: format!(
                    "{name} has the non-finite value {} at ({}, {})",
                    self.values[index],
                    index / cols,
                    index % cols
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
    /// Covariance of the one-step residual of the lifted state, `n_lift x n_lift`; `None`:
    /// unknown.
    residual_covariance: Option<BinaryMatrix>,
    description: String,
}

/// CRC-32 (IEEE) of the payload, as stored in the header.
fn checksum(payload: &[u8]) -> u32 {
    crc32fast::hash(payload)
}

fn read_u32(bytes: &[u8], at: usize) -> u32 {
    let mut word = [0u8; 4];
    word.copy_from_slice(&bytes[at..at + 4]);
    u32::from_le_bytes(word)
}

fn read_u64(bytes: &[u8], at: usize) -> u64 {
    let mut word = [0u8; 8];
    word.copy_from_slice(&bytes[at..at + 8]);
    u64::from_le_bytes(word)
}

/// Wraps a payload in the header: magic, version, length, checksum.
fn frame_payload(payload: &[u8]) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(HEADER_LEN + payload.len());
    bytes.extend_from_slice(MAGIC);
    bytes.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    bytes.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    bytes.extend_from_slice(&checksum(payload).to_le_bytes());
    bytes.extend_from_slice(payload);
    bytes
}

/// Checks the header, the length and the checksum, and returns the payload.
fn verified_payload(bytes: &[u8]) -> Result<&[u8], KoopmanError> {
    let magic_len = bytes.len().min(MAGIC.len());
    if bytes[..magic_len] != MAGIC[..magic_len] {
        return Err(KoopmanError::BadMagic {
            found: bytes[..magic_len].to_vec(),
        });
    }
    // The version is read as soon as it is there, so that an older (shorter-header) file is
    // refused for its version rather than as truncated.
    if bytes.len() >= MAGIC.len() + 4 {
        let version = read_u32(bytes, MAGIC.len());
        if version != FORMAT_VERSION {
            return Err(KoopmanError::UnsupportedVersion {
                found: version,
                supported: FORMAT_VERSION,
            });
        }
    }
    if bytes.len() < HEADER_LEN {
        return Err(KoopmanError::FileTooShort {
            len: bytes.len(),
            needed: HEADER_LEN,
        });
    }
    let declared = read_u64(bytes, MAGIC.len() + 4);
    let stored = read_u32(bytes, MAGIC.len() + 12);
    let payload = &bytes[HEADER_LEN..];
    if declared != payload.len() as u64 {
        return Err(KoopmanError::PayloadLength {
            declared,
            found: payload.len() as u64,
        });
    }
    let computed = checksum(payload);
    if computed != stored {
        return Err(KoopmanError::ChecksumMismatch { stored, computed });
    }
    Ok(payload)
}

/// Checks a residual covariance: `n x n`, symmetric (finiteness is checked on decoding).
pub(crate) fn check_residual_covariance(
    covariance: &Mat<f64>,
    n: usize,
) -> Result<(), KoopmanError> {
    if (covariance.nrows(), covariance.ncols()) != (n, n) {
        return Err(KoopmanError::InvalidModel {
            reason: format!(
                "residual covariance is {} x {}, expected {n} x {n}",
                covariance.nrows(),
                covariance.ncols()
            ),
        });
    }
    for i in 0..n {
        if covariance[(i, i)] < 0.0 {
            return Err(KoopmanError::InvalidModel {
                reason: format!(
                    "residual covariance has the negative variance {} at ({i}, {i})",
                    covariance[(i, i)]
                ),
            });
        }
        for j in i + 1..n {
            let (upper, lower) = (covariance[(i, j)], covariance[(j, i)]);
            let scale = upper.abs().max(lower.abs()).max(f64::MIN_POSITIVE);
            if (upper - lower).abs() > COVARIANCE_SYMMETRY_TOLERANCE * scale {
                return Err(KoopmanError::InvalidModel {
                    reason: format!(
                        "residual covariance is not symmetric at ({i}, {j}): {upper} against {lower}"
                    ),
                });
            }
        }
    }
    Ok(())
}

impl KoopmanModel {
    /// Encodes the model without a residual covariance (stored as unknown); see
    /// [`KoopmanModel::to_bytes_with_residual_covariance`]. Decoding the bytes gives a
    /// bit-identical model.
    ///
    /// # Errors
    /// [`KoopmanError::InvalidModel`] for a model the loader would refuse;
    /// [`KoopmanError::Encode`] when the encoder fails.
    pub fn to_bytes(&self) -> Result<Vec<u8>, KoopmanError> {
        self.to_bytes_with_residual_covariance(None)
    }

    /// Encodes the model: `MAGIC`, the format version (u32), the payload length (u64), the
    /// CRC-32 of the payload (u32), all little endian, then the bincode payload. The payload
    /// holds `A`, `B`, `C`, the `N_i`, the residual covariance (`None`: unknown) and the
    /// description.
    ///
    /// `residual_covariance` is the covariance of the lifted one-step residual
    /// `z(k+1) - A z(k) - B u'(k) (- sum_i u'_i N_i z(k))`, `n_lift x n_lift`, symmetric.
    ///
    /// # Errors
    /// [`KoopmanError::InvalidModel`] for a model the loader would refuse (a non-finite
    /// value or scale, matrices that do not match the lifting) or a residual covariance of
    /// the wrong shape, not symmetric, with a negative variance or non-finite values;
    /// [`KoopmanError::Encode`] when the encoder fails.
    pub fn to_bytes_with_residual_covariance(
        &self,
        residual_covariance: Option<MatRef<'_, f64>>,
    ) -> Result<Vec<u8>, KoopmanError> {
        // What the loader would refuse is not written: a file that cannot be read back is
        // worse than no file.
        self.check_consistency()?;
        let residual_covariance = match residual_covariance {
            Some(covariance) => {
                let stored = BinaryMatrix::from_mat(covariance);
                let checked = stored.to_mat("residual covariance")?;
                check_residual_covariance(&checked, self.lifting.lifted_dim)?;
                Some(stored)
            }
            None => None,
        };
        let description = serde_json::to_string(&Description {
            lifting: self.lifting.clone(),
            spec: self.spec.clone(),
            training: self.training.clone(),
        })
        .map_err(|error| KoopmanError::Encode {
            reason: error.to_string(),
        })?;
        let binary = BinaryModel {
            a: BinaryMatrix::from_mat(self.a.as_ref()),
            b: BinaryMatrix::from_mat(self.b.as_ref()),
            c: BinaryMatrix::from_mat(self.c.as_ref()),
            n: self
                .n
                .iter()
                .map(|ni| BinaryMatrix::from_mat(ni.as_ref()))
                .collect(),
            residual_covariance,
            description,
        };
        let payload = bincode::serde::encode_to_vec(&binary, config()).map_err(|error| {
            KoopmanError::Encode {
                reason: error.to_string(),
            }
        })?;
        Ok(frame_payload(&payload))
    }

    /// Decodes a model written by [`KoopmanModel::to_bytes`] and checks it; a stored
    /// residual covariance is checked and dropped (see
    /// [`KoopmanModel::from_bytes_with_residual_covariance`]).
    ///
    /// # Errors
    /// As [`KoopmanModel::from_bytes_with_residual_covariance`].
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, KoopmanError> {
        Self::from_bytes_with_residual_covariance(bytes).map(|(model, _)| model)
    }

    /// Decodes a model and its residual covariance (`None`: unknown) and checks them.
    ///
    /// # Errors
    /// [`KoopmanError::FileTooShort`], [`KoopmanError::BadMagic`],
    /// [`KoopmanError::UnsupportedVersion`] (also every file older than version 3),
    /// [`KoopmanError::PayloadLength`] (truncated or extended file),
    /// [`KoopmanError::ChecksumMismatch`] (corrupted payload or header),
    /// [`KoopmanError::Decode`] (undecodable payload, trailing bytes, or sizes over
    /// [`DECODE_LIMIT`]), [`KoopmanError::InvalidModel`] (a non-finite value, matrices that
    /// do not match the lifting, a residual covariance of the wrong shape or not symmetric).
    pub fn from_bytes_with_residual_covariance(
        bytes: &[u8],
    ) -> Result<(Self, Option<Mat<f64>>), KoopmanError> {
        let payload = verified_payload(bytes)?;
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
            residual_covariance: None,
        };
        model.check_consistency()?;
        let residual_covariance = match &binary.residual_covariance {
            Some(stored) => {
                let covariance = stored.to_mat("residual covariance")?;
                check_residual_covariance(&covariance, model.lifting.lifted_dim)?;
                Some(covariance)
            }
            None => None,
        };
        let model = Self {
            residual_covariance: residual_covariance.clone(),
            ..model
        };
        Ok((model, residual_covariance))
    }

    /// The model as pretty JSON: `"A"`, `"B"`, `"C"` and `"N"` as row-major nested arrays,
    /// `"lifting"` (observables with centres and widths, scaling, frame, input transform,
    /// sample time), `"spec"` and `"training"`. The JSON form carries no residual covariance.
    ///
    /// # Errors
    /// [`KoopmanError::InvalidModel`] for a model the loader would refuse (non-finite
    /// numbers cannot be written as JSON).
    pub fn to_json(&self) -> Result<String, KoopmanError> {
        self.check_consistency()?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::Observable;

    /// A small fitted model of `y1+ = 0.9 y1 + 0.1 u`, `y2+ = 0.05 y1 + 0.8 y2`.
    fn small_model() -> KoopmanModel {
        let runs = (0..3)
            .map(|run| {
                let mut outputs = vec![vec![0.3 * run as f64, -0.2]];
                let mut inputs = Vec::new();
                for k in 0..40 {
                    let u = ((k * 7 + run * 3) % 11) as f64 / 11.0 - 0.5;
                    let y = outputs[k].clone();
                    inputs.push(vec![u]);
                    outputs.push(vec![0.9 * y[0] + 0.1 * u, 0.05 * y[0] + 0.8 * y[1]]);
                }
                tracking_core::Run {
                    dt: 0.1,
                    outputs,
                    inputs,
                }
            })
            .collect();
        let data = tracking_core::Dataset { runs };
        KoopmanModel::fit(
            &data,
            &ModelSpec::with_observables(vec![Observable::Output]),
        )
        .expect("fit of a linear system")
    }

    /// Re-encodes a payload edited by `edit` with a correct length and checksum, so only the
    /// loader's own checks stand between it and the caller.
    fn reframed(bytes: &[u8], edit: impl FnOnce(&mut BinaryModel)) -> Vec<u8> {
        let (mut binary, _): (BinaryModel, usize) =
            bincode::serde::decode_from_slice(&bytes[HEADER_LEN..], config()).expect("decode");
        edit(&mut binary);
        frame_payload(&bincode::serde::encode_to_vec(&binary, config()).expect("encode"))
    }

    #[test]
    fn a_non_finite_matrix_with_a_valid_checksum_is_refused() {
        let bytes = small_model().to_bytes().expect("encode");
        for (value, name) in [
            (f64::NAN, "A"),
            (f64::INFINITY, "B"),
            (f64::NEG_INFINITY, "C"),
        ] {
            let edited = reframed(&bytes, |binary| match name {
                "A" => binary.a.values[0] = value,
                "B" => binary.b.values[0] = value,
                _ => binary.c.values[0] = value,
            });
            match KoopmanModel::from_bytes(&edited) {
                Err(KoopmanError::InvalidModel { reason }) => {
                    assert!(reason.starts_with(name), "{reason}");
                    assert!(reason.contains("non-finite"), "{reason}");
                }
                other => panic!("{name} = {value} gave {other:?}"),
            }
        }
    }

    #[test]
    fn a_shape_that_does_not_match_the_lifting_with_a_valid_checksum_is_refused() {
        let bytes = small_model().to_bytes().expect("encode");
        let edited = reframed(&bytes, |binary| {
            binary.a = BinaryMatrix {
                rows: 5,
                cols: 5,
                values: vec![0.5; 25],
            };
        });
        assert!(matches!(
            KoopmanModel::from_bytes(&edited),
            Err(KoopmanError::InvalidModel { .. })
        ));
        let edited = reframed(&bytes, |binary| binary.b.rows = 7);
        assert!(matches!(
            KoopmanModel::from_bytes(&edited),
            Err(KoopmanError::Decode { .. })
        ));
    }

    #[test]
    fn a_residual_covariance_round_trips_and_none_means_unknown() {
        let model = small_model();
        let n = model.lifted_dim();
        let covariance = Mat::from_fn(n, n, |i, j| if i == j { 2.5e-4 } else { 1e-5 });
        let bytes = model
            .to_bytes_with_residual_covariance(Some(covariance.as_ref()))
            .expect("encode");
        let (loaded, stored) =
            KoopmanModel::from_bytes_with_residual_covariance(&bytes).expect("decode");
        assert_eq!(
            loaded.to_bytes().expect("encode"),
            model.to_bytes().expect("encode")
        );
        let stored = stored.expect("stored covariance");
        for i in 0..n {
            for j in 0..n {
                assert_eq!(stored[(i, j)].to_bits(), covariance[(i, j)].to_bits());
            }
        }
        let (_, unknown) =
            KoopmanModel::from_bytes_with_residual_covariance(&model.to_bytes().expect("e"))
                .expect("decode");
        assert!(unknown.is_none());
    }

    #[test]
    fn a_bad_residual_covariance_is_refused_on_writing_and_on_reading() {
        let model = small_model();
        let n = model.lifted_dim();
        let wrong_shape = Mat::<f64>::identity(n + 1, n + 1);
        assert!(matches!(
            model.to_bytes_with_residual_covariance(Some(wrong_shape.as_ref())),
            Err(KoopmanError::InvalidModel { .. })
        ));
        let negative = Mat::from_fn(n, n, |i, j| if i == j { -1.0 } else { 0.0 });
        assert!(matches!(
            model.to_bytes_with_residual_covariance(Some(negative.as_ref())),
            Err(KoopmanError::InvalidModel { .. })
        ));
        let bytes = model.to_bytes().expect("encode");
        let edited = reframed(&bytes, |binary| {
            binary.residual_covariance = Some(BinaryMatrix {
                rows: n as u64,
                cols: n as u64,
                values: vec![f64::NAN; n * n],
            });
        });
        assert!(matches!(
            KoopmanModel::from_bytes_with_residual_covariance(&edited),
            Err(KoopmanError::InvalidModel { .. })
        ));
        {
            let edited = reframed(&bytes, |binary| {
                let mut values = vec![0.0; n * n];
                values[1] = 1.0;
                binary.residual_covariance = Some(BinaryMatrix {
                    rows: n as u64,
                    cols: n as u64,
                    values,
                });
            });
            assert!(KoopmanModel::from_bytes(&edited).is_err());
        }
    }
}
