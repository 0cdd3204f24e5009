//! The fitted Koopman model (`z+ = A z + B u' + sum_i u'_i N_i z`, `y = C z`, eqs. 12, 15,
//! 22), its EDMD fit (eqs. 17-21), prediction, and the persistence baseline.

use crate::data::resample_dataset;
use crate::error::{KoopmanError, check_finite, invalid};
use crate::lifting::Lifting;
use crate::regression::{NormalEquations, Regression, solve_qr, spectral_radius};
use crate::spec::{Frame, ModelSpec, OutputMap, Scaling, Solver, Structure};
use faer::{Mat, MatRef};
use serde::{Deserialize, Serialize};
use tracking_core::{Dataset, DynError, InputTransform, Lifted, LiftedModel, Model, Pose, Window};

/// Largest spectral radius of `A` that is not reported as unstable.
pub const SPECTRAL_RADIUS_WARNING: f64 = 1.0 + 1e-3;

/// What the fit saw and how well it went.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainingMetadata {
    /// Snapshot pairs in the regression (after stride and frame lags).
    pub samples: usize,
    /// Runs in the training data.
    pub runs: usize,
    /// Ridge `lambda` used.
    pub ridge: f64,
    /// Relative one-step residual of the lifted regression, `||Y - Phi K|| / ||Y||`.
    pub residual: f64,
    /// Numerical rank of the regressor.
    pub rank: usize,
    /// Columns of the regressor.
    pub columns: usize,
    /// Condition number of the (scaled) regressor; `None` when it is singular.
    pub condition_number: Option<f64>,
    /// Spectral radius of `A`.
    pub spectral_radius: f64,
    /// Model sample time, s.
    pub dt: f64,
    /// Data steps per model step.
    pub stride: usize,
    /// Warnings (an unstable `A`, for instance).
    pub warnings: Vec<String>,
}

/// Serialises a faer matrix as row-major nested arrays.
mod matrix_serde {
    use faer::Mat;
    use serde::{Deserialize, Deserializer, Serialize, Serializer, de::Error};

    pub(crate) fn rows(matrix: &Mat<f64>) -> Vec<Vec<f64>> {
        (0..matrix.nrows())
            .map(|i| (0..matrix.ncols()).map(|j| matrix[(i, j)]).collect())
            .collect()
    }

    pub(crate) fn from_rows(rows: &[Vec<f64>], columns: Option<usize>) -> Result<Mat<f64>, String> {
        let n_cols = columns.unwrap_or_else(|| rows.first().map_or(0, Vec::len));
        if rows.iter().any(|row| row.len() != n_cols) {
            return Err(format!("matrix rows of unequal length (expected {n_cols})"));
        }
        Ok(Mat::from_fn(rows.len(), n_cols, |i, j| rows[i][j]))
    }

    pub(crate) fn serialize<S: Serializer>(matrix: &Mat<f64>, s: S) -> Result<S::Ok, S::Error> {
        rows(matrix).serialize(s)
    }

    pub(crate) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Mat<f64>, D::Error> {
        let rows = Vec::<Vec<f64>>::deserialize(d)?;
        from_rows(&rows, None).map_err(D::Error::custom)
    }

    pub(crate) mod list {
        use super::*;
        pub(crate) fn serialize<S: Serializer>(list: &[Mat<f64>], s: S) -> Result<S::Ok, S::Error> {
            list.iter().map(rows).collect::<Vec<_>>().serialize(s)
        }
        pub(crate) fn deserialize<'de, D: Deserializer<'de>>(
            d: D,
        ) -> Result<Vec<Mat<f64>>, D::Error> {
            let lists = Vec::<Vec<Vec<f64>>>::deserialize(d)?;
            lists
                .iter()
                .map(|rows| from_rows(rows, None).map_err(D::Error::custom))
                .collect()
        }
    }
}

