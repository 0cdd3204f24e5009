//! The registry of controllers ([`CONTROLLERS`]: `mpc`, `apet-mpc`, `rbf-mpc`,
//! `rbf-apet-mpc`, `kf-mpc`, `kf-apet-mpc`) and observers ([`OBSERVERS`]: `rbf`), built from a scenario and a lifted
//! model, and one-call scenario runs.

use crate::auto_residual::AutoResidualObserver;
use crate::error::TrackingError;
use crate::estimated_residual::EstimatedResidualObserver;
use crate::kalman::KalmanEstimator;
use crate::runner::{LoopConfig, RunLog, run_closed_loop};
use crate::scenario::{ControllerConfig, ResidualSource, Scenario, reference_speed};
use event_trigger::{ApetMpc, PredictionNoise, apet_mpc_with_noise};
use mpc_qp::{LiftedMpc, PeriodicMpc, SolveRecorder, periodic_mpc};
use rbf_observer::{DisturbanceCompensator, RbfDisturbanceObserver};
use std::sync::Arc;
use tracking_core::{
    Command, Compensator, Controller, LiftedModel, Observer, Planner, StateEstimator,
};
use vehicle_sim::VehiclePlant;

/// What a controller's build function gets: the scenario, the controller parameters and the
/// lifted model.
pub struct ControllerParts<'a> {
    /// The scenario (plant preset, reference, observer parameters).
    pub scenario: &'a Scenario,
    /// The controller parameters (normally `scenario.controller`).
    pub config: &'a ControllerConfig,
    /// The lifted model the controller predicts with.
    pub model: Arc<dyn LiftedModel>,
    /// Makes the recorder set on the MPC planner ([`LiftedMpc::set_recorder`]); `None` but
    /// for the fixture generator's capture ([`run_scenario_recording`]).
    pub recorder: Option<&'a MakeRecorder>,
}

/// Makes a [`SolveRecorder`] for a planner being built.
pub type MakeRecorder = dyn Fn() -> Box<dyn SolveRecorder>;

impl ControllerParts<'_> {
    /// The MPC planner on the model, with the scenario's bounds and reference speed.
    ///
    /// # Errors
    /// [`TrackingError::Mpc`] when `mpc-qp` rejects the configuration.
    pub fn planner(&self) -> Result<LiftedMpc, TrackingError> {
        let nominal = Command::new(reference_speed(&self.scenario.reference), 0.0);
        let config = self
            .config
            .mpc_config(self.scenario.plant.preset.input_bounds(), nominal);
        let mut planner = LiftedMpc::new(Arc::clone(&self.model), config)?;
        if let Some(make_recorder) = self.recorder {
            planner.set_recorder(make_recorder());
        }
        Ok(planner)
    }

    /// The noise-only covariance of a stored prediction's error that the noise-aware trigger
    /// normalises its deviation with: the model's sensitivity to measurement noise at the
    /// reference speed, for plans up to `N0` steps. The model-error part (the held-out
    /// residual covariance `Q` propagated) is left out on purpose: model error is a deviation
    /// a re-solve corrects, not noise (with it the circle's IAE went from 1.66 to 2.94 x
    /// periodic MPC's, 0 % of the intervals at the minimum gap; see
    /// docs/notes/event-trigger-tuning.md, "The model's residual covariance `Sigma_i` in `S_i`").
    ///
    /// # Errors
    /// [`TrackingError::Trigger`] when the model fails to predict.
    pub fn prediction_noise(&self) -> Result<PredictionNoise, TrackingError> {
        let nominal = Command::new(reference_speed(&self.scenario.reference), 0.0);
        Ok(PredictionNoise::from_model(
            &*self.model,
            None,
            nominal,
            self.config.mpc.max_horizon,
        )?)
    }

    /// The compensation of the RBF observer's estimate, per the controller parameters.
    ///
    /// # Errors
    /// [`TrackingError::Observer`] when `rbf-observer` rejects the configuration.
    pub fn compensator(&self) -> Result<Box<dyn Compensator>, TrackingError> {
        Ok(Box::new(DisturbanceCompensator::new(
            Arc::clone(&self.model),
            self.config.compensation,
        )?))
    }
}

