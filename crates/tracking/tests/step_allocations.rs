//! Zero heap allocations per control step: every registered controller
//! (`tracking::compose::CONTROLLERS`), on the disturbed line and double-shift scenarios with the
//! committed control model and its observer, makes no allocation in `Controller::control`
//! after its first step, over 100 steps (the `kf-*` ones with either frame of their drift, the
//! event-triggered ones on the steps between solves too, where the planner corrects the
//! stored command; and every one once more with a bounded solver whose stopped solves fall
//! back, so that the failed steps are counted too), and neither does its observer in
//! `Observer::observe_into`, the call the runner and the live loop make (the RBF observer also
//! with its residual formed from a Kalman filter's estimate, `residual = "estimate"`). A counting global
//! allocator (`stats_alloc`) counts every allocation of the process; the one test of this
//! binary keeps other tests from adding to the count, and only those two calls are counted
//! (the runner's logging may allocate). The step API (`tracking::live::LiveController::step`),
//! which a robot's own loop calls, is counted whole: measurement in, command out.

use stats_alloc::{INSTRUMENTED_SYSTEM, Region, StatsAlloc};
use std::alloc::System;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tracking::kalman::DisturbanceFrame;
use tracking::koopman_edmd::KoopmanModel;
use tracking::live::{LiveConfig, LiveController, LiveReference, Measurement};
use tracking::rbf_observer::Compensation;
use tracking::runner::{LoopConfig, run_closed_loop};
use tracking::scenario::ResidualSource;
use tracking::tracking_core::{
    ControlContext, ControlOutput, Controller, DynError, LiftedModel, ObservedStep, Observer, Plant,
};
use tracking::vehicle_sim::{MeasurementNoise, VehiclePlant};
use tracking::{CONTROLLERS, ControllerKind, Scenario, build_controller};

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

/// Control steps checked (10 s at 0.1 s).
const STEPS: usize = 100;

fn repository_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn scenario(file: &str) -> Scenario {
    let path = repository_root().join("fixtures/scenarios").join(file);
    let text = std::fs::read_to_string(&path).expect("scenario file");
    let mut scenario = Scenario::from_toml(&text).expect("a scenario");
    scenario.run.duration = (STEPS - 1) as f64 * scenario.run.control_dt;
    scenario.validate().expect("valid");
    scenario
}

/// A controller whose `control` calls are counted: allocations (and reallocations) per call.
struct Counted {
    inner: Box<dyn Controller>,
    allocations: Vec<usize>,
    solves: usize,
    /// Steps after the first whose solve failed and fell back.
    fallbacks: usize,
}

impl Controller for Counted {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn history(&self) -> usize {
        self.inner.history()
    }
    fn control(&mut self, context: &ControlContext<'_>) -> ControlOutput {
        let region = Region::new(GLOBAL);
        let output = self.inner.control(context);
        let change = region.change();
        // The log vector is sized before the run, so pushing here counts nothing.
        self.allocations
            .push(change.allocations + change.reallocations);
        self.solves += usize::from(output.solve.is_some());
        self.fallbacks += usize::from(context.step > 0 && output.fallback.is_some());
        output
    }
    fn reset(&mut self) {
        self.inner.reset();
    }
}

/// An observer whose `observe_into` calls are counted: allocations (and reallocations) per call.
struct CountedObserver {
    inner: Box<dyn Observer>,
    allocations: Vec<usize>,
}

impl Observer for CountedObserver {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn output_dim(&self) -> usize {
        self.inner.output_dim()
    }
    fn history(&self) -> usize {
        self.inner.history()
    }
    fn initial_estimate(&self) -> Vec<f64> {
        self.inner.initial_estimate()
    }
    fn observe_into(
        &mut self,
        step: &ObservedStep<'_>,
        estimate: &mut [f64],
    ) -> Result<(), DynError> {
        let region = Region::new(GLOBAL);
        let result = self.inner.observe_into(step, estimate);
        let change = region.change();
        self.allocations
            .push(change.allocations + change.reallocations);
        result
    }
    fn reset(&mut self) {
        self.inner.reset();
    }
}

/// The (step, count) pairs of `allocations` after the first call that allocated.
/// The controllers that run the offset-free Kalman filter.
fn kalman_kinds() -> impl Iterator<Item = ControllerKind> {
    ControllerKind::all().filter(|kind| kind.name().starts_with("kf-"))
}

