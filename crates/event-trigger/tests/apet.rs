//! Integration tests of APET-MPC with a hand-made planner whose plans and predictions are
//! known, driven by hand-made measured sequences.

use event_trigger::{
    ApetConfig, ApetMpc, ApetSchedule, DeviationMeasure, HorizonPolicy, MeasurementNoise,
    PredictionNoise, TerminalRegion, ThresholdRule, TriggerError, TriggerThreshold, apet_mpc,
    apet_mpc_with_noise, chi_square_quantile, cost_decrease, fit_error_growth, measurement_block,
    normalised_deviation, path_frame_deviation, prediction_error_curves,
};
use proptest::prelude::*;
use std::collections::HashSet;
use std::time::Duration;
use tracking_core::CoreError;
use tracking_core::{
    Command, ControlContext, ControlOutput, Controller, DynError, Fallback, FallbackCause,
    InputBounds, Model, Plan, PlanRequest, PlanStatus, Planner, Pose, Run, SolveFailure,
    SolveReason, Window,
};

mod support;
use support::{STEP_LENGTH, TERMINAL, TruthPlanner, reference_from};

/// A planner whose plan from pose `p` predicts a straight run along +x,
/// `y*(k + i) = p + (i STEP_LENGTH, 0, 0)`, with commands `(5, 0.01 i + 0.1 j)` for solve `j`
/// (or a steering of 0.7 rad, outside the bounds, when `out_of_bounds`), and costs taken from
/// `costs` in turn. Solves whose index is in `fail` return an error.
struct MockPlanner {
    fail: HashSet<usize>,
    costs: Vec<f64>,
    out_of_bounds: bool,
    solves: usize,
    requests: Vec<(usize, Option<Vec<f64>>)>,
    max_horizon: usize,
}

impl MockPlanner {
    fn new() -> Self {
        Self {
            fail: HashSet::new(),
            costs: vec![1.0],
            out_of_bounds: false,
            solves: 0,
            requests: Vec::new(),
            max_horizon: 30,
        }
    }

    /// The planner with `N_0 = max_horizon`.
    fn with_max_horizon(self, max_horizon: usize) -> Self {
        Self {
            max_horizon,
            ..self
        }
    }
}

impl Planner for MockPlanner {
    fn max_horizon(&self) -> usize {
        self.max_horizon
    }
    fn bounds(&self) -> InputBounds {
        InputBounds::default()
    }
    fn plan(&mut self, request: &PlanRequest<'_>) -> Result<Plan, DynError> {
        let index = self.solves;
        self.solves += 1;
        self.requests
            .push((request.horizon, request.disturbance.map(<[f64]>::to_vec)));
        if self.fail.contains(&index) {
            return Err(format!("mock failure at solve {index}").into());
        }
        let pose = request
            .window
            .current()
            .and_then(Pose::from_slice)
            .ok_or("no pose")?;
        let commands = (0..request.horizon)
            .map(|i| {
                if self.out_of_bounds {
                    Command::new(5.0, 0.7)
                } else {
                    Command::new(5.0, 0.01 * i as f64 + 0.1 * index as f64)
                }
            })
            .collect();
        let predicted = (1..=request.horizon)
            .map(|i| Pose::new(pose.x + i as f64 * STEP_LENGTH, pose.y, pose.yaw))
            .collect();
        Ok(Plan {
            commands,
            predicted,
            cost: self.costs[index % self.costs.len()],
            status: PlanStatus::Solved,
            method: tracking_core::SolveMethod::ActiveSet { iterations: 7 },
            solve_time: Duration::from_micros(10),
        })
    }
}

/// Drives `controller` for `steps` steps; the measured pose at step `k` is on the reference
/// shifted sideways by `offset(k)`. Returns the outputs.
fn drive(
    controller: &mut impl Controller,
    steps: usize,
    offset: impl Fn(usize) -> f64,
    disturbance: Option<&[f64]>,
) -> Vec<ControlOutput> {
    drive_poses(
        controller,
        steps,
        |k| [k as f64 * STEP_LENGTH, offset(k), 0.0],
        disturbance,
    )
}

