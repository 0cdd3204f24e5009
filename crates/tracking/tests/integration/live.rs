//! The step API (`tracking::live`) in closed loop with vehicle-sim: on-grid stamps give the
//! closed-loop runner's commands exactly, jittered stamps (2 ms at 0.1 s) track with an IAE
//! close to the runner's, the time rule's statuses (holding, missed instants, gaps, late
//! stamps), streams at rates that are not the grid's, a restart's held steering,
//! caller-given reference samples, and every bad input's typed error.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use tracking::koopman_edmd::KoopmanModel;
use tracking::live::{
    LiveConfig, LiveController, LiveReference, LiveStatus, Measurement, RestartCause, read_model,
};
use tracking::metrics::RunMetrics;
use tracking::tracking_core::{Command, LiftedModel, Plant, Pose, ReferenceSample};
use tracking::vehicle_sim::VehiclePlant;
use tracking::{CONTROLLERS, ControllerKind, Scenario, TrackingError, run_scenario};

fn repository_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn scenario_path(file: &str) -> PathBuf {
    repository_root().join("fixtures/scenarios").join(file)
}

fn model_path() -> PathBuf {
    repository_root().join("fixtures/models/control_car.bin")
}

fn scenario(file: &str, duration: f64) -> Scenario {
    let mut scenario = Scenario::from_file(&scenario_path(file)).expect("shipped scenario");
    scenario.run.duration = duration;
    scenario.validate().expect("valid scenario");
    scenario
}

fn model() -> Arc<dyn LiftedModel> {
    Arc::new(read_model(&model_path()).expect("committed model"))
}

fn live(scenario: &Scenario, name: &str) -> LiveController {
    LiveController::new(
        scenario,
        model(),
        ControllerKind::by_name(name).expect("registered"),
        LiveReference::Scenario,
        LiveConfig::default(),
    )
    .expect("controller builds")
}

/// A small deterministic generator of uniform numbers in `[-1, 1)` (xorshift64*), so that the
/// jitter is the same on every run without a dependency.
struct Uniform(u64);

impl Uniform {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let bits = self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11;
        2.0 * (bits as f64 / (1u64 << 53) as f64) - 1.0
    }
}

/// The result of one closed loop through the step API.
struct LiveRun {
    commands: Vec<Command>,
    iae: f64,
}

/// Drives the plant of `scenario` with `controller` at the stamps `k dt + jitter_k`: the pose
/// is measured at each stamp and the command returned is held until the next one. The IAE is
/// the trapezoid integral of the true lateral error over the stamps, against the reference at
/// the stamp's time since the first one.
fn closed_loop(scenario: &Scenario, controller: &mut LiveController, jitter: &[f64]) -> LiveRun {
    let dt = scenario.run.control_dt;
    let steps = scenario.steps();
    let reference = scenario
        .reference
        .build(scenario.plant.preset.wheelbase())
        .expect("reference");
    let mut plant = VehiclePlant::new(scenario.plant.clone()).expect("plant");
    plant.reset(scenario.initial_pose(), scenario.initial_speed());
    let stamps: Vec<f64> = (0..steps).map(|k| k as f64 * dt + jitter[k]).collect();
    let mut measured = scenario.initial_pose();
    let mut true_pose = measured;
    let mut commands = Vec::with_capacity(steps);
    let mut lateral = Vec::with_capacity(steps);
    for k in 0..steps {
        let output = controller
            .step(&Measurement {
                t: stamps[k],
                pose: measured,
                speed: (k == 0).then(|| scenario.initial_speed()),
            })
            .expect("valid measurement");
        assert!(
            matches!(
                output.status,
                LiveStatus::Started
                    | LiveStatus::Computed {
                        missed: 0,
                        late: 0.0
                    }
            ),
            "step {k}: {:?}",
            output.status
        );
        commands.push(output.command);
        let (error, _) = true_pose.tracking_errors(reference.sample(stamps[k] - stamps[0]).pose);
        lateral.push(error.abs());
        if k + 1 < steps {
            let step = plant
                // The duration from the jitter, so that it is exactly `dt` without.
                .step(output.command, dt + jitter[k + 1] - jitter[k])
                .expect("plant step");
            measured = step.measured;
            true_pose = step.true_pose;
        }
    }
    let iae = (1..steps)
        .map(|k| 0.5 * (lateral[k - 1] + lateral[k]) * (stamps[k] - stamps[k - 1]))
        .sum();
    LiveRun { commands, iae }
}