fn allocating_after_first(allocations: &[usize]) -> Vec<(usize, usize)> {
    allocations
        .iter()
        .enumerate()
        .skip(1)
        .filter(|&(_, &count)| count > 0)
        .map(|(step, &count)| (step, count))
        .collect()
}

/// Drives `kind` through the step API on `scenario`'s plant for [`STEPS`] measurements and
/// returns the allocations of each `step` call.
fn live_step_allocations(
    scenario: &Scenario,
    kind: ControllerKind,
    model: &Arc<dyn LiftedModel>,
) -> Vec<usize> {
    let mut live = LiveController::new(
        scenario,
        Arc::clone(model),
        kind,
        LiveReference::Scenario,
        LiveConfig::default(),
    )
    .expect("live controller");
    let mut plant = VehiclePlant::new(scenario.plant.clone()).expect("plant");
    plant.reset(scenario.initial_pose(), scenario.initial_speed());
    let dt = scenario.run.control_dt;
    let mut measured = scenario.initial_pose();
    let mut allocations = Vec::with_capacity(STEPS);
    for k in 0..STEPS {
        let measurement = Measurement {
            t: k as f64 * dt,
            pose: measured,
            speed: (k == 0).then(|| scenario.initial_speed()),
        };
        let region = Region::new(GLOBAL);
        let output = live.step(&measurement);
        let change = region.change();
        allocations.push(change.allocations + change.reallocations);
        let command = output.expect("valid measurement").command;
        measured = plant.step(command, dt).expect("plant step").measured;
    }
    allocations
}