/// A controller of the registry: its name, what it is, the observer it runs with, and how it
/// is built.
pub struct ControllerEntry {
    /// Name on the command line and in reports.
    pub name: &'static str,
    /// One line for people.
    pub description: &'static str,
    /// Name of the observer (an [`ObserverEntry`]) whose estimate it compensates, if any.
    pub observer: Option<&'static str>,
    /// Whether it compensates a disturbance estimate: its observer's, or that of its own state
    /// estimator (the `kf-*` controllers).
    pub compensates: bool,
    /// Whether it is event-triggered.
    pub event_triggered: bool,
    /// Whether the reproduction also runs it with the paper's literal trigger settings
    /// ([`ControllerConfig::paper_literal`]).
    pub paper_literal_run: bool,
    /// Builds the controller.
    pub build: fn(&ControllerParts<'_>) -> Result<Box<dyn Controller>, TrackingError>,
}

impl ControllerParts<'_> {
    /// The offset-free Kalman filter on the model, per `[controller.estimator]`, for an event
    /// trigger: it tracks the covariance of its estimate's deviation from the plan in force
    /// when `trigger_covariance` asks for it.
    ///
    /// # Errors
    /// As [`KalmanEstimator::new`].
    pub fn estimator(&self) -> Result<Box<dyn StateEstimator>, TrackingError> {
        Ok(Box::new(self.kalman_estimator()?))
    }

    /// [`ControllerParts::estimator`] for periodic MPC, which has no use for the deviation
    /// covariance (it costs six `n x n` products per step): never tracked.
    ///
    /// # Errors
    /// As [`KalmanEstimator::new`].
    pub fn periodic_estimator(&self) -> Result<Box<dyn StateEstimator>, TrackingError> {
        Ok(Box::new(
            self.kalman_estimator()?.without_deviation_covariance(),
        ))
    }

    fn kalman_estimator(&self) -> Result<KalmanEstimator, TrackingError> {
        KalmanEstimator::new(
            Arc::clone(&self.model),
            &self.config.estimator,
            self.config.mpc.max_horizon,
        )
    }
}

/// An observer of the registry: its name and how it is built.
pub struct ObserverEntry {
    /// Name, as [`ControllerEntry::observer`] refers to it.
    pub name: &'static str,
    /// One line for people.
    pub description: &'static str,
    /// Builds the observer for a scenario on the controller's lifted model.
    pub build: BuildObserver,
}

/// How an [`ObserverEntry`] builds its observer for a scenario on the controller's model.
pub type BuildObserver =
    fn(&Scenario, Arc<dyn LiftedModel>) -> Result<Box<dyn Observer>, TrackingError>;

/// Periodic MPC on the scenario's planner: the base of `mpc`, `rbf-mpc` and `kf-mpc`.
fn periodic(parts: &ControllerParts<'_>) -> Result<PeriodicMpc<LiftedMpc>, TrackingError> {
    let history = parts.model.history();
    Ok(periodic_mpc(
        parts.planner()?,
        parts.config.mpc.max_horizon,
        history,
    )?)
}

/// APET-MPC on the scenario's planner with the model's prediction noise: the base of
/// `apet-mpc`, `rbf-apet-mpc` and `kf-apet-mpc`.
fn event_triggered(
    parts: &ControllerParts<'_>,
) -> Result<ApetMpc<Box<dyn Planner>>, TrackingError> {
    let history = parts.model.history();
    let planner: Box<dyn Planner> = Box::new(parts.planner()?);
    Ok(apet_mpc_with_noise(
        planner,
        parts.config.trigger,
        parts.config.terminal_region()?,
        history,
        parts.prediction_noise()?,
    )?)
}

fn build_mpc(parts: &ControllerParts<'_>) -> Result<Box<dyn Controller>, TrackingError> {
    Ok(Box::new(periodic(parts)?))
}

fn build_apet_mpc(parts: &ControllerParts<'_>) -> Result<Box<dyn Controller>, TrackingError> {
    Ok(Box::new(event_triggered(parts)?))
}

fn build_rbf_mpc(parts: &ControllerParts<'_>) -> Result<Box<dyn Controller>, TrackingError> {
    let controller = periodic(parts)?;
    Ok(Box::new(
        controller.with_compensator(parts.compensator()?, "rbf-"),
    ))
}

fn build_rbf_apet_mpc(parts: &ControllerParts<'_>) -> Result<Box<dyn Controller>, TrackingError> {
    let controller = event_triggered(parts)?;
    Ok(Box::new(
        controller.with_compensator(parts.compensator()?, "rbf-"),
    ))
}

fn build_kf_mpc(parts: &ControllerParts<'_>) -> Result<Box<dyn Controller>, TrackingError> {
    let controller = periodic(parts)?;
    Ok(Box::new(
        controller.with_estimator(parts.periodic_estimator()?, "kf-"),
    ))
}

fn build_kf_apet_mpc(parts: &ControllerParts<'_>) -> Result<Box<dyn Controller>, TrackingError> {
    let controller = event_triggered(parts)?;
    Ok(Box::new(
        controller.with_estimator(parts.estimator()?, "kf-"),
    ))
}

