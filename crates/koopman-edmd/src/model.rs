//! The fitted Koopman model (`z+ = A z + B u' + sum_i u'_i N_i z`, `y = C z`, eqs. 12, 15,
//! 22), its EDMD fit (eqs. 17-21), prediction, and the persistence baseline.

use crate::data::resample_dataset;
use crate::error::{KoopmanError, check_finite, check_len, invalid};
use crate::lifting::{LiftBuffers, Lifting};
use crate::rate_limit::{self, InputRateLimit, limit_commands};
use crate::regression::{
    NormalEquations, Regression, RowSource, clear_upper_simd_state, second_thread_available,
    solve_qr_rows_with_gram, spectral_radius, state_matrix,
};
use crate::spec::{Frame, InputRows, ModelSpec, OutputMap, Scaling, Solver, Stability, Structure};
use crate::stability::{
    ConstrainedSolver, Gram, InputTerms, StabilityReport, constrain_regression,
    constrained_least_squares_regression,
};
use faer::reborrow::{Reborrow, ReborrowMut};
use faer::{Mat, MatMut, MatRef};
use serde::{Deserialize, Serialize};
use std::borrow::Cow;
use tracking_core::CoreError;
use tracking_core::{
    Dataset, DynError, FrameMap, InputTransform, LiftedModel, LiftedState, Model, Pose, Run, Window,
};

/// A sequence of commands, one `Vec` per step, borrowed when no rate limit changes it.
type Commands<'a> = Cow<'a, [Vec<f64>]>;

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
    /// Model steps of command history the input rate limiter gets ahead of the lifting's own
    /// history (0 without limits): the time it takes to cross the training commands' range at
    /// the limited rate. A limiter started at the wrong value never drifts further from the
    /// true one and agrees with it once it has caught up with the command, which a command
    /// held for this long guarantees.
    #[serde(default)]
    pub rate_limit_warmup: usize,
    /// What the stability constraint did (any `stability` option but `unconstrained`; `None`
    /// for an unconstrained fit): the spectral radius and the one-step residual before and
    /// after. Optional in the file's JSON
    /// description, so the format stays version 3.
    #[serde(default)]
    pub stability: Option<StabilityReport>,
    /// Rows of `[A B]` set exactly rather than fitted ([`crate::InputRows::Exact`]: the
    /// constant and the input delays); 0 when every row was fitted.
    #[serde(default)]
    pub exact_rows: usize,
    /// Each command component's range over the training data, `[min, max]`, in the data's
    /// units (before any input transform): a controller driven outside it asks the model to
    /// extrapolate. Empty in a file written before it was recorded.
    #[serde(default)]
    pub command_ranges: Vec<[f64; 2]>,
}

/// Each command component's `[min, max]` over every run of `dataset` (validated: finite).
fn command_ranges(dataset: &Dataset) -> Vec<[f64; 2]> {
    let inputs = dataset.runs.first().map_or(0, Run::input_dim);
    let mut ranges = vec![[f64::INFINITY, f64::NEG_INFINITY]; inputs];
    for u in dataset.runs.iter().flat_map(|run| &run.inputs) {
        for (range, &value) in ranges.iter_mut().zip(u) {
            range[0] = range[0].min(value);
            range[1] = range[1].max(value);
        }
    }
    // A component without a value would be no range at all: then none is recorded.
    if ranges.iter().any(|[low, high]| low > high) {
        return Vec::new();
    }
    ranges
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
/// frame of the pose at lift time ([`LiftedState::frame`]).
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
    /// The lifted one-step residual covariance on held-out runs, when known (the model file's
    /// optional field; the JSON form does not carry it).
    #[serde(skip)]
    pub(crate) residual_covariance: Option<Mat<f64>>,
}

/// One snapshot pair: run, current index, frame origin index.
#[derive(Debug, Clone, Copy)]
struct Sample {
    run: usize,
    k: usize,
    origin: usize,
}

/// Threads that lift and scale the training states, when the machine has two (each row is
/// computed alone, so the results do not depend on the count); the regression's rows are
/// filled by the solvers' two threads, block by block.
const LIFT_THREADS: usize = 2;
/// Fewer states than this per thread are lifted on the calling thread alone.
const LIFT_MIN_ROWS_PER_THREAD: usize = 2048;

/// Where a column of the regression comes from: coordinate `j` of `z(k)` or of `z(k+1)`,
/// scaled input `i`, the bilinear product of scaled input `i` and `z_j(k)`, or output
/// component `i` in the sample's frame.
#[derive(Debug, Clone, Copy)]
enum ColumnSource {
    Start(usize),
    Next(usize),
    Input(usize),
    Bilinear(usize, usize),
    Output(usize),
}

/// The lifted states of a fit and, per snapshot pair, where its `z(k)` and `z(k+1)` are.
struct LiftedStates {
    /// `(distinct states x n_lift)`, row-major: raw as lifted, then scaled by
    /// [`LiftedStates::scale`] before the regression reads them.
    raw: Vec<f64>,
    n_lift: usize,
    /// Per sample, the row of `z(k)`.
    start: Vec<usize>,
    /// Per sample, the row of `z(k+1)`.
    next: Vec<usize>,
}

impl LiftedStates {
    fn row(&self, index: usize) -> &[f64] {
        &self.raw[index * self.n_lift..(index + 1) * self.n_lift]
    }

    /// Divides every state by the lifting's column scale (`raw / scale`, the operation of
    /// `Lifting::lift_checked`, so a row is that of lifting its window alone), once per distinct
    /// state rather than once per use, along contiguous rows so that the divisions vectorise;
    /// on up to [`LIFT_THREADS`] threads.
    fn scale(&mut self, column_scale: &[f64]) {
        let n_lift = self.n_lift;
        if n_lift == 0 {
            return;
        }
        let scale_rows = |raw: &mut [f64]| {
            for row in raw.chunks_exact_mut(n_lift) {
                for (value, scale) in row.iter_mut().zip(column_scale) {
                    *value /= scale;
                }
            }
        };
        let states = self.raw.len() / n_lift;
        if second_thread_available() && states >= LIFT_THREADS * LIFT_MIN_ROWS_PER_THREAD {
            let (first, second) = self.raw.split_at_mut(states.div_ceil(2) * n_lift);
            std::thread::scope(|scope| {
                scope.spawn(|| scale_rows(second));
                scale_rows(first);
            });
        } else {
            scale_rows(&mut self.raw);
        }
    }
}

/// A fit's data ready to lift: the runs' outputs (borrowed), their model inputs, and the
/// snapshot pairs.
struct Prepared<'a> {
    lifting: Lifting,
    outputs: Vec<&'a [Vec<f64>]>,
    model_inputs: Vec<Vec<Vec<f64>>>,
    samples: Vec<Sample>,
    input_scale: Vec<f64>,
}

