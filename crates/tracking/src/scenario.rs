//! Scenario files (TOML): plant, reference, run settings, controller and observer parameters.
//!
//! A scenario names everything a closed-loop run needs except the model, which comes from a
//! model file or from training. The controller and observer sections use the paper's names
//! (Q, R, P, lambda, N0, sigma, N_min, L_f, epsilon_bar, RBF centres and widths) and are mapped
//! onto the configuration types of `mpc-qp`, `event-trigger` and `rbf-observer`.

use crate::error::TrackingError;
use crate::kalman::EstimatorConfig;
use event_trigger::{ApetConfig, TerminalRegion};
use mpc_qp::{MpcConfig, Weight};
use rbf_observer::{
    CompensationConfig, FeatureMap, NoiseBand, NoiseSource, RbfCentres, RbfObserverConfig,
    RbfWidths, UpdateLaw,
};
use serde::{Deserialize, Serialize};
use std::path::Path;
use tracking_core::{Command, InputBounds, Pose};
use vehicle_sim::{PlantConfig, ReferenceConfig};

/// A closed-loop scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name, used in file names and reports (`line`, `double_shift`, ...).
    pub name: String,
    /// One sentence for people.
    #[serde(default)]
    pub description: String,
    /// Plant preset, disturbance and measurement noise.
    #[serde(default)]
    pub plant: PlantConfig,
    /// Reference path and speed.
    #[serde(default)]
    pub reference: ReferenceConfig,
    /// A CSV file of path points (header `x,y`), relative to the scenario file; its points
    /// replace those of a `kind = "path"` reference when the scenario is read with
    /// [`Scenario::from_file`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_file: Option<std::path::PathBuf>,
    /// Duration, sample time and initial condition.
    #[serde(default)]
    pub run: RunSpec,
    /// Controller parameters.
    #[serde(default)]
    pub controller: ControllerConfig,
    /// Observer parameters.
    #[serde(default)]
    pub observer: ObserverSpec,
}

/// Duration, sample time and initial condition of a run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunSpec {
    /// Duration, s (the paper: 30).
    pub duration: f64,
    /// Control sample time, s (the paper: 0.1).
    pub control_dt: f64,
    /// Initial pose `(x, y, yaw)` (the paper: the origin).
    pub initial_pose: [f64; 3],
    /// Initial speed, m/s; the reference speed when absent.
    pub initial_speed: Option<f64>,
}

impl Default for RunSpec {
    fn default() -> Self {
        Self {
            duration: 30.0,
            control_dt: 0.1,
            initial_pose: [0.0; 3],
            initial_speed: None,
        }
    }
}

/// Controller parameters: the configuration types of the controller crates, each under its
/// own table with the paper's names (`[controller.mpc]`: Q, R, P, lambda, N0, S,
/// between_solves = "feedback", "feedback_always" or "open_loop", and disturbance_response = "ramp" or "lifted";
/// `[controller.trigger]`: sigma, N_min, growth_step, deviation, measurement_noise, and
/// `[controller.trigger.threshold]`: kind = "chi_square" (false_alarm) or "lipschitz" (L_f,
/// epsilon_bar); `[controller.compensation]`: mode, damping; `[controller.estimator]`:
/// measurement_noise, measurement_noise_estimate, initial_measurement_noise, forgetting,
/// disturbance_noise_ratio, disturbance_forgetting, disturbance_significance,
/// disturbance_release, drift_turns_heading, model_error, known_input_coordinates, disturbance, trigger_covariance, disturbance_frame, heading). Their
/// defaults are the crates' `Default`s. P, lambda and N0 are stored once, in
/// the MPC configuration: the event trigger's horizon policy takes them from the planner.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    /// The finite-horizon problem (eqs. 33 to 36) and its command bounds. The physical bounds
    /// are met with the plant's: the planner uses the tighter of the two.
    pub mpc: MpcConfig,
    /// The event trigger of APET-MPC (eq. 37, Remark 1, the horizon floor).
    pub trigger: ApetConfig,
    /// How the disturbance estimate is compensated (for `rbf-*` controllers).
    pub compensation: CompensationConfig,
    /// The offset-free Kalman filter of the `kf-*` controllers.
    pub estimator: EstimatorConfig,
}

