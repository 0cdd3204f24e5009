//! Configuration of the condensed MPC: weights of eq. (33), the terminal set of eq. (36),
//! input and rate bounds, the terminal slack and clarabel's settings.

use crate::error::MpcError;
use faer::{Mat, Side};
use serde::{Deserialize, Serialize};
use tracking_core::CoreError;
use tracking_core::{Command, InputBounds};

/// A symmetric weight matrix, given by its diagonal or in full. In a scenario file a list of
/// numbers is the diagonal (`Q = [1.0, 1.0, 0.5]`) and a list of rows the full matrix.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Weight {
    /// `diag(values)`.
    Diagonal(Vec<f64>),
    /// A full matrix, one inner vector per row; must be symmetric.
    Full(Vec<Vec<f64>>),
}

impl Weight {
    /// The dense `dim x dim` matrix, checked for shape, finiteness, symmetry (to `1e-12`
    /// relative) and definiteness: `definite` demands the smallest eigenvalue be above
    /// `1e-12 max(1, ||W||)`, otherwise it must not be below `-1e-12 max(1, ||W||)`.
    ///
    /// # Errors
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension), [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite), [`MpcError::NotSymmetric`] or
    /// [`MpcError::NotPositiveDefinite`] naming `what`.
    pub fn to_matrix(
        &self,
        what: &'static str,
        dim: usize,
        definite: bool,
    ) -> Result<Mat<f64>, MpcError> {
        let matrix = match self {
            Self::Diagonal(values) => {
                if values.len() != dim {
                    return Err(MpcError::Core(CoreError::Dimension {
                        what,
                        expected: dim,
                        got: values.len(),
                    }));
                }
                crate::error::check_finite(what, values)?;
                Mat::from_fn(dim, dim, |i, j| if i == j { values[i] } else { 0.0 })
            }
            Self::Full(rows) => {
                if rows.len() != dim {
                    return Err(MpcError::Core(CoreError::Dimension {
                        what,
                        expected: dim,
                        got: rows.len(),
                    }));
                }
                for row in rows {
                    if row.len() != dim {
                        return Err(MpcError::Core(CoreError::Dimension {
                            what,
                            expected: dim,
                            got: row.len(),
                        }));
                    }
                    crate::error::check_finite(what, row)?;
                }
                Mat::from_fn(dim, dim, |i, j| rows[i][j])
            }
        };
        let scale = (0..dim)
            .flat_map(|i| (0..dim).map(move |j| (i, j)))
            .map(|(i, j)| matrix[(i, j)].abs())
            .fold(1.0_f64, f64::max);
        let asymmetry = (0..dim)
            .flat_map(|i| (0..dim).map(move |j| (i, j)))
            .map(|(i, j)| (matrix[(i, j)] - matrix[(j, i)]).abs())
            .fold(0.0_f64, f64::max);
        if asymmetry > 1e-12 * scale {
            return Err(MpcError::NotSymmetric { what, asymmetry });
        }
        let eigenvalues = matrix.self_adjoint_eigenvalues(Side::Lower).map_err(|_| {
            MpcError::NotPositiveDefinite {
                what,
                required: if definite { "definite" } else { "semidefinite" },
                min_eigenvalue: f64::NAN,
            }
        })?;
        let min_eigenvalue = eigenvalues.iter().copied().fold(f64::INFINITY, f64::min);
        let threshold = 1e-12 * scale;
        let ok = if definite {
            min_eigenvalue > threshold
        } else {
            min_eigenvalue >= -threshold
        };
        if !ok {
            return Err(MpcError::NotPositiveDefinite {
                what,
                required: if definite { "definite" } else { "semidefinite" },
                min_eigenvalue,
            });
        }
        Ok(matrix)
    }
}

