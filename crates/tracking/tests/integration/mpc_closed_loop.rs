//! Closed loop of the periodic MPC on the `kinematic` preset of vehicle-sim (kinematic bicycle,
//! L = 2.6 m) with the exact linearization along the paper's line reference as the model.

use std::sync::Arc;
use tracking::mpc_qp::{LiftedMpc, MpcConfig, SolverSettings, Weight, periodic_mpc};
use tracking::tracking_core::{
    Command, ControlContext, Controller, Fallback, InputBounds, PlanStatus, Plant, Pose,
    ReferenceSample, Window,
};
use tracking::vehicle_sim::{
    FixedPointLinearization, PlantConfig, Preset, ReferenceConfig, VehiclePlant,
};

/// What one run of the line case gives per step.
struct LineRun {
    lateral_errors: Vec<f64>,
    statuses: Vec<Option<PlanStatus>>,
    /// The planner's error and the fallback of every step whose solve failed.
    failures: Vec<(usize, String, Fallback)>,
}

/// The kinematic line case from a 5 m offset, 30 s, with the solver settings `solver`; checks
/// every command against the bounds and the rate limit.
fn run_line_case(solver: SolverSettings) -> LineRun {
    let dt = 0.1;
    let horizon = 20;
    let preset = Preset::Kinematic;
    // z = [x, y, yaw, 1], linearised at yaw 0 and (v, delta) = (5, 0): exact along the line.
    let model = FixedPointLinearization::new(
        preset.wheelbase(),
        Pose::new(0.0, 5.0, 0.0),
        Command::new(5.0, 0.0),
        dt,
    )
    .expect("valid linearization");
    // The paper's weights and terminal set; rate bounds of 0.5 m/s and 0.03 rad per step.
    let config = MpcConfig {
        output_weight: Weight::Diagonal(vec![1.0, 1.0, 0.5]),
        input_weight: Weight::Diagonal(vec![0.4, 0.4]),
        terminal_weight: Weight::Diagonal(vec![0.5, 0.5, 0.5]),
        terminal_radius: Some(0.05),
        max_horizon: horizon,
        bounds: InputBounds {
            dv_max: Some(0.5),
            ddelta_max: Some(0.03),
            ..preset.input_bounds()
        },
        solver,
        ..MpcConfig::default()
    };
    let bounds = config.bounds;
    let planner = LiftedMpc::new(Arc::new(model), config).expect("valid planner");
    let mut controller = periodic_mpc(planner, horizon, 0).expect("valid horizon");

    let reference = ReferenceConfig::default()
        .build(preset.wheelbase())
        .expect("line reference");
    let mut plant = VehiclePlant::new(PlantConfig {
        preset,
        ..PlantConfig::default()
    })
    .expect("kinematic plant");
    plant.reset(Pose::new(0.0, 0.0, 0.0), 5.0);

    let steps = 300;
    let mut pose = plant.pose();
    let mut previous = Command::new(5.0, 0.0);
    let mut run = LineRun {
        lateral_errors: Vec::new(),
        statuses: Vec::new(),
        failures: Vec::new(),
    };
    for step in 0..=steps {
        let t = step as f64 * dt;
        let samples: Vec<ReferenceSample> = reference.samples(t, dt, horizon + 1);
        let (lateral, _) = pose.tracking_errors(samples[0].pose);
        run.lateral_errors.push(lateral);
        if step == steps {
            break;
        }
        let outputs = [pose.to_vec()];
        let output = controller.control(&ControlContext {
            step,
            t,
            window: Window {
                outputs: &outputs,
                inputs: &[],
            },
            reference: &samples,
            disturbance: None,
            previous_command: previous,
        });
        let command = output.command;
        assert!(bounds.contains(command, 1e-9), "step {step}: {command:?}");
        assert!((command.delta - previous.delta).abs() <= 0.03 + 1e-9);
        let solve = output
            .solve
            .as_ref()
            .expect("periodic MPC solves at every step");
        match (&solve.outcome, output.fallback) {
            (Ok(status), None) => run.statuses.push(Some(*status)),
            (Err(failure), Some(fallback)) => {
                run.statuses.push(None);
                run.failures.push((step, failure.to_string(), fallback));
            }
            (outcome, fallback) => panic!("step {step}: {outcome:?} with {fallback:?}"),
        }
        pose = plant.step(command, dt).expect("plant step").measured;
        previous = command;
    }
    run
}

/// The time after the last sample at or above 5 cm, and the largest error after 10 s.
fn settling(lateral_errors: &[f64], dt: f64) -> (f64, f64) {
    let settle = lateral_errors
        .iter()
        .rposition(|e| e.abs() >= 0.05)
        .map_or(0.0, |k| (k + 1) as f64 * dt);
    let after_ten_seconds = lateral_errors[100..]
        .iter()
        .fold(0.0_f64, |acc, e| acc.max(e.abs()));
    (settle, after_ten_seconds)
}

#[test]
fn periodic_mpc_brings_the_line_case_under_five_centimetres_within_ten_seconds() {
    let run = run_line_case(SolverSettings::default());
    assert!(run.failures.is_empty(), "{:?}", run.failures);
    let (settle, after_ten_seconds) = settling(&run.lateral_errors, 0.1);
    assert!(
        settle <= 10.0,
        "lateral error settles under 5 cm at {settle} s"
    );
    assert!(
        after_ten_seconds < 0.05,
        "largest lateral error after 10 s: {after_ten_seconds} m"
    );
    let statuses = run.statuses;
    // The 5 m start puts the terminal set out of reach at first: the slack is used, and the
    // solver is used rather than the fast path while the bounds are active.
    assert_eq!(statuses[0], Some(PlanStatus::SolvedWithSlack));
    assert!(statuses.iter().all(Option::is_some));
    // Once on the line the unconstrained minimiser is feasible and clarabel is skipped.
    assert_eq!(statuses.last(), Some(&Some(PlanStatus::FastPath)));
}

#[test]
fn a_bounded_solver_falls_back_while_it_goes_on_and_the_loop_still_settles() {
    // Four active-set iterations a solve, no clarabel: the 5 m start needs more, so the first
    // attempts stop, the controller falls back (no plan yet: the local law; then the stored
    // plan) and says so, and each attempt goes on from the rows the last one stopped at.
    let limit = 4;
    let run = run_line_case(SolverSettings {
        active_set_steps: limit,
        interior_point_fallback: false,
        ..SolverSettings::default()
    });
    let (first, message, fallback) = run.failures.first().expect("the limit binds");
    assert_eq!(
        *first, 0,
        "the cold 5 m start needs more than {limit} iterations"
    );
    assert!(message.contains("active-set solver stopped"), "{message}");
    assert!(
        matches!(fallback, Fallback::LocalLaw { .. }),
        "{fallback:?}"
    );
    for (step, message, _) in &run.failures {
        assert!(
            message.contains("active-set solver stopped"),
            "step {step}: {message}"
        );
    }
    // The attempts carry their work on: solves succeed again within the first second.
    assert!(
        run.statuses[..10].iter().any(Option::is_some),
        "failures {:?}",
        run.failures.iter().map(|f| f.0).collect::<Vec<_>>()
    );
    let (settle, after_ten_seconds) = settling(&run.lateral_errors, 0.1);
    assert!(settle <= 10.0, "settles under 5 cm at {settle} s");
    assert!(after_ten_seconds < 0.05, "{after_ten_seconds} m after 10 s");
}
