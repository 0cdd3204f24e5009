//! The model specification: observables of the lifting, scaling, frame, input transform and
//! fit options, as read from a TOML file (`observables = ["state"]` is the simplest one).

use crate::error::{KoopmanError, invalid};
use crate::rate_limit::{self, InputRateLimit};
use serde::{Deserialize, Deserializer, Serialize};
use tracking_core::InputTransform;

/// Radial basis function kernel, of `r = ||s - c|| / width` where `s` are the scaled
/// arguments and `c` a centre.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RbfKernel {
    /// `exp(-r^2)`.
    Gaussian,
    /// `r^2 ln r` (0 at `r = 0`), the kernel of Korda and Mezic (2018).
    ThinPlate,
}

/// How RBF centres are chosen from the training data when they are not given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CentreSelection {
    /// k-means++ seeding followed by a few Lloyd iterations, on a seeded subsample.
    KmeansPlusPlus,
    /// Distinct random training points.
    RandomSamples,
}

/// One group of observables `psi_i` of the lifted state `z = psi(window)` (eq. 8).
///
/// Indices name components of the output `y = (x, y, yaw)` (`components`, `angle`) or of the
/// model input `u'` after the input transform (`input`, input `components`). Delays count
/// model steps. Linear observables (state, delays, differences, filtered inputs, products)
/// are only divided by a scale, so that exact linear structure survives scaling; nonlinear
/// ones (polynomials, RBFs) act on arguments centred and scaled to about `[-1, 1]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Observable {
    /// The current output `y(k)`, all components (`"state"` in spec and model files).
    #[serde(rename = "state")]
    Output,
    /// The constant 1.
    Constant,
    /// `sin` and `cos` of the chosen output components (e.g. yaw), unscaled.
    SinCos {
        /// Output components.
        components: Vec<usize>,
    },
    /// All monomials of total degree `2..=degree` of the chosen (scaled, centred) output
    /// components, in graded lexicographic order.
    Polynomial {
        /// Highest total degree, at least 2.
        degree: u32,
        /// Output components.
        components: Vec<usize>,
    },
    /// Radial basis functions of the chosen (scaled, centred) output components.
    Rbf {
        /// Kernel.
        kernel: RbfKernel,
        /// Number of centres (ignored when `centres` is given).
        #[serde(default)]
        count: usize,
        /// Width in scaled units, > 0.
        width: f64,
        /// Output components forming the argument.
        components: Vec<usize>,
        /// Centre selection when `centres` is not given.
        #[serde(default = "default_selection")]
        selection: CentreSelection,
        /// Seed of the centre selection.
        #[serde(default)]
        seed: u64,
        /// Centres in scaled units (each of length `components.len()`); filled in by the fit.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        centres: Option<Vec<Vec<f64>>>,
    },
    /// Past outputs `y_c(k - i)`, `i = 1..=delays`.
    OutputDelays {
        /// Output components.
        components: Vec<usize>,
        /// Number of delays.
        delays: usize,
    },
    /// Output differences `y_c(k) - y_c(k - i)`, `i = 1..=lags` (translation invariant).
    OutputDifferences {
        /// Output components.
        components: Vec<usize>,
        /// Number of lags.
        lags: usize,
    },
    /// Past model inputs `u'_c(k - i)`, `i = 1..=delays`.
    InputDelays {
        /// Model input components.
        components: Vec<usize>,
        /// Number of delays.
        delays: usize,
    },
    /// Exponentially filtered model inputs `f(j + 1) = a f(j) + (1 - a) u'(j)`,
    /// `a = exp(-dt / tau)`, evaluated over the last `ceil(window_factor tau / dt)` inputs
    /// starting from the oldest one. The recursion is linear, so the fit can represent it.
    FilteredInputs {
        /// Model input components.
        components: Vec<usize>,
        /// Time constants `tau`, s.
        time_constants: Vec<f64>,
        /// Window length in time constants (default 3).
        #[serde(default = "default_window_factor")]
        window_factor: f64,
    },
    /// Products `s cos(y_angle(k))` and `s sin(y_angle(k))` where `s` is the last model input
    /// `u'_input(k - 1)` or, with a time constant, that input filtered as in
    /// [`Observable::FilteredInputs`]: the velocity direction terms of a car.
    InputTrig {
        /// Model input component (0 = speed).
        input: usize,
        /// Output component holding the angle (2 = yaw).
        angle: usize,
        /// Optional filter time constant, s.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        time_constant: Option<f64>,
        /// Window length in time constants for the filter (default 3).
        #[serde(default = "default_window_factor")]
        window_factor: f64,
    },
}