#[test]
fn on_grid_stamps_give_the_runners_commands_for_every_controller() {
    // The disturbed line, so that the observer of the rbf controllers has something to learn.
    let scenario = scenario("line_disturbed.toml", 8.0);
    let no_jitter = vec![0.0; scenario.steps()];
    for kind in ControllerKind::all() {
        let log = run_scenario(&scenario, kind, &scenario.controller, model()).expect("run");
        let mut controller = live(&scenario, kind.name());
        let run = closed_loop(&scenario, &mut controller, &no_jitter);
        assert_eq!(run.commands.len(), log.records.len());
        for (k, (command, record)) in run.commands.iter().zip(&log.records).enumerate() {
            assert!(
                (command.v - record.command.v).abs() <= 1e-12
                    && (command.delta - record.command.delta).abs() <= 1e-12,
                "{} step {k}: {command:?} vs the runner's {:?}",
                kind.name(),
                record.command
            );
        }
        let iae = RunMetrics::from_log(&log).iae;
        assert!(
            (run.iae - iae).abs() <= 1e-9 * iae,
            "{}: {} vs {iae}",
            kind.name(),
            run.iae
        );
    }
}

/// Jitter of the stamps, s: uniform within +-2 ms.
const JITTER: f64 = 0.002;

#[test]
fn jittered_stamps_track_with_the_iae_of_the_runner() {
    // The tolerance is the jitter's share of a step, 2 %. The jitter moves every sample
    // instant by at most 2 % of a step: each command is held 4 % longer or shorter at most,
    // and each pose reaches the controller extrapolated to its grid instant over at most 2 ms.
    // The durations telescope (the run's length moves by 2 ms at most) and the perturbations
    // are zero-mean and do not accumulate in a stable loop, so the IAE moves by at most the
    // per-step share, 2 %, and in practice far less (the test prints what it measures).
    for (file, names) in [
        ("line.toml", ["mpc", "apet-mpc"]),
        ("double_shift_disturbed.toml", ["mpc", "rbf-apet-mpc"]),
    ] {
        let scenario = scenario(file, 30.0);
        for name in names {
            let kind = ControllerKind::by_name(name).expect("registered");
            let log = run_scenario(&scenario, kind, &scenario.controller, model()).expect("run");
            let runner_iae = RunMetrics::from_log(&log).iae;
            for seed in [1_u64, 2] {
                let mut uniform = Uniform(0x9e37_79b9_7f4a_7c15 ^ seed);
                let jitter: Vec<f64> = (0..scenario.steps())
                    .map(|_| JITTER * uniform.next())
                    .collect();
                let mut controller = live(&scenario, name);
                let run = closed_loop(&scenario, &mut controller, &jitter);
                let change = (run.iae - runner_iae) / runner_iae;
                println!(
                    "{file} {name} seed {seed}: IAE {:.4} with jitter, {runner_iae:.4} on the grid ({:+.2} %)",
                    run.iae,
                    100.0 * change
                );
                let tolerance = JITTER / scenario.run.control_dt;
                assert!(
                    change.abs() <= tolerance,
                    "{file} {name} seed {seed}: IAE {} vs the runner's {runner_iae}",
                    run.iae
                );
            }
        }
    }
}

/// Straight driving along the x axis at 5 m/s: linear in time, so interpolating it onto the
/// grid from any stamps is exact.
fn straight_pose(t: f64) -> Pose {
    Pose::new(5.0 * t, 0.3, 0.0)
}