/// Drives `controller` with the measured pose `pose(k)` and the disturbance estimate
/// `disturbance` at every step. Returns the outputs.
fn drive_poses(
    controller: &mut impl Controller,
    steps: usize,
    mut pose: impl FnMut(usize) -> [f64; 3],
    disturbance: Option<&[f64]>,
) -> Vec<ControlOutput> {
    let mut previous = Command::new(5.0, 0.0);
    (0..steps)
        .map(|k| {
            let window_outputs = vec![pose(k).to_vec()];
            let reference = reference_from(k, 31);
            let context = ControlContext {
                step: k,
                t: k as f64 * 0.1,
                window: Window {
                    outputs: &window_outputs,
                    inputs: &[],
                },
                reference: &reference,
                disturbance,
                previous_command: previous,
            };
            let output = controller.control(&context);
            previous = output.command;
            output
        })
        .collect()
}

fn solve_steps(outputs: &[ControlOutput]) -> Vec<usize> {
    outputs
        .iter()
        .enumerate()
        .filter(|(_, o)| o.solve.is_some())
        .map(|(k, _)| k)
        .collect()
}

fn config(lipschitz: f64, epsilon_bar: f64, min_gap: usize, floor: usize) -> ApetConfig {
    ApetConfig {
        threshold: ThresholdRule::Lipschitz(TriggerThreshold {
            lipschitz,
            epsilon_bar,
        }),
        deviation: DeviationMeasure::path_frame(),
        min_gap,
        floor,
        ..ApetConfig::default()
    }
}

/// APET-MPC over `planner` with `config` and the paper's terminal region, on windows of the
/// current pose alone.
fn apet_over(planner: MockPlanner, config: ApetConfig) -> ApetMpc<MockPlanner> {
    apet_mpc(planner, config, TERMINAL, 0).unwrap()
}

/// [`apet_over`] with a fresh [`MockPlanner`] of `N_0 = max_horizon`.
fn mock_apet(max_horizon: usize, config: ApetConfig) -> ApetMpc<MockPlanner> {
    apet_over(MockPlanner::new().with_max_horizon(max_horizon), config)
}

/// The horizon of every solve in the trigger log.
fn solve_horizons(apet: &ApetMpc<MockPlanner>) -> Vec<usize> {
    apet.schedule()
        .triggers()
        .iter()
        .map(|r| r.horizon)
        .collect()
}

/// Whether every solve after the first in the trigger log was made for `reason`.
fn later_solves_are_all(apet: &ApetMpc<MockPlanner>, reason: SolveReason) -> bool {
    apet.schedule().triggers()[1..]
        .iter()
        .all(|r| r.reason == reason)
}

#[test]
fn threshold_crossing_fires_at_the_right_step() {
    // L_f = 1, eps = 0.01: threshold 0.05 at T = 5, 0.06 at T = 6.
    let mut apet = mock_apet(20, config(1.0, 0.01, 2, 5));
    let offset = |k: usize| match k {
        0..=4 => 0.0,
        5 => 0.049,
        _ => 0.065,
    };
    let outputs = drive(&mut apet, 12, offset, None);
    assert_eq!(solve_steps(&outputs), vec![0, 6]);
    let record = &apet.schedule().triggers()[1];
    assert_eq!(record.reason, SolveReason::Threshold);
    assert_eq!(record.interval, Some(6));
    assert!((record.deviation.unwrap() - 0.065).abs() < 1e-12);
    assert!((record.threshold.unwrap() - 0.06).abs() < 1e-12);
    // Stored prediction on the reference from step 1 (N_hat = 1): L = min(T - 1, N - 1) = 5.
    assert_eq!(record.n_hat, Some(1));
    assert_eq!(record.horizon, 15);
    // Between solves the stored plan's inputs are applied in order.
    for (k, output) in outputs.iter().enumerate().take(6) {
        assert!(
            (output.command.delta - 0.01 * k as f64).abs() < 1e-12,
            "step {k}"
        );
        assert_eq!(output.horizon, 20);
    }
    assert_eq!(
        outputs[0].solve.as_ref().unwrap().reason,
        SolveReason::Initial
    );
}

#[test]
fn lipschitz_above_one_raises_the_threshold() {
    // A constant 0.035 m offset from step 3: T eps = 0.03 fires at T = 3 for L_f = 1, while
    // (1.5^T - 1) / 0.5 eps is 0.0475 at T = 3 and grows, so L_f = 1.5 never fires.
    let offset = |k: usize| if k >= 3 { 0.035 } else { 0.0 };
    let mut unit = mock_apet(20, config(1.0, 0.01, 2, 5));
    assert_eq!(solve_steps(&drive(&mut unit, 10, offset, None)), vec![0, 3]);
    let mut growing = mock_apet(20, config(1.5, 0.01, 2, 5));
    let outputs = drive(&mut growing, 21, offset, None);
    assert_eq!(solve_steps(&outputs), vec![0, 20]);
    assert_eq!(
        growing.schedule().triggers()[1].reason,
        SolveReason::PlanExhausted
    );
}