/// A Koopman model fitted by EDMD with inputs.
///
/// `z(k+1) = A z(k) + B u'(k) + sum_i u'_i(k) N_i z(k)`, `y(k) = C z(k)`, where
/// `z = psi(window)` is the [`Lifting`] and `u' = transform(u)` the model input. `B` acts on
/// unscaled `u'`; scaling lives in the lifting. In the pose frame `C z` is the pose in the
/// frame of the pose at lift time ([`Lifted::frame`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct KoopmanModel {
    /// `A`, `n_lift x n_lift`.
    #[serde(rename = "A", with = "matrix_serde")]
    pub(crate) a: Mat<f64>,
    /// `B`, `n_lift x m'`.
    #[serde(rename = "B", with = "matrix_serde")]
    pub(crate) b: Mat<f64>,
    /// `C`, `n_out x n_lift`.
    #[serde(rename = "C", with = "matrix_serde")]
    pub(crate) c: Mat<f64>,
    /// `N_i`, one `n_lift x n_lift` per model input (empty for a linear model).
    #[serde(rename = "N", with = "matrix_serde::list")]
    pub(crate) n: Vec<Mat<f64>>,
    /// The fitted lifting (observables, centres, scaling, frame, input transform).
    pub(crate) lifting: Lifting,
    /// The spec the model was fitted from.
    pub(crate) spec: ModelSpec,
    /// Fit metadata and diagnostics.
    pub(crate) training: TrainingMetadata,
}

/// One snapshot pair: run, current index, frame origin index.
#[derive(Debug, Clone, Copy)]
struct Sample {
    run: usize,
    k: usize,
    origin: usize,
}

struct Prepared {
    lifting: Lifting,
    outputs: Vec<Vec<Vec<f64>>>,
    model_inputs: Vec<Vec<Vec<f64>>>,
    samples: Vec<Sample>,
    input_scale: Vec<f64>,
}

impl Prepared {
    fn origin(&self, sample: Sample) -> Option<Pose> {
        match self.lifting.frame {
            Frame::World => None,
            Frame::Pose => {
                let o = &self.outputs[sample.run][sample.origin];
                Some(Pose::new(o[0], o[1], o[2]))
            }
        }
    }

    /// Lifted `z_k`, `z_{k+1}` of a sample (scaled by the lifting's current column scale).
    fn pair(&self, sample: Sample, framed: &mut Vec<f64>, z: &mut [f64], z_next: &mut [f64]) {
        self.lift_start(sample, framed, z);
        let h = self.lifting.history;
        let outputs = &self.outputs[sample.run];
        let inputs = &self.model_inputs[sample.run];
        let origin = self.origin(sample);
        let k = sample.k;
        self.lifting.lift_checked(
            &outputs[k + 1 - h..=k + 1],
            &inputs[k + 1 - h..k + 1],
            origin,
            framed,
            z_next,
        );
    }

    /// The lifted state `z(k)` of a pair alone (the column-scale pass needs no `z(k+1)`).
    fn lift_start(&self, sample: Sample, framed: &mut Vec<f64>, z: &mut [f64]) {
        let h = self.lifting.history;
        let outputs = &self.outputs[sample.run];
        let inputs = &self.model_inputs[sample.run];
        let k = sample.k;
        self.lifting.lift_checked(
            &outputs[k - h..=k],
            &inputs[k - h..k],
            self.origin(sample),
            framed,
            z,
        );
    }

    /// One regressor row `[z, u'/s, (u'_i/s_i) z ...]`.
    fn regressor_row(&self, structure: Structure, sample: Sample, z: &[f64], row: &mut Vec<f64>) {
        row.clear();
        row.extend_from_slice(z);
        let u = &self.model_inputs[sample.run][sample.k];
        let scaled: Vec<f64> = u
            .iter()
            .zip(&self.input_scale)
            .map(|(u, s)| u / s)
            .collect();
        row.extend_from_slice(&scaled);
        if structure == Structure::Bilinear {
            for ui in &scaled {
                row.extend(z.iter().map(|zj| ui * zj));
            }
        }
    }

    fn framed_output(&self, sample: Sample) -> Vec<f64> {
        let y = &self.outputs[sample.run][sample.k];
        match self.origin(sample) {
            None => y.clone(),
            Some(origin) => {
                let mut framed = Pose::new(y[0], y[1], y[2]).to_frame(origin).to_vec();
                framed.extend_from_slice(&y[3..]);
                framed
            }
        }
    }
}