/// How the terminal slack of eq. (36) is penalised: `||L'(y_e(N))|| <= lambda + s`, `s >= 0`,
/// with `linear s + quadratic s^2` added to the cost.
///
/// The linear term makes the penalty exact: once it exceeds the constraint's multiplier the slack
/// is zero whenever the terminal set is reachable. A quadratic term trades some slack for
/// tracking cost more smoothly when it is not.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SlackPenalty {
    /// Weight of `s`, cost units per unit of `||.||_P`. Default `1e3`.
    pub linear: f64,
    /// Weight of `s^2`. Default 0: the linear term alone keeps the slack minimal, and on the
    /// paper's line start it took 11 interior-point iterations against 16 with `1e3`.
    pub quadratic: f64,
    /// A slack above this value makes the status [`tracking_core::PlanStatus::SolvedWithSlack`].
    /// Default `1e-6`.
    pub tolerance: f64,
}

impl Default for SlackPenalty {
    fn default() -> Self {
        Self {
            linear: 1e3,
            quadratic: 0.0,
            tolerance: 1e-6,
        }
    }
}

impl SlackPenalty {
    /// Checks non-negative finite penalties, not both zero (a free slack would void the
    /// terminal set), and a positive finite tolerance. The names are the fields' paths in an
    /// [`MpcConfig`] (`slack_penalty.linear`).
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) naming the
    /// first bad field and its value.
    pub fn validate(&self) -> Result<(), MpcError> {
        for (name, value) in [
            ("slack_penalty.linear", self.linear),
            ("slack_penalty.quadratic", self.quadratic),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(MpcError::Core(CoreError::InvalidParameter {
                    name,
                    value,
                    reason: "must be non-negative and finite",
                }));
            }
        }
        if self.linear + self.quadratic <= 0.0 {
            return Err(MpcError::Core(CoreError::InvalidParameter {
                name: "slack_penalty.linear",
                value: self.linear,
                reason: "linear and quadratic penalties must not both be zero",
            }));
        }
        positive_finite("slack_penalty.tolerance", self.tolerance)
    }
}

/// clarabel's settings that the planner exposes (the rest are clarabel's defaults, with
/// `presolve_enable = false`, `input_sparse_dropzeros = false` so that the problem data can be
/// updated in place, and `verbose = false`).
///
/// The defaults are tight enough for the KKT residuals of a solve to stay below `1e-6` (the
/// crate's tests check it) and loose enough to stop in about 10 to 14 interior-point iterations on
/// the tracking problems of the paper. Fields missing from a serialised configuration take
/// their defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SolverSettings {
    /// Iteration limit. Default 50.
    pub max_iter: u32,
    /// Absolute duality-gap tolerance. Default `1e-8`.
    pub tol_gap_abs: f64,
    /// Relative duality-gap tolerance. Default `1e-8`.
    pub tol_gap_rel: f64,
    /// Primal and dual feasibility tolerance. Default `1e-8`.
    pub tol_feas: f64,
    /// Iterative refinement of each KKT solve. Default `false`: it doubles the cost of an
    /// iteration and the tests' KKT residuals hold without it.
    pub iterative_refinement: bool,
    /// Ruiz equilibration of the problem data. Default `true`.
    pub equilibrate: bool,
    /// Static regularisation added to the KKT diagonal. Default `1e-8` (clarabel's).
    pub static_regularization: f64,
    /// Largest fraction of the step to the cone boundary an iteration takes. Default 0.99
    /// (clarabel's); 0.95, 0.995 and 0.999 took as many or more iterations on the benchmarks.
    pub max_step_fraction: f64,
    /// Static regularisation proportional to the largest KKT diagonal entry. Default
    /// `f64::EPSILON^2` (clarabel's).
    pub static_regularization_proportional: f64,
    /// Dynamic regularisation: pivots below `eps` are replaced by `delta`. Defaults `1e-13`
    /// and `2e-7` (clarabel's).
    pub dynamic_regularization_eps: f64,
    /// See `dynamic_regularization_eps`.
    pub dynamic_regularization_delta: f64,
    /// Most iterations (a row added, dropped or swapped) of the dual active-set solver of
    /// [`crate::CondensedQp::solve`] before clarabel is called; 0 turns the path off.
    /// Default 400: the 10,000 random instances of the crate's property test (up to 90
    /// variables and 390 rows) need at most a few dozen.
    pub active_set_steps: u32,
    /// Whether clarabel solves a problem the active-set solver stopped on without its
    /// certificate ([`crate::ActiveSetStop`]: the iteration limit, rows that cannot all hold,
    /// a failed final check). Default `true`. `false` bounds every solve by
    /// `active_set_steps` active-set iterations: the planner returns
    /// [`crate::MpcError::ActiveSetStopped`] instead, and the controller falls back (the
    /// stored plan, then the local law) and logs it (crates/mpc-qp/README.md, "A bounded
    /// solve").
    pub interior_point_fallback: bool,
}

