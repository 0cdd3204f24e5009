//! End-to-end runs through the facade: the line scenario cut to 5 s, driven by `mpc` (nominal)
//! and `rbf-apet-mpc` (disturbed) on the committed control model, with the metrics checked
//! against sums computed here from the log, the command bounds checked step by step, and the
//! CSV log read back.

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};
use tracking::koopman_edmd::KoopmanModel;
use tracking::metrics::RunMetrics;
use tracking::runner::RunLog;
use tracking::tracking_core::{Command, LiftedModel, Pose};
use tracking::vehicle_sim::Preset;
use tracking::{ControllerKind, Scenario, output, run_scenario};

/// Length of the runs, s: long enough for the 5 m offset to be mostly closed, short enough
/// for a fast test.
const DURATION: f64 = 5.0;

/// Slack on the command bounds: the QP's constraints hold to its tolerance, and the command
/// goes through the input transform and back.
const BOUND_SLACK: f64 = 1e-9;

fn repository_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn scenario(file: &str) -> Scenario {
    let path = repository_root().join("fixtures/scenarios").join(file);
    let text = std::fs::read_to_string(&path).unwrap();
    let mut scenario = Scenario::from_toml(&text).unwrap();
    scenario.run.duration = DURATION;
    scenario.validate().unwrap();
    scenario
}

fn model() -> Arc<dyn LiftedModel> {
    let bytes = std::fs::read(repository_root().join("fixtures/models/control_car.bin")).unwrap();
    Arc::new(KoopmanModel::from_bytes(&bytes).unwrap())
}

/// The line scenario and its `mpc` log, run once for every test of this file.
fn nominal_run() -> &'static (Scenario, RunLog) {
    static RUN: OnceLock<(Scenario, RunLog)> = OnceLock::new();
    RUN.get_or_init(|| {
        let scenario = scenario("line.toml");
        let log = run_scenario(
            &scenario,
            ControllerKind::by_name("mpc").unwrap(),
            &scenario.controller,
            model(),
        )
        .unwrap();
        (scenario, log)
    })
}

/// The disturbed line scenario and its `rbf-apet-mpc` log, run once.
fn disturbed_run() -> &'static (Scenario, RunLog) {
    static RUN: OnceLock<(Scenario, RunLog)> = OnceLock::new();
    RUN.get_or_init(|| {
        let scenario = scenario("line_disturbed.toml");
        let log = run_scenario(
            &scenario,
            ControllerKind::by_name("rbf-apet-mpc").unwrap(),
            &scenario.controller,
            model(),
        )
        .unwrap();
        (scenario, log)
    })
}

/// Trapezoid rule over samples `dt` apart, written out here rather than taken from the crate.
fn trapezoid(values: &[f64], dt: f64) -> f64 {
    values
        .windows(2)
        .map(|pair| 0.5 * (pair[0] + pair[1]) * dt)
        .sum()
}

/// Lateral offset of `pose` to the left of `reference`: the position difference rotated by
/// minus the reference heading, second component.
fn lateral_offset(pose: Pose, reference: Pose) -> f64 {
    let (dx, dy) = (pose.x - reference.x, pose.y - reference.y);
    -reference.yaw.sin() * dx + reference.yaw.cos() * dy
}

/// Relative closeness, for sums that are equal up to rounding.
fn close(a: f64, b: f64, relative: f64) -> bool {
    (a - b).abs() <= relative * a.abs().max(b.abs()).max(1e-300)
}

