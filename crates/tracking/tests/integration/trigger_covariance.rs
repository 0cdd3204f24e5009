//! The noise-aware trigger of `kf-apet-mpc` on the Kalman filter's own covariance of its
//! estimate's deviation from the plan, against the false-alarm probability it is configured
//! with: on a known linear system with an exact model and Gaussian noise (fixed seed) the
//! share of checks that fire, per interval since the solve, is the configured 0.2 within a
//! binomial tolerance; with the earlier normalisation (the prediction noise and `R` estimated
//! from the spread of the poses it is given, the filtered ones) it is far off. On the same
//! system the estimator builds its input-offset disturbance model and refuses a zero horizon.

use faer::Mat;
use std::sync::Arc;
use tracking::event_trigger::{ApetConfig, ApetSchedule, PredictionNoise, TerminalRegion};
use tracking::kalman::{DisturbanceKind, EstimatorConfig, KalmanEstimator, TriggerCovariance};
use tracking::tracking_core::{
    Command, ControlContext, LiftedModel, LiftedState, MatrixModel, Pose, ReferenceSample,
    ScheduleContext, ScheduleDecision, SolveReason, SolveSchedule, StateEstimator, StoredPlan,
    Window,
};

const DT: f64 = 0.1;
/// Lateral, heading and yaw-rate dynamics of a car at 5 m/s, linearised on a straight line
/// along `x`: `z = (x, y, yaw, r)`, `u' = (v, delta)`.
const A: [[f64; 4]; 4] = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.5, 0.0],
    [0.0, 0.0, 1.0, 0.1],
    [0.0, 0.0, 0.0, 0.8],
];
const B: [[f64; 2]; 4] = [[DT, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.3]];
/// The model's one-step residual variances (`Q`, diagonal) and the sensor's standard
/// deviations (2 cm, 0.2 degrees).
const Q: [f64; 4] = [1e-6, 1e-6, 1e-7, 1e-5];
const SENSOR: [f64; 3] = [0.02, 0.02, 0.0035];
/// Steps of each plan; every interval `1..HORIZON` is checked.
const HORIZON: usize = 12;
const PLANS: usize = 1500;

/// The linear system as a lifted model: the lift of a window is its current pose with zero
/// yaw rate (history 0, world frame), and `Q` its one-step residual covariance.
fn linear_model() -> MatrixModel {
    let model = MatrixModel::linear(
        Mat::from_fn(4, 4, |i, j| A[i][j]),
        Mat::from_fn(4, 2, |i, j| B[i][j]),
        Mat::from_fn(3, 4, |i, j| if i == j { 1.0 } else { 0.0 }),
        DT,
        |window: Window<'_>| {
            let pose = window.current().ok_or("empty window")?;
            Ok(LiftedState {
                z: vec![pose[0], pose[1], pose[2], 0.0],
                frame: None,
            })
        },
    );
    MatrixModel {
        process_noise: Some(Mat::from_fn(4, 4, |i, j| if i == j { Q[i] } else { 0.0 })),
        ..model
    }
}

/// SplitMix64 and Box-Muller: a fixed, seeded Gaussian sequence.
struct Gaussian(u64);