impl Prepared<'_> {
    fn origin(&self, sample: Sample) -> Option<Pose> {
        match self.lifting.frame {
            Frame::World => None,
            Frame::Pose => {
                let o = &self.outputs[sample.run][sample.origin];
                Some(Pose::new(o[0], o[1], o[2]))
            }
        }
    }

    /// Lifts every state the snapshot pairs need, each distinct (run, time, frame) once:
    /// within a run and a frame, `z(k+1)` of one pair is `z(k)` of the next (in the pose
    /// frame that is the pair of lag + 1, when that lag is fitted). The rows are raw (the
    /// column scale is fitted from them) and computed on up to [`LIFT_THREADS`] threads; each
    /// row is the same whatever the thread count.
    fn lift_states(&self) -> LiftedStates {
        let n_lift = self.lifting.lifted_dim;
        let pose = self.lifting.frame == Frame::Pose;
        let lag = |sample: &Sample| if pose { sample.k - sample.origin } else { 0 };
        // Column of each fitted lag in the table below (`usize::MAX`: not fitted).
        let max_lag = self.samples.iter().map(lag).max().unwrap_or(0);
        let mut lag_column = vec![usize::MAX; max_lag + 2];
        let mut lag_columns = 0;
        for sample in &self.samples {
            let column = &mut lag_column[lag(sample)];
            if *column == usize::MAX {
                *column = lag_columns;
                lag_columns += 1;
            }
        }
        let mut states: Vec<Sample> = Vec::with_capacity(self.samples.len() + 64);
        let mut start = Vec::with_capacity(self.samples.len());
        let mut next = Vec::with_capacity(self.samples.len());
        // Row of (time, fitted lag) in the current run, `usize::MAX` when not lifted yet.
        // Pairs never cross runs, so one run's table is live at a time.
        let mut table: Vec<usize> = Vec::new();
        let mut table_run = usize::MAX;
        for sample in &self.samples {
            if sample.run != table_run {
                table_run = sample.run;
                table.clear();
                table.resize(self.outputs[sample.run].len() * lag_columns, usize::MAX);
            }
            let l = lag(sample);
            for (k, l, rows) in [
                (sample.k, l, &mut start),
                (sample.k + 1, if pose { l + 1 } else { 0 }, &mut next),
            ] {
                // A state at a lag that is not fitted belongs to this pair alone.
                let slot = match lag_column[l] {
                    usize::MAX => None,
                    column => Some(&mut table[k * lag_columns + column]),
                };
                match slot {
                    Some(slot) if *slot != usize::MAX => rows.push(*slot),
                    slot => {
                        if let Some(slot) = slot {
                            *slot = states.len();
                        }
                        rows.push(states.len());
                        states.push(Sample {
                            run: sample.run,
                            k,
                            origin: sample.origin,
                        });
                    }
                }
            }
        }
        let mut raw = vec![0.0; states.len() * n_lift];
        // The lifting threads inherit this thread's vector state: clean it first.
        clear_upper_simd_state();
        if n_lift > 0 && !states.is_empty() {
            let threads = if second_thread_available() {
                LIFT_THREADS
            } else {
                1
            }
            .min(states.len().div_ceil(LIFT_MIN_ROWS_PER_THREAD))
            .max(1);
            let chunk = states.len().div_ceil(threads);
            let lift_chunk = |states: &[Sample], raw: &mut [f64]| {
                let mut framed = Vec::new();
                for (state, z) in states.iter().zip(raw.chunks_exact_mut(n_lift)) {
                    self.lift_raw(*state, &mut framed, z);
                }
            };
            std::thread::scope(|scope| {
                let mut parts = states.chunks(chunk).zip(raw.chunks_mut(chunk * n_lift));
                let first = parts.next();
                for (states, raw) in parts {
                    scope.spawn(move || lift_chunk(states, raw));
                }
                if let Some((states, raw)) = first {
                    lift_chunk(states, raw);
                }
            });
        }
        LiftedStates {
            raw,
            n_lift,
            start,
            next,
        }
    }

    /// Raw lifted state `psi` at time `state.k` of its run, in the frame of `state.origin`.
    fn lift_raw(&self, state: Sample, framed: &mut Vec<f64>, z: &mut [f64]) {
        let h = self.lifting.history;
        let outputs = &self.outputs[state.run];
        let inputs = &self.model_inputs[state.run];
        let k = state.k;
        self.lifting.lift_raw(
            &outputs[k - h..=k],
            &inputs[k - h..k],
            self.origin(state),
            framed,
            z,
        );
    }

    /// Where each column of `[Phi | Y]` comes from: the regressor `[z, u'/s, (u'_i/s_i) z ...]`
    /// (`regressor` columns, the bilinear ones when there are that many) and the targets
    /// `z(k+1)`, or with `output_fit` the regressor `z` and the framed outputs (eq. 18).
    fn column_sources(&self, regressor: usize, output_fit: bool) -> Vec<ColumnSource> {
        let n_lift = self.lifting.lifted_dim;
        let m = self.input_scale.len();
        if output_fit {
            return (0..n_lift)
                .map(ColumnSource::Start)
                .chain((0..self.lifting.output_dim).map(ColumnSource::Output))
                .collect();
        }
        (0..regressor)
            .map(|j| {
                if j < n_lift {
                    ColumnSource::Start(j)
                } else if j < n_lift + m {
                    ColumnSource::Input(j - n_lift)
                } else {
                    let offset = j - n_lift - m;
                    ColumnSource::Bilinear(offset / n_lift, offset % n_lift)
                }
            })
            .chain((0..n_lift).map(ColumnSource::Next))
            .collect()
    }

    /// Rows `first..first + block.nrows()` of `[Phi | Y]` (columns from `sources`) from the
    /// cached states (scaled, see [`LiftedStates::scale`]), written a tile of rows at a time so that the tile's cached rows stay in L1 while each column of
    /// the tile is written contiguously.
    fn fill_rows(
        &self,
        states: &LiftedStates,
        sources: &[ColumnSource],
        first: usize,
        mut block: MatMut<'_, f64>,
    ) {
        const TILE: usize = 64;
        let n_lift = states.n_lift;
        let rows = block.nrows();
        let input = |sample: &Sample, input: usize| {
            self.model_inputs[sample.run][sample.k][input] / self.input_scale[input]
        };
        let mut framed = Vec::new();
        for tile in (0..rows).step_by(TILE) {
            let (begin, end) = (first + tile, first + (tile + TILE).min(rows));
            let samples = &self.samples[begin..end];
            for (j, source) in sources.iter().enumerate() {
                let column = block.rb_mut().col_mut(j).subrows_mut(tile, end - begin);
                // The work matrices are column-major: a column's rows are contiguous.
                let Some(column) = column.try_as_col_major_mut() else {
                    unreachable!("column {j} of a column-major block is contiguous")
                };
                let column = column.as_slice_mut();
                match *source {
                    ColumnSource::Start(j) | ColumnSource::Next(j) => {
                        let rows = match source {
                            ColumnSource::Start(_) => &states.start[begin..end],
                            _ => &states.next[begin..end],
                        };
                        for (value, &row) in column.iter_mut().zip(rows) {
                            *value = states.raw[row * n_lift + j];
                        }
                    }
                    ColumnSource::Input(i) => {
                        for (value, sample) in column.iter_mut().zip(samples) {
                            *value = input(sample, i);
                        }
                    }
                    ColumnSource::Bilinear(i, j) => {
                        let rows = &states.start[begin..end];
                        for ((value, sample), &row) in column.iter_mut().zip(samples).zip(rows) {
                            *value = input(sample, i) * states.raw[row * n_lift + j];
                        }
                    }
                    ColumnSource::Output(i) => {
                        for (value, &sample) in column.iter_mut().zip(samples) {
                            framed.clear();
                            self.framed_output(sample, &mut framed);
                            *value = framed[i];
                        }
                    }
                }
            }
        }
    }

    /// The output at the sample's time in the sample's frame, appended to `framed`.
    fn framed_output(&self, sample: Sample, framed: &mut Vec<f64>) {
        let y = &self.outputs[sample.run][sample.k];
        match self.origin(sample) {
            None => framed.extend_from_slice(y),
            Some(origin) => {
                framed.extend(Pose::new(y[0], y[1], y[2]).to_frame(origin).to_vec());
                framed.extend_from_slice(&y[3..]);
            }
        }
    }
}

/// The rows of one regression of a fit, filled block by block from the cached states and
/// checked for finite values as they are filled.
struct FitRows<'a> {
    prepared: &'a Prepared<'a>,
    states: &'a LiftedStates,
    sources: Vec<ColumnSource>,
    /// Columns of the regressor (the rest are targets).
    regressor: usize,
}

