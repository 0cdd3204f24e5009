//! [`LiftedKalmanFilter`]: the Kalman filter on the augmented state `x = (z, d)` of the
//! lifted model and the offset-free disturbance model, with a fixed or innovation-estimated
//! measurement noise. Every buffer is allocated at construction; `predict` and `update` only
//! write into them.

pub use crate::deviation::DeviationSource;
use crate::deviation::DeviationTracker;
use crate::error::EstimatorError;
use crate::linalg::{
    SparseColumns, Square, asymmetry, cholesky_in_place, factor_rows_into, solve_lower_flat,
    solve_upper_flat, symmetrise,
};
use crate::model::{DisturbanceModel, LiftedSystem, check_finite, check_finite_slice, check_shape};
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatRef, Par};
use tracking_core::CoreError;
use tracking_core::wrap_angle;

/// Relative asymmetry tolerated in a covariance given to the filter.
const SYMMETRY_TOLERANCE: f64 = 1e-9;

/// Where the measurement noise covariance `R` comes from.
#[derive(Debug, Clone)]
pub enum MeasurementNoise {
    /// `R` is known (the sensor's datasheet, or a calibration), `p x p`, positive definite.
    Fixed(Mat<f64>),
    /// `R` is estimated from the post-update residuals with exponential forgetting
    /// (Akhlaghi, Zhou and Huang 2017): after each update,
    /// `R <- lambda R + (1 - lambda) (eps eps' + C_a P+ C_a')`, `eps = y - C_a x+`. With the
    /// optimal gain `E[eps eps'] = R - C_a P+ C_a'`, so the true `R` is the fixed point; the
    /// estimate is a sum of positive semidefinite terms and stays positive definite. The
    /// memory is about `1 / (1 - lambda)` updates.
    Estimated {
        /// The starting `R`, `p x p`, positive definite (a generous guess is fine).
        initial: Mat<f64>,
        /// The forgetting factor `lambda`, in `(0, 1)`.
        forgetting: f64,
    },
}

/// Covariance matching of the disturbance noise `Q_d` on the innovations (Akhlaghi, Zhou
/// and Huang 2017, restricted to the disturbance block): after each update,
/// `Q_d <- lambda Q_d + (1 - lambda) K_d nu nu' K_d'` with `K_d` the disturbance rows of the
/// gain, then each diagonal entry raised to at least the settings' `Q_d` (the floor).
///
/// Why it converges to the right value: `d+ = d + w_d`, so the disturbance block of the
/// covariance obeys `P_d-(k+1) = P_d+(k) + Q_d` and `P_d+ = P_d- - K_d S K_d'`; in steady state
/// `K_d S K_d' = Q_d`. When the innovations are consistent (`E[nu nu'] = S`) the true `Q_d`
/// is the fixed point; when the disturbance moves faster than `Q_d` allows, the innovations
/// exceed `S` and `Q_d` grows; when it moves slower, they fall short and `Q_d` shrinks to the
/// floor. Raising a diagonal entry of a positive semidefinite matrix keeps it so.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DisturbanceAdaptation {
    /// The forgetting factor `lambda`, in `(0, 1)`: a memory of about `1 / (1 - lambda)`
    /// updates.
    pub forgetting: f64,
}

/// What the filter is told about the noise and the starting uncertainty.
#[derive(Debug, Clone)]
pub struct FilterSettings {
    /// Process noise `Q` of the lifted state, `n x n`, positive semidefinite: the covariance of
    /// the model's one-step residual `z(k+1) - A z(k) - B u'(k)` (from the fit's held-out runs
    /// when known).
    pub process_noise: Mat<f64>,
    /// Random-walk covariance `Q_d` of the disturbance, `n_d x n_d`, positive semidefinite:
    /// how fast the disturbance may drift per step (zero freezes the estimate once it has
    /// converged). With [`FilterSettings::disturbance_adaptation`] it is the starting value
    /// and the floor of the adapted one.
    pub disturbance_noise: Mat<f64>,
    /// Adapts `Q_d` to the innovations ([`DisturbanceAdaptation`]); `None` keeps it fixed.
    pub disturbance_adaptation: Option<DisturbanceAdaptation>,
    /// The measurement noise `R`.
    pub measurement_noise: MeasurementNoise,
    /// Starting covariance of the lifted state, `n x n`, positive semidefinite.
    pub initial_state_covariance: Mat<f64>,
    /// Starting covariance of the disturbance, `n_d x n_d`, positive semidefinite.
    pub initial_disturbance_covariance: Mat<f64>,
    /// Outputs that are angles (the pose's yaw, index 2): their innovation and residual are
    /// wrapped to `(-pi, pi]`.
    pub wrapped_outputs: Vec<usize>,
}

/// The outcome of one measurement update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Innovation<'a> {
    /// The innovation `nu = y - C z- - C_d d-` (angles wrapped), length `p`.
    pub residual: &'a [f64],
    /// The normalised innovation squared `nu' S^-1 nu`, `S = C_a P- C_a' + R`: chi-square
    /// with `p` degrees of freedom when the model and the noise covariances are right.
    pub nis: f64,
}

