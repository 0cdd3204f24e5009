//! Data preparation: resampling at a coarser stride and augmentation by the symmetries of a
//! planar vehicle (rotation, translation, mirror).

use crate::error::{KoopmanError, check_len, invalid};
use tracking_core::CoreError;
use tracking_core::{Dataset, Pose, Run};

/// Splits every run into `stride` runs at `stride * dt`, one per offset, with each input the
/// mean of the `stride` inputs it replaces (exact when commands are held over the block).
///
/// # Errors
/// [`KoopmanError::InvalidSetting`] for `stride == 0`; [`KoopmanError::Core`] for an
/// invalid data set.
pub fn resample_dataset(dataset: &Dataset, stride: usize) -> Result<Dataset, KoopmanError> {
    if stride == 0 {
        return Err(invalid("stride", "0 must be at least 1"));
    }
    dataset.validate()?;
    if stride == 1 {
        return Ok(dataset.clone());
    }
    let mut runs = Vec::new();
    for run in &dataset.runs {
        for offset in 0..stride {
            let blocks = (run.transitions().saturating_sub(offset)) / stride;
            if blocks == 0 {
                continue;
            }
            let outputs = (0..=blocks)
                .map(|j| run.outputs[offset + j * stride].clone())
                .collect();
            let inputs = (0..blocks)
                .map(|j| {
                    let block = &run.inputs[offset + j * stride..offset + (j + 1) * stride];
                    let mut mean = vec![0.0; run.input_dim()];
                    for input in block {
                        mean.iter_mut()
                            .zip(input)
                            .for_each(|(m, v)| *m += v / stride as f64);
                    }
                    mean
                })
                .collect();
            runs.push(Run {
                dt: run.dt * stride as f64,
                outputs,
                inputs,
            });
        }
    }
    Ok(Dataset { runs })
}

/// Copies of the data under the symmetries of a planar vehicle with outputs `[x, y, yaw]`
/// and inputs `[v, delta]`: the kinematics commute with a rotation of the world by `theta`
/// (positions rotated about the origin, `yaw + theta`), a translation, and the mirror
/// `y -> -y, yaw -> -yaw, delta -> -delta`.
#[derive(Debug, Clone, PartialEq)]
pub struct Augmentation {
    /// Rotation angles, rad (each gives one copy of every run).
    pub rotations: Vec<f64>,
    /// Translations `(dx, dy)`, m (each gives one copy of every run).
    pub translations: Vec<(f64, f64)>,
    /// Add the mirror image (`y -> -y`, `yaw -> -yaw`, `delta -> -delta`) of every run and of
    /// every rotated and translated copy.
    pub mirrored_copies: bool,
}

impl Default for Augmentation {
    /// No copies: the data set is returned unchanged.
    fn default() -> Self {
        Self {
            rotations: Vec::new(),
            translations: Vec::new(),
            mirrored_copies: false,
        }
    }
}

fn map_run(run: &Run, pose_map: impl Fn(Pose) -> Pose, steer_sign: f64) -> Run {
    Run {
        dt: run.dt,
        outputs: run
            .outputs
            .iter()
            .map(|y| {
                let mut mapped = pose_map(Pose::new(y[0], y[1], y[2])).to_vec();
                mapped.extend_from_slice(&y[3..]);
                mapped
            })
            .collect(),
        inputs: run
            .inputs
            .iter()
            .map(|u| {
                let mut mapped = u.clone();
                mapped[1] *= steer_sign;
                mapped
            })
            .collect(),
    }
}

/// The data set with the original runs followed by the copies of `augmentation`.
///
/// # Errors
/// [`KoopmanError::Core`] for an invalid data set; [`CoreError::Dimension`](tracking_core::CoreError::Dimension) when outputs
/// are not poses (fewer than 3 components) or inputs not `(v, delta)`;
/// [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for a non-finite rotation or translation.
pub fn augment_dataset(
    dataset: &Dataset,
    augmentation: &Augmentation,
) -> Result<Dataset, KoopmanError> {
    dataset.validate()?;
    let first = &dataset.runs[0];
    if first.output_dim() < 3 {
        return Err(KoopmanError::Core(CoreError::Dimension {
            what: "augmented outputs (x, y, yaw, ..)",
            expected: 3,
            got: first.output_dim(),
        }));
    }
    check_len("augmented inputs (v, delta)", 2, first.input_dim())?;
    let values: Vec<f64> = augmentation
        .rotations
        .iter()
        .copied()
        .chain(augmentation.translations.iter().flat_map(|&(x, y)| [x, y]))
        .collect();
    crate::error::check_finite("augmentation", &values)?;
    let mut runs = dataset.runs.clone();
    for run in &dataset.runs {
        for &theta in &augmentation.rotations {
            let (sin, cos) = theta.sin_cos();
            runs.push(map_run(
                run,
                |p| Pose::new(cos * p.x - sin * p.y, sin * p.x + cos * p.y, p.yaw + theta),
                1.0,
            ));
        }
        for &(dx, dy) in &augmentation.translations {
            runs.push(map_run(run, |p| Pose::new(p.x + dx, p.y + dy, p.yaw), 1.0));
        }
    }
    if augmentation.mirrored_copies {
        let count = runs.len();
        for index in 0..count {
            let mirrored = map_run(&runs[index], |p| Pose::new(p.x, -p.y, -p.yaw), -1.0);
            runs.push(mirrored);
        }
    }
    Ok(Dataset { runs })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run() -> Run {
        Run {
            dt: 0.1,
            outputs: (0..=6)
                .map(|k| vec![k as f64, 1.0, 0.1 * k as f64])
                .collect(),
            inputs: (0..6).map(|k| vec![1.0, 0.01 * k as f64]).collect(),
        }
    }

    #[test]
    fn resample_averages_blocks_and_keeps_every_offset() {
        let data = Dataset { runs: vec![run()] };
        let coarse = resample_dataset(&data, 2).expect("valid");
        assert_eq!(coarse.runs.len(), 2);
        let first = &coarse.runs[0];
        assert!((first.dt - 0.2).abs() < 1e-15);
        assert_eq!(first.outputs.len(), 4);
        assert_eq!(first.outputs[3][0], 6.0);
        assert!((first.inputs[1][1] - 0.025).abs() < 1e-15);
        // Offset 1 has samples 1, 3, 5: two blocks.
        assert_eq!(coarse.runs[1].outputs.len(), 3);
    }

    #[test]
    fn mirror_and_rotation_map_poses_and_steering() {
        let data = Dataset { runs: vec![run()] };
        let augmentation = Augmentation {
            rotations: vec![std::f64::consts::FRAC_PI_2],
            translations: vec![(10.0, -5.0)],
            mirrored_copies: true,
        };
        let augmented = augment_dataset(&data, &augmentation).expect("valid");
        assert_eq!(augmented.runs.len(), 6);
        let rotated = &augmented.runs[1].outputs[2];
        // (2, 1) rotated by 90 degrees is (-1, 2).
        assert!((rotated[0] + 1.0).abs() < 1e-12 && (rotated[1] - 2.0).abs() < 1e-12);
        let mirrored = &augmented.runs[3];
        assert_eq!(mirrored.outputs[2], vec![2.0, -1.0, -0.2]);
        assert!((mirrored.inputs[3][1] + 0.03).abs() < 1e-15 && mirrored.inputs[3][0] == 1.0);
    }
}