impl Default for SolverSettings {
    fn default() -> Self {
        Self {
            max_iter: 50,
            tol_gap_abs: 1e-8,
            tol_gap_rel: 1e-8,
            tol_feas: 1e-8,
            iterative_refinement: false,
            equilibrate: true,
            static_regularization: 1e-8,
            max_step_fraction: 0.99,
            static_regularization_proportional: f64::EPSILON * f64::EPSILON,
            dynamic_regularization_eps: 1e-13,
            dynamic_regularization_delta: 2e-7,
            active_set_steps: 400,
            interior_point_fallback: true,
        }
    }
}

impl SolverSettings {
    /// Checks positive finite tolerances and regularisations, a step fraction in `(0, 1]`,
    /// at least one iteration, and that some solver runs. The names are the fields' paths in
    /// an [`MpcConfig`] (`solver.tol_feas`).
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) naming the
    /// first bad field and its value.
    pub fn validate(&self) -> Result<(), MpcError> {
        for (name, value) in [
            ("solver.tol_gap_abs", self.tol_gap_abs),
            ("solver.tol_gap_rel", self.tol_gap_rel),
            ("solver.tol_feas", self.tol_feas),
            ("solver.static_regularization", self.static_regularization),
            (
                "solver.static_regularization_proportional",
                self.static_regularization_proportional,
            ),
            (
                "solver.dynamic_regularization_eps",
                self.dynamic_regularization_eps,
            ),
            (
                "solver.dynamic_regularization_delta",
                self.dynamic_regularization_delta,
            ),
        ] {
            positive_finite(name, value)?;
        }
        if !(self.max_step_fraction > 0.0 && self.max_step_fraction <= 1.0) {
            return Err(MpcError::Core(CoreError::InvalidParameter {
                name: "solver.max_step_fraction",
                value: self.max_step_fraction,
                reason: "must be in (0, 1]",
            }));
        }
        if self.active_set_steps == 0 && !self.interior_point_fallback {
            return Err(MpcError::Core(CoreError::InvalidParameter {
                name: "solver.active_set_steps",
                value: 0.0,
                reason: "must be at least 1 when interior_point_fallback is false (no solver would run)",
            }));
        }
        if self.max_iter == 0 {
            return Err(MpcError::Core(CoreError::InvalidParameter {
                name: "solver.max_iter",
                value: 0.0,
                reason: "must be at least 1",
            }));
        }
        Ok(())
    }
}

/// `value` positive and finite, or the invalid-parameter error naming it.
fn positive_finite(name: &'static str, value: f64) -> Result<(), MpcError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(MpcError::Core(CoreError::InvalidParameter {
            name,
            value,
            reason: "must be positive and finite",
        }))
    }
}

/// What the planner does at the steps between two solves, when the controller applies its
/// stored plan (APET-MPC; periodic MPC solves at every step and never gets there). In a
/// scenario file: `[controller.mpc] between_solves = "feedback"`, `"feedback_always"` or
/// `"open_loop"`; another value is refused with [`MpcError::UnknownSetting`] naming the key.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum BetweenSolvesMode {
    /// The stored plan's commands as they are (the paper: no feedback between solves).
    OpenLoop,
    /// The stored command corrected by the first-move gain of the plan's own unconstrained
    /// problem on the deviation of the current lifted state from the plan's prediction (see
    /// [`crate::LiftedMpc`]), at the steps where that gain is the plan's own law: while no
    /// input or rate row of the plan is active from that step on. Where one is, the stored
    /// command is applied as it is: the unconstrained gain would steer as if the saturated
    /// moves could still follow.
    #[default]
    Feedback,
    /// [`Self::Feedback`]'s correction at every step between solves, active rows or not.
    FeedbackAlways,
}