impl Gaussian {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn sample(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

fn step_model(z: &[f64; 4], u: [f64; 2]) -> [f64; 4] {
    std::array::from_fn(|i| {
        (0..4).map(|j| A[i][j] * z[j]).sum::<f64>() + (0..2).map(|j| B[i][j] * u[j]).sum::<f64>()
    })
}

fn reference(k: usize) -> ReferenceSample {
    let t = k as f64 * DT;
    ReferenceSample {
        t,
        pose: Pose::new(5.0 * t, 0.0, 0.0),
        command: Command::new(5.0, 0.0),
        curvature: 0.0,
    }
}

/// The command at step `k`: the reference speed and a slow steering sine.
fn command(k: usize) -> Command {
    Command::new(5.0, 0.02 * (k as f64 * 0.07).sin())
}

/// Fires per interval `1..HORIZON` over `PLANS` plans, for the schedule on the filter's
/// covariance and for one on the earlier normalisation, both fed the filter's pose.
struct Shares {
    filter_covariance: Vec<f64>,
    spread: Vec<f64>,
}

fn false_alarm_shares(source: TriggerCovariance, process_noise: bool, seed: u64) -> Shares {
    let model: Arc<dyn LiftedModel> = Arc::new(linear_model());
    let config = EstimatorConfig {
        measurement_noise: Some(SENSOR),
        disturbance: DisturbanceKind::None,
        trigger_covariance: source,
        ..EstimatorConfig::default()
    };
    let mut estimator = KalmanEstimator::new(Arc::clone(&model), &config, HORIZON).unwrap();
    let trigger = ApetConfig {
        min_gap: 1,
        floor: HORIZON,
        ..ApetConfig::default()
    };
    let terminal = TerminalRegion {
        weight: [0.5; 3],
        radius: 0.05,
    };
    let mut calibrated = ApetSchedule::new(trigger, HORIZON, terminal).unwrap();
    let noise =
        PredictionNoise::from_model(&*model, None, Command::new(5.0, 0.0), HORIZON).unwrap();
    let mut spread =
        ApetSchedule::with_prediction_noise(trigger, HORIZON, terminal, noise).unwrap();
    let mut rng = Gaussian(seed);
    let mut truth = [0.0; 4];
    let mut previous = command(0);
    let mut k = 0;
    let mut fires = [vec![0usize; HORIZON], vec![0usize; HORIZON]];
    let mut plan: Option<StoredPlan> = None;
    let warm_up = 100;
    let mut plans = 0;
    while plans < PLANS {
        // The plant moves over k - 1 -> k (from the second step on) and is measured at k.
        if k > 0 {
            truth = step_model(&truth, [previous.v, previous.delta]);
            if process_noise {
                for (value, q) in truth.iter_mut().zip(Q) {
                    *value += q.sqrt() * rng.sample();
                }
            }
        }
        let measured: Vec<f64> = (0..3)
            .map(|i| truth[i] + SENSOR[i] * rng.sample())
            .collect();
        let outputs = [measured];
        let references: Vec<ReferenceSample> = (k..=k + HORIZON).map(reference).collect();
        let context = ControlContext {
            step: k,
            t: k as f64 * DT,
            window: Window {
                outputs: &outputs,
                inputs: &[],
            },
            reference: &references,
            disturbance: None,
            previous_command: previous,
        };
        estimator.update(&context).unwrap();
        let estimate = estimator.estimate().unwrap();
        let interval = plan.as_ref().map(|plan| k - plan.solved_at);
        for (index, schedule) in [&mut calibrated, &mut spread].into_iter().enumerate() {
            let decision = schedule.decide(&ScheduleContext {
                step: k,
                t: context.t,
                measured: Some(estimate.pose),
                reference: &references[0],
                plan: plan.as_ref(),
                deviation_covariance: if index == 0 {
                    estimate.deviation_covariance
                } else {
                    None
                },
            });
            if let (
                ScheduleDecision::Solve {
                    reason: SolveReason::Threshold,
                    ..
                },
                Some(interval),
            ) = (decision, interval)
            {
                fires[index][interval] += 1;
            }
        }
        // A new plan (the model's open-loop prediction from the estimate) when the last one
        // is used up; the checks in between never re-plan, so every interval is checked once
        // per plan and the plans are independent.
        if k >= warm_up && interval.is_none_or(|interval| interval >= HORIZON) {
            if plan.is_some() {
                plans += 1;
            }
            let mut z: [f64; 4] = estimate.lifted.z.clone().try_into().unwrap();
            let commands: Vec<Command> = (k..k + HORIZON).map(command).collect();
            let predicted = commands
                .iter()
                .map(|c| {
                    z = step_model(&z, [c.v, c.delta]);
                    Pose::new(z[0], z[1], z[2])
                })
                .collect();
            plan = Some(StoredPlan {
                solved_at: k,
                commands,
                predicted,
                reference: references.clone(),
            });
            estimator.plan_solved();
        }
        previous = command(k);
        k += 1;
    }
    let shares = |fires: &[usize]| -> Vec<f64> {
        fires[1..]
            .iter()
            .map(|&f| f as f64 / PLANS as f64)
            .collect()
    };
    Shares {
        filter_covariance: shares(&fires[0]),
        spread: shares(&fires[1]),
    }
}

/// Each interval's share is a binomial proportion over independent plans (the deviation
/// restarts at each plan and the innovations are white): standard deviation
/// `sqrt(0.2 0.8 / 1500) = 0.0103`; four of them, 0.041, is the tolerance.
const TOLERANCE: f64 = 0.041;

#[test]
fn the_filter_covariance_fires_at_the_configured_false_alarm_rate() {
    // The default source: the model exact, the sensor the only noise.
    let shares = false_alarm_shares(TriggerCovariance::Measurement, false, 7);
    for (i, share) in shares.filter_covariance.iter().enumerate() {
        assert!(
            (share - 0.2).abs() < TOLERANCE,
            "interval {}: {share} of the checks fired ({:?})",
            i + 1,
            shares.filter_covariance
        );
    }
    // The earlier normalisation on the same filtered poses: `R` from their spread is far too
    // small, so nearly every check fires (the bug of issue 12).
    let pooled = shares.spread.iter().sum::<f64>() / shares.spread.len() as f64;
    assert!(
        pooled > 0.6,
        "spread-based share {pooled} ({:?})",
        shares.spread
    );

    // The whole innovation with the process noise the model declares present.
    let shares = false_alarm_shares(TriggerCovariance::Innovation, true, 8);
    for (i, share) in shares.filter_covariance.iter().enumerate() {
        assert!(
            (share - 0.2).abs() < TOLERANCE,
            "innovation, interval {}: {share} ({:?})",
            i + 1,
            shares.filter_covariance
        );
    }
}

#[test]
fn the_input_offset_model_builds_and_a_zero_horizon_is_refused() {
    let model: Arc<dyn LiftedModel> = Arc::new(linear_model());
    let config = EstimatorConfig {
        disturbance: DisturbanceKind::InputOffsetAndLateralDrift,
        ..EstimatorConfig::default()
    };
    let estimator = KalmanEstimator::new(Arc::clone(&model), &config, HORIZON).expect("builds");
    // Two input offsets and the lateral drift, behind the four lifted coordinates.
    assert_eq!(estimator.filter().disturbance().len(), 3);
    match KalmanEstimator::new(model, &config, 0) {
        Err(tracking::TrackingError::Scenario { reason }) => {
            assert!(reason.contains("horizon"), "{reason}")
        }
        other => panic!("{:?}", other.map(|_| ())),
    }
}
