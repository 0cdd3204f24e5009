//! What one `kf-*` control step's estimator costs: `KalmanEstimator::update` (the filter's
//! predict and update, the frame change of the posterior, the published estimate) on the
//! shipped control model (`fixtures/models/control_car.bin`, 40 lifted coordinates and 3
//! disturbance channels), replaying the measured poses and commands of one `kf-mpc` run of
//! `double_shift_disturbed` (301 steps), so that the filter follows the trajectory it follows
//! in the reproduction.
//!
//! `cargo bench -p tracking --bench kf_step` runs criterion on one step (the replay wraps
//! around, restarting the estimator) and then prints the per-step median, p99 and maximum of
//! `KF_STEP_PASSES` (default 20) timed passes over the run. With `KF_STEP_ONLY_PASSES=1` only
//! the timed passes run (no criterion): the form to run under
//! `valgrind --tool=callgrind --toggle-collect='*KalmanEstimator*as*StateEstimator*update*'`,
//! whose instruction count divided by `300 * passes` is the instructions per step.

use criterion::Criterion;
use std::hint::black_box;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tracking::kalman::KalmanEstimator;
use tracking::koopman_edmd::KoopmanModel;
use tracking::tracking_core::{
    Command, ControlContext, LiftedModel, Pose, StateEstimator, Window, unwrap_angle,
};
use tracking::{ControllerKind, Scenario, run_scenario};

/// The recorded run: the padded history and the measured poses (yaw continuous), the commands
/// applied.
struct Replay {
    scenario: Scenario,
    model: Arc<dyn LiftedModel>,
    outputs: Vec<Vec<f64>>,
    inputs: Vec<Vec<f64>>,
    commands: Vec<Command>,
    pad: usize,
}

impl Replay {
    fn record() -> Self {
        let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");
        let bytes = std::fs::read(format!("{root}/fixtures/models/control_car.bin"))
            .expect("committed control model");
        let model: Arc<dyn LiftedModel> =
            Arc::new(KoopmanModel::from_bytes(&bytes).expect("valid model file"));
        let path = format!("{root}/fixtures/scenarios/double_shift_disturbed.toml");
        let scenario = Scenario::from_file(std::path::Path::new(&path)).expect("shipped scenario");
        let kind = ControllerKind::by_name("kf-mpc").expect("registered");
        let log = run_scenario(&scenario, kind, &scenario.controller, Arc::clone(&model))
            .expect("scenario runs");
        let pad = model.history();
        let start = scenario.initial_pose();
        let speed = scenario.initial_speed();
        let dt = log.control_dt;
        let (sin, cos) = start.yaw.sin_cos();
        let mut outputs: Vec<Vec<f64>> = (0..pad)
            .map(|i| {
                let back = (pad - i) as f64 * dt * speed;
                vec![start.x - back * cos, start.y - back * sin, start.yaw]
            })
            .collect();
        let mut inputs: Vec<Vec<f64>> = (0..pad)
            .map(|_| Command::new(speed, 0.0).to_vec())
            .collect();
        let mut last_yaw = start.yaw;
        for record in &log.records {
            let yaw = unwrap_angle(last_yaw, record.measured.yaw);
            last_yaw = yaw;
            outputs.push(vec![record.measured.x, record.measured.y, yaw]);
            inputs.push(record.command.to_vec());
        }
        let commands = log.records.iter().map(|r| r.command).collect();
        Self {
            scenario,
            model,
            outputs,
            inputs,
            commands,
            pad,
        }
    }

    fn steps(&self) -> usize {
        self.commands.len()
    }

    fn estimator(&self) -> KalmanEstimator {
        let config = &self.scenario.controller;
        KalmanEstimator::new(
            Arc::clone(&self.model),
            &config.estimator,
            config.mpc.max_horizon,
        )
        .expect("estimator")
        .without_deviation_covariance()
    }

    /// The context of step `k`: the window ending at its measured pose, the command applied
    /// over the step before.
    fn context(&self, k: usize) -> ControlContext<'_> {
        let current = self.pad + k;
        ControlContext {
            step: k,
            t: k as f64 * 0.1,
            window: Window {
                outputs: &self.outputs[current - self.pad..=current],
                inputs: &self.inputs[current - self.pad..current],
            },
            reference: &[],
            disturbance: None,
            previous_command: if k == 0 {
                Command::new(self.scenario.initial_speed(), 0.0)
            } else {
                self.commands[k - 1]
            },
        }
    }
}

/// Per-step wall times of `passes` passes (the first step of each, the lift, left out).
fn timed_passes(replay: &Replay, passes: usize) -> Vec<Duration> {
    let mut estimator = replay.estimator();
    let mut times = Vec::with_capacity(passes * replay.steps());
    for _ in 0..passes {
        estimator.reset();
        estimator.update(&replay.context(0)).expect("first step");
        for k in 1..replay.steps() {
            let context = replay.context(k);
            let start = Instant::now();
            estimator.update(black_box(&context)).expect("kf step");
            times.push(start.elapsed());
            black_box(estimator.estimate());
        }
    }
    times
}

fn quantile(sorted: &[Duration], q: f64) -> Duration {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// The structure the step's products can use: the non-zero entries of the shipped `A`, and of
/// the frame map's Jacobian for a generic motion.
fn print_structure(model: &dyn LiftedModel) {
    let system = tracking::lifted_estimator::LiftedSystem::from_model(model);
    let n = system.state_dim();
    let nonzero = |m: &faer::Mat<f64>| {
        (0..m.ncols())
            .map(|j| m.col_as_slice(j).iter().filter(|v| **v != 0.0).count())
            .sum::<usize>()
    };
    let mut jacobian = faer::Mat::<f64>::zeros(n, n);
    if let Ok(Some(map)) = model.frame_map() {
        map.jacobian_into(Pose::new(0.3, -0.1, 0.2), jacobian.as_mut())
            .expect("jacobian");
    }
    println!(
        "shipped model: n = {n}, A has {} of {} entries non-zero, {} bilinear terms; the frame map's Jacobian {} non-zero",
        nonzero(&system.a),
        n * n,
        system.bilinear.len(),
        nonzero(&jacobian),
    );
}

fn main() {
    let replay = Replay::record();
    print_structure(&*replay.model);
    let passes: usize = std::env::var("KF_STEP_PASSES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20);
    if std::env::var_os("KF_STEP_ONLY_PASSES").is_none() {
        let mut criterion = Criterion::default().configure_from_args();
        let mut estimator = replay.estimator();
        let mut k = 0;
        criterion.bench_function("kf_step/double_shift_disturbed", |b| {
            b.iter(|| {
                if k == 0 {
                    estimator.reset();
                }
                estimator.update(&replay.context(k)).expect("kf step");
                k = (k + 1) % replay.steps();
                black_box(estimator.estimate());
            });
        });
        criterion.final_summary();
    }
    let mut times = timed_passes(&replay, passes);
    times.sort();
    let mean = times.iter().sum::<Duration>() / times.len() as u32;
    println!(
        "kf step over {passes} passes of {} steps: mean {:.1} us, median {:.1} us, p99 {:.1} us, max {:.1} us",
        replay.steps() - 1,
        mean.as_secs_f64() * 1e6,
        quantile(&times, 0.5).as_secs_f64() * 1e6,
        quantile(&times, 0.99).as_secs_f64() * 1e6,
        times.last().expect("steps").as_secs_f64() * 1e6,
    );
}