impl<'a> FitRows<'a> {
    /// The rows of the regression on the first `regressor` columns of `prepared`'s rows over
    /// `states` (with the output fit's sources when `output_fit`).
    fn new(
        prepared: &'a Prepared<'a>,
        states: &'a LiftedStates,
        regressor: usize,
        output_fit: bool,
    ) -> Self {
        Self {
            prepared,
            states,
            sources: prepared.column_sources(regressor, output_fit),
            regressor,
        }
    }

    /// A NaN or infinity in rows from `first` on: in the regressor, indexed row-major over
    /// the whole regressor as the assembled matrix would be; in the targets likewise.
    fn check_finite(&self, first: usize, block: MatRef<'_, f64>) -> Result<(), KoopmanError> {
        if block.is_all_finite() {
            return Ok(());
        }
        let targets = block.ncols() - self.regressor;
        for (what, offset, width) in [
            ("regressor", 0, self.regressor),
            ("regression targets", self.regressor, targets),
        ] {
            for j in 0..width {
                for i in 0..block.nrows() {
                    let value = block[(i, offset + j)];
                    if !value.is_finite() {
                        return Err(KoopmanError::Core(CoreError::NonFinite {
                            what,
                            index: (first + i) * width + j,
                            value,
                        }));
                    }
                }
            }
        }
        Ok(())
    }
}

impl RowSource for FitRows<'_> {
    fn fill(&self, first: usize, mut block: MatMut<'_, f64>) -> Result<(), KoopmanError> {
        self.prepared
            .fill_rows(self.states, &self.sources, first, block.rb_mut());
        self.check_finite(first, block.rb())
    }
}

impl KoopmanModel {
    /// Fits a model to a data set (eqs. 17-21): lifts every snapshot pair inside each run
    /// (never across runs), regresses `z(k+1)` on `[z(k), u'(k), u'_i(k) z(k)]` by QR or by
    /// the streaming normal equations, and obtains `C` by selection or least squares (eq. 18).
    ///
    /// # Errors
    /// [`KoopmanError::Core`] for an invalid data set (NaN, mismatched columns),
    /// [`KoopmanError::InvalidSetting`] for an invalid spec, [`KoopmanError::TooFewSamples`],
    /// [`KoopmanError::RankDeficient`] (e.g. a constant input column, with the advice to set a
    /// ridge).
    pub fn fit(dataset: &Dataset, spec: &ModelSpec) -> Result<Self, KoopmanError> {
        spec.validate()?;
        dataset.validate()?;
        if dataset.runs[0].output_dim() == 0 {
            // Otherwise it fails later as a constant input, or fits a model that predicts
            // nothing.
            return Err(KoopmanError::Core(CoreError::InvalidData {
                what: "data set",
                reason: "the runs have no outputs (dimension 0): there is nothing to model"
                    .to_owned(),
            }));
        }
        let data = &*model_rate_data(dataset, spec)?;
        let rate_limit_warmup = warmup_steps(dataset, &spec.input_rate_limits, data.runs[0].dt);
        let first = &data.runs[0];
        let n_out = first.output_dim();
        let mut prepared = prepare(data, spec, first.dt, n_out, first.input_dim())?;
        let n_lift = prepared.lifting.lifted_dim;
        let m = prepared.input_scale.len();
        let columns = regressor_columns(n_lift, m, spec.structure);
        let n_samples = prepared.samples.len();
        let history = prepared.lifting.history();
        let longest = data
            .runs
            .iter()
            .map(|run| run.outputs.len())
            .max()
            .unwrap_or(0);
        if longest < 2 {
            // No transition at all: the lifting is not to blame, whatever it looks back.
            return Err(KoopmanError::Core(CoreError::InvalidData {
                what: "data set",
                reason: format!(
                    "the longest run has {longest} sample(s): a run needs at least 2 samples \
                     (one transition) to fit on"
                ),
            }));
        }
        if n_samples == 0 && history + 1 >= longest {
            // Not "too few samples": no run is long enough for one lift, whatever the data.
            return Err(KoopmanError::InvalidSetting {
                name: "lifting history".to_owned(),
                reason: format!(
                    "the observables look {history} steps back, but the longest run has {longest} \
                     samples at the model's rate: shorten the lags or delays, or use longer runs"
                ),
            });
        }
        if n_samples < columns {
            return Err(KoopmanError::TooFewSamples {
                samples: n_samples,
                columns,
            });
        }
        check_inputs_vary(&prepared)?;
        let states = lift_and_scale_states(&mut prepared);
        let needs_c_fit = match spec.output_map {
            OutputMap::LeastSquares => true,
            OutputMap::Selection => false,
            OutputMap::Auto => prepared.lifting.state_offset().is_none(),
        };
        let rows = FitRows::new(&prepared, &states, columns, false);
        let output_rows = FitRows::new(&prepared, &states, n_lift, true);
        let constrained = spec.stability != Stability::Unconstrained;
        let split = match spec.input_rows {
            InputRows::Fitted => None,
            InputRows::Exact => {
                let exact_rows = prepared.lifting.exact_rows(&prepared.input_scale);
                (!exact_rows.is_empty()).then(|| ExactRows::new(columns, &exact_rows, n_lift))
            }
        };
        let solved = solve_regressions(
            spec,
            &rows,
            needs_c_fit.then_some(&output_rows),
            constrained || split.is_some(),
        )?;
        let (regression, stability) = match (solved.gram, &split) {
            (Some(gram), Some(split)) => {
                let reduced = split.reduced_gram(&gram);
                let fitted = split.fitted_least_squares(&reduced, solved.dynamics, spec.ridge)?;
                if constrained {
                    let before = split.full(fitted.coefficients.as_ref());
                    let (fitted, mut report) =
                        constrain(spec, fitted, &reduced, split.fitted.len())?;
                    let after = split.full(fitted.coefficients.as_ref());
                    report.radius_before =
                        split.spectral_radius(state_matrix(&before, n_lift).as_ref())?;
                    report.radius_after =
                        split.spectral_radius(state_matrix(&after, n_lift).as_ref())?;
                    report.residual_before = gram.relative_residual(before.as_ref());
                    report.residual_after = gram.relative_residual(after.as_ref());
                    (split.regression(&gram, fitted, after), Some(report))
                } else {
                    let full = split.full(fitted.coefficients.as_ref());
                    (split.regression(&gram, fitted, full), None)
                }
            }
            (Some(gram), None) => {
                let (regression, report) = constrain(spec, solved.dynamics, &gram, n_lift)?;
                (regression, Some(report))
            }
            (None, _) => (solved.dynamics, None),
        };
        drop(states);
        let (a, b, n) = dynamics_matrices(
            &regression.coefficients,
            n_lift,
            &prepared.input_scale,
            spec.structure,
        );
        let c = output_matrix(solved.output, &prepared.lifting, n_out)?;
        let rho = match &split {
            Some(split) => split.spectral_radius(a.as_ref())?,
            None => spectral_radius(a.as_ref())?,
        };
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
            warnings: spectral_radius_warnings(rho),
            rate_limit_warmup,
            stability,
            exact_rows: split
                .as_ref()
                .map_or(0, |split| n_lift - split.fitted.len()),
            command_ranges: command_ranges(dataset),
        };
        Ok(Self {
            a,
            b,
            c,
            n,
            lifting: prepared.lifting,
            spec: spec.clone(),
            training,
            residual_covariance: None,
        })
    }

    /// The model carrying `covariance` as its lifted one-step residual covariance (what
    /// [`LiftedModel::process_noise`] returns), e.g. from
    /// [`KoopmanModel::one_step_residual_statistics`] on held-out runs.
    ///
    /// # Errors
    /// [`KoopmanError::InvalidModel`] for a covariance that is not `n_lift x n_lift`,
    /// symmetric, finite, with a non-negative diagonal.
    pub fn with_residual_covariance(mut self, covariance: Mat<f64>) -> Result<Self, KoopmanError> {
        for j in 0..covariance.ncols() {
            for i in 0..covariance.nrows() {
                if !covariance[(i, j)].is_finite() {
                    return Err(KoopmanError::InvalidModel {
                        reason: format!(
                            "residual covariance has the non-finite value {} at ({i}, {j})",
                            covariance[(i, j)]
                        ),
                    });
                }
            }
        }
        crate::model_file::check_residual_covariance(&covariance, self.lifting.lifted_dim)?;
        self.residual_covariance = Some(covariance);
        Ok(self)
    }

    /// The lifted one-step residual covariance the model carries, when known.
    pub fn residual_covariance(&self) -> Option<&Mat<f64>> {
        self.residual_covariance.as_ref()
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
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) for a `z0` or input of the wrong length.
    pub fn rollout(
        &self,
        z0: &[f64],
        model_inputs: &[Vec<f64>],
    ) -> Result<Vec<Vec<f64>>, KoopmanError> {
        Ok(self.matrices()?.rollout(z0, model_inputs)?)
    }

    /// Predicts world-frame outputs after each of `future_inputs` (physical inputs) from a
    /// window of outputs and inputs (at least `history` past samples).
    ///
    /// # Errors
    /// As [`Lifting::lift`], and [`CoreError::Dimension`](tracking_core::CoreError::Dimension) / [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite)
    /// for the future inputs.
    pub fn predict_outputs(
        &self,
        outputs: &[Vec<f64>],
        inputs: &[Vec<f64>],
        future_inputs: &[Vec<f64>],
    ) -> Result<Vec<Vec<f64>>, KoopmanError> {
        let (history_inputs, future_inputs) = self.limited_commands(inputs, future_inputs)?;
        let (z, origin) = self.lifting.lift(outputs, &history_inputs, None)?;
        let model_inputs = self.lifting.model_inputs(&future_inputs)?;
        let predicted = self.rollout(&z, &model_inputs)?;
        Ok(match origin {
            None => predicted,
            Some(origin) => predicted
                .into_iter()
                .map(|y| to_world(&y, origin))
                .collect(),
        })
    }

    /// The history and future commands through the spec's rate limits, the future continuing
    /// from the last limited history command (both unchanged without limits).
    fn limited_commands<'a>(
        &self,
        history: &'a [Vec<f64>],
        future: &'a [Vec<f64>],
    ) -> Result<(Commands<'a>, Commands<'a>), KoopmanError> {
        let limits = &self.spec.input_rate_limits;
        if limits.is_empty() {
            return Ok((Cow::Borrowed(history), Cow::Borrowed(future)));
        }
        for (what, commands) in [("history input", history), ("future input", future)] {
            self.check_command_lengths(what, commands)?;
        }
        let dt = self.lifting.dt;
        let history = limit_commands(limits, dt, None, history);
        let future = limit_commands(limits, dt, history.last().map(Vec::as_slice), future);
        Ok((Cow::Owned(history), Cow::Owned(future)))
    }

    /// Checks that every command of `commands` has the input dimension; the error for the
    /// first that has not is named `what`.
    fn check_command_lengths(
        &self,
        what: &'static str,
        commands: &[Vec<f64>],
    ) -> Result<(), KoopmanError> {
        for command in commands {
            check_len(what, self.lifting.input_dim, command.len())?;
        }
        Ok(())
    }

    /// Checks matrix sizes against the lifting and finiteness (after decoding a file).
    pub(crate) fn check_consistency(&self) -> Result<(), KoopmanError> {
        self.lifting.check_consistency()?;
        let n = self.lifting.lifted_dim;
        let m = match self.lifting.input_transform {
            InputTransform::Identity => self.lifting.input_dim,
            _ => 2,
        };
        let matrices = self
            .matrices()
            .map_err(|error| KoopmanError::InvalidModel {
                reason: error.to_string(),
            })?;
        let got = (
            matrices.lifted_dim(),
            matrices.input_dim(),
            matrices.output_dim(),
        );
        let expected = (n, m, self.lifting.output_dim);
        if got != expected {
            return Err(KoopmanError::InvalidModel {
                reason: format!(
                    "(lifted, input, output) dimensions of A, B, C are {got:?}, the lifting \
                     needs {expected:?}"
                ),
            });
        }
        let ranges = &self.training.command_ranges;
        let ordered = |[low, high]: &[f64; 2]| low.is_finite() && high.is_finite() && low <= high;
        if !ranges.is_empty()
            && (ranges.len() != self.lifting.input_dim || !ranges.iter().all(ordered))
        {
            return Err(KoopmanError::InvalidModel {
                reason: format!(
                    "the training command ranges {ranges:?} are not one finite [min, max] per \
                     command ({} commands)",
                    self.lifting.input_dim
                ),
            });
        }
        Ok(())
    }
}