/// A Kalman filter on `x = (z, d)`:
///
/// ```text
/// x+ = A_a(u') x + B_a u' + w,   A_a(u') = [A + sum_i u'_i N_i, B_d; 0, I],  B_a = [B; 0]
/// y  = C_a x + v,                C_a = [C, C_d]
/// w ~ N(0, diag(Q, Q_d)),  v ~ N(0, R)
/// ```
///
/// `predict(u')` propagates the estimate and its covariance; `update(y)` applies a
/// measurement with the Joseph-form covariance update. Neither allocates.
///
/// Built with [`LiftedKalmanFilter::with_known_coordinates`], coordinates of `z` that the
/// applied inputs determine (a lifting's constant, input delays and filtered inputs) are
/// propagated through the model but carried outside the covariance: `P`, `K` and every
/// covariance product run on the estimated coordinates and `d` only (the "reduced state").
#[derive(Debug, Clone)]
pub struct LiftedKalmanFilter {
    n: usize,
    n_d: usize,
    p: usize,
    a: Mat<f64>,
    bilinear: Vec<Mat<f64>>,
    /// `A_a(u')` of the last prediction (full); its top-left block is rebuilt for a bilinear
    /// model.
    a_aug: Square,
    b_aug: Mat<f64>,
    c_aug: Mat<f64>,
    /// `C_a` row-major, for the step's output products.
    c_rows: Vec<f64>,
    /// The coordinates of `x` the covariance covers, increasing: the estimated lifted
    /// coordinates, then the `n_d` disturbance channels (`n..n + n_d`).
    estimated: Vec<usize>,
    /// The lifted coordinates carried outside the covariance.
    known: Vec<usize>,
    /// `A_a(u')`, `C_a` restricted to the estimated coordinates.
    a_reduced: Square,
    c_reduced: Mat<f64>,
    /// `diag(Q, Q_d)` on the estimated coordinates; with an adaptation its bottom-right block
    /// is the adapted `Q_d`.
    q_reduced: Square,
    /// The settings' `Q_d`: the start and the floor of the adapted one.
    q_d_floor: Mat<f64>,
    adaptation: Option<f64>,
    p0: Square,
    r: Mat<f64>,
    forgetting: Option<f64>,
    wrapped: Vec<bool>,
    x: Vec<f64>,
    /// The covariance of the estimated coordinates of `x`.
    covariance: Square,
    /// The covariance of the estimate's deviation from the model's open-loop prediction
    /// since [`LiftedKalmanFilter::start_deviation`], on the estimated coordinates.
    deviation: DeviationTracker,
    // Work buffers.
    x_work: Vec<f64>,
    nr_nr: Square,
    nr_nr_2: Square,
    /// The coordinate map of the last `transform` on the estimated coordinates, by columns.
    map_columns: SparseColumns,
    nr_p: Mat<f64>,
    gain_s: Mat<f64>,
    p_nr: Mat<f64>,
    gain: Mat<f64>,
    s: Mat<f64>,
    s_factor: Mat<f64>,
    /// The Cholesky factor of `S`, row-major (copied at each innovation), for the NIS and the
    /// gain's `2 n_r` triangular solves.
    factor_rows: Vec<f64>,
    r_work: Mat<f64>,
    innovation: Vec<f64>,
    p_work: Vec<f64>,
    d_work: Vec<f64>,
    nis: f64,
}

/// The augmented matrices `A_a(0)`, `B_a`, `C_a` of the filter.
struct AugmentedMatrices {
    a: Mat<f64>,
    b: Mat<f64>,
    c: Mat<f64>,
}

impl AugmentedMatrices {
    /// `A_a = [A, B_d; 0, I]`, `B_a = [B; 0]`, `C_a = [C, C_d]`.
    fn new(system: &LiftedSystem, disturbance: &DisturbanceModel) -> Self {
        let (n, n_d) = (system.state_dim(), disturbance.channels());
        let nx = n + n_d;
        let a = Mat::from_fn(nx, nx, |i, j| match (i < n, j < n) {
            (true, true) => system.a[(i, j)],
            (true, false) => disturbance.b_d[(i, j - n)],
            (false, false) if i == j => 1.0,
            _ => 0.0,
        });
        let b = Mat::from_fn(nx, system.input_dim(), |i, j| {
            if i < n { system.b[(i, j)] } else { 0.0 }
        });
        let c = Mat::from_fn(system.output_dim(), nx, |i, j| {
            if j < n {
                system.c[(i, j)]
            } else {
                disturbance.c_d[(i, j - n)]
            }
        });
        Self { a, b, c }
    }
}

/// `blockdiag(top, bottom)` restricted to the rows and columns `indices`.
fn block_diagonal_on(top: &Mat<f64>, bottom: &Mat<f64>, indices: &[usize]) -> Square {
    let n = top.nrows();
    Square::from_mat(&Mat::from_fn(indices.len(), indices.len(), |i, j| {
        match (indices[i] < n, indices[j] < n) {
            (true, true) => top[(indices[i], indices[j])],
            (false, false) => bottom[(indices[i] - n, indices[j] - n)],
            _ => 0.0,
        }
    }))
}

/// `matrix` restricted to the rows and columns `indices`, into `out`.
fn gather_square(matrix: &Square, indices: &[usize], out: &mut Square) {
    for (j, &col) in indices.iter().enumerate() {
        let source = matrix.col(col);
        for (o, &row) in out.col_mut(j).iter_mut().zip(indices) {
            *o = source[row];
        }
    }
}

/// Checks every covariance of `settings` against the dimensions `n`, `n_d`, `p`.
fn check_settings(
    settings: &FilterSettings,
    n: usize,
    n_d: usize,
    p: usize,
) -> Result<(), EstimatorError> {
    check_covariance("process noise Q", &settings.process_noise, n, false)?;
    check_covariance(
        "disturbance noise Q_d",
        &settings.disturbance_noise,
        n_d,
        false,
    )?;
    check_covariance(
        "initial state covariance",
        &settings.initial_state_covariance,
        n,
        false,
    )?;
    check_covariance(
        "initial disturbance covariance",
        &settings.initial_disturbance_covariance,
        n_d,
        false,
    )?;
    if let Some(adaptation) = settings.disturbance_adaptation {
        check_forgetting("disturbance_adaptation.forgetting", adaptation.forgetting)?;
    }
    let r = match &settings.measurement_noise {
        MeasurementNoise::Fixed(r) => r,
        MeasurementNoise::Estimated {
            initial,
            forgetting,
        } => {
            check_forgetting("forgetting", *forgetting)?;
            initial
        }
    };
    check_covariance("measurement noise R", r, p, true)
}