impl KoopmanModel {
    /// Fits a model to a data set (eqs. 17-21): lifts every snapshot pair inside each run
    /// (never across runs), regresses `z(k+1)` on `[z(k), u'(k), u'_i(k) z(k)]` by QR or by
    /// the streaming normal equations, and obtains `C` by selection or least squares (eq. 18).
    ///
    /// # Errors
    /// [`KoopmanError::Core`] for an invalid data set (NaN, mismatched columns),
    /// [`KoopmanError::InvalidParameter`] for an invalid spec, [`KoopmanError::TooFewSamples`],
    /// [`KoopmanError::RankDeficient`] (e.g. a constant input column, with the advice to set a
    /// ridge).
    pub fn fit(dataset: &Dataset, spec: &ModelSpec) -> Result<Self, KoopmanError> {
        spec.validate()?;
        dataset.validate()?;
        let resampled;
        let data = if spec.stride > 1 {
            resampled = resample_dataset(dataset, spec.stride)?;
            &resampled
        } else {
            dataset
        };
        let first = &data.runs[0];
        let mut prepared = prepare(data, spec, first.dt, first.output_dim(), first.input_dim())?;
        let n_lift = prepared.lifting.lifted_dim;
        let m = prepared.input_scale.len();
        let columns = n_lift
            + m
            + if spec.structure == Structure::Bilinear {
                m * n_lift
            } else {
                0
            };
        let n_samples = prepared.samples.len();
        if n_samples < columns {
            return Err(KoopmanError::TooFewSamples {
                samples: n_samples,
                columns,
            });
        }
        for input in 0..m {
            let value =
                prepared.model_inputs[prepared.samples[0].run][prepared.samples[0].k][input];
            let constant = prepared.samples.iter().all(|s| {
                let v = prepared.model_inputs[s.run][s.k][input];
                (v - value).abs() <= 1e-12 * value.abs().max(1e-300)
            });
            if constant {
                return Err(KoopmanError::ConstantInput {
                    index: input,
                    value,
                });
            }
        }
        // Column scales from the raw regressor values.
        let mut largest = vec![0.0f64; n_lift];
        let mut framed = Vec::new();
        let (mut z, mut z_next) = (vec![0.0; n_lift], vec![0.0; n_lift]);
        for &sample in &prepared.samples {
            prepared.lift_start(sample, &mut framed, &mut z);
            for (l, v) in largest.iter_mut().zip(&z) {
                *l = l.max(v.abs());
            }
        }
        prepared.lifting.fit_column_scale(&largest);
        let mut row = Vec::with_capacity(columns);
        let n_out = first.output_dim();
        let regression: Regression;
        let mut output_regression = None;
        let needs_c_fit = match spec.output_map {
            OutputMap::LeastSquares => true,
            OutputMap::Selection => false,
            OutputMap::Auto => prepared.lifting.state_offset().is_none(),
        };
        match spec.solver {
            Solver::Qr => {
                let mut phi = Mat::<f64>::zeros(n_samples, columns);
                let mut targets = Mat::<f64>::zeros(n_samples, n_lift);
                let mut y_out = Mat::<f64>::zeros(n_samples, n_out);
                for (i, &sample) in prepared.samples.iter().enumerate() {
                    prepared.pair(sample, &mut framed, &mut z, &mut z_next);
                    prepared.regressor_row(spec.structure, sample, &z, &mut row);
                    for (j, v) in row.iter().enumerate() {
                        phi[(i, j)] = *v;
                    }
                    for (j, v) in z_next.iter().enumerate() {
                        targets[(i, j)] = *v;
                    }
                    for (j, v) in prepared.framed_output(sample).iter().enumerate() {
                        y_out[(i, j)] = *v;
                    }
                }
                check_matrix_finite("regressor", phi.as_ref())?;
                regression = solve_qr(phi.as_ref(), targets.as_ref(), spec.ridge)?;
                if needs_c_fit {
                    output_regression = Some(solve_qr(
                        phi.as_ref().subcols(0, n_lift),
                        y_out.as_ref(),
                        spec.ridge,
                    )?);
                }
            }
            Solver::NormalEquations => {
                let mut normal = NormalEquations::new(columns, n_lift);
                let mut output_normal = NormalEquations::new(n_lift, n_out);
                // Blocks of a run at a time bound memory by the longest run.
                let mut start = 0;
                while start < n_samples {
                    let run = prepared.samples[start].run;
                    let end = prepared.samples[start..]
                        .iter()
                        .position(|s| s.run != run)
                        .map_or(n_samples, |offset| start + offset);
                    let rows = end - start;
                    let mut phi = Mat::<f64>::zeros(rows, columns);
                    let mut targets = Mat::<f64>::zeros(rows, n_lift);
                    let mut y_out = Mat::<f64>::zeros(rows, n_out);
                    for (i, &sample) in prepared.samples[start..end].iter().enumerate() {
                        prepared.pair(sample, &mut framed, &mut z, &mut z_next);
                        prepared.regressor_row(spec.structure, sample, &z, &mut row);
                        for (j, v) in row.iter().enumerate() {
                            phi[(i, j)] = *v;
                        }
                        for (j, v) in z_next.iter().enumerate() {
                            targets[(i, j)] = *v;
                        }
                        for (j, v) in prepared.framed_output(sample).iter().enumerate() {
                            y_out[(i, j)] = *v;
                        }
                    }
                    check_matrix_finite("regressor", phi.as_ref())?;
                    normal.add(phi.as_ref(), targets.as_ref())?;
                    if needs_c_fit {
                        output_normal.add(phi.as_ref().subcols(0, n_lift), y_out.as_ref())?;
                    }
                    start = end;
                }
                regression = normal.solve(spec.ridge)?;
                if needs_c_fit {
                    output_regression = Some(output_normal.solve(spec.ridge)?);
                }
            }
        }
        let k = &regression.coefficients;
        let a = k.subrows(0, n_lift).transpose().to_owned();
        let b = Mat::from_fn(n_lift, m, |i, j| {
            k[(n_lift + j, i)] / prepared.input_scale[j]
        });
        let n = if spec.structure == Structure::Bilinear {
            (0..m)
                .map(|input| {
                    let offset = n_lift + m + input * n_lift;
                    Mat::from_fn(n_lift, n_lift, |i, j| {
                        k[(offset + j, i)] / prepared.input_scale[input]
                    })
                })
                .collect()
        } else {
            Vec::new()
        };
        let c = match output_regression {
            Some(output) => output.coefficients.transpose().to_owned(),
            None => {
                let offset = prepared.lifting.state_offset().ok_or_else(|| {
                    invalid("output_map", "\"selection\" needs the \"state\" observable")
                })?;
                let scale = prepared.lifting.column_scale.clone();
                Mat::from_fn(
                    n_out,
                    n_lift,
                    |i, j| {
                        if j == offset + i { scale[j] } else { 0.0 }
                    },
                )
            }
        };
        let rho = spectral_radius(a.as_ref())?;
        let mut warnings = Vec::new();
        if rho > SPECTRAL_RADIUS_WARNING {
            warnings.push(format!(
                "spectral radius of A is {rho:.6} > {SPECTRAL_RADIUS_WARNING}: long rollouts may \
                 diverge; consider a ridge"
            ));
        }
        let training = TrainingMetadata {
            samples: regression.samples,
            runs: dataset.runs.len(),
            ridge: spec.ridge,
            residual: regression.residual,
            rank: regression.rank,
            columns,
            condition_number: Some(regression.condition_number).filter(|c| c.is_finite()),
            spectral_radius: rho,
            dt: prepared.lifting.dt,
            stride: spec.stride,
            warnings,
        };
        Ok(Self {
            a,
            b,
            c,
            n,
            lifting: prepared.lifting,
            spec: spec.clone(),
            training,
        })
    }