/// The checks every log must pass: steps, lateral errors, IAE/ITAE, solve counts, bounds.
fn check_log_against_independent_sums(scenario: &Scenario, log: &RunLog) {
    let dt = scenario.run.control_dt;
    let expected_steps = (DURATION / dt).round() as usize + 1;
    assert_eq!(expected_steps, 51);
    assert_eq!(
        log.records.len(),
        expected_steps,
        "events: {:?}",
        log.events
    );
    assert!(log.events.is_empty(), "events: {:?}", log.events);
    for (index, record) in log.records.iter().enumerate() {
        assert_eq!(record.step, index);
        assert!((record.t - index as f64 * dt).abs() < 1e-12);
        // The reference of the line y = 5 at 5 m/s from x = 0.
        assert!((record.reference.x - 5.0 * record.t).abs() < 1e-9);
        assert!((record.reference.y - 5.0).abs() < 1e-12);
        let lateral = lateral_offset(record.pose, record.reference);
        assert!(
            (record.lateral_error - lateral).abs() < 1e-12,
            "step {index}: logged {} recomputed {lateral}",
            record.lateral_error
        );
        let distance =
            (record.pose.x - record.reference.x).hypot(record.pose.y - record.reference.y);
        assert!((record.position_error - distance).abs() < 1e-12);
    }
    // Starting at the origin, 5 m to the right of the line.
    assert!((log.records[0].lateral_error + 5.0).abs() < 1e-12);

    let metrics = RunMetrics::from_log(log);
    assert_eq!(metrics.steps, expected_steps);
    let absolute: Vec<f64> = log
        .records
        .iter()
        .map(|r| lateral_offset(r.pose, r.reference).abs())
        .collect();
    let time_weighted: Vec<f64> = absolute
        .iter()
        .enumerate()
        .map(|(k, e)| k as f64 * dt * e)
        .collect();
    let iae = trapezoid(&absolute, dt);
    let itae = trapezoid(&time_weighted, dt);
    assert!(
        close(metrics.iae, iae, 1e-12),
        "IAE {} vs {iae}",
        metrics.iae
    );
    assert!(
        close(metrics.itae, itae, 1e-12),
        "ITAE {} vs {itae}",
        metrics.itae
    );
    // Lower bound of the IAE: the error cannot leave 5 m faster than the car turns, so the
    // first step alone contributes nearly 0.5 m s.
    assert!(iae > 0.45 && iae < 5.0 * DURATION, "IAE {iae}");
    let rms = (absolute.iter().map(|e| e * e).sum::<f64>() / absolute.len() as f64).sqrt();
    assert!(close(metrics.rms_lateral, rms, 1e-12));
    // A 5 s run has no samples after 10 s.
    assert_eq!(metrics.peak_lateral_after_10s, 0.0);

    let solves = log.records.iter().filter(|r| r.solved).count();
    assert_eq!(metrics.solves, solves);
    assert_eq!(
        metrics.failed_solves,
        log.records.iter().filter(|r| r.solve_failed).count()
    );
    assert!(log.records[0].solved, "the first step must solve");

    let bounds = Preset::Car.input_bounds();
    let speed_rate = scenario.controller.mpc.bounds.dv_max.unwrap();
    let steering_rate = scenario.controller.mpc.bounds.ddelta_max.unwrap();
    assert_eq!((speed_rate, steering_rate), (0.5, 0.03));
    // The runner holds the initial speed, straight ahead, before step 0.
    let mut previous = Command::new(scenario.initial_speed(), 0.0);
    for record in &log.records {
        let command = record.command;
        assert!(
            command.v >= bounds.v_min - BOUND_SLACK && command.v <= bounds.v_max + BOUND_SLACK,
            "step {}: speed {}",
            record.step,
            command.v
        );
        assert!(
            command.delta.abs() <= bounds.delta_max + BOUND_SLACK,
            "step {}: steering {}",
            record.step,
            command.delta
        );
        assert!(
            (command.v - previous.v).abs() <= speed_rate + BOUND_SLACK,
            "step {}: speed change {}",
            record.step,
            command.v - previous.v
        );
        assert!(
            (command.delta - previous.delta).abs() <= steering_rate + BOUND_SLACK,
            "step {}: steering change {}",
            record.step,
            command.delta - previous.delta
        );
        previous = command;
    }

    // The 5 m offset is closed to under 0.5 m (a tenth) within 5 s (25 m of travel).
    let last = log.records.last().unwrap();
    assert!(
        last.lateral_error.abs() < 0.5,
        "lateral error after {DURATION} s: {}",
        last.lateral_error
    );
}