fn check_forgetting(name: &'static str, value: f64) -> Result<(), EstimatorError> {
    if value.is_nan() || value <= 0.0 || value >= 1.0 {
        return Err(EstimatorError::Core(CoreError::InvalidParameter {
            name,
            value,
            reason: "must lie in (0, 1)",
        }));
    }
    Ok(())
}

/// The mask of the angle outputs among `p`.
fn wrapped_mask(indices: &[usize], p: usize) -> Result<Vec<bool>, EstimatorError> {
    let mut wrapped = vec![false; p];
    for &index in indices {
        if index >= p || wrapped[index] {
            return Err(EstimatorError::WrappedOutput { index, outputs: p });
        }
        wrapped[index] = true;
    }
    Ok(wrapped)
}

/// The estimated coordinates of `x = (z, d)` (every one but `known`, increasing, `d` last),
/// after checking that each known index is in range, not repeated, and not moved by the
/// disturbance (a zero row of `B_d`: else the disturbance's uncertainty would reach it).
fn estimated_coordinates(
    known: &[usize],
    n: usize,
    disturbance: &DisturbanceModel,
) -> Result<Vec<usize>, EstimatorError> {
    let mut is_known = vec![false; n];
    for &index in known {
        if index >= n || is_known[index] {
            return Err(EstimatorError::KnownCoordinate {
                index,
                reason: "out of range or repeated",
            });
        }
        if (0..disturbance.channels()).any(|j| disturbance.b_d[(index, j)] != 0.0) {
            return Err(EstimatorError::KnownCoordinate {
                index,
                reason: "the disturbance model moves it (a non-zero row of B_d)",
            });
        }
        is_known[index] = true;
    }
    Ok((0..n + disturbance.channels())
        .filter(|&i| i >= n || !is_known[i])
        .collect())
}

/// The coordinates the filter knows exactly: the `known` ones, and those with no process
/// noise, no starting uncertainty and no disturbance channel whose rows of `A` (and of every
/// `N_i`) read only such coordinates, so that no uncertainty ever reaches them. Found by
/// removing, until none is left to remove, every candidate whose row reads another
/// coordinate.
fn deterministic_coordinates(
    system: &LiftedSystem,
    disturbance: &DisturbanceModel,
    settings: &FilterSettings,
    known: &[usize],
) -> Vec<usize> {
    let n = system.state_dim();
    let quiet = |i: usize| {
        (0..n).all(|j| {
            settings.process_noise[(i, j)] == 0.0
                && settings.initial_state_covariance[(i, j)] == 0.0
        }) && (0..disturbance.channels()).all(|j| disturbance.b_d[(i, j)] == 0.0)
    };
    let mut candidate: Vec<bool> = (0..n).map(|i| known.contains(&i) || quiet(i)).collect();
    loop {
        let reads_other = |i: usize| {
            (0..n).any(|j| {
                !candidate[j]
                    && (system.a[(i, j)] != 0.0
                        || system.bilinear.iter().any(|term| term[(i, j)] != 0.0))
            })
        };
        let leaving: Vec<usize> = (0..n)
            .filter(|&i| candidate[i] && !known.contains(&i) && reads_other(i))
            .collect();
        if leaving.is_empty() {
            break;
        }
        for i in leaving {
            candidate[i] = false;
        }
    }
    (0..n).filter(|&i| candidate[i]).collect()
}

impl LiftedKalmanFilter {
    /// Builds the filter and starts it at `z0` (the lift of the first window) with zero
    /// disturbance and the settings' starting covariances.
    ///
    /// # Errors
    /// Shapes that do not conform, non-finite entries, a covariance that is not symmetric
    /// positive (semi)definite, a forgetting factor outside `(0, 1)`, a wrapped output out of
    /// range, more disturbance channels than outputs, or a disturbance model that fails the
    /// detectability condition ([`EstimatorError::NotDetectable`]).
    pub fn new(
        system: LiftedSystem,
        disturbance: DisturbanceModel,
        settings: FilterSettings,
        z0: &[f64],
    ) -> Result<Self, EstimatorError> {
        Self::with_known_coordinates(system, disturbance, settings, &[], z0)
    }