/// The controller crates' names of parameters a scenario file spells otherwise, with the
/// file's key: an error about one of them names the key the user wrote.
const FILE_KEYS: [(&str, &str); 5] = [
    ("max_horizon", "controller.mpc.N0"),
    ("terminal_radius", "controller.mpc.lambda"),
    ("sigma", "controller.trigger.sigma"),
    ("floor", "controller.trigger.N_min"),
    ("growth_step", "controller.trigger.growth_step"),
];

/// `error`, with a controller crate's parameter name replaced by the scenario file's key
/// ([`FILE_KEYS`]) where it is one of those.
fn in_file_keys(error: TrackingError) -> TrackingError {
    let core = match &error {
        TrackingError::Mpc(mpc_qp::MpcError::Core(core))
        | TrackingError::Trigger(event_trigger::TriggerError::Core(core)) => core,
        _ => return error,
    };
    if let tracking_core::CoreError::InvalidParameter {
        name,
        value,
        reason,
    } = core
        && let Some((_, key)) = FILE_KEYS.iter().find(|(crate_name, _)| crate_name == name)
    {
        return TrackingError::Scenario {
            reason: format!(
                "{key} = {}: {reason}",
                tracking_core::ReadableNumber(*value)
            ),
        };
    }
    error
}

/// Keys of the flat `[controller]` table of earlier scenario files, and where each went.
const MOVED_CONTROLLER_KEYS: [(&str, &str); 15] = [
    ("q", "controller.mpc.Q"),
    ("r", "controller.mpc.R"),
    ("p", "controller.mpc.P"),
    ("lambda", "controller.mpc.lambda"),
    ("n0", "controller.mpc.N0"),
    ("rate_weight", "controller.mpc.S"),
    ("speed_rate", "controller.mpc.bounds.dv_max"),
    ("steering_rate", "controller.mpc.bounds.ddelta_max"),
    ("sigma", "controller.trigger.sigma"),
    ("n_min", "controller.trigger.N_min"),
    ("deviation", "controller.trigger.deviation"),
    ("lipschitz", "controller.trigger.threshold.L_f"),
    ("epsilon_bar", "controller.trigger.threshold.epsilon_bar"),
    // `compensation` was the mode; it is now a table of its own.
    ("compensation_damping", "controller.compensation.damping"),
    ("compensation", "controller.compensation.mode"),
];

impl ControllerConfig {
    /// The paper's literal event-trigger settings ([`ApetConfig::with_paper_trigger`]: the
    /// Euclidean deviation, sigma = 4, floor 5), everything else as `self`.
    pub fn paper_literal(&self) -> Self {
        Self {
            trigger: self.trigger.with_paper_trigger(),
            ..self.clone()
        }
    }

    /// The MPC configuration for a plant with physical command bounds `plant` driven around
    /// `nominal` (the reference speed, straight ahead): the configured bounds met with the
    /// plant's, the configured rate bounds.
    pub fn mpc_config(&self, plant: InputBounds, nominal: Command) -> MpcConfig {
        let own = self.mpc.bounds;
        MpcConfig {
            bounds: InputBounds {
                v_min: own.v_min.max(plant.v_min),
                v_max: own.v_max.min(plant.v_max),
                delta_max: own.delta_max.min(plant.delta_max),
                ..own
            },
            nominal_command: nominal,
            ..self.mpc.clone()
        }
    }

    /// The terminal region of the MPC problem, for the event trigger's horizon policy.
    ///
    /// # Errors
    /// [`TrackingError::Scenario`] when P is not a diagonal of three entries or lambda is
    /// absent (the horizon policy needs the region).
    pub fn terminal_region(&self) -> Result<TerminalRegion, TrackingError> {
        let weight = match &self.mpc.terminal_weight {
            Weight::Diagonal(diagonal) => <[f64; 3]>::try_from(diagonal.as_slice()).ok(),
            Weight::Full(_) => None,
        }
        .ok_or_else(|| TrackingError::Scenario {
            reason: format!(
                "controller.mpc.P must be a diagonal of 3 entries for the event trigger, got {:?}",
                self.mpc.terminal_weight
            ),
        })?;
        let radius = self
            .mpc
            .terminal_radius
            .ok_or_else(|| TrackingError::Scenario {
                reason: "controller.mpc.lambda must be given for the event trigger".to_owned(),
            })?;
        Ok(TerminalRegion { weight, radius })
    }
}