#[test]
fn plan_exhaustion_forces_a_solve() {
    let mut apet = mock_apet(6, config(1.0, 0.01, 2, 5));
    let outputs = drive(&mut apet, 17, |_| 0.0, None);
    // N = 6, then L = min(T - 1, N - N_hat) = 5 -> 1, floored to 5; then every 5 steps.
    assert_eq!(solve_steps(&outputs), vec![0, 6, 11, 16]);
    assert_eq!(solve_horizons(&apet), vec![6, 5, 5, 5]);
    assert!(later_solves_are_all(&apet, SolveReason::PlanExhausted));
}

#[test]
fn minimum_gap_holds_under_a_huge_deviation() {
    let mut apet = mock_apet(20, config(1.0, 1e-4, 4, 5));
    let outputs = drive(&mut apet, 13, |k| 10.0 * k as f64, None);
    assert_eq!(solve_steps(&outputs), vec![0, 4, 8, 12]);
    assert!(later_solves_are_all(&apet, SolveReason::Threshold));
}

#[test]
fn horizon_shrinks_to_the_floor_and_grows_back() {
    let mut apet = mock_apet(20, config(1.0, 0.01, 4, 5));
    // On the path until step 21, then pushed 0.5 m out of the terminal region.
    let outputs = drive(&mut apet, 26, |k| if k >= 22 { 0.5 } else { 0.0 }, None);
    assert_eq!(solve_steps(&outputs), vec![0, 20, 24]);
    let records = apet.schedule().triggers();
    assert_eq!(records[1].horizon, 5, "shrunk to the floor at exhaustion");
    assert_eq!(records[2].reason, SolveReason::Threshold);
    assert_eq!(records[2].horizon, 20, "grown back to N0");
    assert_eq!(outputs[25].horizon, 20);
}

#[test]
fn without_regrowth_the_horizon_only_shrinks() {
    // The same run as `horizon_shrinks_to_the_floor_and_grows_back`, with the paper's rule.
    let without_regrowth = ApetConfig {
        regrowth: false,
        ..config(1.0, 0.01, 4, 5)
    };
    let mut apet = mock_apet(20, without_regrowth);
    let outputs = drive(&mut apet, 26, |k| if k >= 22 { 0.5 } else { 0.0 }, None);
    assert_eq!(solve_steps(&outputs), vec![0, 20, 24]);
    let horizons = solve_horizons(&apet);
    assert_eq!(
        horizons,
        vec![20, 5, 5],
        "pushed out, the horizon stays at 5"
    );
    assert!(
        horizons.windows(2).all(|w| w[1] <= w[0]),
        "eq. (39): N_(j+1) <= N_j"
    );
    // A failed solve keeps its horizon instead of growing it.
    let mut planner = MockPlanner::new().with_max_horizon(20);
    planner.fail.insert(1);
    let mut failing = apet_over(planner, without_regrowth);
    drive(&mut failing, 26, |_| 0.0, None);
    let horizons = solve_horizons(&failing);
    assert!(horizons.len() >= 3, "{horizons:?}");
    assert_eq!(horizons[2], horizons[1], "{horizons:?}");
    assert!(horizons.windows(2).all(|w| w[1] <= w[0]), "{horizons:?}");
}