    /// As [`LiftedKalmanFilter::new`], with the lifted coordinates `known` carried outside the
    /// covariance: they are propagated through the model rows like the rest of `z` but have
    /// no uncertainty, so `P` (and with it every product of a step) covers only the other
    /// coordinates and `d`. For coordinates the applied inputs determine (a lifting's
    /// constant, input delays and filtered inputs). The settings' `Q` and `P_0` stay
    /// `n x n`; their rows and columns of the known coordinates are not used.
    ///
    /// When the model has no coupling from the estimated coordinates or `d` into the known
    /// ones (`A_ke = 0`, `N_i,ke = 0`, `B_d` zero on them), this is the full filter with `Q`
    /// and `P_0` zero on the known block, exactly; otherwise it treats the known coordinates
    /// as exact where the full filter would let the others' uncertainty leak into them.
    ///
    /// # Errors
    /// As [`LiftedKalmanFilter::new`]; [`EstimatorError::KnownCoordinate`] for an index out
    /// of range, repeated, or moved by the disturbance model.
    pub fn with_known_coordinates(
        system: LiftedSystem,
        disturbance: DisturbanceModel,
        settings: FilterSettings,
        known: &[usize],
        z0: &[f64],
    ) -> Result<Self, EstimatorError> {
        system.validate()?;
        let (n, p) = (system.state_dim(), system.output_dim());
        let n_d = disturbance.channels();
        check_settings(&settings, n, n_d, p)?;
        let estimated = estimated_coordinates(known, n, &disturbance)?;
        disturbance.validate_excluding(
            &system,
            &deterministic_coordinates(&system, &disturbance, &settings, known),
        )?;
        let wrapped = wrapped_mask(&settings.wrapped_outputs, p)?;
        let (r, forgetting) = match settings.measurement_noise {
            MeasurementNoise::Fixed(r) => (r, None),
            MeasurementNoise::Estimated {
                initial,
                forgetting,
            } => (initial, Some(forgetting)),
        };
        let augmented = AugmentedMatrices::new(&system, &disturbance);
        let n_r = estimated.len();
        let a_aug = Square::from_mat(&augmented.a);
        let mut a_reduced = Square::zeros(n_r);
        gather_square(&a_aug, &estimated, &mut a_reduced);
        let c_reduced = Mat::from_fn(p, n_r, |i, j| augmented.c[(i, estimated[j])]);
        let q_reduced = block_diagonal_on(
            &settings.process_noise,
            &settings.disturbance_noise,
            &estimated,
        );
        let p0 = block_diagonal_on(
            &settings.initial_state_covariance,
            &settings.initial_disturbance_covariance,
            &estimated,
        );
        let mut filter = Self {
            n,
            n_d,
            p,
            a: system.a,
            bilinear: system.bilinear,
            a_aug,
            b_aug: augmented.b,
            c_rows: (0..p)
                .flat_map(|i| (0..n + n_d).map(move |j| (i, j)))
                .map(|(i, j)| augmented.c[(i, j)])
                .collect(),
            c_aug: augmented.c,
            estimated,
            known: known.to_vec(),
            a_reduced,
            c_reduced,
            q_reduced,
            q_d_floor: settings.disturbance_noise,
            adaptation: settings.disturbance_adaptation.map(|a| a.forgetting),
            covariance: p0.clone(),
            deviation: DeviationTracker::new(n_r, p),
            p0,
            r,
            forgetting,
            wrapped,
            x: vec![0.0; n + n_d],
            x_work: vec![0.0; n + n_d],
            nr_nr: Square::zeros(n_r),
            nr_nr_2: Square::zeros(n_r),
            map_columns: SparseColumns::new(n_r),
            nr_p: Mat::zeros(n_r, p),
            gain_s: Mat::zeros(n_r, p),
            p_nr: Mat::zeros(p, n_r),
            gain: Mat::zeros(n_r, p),
            s: Mat::zeros(p, p),
            s_factor: Mat::zeros(p, p),
            factor_rows: vec![0.0; p * p],
            r_work: Mat::zeros(p, p),
            innovation: vec![0.0; p],
            p_work: vec![0.0; p],
            d_work: vec![0.0; n_d],
            nis: f64::NAN,
        };
        filter.reset(z0)?;
        Ok(filter)
    }