/// Columns of the dynamics regressor `[z(k), u'(k), u'_i(k) z(k)]`.
fn regressor_columns(n_lift: usize, m: usize, structure: Structure) -> usize {
    n_lift
        + m
        + if structure == Structure::Bilinear {
            m * n_lift
        } else {
            0
        }
}

/// A model input that is constant over the snapshot pairs cannot be identified, whatever the
/// ridge: refused, naming it.
fn check_inputs_vary(prepared: &Prepared<'_>) -> Result<(), KoopmanError> {
    let Some(&reference) = prepared.samples.first() else {
        return Ok(());
    };
    for input in 0..prepared.input_scale.len() {
        let value = prepared.model_inputs[reference.run][reference.k][input];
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
    Ok(())
}

/// Lifts every distinct state once, fits the lifting's column scale from the raw `z(k)` of
/// every pair, and scales each cached state once.
fn lift_and_scale_states(prepared: &mut Prepared<'_>) -> LiftedStates {
    let mut states = prepared.lift_states();
    let mut largest = vec![0.0f64; states.n_lift];
    for &row in &states.start {
        for (l, v) in largest.iter_mut().zip(states.row(row)) {
            *l = l.max(v.abs());
        }
    }
    prepared.lifting.fit_column_scale(&largest);
    states.scale(&prepared.lifting.column_scale);
    states
}

/// The stability option of `spec` applied to the regression `unconstrained` of the form
/// `gram`, whose first `n` regressors are the state coordinates of its `A`.
fn constrain(
    spec: &ModelSpec,
    unconstrained: Regression,
    gram: &Gram,
    n: usize,
) -> Result<(Regression, StabilityReport), KoopmanError> {
    let least_squares = match spec.stability {
        Stability::ConstrainedLeastSquares => {
            Some((InputTerms::Refitted, ConstrainedSolver::FirstStable))
        }
        Stability::ConstrainedLeastSquaresKeepInputs => {
            Some((InputTerms::Kept, ConstrainedSolver::FirstStable))
        }
        Stability::ConstrainedLeastSquaresOptimum => {
            Some((InputTerms::Refitted, ConstrainedSolver::Optimum))
        }
        Stability::ConstrainedLeastSquaresOptimumKeepInputs => {
            Some((InputTerms::Kept, ConstrainedSolver::Optimum))
        }
        Stability::ConstrainedLeastSquaresOptimumClusters => {
            Some((InputTerms::Refitted, ConstrainedSolver::OptimumClusters))
        }
        Stability::Constrained | Stability::Unconstrained => None,
    };
    match least_squares {
        Some((input_terms, solver)) => constrained_least_squares_regression(
            unconstrained,
            gram,
            n,
            spec.ridge,
            input_terms,
            solver,
        ),
        None => constrain_regression(unconstrained, gram, n, spec.ridge),
    }
}

/// [`InputRows::Exact`]: the coordinates whose rows are exact, and the regression of the
/// others with those coordinates moved among the regressors of the input's kind. The
/// regressors are reordered as `[fitted coordinates, exact coordinates, inputs and the rest]`
/// and only the fitted coordinates are targets, so the reduced problem's `A` is the block of
/// the fitted coordinates: the full `A` is block triangular (an exact row reads exact
/// coordinates and inputs only) and its other eigenvalues are the exact block's.
struct ExactRows {
    /// Coordinates fitted by the regression, in order.
    fitted: Vec<usize>,
    /// Regressor `i` of the reduced problem is regressor `order[i]` of the full one.
    order: Vec<usize>,
    /// The exact columns of `K` (`p x n`, zero in the fitted coordinates' columns).
    exact: Mat<f64>,
}

impl ExactRows {
    /// The split of `n` state coordinates among `p` regressors by the exact `rows`.
    fn new(p: usize, rows: &[(usize, Vec<(usize, f64)>)], n: usize) -> Self {
        let mut is_exact = vec![false; n];
        let mut exact = Mat::<f64>::zeros(p, n);
        for (target, entries) in rows {
            is_exact[*target] = true;
            for &(column, value) in entries {
                exact[(column, *target)] = value;
            }
        }
        let fitted: Vec<usize> = (0..n).filter(|&i| !is_exact[i]).collect();
        let order = fitted
            .iter()
            .copied()
            .chain((0..n).filter(|&i| is_exact[i]))
            .chain(n..p)
            .collect();
        Self {
            fitted,
            order,
            exact,
        }
    }

    /// The quadratic form of the fitted coordinates' regression. The exact coordinates'
    /// targets are linear in the regressors (`Y_e = Phi K_e`), so their share of `||Y||^2`
    /// is `tr(K_e' G K_e)`.
    fn reduced_gram(&self, gram: &Gram) -> Gram {
        let p = self.order.len();
        let gk = &gram.g * &self.exact;
        let mut exact_squared = 0.0;
        for j in 0..self.exact.ncols() {
            for i in 0..p {
                exact_squared += self.exact[(i, j)] * gk[(i, j)];
            }
        }
        Gram {
            g: Mat::from_fn(p, p, |i, j| gram.g[(self.order[i], self.order[j])]),
            v: Mat::from_fn(p, self.fitted.len(), |i, j| {
                gram.v[(self.order[i], self.fitted[j])]
            }),
            targets_squared: (gram.targets_squared - exact_squared).max(0.0),
            samples: gram.samples,
        }
    }

    /// The ridge least squares of the reduced problem, `(G + N lambda I) K = V`.
    fn fitted_least_squares(
        &self,
        reduced: &Gram,
        full: Regression,
        ridge: f64,
    ) -> Result<Regression, KoopmanError> {
        let mut h = reduced.g.clone();
        for i in 0..h.nrows() {
            h[(i, i)] += reduced.samples as f64 * ridge;
        }
        let llt = h.llt(faer::Side::Lower).map_err(|_| KoopmanError::Numerical {
            what: "cholesky of the normal equations of the fitted rows (input_rows = \"exact\"; a ridge > 0 makes them definite)",
        })?;
        use faer::linalg::solvers::Solve;
        let coefficients = llt.solve(&reduced.v);
        Ok(Regression {
            residual: reduced.relative_residual(coefficients.as_ref()),
            coefficients,
            ..full
        })
    }

    /// `rho(A)` of the block triangular `A` of such a fit, from its two diagonal blocks: their
    /// eigenvalues are `A`'s in exact arithmetic, while computed from the whole matrix the
    /// constant's exact 1 sits next to the fitted block's eigenvalues just inside the circle
    /// and rounds to either side of 1 (by 1e-8 and more for a defective cluster).
    fn spectral_radius(&self, a: MatRef<'_, f64>) -> Result<f64, KoopmanError> {
        block_radius(a, &self.fitted)
    }

    /// The full `K` from the reduced problem's coefficients and the exact columns.
    fn full(&self, reduced: MatRef<'_, f64>) -> Mat<f64> {
        let mut k = self.exact.clone();
        for (j, &target) in self.fitted.iter().enumerate() {
            for (i, &column) in self.order.iter().enumerate() {
                k[(column, target)] = reduced[(i, j)];
            }
        }
        k
    }

    /// The fit with the full coefficients `full` of `fitted` and their residual over every
    /// target.
    fn regression(&self, gram: &Gram, fitted: Regression, full: Mat<f64>) -> Regression {
        Regression {
            residual: gram.relative_residual(full.as_ref()),
            coefficients: full,
            ..fitted
        }
    }
}

/// The larger spectral radius of `A`'s diagonal blocks on `fitted` and on the other indices.
fn block_radius(a: MatRef<'_, f64>, fitted: &[usize]) -> Result<f64, KoopmanError> {
    let others: Vec<usize> = (0..a.nrows()).filter(|i| !fitted.contains(i)).collect();
    let block = |indices: &[usize]| {
        Mat::from_fn(indices.len(), indices.len(), |i, j| {
            a[(indices[i], indices[j])]
        })
    };
    let mut radius = 0.0_f64;
    for indices in [fitted, &others[..]] {
        if !indices.is_empty() {
            radius = radius.max(spectral_radius(block(indices).as_ref())?);
        }
    }
    Ok(radius)
}

/// The regressions of a fit: the dynamics `K`, the output map when it is fitted, and the
/// quadratic form of the dynamics problem when a stability constraint needs it.
struct SolvedRegressions {
    dynamics: Regression,
    output: Option<Regression>,
    gram: Option<Gram>,
}

/// Solves the dynamics regression (and the output one, when given) by the spec's solver.
fn solve_regressions(
    spec: &ModelSpec,
    rows: &FitRows<'_>,
    output_rows: Option<&FitRows<'_>>,
    want_gram: bool,
) -> Result<SolvedRegressions, KoopmanError> {
    let n_samples = rows.prepared.samples.len();
    match spec.solver {
        Solver::Qr => {
            let solve = |rows: &FitRows<'_>, want_gram: bool| {
                solve_qr_rows_with_gram(
                    n_samples,
                    rows.regressor,
                    rows.sources.len() - rows.regressor,
                    spec.ridge,
                    rows,
                    want_gram,
                )
            };
            let (dynamics, gram) = solve(rows, want_gram)?;
            let output = output_rows
                .map(|rows| solve(rows, false).map(|(fit, _)| fit))
                .transpose()?;
            Ok(SolvedRegressions {
                dynamics,
                output,
                gram,
            })
        }
        Solver::NormalEquations => {
            let equations = normal_equations(rows, n_samples)?;
            let dynamics = equations.solve(spec.ridge)?;
            let output = output_rows
                .map(|rows| normal_equations(rows, n_samples)?.solve(spec.ridge))
                .transpose()?;
            Ok(SolvedRegressions {
                dynamics,
                output,
                gram: want_gram.then(|| equations.gram()),
            })
        }
    }
}