fn default_selection() -> CentreSelection {
    CentreSelection::KmeansPlusPlus
}

fn default_window_factor() -> f64 {
    3.0
}

/// Reads the observables list, accepting the short forms `"state"` and `"constant"`, with
/// errors naming the offending entry.
fn deserialize_observables<'de, D: Deserializer<'de>>(
    deserializer: D,
) -> Result<Vec<Observable>, D::Error> {
    use serde::de::Error;
    let entries = Vec::<serde_json::Value>::deserialize(deserializer)?;
    entries
        .into_iter()
        .enumerate()
        .map(|(index, entry)| match &entry {
            serde_json::Value::String(name) => match name.as_str() {
                "state" => Ok(Observable::Output),
                "constant" => Ok(Observable::Constant),
                other => Err(D::Error::custom(format!(
                    "observables[{index}]: unknown short form {other:?} (use \"state\", \
                     \"constant\" or a table with a `kind`)"
                ))),
            },
            _ => serde_json::from_value(entry)
                .map_err(|error| D::Error::custom(format!("observables[{index}]: {error}"))),
        })
        .collect()
}

/// Scaling of observables computed from the training data.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scaling {
    /// Nonlinear arguments centred and scaled by their half range, lifted coordinates and
    /// regressor input columns divided by their largest magnitude.
    #[default]
    Range,
    /// No scaling (useful to read `A`, `B` directly in known coordinates).
    None,
}

/// The frame the lifting sees the outputs in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Frame {
    /// World frame.
    #[default]
    World,
    /// The frame of the current pose at lift time (outputs `[x, y, yaw, ...]`): the window is
    /// rotated and translated into it before lifting and predictions are mapped back.
    Pose,
}

/// Model structure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Structure {
    /// `z+ = A z + B u'` (eq. 12).
    #[default]
    Linear,
    /// `z+ = A z + B u' + sum_i u'_i N_i z`.
    Bilinear,
}

/// How the rows of `[A B]` for the coordinates whose next value the lifting itself fixes are
/// obtained: the constant (`1` next step too) and the input delays (the first is the input of
/// this step, each later one the one before it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InputRows {
    /// Fitted by the regression like every other row: near the exact rows, but only near
    /// (the ridge and the regressor's collinearities choose among equivalent rows), and part
    /// of the stability constraint's problem.
    #[default]
    Fitted,
    /// Set to the exact rows; the other rows are fitted with those coordinates as regressors
    /// of the input's kind, so that the stability constraint acts on the fitted block alone
    /// (`A` is block triangular: the exact block's eigenvalues are the constant's 1 and the
    /// delays' 0).
    Exact,
}

/// How the normal equations of eq. (17) are solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Solver {
    /// Householder QR of the (ridge-augmented) regressor: accurate, holds all data.
    #[default]
    Qr,
    /// `G = Phi' Phi` and `V = Phi' Y` accumulated run by run (eqs. 19-20), then a Cholesky
    /// solve of `G + N lambda I`: memory independent of the number of samples.
    NormalEquations,
}

/// How the output matrix `C` of eq. (15) is obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputMap {
    /// A selection of the state coordinates when the lifting contains the state, else least
    /// squares.
    #[default]
    Auto,
    /// Least squares `min ||Y - C Z||` (eq. 18).
    LeastSquares,
    /// Selection of the state coordinates (requires the `state` observable).
    Selection,
}