#[test]
fn no_controller_allocates_in_a_control_step_after_the_first() {
    let bytes =
        std::fs::read(repository_root().join("fixtures/models/control_car.bin")).expect("model");
    let model: Arc<dyn LiftedModel> = Arc::new(KoopmanModel::from_bytes(&bytes).expect("model"));
    let mut failures = Vec::new();
    let mut checked = 0;
    for file in ["line_disturbed.toml", "double_shift_disturbed.toml"] {
        let scenario = scenario(file);
        let reference = scenario
            .reference
            .build(scenario.plant.preset.wheelbase())
            .expect("reference");
        // Every controller as configured, and those that compensate an observer's estimate
        // once more with the input-side correction `(C B)^+ d_hat` as well (its SVD and
        // products run in preallocated storage).
        let mut both_sides = scenario.controller.clone();
        both_sides.compensation.mode = Compensation::Both;
        // The `kf-*` controllers once more with the body-frame drift, whose predicted response
        // is summed over the horizon at every step (in preallocated storage).
        let mut body_frame = scenario.controller.clone();
        body_frame.estimator.disturbance_frame = DisturbanceFrame::Body;
        // On the line, every controller with a bounded solver of 3 active-set iterations and
        // no clarabel: the 5 m start stops solves after the first step, and the failed steps,
        // which fall back and log the error, must not allocate either.
        let mut bounded = scenario.controller.clone();
        bounded.mpc.solver.active_set_steps = 3;
        bounded.mpc.solver.interior_point_fallback = false;
        // The controllers with an observer once more with the observer learning from the
        // residual of a Kalman filter's estimate (`[observer] residual = "estimate"`), once
        // from the lift's alone (`"lift"`; the default `"auto"` runs both), and once with
        // 1 cm of pose noise, where `"auto"` applies the filter's estimate once the noise
        // spread's window is full (after 52 of the 100 steps).
        let mut estimate_residual = scenario.clone();
        estimate_residual.observer.residual = ResidualSource::Estimate;
        let mut lift_residual = scenario.clone();
        lift_residual.observer.residual = ResidualSource::Lift;
        let mut noisy = scenario.clone();
        noisy.plant.noise = MeasurementNoise {
            std_dev: [0.01, 0.01, 0.001745],
            seed: 3,
        };
        let runs = ControllerKind::all()
            .map(|kind| (kind, &scenario, &scenario.controller))
            .chain(
                ControllerKind::all()
                    .filter(|kind| kind.uses_observer())
                    .map(|kind| (kind, &scenario, &both_sides)),
            )
            .chain(
                [&estimate_residual, &lift_residual, &noisy]
                    .into_iter()
                    .flat_map(|variant| {
                        ControllerKind::all()
                            .filter(|kind| kind.uses_observer())
                            .map(move |kind| (kind, variant, &variant.controller))
                    }),
            )
            .chain(kalman_kinds().map(|kind| (kind, &scenario, &body_frame)))
            .chain(
                ControllerKind::all()
                    .filter(|_| file == "line_disturbed.toml")
                    .map(|kind| (kind, &scenario, &bounded)),
            );
        for (kind, run_scenario, controller_config) in runs {
            let setup = build_controller(kind, run_scenario, controller_config, Arc::clone(&model))
                .expect("controller");
            let mut observer = setup.observer.map(|inner| CountedObserver {
                inner,
                allocations: Vec::with_capacity(STEPS),
            });
            let mut counted = Counted {
                inner: setup.controller,
                allocations: Vec::with_capacity(STEPS),
                solves: 0,
                fallbacks: 0,
            };
            let mut plant = VehiclePlant::new(run_scenario.plant.clone()).expect("plant");
            let config = LoopConfig {
                control_dt: scenario.run.control_dt,
                steps: STEPS,
                initial_pose: scenario.initial_pose(),
                initial_speed: scenario.initial_speed(),
                preview: scenario.controller.mpc.max_horizon + 2,
            };
            let log = run_closed_loop(
                &mut plant,
                &mut counted,
                observer.as_mut().map(|o| o as &mut dyn Observer),
                &|t| reference.sample(t),
                &config,
            );
            assert_eq!(log.records.len(), STEPS, "{:?}", log.events);
            assert_eq!(counted.allocations.len(), STEPS);
            // The runs solve often enough for the count to mean something: periodic MPC every
            // step, APET-MPC on its triggers.
            assert!(
                counted.solves >= 10,
                "{}: {} solves",
                kind.name(),
                counted.solves
            );
            // The event-triggered ones also apply stored plans, each command corrected by the
            // planner's feedback between solves (the scenarios keep its default, on).
            assert_eq!(
                scenario.controller.mpc.between_solves,
                tracking::mpc_qp::BetweenSolvesMode::Feedback
            );
            let is_bounded = std::ptr::eq(controller_config, &bounded);
            // (A bounded run without a plan in force attempts at every step.)
            if kind.is_event_triggered() && !is_bounded {
                assert!(
                    counted.solves <= STEPS - 10,
                    "{}: {} solves",
                    kind.name(),
                    counted.solves
                );
            }
            if is_bounded {
                assert!(
                    counted.fallbacks >= 2,
                    "{} bounded on {file}: {} failed steps after the first",
                    kind.name(),
                    counted.fallbacks
                );
            }
            let allocating = allocating_after_first(&counted.allocations);
            if !allocating.is_empty() {
                failures.push(format!(
                    "{} ({:?} compensation{}) on {file}: allocations at (step, count) {allocating:?}",
                    kind.name(),
                    controller_config.compensation.mode,
                    if is_bounded { ", bounded solver" } else { "" }
                ));
            }
            if let Some(observer) = &observer {
                // The observer sees every step after the first.
                assert_eq!(observer.allocations.len(), STEPS - 1, "{}", kind.name());
                let allocating = allocating_after_first(&observer.allocations);
                if !allocating.is_empty() {
                    failures.push(format!(
                        "{}'s observer ({:?} residual) on {file}: allocations at (step, count) \
                         {allocating:?}",
                        kind.name(),
                        run_scenario.observer.residual
                    ));
                }
            }
            checked += 1;
        }
    }
    // The step API, measurement to command, for every controller.
    for file in ["line_disturbed.toml", "double_shift_disturbed.toml"] {
        let scenario = scenario(file);
        for kind in ControllerKind::all() {
            let allocating =
                allocating_after_first(&live_step_allocations(&scenario, kind, &model));
            if !allocating.is_empty() {
                failures.push(format!(
                    "{} through the step API on {file}: allocations at (step, count) {allocating:?}",
                    kind.name()
                ));
            }
            checked += 1;
        }
    }
    let with_observer = ControllerKind::all()
        .filter(|kind| kind.uses_observer())
        .count();
    assert!(
        with_observer >= 2,
        "{with_observer} controllers with an observer"
    );
    let with_estimator = kalman_kinds().count();
    assert!(
        with_estimator >= 2,
        "{with_estimator} controllers with the Kalman filter"
    );
    assert_eq!(
        checked,
        2 * (2 * CONTROLLERS.len() + 4 * with_observer + with_estimator) + CONTROLLERS.len()
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