/// `A`, `B` and the `N_i` from the coefficients `K` of the scaled regression (`B` and `N_i`
/// divided by the input scale, so they act on the unscaled `u'`).
fn dynamics_matrices(
    k: &Mat<f64>,
    n_lift: usize,
    input_scale: &[f64],
    structure: Structure,
) -> (Mat<f64>, Mat<f64>, Vec<Mat<f64>>) {
    let m = input_scale.len();
    let a = state_matrix(k, n_lift);
    let b = Mat::from_fn(n_lift, m, |i, j| k[(n_lift + j, i)] / input_scale[j]);
    let n = if structure == Structure::Bilinear {
        (0..m)
            .map(|input| {
                let offset = n_lift + m + input * n_lift;
                Mat::from_fn(n_lift, n_lift, |i, j| {
                    k[(offset + j, i)] / input_scale[input]
                })
            })
            .collect()
    } else {
        Vec::new()
    };
    (a, b, n)
}

/// `C`: the fitted output map, or the selection of the `state` observable (undoing its
/// column scale).
fn output_matrix(
    output_regression: Option<Regression>,
    lifting: &Lifting,
    n_out: usize,
) -> Result<Mat<f64>, KoopmanError> {
    if let Some(output) = output_regression {
        return Ok(output.coefficients.transpose().to_owned());
    }
    let offset = lifting
        .state_offset()
        .ok_or_else(|| invalid("output_map", "\"selection\" needs the \"state\" observable"))?;
    let scale = &lifting.column_scale;
    Ok(Mat::from_fn(n_out, lifting.lifted_dim, |i, j| {
        if j == offset + i { scale[j] } else { 0.0 }
    }))
}