    /// Restarts at `z0` with zero disturbance, the starting covariances and the settings'
    /// `Q_d` (the measurement noise estimate, if any, is kept).
    ///
    /// # Errors
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) or [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for `z0`.
    pub fn reset(&mut self, z0: &[f64]) -> Result<(), EstimatorError> {
        check_length("initial lifted state", z0, self.n)?;
        check_finite_slice("initial lifted state", z0)?;
        self.x[..self.n].copy_from_slice(z0);
        self.x[self.n..].iter_mut().for_each(|v| *v = 0.0);
        self.restart_covariances();
        Ok(())
    }

    /// Restarts at `(z0, d0)` with the starting covariances.
    ///
    /// # Errors
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) or [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for `z0` or `d0`.
    pub fn reset_with_disturbance(&mut self, z0: &[f64], d0: &[f64]) -> Result<(), EstimatorError> {
        check_length("initial lifted state", z0, self.n)?;
        check_length("initial disturbance", d0, self.n_d)?;
        check_finite_slice("initial lifted state", z0)?;
        check_finite_slice("initial disturbance", d0)?;
        self.x[..self.n].copy_from_slice(z0);
        self.x[self.n..].copy_from_slice(d0);
        self.restart_covariances();
        Ok(())
    }

    /// Overwrites the known coordinates ([`LiftedKalmanFilter::with_known_coordinates`]) with
    /// their values in `lifted` (a full lifted state, length `n`, e.g. the lift of the
    /// current window: the applied inputs determine them), leaving every other coordinate and
    /// the covariance alone. Allocates nothing.
    ///
    /// # Errors
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) or
    /// [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for `lifted` (the
    /// estimate is then left as it was).
    pub fn assign_known_coordinates(&mut self, lifted: &[f64]) -> Result<(), EstimatorError> {
        check_length("lifted state", lifted, self.n)?;
        for &i in &self.known {
            if !lifted[i].is_finite() {
                return Err(EstimatorError::Core(CoreError::NonFinite {
                    what: "lifted state",
                    index: i,
                    value: lifted[i],
                }));
            }
        }
        for &i in &self.known {
            self.x[i] = lifted[i];
        }
        Ok(())
    }

    /// The first row of the disturbance block in the covariance's coordinates.
    fn disturbance_offset(&self) -> usize {
        self.estimated.len() - self.n_d
    }

    /// The starting covariance, `Q_d` back to the settings' value (a new run has its own
    /// disturbance), no NIS yet.
    fn restart_covariances(&mut self) {
        self.covariance.copy_from(&self.p0);
        self.deviation.restart();
        let (base, n_d) = (self.disturbance_offset(), self.n_d);
        for j in 0..n_d {
            for i in 0..n_d {
                *self.q_reduced.at_mut(base + i, base + j) = self.q_d_floor[(i, j)];
            }
        }
        self.nis = f64::NAN;
    }

    /// Changes the coordinates of the augmented state by the affine map
    /// `x <- T x + o`, `P <- T P T'` (symmetrised): e.g. a lifted state in the frame of one
    /// pose moved into the frame of another ([`tracking_core::FrameMap`], with `T` its
    /// Jacobian, and the disturbance rotated with it). `T` is `(n + n_d) x (n + n_d)`; the
    /// covariance moves with its estimated rows and columns, so a known coordinate's row of
    /// `T` must be zero on the estimated coordinates (it stays known).
    ///
    /// # Errors
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) or
    /// [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for `T` or `o`;
    /// [`EstimatorError::KnownCoordinate`] when `T` moves a known coordinate by an estimated
    /// one; [`EstimatorError::Numerical`] when the result is non-finite (the estimate is then
    /// left as before the call).
    pub fn transform(&mut self, map: &Mat<f64>, offset: &[f64]) -> Result<(), EstimatorError> {
        let nx = self.x.len();
        check_shape("coordinate map T", map, nx, nx)?;
        check_finite("coordinate map T", map)?;
        check_length("coordinate offset", offset, nx)?;
        check_finite_slice("coordinate offset", offset)?;
        for &row in &self.known {
            if self
                .estimated
                .iter()
                .any(|&col| map.col_as_slice(col)[row] != 0.0)
            {
                return Err(EstimatorError::KnownCoordinate {
                    index: row,
                    reason: "the coordinate map moves it by an estimated coordinate",
                });
            }
        }
        // x <- T x + o, column by column of T: each entry summed from `o` in increasing `j`.
        self.x_work.copy_from_slice(offset);
        for (j, &xj) in self.x.iter().enumerate() {
            for (value, &t) in self.x_work.iter_mut().zip(map.col_as_slice(j)) {
                *value += t * xj;
            }
        }
        self.map_columns.gather(map, &self.estimated);
        self.map_columns
            .congruence(&self.covariance, &mut self.nr_nr, &mut self.nr_nr_2);
        self.nr_nr_2.symmetrise();
        // The deviation from the plan is a difference of two states in the same coordinates,
        // so it moves by the map's linear part alone.
        self.deviation.transform(&self.map_columns);
        if !self.x_work.iter().all(|v| v.is_finite())
            || !self.nr_nr_2.is_all_finite()
            || !self.deviation.work_is_finite()
        {
            return Err(EstimatorError::Numerical {
                reason: "the transformed estimate or covariance is non-finite".to_owned(),
            });
        }
        std::mem::swap(&mut self.covariance, &mut self.nr_nr_2);
        self.deviation.commit();
        self.x.copy_from_slice(&self.x_work);
        Ok(())
    }

    /// Adds `offset` to the lifted state estimate, `z <- z + o`, the covariance unchanged:
    /// the effect over the step of an input the filter's model does not carry but the caller
    /// knows (a disturbance estimated elsewhere), added to the prior between
    /// [`LiftedKalmanFilter::predict`] and [`LiftedKalmanFilter::update`].
    ///
    /// # Errors
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) or
    /// [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for `o` (length `n`);
    /// [`EstimatorError::KnownCoordinate`] when `o` moves a known coordinate.
    pub fn shift_state(&mut self, offset: &[f64]) -> Result<(), EstimatorError> {
        check_length("state offset", offset, self.n)?;
        check_finite_slice("state offset", offset)?;
        if let Some(&index) = self.known.iter().find(|&&row| offset[row] != 0.0) {
            return Err(EstimatorError::KnownCoordinate {
                index,
                reason: "the state offset moves it",
            });
        }
        for (value, &o) in self.x[..self.n].iter_mut().zip(offset) {
            *value += o;
        }
        Ok(())
    }

    /// Time update with the model input `u'` applied over the step:
    /// `x- = A_a(u') x + B_a u'`, `P- = A_a(u') P A_a(u')' + diag(Q, Q_d)` (on the estimated
    /// coordinates).
    ///
    /// # Errors
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) or [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for `u'`;
    /// [`EstimatorError::Numerical`] when the prediction is non-finite (the estimate is then
    /// left as before the call).
    pub fn predict(&mut self, input: &[f64]) -> Result<(), EstimatorError> {
        check_length("model input u'", input, self.b_aug.ncols())?;
        check_finite_slice("model input u'", input)?;
        if !self.bilinear.is_empty() {
            // A(u') = A + sum_i u'_i N_i, entry by entry in the order of the terms.
            for j in 0..self.n {
                let column = &mut self.a_aug.col_mut(j)[..self.n];
                column.copy_from_slice(self.a.col_as_slice(j));
                for (ni, &ui) in self.bilinear.iter().zip(input) {
                    for (value, &nij) in column.iter_mut().zip(ni.col_as_slice(j)) {
                        *value += ui * nij;
                    }
                }
            }
            gather_square(&self.a_aug, &self.estimated, &mut self.a_reduced);
        }
        // x- = A_a x + B_a u', column by column: each entry summed from 0 in increasing `j`,
        // the input terms last.
        self.x_work.iter_mut().for_each(|v| *v = 0.0);
        for (j, &xj) in self.x.iter().enumerate() {
            for (value, &a) in self.x_work.iter_mut().zip(self.a_aug.col(j)) {
                *value += a * xj;
            }
        }
        for (j, &uj) in input.iter().enumerate() {
            for (value, &b) in self.x_work.iter_mut().zip(self.b_aug.col_as_slice(j)) {
                *value += b * uj;
            }
        }
        matmul(
            self.nr_nr.as_mut(),
            Accum::Replace,
            self.a_reduced.as_ref(),
            self.covariance.as_ref(),
            1.0,
            Par::Seq,
        );
        self.nr_nr_2.copy_from(&self.q_reduced);
        matmul(
            self.nr_nr_2.as_mut(),
            Accum::Add,
            self.nr_nr.as_ref(),
            self.a_reduced.as_ref().transpose(),
            1.0,
            Par::Seq,
        );
        self.nr_nr_2.symmetrise();
        // The model's own prediction and the estimate both move by `A_a(u')`: no `Q` here.
        self.deviation.predict(&self.a_reduced);
        if !self.x_work.iter().all(|v| v.is_finite())
            || !self.nr_nr_2.is_all_finite()
            || !self.deviation.work_is_finite()
        {
            return Err(EstimatorError::Numerical {
                reason: "the predicted estimate or covariance is non-finite".to_owned(),
            });
        }
        self.x.copy_from_slice(&self.x_work);
        std::mem::swap(&mut self.covariance, &mut self.nr_nr_2);
        self.deviation.commit();
        Ok(())
    }

    /// Measurement update with `y` (in the model's frame, see the crate docs):
    /// `nu = y - C_a x-` (angles wrapped), `S = C_a P- C_a' + R`, `K = P- C_a' S^-1`,
    /// `x+ = x- + K nu`, `P+ = (I - K C_a) P- (I - K C_a)' + K R K'` (Joseph form,
    /// symmetrised). With [`MeasurementNoise::Estimated`], `R` is then updated from the
    /// post-update residual; with a [`DisturbanceAdaptation`], `Q_d` from the innovation.
    ///
    /// # Errors
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) or [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for `y`;
    /// [`EstimatorError::NotPositiveDefinite`] when `S` is not (the estimate is then left as
    /// before the call); [`EstimatorError::Numerical`] when the update is non-finite.
    pub fn update(&mut self, measurement: &[f64]) -> Result<Innovation<'_>, EstimatorError> {
        check_length("measurement y", measurement, self.p)?;
        check_finite_slice("measurement y", measurement)?;
        let nis = self.innovate(measurement)?;
        self.compute_gain();
        self.joseph_update();
        // The estimate moves by `K nu` (`gain_s = K S` from the Joseph update).
        self.deviation
            .update(&self.gain, &self.gain_s, &self.c_reduced, &self.r);
        if !self.x_work.iter().all(|v| v.is_finite())
            || !self.nr_nr_2.is_all_finite()
            || !self.deviation.work_is_finite()
        {
            return Err(EstimatorError::Numerical {
                reason: "the updated estimate or covariance is non-finite".to_owned(),
            });
        }
        self.x.copy_from_slice(&self.x_work);
        std::mem::swap(&mut self.covariance, &mut self.nr_nr_2);
        self.deviation.commit();
        self.nis = nis;
        if let Some(forgetting) = self.forgetting {
            self.update_measurement_noise(measurement, forgetting);
        }
        if let Some(forgetting) = self.adaptation {
            self.adapt_disturbance_noise(forgetting);
        }
        Ok(Innovation {
            residual: &self.innovation,
            nis,
        })
    }

    /// The innovation `nu` (angles wrapped), `P C_a'` (into `nr_p`), `S = C_a P C_a' + R`
    /// and its Cholesky factor (also into `factor_rows`); returns the NIS `|L^-1 nu|^2`.
    fn innovate(&mut self, measurement: &[f64]) -> Result<f64, EstimatorError> {
        let nx = self.x.len();
        for i in 0..self.p {
            let mut predicted = 0.0;
            for (&c, &x) in self.c_rows[i * nx..(i + 1) * nx].iter().zip(&self.x) {
                predicted += c * x;
            }
            self.innovation[i] = self.wrap(i, measurement[i] - predicted);
        }
        matmul(
            self.nr_p.as_mut(),
            Accum::Replace,
            self.covariance.as_ref(),
            self.c_reduced.transpose(),
            1.0,
            Par::Seq,
        );
        self.s.copy_from(&self.r);
        matmul(
            self.s.as_mut(),
            Accum::Add,
            self.c_reduced.as_ref(),
            self.nr_p.as_ref(),
            1.0,
            Par::Seq,
        );
        symmetrise(&mut self.s);
        self.s_factor.copy_from(&self.s);
        if let Err(index) = cholesky_in_place(&mut self.s_factor) {
            return Err(EstimatorError::NotPositiveDefinite {
                what: "innovation covariance S",
                requirement: "positive definite",
                index,
            });
        }
        factor_rows_into(&self.s_factor, &mut self.factor_rows);
        self.p_work.copy_from_slice(&self.innovation);
        solve_lower_flat(&self.factor_rows, &mut self.p_work);
        Ok(self.p_work.iter().map(|w| w * w).sum())
    }

    /// `K = P C_a' S^-1` row by row (`S k_i' = (P C_a')_i'`) and the corrected estimate
    /// `x+ = x- + K nu` into `x_work` (the known coordinates unchanged).
    fn compute_gain(&mut self) {
        self.x_work.copy_from_slice(&self.x);
        let p = self.p;
        for (i, &coordinate) in self.estimated.iter().enumerate() {
            for j in 0..p {
                self.p_work[j] = self.nr_p[(i, j)];
            }
            solve_lower_flat(&self.factor_rows, &mut self.p_work);
            solve_upper_flat(&self.factor_rows, &mut self.p_work);
            let mut correction = 0.0;
            for j in 0..self.p {
                self.gain[(i, j)] = self.p_work[j];
                correction += self.p_work[j] * self.innovation[j];
            }
            self.x_work[coordinate] += correction;
        }
    }

    /// The Joseph-form posterior `P+ = (I - K C_a) P- (I - K C_a)' + K R K'` into `nr_nr_2`
    /// (its own buffer, so that the prior survives a non-finite update), multiplied out as
    /// `P- - K (P- C_a')' - (P- C_a') K' + (K S) K'` with `S = C_a P- C_a' + R`: the same
    /// matrix for any gain, in three products of `n_r x p` by `p x n_r` instead of three of
    /// `n_r x n_r` matrices.
    fn joseph_update(&mut self) {
        matmul(
            self.gain_s.as_mut(),
            Accum::Replace,
            self.gain.as_ref(),
            self.s.as_ref(),
            1.0,
            Par::Seq,
        );
        self.nr_nr_2.copy_from(&self.covariance);
        matmul(
            self.nr_nr_2.as_mut(),
            Accum::Add,
            self.gain.as_ref(),
            self.nr_p.transpose(),
            -1.0,
            Par::Seq,
        );
        matmul(
            self.nr_nr_2.as_mut(),
            Accum::Add,
            self.nr_p.as_ref(),
            self.gain.transpose(),
            -1.0,
            Par::Seq,
        );
        matmul(
            self.nr_nr_2.as_mut(),
            Accum::Add,
            self.gain_s.as_ref(),
            self.gain.transpose(),
            1.0,
            Par::Seq,
        );
        self.nr_nr_2.symmetrise();
    }

    /// `Q_d <- lambda Q_d + (1 - lambda) (K_d nu)(K_d nu)'`, each diagonal entry then raised
    /// to at least the floor ([`DisturbanceAdaptation`]).
    fn adapt_disturbance_noise(&mut self, forgetting: f64) {
        let base = self.disturbance_offset();
        for i in 0..self.n_d {
            self.d_work[i] = (0..self.p)
                .map(|j| self.gain[(base + i, j)] * self.innovation[j])
                .sum();
        }
        for i in 0..self.n_d {
            for j in 0..self.n_d {
                let entry = self.q_reduced.at_mut(base + i, base + j);
                *entry = forgetting * *entry + (1.0 - forgetting) * self.d_work[i] * self.d_work[j];
            }
            let diagonal = self.q_reduced.at_mut(base + i, base + i);
            *diagonal = diagonal.max(self.q_d_floor[(i, i)]);
        }
    }

    /// `R <- lambda R + (1 - lambda) (eps eps' + C_a P+ C_a')` with the post-update residual
    /// `eps = y - C_a x+` (angles wrapped).
    fn update_measurement_noise(&mut self, measurement: &[f64], forgetting: f64) {
        let nx = self.x.len();
        for i in 0..self.p {
            let mut predicted = 0.0;
            for j in 0..nx {
                predicted += self.c_aug[(i, j)] * self.x[j];
            }
            self.p_work[i] = self.wrap(i, measurement[i] - predicted);
        }
        matmul(
            self.p_nr.as_mut(),
            Accum::Replace,
            self.c_reduced.as_ref(),
            self.covariance.as_ref(),
            1.0,
            Par::Seq,
        );
        matmul(
            self.r_work.as_mut(),
            Accum::Replace,
            self.p_nr.as_ref(),
            self.c_reduced.transpose(),
            1.0,
            Par::Seq,
        );
        for i in 0..self.p {
            for j in 0..self.p {
                let sample = self.p_work[i] * self.p_work[j] + self.r_work[(i, j)];
                self.r[(i, j)] = forgetting * self.r[(i, j)] + (1.0 - forgetting) * sample;
            }
        }
        symmetrise(&mut self.r);
    }

    fn wrap(&self, output: usize, value: f64) -> f64 {
        if self.wrapped[output] {
            wrap_angle(value)
        } else {
            value
        }
    }

    /// The lifted state estimate `z`, length `n`.
    pub fn state(&self) -> &[f64] {
        &self.x[..self.n]
    }

    /// The disturbance estimate `d`, length `n_d`.
    pub fn disturbance(&self) -> &[f64] {
        &self.x[self.n..]
    }

    /// The full estimate `x = (z, d)`, length `n + n_d`.
    pub fn augmented_state(&self) -> &[f64] {
        &self.x
    }

    /// The covariance `P` of the estimated coordinates of `(z, d)`
    /// ([`LiftedKalmanFilter::estimated_coordinates`]; all `n + n_d` of them unless built with
    /// known coordinates): after `predict` the prior, after `update` the posterior.
    pub fn covariance(&self) -> MatRef<'_, f64> {
        self.covariance.as_ref()
    }

    /// What the deviation covariance counts as noise ([`DeviationSource`]; default
    /// [`DeviationSource::Innovation`]). Stops the tracking; with
    /// [`DeviationSource::Measurement`] the error covariance `P_e` it needs restarts at zero
    /// (and with every reset), and is propagated at every step from then on.
    pub fn set_deviation_source(&mut self, source: DeviationSource) {
        self.deviation.set_source(source);
    }

    /// The [`DeviationSource`] in use.
    pub fn deviation_source(&self) -> DeviationSource {
        self.deviation.source()
    }

    /// Starts (or restarts) tracking `Sigma`, the covariance of the estimate's deviation from
    /// the model's open-loop prediction started from the current estimate (a plan solved from
    /// it), at `Sigma = 0`. From then on every step moves it as the estimate moves away from
    /// such a prediction (the recursions of [`DeviationSource`]):
    /// `predict(u')` by `A_a(u')`, `update(y)` by the gain's step, `transform(T)` by
    /// `Sigma <- T Sigma T'`.
    ///
    /// With [`DeviationSource::Innovation`], a time-invariant `A_a` and the steady-state gain
    /// (`K S K' = P- - P+`, `P- = A_a P+ A_a' + Q_a`) the recursion telescopes to
    /// `Sigma_T = sum_{i<T} A_a^i Q_a A_a^i' + A_a^T P+ A_a^T' - P+`. The inputs do not enter,
    /// so the prediction must be driven by the inputs the filter is given. A reset stops the
    /// tracking. Allocates nothing.
    pub fn start_deviation(&mut self) {
        self.deviation.start();
    }

    /// `Sigma` on the estimated coordinates ([`LiftedKalmanFilter::start_deviation`]), `None`
    /// when it is not tracked (never started, or since a reset).
    pub fn deviation_covariance(&self) -> Option<MatRef<'_, f64>> {
        self.deviation.deviation().map(Square::as_ref)
    }

    /// The output part `C_a Sigma C_a'` of [`LiftedKalmanFilter::deviation_covariance`] into
    /// `output` (`p x p`, row-major): the covariance of the output estimate's deviation from
    /// the open-loop predicted output. Returns `false` (and leaves `output` alone) when `Sigma`
    /// is not tracked. Allocates nothing.
    ///
    /// # Errors
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) when `output` is not
    /// `p x p`.
    pub fn deviation_output_covariance(&self, output: &mut [f64]) -> Result<bool, EstimatorError> {
        let p = self.p;
        if output.len() != p * p {
            return Err(EstimatorError::Core(CoreError::Dimension {
                what: "output covariance buffer (p x p)",
                expected: p * p,
                got: output.len(),
            }));
        }
        let Some(deviation) = self.deviation.deviation() else {
            return Ok(false);
        };
        let n_r = self.estimated.len();
        for i in 0..p {
            for j in i..p {
                let mut sum = 0.0;
                for a in 0..n_r {
                    let ca = self.c_reduced[(i, a)];
                    if ca == 0.0 {
                        continue;
                    }
                    for b in 0..n_r {
                        sum += ca * deviation.get(a, b) * self.c_reduced[(j, b)];
                    }
                }
                output[i * p + j] = sum;
                output[j * p + i] = sum;
            }
        }
        Ok(true)
    }

    /// The measurement noise `R` in use (the current estimate with
    /// [`MeasurementNoise::Estimated`]), `p x p`.
    pub fn measurement_noise(&self) -> MatRef<'_, f64> {
        self.r.as_ref()
    }

    /// The disturbance noise `Q_d` in use (the adapted one with a
    /// [`DisturbanceAdaptation`]), `n_d x n_d`.
    pub fn disturbance_noise(&self) -> MatRef<'_, f64> {
        let base = self.disturbance_offset();
        self.q_reduced
            .as_ref()
            .submatrix(base, base, self.n_d, self.n_d)
    }

    /// Replaces the measurement noise `R` (`p x p`, symmetric positive definite), e.g. with
    /// one measured from the poses themselves; with [`MeasurementNoise::Estimated`] the
    /// estimate continues from it. Allocates nothing.
    ///
    /// # Errors
    /// [`EstimatorError::Shape`], [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite)
    /// or [`EstimatorError::NotPositiveDefinite`]; `R` is then left as it was.
    pub fn set_measurement_noise(&mut self, r: MatRef<'_, f64>) -> Result<(), EstimatorError> {
        if r.nrows() != self.p || r.ncols() != self.p {
            return Err(EstimatorError::Shape {
                what: "measurement noise R",
                expected_rows: self.p,
                expected_cols: self.p,
                got_rows: r.nrows(),
                got_cols: r.ncols(),
            });
        }
        self.r_work.copy_from(r);
        check_finite("measurement noise R", &self.r_work)?;
        let (relative, row) = asymmetry(&self.r_work);
        if relative > SYMMETRY_TOLERANCE {
            return Err(EstimatorError::NotPositiveDefinite {
                what: "measurement noise R",
                requirement: "symmetric",
                index: row,
            });
        }
        symmetrise(&mut self.r_work);
        self.s_factor.copy_from(&self.r_work);
        if let Err(index) = cholesky_in_place(&mut self.s_factor) {
            return Err(EstimatorError::NotPositiveDefinite {
                what: "measurement noise R",
                requirement: "positive definite",
                index,
            });
        }
        self.r.copy_from(&self.r_work);
        Ok(())
    }

    /// The innovation covariance `S` of the last update, `p x p`.
    pub fn innovation_covariance(&self) -> MatRef<'_, f64> {
        self.s.as_ref()
    }

    /// The gain `K` of the last update, one row per estimated coordinate
    /// ([`LiftedKalmanFilter::estimated_coordinates`]), `p` columns.
    pub fn gain(&self) -> MatRef<'_, f64> {
        self.gain.as_ref()
    }

    /// The NIS of the last update (`NaN` before the first one).
    pub fn last_nis(&self) -> f64 {
        self.nis
    }

    /// Writes the output estimate `C z + C_d d` into `output` (length `p`).
    ///
    /// # Errors
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) when `output` has the wrong length.
    pub fn output_estimate(&self, output: &mut [f64]) -> Result<(), EstimatorError> {
        if output.len() != self.p {
            return Err(EstimatorError::Core(CoreError::Dimension {
                what: "output buffer",
                expected: self.p,
                got: output.len(),
            }));
        }
        let nx = self.x.len();
        for (i, value) in output.iter_mut().enumerate() {
            *value = self.c_rows[i * nx..(i + 1) * nx]
                .iter()
                .zip(&self.x)
                .map(|(c, x)| c * x)
                .sum();
        }
        Ok(())
    }

    /// The coordinates of `x = (z, d)` that the covariance and the gain cover, increasing:
    /// the lifted coordinates not declared known, then `n..n + n_d`.
    pub fn estimated_coordinates(&self) -> &[usize] {
        &self.estimated
    }

    /// Lifted dimension `n`.
    pub fn state_dim(&self) -> usize {
        self.n
    }

    /// Disturbance channels `n_d`.
    pub fn disturbance_dim(&self) -> usize {
        self.n_d
    }

    /// Output dimension `p`.
    pub fn output_dim(&self) -> usize {
        self.p
    }
}

