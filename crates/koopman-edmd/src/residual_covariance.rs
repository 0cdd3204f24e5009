//! The covariance of a fitted model's lifted one-step residual on a data set: the process
//! noise `Q` of a Kalman filter on the lifted model (`lifted-estimator`), stored in the model
//! file's optional field.

use crate::KoopmanError;
use crate::error::invalid;
use crate::lifting::model_input;
use crate::model::{KoopmanModel, model_rate_data};
use faer::Mat;
use tracking_core::{Dataset, LiftedModel, Model};

/// The lifted one-step residual `r(k) = z(k+1) - A z(k) - B u'(k) - sum_i u'_i(k) N_i z(k)`
/// of a model over a data set, both lifts in the frame of `z(k)`.
#[derive(Debug, Clone, PartialEq)]
pub struct ResidualStatistics {
    /// Sample covariance about the mean (divided by `samples - 1`), `n_lift x n_lift`, in the
    /// model's scaled lifted coordinates.
    pub covariance: Mat<f64>,
    /// Mean residual, `n_lift`: a systematic one-step error of the model on these runs.
    pub mean: Vec<f64>,
    /// Snapshot pairs used.
    pub samples: usize,
}

impl KoopmanModel {
    /// The lifted one-step residual statistics of this model on `dataset` (raw runs at the
    /// sample rate the model was fitted from: the fit's stride and input rate limits are
    /// applied here as in [`KoopmanModel::fit`]). Pairs are taken inside each run from the
    /// first sample with a full history and settled rate limits on; `z(k+1)` is lifted in the
    /// frame of `z(k)`, as the model predicts it.
    ///
    /// Called with runs held out from the fit, it measures how far the model's one-step
    /// prediction is off on data it has not seen: the process noise a filter needs.
    ///
    /// # Errors
    /// [`KoopmanError::Core`] for an invalid data set, [`KoopmanError::InvalidSetting`] for a
    /// sample time other than the model's, [`KoopmanError::TooFewSamples`] for fewer than two
    /// pairs, a lifting error for a run of the wrong dimensions.
    pub fn one_step_residual_statistics(
        &self,
        dataset: &Dataset,
    ) -> Result<ResidualStatistics, KoopmanError> {
        dataset.validate()?;
        let spec = self.spec();
        let data = &*model_rate_data(dataset, spec)?;
        let dt = self.sample_time();
        if let Some(run) = data.runs.first()
            && (run.dt - dt).abs() > 1e-9
        {
            return Err(invalid(
                "residual data dt",
                format!("{} s differs from the model's {dt} s", run.dt),
            ));
        }
        let lifting = self.lifting();
        let history = lifting.history();
        let first = Model::history(self);
        let n = self.lifted_dim();
        let transform = self.input_transform();
        let (a, b) = (self.a(), self.b());
        let bilinear = self.bilinear();
        let mut sum = vec![0.0; n];
        let mut products = Mat::<f64>::zeros(n, n);
        let mut residual = vec![0.0; n];
        let mut samples = 0usize;
        for run in &data.runs {
            for k in first.max(history)..run.transitions() {
                let (z, origin) = lifting.lift(
                    &run.outputs[k - history..=k],
                    &run.inputs[k - history..k],
                    None,
                )?;
                let (next, _) = lifting.lift(
                    &run.outputs[k + 1 - history..=k + 1],
                    &run.inputs[k + 1 - history..=k],
                    origin,
                )?;
                let u = model_input(transform, &run.inputs[k])?;
                for i in 0..n {
                    let mut predicted = 0.0;
                    for j in 0..n {
                        let mut a_ij = a[(i, j)];
                        for (input, n_input) in u.iter().zip(bilinear) {
                            a_ij += input * n_input[(i, j)];
                        }
                        predicted += a_ij * z[j];
                    }
                    for (j, input) in u.iter().enumerate() {
                        predicted += b[(i, j)] * input;
                    }
                    residual[i] = next[i] - predicted;
                }
                for i in 0..n {
                    sum[i] += residual[i];
                    for j in 0..=i {
                        products[(i, j)] += residual[i] * residual[j];
                    }
                }
                samples += 1;
            }
        }
        if samples < 2 {
            return Err(KoopmanError::TooFewSamples {
                samples,
                columns: 2,
            });
        }
        let count = samples as f64;
        let mean: Vec<f64> = sum.iter().map(|s| s / count).collect();
        let covariance = Mat::from_fn(n, n, |i, j| {
            let (i, j) = if j > i { (j, i) } else { (i, j) };
            (products[(i, j)] - count * mean[i] * mean[j]) / (count - 1.0)
        });
        Ok(ResidualStatistics {
            covariance,
            mean,
            samples,
        })
    }
}