/// The fit's warnings about a spectral radius `rho` of `A`.
fn spectral_radius_warnings(rho: f64) -> Vec<String> {
    let mut warnings = Vec::new();
    if rho > SPECTRAL_RADIUS_WARNING {
        warnings.push(format!(
            "spectral radius of A is {rho:.6} > {SPECTRAL_RADIUS_WARNING}: long rollouts may \
             diverge; consider a ridge"
        ));
    }
    warnings
}

/// Rows gathered per `NormalEquations::add` (its own block size, so each block is multiplied
/// in place).
const NORMAL_EQUATION_FILL_ROWS: usize = 1024;

/// The normal equations of `rows` (`n_samples` of them), filled a block at a time into one
/// cache-sized buffer and added in row order; the two halves of a large problem on two
/// threads (split by the row count alone, as the QR's), their sums then added.
fn normal_equations(rows: &FitRows<'_>, n_samples: usize) -> Result<NormalEquations, KoopmanError> {
    if n_samples < 2 * LIFT_MIN_ROWS_PER_THREAD {
        return normal_equations_of(rows, 0, n_samples);
    }
    let half = n_samples / 2;
    let (first, second) = if second_thread_available() {
        // The spawned thread inherits this thread's vector state, and fills rows by scalar code.
        clear_upper_simd_state();
        std::thread::scope(|scope| {
            let second = scope.spawn(|| normal_equations_of(rows, half, n_samples - half));
            let first = normal_equations_of(rows, 0, half);
            let second = second
                .join()
                .unwrap_or_else(|payload| std::panic::resume_unwind(payload));
            (first, second)
        })
    } else {
        (
            normal_equations_of(rows, 0, half),
            normal_equations_of(rows, half, n_samples - half),
        )
    };
    // The first half's error first, so that the error reported does not depend on timing.
    let (first, second) = (first?, second?);
    let merged = first.merge(&second);
    clear_upper_simd_state();
    Ok(merged)
}

/// [`normal_equations`] of rows `first..first + count`, on the calling thread.
fn normal_equations_of(
    rows: &FitRows<'_>,
    first: usize,
    count: usize,
) -> Result<NormalEquations, KoopmanError> {
    let width = rows.sources.len();
    let targets = width - rows.regressor;
    let mut normal = NormalEquations::new(rows.regressor, targets);
    let mut block = Mat::<f64>::zeros(NORMAL_EQUATION_FILL_ROWS.min(count), width);
    for start in (0..count).step_by(NORMAL_EQUATION_FILL_ROWS) {
        let len = NORMAL_EQUATION_FILL_ROWS.min(count - start);
        let mut filled = block.as_mut().subrows_mut(0, len);
        // The fill is scalar code, and follows the products of the previous block.
        clear_upper_simd_state();
        rows.fill(first + start, filled.rb_mut())?;
        let filled = filled.rb();
        normal.add(
            filled.subcols(0, rows.regressor),
            filled.subcols(rows.regressor, targets),
        )?;
    }
    Ok(normal)
}

/// The data as the model sees it: resampled to the model's rate (`spec.stride`) and the
/// commands through the spec's rate limits; borrowed when neither applies.
pub(crate) fn model_rate_data<'a>(
    dataset: &'a Dataset,
    spec: &ModelSpec,
) -> Result<std::borrow::Cow<'a, Dataset>, KoopmanError> {
    let mut data = std::borrow::Cow::Borrowed(dataset);
    if spec.stride > 1 {
        data = std::borrow::Cow::Owned(resample_dataset(&data, spec.stride)?);
        // Every run shorter than one model step is dropped; with none left there is nothing
        // to fit, and the callers read the first run.
        if data.runs.is_empty() {
            let longest = dataset.runs.iter().map(|run| run.outputs.len()).max();
            return Err(invalid(
                "stride",
                format!(
                    "{} data steps per model step needs runs of at least {} samples, but the \
                     longest run has {} samples: use a smaller stride or longer runs",
                    spec.stride,
                    spec.stride + 1,
                    longest.unwrap_or(0)
                ),
            ));
        }
    }
    if !spec.input_rate_limits.is_empty() {
        data = std::borrow::Cow::Owned(limit_dataset(&data, &spec.input_rate_limits)?);
    }
    Ok(data)
}

/// Every run's commands through the rate limits (each run's limiter starting settled at its
/// first command).
pub(crate) fn limit_dataset(
    data: &Dataset,
    limits: &[InputRateLimit],
) -> Result<Dataset, KoopmanError> {
    let input_dim = data.runs.first().map_or(0, |run| run.input_dim());
    rate_limit::check_inputs(limits, input_dim)?;
    let runs = data
        .runs
        .iter()
        .map(|run| Run {
            inputs: limit_commands(limits, run.dt, None, &run.inputs),
            ..run.clone()
        })
        .collect();
    Ok(Dataset { runs })
}

/// Steps of `dt` the slowest rate limit needs to cross its command's range in `data`.
fn warmup_steps(data: &Dataset, limits: &[InputRateLimit], dt: f64) -> usize {
    limits
        .iter()
        .map(|limit| {
            let values = data
                .runs
                .iter()
                .flat_map(|run| run.inputs.iter().filter_map(|u| u.get(limit.input)));
            let (low, high) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| {
                (l.min(v), h.max(v))
            });
            let span = (high - low).max(0.0);
            (span / (limit.rate * dt)).ceil() as usize
        })
        .max()
        .unwrap_or(0)
}

/// An output in the frame of `origin` back in the world frame.
fn to_world(y: &[f64], origin: Pose) -> Vec<f64> {
    let mut world = Pose::new(y[0], y[1], y[2]).from_frame(origin).to_vec();
    world.extend_from_slice(&y[3..]);
    world
}