fn check_length(what: &'static str, values: &[f64], expected: usize) -> Result<(), EstimatorError> {
    if values.len() != expected {
        return Err(EstimatorError::Core(CoreError::Dimension {
            what,
            expected,
            got: values.len(),
        }));
    }
    Ok(())
}

/// Checks a covariance: `size x size`, finite, symmetric, and positive definite (`strict`) or
/// semidefinite (a Cholesky factor of `M + tau I` with `tau` a rounding-sized shift).
fn check_covariance(
    what: &'static str,
    matrix: &Mat<f64>,
    size: usize,
    strict: bool,
) -> Result<(), EstimatorError> {
    check_shape(what, matrix, size, size)?;
    check_finite(what, matrix)?;
    let (relative, row) = asymmetry(matrix);
    if relative > SYMMETRY_TOLERANCE {
        return Err(EstimatorError::NotPositiveDefinite {
            what,
            requirement: "symmetric",
            index: row,
        });
    }
    let mut factor = matrix.clone();
    symmetrise(&mut factor);
    if !strict {
        let scale = (0..size).map(|i| matrix[(i, i)].abs()).fold(1.0, f64::max);
        let shift = scale * size as f64 * 1e3 * f64::EPSILON;
        for i in 0..size {
            factor[(i, i)] += shift;
        }
    }
    cholesky_in_place(&mut factor).map_err(|index| EstimatorError::NotPositiveDefinite {
        what,
        requirement: if strict {
            "positive definite"
        } else {
            "positive semidefinite"
        },
        index,
    })
}