impl BetweenSolvesMode {
    /// The setting's key in a scenario file's `[controller.mpc]` table.
    pub const KEY: &'static str = "between_solves";
    /// The values accepted, quoted, as the error lists them.
    const EXPECTED: &'static str = "\"feedback\", \"feedback_always\", \"open_loop\"";

    /// The value's name in a scenario file.
    pub fn name(self) -> &'static str {
        match self {
            Self::OpenLoop => "open_loop",
            Self::Feedback => "feedback",
            Self::FeedbackAlways => "feedback_always",
        }
    }
}

impl std::str::FromStr for BetweenSolvesMode {
    type Err = MpcError;

    /// # Errors
    /// [`MpcError::UnknownSetting`] for a name other than `feedback`, `feedback_always` and
    /// `open_loop`.
    fn from_str(text: &str) -> Result<Self, MpcError> {
        match text {
            "open_loop" => Ok(Self::OpenLoop),
            "feedback" => Ok(Self::Feedback),
            "feedback_always" => Ok(Self::FeedbackAlways),
            other => Err(MpcError::UnknownSetting {
                key: Self::KEY,
                value: other.to_owned(),
                expected: Self::EXPECTED,
            }),
        }
    }
}

impl TryFrom<String> for BetweenSolvesMode {
    type Error = MpcError;
    fn try_from(text: String) -> Result<Self, MpcError> {
        text.parse()
    }
}

impl From<BetweenSolvesMode> for String {
    fn from(mode: BetweenSolvesMode) -> Self {
        mode.name().to_owned()
    }
}

/// How the planner predicts the response of a per-step output disturbance `d` (the RBF
/// observer's `d_hat`, [`tracking_core::PlanRequest::disturbance`]) over its horizon. In a
/// scenario file: `[controller.mpc] disturbance_response = "ramp"` or `"lifted"`; another
/// value is refused with [`MpcError::UnknownSetting`] naming the key.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum DisturbanceResponse {
    /// `y(k + i) += i d` (the paper's prediction with `d_hat`): each channel drifts on its own.
    #[default]
    Ramp,
    /// `y(k + i) += sum_{j < i} C A^j B_d d`: the drift enters the lifted state as the pose's
    /// change would (its position and yaw, and the heading `(cos, sin)` of the yaw turned
    /// with it, linearised at the frame's origin) and is carried by the model's own dynamics,
    /// so that a yaw drift turns the predicted path and moves it sideways as a turned vehicle
    /// moves. Needs a model lifting in the frame of the pose, with a frame map.
    Lifted,
}

impl DisturbanceResponse {
    /// The setting's key in a scenario file's `[controller.mpc]` table.
    pub const KEY: &'static str = "disturbance_response";
    /// The values accepted, quoted, as the error lists them.
    const EXPECTED: &'static str = "\"ramp\", \"lifted\"";

    /// The value's name in a scenario file.
    pub fn name(self) -> &'static str {
        match self {
            Self::Ramp => "ramp",
            Self::Lifted => "lifted",
        }
    }
}

impl std::str::FromStr for DisturbanceResponse {
    type Err = MpcError;

    /// # Errors
    /// [`MpcError::UnknownSetting`] for a name other than `ramp` and `lifted`.
    fn from_str(text: &str) -> Result<Self, MpcError> {
        match text {
            "ramp" => Ok(Self::Ramp),
            "lifted" => Ok(Self::Lifted),
            other => Err(MpcError::UnknownSetting {
                key: Self::KEY,
                value: other.to_owned(),
                expected: Self::EXPECTED,
            }),
        }
    }
}

impl TryFrom<String> for DisturbanceResponse {
    type Error = MpcError;
    fn try_from(text: String) -> Result<Self, MpcError> {
        text.parse()
    }
}

impl From<DisturbanceResponse> for String {
    fn from(response: DisturbanceResponse) -> Self {
        response.name().to_owned()
    }
}