/// Whether the fit constrains the spectrum of `A`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stability {
    /// Plain least squares: `A` as the data give it (warned about when unstable).
    #[default]
    Unconstrained,
    /// `rho(A) <= 1` by construction: the least-squares `A` is put in a partial real Schur
    /// form, its eigenvalues outside the unit circle moved onto it and their split partners
    /// (the stable eigenvalues nearest to 1, as many as lower the one-step residual) set to 1,
    /// the couplings between them kept; then `B` and the `N_i` are refitted with that `A`
    /// fixed (`crate::stability`). A stable least-squares `A` is kept as it is.
    Constrained,
    /// `rho(A) <= 1` by the least squares over the whole `[A B N_i]` under gain constraints
    /// `u' A v <= 1` from the top singular pairs of `A`, added one at a time until `A` is
    /// stable (constraint generation, Boots et al. 2007), then refined towards the
    /// unconstrained fit while it stays stable (`crate::stability::constraint_generation`). A
    /// stable least-squares `A` is kept as it is.
    ConstrainedLeastSquares,
    /// The constrained least squares of `ConstrainedLeastSquares` over `A` alone, with `B`
    /// and the `N_i` kept as the unconstrained least squares gives them
    /// (`crate::stability::constrained_state_matrix`): the input response the data fit
    /// best stays, and only the free response is made stable. A stable least-squares `A`
    /// is kept as it is.
    ConstrainedLeastSquaresKeepInputs,
    /// The constrained least squares of `ConstrainedLeastSquares` continued past the first
    /// stable iterate to a local optimum over the stable set, by steps under the linearised
    /// moduli of the eigenvalues near the unit circle, each kept stable
    /// (`crate::stability::constrained_optimum`). A stable least-squares `A` is kept as it is.
    ConstrainedLeastSquaresOptimum,
    /// `ConstrainedLeastSquaresOptimum` over `A` alone, `B` and the `N_i` kept as the
    /// unconstrained least squares gives them.
    ConstrainedLeastSquaresOptimumKeepInputs,
    /// `ConstrainedLeastSquaresOptimum` with a second linearisation, where two eigenvalues
    /// near the circle that may meet are constrained by the trace and determinant of `A` on
    /// their invariant subspace (Jury's conditions), and the better end of the two orders of
    /// descents kept, so never worse by the objective
    /// (`crate::stability::constrained_optimum_clusters`). A stable least-squares `A` is kept
    /// as it is.
    ConstrainedLeastSquaresOptimumClusters,
}

/// Everything that defines a model before it sees data: the lifting and the fit options.
///
/// The default (`ModelSpec::default()`) is the crate's default lifting for the car-like robot;
/// see [`ModelSpec::car_default`]. A TOML file only needs `observables`; other fields default
/// to: `scaling = "range"`, `frame = "world"`, `input_transform = "identity"`,
/// `structure = "linear"`, `solver = "qr"`, `output_map = "auto"`, `ridge = 0`, `stride = 1`,
/// `frame_lags = [0]`, `input_rate_limits = []`, `stability = "unconstrained"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSpec {
    /// Observables, in the order they appear in `z`.
    #[serde(deserialize_with = "deserialize_observables")]
    pub observables: Vec<Observable>,
    /// Scaling from the training data.
    #[serde(default)]
    pub scaling: Scaling,
    /// Frame of the lifting.
    #[serde(default)]
    pub frame: Frame,
    /// Map from physical commands to model inputs.
    #[serde(default)]
    pub input_transform: InputTransform,
    /// Linear or bilinear model.
    #[serde(default)]
    pub structure: Structure,
    /// Least-squares solver.
    #[serde(default)]
    pub solver: Solver,
    /// How `C` is obtained.
    #[serde(default)]
    pub output_map: OutputMap,
    /// Ridge `lambda >= 0`: minimises `(1/N) ||Y - Phi K||^2 + lambda ||K||^2` over the `N`
    /// snapshot pairs, in scaled coordinates.
    #[serde(default)]
    pub ridge: f64,
    /// Fit at `stride` data steps per model step (inputs averaged over each block), e.g. 5
    /// for a 0.1 s model from 0.02 s data.
    #[serde(default = "default_stride")]
    pub stride: usize,
    /// With `frame = "pose"`: each snapshot pair `(z_k, z_{k+1})` is lifted in the frames of
    /// the poses `k - j` for every `j` here, so that the fit sees the lifted state away from
    /// the frame origin as it is during a multi-step rollout.
    #[serde(default = "default_frame_lags")]
    pub frame_lags: Vec<usize>,
    /// Rate limits of the actuators: the commands are passed through them before the input
    /// transform, in training and in prediction, so that the model sees the commands as the
    /// actuators can follow them (see [`InputRateLimit`]). Empty: commands as sent.
    #[serde(default)]
    pub input_rate_limits: Vec<InputRateLimit>,
    /// Whether `A` is constrained to be stable (`rho(A) <= 1`); an unknown value is refused.
    #[serde(default)]
    pub stability: Stability,
    /// Whether the constant's and the input delays' rows are fitted or exact ([`InputRows`]).
    #[serde(default)]
    pub input_rows: InputRows,
}