/// The error for a key of the flat `[controller]` table of earlier scenario files, naming
/// its new place; `None` when the table has none.
fn moved_controller_key(text: &str) -> Option<TrackingError> {
    let table: toml::Table = toml::from_str(text).ok()?;
    let controller = table.get("controller")?.as_table()?;
    MOVED_CONTROLLER_KEYS.iter().find_map(|(old, new)| {
        let value = controller.get(*old)?;
        // `compensation` is also the new table's name; only the old mode string is moved.
        if *old == "compensation" && value.is_table() {
            return None;
        }
        Some(TrackingError::Scenario {
            reason: format!("controller.{old} has moved: write it as {new}"),
        })
    })
}

/// Observer parameters, named as in the paper.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObserverSpec {
    /// What the network sees.
    pub features: FeatureMap,
    /// Centre coordinates along every input dimension (the paper: `[-0.5, 0, 0.5]`).
    pub centres: Vec<f64>,
    /// Shared Gaussian width (the paper: 0.2).
    pub width: f64,
    /// Whether a constant neuron is appended.
    pub bias: bool,
    /// Weight bound M_w of Assumption 2.
    pub weight_bound: f64,
    /// Weight update law; unset, that of the residual's source
    /// ([`ObserverSpec::update_law`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub update: Option<UpdateLaw>,
    /// Dead-zone and significance test, in measured noise spreads (`[observer.noise_band]`);
    /// a key left out takes the default of the residual's source
    /// ([`ObserverSpec::noise_band`]).
    pub noise_band: NoiseBandSpec,
    /// What the residual of eq. (23) is formed from (`residual = "lift"`, `"estimate"` or
    /// `"auto"`).
    pub residual: ResidualSource,
}

/// What the RBF observer's residual of eq. (23) is formed from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ResidualSource {
    /// The lift of the measured window and the next measured pose, as the paper writes it.
    /// Its defaults are [`UpdateLaw::default`] and [`NoiseBand::default`].
    Lift,
    /// A plain Kalman filter's estimates on the controller's model, the filter's prior moved
    /// by the observer's own estimate
    /// ([`crate::estimated_residual::EstimatedResidualObserver`], its filter per
    /// `[controller.estimator]` without the disturbance state). Its defaults are
    /// [`crate::estimated_residual::ESTIMATE_UPDATE`] and
    /// [`crate::estimated_residual::ESTIMATE_NOISE_BAND`]; the noise band is always
    /// measured on the residual itself ([`NoiseSource::Residual`]).
    Estimate,
    /// Both observers run, each with its source's defaults; the estimate applied is the
    /// lift's while the measured poses' noise is no larger than the model's own error, the
    /// filter's above it ([`crate::auto_residual::AutoResidualObserver`]).
    #[default]
    Auto,
}

/// `[observer.noise_band]`: each key of [`NoiseBand`], left out to take the default of the
/// residual's source.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseBandSpec {
    /// [`NoiseBand::dead_zone`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dead_zone: Option<f64>,
    /// [`NoiseBand::significance`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub significance: Option<f64>,
    /// [`NoiseBand::model_error`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model_error: Option<f64>,
    /// [`NoiseBand::window`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub window: Option<usize>,
    /// [`NoiseBand::source`] (with `residual = "estimate"` or `"auto"` only `"residual"` is
    /// accepted).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub source: Option<NoiseSource>,
}

impl NoiseBandSpec {
    /// The band with every key given here, the rest from `base`.
    pub fn resolve(&self, base: NoiseBand) -> NoiseBand {
        NoiseBand {
            dead_zone: self.dead_zone.unwrap_or(base.dead_zone),
            significance: self.significance.unwrap_or(base.significance),
            model_error: self.model_error.unwrap_or(base.model_error),
            window: self.window.unwrap_or(base.window),
            source: self.source.unwrap_or(base.source),
        }
    }
}