fn build_rbf_observer(
    scenario: &Scenario,
    model: Arc<dyn LiftedModel>,
) -> Result<Box<dyn Observer>, TrackingError> {
    let spec = &scenario.observer;
    let config = spec.observer_config();
    Ok(match spec.residual {
        ResidualSource::Lift => Box::new(RbfDisturbanceObserver::new(config, model)?),
        ResidualSource::Estimate => Box::new(EstimatedResidualObserver::new(
            config,
            &scenario.controller.estimator,
            scenario.controller.mpc.max_horizon,
            model,
        )?),
        ResidualSource::Auto => Box::new(AutoResidualObserver::new(
            spec.observer_config_for(ResidualSource::Lift),
            spec.observer_config_for(ResidualSource::Estimate),
            &scenario.controller.estimator,
            scenario.controller.mpc.max_horizon,
            model,
        )?),
    })
}

/// Every controller, in the order reports list them. Adding a controller is one entry here
/// (see `docs/architecture.md`).
pub static CONTROLLERS: [ControllerEntry; 6] = [
    ControllerEntry {
        name: "mpc",
        description: "periodic MPC: a solve at every step with the horizon N0",
        observer: None,
        compensates: false,
        event_triggered: false,
        paper_literal_run: false,
        build: build_mpc,
    },
    ControllerEntry {
        name: "apet-mpc",
        description: "event-triggered MPC with adaptive horizon (Algorithm 1)",
        observer: None,
        compensates: false,
        event_triggered: true,
        paper_literal_run: true,
        build: build_apet_mpc,
    },
    ControllerEntry {
        name: "rbf-mpc",
        description: "periodic MPC compensating the RBF observer's estimate",
        observer: Some("rbf"),
        compensates: true,
        event_triggered: false,
        paper_literal_run: false,
        build: build_rbf_mpc,
    },
    ControllerEntry {
        name: "rbf-apet-mpc",
        description: "APET-MPC compensating the RBF observer's estimate (the paper's proposal)",
        observer: Some("rbf"),
        compensates: true,
        event_triggered: true,
        paper_literal_run: true,
        build: build_rbf_apet_mpc,
    },
    ControllerEntry {
        name: "kf-mpc",
        description: "periodic MPC planning from the offset-free Kalman filter's estimate",
        observer: None,
        compensates: true,
        event_triggered: false,
        paper_literal_run: false,
        build: build_kf_mpc,
    },
    ControllerEntry {
        name: "kf-apet-mpc",
        description: "APET-MPC planning from the offset-free Kalman filter's estimate",
        observer: None,
        compensates: true,
        event_triggered: true,
        paper_literal_run: false,
        build: build_kf_apet_mpc,
    },
];

/// Every disturbance observer. Adding one is one entry here (see `docs/architecture.md`).
pub static OBSERVERS: [ObserverEntry; 1] = [ObserverEntry {
    name: "rbf",
    description: "RBF network on the one-step residual of the lifted model (eqs. 23-28)",
    build: build_rbf_observer,
}];

/// A controller of [`CONTROLLERS`], by position.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ControllerKind(usize);

impl ControllerKind {
    /// Every controller, in the order of [`CONTROLLERS`].
    pub fn all() -> impl Iterator<Item = ControllerKind> {
        (0..CONTROLLERS.len()).map(ControllerKind)
    }

    /// The controller by name.
    ///
    /// # Errors
    /// [`TrackingError::UnknownController`] for a name not in [`CONTROLLERS`].
    pub fn by_name(name: &str) -> Result<Self, TrackingError> {
        CONTROLLERS
            .iter()
            .position(|entry| entry.name == name)
            .map(ControllerKind)
            .ok_or_else(|| TrackingError::UnknownController {
                name: name.to_owned(),
            })
    }

    /// The registry entry.
    pub fn entry(self) -> &'static ControllerEntry {
        &CONTROLLERS[self.0]
    }

    /// The controller's name.
    pub fn name(self) -> &'static str {
        self.entry().name
    }

    /// Whether the controller runs a disturbance observer.
    pub fn uses_observer(self) -> bool {
        self.entry().observer.is_some()
    }

    /// Whether the controller compensates a disturbance estimate (an observer's or its own
    /// estimator's).
    pub fn compensates(self) -> bool {
        self.entry().compensates
    }

    /// Whether the controller is event-triggered.
    pub fn is_event_triggered(self) -> bool {
        self.entry().event_triggered
    }
}

/// A controller ready to run, with its observer when it has one.
pub struct ControlSetup {
    /// The controller.
    pub controller: Box<dyn Controller>,
    /// The observer whose estimate the controller compensates.
    pub observer: Option<Box<dyn Observer>>,
}

