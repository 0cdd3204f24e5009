//! Closed loop of the periodic MPC on the `kinematic` preset of vehicle-sim (kinematic bicycle,
//! L = 2.6 m) with the exact linearization along the paper's line reference as the model.

use std::sync::Arc;
use tracking::mpc_qp::{LiftedMpc, MpcConfig, Weight, periodic_mpc};
use tracking::tracking_core::{
    Command, ControlContext, Controller, InputBounds, PlanStatus, Plant, Pose, ReferenceSample,
    Window,
};
use tracking::vehicle_sim::{
    FixedPointLinearization, PlantConfig, Preset, ReferenceConfig, VehiclePlant,
};

#[test]
fn periodic_mpc_brings_the_line_case_under_five_centimetres_within_ten_seconds() {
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
    let mut lateral_after_ten_seconds: f64 = 0.0;
    let mut statuses = Vec::new();
    let mut lateral_errors = Vec::new();
    for step in 0..=steps {
        let t = step as f64 * dt;
        let samples: Vec<ReferenceSample> = reference.samples(t, dt, horizon + 1);
        let (lateral, _) = pose.tracking_errors(samples[0].pose);
        lateral_errors.push(lateral);
        if t >= 10.0 - 1e-9 {
            lateral_after_ten_seconds = lateral_after_ten_seconds.max(lateral.abs());
        }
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
        assert!(
            output.fallback.is_none(),
            "step {step}: {:?}",
            output.fallback
        );
        let command = output.command;
        assert!(bounds.contains(command, 1e-9), "step {step}: {command:?}");
        assert!((command.delta - previous.delta).abs() <= 0.03 + 1e-9);
        statuses.push(output.solve.and_then(|solve| solve.outcome.ok()));
        pose = plant.step(command, dt).expect("plant step").measured;
        previous = command;
    }
    // Settling time: after the last sample at or above 5 cm.
    let settle = lateral_errors
        .iter()
        .rposition(|e| e.abs() >= 0.05)
        .map_or(0.0, |k| (k + 1) as f64 * dt);
    assert!(
        settle <= 10.0,
        "lateral error settles under 5 cm at {settle} s"
    );
    assert!(
        lateral_after_ten_seconds < 0.05,
        "largest lateral error after 10 s: {lateral_after_ten_seconds} m"
    );
    // The 5 m start puts the terminal set out of reach at first: the slack is used, and the
    // solver is used rather than the fast path while the bounds are active.
    assert_eq!(statuses[0], Some(PlanStatus::SolvedWithSlack));
    assert!(statuses.iter().all(Option::is_some));
    // Once on the line the unconstrained minimiser is feasible and clarabel is skipped.
    assert_eq!(statuses.last(), Some(&Some(PlanStatus::FastPath)));
}