fn prepare<'a>(
    data: &'a Dataset,
    spec: &ModelSpec,
    dt: f64,
    output_dim: usize,
    input_dim: usize,
) -> Result<Prepared<'a>, KoopmanError> {
    // Scalar code runs slowly after a faer product until this (see the function).
    clear_upper_simd_state();
    let mut lifting = Lifting::unfitted(spec, dt, output_dim, input_dim)?;
    let h = lifting.history;
    let outputs: Vec<&[Vec<f64>]> = data.runs.iter().map(|run| run.outputs.as_slice()).collect();
    let model_inputs = data
        .runs
        .iter()
        .map(|run| lifting.model_inputs(&run.inputs))
        .collect::<Result<Vec<_>, _>>()?;
    let lags: Vec<usize> = match spec.frame {
        Frame::World => vec![0],
        Frame::Pose => spec.frame_lags.clone(),
    };
    // A lag no run is long enough for would add no pair, and the fit would silently go on
    // with fewer.
    let longest = data.runs.iter().map(|r| r.transitions()).max().unwrap_or(0);
    if let Some(&lag) = lags.iter().find(|&&lag| lag > 0 && lag >= longest) {
        return Err(KoopmanError::InvalidSetting {
            name: "frame_lags".to_owned(),
            reason: format!(
                "lag {lag} is not shorter than the longest run ({longest} transitions): it adds \
                 no snapshot pair; drop it or use longer runs"
            ),
        });
    }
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
        prepared.framed_output(sample, &mut currents);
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
        self.lifting.history + self.training.rate_limit_warmup
    }

    fn predict(
        &self,
        window: Window<'_>,
        future_inputs: &[Vec<f64>],
    ) -> Result<Vec<Vec<f64>>, DynError> {
        Ok(self.predict_outputs(window.outputs, window.inputs, future_inputs)?)
    }
}