fn default_stride() -> usize {
    1
}

fn default_frame_lags() -> Vec<usize> {
    vec![0]
}

impl Default for ModelSpec {
    /// [`ModelSpec::car_default`].
    fn default() -> Self {
        Self::car_default()
    }
}

impl ModelSpec {
    /// A spec with the given observables and every other field at its default.
    pub fn with_observables(observables: Vec<Observable>) -> Self {
        Self {
            observables,
            scaling: Scaling::Range,
            frame: Frame::World,
            input_transform: InputTransform::Identity,
            structure: Structure::Linear,
            solver: Solver::Qr,
            output_map: OutputMap::Auto,
            ridge: 0.0,
            stride: 1,
            frame_lags: vec![0],
            input_rate_limits: Vec::new(),
            stability: Stability::Unconstrained,
            input_rows: InputRows::Fitted,
        }
    }

    /// The default lifting for a car-like robot with outputs `(x, y, yaw)` and commands
    /// `(v, delta)` (it is `fixtures/liftings/default.toml`): state, constant, `sin`/`cos` of
    /// yaw, yaw differences over 3 lags, position differences over 1 lag, 5 delayed model
    /// inputs, model inputs filtered with 0.1, 0.3 and 1 s, and `cos`/`sin` of yaw times the
    /// last speed and times both model inputs filtered with 0.3 s; the input transform
    /// `u' = (v, v tan delta)`, a bilinear term, prediction in the frame of the current pose
    /// (fitted on frames 0 to 100 steps back), ridge `1e-7`, and the steering command through
    /// a rate limit of 0.4 rad/s (the `car` preset's servo). No observable depends on the
    /// position other than the position itself.
    pub fn car_default() -> Self {
        let trig = |input, time_constant| Observable::InputTrig {
            input,
            angle: 2,
            time_constant,
            window_factor: 3.0,
        };
        Self {
            observables: vec![
                Observable::Output,
                Observable::Constant,
                Observable::SinCos {
                    components: vec![2],
                },
                Observable::OutputDifferences {
                    components: vec![2],
                    lags: 3,
                },
                Observable::OutputDifferences {
                    components: vec![0, 1],
                    lags: 1,
                },
                Observable::InputDelays {
                    components: vec![0, 1],
                    delays: 5,
                },
                trig(0, None),
                Observable::FilteredInputs {
                    components: vec![0, 1],
                    time_constants: vec![0.1, 0.3, 1.0],
                    window_factor: 3.0,
                },
                trig(0, Some(0.3)),
                trig(1, Some(0.3)),
            ],
            frame: Frame::Pose,
            frame_lags: vec![0, 1, 2, 5, 10, 20, 50, 100],
            input_transform: InputTransform::SpeedTimesTanSteer,
            structure: Structure::Bilinear,
            ridge: 1e-7,
            input_rate_limits: vec![InputRateLimit {
                input: 1,
                rate: 0.4,
            }],
            ..Self::with_observables(Vec::new())
        }
    }

    /// Parses a JSON spec (the same fields as the TOML files, which `xtask` reads with serde)
    /// and validates it.
    ///
    /// # Errors
    /// [`KoopmanError::InvalidSetting`] naming the parse problem or the first invalid field.
    pub fn from_json(text: &str) -> Result<Self, KoopmanError> {
        let spec: Self =
            serde_json::from_str(text).map_err(|error| invalid("spec", error.to_string()))?;
        spec.validate()?;
        Ok(spec)
    }