impl Default for ObserverSpec {
    fn default() -> Self {
        let config = RbfObserverConfig::default();
        Self {
            features: config.feature_map,
            centres: vec![-0.5, 0.0, 0.5],
            width: 0.2,
            bias: config.bias,
            weight_bound: config.weight_bound,
            update: None,
            noise_band: NoiseBandSpec::default(),
            residual: ResidualSource::default(),
        }
    }
}

impl ObserverSpec {
    /// The weight update law: the one given, else the default of the residual's source (with
    /// `residual = "auto"`, the lift's; see [`ObserverSpec::update_law_for`]).
    pub fn update_law(&self) -> UpdateLaw {
        self.update_law_for(self.residual)
    }

    /// The weight update law of the observer learning from `source`: the one given, else
    /// that source's default (`Auto` reads as `Lift`).
    pub fn update_law_for(&self, source: ResidualSource) -> UpdateLaw {
        self.update.unwrap_or(match source {
            ResidualSource::Lift | ResidualSource::Auto => UpdateLaw::default(),
            ResidualSource::Estimate => crate::estimated_residual::ESTIMATE_UPDATE,
        })
    }

    /// The noise band: the keys given, the rest from the default of the residual's source
    /// (with `residual = "auto"`, the lift's; see [`ObserverSpec::noise_band_for`]).
    pub fn noise_band(&self) -> NoiseBand {
        self.noise_band_for(self.residual)
    }

    /// The noise band of the observer learning from `source`: the keys given, the rest from
    /// that source's default (`Auto` reads as `Lift`).
    pub fn noise_band_for(&self, source: ResidualSource) -> NoiseBand {
        self.noise_band.resolve(match source {
            ResidualSource::Lift | ResidualSource::Auto => NoiseBand::default(),
            ResidualSource::Estimate => crate::estimated_residual::ESTIMATE_NOISE_BAND,
        })
    }

    /// The observer configuration (with `residual = "auto"`, the lift's observer's).
    pub fn observer_config(&self) -> RbfObserverConfig {
        self.observer_config_for(self.residual)
    }

    /// The configuration of the observer learning from `source` (`Auto` reads as `Lift`).
    pub fn observer_config_for(&self, source: ResidualSource) -> RbfObserverConfig {
        RbfObserverConfig {
            feature_map: self.features.clone(),
            centres: RbfCentres::UniformGrid(self.centres.clone()),
            widths: RbfWidths::Shared(self.width),
            bias: self.bias,
            update: self.update_law_for(source),
            weight_bound: self.weight_bound,
            noise_band: self.noise_band_for(source),
            ..RbfObserverConfig::default()
        }
    }

    /// Checks what the observer's own validation cannot: the estimate's residual is measured
    /// on itself.
    ///
    /// # Errors
    /// [`TrackingError::Scenario`] for `residual = "estimate"` or `"auto"` with
    /// `noise_band.source = "measurement"`.
    pub fn validate(&self) -> Result<(), TrackingError> {
        if self.residual != ResidualSource::Lift
            && self.noise_band.source == Some(NoiseSource::Measurement)
        {
            let residual = match self.residual {
                ResidualSource::Auto => "auto",
                _ => "estimate",
            };
            return Err(TrackingError::Scenario {
                reason: format!(
                    "observer.noise_band.source = \"measurement\" describes the raw residual; \
                     with observer.residual = \"{residual}\" the band of the filter's residual \
                     is measured on that residual (\"residual\")"
                ),
            });
        }
        self.observer_config_for(ResidualSource::Lift).validate()?;
        if self.residual != ResidualSource::Lift {
            self.observer_config_for(ResidualSource::Estimate)
                .validate()?;
        }
        Ok(())
    }
}

/// Most control steps one run takes, 1,000,000 (28 hours at 0.1 s): the log is allocated for
/// the whole run up front, so a duration or step that gives more is refused when the scenario
/// is read rather than failing an allocation.
pub const MAX_RUN_STEPS: usize = 1_000_000;