#[test]
fn poses_are_interpolated_onto_the_grid_from_jittered_stamps() {
    // Open loop: the poses do not depend on the commands, so a controller fed the exact grid
    // poses and one fed the same motion at jittered stamps (early and late) must agree.
    let scenario = scenario("line.toml", 30.0);
    let mut on_grid = live(&scenario, "mpc");
    let mut jittered = live(&scenario, "mpc");
    let mut uniform = Uniform(7);
    for k in 0..60 {
        let t = k as f64 * 0.1;
        let s = if k == 0 {
            0.0
        } else {
            t + 0.004 * uniform.next()
        };
        let speed = Some(5.0);
        let expected = on_grid
            .step(&Measurement {
                t,
                pose: straight_pose(t),
                speed,
            })
            .expect("valid");
        let got = jittered
            .step(&Measurement {
                t: s,
                pose: straight_pose(s),
                speed,
            })
            .expect("valid");
        assert_eq!(got.step, k);
        assert!((got.instant - t).abs() < 1e-12);
        assert!(
            (got.command.v - expected.command.v).abs() < 1e-7
                && (got.command.delta - expected.command.delta).abs() < 1e-7,
            "step {k}: {:?} vs {:?}",
            got.command,
            expected.command
        );
    }
}

#[test]
fn a_faster_stream_holds_between_instants_and_dropped_poses_are_missed_instants() {
    let scenario = scenario("line.toml", 30.0);
    let mut controller = live(&scenario, "apet-mpc");
    // 50 Hz poses on a 10 Hz grid: a command at every fifth pose, the same one in between.
    let mut computed = 0;
    let mut last = Command::default();
    for j in 0..26 {
        let t = j as f64 * 0.02;
        let output = controller
            .step(&Measurement {
                t,
                pose: straight_pose(t),
                speed: None,
            })
            .expect("valid");
        match output.status {
            LiveStatus::Started
            | LiveStatus::Computed {
                missed: 0,
                late: 0.0,
            } => {
                assert_eq!(j % 5, 0, "pose {j}");
                computed += 1;
            }
            LiveStatus::Holding => {
                assert_ne!(j % 5, 0, "pose {j}");
                assert_eq!(output.command, last);
            }
            other => panic!("pose {j}: {other:?}"),
        }
        last = output.command;
    }
    assert_eq!(computed, 6);
    // The next pose comes 0.3 s later: the instants at 0.6 and 0.7 s were missed.
    let output = controller
        .step(&Measurement {
            t: 0.8,
            pose: straight_pose(0.8),
            speed: None,
        })
        .expect("valid");
    assert_eq!(
        output.status,
        LiveStatus::Computed {
            missed: 2,
            late: 0.0
        }
    );
    assert_eq!(output.step, 8);
    // A gap of 0.7 s (7 instants, more than the 5 allowed) restarts the grid at the pose.
    let output = controller
        .step(&Measurement {
            t: 1.5,
            pose: straight_pose(1.5),
            speed: None,
        })
        .expect("valid");
    assert_eq!(
        output.status,
        LiveStatus::Restarted {
            cause: RestartCause::Gap { steps: 7 }
        }
    );
    assert_eq!(output.step, 0);
    assert!(
        (output.instant - 1.5).abs() < 1e-12,
        "the reference clock runs on"
    );
    // A stamp 50 ms after the next instant (a stream off the grid's phase) computes that
    // instant late, from the pose interpolated between it and the previous one; the history
    // runs on.
    let output = controller
        .step(&Measurement {
            t: 1.65,
            pose: straight_pose(1.65),
            speed: None,
        })
        .expect("valid");
    match output.status {
        LiveStatus::Computed { missed: 0, late } => assert!((late - 0.05).abs() < 1e-9, "{late}"),
        other => panic!("{other:?}"),
    }
    assert_eq!(output.step, 1);
    assert!((output.instant - 1.6).abs() < 1e-9, "{}", output.instant);
}