    /// The fitted lifting.
    pub fn lifting(&self) -> &Lifting {
        &self.lifting
    }

    /// The spec the model was fitted from.
    pub fn spec(&self) -> &ModelSpec {
        &self.spec
    }

    /// Fit metadata and diagnostics.
    pub fn training(&self) -> &TrainingMetadata {
        &self.training
    }

    /// Lifted dimension `n_lift`.
    pub fn lifted_dim(&self) -> usize {
        self.lifting.lifted_dim
    }

    /// Rolls the lifted model out from `z0` over model inputs `u'` and returns `C z(k+i)`,
    /// `i = 1..=len`, in the lift frame.
    ///
    /// # Errors
    /// [`KoopmanError::Dimension`] for a `z0` or input of the wrong length.
    pub fn rollout(
        &self,
        z0: &[f64],
        model_inputs: &[Vec<f64>],
    ) -> Result<Vec<Vec<f64>>, KoopmanError> {
        let n_lift = self.lifted_dim();
        if z0.len() != n_lift {
            return Err(KoopmanError::Dimension {
                what: "lifted state",
                expected: n_lift,
                got: z0.len(),
            });
        }
        let m = self.b.ncols();
        let mut z = Mat::from_fn(n_lift, 1, |i, _| z0[i]);
        let mut outputs = Vec::with_capacity(model_inputs.len());
        for u in model_inputs {
            if u.len() != m {
                return Err(KoopmanError::Dimension {
                    what: "model input",
                    expected: m,
                    got: u.len(),
                });
            }
            let u_col = Mat::from_fn(m, 1, |i, _| u[i]);
            let mut next = &self.a * &z + &self.b * &u_col;
            for (ui, ni) in u.iter().zip(&self.n) {
                next += (ni * &z) * faer::Scale(*ui);
            }
            z = next;
            let y = &self.c * &z;
            outputs.push((0..y.nrows()).map(|i| y[(i, 0)]).collect());
        }
        Ok(outputs)
    }