#[test]
fn failing_planner_uses_the_stored_plan_then_the_local_law() {
    let mut planner = MockPlanner::new();
    planner.fail = (1..=4).collect();
    planner.out_of_bounds = true;
    let mut apet = apet_over(planner.with_max_horizon(6), config(1.0, 0.01, 2, 5));
    let bounds = InputBounds::default();
    let outputs = drive(&mut apet, 9, |k| if k >= 3 { 0.5 } else { 0.0 }, None);
    // Solve 0 at step 0; threshold at 3, 4, 5 fails; exhausted at 6 fails; retry at 7 works.
    assert_eq!(solve_steps(&outputs), vec![0, 3, 4, 5, 6, 7]);
    for k in 3..=5 {
        let fallback = outputs[k].fallback.as_ref().unwrap();
        assert!(
            matches!(fallback, Fallback::StoredPlan { step, .. } if *step == k),
            "step {k}: {fallback}"
        );
        // The stored plan's (out-of-bounds) steering, saturated.
        assert!((outputs[k].command.delta - bounds.delta_max).abs() < 1e-12);
    }
    assert!(matches!(
        outputs[6].fallback,
        Some(Fallback::LocalLaw {
            cause: FallbackCause::SolveFailed(SolveFailure::Planner(_))
        })
    ));
    assert!(outputs[6].solve.as_ref().unwrap().outcome.is_err());
    assert!(outputs[7].fallback.is_none());
    assert_eq!(
        apet.schedule().triggers()[5].outcome,
        Ok(PlanStatus::Solved)
    );
    for output in &outputs {
        assert!(
            bounds.contains(output.command, 1e-12),
            "{:?}",
            output.command
        );
    }
}

#[test]
fn disturbance_reaches_the_plan_request_and_reset_clears_the_log() {
    let mut apet = mock_apet(20, ApetConfig::default());
    let d_hat = [0.01, -0.02, 0.001];
    drive(&mut apet, 3, |_| 0.0, Some(&d_hat));
    assert_eq!(apet.planner().requests[0].1.as_deref(), Some(&d_hat[..]));
    assert_eq!(apet.schedule().triggers().len(), 1);
    apet.reset();
    assert!(apet.schedule().triggers().is_empty());
    assert_eq!(apet.horizon(), 0);
    drive(&mut apet, 1, |_| 0.0, None);
    assert_eq!(apet.schedule().triggers()[0].reason, SolveReason::Initial);
}

#[test]
fn cost_decrease_is_counted_over_the_log() {
    let mut planner = MockPlanner::new();
    planner.costs = vec![10.0, 8.0, 9.0, 3.0];
    let mut apet = apet_over(planner.with_max_horizon(5), config(1.0, 0.01, 2, 5));
    drive(&mut apet, 16, |_| 0.0, None);
    assert_eq!(apet.schedule().triggers().len(), 4);
    let count = cost_decrease(apet.schedule().triggers());
    assert_eq!((count.pairs, count.decreases), (3, 2));
}

#[test]
fn bad_configurations_are_typed_errors() {
    let floor_above_n0 = config(1.0, 0.01, 4, 25);
    assert!(matches!(
        apet_mpc(
            MockPlanner::new().with_max_horizon(20),
            floor_above_n0,
            TERMINAL,
            0
        ),
        Err(TriggerError::Core(CoreError::InvalidParameter {
            name: "floor",
            ..
        }))
    ));
    // A floor of 0 is named as the floor, not as the gap it leaves no room for.
    let no_floor = config(1.0, 0.01, 3, 0);
    assert!(matches!(
        no_floor.validate(),
        Err(TriggerError::Core(CoreError::InvalidParameter {
            name: "floor",
            ..
        }))
    ));
    let gap_above_floor = config(1.0, 0.01, 6, 5);
    assert!(matches!(
        apet_mpc(MockPlanner::new(), gap_above_floor, TERMINAL, 0),
        Err(TriggerError::Core(CoreError::InvalidParameter {
            name: "sigma",
            ..
        }))
    ));
    let no_region = TerminalRegion {
        radius: 0.0,
        ..TERMINAL
    };
    assert!(matches!(
        apet_mpc(MockPlanner::new(), ApetConfig::default(), no_region, 0),
        Err(TriggerError::Core(CoreError::InvalidParameter {
            name: "terminal radius lambda",
            ..
        }))
    ));
    let bad_epsilon = config(1.0, -0.01, 4, 5);
    assert!(matches!(
        apet_mpc(MockPlanner::new(), bad_epsilon, TERMINAL, 0),
        Err(TriggerError::Core(CoreError::InvalidParameter {
            name: "epsilon_bar",
            ..
        }))
    ));
    assert!(ApetConfig::paper().validate().is_ok());
    assert_eq!(ApetConfig::paper().floor, 5);
    // A planner horizon of 0 is named as such, not as the floor above it.
    match ApetSchedule::new(ApetConfig::default(), 0, TERMINAL) {
        Err(TriggerError::Core(CoreError::InvalidParameter { name, value, .. })) => {
            assert_eq!((name, value), ("initial", 0.0));
        }
        other => panic!("{other:?}"),
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]
    #[test]
    fn horizon_update_keeps_eq_39_and_the_floor(
        floor in 1usize..10,
        extra in 0usize..15,
        interval_seed in 0usize..100,
        errors in proptest::collection::vec(proptest::array::uniform3(-0.2f64..0.2), 25),
        measured in proptest::array::uniform3(-0.2f64..0.2),
    ) {
        let policy = HorizonPolicy { initial: floor + 10, floor, terminal: TERMINAL, growth_step: 20 };
        let current = floor + extra.min(10);
        let interval = 1 + interval_seed % current;
        let update = policy.next(current, interval, &errors[..current], measured);
        prop_assert!(update.horizon >= floor && update.horizon <= policy.initial);
        // Lower half of eq. (39): k_j + N_j < k_{j+1} + N_{j+1}.
        prop_assert!(interval + update.horizon > current);
        if !update.grew {
            // Upper half: N_{j+1} <= N_j, and L of eq. (38).
            prop_assert!(update.horizon <= current);
            if let Some(n_hat) = update.n_hat {
                let shrink = (interval - 1).min(current - n_hat);
                prop_assert_eq!(update.horizon, (current - shrink).max(floor));
            }
        }
    }
}