#[test]
fn caller_reference_samples_track_as_the_scenario_reference() {
    // The line sampled every 0.1 s: linear interpolation between its samples is exact, so the
    // closed loop is the scenario reference's.
    let scenario = scenario("line.toml", 10.0);
    let reference = scenario.reference.build(2.6).expect("reference");
    let samples: Vec<ReferenceSample> =
        (0..400).map(|k| reference.sample(k as f64 * 0.1)).collect();
    let mut from_samples = LiveController::new(
        &scenario,
        model(),
        ControllerKind::by_name("mpc").expect("registered"),
        LiveReference::Samples(samples),
        LiveConfig::default(),
    )
    .expect("builds");
    let mut from_scenario = live(&scenario, "mpc");
    let jitter = vec![0.0; scenario.steps()];
    let a = closed_loop(&scenario, &mut from_samples, &jitter);
    let b = closed_loop(&scenario, &mut from_scenario, &jitter);
    for (k, (x, y)) in a.commands.iter().zip(&b.commands).enumerate() {
        assert!(
            (x.v - y.v).abs() < 1e-9 && (x.delta - y.delta).abs() < 1e-9,
            "step {k}: {x:?} vs {y:?}"
        );
    }
    let bad = |samples: Vec<ReferenceSample>| {
        LiveController::new(
            &scenario,
            model(),
            ControllerKind::by_name("mpc").expect("registered"),
            LiveReference::Samples(samples),
            LiveConfig::default(),
        )
        .err()
    };
    let sample = reference.sample(0.0);
    assert!(matches!(
        bad(vec![sample]),
        Some(TrackingError::Reference { .. })
    ));
    assert!(matches!(
        bad(vec![sample, sample]),
        Some(TrackingError::Reference { .. })
    ));
}

#[test]
fn bad_measurements_are_typed_errors_and_leave_the_loop_as_it_was() {
    let scenario = scenario("line.toml", 30.0);
    let mut controller = live(&scenario, "mpc");
    let at = |t: f64| Measurement {
        t,
        pose: straight_pose(t),
        speed: None,
    };
    controller.step(&at(0.0)).expect("valid");
    controller.step(&at(0.1)).expect("valid");
    let nan_yaw = Measurement {
        pose: Pose::new(0.5, 0.3, f64::NAN),
        ..at(0.2)
    };
    assert!(matches!(
        controller.step(&nan_yaw),
        Err(TrackingError::NonFiniteMeasurement { what: "yaw", .. })
    ));
    let infinite_speed = Measurement {
        speed: Some(f64::INFINITY),
        ..at(0.2)
    };
    assert!(matches!(
        controller.step(&infinite_speed),
        Err(TrackingError::NonFiniteMeasurement { what: "speed", .. })
    ));
    // A negative speed (odometry's noise at rest) is taken: it seeds a history at rest.
    let reversing = Measurement {
        speed: Some(-0.0003),
        ..at(0.2)
    };
    let mut fresh = live(&scenario, "mpc");
    let started = fresh.step(&reversing).expect("a negative speed is taken");
    assert!(
        started.command.v >= 0.0 && started.command.v.is_finite(),
        "{started:?}"
    );
    assert!(matches!(
        controller.step(&at(f64::NAN)),
        Err(TrackingError::NonFiniteMeasurement {
            what: "time stamp",
            ..
        })
    ));
    assert!(matches!(
        controller.step(&at(0.1)),
        Err(TrackingError::StampRepeated { .. })
    ));
    match controller.step(&at(0.05)) {
        Err(error @ TrackingError::StampBackwards { .. }) => {
            assert_eq!(
                error.to_string(),
                "time stamp 0.05 s goes back from 0.1 s: stamps must increase"
            );
        }
        other => panic!("{other:?}"),
    }
    // Nothing of that moved the loop: the next instant is still 0.2 s, step 2.
    let output = controller.step(&at(0.2)).expect("valid");
    assert_eq!(
        output.status,
        LiveStatus::Computed {
            missed: 0,
            late: 0.0
        }
    );
    assert_eq!(output.step, 2);
}