#[test]
fn periodic_mpc_log_matches_independent_metrics_and_respects_bounds() {
    let (scenario, log) = nominal_run();
    assert_eq!(log.controller, "mpc");
    check_log_against_independent_sums(scenario, log);
    // Periodic MPC solves at every step; without an observer there is no estimate.
    let metrics = RunMetrics::from_log(log);
    assert_eq!(metrics.solves, metrics.steps);
    assert!(log.records.iter().all(|r| r.d_hat.is_none()));
    assert!(log.records.iter().all(|r| r.d_true == [0.0; 3]));
    assert_eq!(metrics.observer_accuracy, None);
}

#[test]
fn rbf_apet_mpc_log_matches_independent_metrics_and_solves_less_than_every_step() {
    let (scenario, log) = disturbed_run();
    assert_eq!(log.controller, "rbf-apet-mpc");
    check_log_against_independent_sums(scenario, log);
    let metrics = RunMetrics::from_log(log);
    assert!(
        metrics.solves < metrics.steps,
        "{} solves in {} steps",
        metrics.solves,
        metrics.steps
    );
    // Every step without a solve follows the stored plan: no reason is logged for it.
    for record in &log.records {
        assert_eq!(
            record.solved,
            record.reason.is_some(),
            "step {}",
            record.step
        );
    }

    // Observer accuracy 1 - ||d - d_hat|| / ||d|| over t >= 2 s, stacked over the three
    // channels, recomputed here.
    let (mut error, mut norm) = (0.0, 0.0);
    let mut paired = 0;
    for record in log.records.iter().filter(|r| r.t >= 2.0 - 1e-9) {
        let d_hat = record.d_hat.expect("the observer runs at every step");
        for channel in 0..3 {
            error += (record.d_true[channel] - d_hat[channel]).powi(2);
            norm += record.d_true[channel].powi(2);
        }
        paired += 1;
    }
    assert_eq!(paired, 31, "samples from 2 s to 5 s");
    assert!(norm > 0.0, "the disturbed scenario has a disturbance");
    let accuracy = 1.0 - (error / norm).sqrt();
    let reported = metrics.observer_accuracy.unwrap();
    assert!(
        (reported - accuracy).abs() < 1e-12,
        "accuracy {reported} vs {accuracy}"
    );
    // Estimating zero scores 0; the observer must recover most of the disturbance, even in
    // a window that includes the closing of the 5 m offset.
    assert!(accuracy > 0.5, "observer accuracy {accuracy}");
    // The scenario's disturbance drifts the pose alone, so the output-equivalent truth is the
    // one-step one and both accuracies agree.
    let equivalent = metrics.observer_accuracy_equivalent.unwrap();
    assert!(
        (equivalent - reported).abs() < 1e-9,
        "{equivalent} against {reported}"
    );
}