/// Builds controller `kind` for `scenario` on `model`, with the controller parameters `config`
/// (normally `scenario.controller`; the reproduction also runs the paper's literal settings),
/// and its observer from [`OBSERVERS`].
///
/// # Errors
/// The wrapped error of the crate that rejected a configuration;
/// [`TrackingError::UnknownController`] when the entry names an observer not registered.
pub fn build_controller(
    kind: ControllerKind,
    scenario: &Scenario,
    config: &ControllerConfig,
    model: Arc<dyn LiftedModel>,
) -> Result<ControlSetup, TrackingError> {
    build_controller_recording(kind, scenario, config, model, None)
}

/// [`build_controller`] with the recorder `recorder` makes set on its MPC planner.
///
/// # Errors
/// As [`build_controller`].
pub fn build_controller_recording(
    kind: ControllerKind,
    scenario: &Scenario,
    config: &ControllerConfig,
    model: Arc<dyn LiftedModel>,
    recorder: Option<&MakeRecorder>,
) -> Result<ControlSetup, TrackingError> {
    let entry = kind.entry();
    let parts = ControllerParts {
        scenario,
        config,
        model: Arc::clone(&model),
        recorder,
    };
    let controller = (entry.build)(&parts)?;
    let observer = match entry.observer {
        None => None,
        Some(name) => {
            let observer = OBSERVERS
                .iter()
                .find(|observer| observer.name == name)
                .ok_or_else(|| TrackingError::UnknownController {
                    name: format!("{} (observer {name})", entry.name),
                })?;
            Some((observer.build)(scenario, model)?)
        }
    };
    Ok(ControlSetup {
        controller,
        observer,
    })
}

/// Whether `model` can drive the controllers on `scenario`: its sample time is the scenario's
/// `run.control_dt` and it maps `(v, delta)` to `(x, y, yaw)`.
///
/// # Errors
/// [`TrackingError::ModelMismatch`] naming what does not fit.
pub fn check_model_fits(scenario: &Scenario, model: &dyn LiftedModel) -> Result<(), TrackingError> {
    let dt = scenario.run.control_dt;
    let model_dt = model.sample_time();
    if (model_dt - dt).abs() > 1e-9 * dt {
        return Err(TrackingError::ModelMismatch {
            reason: format!(
                "model sample time {model_dt} s differs from the scenario's run.control_dt {dt} s"
            ),
        });
    }
    if model.output_dim() != 3 || model.input_dim() != 2 {
        return Err(TrackingError::ModelMismatch {
            reason: format!(
                "the controllers need a model from (v, delta) to (x, y, yaw); this one has {} inputs and {} outputs",
                model.input_dim(),
                model.output_dim()
            ),
        });
    }
    Ok(())
}

/// Runs controller `kind` with parameters `config` on `scenario` in closed loop.
///
/// # Errors
/// The wrapped error of the crate that rejected the plant, reference or controller.
pub fn run_scenario(
    scenario: &Scenario,
    kind: ControllerKind,
    config: &ControllerConfig,
    model: Arc<dyn LiftedModel>,
) -> Result<RunLog, TrackingError> {
    run_scenario_recording(scenario, kind, config, model, None)
}

/// [`run_scenario`] with a recorder made by `recorder` told of every solve of the controller's
/// MPC planner: how `cargo xtask fixtures` captures the QPs of a run.
///
/// # Errors
/// As [`run_scenario`].
pub fn run_scenario_recording(
    scenario: &Scenario,
    kind: ControllerKind,
    config: &ControllerConfig,
    model: Arc<dyn LiftedModel>,
    recorder: Option<&MakeRecorder>,
) -> Result<RunLog, TrackingError> {
    check_model_fits(scenario, model.as_ref())?;
    let preset = scenario.plant.preset;
    let reference = scenario.reference.build(preset.wheelbase())?;
    let mut plant = VehiclePlant::new(scenario.plant.clone())?;
    let mut setup = build_controller_recording(kind, scenario, config, model, recorder)?;
    let loop_config = LoopConfig {
        control_dt: scenario.run.control_dt,
        steps: scenario.steps(),
        initial_pose: scenario.initial_pose(),
        initial_speed: scenario.initial_speed(),
        preview: config.mpc.max_horizon + 2,
    };
    let mut log = run_closed_loop(
        &mut plant,
        setup.controller.as_mut(),
        setup
            .observer
            .as_mut()
            .map(|observer| &mut **observer as &mut dyn Observer),
        &|t| reference.sample(t),
        &loop_config,
    );
    log.controller = kind.name().to_owned();
    Ok(log)
}