/// Configuration of [`crate::LiftedMpc`].
///
/// Weights act on the output `y = (x, y, yaw)` (Q, P, `3 x 3`) and on the model input
/// `u' = transform(u)` (R and the rate weight, `m x m`, `m = 2`): with the product transform
/// `u' = (v, v tan delta)` the R weight penalises `v tan(delta) - v_r tan(delta_r)`, not the
/// steering angle itself.
///
/// In a scenario file (`[controller.mpc]`) the fields carry the paper's names: `Q`, `R`, `P`,
/// `lambda`, `N0`, and `S` for the rate weight; fields left out keep their defaults, and the
/// nominal command is not read (the facade sets it from the reference speed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MpcConfig {
    /// Output weight `Q` on `y_e(k + i)`, `i = 0..N-1` (eq. 33). Positive semidefinite.
    /// Default `diag(1, 1, 0.5)` (the paper).
    #[serde(rename = "Q")]
    pub output_weight: Weight,
    /// Input weight `R` on `u_e(k + i) = u'(k + i) - u'_r(k + i)`. Positive definite.
    /// Default `diag(0.4, 0.4)` (the paper).
    #[serde(rename = "R")]
    pub input_weight: Weight,
    /// Terminal weight `P` on `y_e(k + N)`, also the shape of the terminal set. Positive
    /// definite. Default `diag(0.5, 0.5, 0.5)` (the paper).
    #[serde(rename = "P")]
    pub terminal_weight: Weight,
    /// Radius `lambda` of the terminal set `||y_e(N)||_P^2 <= lambda^2` (eq. 36); `None`
    /// drops the terminal constraint. Default `Some(0.05)` (the paper).
    #[serde(rename = "lambda")]
    pub terminal_radius: Option<f64>,
    /// Weight `S` on `u'(k + i) - u'(k + i - 1)`, `u'(k - 1)` the previous command; `None` for
    /// none. Positive semidefinite. Default `None` (the paper has no rate term).
    #[serde(rename = "S")]
    pub rate_weight: Option<Weight>,
    /// Longest horizon, control steps. Default 20 (the paper's `N_0`).
    #[serde(rename = "N0")]
    pub max_horizon: usize,
    /// Physical bounds and rate bounds per control step. Default: 0 to 10 m/s, 0.5 rad,
    /// at most 0.5 m/s and 0.03 rad of change per control step (0.1 s): a plant with
    /// rate-limited steering otherwise receives full-lock commands from a large initial offset.
    #[serde(deserialize_with = "bounds_over_defaults")]
    pub bounds: InputBounds,
    /// The command the prediction is built around: bilinear terms are frozen at
    /// `u'_nom = transform(nominal_command)`, `A_eff = A + sum_i u'_nom,i N_i`, and the
    /// steering-rate bound is mapped to the product transform at its speed. Default `(5, 0)`.
    #[serde(skip)]
    pub nominal_command: Command,
    /// Terminal-slack penalty.
    pub slack_penalty: SlackPenalty,
    /// The terminal set as a hard constraint (the paper's eq. 36): a solve that needed a
    /// slack above `slack_penalty.tolerance` returns [`MpcError::Infeasible`] and the
    /// controller falls back (stored plan, then local law) instead of applying it. The exact
    /// linear penalty keeps the slack at zero whenever the set is reachable and the penalty
    /// exceeds the constraint's multiplier, so a slack marks an out-of-reach set. Default
    /// `false` (soft).
    pub terminal_hard: bool,
    /// clarabel's settings.
    pub solver: SolverSettings,
    /// What the planner does between two solves (APET-MPC). Default
    /// [`BetweenSolvesMode::Feedback`], chosen on the robustness suite's tuning cases
    /// (crates/mpc-qp/README.md, "Feedback between solves").
    pub between_solves: BetweenSolvesMode,
    /// How a per-step output disturbance is carried over the horizon. Default
    /// [`DisturbanceResponse::Ramp`].
    pub disturbance_response: DisturbanceResponse,
}

