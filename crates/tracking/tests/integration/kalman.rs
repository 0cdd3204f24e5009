//! The `kf-*` controllers in closed loop against a disturbance known in closed form: a
//! constant world-frame lateral drift of 0.15 m/s on the paper's line, started on the path. The
//! offset-free filter must estimate the drift per step (0.015 m at 0.1 s) and remove the
//! steady lateral offset that periodic MPC keeps, with the drift held in the world frame or in
//! the vehicle's (on a straight line the two are the same drift); without a disturbance state
//! the frame changes nothing; and `[controller.estimator]` refuses bad settings.

use std::path::Path;
use std::sync::Arc;
use tracking::koopman_edmd::KoopmanModel;
use tracking::runner::RunLog;
use tracking::tracking_core::LiftedModel;
use tracking::{ControllerKind, Scenario, run_scenario};

const DRIFT: f64 = 0.15;

fn model() -> Arc<dyn LiftedModel> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/models/control_car.bin");
    Arc::new(KoopmanModel::from_bytes(&std::fs::read(path).unwrap()).unwrap())
}

fn drift_scenario(extra: &str) -> Result<Scenario, tracking::TrackingError> {
    drift_scenario_of(DRIFT, extra)
}

fn drift_scenario_of(drift: f64, extra: &str) -> Result<Scenario, tracking::TrackingError> {
    let text = format!(
        r#"
name = "line_drift"
description = "line y = 5 from the path, constant lateral drift"
[plant]
preset = "car"
[[plant.disturbance.terms]]
channel = "velocity_y"
kind = "constant"
value = {drift}
[reference]
kind = "line"
start = [0.0, 5.0]
heading = 0.0
speed = 5.0
[run]
duration = 20.0
control_dt = 0.1
initial_pose = [0.0, 5.0, 0.0]
{extra}
"#
    );
    let scenario = Scenario::from_toml(&text)?;
    scenario.validate()?;
    Ok(scenario)
}

fn run(name: &str) -> RunLog {
    run_with(name, "")
}

fn run_with(name: &str, extra: &str) -> RunLog {
    let scenario = drift_scenario(extra).unwrap();
    run_scenario(
        &scenario,
        ControllerKind::by_name(name).unwrap(),
        &scenario.controller,
        model(),
    )
    .unwrap()
}

/// Mean lateral drift per step the estimator handed the planner from 10 s on.
fn late_lateral_drift(log: &RunLog) -> f64 {
    let late: Vec<f64> = log
        .records
        .iter()
        .filter(|r| r.t >= 10.0)
        .map(|r| r.d_hat.expect("kf controllers report their estimate")[1])
        .collect();
    late.iter().sum::<f64>() / late.len() as f64
}

/// Mean lateral error over the last 5 s.
fn steady_lateral(log: &RunLog) -> f64 {
    let tail: Vec<f64> = log
        .records
        .iter()
        .filter(|r| r.t >= 15.0)
        .map(|r| r.lateral_error)
        .collect();
    tail.iter().sum::<f64>() / tail.len() as f64
}

#[test]
fn the_kf_controllers_estimate_a_constant_drift_and_remove_the_offset() {
    let mpc = run("mpc");
    for name in ["kf-mpc", "kf-apet-mpc"] {
        let log = run(name);
        assert_eq!(log.controller, name);
        assert!(log.events.is_empty(), "{name}: {:?}", log.events);
        // The true per-step effect is the drift times the step (closed form).
        let late: Vec<[f64; 3]> = log
            .records
            .iter()
            .filter(|r| r.t >= 10.0)
            .map(|r| r.d_hat.expect("kf controllers report their estimate"))
            .collect();
        let mean_y = late.iter().map(|d| d[1]).sum::<f64>() / late.len() as f64;
        assert!(
            (mean_y - DRIFT * 0.1).abs() < 0.15 * DRIFT * 0.1,
            "{name}: estimated drift {mean_y} m per step against {}",
            DRIFT * 0.1
        );
        for record in log.records.iter().filter(|r| r.t >= 10.0) {
            assert!((record.d_true[1] - DRIFT * 0.1).abs() < 1e-9);
        }
        let (offset, baseline) = (steady_lateral(&log).abs(), steady_lateral(&mpc).abs());
        assert!(
            offset < 0.5 * baseline,
            "{name}: steady lateral offset {offset} m against periodic MPC's {baseline} m"
        );
    }
}