/// A model that predicts a straight run along +x 2 % slower than the truth.
struct SlowModel;

impl Model for SlowModel {
    fn sample_time(&self) -> f64 {
        0.1
    }
    fn output_dim(&self) -> usize {
        3
    }
    fn input_dim(&self) -> usize {
        2
    }
    fn history(&self) -> usize {
        0
    }
    fn predict(&self, window: Window<'_>, inputs: &[Vec<f64>]) -> Result<Vec<Vec<f64>>, DynError> {
        let pose = window.current().ok_or("empty window")?;
        Ok((1..=inputs.len())
            .map(|h| vec![pose[0] + 0.98 * STEP_LENGTH * h as f64, pose[1], pose[2]])
            .collect())
    }
}

#[test]
fn error_growth_of_a_model_with_a_speed_error_is_linear() {
    let run = Run {
        dt: 0.1,
        outputs: (0..=40)
            .map(|k| vec![k as f64 * STEP_LENGTH, 0.0, 0.0])
            .collect(),
        inputs: vec![vec![5.0, 0.0]; 40],
    };
    let curves =
        prediction_error_curves(&SlowModel, &[run], 10, 3, &DeviationMeasure::Euclidean).unwrap();
    // Starts 0, 3, ..., 30: eleven sequences of ten errors 0.01 h.
    assert_eq!(curves.len(), 11);
    assert!((curves[0][9] - 0.1).abs() < 1e-12);
    let fit = fit_error_growth(&curves, 0.5).unwrap();
    assert!((fit.threshold.lipschitz - 1.0).abs() < 1e-4, "{fit:?}");
    assert!((fit.threshold.epsilon_bar - 0.01).abs() < 1e-5, "{fit:?}");
    // Longitudinal error only: the path-frame measure sees none.
    let lateral = prediction_error_curves(
        &SlowModel,
        &curves_run(),
        5,
        5,
        &DeviationMeasure::path_frame(),
    )
    .unwrap();
    assert!(lateral.iter().flatten().all(|e| e.abs() < 1e-12));
}

fn curves_run() -> Vec<Run> {
    vec![Run {
        dt: 0.1,
        outputs: (0..=10)
            .map(|k| vec![k as f64 * STEP_LENGTH, 0.0, 0.0])
            .collect(),
        inputs: vec![vec![5.0, 0.0]; 10],
    }]
}

#[test]
fn public_types_can_cross_threads() {
    fn send_sync<T: Send + Sync>() {}
    fn send<T: Send>() {}
    send_sync::<ApetConfig>();
    send_sync::<event_trigger::TriggerRecord>();
    send_sync::<TriggerError>();
    send::<ApetMpc<MockPlanner>>();
    send::<ApetMpc<Box<dyn tracking_core::Planner>>>();
}

/// Standard normal samples from a fixed-seed 64-bit LCG and the Box-Muller transform.
struct Gaussian(u64);