    /// Predicts world-frame outputs after each of `future_inputs` (physical inputs) from a
    /// window of outputs and inputs (at least `history` past samples).
    ///
    /// # Errors
    /// As [`Lifting::lift`], and [`KoopmanError::Dimension`] / [`KoopmanError::NonFinite`]
    /// for the future inputs.
    pub fn predict_outputs(
        &self,
        outputs: &[Vec<f64>],
        inputs: &[Vec<f64>],
        future_inputs: &[Vec<f64>],
    ) -> Result<Vec<Vec<f64>>, KoopmanError> {
        let (z, origin) = self.lifting.lift(outputs, inputs, None)?;
        let model_inputs = self.lifting.model_inputs(future_inputs)?;
        let predicted = self.rollout(&z, &model_inputs)?;
        Ok(match origin {
            None => predicted,
            Some(origin) => predicted
                .into_iter()
                .map(|y| to_world(&y, origin))
                .collect(),
        })
    }

    /// Checks matrix sizes against the lifting and finiteness (after decoding a file).
    pub(crate) fn check_consistency(&self) -> Result<(), KoopmanError> {
        self.lifting.check_consistency()?;
        let n = self.lifting.lifted_dim;
        let m = match self.lifting.input_transform {
            InputTransform::Identity => self.lifting.input_dim,
            _ => 2,
        };
        let bad = |what: &str, got: (usize, usize), expected: (usize, usize)| {
            Err(KoopmanError::InvalidModel {
                reason: format!("{what} is {got:?}, expected {expected:?}"),
            })
        };
        if (self.a.nrows(), self.a.ncols()) != (n, n) {
            return bad("A", (self.a.nrows(), self.a.ncols()), (n, n));
        }
        if (self.b.nrows(), self.b.ncols()) != (n, m) {
            return bad("B", (self.b.nrows(), self.b.ncols()), (n, m));
        }
        if (self.c.nrows(), self.c.ncols()) != (self.lifting.output_dim, n) {
            return bad(
                "C",
                (self.c.nrows(), self.c.ncols()),
                (self.lifting.output_dim, n),
            );
        }
        if !(self.n.is_empty() || self.n.len() == m) {
            return bad("N", (self.n.len(), 0), (m, 0));
        }
        for ni in &self.n {
            if (ni.nrows(), ni.ncols()) != (n, n) {
                return bad("N_i", (ni.nrows(), ni.ncols()), (n, n));
            }
        }
        for (name, matrix) in [("A", &self.a), ("B", &self.b), ("C", &self.c)]
            .into_iter()
            .chain(self.n.iter().map(|ni| ("N_i", ni)))
        {
            if !matrix.is_all_finite() {
                return Err(KoopmanError::InvalidModel {
                    reason: format!("{name} has non-finite entries"),
                });
            }
        }
        Ok(())
    }
}

fn check_matrix_finite(what: &'static str, matrix: MatRef<'_, f64>) -> Result<(), KoopmanError> {
    if matrix.is_all_finite() {
        return Ok(());
    }
    for j in 0..matrix.ncols() {
        for i in 0..matrix.nrows() {
            let value = matrix[(i, j)];
            if !value.is_finite() {
                return Err(KoopmanError::NonFinite {
                    what,
                    index: i * matrix.ncols() + j,
                    value,
                });
            }
        }
    }
    Ok(())
}

/// An output in the frame of `origin` back in the world frame.
fn to_world(y: &[f64], origin: Pose) -> Vec<f64> {
    let mut world = Pose::new(y[0], y[1], y[2]).from_frame(origin).to_vec();
    world.extend_from_slice(&y[3..]);
    world
}