#[test]
fn estimator_settings_are_validated_and_unknown_keys_refused() {
    assert!(
        drift_scenario("[controller.estimator]\nmeasurement_noise = [0.01, 0.01, 0.002]").is_ok()
    );
    for bad in [
        "[controller.estimator]\nmeasurement_noise = [0.01, -0.01, 0.002]",
        "[controller.estimator]\nforgetting = 1.0",
        "[controller.estimator]\ndisturbance_noise_ratio = -1.0",
        "[controller.estimator]\ndisturbance = \"input_bias\"",
        "[controller.estimator]\nprocess_noise_scale = 2.0",
        "[controller.estimator]\ndisturbance_significance = 1.0",
        "[controller.estimator]\ndisturbance_significance = -0.1",
        "[controller.estimator]\ndisturbance_frame = \"vehicle\"",
        "[controller.estimator]\nmodel_error = -0.5",
        "[controller.estimator]\ndisturbance_release = 1.0",
        // A release below the entry's false-alarm probability would release above the
        // entry quantile.
        "[controller.estimator]\ndisturbance_release = 0.1",
    ] {
        let error = drift_scenario(bad).expect_err(bad).to_string();
        assert!(
            error.contains("estimator") || error.contains("unknown") || error.contains("variant"),
            "{bad}: {error}"
        );
    }
}

/// A drift of 0.015 m per step against a filter whose `P_d` settles near 1e-3 m: far above
/// any chi-square quantile, so the significance test passes it and the offset is still
/// removed; and the full filter (the input-only coordinates estimated too, not taken from the
/// lift as by the default reduced one) runs the same scenario without an error.
#[test]
fn a_significant_drift_passes_the_test_and_the_full_filter_runs() {
    let mpc = steady_lateral(&run("mpc")).abs();
    let gated = run_with(
        "kf-mpc",
        "[controller.estimator]\ndisturbance_significance = 0.01",
    );
    assert!(gated.events.is_empty(), "{:?}", gated.events);
    let offset = steady_lateral(&gated).abs();
    assert!(offset < 0.5 * mpc, "gated: {offset} m against {mpc} m");
    let full = run_with(
        "kf-mpc",
        "[controller.estimator]\nknown_input_coordinates = false",
    );
    assert!(full.events.is_empty(), "{:?}", full.events);
    assert!(full.records.iter().all(|r| r.d_hat.is_some()));
}

/// On the straight line the vehicle's heading stays near 0, so a world-frame drift is also a
/// body-frame one: with `disturbance_frame = "body"` the filter must find the same 0.015 m
/// per step and remove the offset.
#[test]
fn a_body_frame_drift_on_a_straight_line_is_the_world_drift() {
    let mpc = steady_lateral(&run("mpc")).abs();
    for name in ["kf-mpc", "kf-apet-mpc"] {
        let log = run_with(name, "[controller.estimator]\ndisturbance_frame = \"body\"");
        assert!(log.events.is_empty(), "{name}: {:?}", log.events);
        let mean_y = late_lateral_drift(&log);
        assert!(
            (mean_y - DRIFT * 0.1).abs() < 0.15 * DRIFT * 0.1,
            "{name}: estimated drift {mean_y} m per step against {}",
            DRIFT * 0.1
        );
        let offset = steady_lateral(&log).abs();
        assert!(offset < 0.5 * mpc, "{name}: {offset} m against {mpc} m");
    }
}

/// A plain Kalman filter (`disturbance = "none"`) has no drift to turn: the two frames give
/// the same run to the last bit.
#[test]
fn without_a_disturbance_state_the_frame_changes_nothing() {
    let runs: Vec<RunLog> = ["world", "body"]
        .iter()
        .map(|frame| {
            run_with(
                "kf-mpc",
                &format!(
                    "[controller.estimator]\ndisturbance = \"none\"\ndisturbance_frame = \"{frame}\""
                ),
            )
        })
        .collect();
    assert_eq!(runs[0].records.len(), runs[1].records.len());
    for (world, body) in runs[0].records.iter().zip(&runs[1].records) {
        assert_eq!(world.lateral_error.to_bits(), body.lateral_error.to_bits());
        assert_eq!(world.command, body.command);
    }
}

/// A drift of 0.2 mm per step (0.002 m/s), under half the shipped model's own one-step lateral
/// error (0.68 mm), with the significance test off so that the threshold alone decides: the
/// default model-error threshold holds it back, so the planner is handed no lateral drift at
/// any step, while without the threshold the filter's estimate of it is handed on; a drift of
/// 15 mm per step (the tests above) passes it unchanged.
#[test]
fn a_drift_inside_the_models_own_error_is_not_extrapolated() {
    let small = 0.002;
    let run_small = |extra: &str| {
        let scenario = drift_scenario_of(small, extra).unwrap();
        run_scenario(
            &scenario,
            ControllerKind::by_name("kf-mpc").unwrap(),
            &scenario.controller,
            model(),
        )
        .unwrap()
    };
    let held = run_small("[controller.estimator]\ndisturbance_significance = 0.0");
    assert!(held.events.is_empty(), "{:?}", held.events);
    assert!(
        held.records
            .iter()
            .all(|r| r.d_hat.is_some_and(|d| d[1] == 0.0)),
        "a lateral drift was handed on"
    );
    let plain =
        run_small("[controller.estimator]\ndisturbance_significance = 0.0\nmodel_error = 0.0");
    let mean = late_lateral_drift(&plain);
    assert!(
        (mean - small * 0.1).abs() < 0.3 * small * 0.1,
        "without the threshold the late drift handed on is {mean} m per step against {}",
        small * 0.1
    );
}