impl Gaussian {
    fn uniform(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn sample(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }
}

/// Checks and fires of the threshold over a trigger log: a plan that fired at interval `T`
/// was checked at `sigma..=T`, one that was used up at `T` at `sigma..T`.
fn checks_and_fires(apet: &ApetMpc<TruthPlanner>, sigma: usize) -> (usize, usize) {
    let (mut checks, mut fires) = (0, 0);
    for record in apet.schedule().triggers() {
        match (record.reason, record.interval) {
            (SolveReason::Threshold, Some(interval)) => {
                checks += interval + 1 - sigma;
                fires += 1;
            }
            (SolveReason::PlanExhausted, Some(interval)) => checks += interval - sigma,
            _ => {}
        }
    }
    (checks, fires)
}

/// The noise-aware trigger over `planner` (20 steps) taking the stored prediction as exact:
/// the deviation's covariance is the measurement noise of the checked step alone, `R`. Over
/// the [`TruthPlanner`], whose prediction has no error, the deviation is that noise.
fn noise_only_trigger<P: Planner>(
    planner: P,
    false_alarm: f64,
    noise: MeasurementNoise,
) -> ApetMpc<P> {
    let config = ApetConfig {
        threshold: ThresholdRule::ChiSquare { false_alarm },
        measurement_noise: noise,
        ..ApetConfig::default()
    };
    let only_the_checked_measurement = PredictionNoise::new(
        vec![[0.0; 9]; 20],
        vec![measurement_block(0); 20],
        vec![measurement_block(2); 20],
    )
    .unwrap();
    apet_mpc_with_noise(planner, config, TERMINAL, 0, only_the_checked_measurement).unwrap()
}

#[test]
fn the_normalised_deviation_of_gaussian_noise_exceeds_the_quantile_at_rate_alpha() {
    // A 3 x 3 world-frame covariance with cross terms, projected on a path at 30 degrees:
    // e' S^-1 e is chi-square with 2 degrees of freedom, so P(> chi2_2(1 - alpha)) = alpha.
    let factor = [[0.02, 0.0, 0.0], [0.01, 0.015, 0.0], [0.002, -0.001, 0.004]];
    let mut covariance = [0.0; 9];
    for r in 0..3 {
        for c in 0..3 {
            covariance[3 * r + c] = (0..3).map(|p| factor[r][p] * factor[c][p]).sum();
        }
    }
    let mut gaussian = Gaussian(7);
    let samples = 200_000;
    for alpha in [0.1, 0.01] {
        let quantile = chi_square_quantile(2, alpha).unwrap();
        let mut exceed = 0;
        for _ in 0..samples {
            let z = [gaussian.sample(), gaussian.sample(), gaussian.sample()];
            let mut d = [0.0; 3];
            for r in 0..3 {
                d[r] = (0..3).map(|p| factor[r][p] * z[p]).sum();
            }
            let (e, s) = path_frame_deviation(d, &covariance, std::f64::consts::FRAC_PI_6, 0.0);
            if normalised_deviation(&e, &s).unwrap() > quantile {
                exceed += 1;
            }
        }
        let rate = exceed as f64 / samples as f64;
        let binomial = (alpha * (1.0 - alpha) / samples as f64).sqrt();
        assert!(
            (rate - alpha).abs() < 4.0 * binomial,
            "alpha {alpha}: rate {rate}"
        );
    }
}

#[test]
fn noise_alone_fires_a_check_with_probability_alpha() {
    let (position, heading) = (0.02, 0.003);
    let sigma = ApetConfig::default().min_gap;
    for noise in [
        MeasurementNoise::Fixed { position, heading },
        MeasurementNoise::Estimated,
    ] {
        let alpha = 0.05;
        let mut apet = noise_only_trigger(TruthPlanner, alpha, noise);
        let mut gaussian = Gaussian(11);
        let noisy_pose = |k: usize| {
            [
                k as f64 * STEP_LENGTH + position * gaussian.sample(),
                position * gaussian.sample(),
                heading * gaussian.sample(),
            ]
        };
        drive_poses(&mut apet, 20_000, noisy_pose, None);
        let (checks, fires) = checks_and_fires(&apet, sigma);
        let rate = fires as f64 / checks as f64;
        let binomial = (alpha * (1.0 - alpha) / checks as f64).sqrt();
        // Known noise: the closed form to 4 binomial standard deviations. Estimated noise: the
        // median-based spread over 50 steps is itself uncertain by about 10 %, which moves
        // the rate by a few tenths of alpha.
        let tolerance = match noise {
            MeasurementNoise::Fixed { .. } => 4.0 * binomial,
            MeasurementNoise::Estimated => 0.4 * alpha,
        };
        assert!(
            (rate - alpha).abs() < tolerance,
            "{noise:?}: rate {rate} over {checks} checks"
        );
    }
}

#[test]
fn a_lateral_drift_fires_after_the_closed_form_number_of_steps() {
    // Noiseless measurements drifting sideways at w = 0.01 m per step; R assumed 2 cm. The
    // deviation after j steps of a plan is w j, so the first check that fires is the first
    // j >= sigma with (w j)^2 / sigma_p^2 >= chi2_2(1 - alpha) = -2 ln(alpha).
    let (drift, position, alpha) = (0.01, 0.02, 0.01);
    let noise = MeasurementNoise::Fixed {
        position,
        heading: 0.003,
    };
    let mut apet = noise_only_trigger(TruthPlanner, alpha, noise);
    let expected = ((position * (-2.0 * f64::ln(alpha)).sqrt() / drift).ceil() as usize)
        .max(ApetConfig::default().min_gap);
    assert_eq!(expected, 7);
    // The truth planner predicts y = 0, so after a solve at k_j the deviation at k is w k:
    // plans drift from the solve on only when the measured y is carried, so use the mock
    // planner that starts from the measured pose.
    let mut from_measured =
        noise_only_trigger(MockPlanner::new().with_max_horizon(20), alpha, noise);
    let outputs = drive(&mut from_measured, 40, |k| drift * k as f64, None);
    assert_eq!(solve_steps(&outputs), vec![0, 7, 14, 21, 28, 35]);
    let record = &from_measured.schedule().triggers()[1];
    assert_eq!(record.reason, SolveReason::Threshold);
    let statistic = (drift * 7.0 / position).powi(2);
    assert!((record.deviation.unwrap() - statistic).abs() < 1e-6 * statistic);
    // Against the truth planner the deviation is the offset itself, w k: the first check
    // at or after k = 7 fires.
    let sigma = ApetConfig::default().min_gap;
    let drifting = |k: usize| [k as f64 * STEP_LENGTH, drift * k as f64, 0.0];
    let outputs = drive_poses(&mut apet, 7 + sigma + 1, drifting, None);
    assert_eq!(solve_steps(&outputs), vec![0, 7, 7 + sigma]);
}

#[test]
fn an_exact_model_without_noise_solves_only_when_the_plan_is_used_up() {
    // Noiseless poses on the path and a planner whose prediction is exact: the deviation is
    // zero at every check, so with the noise estimated (it is zero) or given, no threshold
    // solve may fire; every solve after the first is a used-up plan, at the end of its horizon.
    for noise in [
        MeasurementNoise::Estimated,
        MeasurementNoise::Fixed {
            position: 0.02,
            heading: 0.003,
        },
    ] {
        let mut apet = noise_only_trigger(TruthPlanner, 0.2, noise);
        drive_poses(&mut apet, 300, |k| [k as f64 * STEP_LENGTH, 0.0, 0.0], None);
        let triggers = apet.schedule().triggers();
        assert!(
            triggers.len() >= 300 / 20,
            "{noise:?}: {} solves",
            triggers.len()
        );
        assert_eq!(triggers[0].reason, SolveReason::Initial);
        for pair in triggers.windows(2) {
            let (plan, next) = (&pair[0], &pair[1]);
            assert_eq!(
                next.reason,
                SolveReason::PlanExhausted,
                "{noise:?}: {next:?}"
            );
            assert_eq!(next.step - plan.step, plan.horizon, "{noise:?}: {next:?}");
        }
    }
}

#[test]
fn the_deviation_and_threshold_kinds_must_match() {
    let mixed = ApetConfig {
        deviation: DeviationMeasure::Euclidean,
        ..ApetConfig::default()
    };
    assert!(matches!(
        mixed.validate(),
        Err(TriggerError::Mismatch {
            deviation: "a metric",
            threshold: "chi_square"
        })
    ));
    let other = ApetConfig {
        threshold: ThresholdRule::Lipschitz(TriggerThreshold::default()),
        ..ApetConfig::default()
    };
    assert!(matches!(
        other.validate(),
        Err(TriggerError::Mismatch { .. })
    ));
    let bad_alpha = ApetConfig {
        threshold: ThresholdRule::ChiSquare { false_alarm: 1.5 },
        ..ApetConfig::default()
    };
    assert!(bad_alpha.validate().is_err());
    assert!(ApetConfig::default().validate().is_ok());
    assert!(
        ApetConfig::default()
            .with_paper_trigger()
            .validate()
            .is_ok()
    );
}
