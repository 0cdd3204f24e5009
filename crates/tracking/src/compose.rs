//! Controllers by name (`mpc`, `apet-mpc`, `rbf-mpc`, `rbf-apet-mpc`) built from a scenario
//! and a lifted model, and one-call scenario runs.

use crate::error::TrackingError;
use crate::runner::{LoopConfig, ObserverHook, RunLog, run_closed_loop};
use crate::scenario::{ControllerSpec, Scenario, reference_speed};
use event_trigger::{ApetMpc, BoxedPlanner};
use mpc_qp::{LiftedMpc, PeriodicMpc};
use rbf_observer::{Compensated, RbfObserver, one_step_residual};
use std::sync::Arc;
use tracking_core::{Command, Controller, LiftedModel};
use vehicle_sim::VehiclePlant;

/// The controllers of the paper's comparison.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ControllerKind {
    /// Periodic MPC: solve every step.
    Mpc,
    /// Event-triggered MPC with adaptive horizon (Algorithm 1).
    ApetMpc,
    /// Periodic MPC with the RBF observer's estimate compensated.
    RbfMpc,
    /// APET-MPC with the RBF observer's estimate compensated (the paper's proposal).
    RbfApetMpc,
}

impl ControllerKind {
    /// Every controller, in the order reports list them.
    pub const ALL: [ControllerKind; 4] = [Self::Mpc, Self::ApetMpc, Self::RbfMpc, Self::RbfApetMpc];

    /// The controller by name.
    ///
    /// # Errors
    /// [`TrackingError::UnknownController`] for any other name.
    pub fn by_name(name: &str) -> Result<Self, TrackingError> {
        match name {
            "mpc" => Ok(Self::Mpc),
            "apet-mpc" => Ok(Self::ApetMpc),
            "rbf-mpc" => Ok(Self::RbfMpc),
            "rbf-apet-mpc" => Ok(Self::RbfApetMpc),
            _ => Err(TrackingError::UnknownController {
                name: name.to_owned(),
            }),
        }
    }

    /// The controller's name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Mpc => "mpc",
            Self::ApetMpc => "apet-mpc",
            Self::RbfMpc => "rbf-mpc",
            Self::RbfApetMpc => "rbf-apet-mpc",
        }
    }

    /// Whether the controller runs the disturbance observer.
    pub fn uses_observer(self) -> bool {
        matches!(self, Self::RbfMpc | Self::RbfApetMpc)
    }

    /// Whether the controller is event-triggered.
    pub fn is_event_triggered(self) -> bool {
        matches!(self, Self::ApetMpc | Self::RbfApetMpc)
    }
}

/// A controller ready to run, with its observer when it has one.
pub struct ControlSetup {
    /// The controller.
    pub controller: Box<dyn Controller>,
    /// The observer side, for `rbf-*` controllers.
    pub observer: Option<ObserverHook>,
}

/// Builds controller `kind` for `scenario` on `model`, with the controller parameters `spec`
/// (normally `scenario.controller`; the reproduction also runs the paper's literal settings).
///
/// # Errors
/// The wrapped error of the crate that rejected a configuration.
pub fn build_controller(
    kind: ControllerKind,
    scenario: &Scenario,
    spec: &ControllerSpec,
    model: Arc<dyn LiftedModel>,
) -> Result<ControlSetup, TrackingError> {
    let preset = scenario.plant.preset;
    let nominal = Command::new(reference_speed(&scenario.reference), 0.0);
    let mpc_config = spec.mpc_config(preset.input_bounds(), nominal);
    let bounds = mpc_config.bounds;
    let history = model.history();
    let planner = LiftedMpc::new(Arc::clone(&model), mpc_config)?;
    let inner: Box<dyn Controller> = if kind.is_event_triggered() {
        Box::new(ApetMpc::new(
            BoxedPlanner(Box::new(planner)),
            spec.apet_config()?,
            history,
        )?)
    } else {
        Box::new(PeriodicMpc::new(planner, spec.n0, history)?)
    };
    if !kind.uses_observer() {
        return Ok(ControlSetup {
            controller: inner,
            observer: None,
        });
    }
    let controller = Box::new(Compensated::new(
        BoxedController(inner),
        Arc::clone(&model),
        bounds,
        spec.compensation_config(),
    )?);
    let observer_config = scenario.observer.observer_config();
    let features = observer_config.feature_map.clone();
    let observer = RbfObserver::new(observer_config)?;
    let residual_model = Arc::clone(&model);
    Ok(ControlSetup {
        controller,
        observer: Some(ObserverHook {
            observer: Box::new(observer),
            features: Box::new(move |pose, reference, command| {
                features.features(pose, reference, command)
            }),
            residual: Box::new(move |window, command, measured| {
                one_step_residual(residual_model.as_ref(), window, command, measured)
                    .map_err(Into::into)
            }),
            history,
        }),
    })
}

/// A boxed controller as a sized `Controller`, so wrappers generic over `C: Controller` take
/// controllers chosen at run time.
pub struct BoxedController(pub Box<dyn Controller>);

impl Controller for BoxedController {
    fn name(&self) -> &str {
        self.0.name()
    }
    fn history(&self) -> usize {
        self.0.history()
    }
    fn control(
        &mut self,
        context: &tracking_core::ControlContext<'_>,
    ) -> tracking_core::ControlOutput {
        self.0.control(context)
    }
    fn reset(&mut self) {
        self.0.reset();
    }
}

/// Runs controller `kind` with parameters `spec` on `scenario` in closed loop.
///
/// # Errors
/// The wrapped error of the crate that rejected the plant, reference or controller.
pub fn run_scenario(
    scenario: &Scenario,
    kind: ControllerKind,
    spec: &ControllerSpec,
    model: Arc<dyn LiftedModel>,
) -> Result<RunLog, TrackingError> {
    let preset = scenario.plant.preset;
    let reference = scenario.reference.build(preset.wheelbase())?;
    let mut plant = VehiclePlant::new(scenario.plant.clone())?;
    let mut setup = build_controller(kind, scenario, spec, model)?;
    let config = LoopConfig {
        control_dt: scenario.run.control_dt,
        steps: scenario.steps(),
        initial_pose: scenario.initial_pose(),
        initial_speed: scenario.initial_speed(),
        preview: spec.n0 + 2,
    };
    let mut log = run_closed_loop(
        &mut plant,
        setup.controller.as_mut(),
        setup.observer.as_mut(),
        &|t| reference.sample(t),
        &config,
    );
    log.controller = kind.name().to_owned();
    Ok(log)
}