/// The bounds of a serialised configuration: each bound given replaces the one of
/// [`MpcConfig::default`], so that a table with only `dv_max` keeps the default steering rate
/// (serde's field default would take [`InputBounds::default`], which has no rate bounds). A
/// file therefore cannot remove a default rate bound; set a large one instead.
fn bounds_over_defaults<'de, D: serde::Deserializer<'de>>(
    deserializer: D,
) -> Result<InputBounds, D::Error> {
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct GivenBounds {
        v_min: Option<f64>,
        v_max: Option<f64>,
        delta_max: Option<f64>,
        dv_max: Option<f64>,
        ddelta_max: Option<f64>,
    }
    let given = GivenBounds::deserialize(deserializer)?;
    // Met with the plant's bounds by `min` / `max`, a NaN would be dropped in silence.
    for (name, value) in [
        ("v_min", given.v_min),
        ("v_max", given.v_max),
        ("delta_max", given.delta_max),
        ("dv_max", given.dv_max),
        ("ddelta_max", given.ddelta_max),
    ] {
        if let Some(value) = value.filter(|value| !value.is_finite()) {
            return Err(serde::de::Error::custom(format!(
                "bounds: {name} = {value} is not a finite number"
            )));
        }
    }
    let default = MpcConfig::default().bounds;
    Ok(InputBounds {
        v_min: given.v_min.unwrap_or(default.v_min),
        v_max: given.v_max.unwrap_or(default.v_max),
        delta_max: given.delta_max.unwrap_or(default.delta_max),
        dv_max: given.dv_max.or(default.dv_max),
        ddelta_max: given.ddelta_max.or(default.ddelta_max),
    })
}

impl Default for MpcConfig {
    fn default() -> Self {
        Self {
            output_weight: Weight::Diagonal(vec![1.0, 1.0, 0.5]),
            input_weight: Weight::Diagonal(vec![0.4, 0.4]),
            terminal_weight: Weight::Diagonal(vec![0.5, 0.5, 0.5]),
            terminal_radius: Some(0.05),
            rate_weight: None,
            max_horizon: 20,
            bounds: InputBounds {
                dv_max: Some(0.5),
                ddelta_max: Some(0.03),
                ..InputBounds::default()
            },
            nominal_command: Command::new(5.0, 0.0),
            slack_penalty: SlackPenalty::default(),
            terminal_hard: false,
            solver: SolverSettings::default(),
            between_solves: BetweenSolvesMode::default(),
            disturbance_response: DisturbanceResponse::default(),
        }
    }
}

/// The configuration's matrices, checked.
pub(crate) struct CheckedWeights {
    pub q: Mat<f64>,
    pub r: Mat<f64>,
    pub p: Mat<f64>,
    pub rate: Option<Mat<f64>>,
}

/// The longest horizon a configuration may ask for. The condensed problem is dense and the
/// planner builds one for every horizon up to `N` (the event trigger shrinks and regrows it),
/// each with its constraint rows' Gram matrix, so the memory grows as `N^3`: at `N = 100` the
/// shipped model's planner holds 0.38 GB and takes 2 s to build, at 150 1.2 GB and 6 s, and
/// at 1000 it ran out of memory; a longer `N` is refused before it allocates.
pub const MAX_HORIZON_LIMIT: usize = 100;

impl MpcConfig {
    /// Checks every field for `n_out` outputs and `n_in` model inputs.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) for a horizon of 0 or above
    /// [`MAX_HORIZON_LIMIT`], a radius that is not positive and
    /// finite, penalties that are negative or non-finite, tolerances that are not positive;
    /// the errors of [`Weight::to_matrix`]; bound errors of the shared crate.
    pub fn validate(&self, n_out: usize, n_in: usize) -> Result<(), MpcError> {
        self.checked(n_out, n_in).map(|_| ())
    }