    /// Checks the spec on its own (component indices are checked against the data at fit).
    ///
    /// # Errors
    /// [`KoopmanError::InvalidSetting`] naming the first invalid field.
    pub fn validate(&self) -> Result<(), KoopmanError> {
        if self.observables.is_empty() {
            return Err(invalid("observables", "the lifting has no observables"));
        }
        for (index, observable) in self.observables.iter().enumerate() {
            // A copy adds columns equal to others: a rank-deficient fit and nothing more.
            if let Some(first) = self.observables[..index]
                .iter()
                .position(|o| o == observable)
            {
                return Err(invalid(
                    format!("observables[{index}]"),
                    format!("repeats observables[{first}]"),
                ));
            }
        }
        if !(self.ridge.is_finite() && self.ridge >= 0.0) {
            return Err(invalid(
                "ridge",
                format!("{} must be finite and >= 0", self.ridge),
            ));
        }
        if self.stride == 0 {
            return Err(invalid("stride", "0 must be at least 1"));
        }
        if self.frame_lags.is_empty() {
            return Err(invalid("frame_lags", "empty: give at least [0]"));
        }
        if self.frame == Frame::World && self.frame_lags != [0] {
            return Err(invalid(
                "frame_lags",
                format!("{:?} only applies to frame = \"pose\"", self.frame_lags),
            ));
        }
        if self.output_map == OutputMap::Selection
            && !self.observables.contains(&Observable::Output)
        {
            return Err(invalid(
                "output_map",
                "\"selection\" needs the \"state\" observable",
            ));
        }
        for (index, observable) in self.observables.iter().enumerate() {
            validate_observable(index, observable)?;
        }
        rate_limit::validate(&self.input_rate_limits)
    }
}

fn positive(name: String, value: f64) -> Result<(), KoopmanError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(invalid(
            name,
            format!("{value} must be positive and finite"),
        ))
    }
}

fn validate_observable(index: usize, observable: &Observable) -> Result<(), KoopmanError> {
    let name = |field: &str| format!("observables[{index}].{field}");
    let non_empty = |field: &str, list: &[usize]| {
        if list.is_empty() {
            Err(invalid(name(field), "empty list"))
        } else {
            Ok(())
        }
    };
    match observable {
        Observable::Output | Observable::Constant => Ok(()),
        Observable::SinCos { components } => non_empty("components", components),
        Observable::Polynomial { degree, components } => {
            non_empty("components", components)?;
            if *degree < 2 || *degree > 8 {
                return Err(invalid(
                    name("degree"),
                    format!("{degree} must lie in 2..=8"),
                ));
            }
            Ok(())
        }
        Observable::Rbf {
            count,
            width,
            components,
            centres,
            ..
        } => {
            non_empty("components", components)?;
            positive(name("width"), *width)?;
            match centres {
                Some(centres) => {
                    if centres.is_empty() {
                        return Err(invalid(name("centres"), "empty list"));
                    }
                    for centre in centres {
                        if centre.len() != components.len() || centre.iter().any(|c| !c.is_finite())
                        {
                            return Err(invalid(
                                name("centres"),
                                format!("{centre:?} must have {} finite entries", components.len()),
                            ));
                        }
                    }
                    Ok(())
                }
                None if *count == 0 => Err(invalid(name("count"), "0: give count or centres")),
                None => Ok(()),
            }
        }
        Observable::OutputDelays { components, delays } => {
            non_empty("components", components)?;
            if *delays == 0 {
                return Err(invalid(name("delays"), "0 must be at least 1"));
            }
            Ok(())
        }
        Observable::OutputDifferences { components, lags } => {
            non_empty("components", components)?;
            if *lags == 0 {
                return Err(invalid(name("lags"), "0 must be at least 1"));
            }
            Ok(())
        }
        Observable::InputDelays { components, delays } => {
            non_empty("components", components)?;
            if *delays == 0 {
                return Err(invalid(name("delays"), "0 must be at least 1"));
            }
            Ok(())
        }
        Observable::FilteredInputs {
            components,
            time_constants,
            window_factor,
        } => {
            non_empty("components", components)?;
            if time_constants.is_empty() {
                return Err(invalid(name("time_constants"), "empty list"));
            }
            for tau in time_constants {
                positive(name("time_constants"), *tau)?;
            }
            positive(name("window_factor"), *window_factor)
        }
        Observable::InputTrig {
            time_constant,
            window_factor,
            ..
        } => {
            if let Some(tau) = time_constant {
                positive(name("time_constant"), *tau)?;
            }
            positive(name("window_factor"), *window_factor)
        }
    }
}