impl Scenario {
    /// Parses a scenario from TOML text.
    ///
    /// # Errors
    /// [`TrackingError::Scenario`] naming the problem (unknown keys included).
    pub fn from_toml(text: &str) -> Result<Self, TrackingError> {
        let scenario = parse(text)?;
        scenario.validate()?;
        Ok(scenario)
    }

    /// Reads and parses a scenario file.
    ///
    /// # Errors
    /// [`TrackingError::Io`] when the file cannot be read; as [`Scenario::from_toml`].
    pub fn from_file(path: &Path) -> Result<Self, TrackingError> {
        let text = std::fs::read_to_string(path).map_err(|source| TrackingError::Io {
            path: path.to_owned(),
            source,
        })?;
        // Every error names the file: the facade's own with the path in its reason, a
        // checking crate's wrapped with it.
        let name_file = |error| match error {
            TrackingError::Scenario { reason } => TrackingError::Scenario {
                reason: format!("{}: {reason}", path.display()),
            },
            other => TrackingError::InScenarioFile {
                path: path.to_owned(),
                source: Box::new(other),
            },
        };
        let mut scenario = parse(&text).map_err(name_file)?;
        if let Some(file) = &scenario.reference_file {
            let folder = path.parent().unwrap_or_else(|| Path::new("."));
            let points = read_path_points(&folder.join(file)).map_err(name_file)?;
            match &mut scenario.reference {
                ReferenceConfig::Path { points: target, .. } => *target = points,
                _ => {
                    return Err(name_file(TrackingError::Scenario {
                        reason: "reference_file needs a reference of kind = \"path\"".to_owned(),
                    }));
                }
            }
        }
        scenario.validate().map_err(name_file)?;
        Ok(scenario)
    }

    /// The scenario as TOML text.
    ///
    /// # Errors
    /// [`TrackingError::Scenario`] if serialisation fails.
    pub fn to_toml(&self) -> Result<String, TrackingError> {
        toml::to_string_pretty(self).map_err(|error| TrackingError::Scenario {
            reason: error.to_string(),
        })
    }

    /// Checks the run settings, the plant and the reference.
    ///
    /// # Errors
    /// [`TrackingError::Scenario`] or the wrapped error of the crate that rejected a part.
    pub fn validate(&self) -> Result<(), TrackingError> {
        let run = &self.run;
        if !(run.duration.is_finite() && run.duration > 0.0) {
            return Err(TrackingError::Scenario {
                reason: format!("run.duration must be positive, got {}", run.duration),
            });
        }
        if !(run.control_dt.is_finite() && run.control_dt > 0.0 && run.control_dt <= run.duration) {
            return Err(TrackingError::Scenario {
                reason: format!(
                    "run.control_dt must lie in (0, duration], got {}",
                    run.control_dt
                ),
            });
        }
        let steps = run.duration / run.control_dt;
        if steps > MAX_RUN_STEPS as f64 {
            return Err(TrackingError::Scenario {
                reason: format!(
                    "run.duration / run.control_dt gives {steps:.3e} steps; a run takes at most {MAX_RUN_STEPS}"
                ),
            });
        }
        if run.initial_pose.iter().any(|v| !v.is_finite()) {
            return Err(TrackingError::Scenario {
                reason: "run.initial_pose must be finite".to_owned(),
            });
        }
        if let Some(speed) = run.initial_speed {
            if !(speed.is_finite() && speed >= 0.0) {
                return Err(TrackingError::Scenario {
                    reason: format!("run.initial_speed must be non-negative, got {speed}"),
                });
            }
        }
        self.plant.validate()?;
        self.reference.build(self.plant.preset.wheelbase())?;
        let controller = &self.controller;
        let mpc = controller.mpc_config(self.plant.preset.input_bounds(), Command::default());
        mpc.validate(3, 2)
            .map_err(|error| in_file_keys(error.into()))?;
        controller
            .trigger
            .validate()
            .map_err(|error| in_file_keys(error.into()))?;
        // The policy's own error would speak of its fields (`floor`, `initial`); the file's
        // names are N_min and N0.
        if controller.trigger.floor > mpc.max_horizon {
            return Err(TrackingError::Scenario {
                reason: format!(
                    "controller.trigger.N_min = {} (the event-triggered controllers' horizon \
                     floor) exceeds controller.mpc.N0 = {}: set N_min to at most N0",
                    controller.trigger.floor, mpc.max_horizon
                ),
            });
        }
        controller
            .trigger
            .horizon_policy(mpc.max_horizon, controller.terminal_region()?)
            .validate()
            .map_err(|error| in_file_keys(error.into()))?;
        controller.compensation.validate()?;
        controller.estimator.validate()?;
        self.observer.validate()?;
        Ok(())
    }