    pub(crate) fn checked(&self, n_out: usize, n_in: usize) -> Result<CheckedWeights, MpcError> {
        if self.max_horizon == 0 || self.max_horizon > MAX_HORIZON_LIMIT {
            return Err(MpcError::Core(CoreError::InvalidParameter {
                name: "max_horizon",
                value: self.max_horizon as f64,
                reason: "must be at least 1 and at most 100 (MAX_HORIZON_LIMIT)",
            }));
        }
        if let Some(radius) = self.terminal_radius {
            if !(radius.is_finite() && radius > 0.0) {
                return Err(MpcError::Core(CoreError::InvalidParameter {
                    name: "terminal_radius",
                    value: radius,
                    reason: "must be positive and finite",
                }));
            }
        }
        self.bounds.validate()?;
        crate::error::check_finite(
            "nominal_command",
            &[self.nominal_command.v, self.nominal_command.delta],
        )?;
        self.slack_penalty.validate()?;
        self.solver.validate()?;
        Ok(CheckedWeights {
            q: self
                .output_weight
                .to_matrix("output_weight Q", n_out, false)?,
            r: self.input_weight.to_matrix("input_weight R", n_in, true)?,
            p: self
                .terminal_weight
                .to_matrix("terminal_weight P", n_out, true)?,
            rate: match &self.rate_weight {
                Some(weight) => Some(weight.to_matrix("rate_weight", n_in, false)?),
                None => None,
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_are_checked_for_shape_symmetry_and_definiteness() {
        let full = Weight::Full(vec![vec![2.0, 1.0], vec![1.0, 2.0]]);
        let matrix = full.to_matrix("w", 2, true).expect("eigenvalues 1 and 3");
        assert_eq!(matrix[(0, 1)], 1.0);
        // Eigenvalues 0 and 2: semidefinite, not definite.
        let singular = Weight::Full(vec![vec![1.0, 1.0], vec![1.0, 1.0]]);
        assert!(singular.to_matrix("w", 2, false).is_ok());
        assert!(matches!(
            singular.to_matrix("w", 2, true),
            Err(MpcError::NotPositiveDefinite {
                required: "definite",
                ..
            })
        ));
        assert!(matches!(
            Weight::Diagonal(vec![1.0]).to_matrix("w", 2, true),
            Err(MpcError::Core(CoreError::Dimension {
                expected: 2,
                got: 1,
                ..
            }))
        ));
        assert!(matches!(
            Weight::Diagonal(vec![1.0, f64::NAN]).to_matrix("w", 2, true),
            Err(MpcError::Core(CoreError::NonFinite { index: 1, .. }))
        ));
    }

    #[test]
    fn default_config_is_valid_and_bad_fields_are_named() {
        assert!(MpcConfig::default().validate(3, 2).is_ok());
        let no_penalty = MpcConfig {
            slack_penalty: SlackPenalty {
                linear: 0.0,
                quadratic: 0.0,
                tolerance: 1e-6,
            },
            ..MpcConfig::default()
        };
        assert!(matches!(
            no_penalty.validate(3, 2),
            Err(MpcError::Core(CoreError::InvalidParameter {
                name: "slack_penalty.linear",
                ..
            }))
        ));
        for horizon in [0, MAX_HORIZON_LIMIT + 1] {
            let bad_horizon = MpcConfig {
                max_horizon: horizon,
                ..MpcConfig::default()
            };
            assert!(matches!(
                bad_horizon.validate(3, 2),
                Err(MpcError::Core(CoreError::InvalidParameter {
                    name: "max_horizon",
                    ..
                }))
            ));
        }
        let longest = MpcConfig {
            max_horizon: MAX_HORIZON_LIMIT,
            ..MpcConfig::default()
        };
        assert!(longest.validate(3, 2).is_ok());
        let overlong_step = MpcConfig {
            solver: SolverSettings {
                max_step_fraction: 1.5,
                ..SolverSettings::default()
            },
            ..MpcConfig::default()
        };
        assert!(matches!(
            overlong_step.validate(3, 2),
            Err(MpcError::Core(CoreError::InvalidParameter {
                name: "solver.max_step_fraction",
                ..
            }))
        ));
        let negative_regularization = MpcConfig {
            solver: SolverSettings {
                static_regularization: -1e-8,
                ..SolverSettings::default()
            },
            ..MpcConfig::default()
        };
        assert!(matches!(
            negative_regularization.validate(3, 2),
            Err(MpcError::Core(CoreError::InvalidParameter {
                name: "solver.static_regularization",
                ..
            }))
        ));
    }
}
