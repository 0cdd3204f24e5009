//! Integration tests of APET-MPC with a hand-made planner whose plans and predictions are
//! known, driven by hand-made measured sequences.

use event_trigger::{
    ApetConfig, ApetMpc, DeviationMeasure, HorizonPolicy, TerminalRegion, TriggerError,
    TriggerThreshold, apet_mpc, cost_decrease, fit_error_growth, prediction_error_curves,
};
use proptest::prelude::*;
use std::collections::HashSet;
use std::time::Duration;
use tracking_core::CoreError;
use tracking_core::{
    Command, ControlContext, ControlOutput, Controller, DynError, Fallback, FallbackCause,
    InputBounds, Model, Plan, PlanRequest, PlanStatus, Planner, Pose, ReferenceSample, Run,
    SolveFailure, SolveReason, Window,
};

/// Distance travelled per control step, m (5 m/s at 0.1 s).
const STEP_LENGTH: f64 = 0.5;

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
            iterations: 7,
            solve_time: Duration::from_micros(10),
        })
    }
}

/// The straight reference `y = 0` along +x at `STEP_LENGTH` per step, from step `k` on.
fn reference_from(k: usize, samples: usize) -> Vec<ReferenceSample> {
    (k..k + samples)
        .map(|s| ReferenceSample {
            t: s as f64 * 0.1,
            pose: Pose::new(s as f64 * STEP_LENGTH, 0.0, 0.0),
            command: Command::new(5.0, 0.0),
            curvature: 0.0,
        })
        .collect()
}

/// Drives `controller` for `steps` steps; the measured pose at step `k` is on the reference
/// shifted sideways by `offset(k)`. Returns the outputs.
fn drive(
    controller: &mut impl Controller,
    steps: usize,
    offset: impl Fn(usize) -> f64,
    disturbance: Option<&[f64]>,
) -> Vec<ControlOutput> {
    let mut previous = Command::new(5.0, 0.0);
    let mut outputs = Vec::new();
    for k in 0..steps {
        let pose = vec![k as f64 * STEP_LENGTH, offset(k), 0.0];
        let window_outputs = vec![pose];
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
        outputs.push(output);
    }
    outputs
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
        threshold: TriggerThreshold {
            lipschitz,
            epsilon_bar,
        },
        deviation: DeviationMeasure::default(),
        min_gap,
        floor,
        ..ApetConfig::default()
    }
}

/// The paper's terminal region: `P = diag(0.5, 0.5, 0.5)`, `lambda = 0.05`.
const TERMINAL: TerminalRegion = TerminalRegion {
    weight: [0.5; 3],
    radius: 0.05,
};

#[test]
fn threshold_crossing_fires_at_the_right_step() {
    // L_f = 1, eps = 0.01: threshold 0.05 at T = 5, 0.06 at T = 6.
    let mut apet = apet_mpc(
        MockPlanner::new().with_max_horizon(20),
        config(1.0, 0.01, 2, 5),
        TERMINAL,
        0,
    )
    .unwrap();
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
    let mut unit = apet_mpc(
        MockPlanner::new().with_max_horizon(20),
        config(1.0, 0.01, 2, 5),
        TERMINAL,
        0,
    )
    .unwrap();
    assert_eq!(solve_steps(&drive(&mut unit, 10, offset, None)), vec![0, 3]);
    let mut growing = apet_mpc(
        MockPlanner::new().with_max_horizon(20),
        config(1.5, 0.01, 2, 5),
        TERMINAL,
        0,
    )
    .unwrap();
    let outputs = drive(&mut growing, 21, offset, None);
    assert_eq!(solve_steps(&outputs), vec![0, 20]);
    assert_eq!(
        growing.schedule().triggers()[1].reason,
        SolveReason::PlanExhausted
    );
}

#[test]
fn plan_exhaustion_forces_a_solve() {
    let mut apet = apet_mpc(
        MockPlanner::new().with_max_horizon(6),
        config(1.0, 0.01, 2, 5),
        TERMINAL,
        0,
    )
    .unwrap();
    let outputs = drive(&mut apet, 17, |_| 0.0, None);
    // N = 6, then L = min(T - 1, N - N_hat) = 5 -> 1, floored to 5; then every 5 steps.
    assert_eq!(solve_steps(&outputs), vec![0, 6, 11, 16]);
    let horizons: Vec<usize> = apet
        .schedule()
        .triggers()
        .iter()
        .map(|r| r.horizon)
        .collect();
    assert_eq!(horizons, vec![6, 5, 5, 5]);
    assert!(
        apet.schedule().triggers()[1..]
            .iter()
            .all(|r| r.reason == SolveReason::PlanExhausted)
    );
}

#[test]
fn minimum_gap_holds_under_a_huge_deviation() {
    let mut apet = apet_mpc(
        MockPlanner::new().with_max_horizon(20),
        config(1.0, 1e-4, 4, 5),
        TERMINAL,
        0,
    )
    .unwrap();
    let outputs = drive(&mut apet, 13, |k| 10.0 * k as f64, None);
    assert_eq!(solve_steps(&outputs), vec![0, 4, 8, 12]);
    assert!(
        apet.schedule().triggers()[1..]
            .iter()
            .all(|r| r.reason == SolveReason::Threshold)
    );
}

#[test]
fn horizon_shrinks_to_the_floor_and_grows_back() {
    let mut apet = apet_mpc(
        MockPlanner::new().with_max_horizon(20),
        config(1.0, 0.01, 4, 5),
        TERMINAL,
        0,
    )
    .unwrap();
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
    let mut apet = apet_mpc(
        MockPlanner::new().with_max_horizon(20),
        ApetConfig {
            regrowth: false,
            ..config(1.0, 0.01, 4, 5)
        },
        TERMINAL,
        0,
    )
    .unwrap();
    let outputs = drive(&mut apet, 26, |k| if k >= 22 { 0.5 } else { 0.0 }, None);
    assert_eq!(solve_steps(&outputs), vec![0, 20, 24]);
    let horizons: Vec<usize> = apet
        .schedule()
        .triggers()
        .iter()
        .map(|r| r.horizon)
        .collect();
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
    let mut failing = apet_mpc(
        planner,
        ApetConfig {
            regrowth: false,
            ..config(1.0, 0.01, 4, 5)
        },
        TERMINAL,
        0,
    )
    .unwrap();
    drive(&mut failing, 26, |_| 0.0, None);
    let horizons: Vec<usize> = failing
        .schedule()
        .triggers()
        .iter()
        .map(|r| r.horizon)
        .collect();
    assert!(horizons.len() >= 3, "{horizons:?}");
    assert_eq!(horizons[2], horizons[1], "{horizons:?}");
    assert!(horizons.windows(2).all(|w| w[1] <= w[0]), "{horizons:?}");
}

#[test]
fn failing_planner_uses_the_stored_plan_then_the_local_law() {
    let mut planner = MockPlanner::new();
    planner.fail = (1..=4).collect();
    planner.out_of_bounds = true;
    let mut apet = apet_mpc(
        planner.with_max_horizon(6),
        config(1.0, 0.01, 2, 5),
        TERMINAL,
        0,
    )
    .unwrap();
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
    let mut apet = apet_mpc(
        MockPlanner::new().with_max_horizon(20),
        ApetConfig::default(),
        TERMINAL,
        0,
    )
    .unwrap();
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
    let mut apet = apet_mpc(
        planner.with_max_horizon(5),
        config(1.0, 0.01, 2, 5),
        TERMINAL,
        0,
    )
    .unwrap();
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
        &DeviationMeasure::default(),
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