fn temp_dir() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("tracking-live-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

#[test]
fn bad_files_and_names_are_typed_errors() {
    let scenario = scenario_path("line.toml");
    let model = model_path();
    let build = |scenario: &Path, model: &Path, name: Option<&str>| {
        LiveController::from_files(scenario, model, name, LiveConfig::default()).err()
    };
    assert!(
        build(&scenario, &model, None).is_none(),
        "the shipped files build"
    );

    // An unknown controller: the message lists every registered one.
    let error = build(&scenario, &model, Some("pid")).expect("unknown name");
    assert!(matches!(error, TrackingError::UnknownController { .. }));
    for entry in &CONTROLLERS {
        assert!(error.to_string().contains(entry.name), "{error}");
    }

    let dir = temp_dir();
    // A file that is not a model, and the shipped model with one byte flipped.
    let foreign = dir.join("foreign.bin");
    std::fs::write(&foreign, b"run,t,x,y,yaw,v,delta\n0,0,0,0,0,1,0\n").expect("write");
    assert!(matches!(
        build(&scenario, &foreign, None),
        Some(TrackingError::ModelFile { .. })
    ));
    let mut bytes = std::fs::read(&model).expect("model");
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0x40;
    let corrupted = dir.join("corrupted.bin");
    std::fs::write(&corrupted, &bytes).expect("write");
    assert!(matches!(
        build(&scenario, &corrupted, None),
        Some(TrackingError::ModelFile { .. })
    ));
    assert!(matches!(
        build(&scenario, &dir.join("absent.bin"), None),
        Some(TrackingError::Io { .. })
    ));

    // An unknown key in the scenario, named.
    let text = std::fs::read_to_string(&scenario).expect("scenario");
    let unknown_key = dir.join("unknown_key.toml");
    std::fs::write(
        &unknown_key,
        text.replace("[run]", "[run]\ncontrol_period = 0.1"),
    )
    .expect("write");
    match build(&unknown_key, &model, None) {
        Some(TrackingError::Scenario { reason }) => {
            assert!(reason.contains("control_period"), "{reason}")
        }
        other => panic!("{other:?}"),
    }

    // A control step other than the model's.
    let other_rate = dir.join("other_rate.toml");
    std::fs::write(
        &other_rate,
        text.replace("control_dt = 0.1", "control_dt = 0.05"),
    )
    .expect("write");
    assert!(matches!(
        build(&other_rate, &model, None),
        Some(TrackingError::ModelMismatch { .. })
    ));

    // Settings out of range.
    let config = LiveConfig {
        jitter_tolerance: 0.5,
        ..LiveConfig::default()
    };
    assert!(matches!(
        LiveController::from_files(&scenario, &model, None, config).err(),
        Some(TrackingError::LiveSetting {
            name: "jitter_tolerance",
            ..
        })
    ));
    let _ = KoopmanModel::from_bytes(&std::fs::read(&model).expect("model")).expect("intact");
    // The test's own files go with it.
    std::fs::remove_dir_all(&dir).expect("remove the test's files");
}

/// A left circle of radius 30 m at 5 m/s on the car, started on it: a steady steering of
/// about 0.086 rad (`atan(L / R)`), so that a command reset to zero would show.
fn circle() -> Scenario {
    Scenario::from_toml(
        r#"
name = "circle"
description = "circle of radius 30 m at 5 m/s from the path"
[plant]
preset = "car"
[reference]
kind = "circle"
start = [0.0, 0.0, 0.0]
radius = 30.0
direction = "left"
speed = 5.0
[run]
duration = 20.0
control_dt = 0.1
initial_pose = [0.0, 0.0, 0.0]
"#,
    )
    .expect("valid scenario")
}

/// The plant of `scenario` driven through `controller` with a pose measured at each of
/// `stamps` (the command returned held until the next stamp): the statuses, the commands and
/// the IAE of the true lateral error over the stamps.
fn stamped_loop(
    scenario: &Scenario,
    controller: &mut LiveController,
    stamps: &[f64],
) -> (Vec<LiveStatus>, Vec<Command>, f64) {
    let reference = scenario
        .reference
        .build(scenario.plant.preset.wheelbase())
        .expect("reference");
    let mut plant = VehiclePlant::new(scenario.plant.clone()).expect("plant");
    plant.reset(scenario.initial_pose(), scenario.initial_speed());
    let (mut measured, mut true_pose) = (scenario.initial_pose(), scenario.initial_pose());
    let (mut statuses, mut commands, mut iae, mut last_error) = (vec![], vec![], 0.0, 0.0);
    for (k, &t) in stamps.iter().enumerate() {
        let output = controller
            .step(&Measurement {
                t,
                pose: measured,
                speed: (k == 0).then(|| scenario.initial_speed()),
            })
            .expect("valid measurement");
        statuses.push(output.status);
        commands.push(output.command);
        let error = true_pose
            .tracking_errors(reference.sample(t - stamps[0]).pose)
            .0
            .abs();
        if k > 0 {
            iae += 0.5 * (last_error + error) * (t - stamps[k - 1]);
        }
        last_error = error;
        if let Some(next) = stamps.get(k + 1) {
            let step = plant.step(output.command, next - t).expect("plant step");
            measured = step.measured;
            true_pose = step.true_pose;
        }
    }
    (statuses, commands, iae)
}

#[test]
fn a_stream_off_the_grids_rate_computes_late_instead_of_restarting() {
    let scenario = circle();
    let grid: Vec<f64> = (0..200).map(|k| k as f64 * 0.1).collect();
    let (_, _, iae_grid) = stamped_loop(&scenario, &mut live(&scenario, "mpc"), &grid);
    // 25 Hz and 8 Hz poses over the same 20 s: neither rate is a multiple of the grid's.
    for rate in [25.0, 8.0] {
        let stamps: Vec<f64> = (0..(20.0 * rate) as usize)
            .map(|j| j as f64 / rate)
            .collect();
        let (statuses, commands, iae) =
            stamped_loop(&scenario, &mut live(&scenario, "mpc"), &stamps);
        let period = 1.0 / rate;
        for (status, command) in statuses.iter().zip(&commands) {
            match *status {
                LiveStatus::Computed { late, .. } => {
                    assert!(
                        (0.0..period + 1e-9).contains(&late),
                        "{rate} Hz: late {late}"
                    );
                }
                LiveStatus::Started | LiveStatus::Holding => {}
                LiveStatus::Restarted { cause } => panic!("{rate} Hz restarted: {cause:?}"),
            }
            assert!(command.delta.is_finite());
        }
        // The steady steering of the circle, not a command ramping from zero.
        let steady = commands[commands.len() / 2..]
            .iter()
            .map(|c| c.delta)
            .sum::<f64>()
            / (commands.len() - commands.len() / 2) as f64;
        let expected = (scenario.plant.preset.wheelbase() / 30.0).atan();
        assert!(
            (steady - expected).abs() < 0.1 * expected,
            "{rate} Hz: {steady}"
        );
        // Late commands cost little against the grid's own stream (the 8 Hz one also holds
        // some commands for two steps).
        assert!(
            iae < 1.5 * iae_grid + 0.05,
            "{rate} Hz: IAE {iae} against {iae_grid}"
        );
    }
}

#[test]
fn a_restart_keeps_the_steering_in_force() {
    let scenario = circle();
    // 10 Hz poses with 0.7 s missing at 10 s: a gap of 7 instants, more than the 5 allowed.
    let stamps: Vec<f64> = (0..200)
        .map(|k| k as f64 * 0.1)
        .filter(|t| !(10.05..10.65).contains(t))
        .collect();
    let (statuses, commands, _) = stamped_loop(&scenario, &mut live(&scenario, "mpc"), &stamps);
    let restart = statuses
        .iter()
        .position(|s| matches!(s, LiveStatus::Restarted { .. }))
        .expect("the gap restarts the history");
    assert_eq!(
        statuses[restart],
        LiveStatus::Restarted {
            cause: RestartCause::Gap { steps: 7 }
        }
    );
    let before = commands[restart - 1].delta;
    let expected = (scenario.plant.preset.wheelbase() / 30.0).atan();
    assert!((before - expected).abs() < 0.1 * expected, "{before}");
    // The MPC's steering-rate bound (0.03 rad a step) holds against the command in force:
    // from a history seeded at zero it could not command more than 0.03 rad.
    let after = commands[restart].delta;
    assert!((after - before).abs() < 0.035, "{before} -> {after}");
    assert!(after > 0.5 * expected, "{after}");
}

#[test]
fn the_loop_prints_which_controller_it_runs_and_where_its_grid_stands() {
    let scenario = scenario("line.toml", 30.0);
    let mut controller = live(&scenario, "kf-apet-mpc");
    assert!(format!("{controller:?}").contains("grid_start_step_command: None"));
    controller
        .step(&Measurement {
            t: 0.0,
            pose: straight_pose(0.0),
            speed: None,
        })
        .expect("valid");
    let printed = format!("{controller:?}");
    assert!(printed.contains("\"kf-apet-mpc\""), "{printed}");
    assert!(printed.contains("Some((0.0, 0,"), "{printed}");
}

#[test]
fn a_reference_speed_outside_the_models_training_speeds_is_warned_of() {
    // The committed model was fitted on the car near 5 m/s (its file records 4 to 6 m/s).
    let model = read_model(&model_path()).expect("committed model");
    let [low, high] = model.training().command_ranges[0];
    assert!(
        (low - 4.0).abs() < 0.01 && (high - 6.0).abs() < 0.01,
        "{low} to {high}"
    );
    let inside = LiveController::from_files(
        &scenario_path("line.toml"),
        &model_path(),
        Some("mpc"),
        LiveConfig::default(),
    )
    .expect("builds");
    assert!(
        inside.model_warnings().is_empty(),
        "{:?}",
        inside.model_warnings()
    );
    let outside = LiveController::from_files(
        &scenario_path("presets/line_hunter.toml"),
        &model_path(),
        Some("mpc"),
        LiveConfig::default(),
    )
    .expect("builds");
    assert_eq!(outside.model_warnings().len(), 1);
    let warning = &outside.model_warnings()[0];
    assert!(warning.contains("1.5 m/s"), "{warning}");
    assert!(warning.contains("4.0005 to 6.0000 m/s"), "{warning}");
    // A model file written before the ranges were recorded warns of nothing.
    let mut older: serde_json::Value =
        serde_json::from_str(&model.to_json().expect("json")).expect("json");
    older["training"]
        .as_object_mut()
        .expect("training")
        .remove("command_ranges");
    let older = tracking::koopman_edmd::KoopmanModel::from_json(&older.to_string()).expect("older");
    let hunter = Scenario::from_file(&scenario_path("presets/line_hunter.toml")).expect("scenario");
    assert!(tracking::scenario::model_warnings(&hunter, &older).is_empty());
    assert_eq!(tracking::scenario::model_warnings(&hunter, &model).len(), 1);
    // A circle of 12 m at 5 m/s needs atan(L / 12) = 0.21 rad of steering, beyond the 0.15
    // rad of the model's data; the 30 m circle's 0.086 rad is within it.
    let mut tight = circle();
    let wide_warnings = tracking::scenario::model_warnings(&tight, &model);
    assert!(wide_warnings.is_empty(), "{wide_warnings:?}");
    if let tracking::vehicle_sim::ReferenceConfig::Circle { radius, .. } = &mut tight.reference {
        *radius = 12.0;
    }
    let warnings = tracking::scenario::model_warnings(&tight, &model);
    assert_eq!(warnings.len(), 1, "{warnings:?}");
    let expected = (tight.plant.preset.wheelbase() / 12.0).atan();
    assert!(
        warnings[0].contains(&format!("{expected:.4} to {expected:.4} rad")),
        "{warnings:?}"
    );
}