    /// Number of control steps: `duration / control_dt + 1` (301 for 30 s at 0.1 s).
    pub fn steps(&self) -> usize {
        (self.run.duration / self.run.control_dt).round() as usize + 1
    }

    /// The initial pose.
    pub fn initial_pose(&self) -> Pose {
        let [x, y, yaw] = self.run.initial_pose;
        Pose::new(x, y, yaw)
    }

    /// The initial speed (the reference speed when not given).
    pub fn initial_speed(&self) -> f64 {
        self.run
            .initial_speed
            .unwrap_or_else(|| reference_speed(&self.reference))
    }

    /// The same scenario with its disturbance removed.
    pub fn without_disturbance(&self) -> Self {
        let mut nominal = self.clone();
        nominal.plant.disturbance.terms.clear();
        nominal
    }
}

/// Parses scenario text; a key of the earlier flat `[controller]` table is an error naming
/// its new place.
fn parse(text: &str) -> Result<Scenario, TrackingError> {
    toml::from_str(text)
        .map_err(|error| moved_controller_key(text).unwrap_or_else(|| toml_error(text, &error)))
}

/// A TOML error as one line: `line N: message`.
fn toml_error(text: &str, error: &toml::de::Error) -> TrackingError {
    let line = error
        .span()
        .map(|span| text[..span.start.min(text.len())].matches('\n').count() + 1);
    let message = error.message().trim().replace('\n', " ");
    TrackingError::Scenario {
        reason: match line {
            Some(line) => format!("line {line}: {message}"),
            None => message,
        },
    }
}

/// Reads path points from a CSV file with the header `x,y` (further columns are ignored).
///
/// # Errors
/// [`TrackingError::Io`] when the file cannot be read; [`TrackingError::Scenario`] naming the
/// line for a missing column, a malformed or non-finite number, or fewer than two points.
pub fn read_path_points(path: &Path) -> Result<Vec<[f64; 2]>, TrackingError> {
    let text = std::fs::read_to_string(path).map_err(|source| TrackingError::Io {
        path: path.to_owned(),
        source,
    })?;
    let invalid = |reason: String| TrackingError::Scenario {
        reason: format!("{}: {reason}", path.display()),
    };
    let mut reader = csv::Reader::from_reader(text.as_bytes());
    let headers = reader
        .headers()
        .map_err(|e| invalid(e.to_string()))?
        .clone();
    let column = |name: &str| {
        headers
            .iter()
            .position(|h| h.trim() == name)
            .ok_or_else(|| invalid(format!("missing column {name:?}")))
    };
    let (x_column, y_column) = (column("x")?, column("y")?);
    let mut points = Vec::new();
    for (index, record) in reader.records().enumerate() {
        let line = index + 2;
        let record = record.map_err(|e| invalid(format!("line {line}: {e}")))?;
        let value = |column: usize, name: &str| -> Result<f64, TrackingError> {
            let field = record.get(column).unwrap_or("").trim();
            match field.parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                _ => Err(invalid(format!(
                    "line {line}: {name} = {field:?} is not a finite number"
                ))),
            }
        };
        let point = [value(x_column, "x")?, value(y_column, "y")?];
        // Named here by its line: the spline refuses it too, but by its index from 0.
        if points.last() == Some(&point) {
            return Err(invalid(format!(
                "line {line}: the point ({}, {}) repeats the line before's: consecutive points \
                 must differ",
                point[0], point[1]
            )));
        }
        points.push(point);
    }
    if points.len() < 2 {
        return Err(invalid(format!(
            "{} points; a path needs at least two",
            points.len()
        )));
    }
    Ok(points)
}