thread_local! {
    /// The buffers of [`LiftedModel::lift_into`], one set per thread: the model is shared
    /// (`Arc`) between controllers running on several threads, and a control step must not
    /// allocate once they have grown to the window's size.
    static LIFT_BUFFERS: std::cell::RefCell<LiftBuffers> =
        std::cell::RefCell::new(LiftBuffers::default());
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

    fn lift(&self, window: Window<'_>) -> Result<LiftedState, DynError> {
        let (history, _) = self.limited_commands(window.inputs, &[])?;
        let (z, frame) = self.lifting.lift(window.outputs, &history, None)?;
        Ok(LiftedState { z, frame })
    }

    fn lift_into(&self, window: Window<'_>, state: &mut LiftedState) -> Result<(), DynError> {
        LIFT_BUFFERS.with(|buffers| -> Result<(), DynError> {
            let mut buffers = buffers.borrow_mut();
            let LiftBuffers {
                limited,
                model_inputs,
                framed,
            } = &mut *buffers;
            let limits = &self.spec.input_rate_limits;
            let inputs: &[Vec<f64>] = if limits.is_empty() {
                window.inputs
            } else {
                self.check_command_lengths("history input", window.inputs)?;
                rate_limit::limit_commands_into(limits, self.lifting.dt, window.inputs, limited);
                limited
            };
            state.frame = self.lifting.lift_into(
                window.outputs,
                inputs,
                model_inputs,
                framed,
                &mut state.z,
            )?;
            Ok(())
        })
    }

    fn frame_map(&self) -> Result<Option<FrameMap>, DynError> {
        Ok(self.lifting.frame_map()?)
    }

    fn process_noise(&self) -> Option<MatRef<'_, f64>> {
        self.residual_covariance.as_ref().map(Mat::as_ref)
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
        // Boxed as a `KoopmanError::Core` like the crate's other errors, not as a bare
        // `CoreError`.
        check_len("window output", self.output_dim, current.len()).map_err(KoopmanError::Core)?;
        Ok(vec![current.to_vec(); future_inputs.len()])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::regression::solve_qr_rows;
    use crate::spec::{CentreSelection, Observable, RbfKernel};
    use rand::{RngExt, SeedableRng};
    use tracking_core::Run;

    /// Three runs of unequal length of a randomly driven pose `(x, y, yaw)` with inputs
    /// `(v, delta)`.
    fn poses(seed: u64) -> Dataset {
        poses_of(seed, &[60, 45, 70])
    }

    /// Runs of `steps` steps each of a randomly driven pose.
    fn poses_of(seed: u64, steps: &[usize]) -> Dataset {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let runs = steps
            .iter()
            .copied()
            .map(|steps| {
                let mut pose: [f64; 3] = [
                    rng.random_range(-2.0..2.0),
                    0.5,
                    rng.random_range(-3.0..3.0),
                ];
                let mut outputs = vec![pose.to_vec()];
                let mut inputs = Vec::new();
                for _ in 0..steps {
                    let u: [f64; 2] = [rng.random_range(0.5..2.0), rng.random_range(-0.4..0.4)];
                    pose = [
                        pose[0] + 0.05 * u[0] * pose[2].cos(),
                        pose[1] + 0.05 * u[0] * pose[2].sin(),
                        pose[2] + 0.05 * u[0] * u[1].tan(),
                    ];
                    outputs.push(pose.to_vec());
                    inputs.push(u.to_vec());
                }
                Run {
                    dt: 0.05,
                    outputs,
                    inputs,
                }
            })
            .collect();
        Dataset { runs }
    }

    #[test]
    fn regression_rows_from_cached_states_equal_each_pair_lifted_alone_bit_for_bit() {
        let observables = vec![
            Observable::Output,
            Observable::Constant,
            Observable::Rbf {
                kernel: RbfKernel::Gaussian,
                count: 6,
                width: 0.7,
                components: vec![0, 1, 2],
                selection: CentreSelection::RandomSamples,
                seed: 3,
                centres: None,
            },
            Observable::OutputDelays {
                components: vec![2],
                delays: 2,
            },
            Observable::FilteredInputs {
                components: vec![0, 1],
                time_constants: vec![0.1],
                window_factor: 3.0,
            },
        ];
        let data = poses(5);
        for frame in [Frame::World, Frame::Pose] {
            let spec = ModelSpec {
                frame,
                frame_lags: if frame == Frame::Pose {
                    vec![0, 1, 3]
                } else {
                    vec![0]
                },
                ..ModelSpec::with_observables(observables.clone())
            };
            let mut prepared = prepare(&data, &spec, 0.05, 3, 2).expect("prepare");
            let (n_lift, h) = (prepared.lifting.lifted_dim, prepared.lifting.history);
            assert!(h >= 2);
            let mut states = prepared.lift_states();
            // A column scale other than one, so that scaling after caching is checked too.
            let scale: Vec<f64> = (0..n_lift).map(|j| 0.75 + 0.5 * j as f64).collect();
            states.scale(&scale);
            prepared.lifting.column_scale = scale;
            let (samples, m) = (prepared.samples.len(), prepared.input_scale.len());
            // Two blocks of uneven length, so that the row offset of a block is checked too.
            let sources = prepared.column_sources(n_lift + m, false);
            let mut rows = Mat::<f64>::zeros(samples, sources.len());
            let split = samples / 3;
            prepared.fill_rows(&states, &sources, 0, rows.as_mut().subrows_mut(0, split));
            prepared.fill_rows(
                &states,
                &sources,
                split,
                rows.as_mut().subrows_mut(split, samples - split),
            );
            let (phi, targets) = rows.split_at_col(n_lift + m);
            let output_sources = prepared.column_sources(n_lift, true);
            let mut output_rows = Mat::<f64>::zeros(samples, output_sources.len());
            prepared.fill_rows(&states, &output_sources, 0, output_rows.as_mut());
            let (mut framed, mut z, mut z_next) =
                (Vec::new(), vec![0.0; n_lift], vec![0.0; n_lift]);
            for (i, &sample) in prepared.samples.iter().enumerate() {
                // The reference: both windows of the pair lifted alone, in the pair's frame.
                let outputs = &prepared.outputs[sample.run];
                let inputs = &prepared.model_inputs[sample.run];
                let (k, origin) = (sample.k, prepared.origin(sample));
                let lifting = &prepared.lifting;
                lifting.lift_checked(
                    &outputs[k - h..=k],
                    &inputs[k - h..k],
                    origin,
                    &mut framed,
                    &mut z,
                );
                lifting.lift_checked(
                    &outputs[k + 1 - h..=k + 1],
                    &inputs[k + 1 - h..k + 1],
                    origin,
                    &mut framed,
                    &mut z_next,
                );
                let bits = |row: Vec<f64>| row.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                let phi_row = (0..n_lift).map(|j| phi[(i, j)]).collect();
                let target_row = (0..n_lift).map(|j| targets[(i, j)]).collect();
                assert_eq!(bits(phi_row), bits(z.clone()), "{frame:?}, sample {i}");
                assert_eq!(
                    bits(target_row),
                    bits(z_next.clone()),
                    "{frame:?}, sample {i}"
                );
                // The input columns: u' divided by the input scale.
                for (input, scale) in prepared.input_scale.iter().enumerate() {
                    let u = inputs[k][input] / scale;
                    assert_eq!(phi[(i, n_lift + input)].to_bits(), u.to_bits());
                }
                // The output fit's rows: z(k), then the output in the pair's frame.
                let y = &outputs[k];
                let framed_y = match origin {
                    None => y.clone(),
                    Some(origin) => Pose::new(y[0], y[1], y[2]).to_frame(origin).to_vec(),
                };
                let output_row = (0..n_lift + 3).map(|j| output_rows[(i, j)]).collect();
                assert_eq!(bits(output_row), bits([z.clone(), framed_y].concat()));
            }
            let lifted = states.raw.len() / n_lift;
            let times: usize = data.runs.iter().map(|run| run.transitions() + 1 - h).sum();
            match frame {
                // Every time of a run from the history on, once.
                Frame::World => assert_eq!(lifted, times),
                // z(k+1) at lag 0 is z(k+1) at lag 1; lags 1 and 3 need their own z(k+1).
                Frame::Pose => assert!(lifted < 2 * prepared.samples.len() - times / 2),
            }
        }
    }

    /// A bilinear fit's prepared rows on 5,100 samples (two halves of partial blocks for the
    /// QR) of `data` (`poses_of(8, &[2600, 2500])`), states lifted and the column scale
    /// fitted as `fit` does; with a constant
    /// observable, whose bilinear columns repeat the input columns.
    fn long_fit_rows(data: &Dataset, constant: bool) -> (Prepared<'_>, LiftedStates, usize) {
        let mut observables = vec![
            Observable::Output,
            Observable::Rbf {
                kernel: RbfKernel::Gaussian,
                count: 8,
                width: 0.7,
                components: vec![0, 1, 2],
                selection: CentreSelection::RandomSamples,
                seed: 4,
                centres: None,
            },
        ];
        if constant {
            observables.push(Observable::Constant);
        }
        let spec = ModelSpec {
            structure: Structure::Bilinear,
            ..ModelSpec::with_observables(observables)
        };
        let mut prepared = prepare(data, &spec, 0.05, 3, 2).expect("prepare");
        let mut states = prepared.lift_states();
        let n_lift = states.n_lift;
        let mut largest = vec![0.0f64; n_lift];
        for &row in &states.start {
            for (l, v) in largest.iter_mut().zip(states.row(row)) {
                *l = l.max(v.abs());
            }
        }
        prepared.lifting.fit_column_scale(&largest);
        states.scale(&prepared.lifting.column_scale);
        let columns = n_lift + 2 + 2 * n_lift;
        (prepared, states, columns)
    }

    fn relative_difference(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> f64 {
        (a - b).norm_max() / b.norm_max()
    }

    #[test]
    fn block_fed_solves_equal_the_solves_of_the_assembled_matrix() {
        let data = poses_of(8, &[2600, 2500]);
        let (prepared, states, columns) = long_fit_rows(&data, false);
        let samples = prepared.samples.len();
        assert!(samples >= 4096 && (samples / 2) % 1024 != 0, "{samples}");
        // Relative residuals to 1e-10 of theirs; the output fit's is zero up to rounding
        // (its targets are the state coordinates of the regressor), so within 1e-12 there.
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-10 * b.max(1e-2);
        for output_fit in [false, true] {
            let regressor = if output_fit { states.n_lift } else { columns };
            let rows = FitRows::new(&prepared, &states, regressor, output_fit);
            let width = rows.sources.len();
            // The reference: the whole [Phi | Y] assembled, then solved by the public paths.
            let mut assembled = Mat::<f64>::zeros(samples, width);
            prepared.fill_rows(&states, &rows.sources, 0, assembled.as_mut());
            let (phi, y) = assembled.split_at_col(regressor);
            for ridge in [0.0, 1e-6] {
                let fed = solve_qr_rows(samples, regressor, width - regressor, ridge, &rows)
                    .expect("block-fed qr");
                let whole = crate::regression::solve_qr(phi, y, ridge).expect("qr");
                let fed_k = fed.coefficients.as_ref();
                assert!(relative_difference(fed_k, whole.coefficients.as_ref()) < 1e-10);
                assert!(close(fed.residual, whole.residual));
                assert!((fed.condition_number / whole.condition_number - 1.0).abs() < 1e-10);
                assert_eq!((fed.rank, fed.samples), (whole.rank, samples));
                let fed_normal = normal_equations(&rows, samples)
                    .expect("block-fed normal equations")
                    .solve(ridge)
                    .expect("normal solve");
                let mut normal = NormalEquations::new(regressor, width - regressor);
                normal.add(phi, y).expect("add");
                let whole_normal = normal.solve(ridge).expect("normal solve");
                assert!(
                    relative_difference(
                        fed_normal.coefficients.as_ref(),
                        whole_normal.coefficients.as_ref()
                    ) < 1e-10
                );
                // The normal equations' squared residual is `||Y||^2 - 2 <K, V> + <K, G K>`
                // over `||Y||^2`, a difference of terms of size one: its rounding is absolute.
                let (fed_r, whole_r) = (fed_normal.residual, whole_normal.residual);
                assert!((fed_r * fed_r - whole_r * whole_r).abs() < 1e-13);
            }
        }
    }

    #[test]
    fn a_non_finite_lifted_state_is_a_regressor_error_naming_its_index() {
        let data = poses_of(8, &[2600, 2500]);
        let (prepared, mut states, columns) = long_fit_rows(&data, false);
        let (sample, coordinate) = (3100, 2);
        let row = states.start[sample];
        states.raw[row * states.n_lift + coordinate] = f64::NAN;
        let rows = FitRows::new(&prepared, &states, columns, false);
        let samples = prepared.samples.len();
        let qr = solve_qr_rows(samples, columns, states.n_lift, 0.0, &rows).map(|_| ());
        let normal = normal_equations(&rows, samples).map(|_| ());
        for result in [qr, normal] {
            match result {
                Err(KoopmanError::Core(CoreError::NonFinite { what, index, value })) => {
                    assert_eq!(what, "regressor");
                    // Row-major over the regressor, the row of the first pair that uses z.
                    let first_use = states.start.iter().position(|&r| r == row).expect("used");
                    assert_eq!(index, first_use * columns + coordinate);
                    assert!(value.is_nan());
                }
                other => panic!("unexpected {other:?}"),
            }
        }
    }

    #[test]
    fn a_rank_deficient_block_fed_regressor_names_its_constant_column() {
        let data = poses_of(8, &[2600, 2500]);
        let (prepared, states, columns) = long_fit_rows(&data, true);
        let rows = FitRows::new(&prepared, &states, columns, false);
        let samples = prepared.samples.len();
        let n_lift = states.n_lift;
        match solve_qr_rows(samples, columns, n_lift, 0.0, &rows) {
            Err(KoopmanError::RankDeficient {
                rank,
                columns: reported,
                detail,
            }) => {
                // The constant observable is the last coordinate; its two bilinear columns
                // repeat the two input columns.
                assert_eq!((rank, reported), (columns - 2, columns));
                assert!(detail.contains(&format!("[{}]", n_lift - 1)), "{detail}");
            }
            other => panic!("unexpected {other:?}"),
        }
    }
}