fn prepare(
    data: &Dataset,
    spec: &ModelSpec,
    dt: f64,
    output_dim: usize,
    input_dim: usize,
) -> Result<Prepared, KoopmanError> {
    let mut lifting = Lifting::unfitted(spec, dt, output_dim, input_dim)?;
    let h = lifting.history;
    let outputs: Vec<Vec<Vec<f64>>> = data.runs.iter().map(|run| run.outputs.clone()).collect();
    let model_inputs = data
        .runs
        .iter()
        .map(|run| lifting.model_inputs(&run.inputs))
        .collect::<Result<Vec<_>, _>>()?;
    let lags: Vec<usize> = match spec.frame {
        Frame::World => vec![0],
        Frame::Pose => spec.frame_lags.clone(),
    };
    let mut samples = Vec::new();
    for (run, r) in data.runs.iter().enumerate() {
        for k in h..r.transitions() {
            for &lag in &lags {
                if lag <= k {
                    samples.push(Sample {
                        run,
                        k,
                        origin: k - lag,
                    });
                }
            }
        }
    }
    let m = model_inputs
        .first()
        .and_then(|run| run.first())
        .map_or(0, Vec::len);
    let mut prepared = Prepared {
        lifting: lifting.clone(),
        outputs,
        model_inputs,
        samples,
        input_scale: vec![1.0; m],
    };
    // Argument scaling and centres from the framed current outputs of the regressor samples.
    let mut currents = Vec::with_capacity(prepared.samples.len() * output_dim);
    for &sample in &prepared.samples {
        currents.extend(prepared.framed_output(sample));
    }
    check_finite("training output", &currents)?;
    lifting.fit_argument_scaling(&currents);
    lifting.fit_centres(&currents)?;
    if spec.scaling == Scaling::Range {
        prepared.input_scale.fill(0.0);
        for &sample in &prepared.samples {
            let u = &prepared.model_inputs[sample.run][sample.k];
            for (s, v) in prepared.input_scale.iter_mut().zip(u) {
                *s = s.max(v.abs());
            }
        }
        for s in &mut prepared.input_scale {
            if s.is_nan() || *s <= 1e-12 {
                *s = 1.0;
            }
        }
    }
    prepared.lifting = lifting;
    Ok(prepared)
}

impl Model for KoopmanModel {
    fn sample_time(&self) -> f64 {
        self.lifting.dt
    }

    fn output_dim(&self) -> usize {
        self.lifting.output_dim
    }

    fn input_dim(&self) -> usize {
        self.lifting.input_dim
    }

    fn history(&self) -> usize {
        self.lifting.history
    }

    fn predict(
        &self,
        window: Window<'_>,
        future_inputs: &[Vec<f64>],
    ) -> Result<Vec<Vec<f64>>, DynError> {
        Ok(self.predict_outputs(window.outputs, window.inputs, future_inputs)?)
    }
}

impl LiftedModel for KoopmanModel {
    fn a(&self) -> MatRef<'_, f64> {
        self.a.as_ref()
    }

    fn b(&self) -> MatRef<'_, f64> {
        self.b.as_ref()
    }

    fn c(&self) -> MatRef<'_, f64> {
        self.c.as_ref()
    }

    fn bilinear(&self) -> &[Mat<f64>] {
        &self.n
    }

    fn input_transform(&self) -> InputTransform {
        self.lifting.input_transform
    }

    fn lift(&self, window: Window<'_>) -> Result<Lifted, DynError> {
        let (z, frame) = self.lifting.lift(window.outputs, window.inputs, None)?;
        Ok(Lifted { z, frame })
    }
}

/// The persistence baseline: predicts that the output does not change.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Persistence {
    /// Sample time, s.
    pub dt: f64,
    /// Output dimension.
    pub output_dim: usize,
    /// Input dimension.
    pub input_dim: usize,
}

impl Model for Persistence {
    fn sample_time(&self) -> f64 {
        self.dt
    }

    fn output_dim(&self) -> usize {
        self.output_dim
    }

    fn input_dim(&self) -> usize {
        self.input_dim
    }

    fn history(&self) -> usize {
        0
    }

    fn predict(
        &self,
        window: Window<'_>,
        future_inputs: &[Vec<f64>],
    ) -> Result<Vec<Vec<f64>>, DynError> {
        let current = window
            .current()
            .ok_or(KoopmanError::WindowTooShort { needed: 0, got: 0 })?;
        if current.len() != self.output_dim {
            return Err(Box::new(KoopmanError::Dimension {
                what: "window output",
                expected: self.output_dim,
                got: current.len(),
            }));
        }
        Ok(vec![current.to_vec(); future_inputs.len()])
    }
}