/// The speed of a reference configuration.
pub fn reference_speed(reference: &ReferenceConfig) -> f64 {
    match reference {
        ReferenceConfig::Line { speed, .. }
        | ReferenceConfig::DoubleShift { speed, .. }
        | ReferenceConfig::Circle { speed, .. }
        | ReferenceConfig::Path { speed, .. } => *speed,
    }
}

/// What `scenario` asks of `model` beyond the data it was fitted on: a reference speed, or a
/// reference steering (the path's feedforward, sampled at the control step over the run),
/// outside the training commands' range, where the model's predictions extrapolate (a model
/// of another robot, of the same one at other speeds, or a path tighter than its data's
/// turns). Empty when inside, and for a model file that does not record its training
/// commands.
pub fn model_warnings(scenario: &Scenario, model: &koopman_edmd::KoopmanModel) -> Vec<String> {
    let ranges = &model.training().command_ranges;
    if tracking_core::Model::input_dim(model) != 2 || ranges.len() != 2 {
        return Vec::new();
    }
    let Ok(reference) = scenario.reference.build(scenario.plant.preset.wheelbase()) else {
        return Vec::new();
    };
    // The reference's commands over the run: the speed and the steering its path needs.
    let (mut speed, mut steering) = (
        [f64::INFINITY, f64::NEG_INFINITY],
        [f64::INFINITY, f64::NEG_INFINITY],
    );
    for k in 0..=scenario.steps() {
        let command = reference.sample(k as f64 * scenario.run.control_dt).command;
        speed = [speed[0].min(command.v), speed[1].max(command.v)];
        steering = [
            steering[0].min(command.delta),
            steering[1].max(command.delta),
        ];
    }
    // Outside by more than a hundredth of the range's width: a reference at the edge of the
    // data (4 m/s on data of 4.0005 to 6 m/s) is not an extrapolation worth a warning.
    let outside = |[from, to]: [f64; 2], [low, high]: [f64; 2]| {
        let margin = 0.01 * (high - low);
        from < low - margin || to > high + margin
    };
    let mut warnings = Vec::new();
    let [low, high] = ranges[0];
    if outside(speed, ranges[0]) {
        let said = if speed[0] == speed[1] {
            format!("{} m/s", speed[0])
        } else {
            format!("{:.4} to {:.4} m/s", speed[0], speed[1])
        };
        warnings.push(format!(
            "the reference speed {said} lies outside the speeds the model was fitted on \
             ({low:.4} to {high:.4} m/s): its predictions there extrapolate; fit it on data \
             that covers this speed"
        ));
    }
    let [low, high] = ranges[1];
    if outside(steering, ranges[1]) {
        warnings.push(format!(
            "the path needs steering of {:.4} to {:.4} rad, outside the steering the model was \
             fitted on ({low:.4} to {high:.4} rad): its predictions there extrapolate; fit it \
             on data with turns this tight",
            steering[0], steering[1]
        ));
    }
    warnings
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_file(name: &str, text: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("tracking-scenario-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join(name);
        std::fs::write(&path, text).expect("temp file");
        path
    }

    #[test]
    fn path_points_are_read_and_bad_lines_named() {
        let good = temp_file("good.csv", "x,y,extra\n0,0,a\n1.5,2,b\n3,-1,c\n");
        assert_eq!(
            read_path_points(&good).expect("valid file"),
            vec![[0.0, 0.0], [1.5, 2.0], [3.0, -1.0]]
        );
        let bad = temp_file("bad.csv", "x,y\n0,0\n1,NaN\n");
        match read_path_points(&bad) {
            Err(TrackingError::Scenario { reason }) => {
                assert!(reason.contains("line 3"), "{reason}")
            }
            other => panic!("expected a scenario error, got {other:?}"),
        }
        let missing_column = temp_file("nocol.csv", "x,z\n0,0\n1,1\n");
        assert!(matches!(
            read_path_points(&missing_column),
            Err(TrackingError::Scenario { .. })
        ));
        let repeated = temp_file("repeated.csv", "x,y\n0,0\n1,1\n1,1\n2,0\n");
        match read_path_points(&repeated) {
            Err(TrackingError::Scenario { reason }) => {
                assert!(
                    reason.contains("line 4") && reason.contains("repeats"),
                    "{reason}"
                )
            }
            other => panic!("expected a scenario error, got {other:?}"),
        }
        let one_point = temp_file("one.csv", "x,y\n0,0\n");
        assert!(matches!(
            read_path_points(&one_point),
            Err(TrackingError::Scenario { .. })
        ));
        // The test's own files go with it.
        let dir = one_point.parent().expect("the files' folder");
        std::fs::remove_dir_all(dir).expect("remove the test's files");
    }

    #[test]
    fn between_solves_is_read_and_an_unknown_value_refused_naming_the_key() {
        let folder = std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../fixtures/scenarios"
        ));
        let text = std::fs::read_to_string(folder.join("line.toml")).expect("shipped scenario");
        assert_eq!(
            Scenario::from_toml(&text)
                .expect("valid")
                .controller
                .mpc
                .between_solves,
            mpc_qp::BetweenSolvesMode::default()
        );
        let with = |value: &str| {
            let table = format!("[controller.mpc]\nbetween_solves = \"{value}\"\n");
            let edited = if text.contains("[controller.mpc]\n") {
                text.replacen("[controller.mpc]\n", &table, 1)
            } else {
                format!("{text}\n{table}")
            };
            Scenario::from_toml(&edited)
        };
        assert_eq!(
            with("open_loop")
                .expect("valid")
                .controller
                .mpc
                .between_solves,
            mpc_qp::BetweenSolvesMode::OpenLoop
        );
        assert_eq!(
            with("feedback_always")
                .expect("valid")
                .controller
                .mpc
                .between_solves,
            mpc_qp::BetweenSolvesMode::FeedbackAlways
        );
        match with("closed") {
            Err(TrackingError::Scenario { reason }) => {
                assert!(reason.contains("between_solves"), "{reason}");
                assert!(reason.contains("closed"), "{reason}");
            }
            other => panic!("expected a scenario error, got {other:?}"),
        }
    }

    #[test]
    fn disturbance_response_is_read_and_an_unknown_value_refused_naming_the_key() {
        let read = |value: &str| {
            Scenario::from_toml(&format!(
                "name = \"s\"\n[reference]\nkind = \"line\"\nstart = [0.0, 0.0]\nheading = 0.0\nspeed = 5.0\n[controller.mpc]\ndisturbance_response = \"{value}\"\n"
            ))
        };
        assert_eq!(
            read("lifted")
                .expect("valid")
                .controller
                .mpc
                .disturbance_response,
            mpc_qp::DisturbanceResponse::Lifted
        );
        match read("curved") {
            Err(TrackingError::Scenario { reason }) => {
                assert!(reason.contains("disturbance_response"), "{reason}");
                assert!(reason.contains("curved"), "{reason}");
            }
            other => panic!("expected a scenario error, got {other:?}"),
        }
    }

    #[test]
    fn a_horizon_floor_above_n0_is_refused_in_the_file_s_names() {
        let read = |n0: usize| {
            Scenario::from_toml(&format!(
                "name = \"s\"\n[reference]\nkind = \"line\"\nstart = [0.0, 0.0]\nheading = 0.0\nspeed = 5.0\n[controller.mpc]\nN0 = {n0}\n"
            ))
        };
        // The default floor is 15.
        assert!(read(15).is_ok());
        let error = read(10).unwrap_err().to_string();
        assert!(
            error.contains("N_min = 15") && error.contains("N0 = 10"),
            "{error}"
        );
    }

    #[test]
    fn reference_file_fills_a_path_reference() {
        let folder = std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../fixtures/scenarios"
        ));
        let scenario = Scenario::from_file(&folder.join("s_curve.toml")).expect("shipped scenario");
        match &scenario.reference {
            ReferenceConfig::Path { points, .. } => {
                assert_eq!(points.len(), 41);
                assert!((points[3][1] - 2.0 * (15.0f64 / 15.0).sin()).abs() < 1e-6);
            }
            other => panic!("expected a path reference, got {other:?}"),
        }
    }
}