#[cfg(test)]
mod tests {
    use crate::{KoopmanModel, ModelSpec, Observable, Scaling};
    use tracking_core::{Dataset, Run};

    /// A run of `x+ = 0.9 x + 0.5 u + w(k)` with a known residual sequence `w`.
    fn run_with_residuals(residuals: &[f64]) -> Run {
        let inputs: Vec<Vec<f64>> = (0..residuals.len())
            .map(|k| vec![((k * 7) % 5) as f64 - 2.0])
            .collect();
        let mut outputs = vec![vec![1.0]];
        for (u, w) in inputs.iter().zip(residuals) {
            let x = outputs.last().map_or(0.0, |y| y[0]);
            outputs.push(vec![0.9 * x + 0.5 * u[0] + w]);
        }
        Run {
            dt: 0.1,
            outputs,
            inputs,
        }
    }

    fn exact_model() -> KoopmanModel {
        let data = Dataset {
            runs: vec![run_with_residuals(&[0.0; 60])],
        };
        let spec = ModelSpec {
            scaling: Scaling::None,
            ..ModelSpec::with_observables(vec![Observable::Output])
        };
        KoopmanModel::fit(&data, &spec).expect("fit")
    }

    #[test]
    fn the_residual_statistics_are_the_sample_moments_of_the_injected_noise() {
        let model = exact_model();
        // A deterministic residual sequence whose sample mean and variance are known.
        let residuals: Vec<f64> = (0..200)
            .map(|k| 0.01 * (((k * 37) % 11) as f64 - 5.0))
            .collect();
        let held_out = Dataset {
            runs: vec![run_with_residuals(&residuals)],
        };
        let statistics = model
            .one_step_residual_statistics(&held_out)
            .expect("statistics");
        let count = residuals.len() as f64;
        let mean = residuals.iter().sum::<f64>() / count;
        let variance = residuals.iter().map(|w| (w - mean).powi(2)).sum::<f64>() / (count - 1.0);
        assert_eq!(statistics.samples, residuals.len());
        assert!((statistics.mean[0] - mean).abs() < 1e-12);
        assert!((statistics.covariance[(0, 0)] - variance).abs() < 1e-12 * variance.max(1.0));
    }

    #[test]
    fn bad_residual_data_gives_typed_errors() {
        let model = exact_model();
        let too_short = Dataset {
            runs: vec![run_with_residuals(&[0.0])],
        };
        assert!(matches!(
            model.one_step_residual_statistics(&too_short),
            Err(crate::KoopmanError::TooFewSamples { samples: 1, .. })
        ));
        let mut other_rate = run_with_residuals(&[0.0; 10]);
        other_rate.dt = 0.2;
        assert!(matches!(
            model.one_step_residual_statistics(&Dataset {
                runs: vec![other_rate]
            }),
            Err(crate::KoopmanError::InvalidSetting { .. })
        ));
        let mut non_finite = run_with_residuals(&[0.0; 10]);
        non_finite.outputs[3][0] = f64::NAN;
        assert!(matches!(
            model.one_step_residual_statistics(&Dataset {
                runs: vec![non_finite]
            }),
            Err(crate::KoopmanError::Core(_))
        ));
    }
}