#[test]
fn csv_log_reads_back_with_one_row_per_step() {
    for (_, log) in [nominal_run(), disturbed_run()] {
        let bytes = output::log_to_csv(log).unwrap();
        let mut reader = csv::Reader::from_reader(bytes.as_slice());
        let header: Vec<String> = reader
            .headers()
            .unwrap()
            .iter()
            .map(str::to_owned)
            .collect();
        assert_eq!(header.len(), output::LOG_COLUMNS.len() + 8);
        assert_eq!(&header[..output::LOG_COLUMNS.len()], output::LOG_COLUMNS);
        assert_eq!(
            &header[output::LOG_COLUMNS.len()..],
            [
                "d_hat_yaw",
                "d_true_yaw",
                "fallback",
                "d_equivalent_x",
                "d_equivalent_y",
                "d_equivalent_yaw",
                "solve_method",
                "solve_iterations"
            ]
        );
        let column = |name: &str| header.iter().position(|h| h == name).unwrap();
        let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
        assert_eq!(rows.len(), log.records.len());
        let number =
            |row: &csv::StringRecord, name: &str| -> f64 { row[column(name)].parse().unwrap() };
        for (row, record) in rows.iter().zip(&log.records) {
            assert_eq!(row[column("step")].parse::<usize>().unwrap(), record.step);
            // Rust prints the shortest decimal that parses back to the same f64.
            assert_eq!(number(row, "t"), record.t);
            assert_eq!(number(row, "y"), record.pose.y);
            assert_eq!(number(row, "lateral_error"), record.lateral_error);
            assert_eq!(number(row, "delta"), record.command.delta);
            assert_eq!(number(row, "d_true_y"), record.d_true[1]);
            assert_eq!(number(row, "d_equivalent_y"), record.d_equivalent[1]);
            assert_eq!(
                &row[column("solved")],
                if record.solved { "1" } else { "0" }
            );
            match record.d_hat {
                Some(d_hat) => assert_eq!(number(row, "d_hat_yaw"), d_hat[2]),
                None => assert_eq!(&row[column("d_hat_yaw")], ""),
            }
            match record.method {
                Some(method) => {
                    assert_eq!(&row[column("solve_method")], method.name());
                    assert_eq!(
                        row[column("solve_iterations")].parse::<u32>().unwrap(),
                        method.iterations()
                    );
                }
                None => {
                    assert_eq!(&row[column("solve_method")], "");
                    assert_eq!(&row[column("solve_iterations")], "");
                }
            }
        }
        assert_eq!(&rows[0][column("reason")], "initial");
        // From the 5 m start the first solve's bounds bind: the active set computed it.
        assert_eq!(&rows[0][column("solve_method")], "active_set");
    }
}

#[test]
fn a_control_step_other_than_the_models_is_refused_before_the_plant_runs() {
    // 1e6 s steps used to integrate the plant for 1e6 s per step before anything checked the
    // model's 0.1 s.
    let mut scenario = scenario("line.toml");
    scenario.run.duration = 1e6;
    scenario.run.control_dt = 1e6;
    scenario.validate().unwrap();
    let result = run_scenario(
        &scenario,
        ControllerKind::by_name("mpc").unwrap(),
        &scenario.controller,
        model(),
    );
    match result {
        Err(tracking::TrackingError::ModelMismatch { reason }) => {
            assert!(
                reason.contains("0.1") && reason.contains("1000000"),
                "{reason}"
            )
        }
        other => panic!("expected a model mismatch, got {:?}", other.map(|_| ())),
    }
}

/// A start 2 m off the line and heading 45 degrees away from it: far outside the control
/// model's data (runs near the path), with the steering and speed at their rate bounds for the
/// first seconds. The event-triggered controllers apply their stored plans between solves,
/// where a plan at its bounds is applied as solved: they converge as periodic MPC does
/// (before, the unconstrained feedback gain made them diverge, 214 and 121 against 19.9).
#[test]
fn from_a_start_far_off_the_path_the_event_triggered_controllers_converge_as_periodic_mpc() {
    let mut scenario = scenario("line.toml");
    scenario.run.duration = 30.0;
    scenario.run.initial_pose = [0.0, 3.0, -std::f64::consts::FRAC_PI_4];
    scenario.validate().unwrap();
    let iae = |name: &str| {
        let log = run_scenario(
            &scenario,
            ControllerKind::by_name(name).unwrap(),
            &scenario.controller,
            model(),
        )
        .unwrap();
        let metrics = tracking::metrics::RunMetrics::from_log(&log);
        // The end of the run is on the path: the error has settled.
        let last = log.records.last().unwrap();
        (metrics.iae, last.lateral_error.abs())
    };
    let (periodic, periodic_end) = iae("mpc");
    assert!(
        periodic_end < 0.05,
        "periodic MPC ends {periodic_end} m off"
    );
    for name in ["apet-mpc", "rbf-apet-mpc"] {
        let (event_triggered, end) = iae(name);
        assert!(
            event_triggered < 1.5 * periodic && end < 0.05,
            "{name}: IAE {event_triggered} against periodic MPC's {periodic}, ends {end} m off"
        );
    }
}
