//! Integration tests of the RBF observer: convergence on synthetic residuals with known
//! truth, the projection bound, reset, the residual of eq. (23) on a hand-written lifted
//! model, and compensation inside the input bounds.

use approx::assert_abs_diff_eq;
use faer::Mat;
use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rbf_observer::{
    Compensation, CompensationConfig, DisturbanceCompensator, NoiseBand, ObserverError,
    RbfDisturbanceObserver, RbfObserver, RbfObserverConfig, UpdateLaw, compensated_command,
    input_correction, observer_accuracy, one_step_residual,
};
use std::sync::Arc;
use tracking_core::CoreError;
use tracking_core::{
    Command, ControlContext, ControlOutput, Controller, DynError, EveryStep, InputBounds,
    InputTransform, LiftedModel, LiftedState, MatrixModel, Plan, PlanRequest, PlanStatus, Planner,
    Pose, RecedingHorizon, ReferenceSample, Window,
};
use tracking_core::{ObservedStep, Observer};

const DT: f64 = 0.1;
const WHEELBASE: f64 = 2.6;

/// Hand-written lifted models, `z = [x, y, yaw, 1]`, `A = I`, `C = [I 0]`:
/// - world frame with identity transform: `x += dt v`, `yaw += dt delta` (B known);
/// - local frame with the product transform: `z` is the pose in the frame of the current
///   pose (so zero), and `x_local += dt v`, `yaw += dt v tan(delta) / L`, exact for a unicycle
///   moving straight and turning at the held yaw rate over a short step.
///
/// The world model with the identity transform.
fn world_model() -> MatrixModel {
    let b = Mat::from_fn(4, 2, |i, j| match (i, j) {
        (0, 0) => DT,
        (2, 1) => DT,
        _ => 0.0,
    });
    model_with_b(b)
}

/// The world model's lift with another `B`.
fn model_with_b(b: Mat<f64>) -> MatrixModel {
    MatrixModel::linear(
        Mat::identity(4, 4),
        b,
        Mat::from_fn(3, 4, |i, j| if i == j { 1.0 } else { 0.0 }),
        DT,
        |window: Window<'_>| {
            let pose = finite_current_pose(window)?;
            Ok(LiftedState {
                z: vec![pose.x, pose.y, pose.yaw, 1.0],
                frame: None,
            })
        },
    )
}

/// The world model with the held-out one-step residual covariance of its lift `diag(position,
/// position, yaw, 0)`, as a model file carries it.
fn world_model_with_residual_covariance(position: f64, yaw: f64) -> MatrixModel {
    let sigma = Mat::from_fn(4, 4, |i, j| match (i, j) {
        (0, 0) | (1, 1) => position,
        (2, 2) => yaw,
        _ => 0.0,
    });
    MatrixModel {
        process_noise: Some(sigma),
        ..world_model()
    }
}

/// The local-frame model with the product transform.
fn local_model() -> MatrixModel {
    let b = Mat::from_fn(4, 2, |i, j| match (i, j) {
        (0, 0) => DT,
        (2, 1) => DT / WHEELBASE,
        _ => 0.0,
    });
    MatrixModel {
        input_transform: InputTransform::SpeedTimesTanSteer,
        lift: Arc::new(|window: Window<'_>| {
            let pose = finite_current_pose(window)?;
            Ok(LiftedState {
                z: vec![0.0, 0.0, 0.0, 1.0],
                frame: Some(pose),
            })
        }),
        ..model_with_b(b)
    }
}

/// The world model with the steering's effect on yaw moved from `B` into the bilinear
/// term: `N_2 z` has `dt z_4 = dt` in the yaw row, so `B + [N_1 z, N_2 z]` equals the
/// world model's `B`.
fn bilinear_world_model() -> MatrixModel {
    let b = Mat::from_fn(4, 2, |i, j| if (i, j) == (0, 0) { DT } else { 0.0 });
    let n_2 = Mat::from_fn(4, 4, |i, j| if (i, j) == (2, 3) { DT } else { 0.0 });
    MatrixModel {
        bilinear: vec![Mat::zeros(4, 4), n_2],
        ..model_with_b(b)
    }
}

/// The window's current pose, refused when missing or not finite.
fn finite_current_pose(window: Window<'_>) -> Result<Pose, DynError> {
    let pose = window
        .current()
        .and_then(Pose::from_slice)
        .ok_or("window has no current pose")?;
    if !pose.x.is_finite() {
        return Err("non-finite pose".into());
    }
    Ok(pose)
}

fn window_of(outputs: &[Vec<f64>]) -> Window<'_> {
    Window {
        outputs,
        inputs: &[],
    }
}

/// One world-frame step: the window at `(1, 2, 0.3)`, the command `(5, 0.2)`, and the pose
/// the world model predicts from them.
fn world_step() -> (Vec<Vec<f64>>, Command, Pose) {
    let outputs = vec![vec![1.0, 2.0, 0.3]];
    let command = Command::new(5.0, 0.2);
    let exact = Pose::new(1.0 + DT * 5.0, 2.0, 0.3 + DT * 0.2);
    (outputs, command, exact)
}

#[test]
fn residual_is_zero_when_the_model_is_exact_world_frame() {
    let model = world_model();
    let (outputs, command, exact) = world_step();
    let residual = one_step_residual(&model, window_of(&outputs), command, exact).unwrap();
    for r in residual {
        assert_abs_diff_eq!(r, 0.0, epsilon = 1e-14);
    }
    // A known additive disturbance is returned as is.
    let disturbed = Pose::new(exact.x + 0.01, exact.y - 0.02, exact.yaw + 0.003);
    let residual = one_step_residual(&model, window_of(&outputs), command, disturbed).unwrap();
    assert_abs_diff_eq!(residual[0], 0.01, epsilon = 1e-14);
    assert_abs_diff_eq!(residual[1], -0.02, epsilon = 1e-14);
    assert_abs_diff_eq!(residual[2], 0.003, epsilon = 1e-14);
}

#[test]
fn bilinear_terms_enter_the_residual_and_the_correction() {
    let model = bilinear_world_model();
    let (outputs, command, exact) = world_step();
    let residual = one_step_residual(&model, window_of(&outputs), command, exact).unwrap();
    for r in residual {
        assert_abs_diff_eq!(r, 0.0, epsilon = 1e-14);
    }
    let config = CompensationConfig {
        damping: 0.0,
        ..CompensationConfig::default()
    };
    let correction =
        input_correction(&model, window_of(&outputs), &[0.01, 0.0, 0.002], &config).unwrap();
    assert_abs_diff_eq!(correction[0], 0.1, epsilon = 1e-12);
    assert_abs_diff_eq!(correction[1], 0.02, epsilon = 1e-12);
}

#[test]
fn residual_maps_a_local_frame_prediction_back_to_the_world() {
    let model = local_model();
    // Heading close to pi, so the measured yaw wraps to the other side.
    let origin = Pose::new(3.0, -1.0, 3.1);
    let outputs = vec![origin.to_vec()];
    let command = Command::new(5.0, 0.3);
    let local_next = Pose::new(DT * 5.0, 0.0, DT * 5.0 * 0.3f64.tan() / WHEELBASE);
    let exact = local_next.from_frame(origin);
    let wrapped = Pose::new(exact.x, exact.y, exact.yaw - 2.0 * std::f64::consts::PI);
    let residual = one_step_residual(&model, window_of(&outputs), command, wrapped).unwrap();
    for r in residual {
        assert_abs_diff_eq!(r, 0.0, epsilon = 1e-12);
    }
    // A world-frame offset stays a world-frame offset.
    let disturbed = Pose::new(exact.x, exact.y + 0.05, exact.yaw);
    let residual = one_step_residual(&model, window_of(&outputs), command, disturbed).unwrap();
    assert_abs_diff_eq!(residual[0], 0.0, epsilon = 1e-12);
    assert_abs_diff_eq!(residual[1], 0.05, epsilon = 1e-12);
}

#[test]
fn residual_rejects_bad_inputs_with_typed_errors() {
    let outputs = vec![vec![0.0, 0.0, 0.0]];
    let model = world_model();
    let nan = Pose::new(f64::NAN, 0.0, 0.0);
    assert!(matches!(
        one_step_residual(&model, window_of(&outputs), Command::new(1.0, 0.0), nan),
        Err(ObserverError::Core(CoreError::NonFinite { .. }))
    ));
    let bad_b = model_with_b(Mat::zeros(4, 3));
    assert!(matches!(
        one_step_residual(
            &bad_b,
            window_of(&outputs),
            Command::new(1.0, 0.0),
            Pose::default()
        ),
        Err(ObserverError::ModelShape(_))
    ));
    assert!(matches!(
        one_step_residual(
            &model,
            window_of(&[]),
            Command::new(1.0, 0.0),
            Pose::default()
        ),
        Err(ObserverError::Lift(_))
    ));
}

/// Runs the observer on `steps` synthetic residuals `truth(k, xi)` seen at features
/// `features(k)` plus Gaussian-like noise of standard deviation `noise`; returns the truth and
/// the estimate made before each residual is seen (what a controller would have used).
fn run_observer(
    observer: &mut RbfObserver,
    steps: usize,
    features: impl Fn(usize) -> Vec<f64>,
    truth: impl Fn(usize, &[f64]) -> [f64; 3],
    noise: f64,
    seed: u64,
) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut truths = Vec::new();
    let mut estimates = Vec::new();
    for k in 0..steps {
        let xi = features(k);
        let estimate = observer.try_estimate(&xi).unwrap();
        let d = truth(k, &xi);
        // Sum of 4 uniforms: zero mean, variance 4/12 scaled to noise^2.
        let mut noisy = d;
        for value in &mut noisy {
            let u: f64 = (0..4).map(|_| rng.random::<f64>() - 0.5).sum();
            *value += noise * u * 3f64.sqrt();
        }
        observer.try_update(&xi, &noisy).unwrap();
        truths.push(d);
        estimates.push([estimate[0], estimate[1], estimate[2]]);
    }
    (truths, estimates)
}

fn wandering_features(k: usize) -> Vec<f64> {
    let t = k as f64 * DT;
    vec![0.3 * (0.7 * t).sin(), 0.2 * (0.4 * t + 1.0).cos()]
}

#[test]
fn converges_on_a_constant_disturbance() {
    let mut observer = RbfObserver::new(RbfObserverConfig::default()).unwrap();
    let constant = [0.03, -0.02, 0.005];
    let (truth, estimate) = run_observer(
        &mut observer,
        301,
        wandering_features,
        |_, _| constant,
        0.002,
        7,
    );
    // Score after 2 s (20 steps), as the paper's figures do.
    let accuracy = observer_accuracy(&truth[20..], &estimate[20..]).unwrap();
    println!("constant disturbance, noise 0.002: accuracy {accuracy:.4}");
    assert!(accuracy > 0.9, "accuracy {accuracy}");
    // Without noise the estimate converges to the truth.
    observer.reset();
    let (truth, estimate) = run_observer(
        &mut observer,
        301,
        wandering_features,
        |_, _| constant,
        0.0,
        7,
    );
    let accuracy = observer_accuracy(&truth[20..], &estimate[20..]).unwrap();
    let late = observer_accuracy(&truth[200..], &estimate[200..]).unwrap();
    println!(
        "constant disturbance, no noise: accuracy {accuracy:.4} after 2 s, {late:.4} after 20 s"
    );
    assert!(accuracy > 0.99, "accuracy {accuracy}");
    // The weight error never grows on a realisable residual: later windows score better.
    assert!(late > accuracy, "late {late} <= {accuracy}");
}

#[test]
fn tracks_a_sinusoidal_disturbance() {
    // A disturbance varying in time at 1 rad/s, unrelated to the features: tracked with the
    // lag of the NLMS filter.
    let mut observer = RbfObserver::new(RbfObserverConfig::default()).unwrap();
    let in_time = |k: usize, _: &[f64]| {
        let t = k as f64 * DT;
        [0.03 * t.sin(), 0.02 * (t + 0.5).cos(), 0.005 * t.sin()]
    };
    let (truth, estimate) = run_observer(&mut observer, 301, wandering_features, in_time, 0.0, 3);
    let accuracy = observer_accuracy(&truth[20..], &estimate[20..]).unwrap();
    println!("sinusoid in time, 1 rad/s: accuracy {accuracy:.4}");
    // The estimate used at step k has seen residuals up to k - 1 only, and the filter adds
    // about (1 - mu) / mu steps of lag: about 0.2 rad of phase at 1 rad/s.
    assert!(accuracy > 0.75, "accuracy {accuracy}");

    // A disturbance that is a smooth function of the network input, which itself moves
    // sinusoidally: the network learns the map.
    let mut observer = RbfObserver::new(RbfObserverConfig::default()).unwrap();
    let of_input = |_: usize, xi: &[f64]| {
        let shape = (2.0 * xi[0]).sin();
        [0.03 * shape, -0.02 * shape, 0.005 * xi[1]]
    };
    let (truth, estimate) = run_observer(&mut observer, 301, wandering_features, of_input, 0.0, 5);
    let accuracy = observer_accuracy(&truth[20..], &estimate[20..]).unwrap();
    println!("sinusoid through the network input: accuracy {accuracy:.4}");
    assert!(accuracy > 0.8, "accuracy {accuracy}");
}

#[test]
fn reset_forgets_and_replays_identically() {
    let mut observer = RbfObserver::new(RbfObserverConfig::default()).unwrap();
    let truth = |_: usize, _: &[f64]| [0.02, 0.01, -0.004];
    let (_, first) = run_observer(&mut observer, 50, wandering_features, truth, 0.001, 11);
    assert!(observer.weights().iter().flatten().any(|w| *w != 0.0));
    observer.reset();
    assert!(observer.weights().iter().flatten().all(|w| *w == 0.0));
    assert_eq!(observer.try_estimate(&[0.1, 0.1]).unwrap(), vec![0.0; 3]);
    let (_, replay) = run_observer(&mut observer, 50, wandering_features, truth, 0.001, 11);
    assert_eq!(first, replay);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn weights_stay_inside_the_projection_bound(
        bound in 0.01f64..5.0,
        step in 0.05f64..1.95,
        residuals in proptest::collection::vec(
            (-1.0f64..1.0, -1.0f64..1.0, proptest::array::uniform3(-100.0f64..100.0)),
            1..60,
        ),
    ) {
        let config = RbfObserverConfig {
            weight_bound: bound,
            update: UpdateLaw::Nlms { step, regularisation: 1e-3, leakage: 0.0 },
            ..RbfObserverConfig::default()
        };
        let mut observer = RbfObserver::new(config).unwrap();
        for (x0, x1, d) in residuals {
            let estimate = observer.try_update(&[x0, x1], &d).unwrap();
            for column in observer.weights() {
                let norm = column.iter().map(|w| w * w).sum::<f64>().sqrt();
                prop_assert!(norm <= bound * (1.0 + 1e-12), "norm {} > {}", norm, bound);
            }
            for value in estimate {
                prop_assert!(value.abs() <= observer.estimate_bound() * (1.0 + 1e-12));
            }
        }
    }
}

/// A planner that always plans the same one-step command and records the disturbance it
/// was asked to predict with.
struct FixedPlanner {
    command: Command,
    bounds: InputBounds,
    seen: Option<Vec<f64>>,
}

impl Planner for FixedPlanner {
    fn max_horizon(&self) -> usize {
        1
    }
    fn bounds(&self) -> InputBounds {
        self.bounds
    }
    fn plan(&mut self, request: &PlanRequest<'_>) -> Result<Plan, DynError> {
        self.seen = request.disturbance.map(<[f64]>::to_vec);
        Ok(Plan {
            commands: vec![self.command],
            predicted: vec![Pose::default()],
            cost: 0.0,
            status: PlanStatus::Solved,
            method: tracking_core::SolveMethod::Direct,
            solve_time: std::time::Duration::ZERO,
        })
    }
}

/// The receding-horizon controller over a [`FixedPlanner`] with the compensation of `config`.
fn compensated(
    command: Command,
    bounds: InputBounds,
    model: Arc<dyn LiftedModel>,
    config: CompensationConfig,
) -> RecedingHorizon<FixedPlanner, EveryStep> {
    let planner = FixedPlanner {
        command,
        bounds,
        seen: None,
    };
    let compensator = DisturbanceCompensator::new(model, config).unwrap();
    RecedingHorizon::new(planner, EveryStep::new(1), 0)
        .with_compensator(Box::new(compensator), "rbf-")
}

fn context<'a>(
    outputs: &'a [Vec<f64>],
    reference: &'a [ReferenceSample],
    disturbance: Option<&'a [f64]>,
    previous: Command,
) -> ControlContext<'a> {
    ControlContext {
        step: 1,
        t: DT,
        window: window_of(outputs),
        reference,
        disturbance,
        previous_command: previous,
    }
}

fn reference() -> Vec<ReferenceSample> {
    (0..2)
        .map(|i| ReferenceSample {
            t: DT * i as f64,
            pose: Pose::new(0.5 * i as f64, 0.0, 0.0),
            command: Command::new(5.0, 0.0),
            curvature: 0.0,
        })
        .collect()
}

/// One step of the controller over a [`FixedPlanner`] that plans `(5, 0.1)` within the
/// default bounds, compensating with `config` on the world model: at the origin, after
/// `(5, 0.1)`, with the estimate `d_hat`. Returns the controller (to read its planner) and
/// the step's output.
fn compensated_world_step(
    config: CompensationConfig,
    d_hat: &[f64],
) -> (RecedingHorizon<FixedPlanner, EveryStep>, ControlOutput) {
    let planned = Command::new(5.0, 0.1);
    let model: Arc<dyn LiftedModel> = Arc::new(world_model());
    let mut controller = compensated(planned, InputBounds::default(), model, config);
    let outputs = vec![vec![0.0, 0.0, 0.0]];
    let reference = reference();
    let output = controller.control(&context(&outputs, &reference, Some(d_hat), planned));
    (controller, output)
}

#[test]
fn input_side_correction_is_the_pseudo_inverse_of_cb() {
    let config = CompensationConfig {
        mode: Compensation::InputSide,
        damping: 0.0,
        ..CompensationConfig::default()
    };
    let (controller, output) = compensated_world_step(config, &[0.01, 0.0, 0.002]);
    assert_eq!(controller.name(), "rbf-mpc");
    // C B = [[dt, 0], [0, 0], [0, dt]]: u_d = (d_x / dt, d_yaw / dt) = (0.1, 0.02).
    assert_abs_diff_eq!(output.command.v, 4.9, epsilon = 1e-12);
    assert_abs_diff_eq!(output.command.delta, 0.08, epsilon = 1e-12);
    // Input side only: the planner did not see the estimate.
    assert_eq!(controller.planner().seen, None);
}

#[test]
fn compensation_keeps_commands_inside_bounds() {
    let bounds = InputBounds {
        v_min: 0.0,
        v_max: 6.0,
        delta_max: 0.4,
        dv_max: Some(0.5),
        ddelta_max: Some(0.03),
    };
    let outputs = vec![vec![0.0, 0.0, 0.5]];
    let reference = reference();
    let previous = Command::new(5.0, 0.1);
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    for model in [world_model(), local_model()] {
        let model: Arc<dyn LiftedModel> = Arc::new(model);
        for mode in [Compensation::InputSide, Compensation::Both] {
            let config = CompensationConfig {
                mode,
                damping: 0.0,
                ..CompensationConfig::default()
            };
            let planned = Command::new(5.2, 0.12);
            let mut controller = compensated(planned, bounds, model.clone(), config);
            for _ in 0..200 {
                let d_hat: Vec<f64> = (0..3).map(|_| rng.random_range(-2.0..2.0)).collect();
                let output =
                    controller.control(&context(&outputs, &reference, Some(&d_hat), previous));
                assert!(
                    bounds.contains(output.command, 1e-12),
                    "{:?}",
                    output.command
                );
                assert!((output.command.v - previous.v).abs() <= 0.5 + 1e-12);
                assert!((output.command.delta - previous.delta).abs() <= 0.03 + 1e-12);
                // The command is the planned one, bounded, corrected by (C B)^+ d_hat.
                let window = window_of(&outputs);
                let correction = input_correction(model.as_ref(), window, &d_hat, &config).unwrap();
                let expected = compensated_command(
                    model.as_ref(),
                    bounds.clamp_with_rate(planned, previous),
                    correction,
                    &bounds,
                    previous,
                );
                assert_eq!(output.command, expected);
                assert_eq!(
                    controller.planner().seen.is_some(),
                    mode == Compensation::Both
                );
            }
        }
    }
}

#[test]
fn prediction_side_passes_the_estimate_and_leaves_the_command() {
    let d_hat = [0.01, 0.02, 0.003];
    let (controller, output) = compensated_world_step(CompensationConfig::default(), &d_hat);
    assert_eq!(output.command, Command::new(5.0, 0.1));
    assert_eq!(controller.planner().seen.as_deref(), Some(&d_hat[..]));
    // A malformed estimate on the input side is reported, not applied.
    let config = CompensationConfig {
        mode: Compensation::InputSide,
        ..CompensationConfig::default()
    };
    let short = [0.01];
    let (_, output) = compensated_world_step(config, &short);
    assert_eq!(output.command, Command::new(5.0, 0.1));
    assert!(output.fallback.is_none());
    let skipped = output
        .compensation_skipped
        .expect("skipped compensation reported");
    assert!(matches!(
        skipped.downcast_ref::<ObserverError>(),
        Some(ObserverError::Core(CoreError::Dimension { .. }))
    ));
}

#[test]
fn bad_compensation_configs_are_typed_errors() {
    let model: Arc<dyn LiftedModel> = Arc::new(world_model());
    let config = CompensationConfig {
        damping: f64::NAN,
        ..CompensationConfig::default()
    };
    assert!(matches!(
        DisturbanceCompensator::new(model, config),
        Err(ObserverError::Core(CoreError::InvalidParameter {
            name: "damping",
            ..
        }))
    ));
}

#[test]
fn public_types_can_cross_threads() {
    fn send_sync<T: Send + Sync>() {}
    fn send<T: Send>() {}
    send_sync::<RbfObserver>();
    send_sync::<RbfObserverConfig>();
    send_sync::<ObserverError>();
    send::<DisturbanceCompensator>();
}

/// The reference sample of step `k` at `pose` under `command`, straight (no curvature).
fn reference_at(k: usize, pose: Pose, command: Command) -> ReferenceSample {
    ReferenceSample {
        t: k as f64 * DT,
        pose,
        command,
        curvature: 0.0,
    }
}

/// What the observer sees of step `k -> k + 1` on a memoryless model: the window `outputs`
/// (the pose at `k`), the pose measured at `k` and at `k + 1`, the reference's command.
fn observed_step<'a>(
    k: usize,
    outputs: &'a [Vec<f64>],
    reference: &'a ReferenceSample,
    pose: Pose,
    measured: Pose,
) -> ObservedStep<'a> {
    ObservedStep {
        step: k + 1,
        window: window_of(outputs),
        pose,
        reference,
        command: reference.command,
        measured,
    }
}

/// Drives an [`RbfDisturbanceObserver`] on the world hand model along `y = 0` at 5 m/s:
/// the true pose moves by the model's step plus `disturbance` per step, and is measured with
/// Gaussian noise of `noise` (x and y) and `noise / 10` (yaw). Returns the applied estimates.
fn drive_banded(band: NoiseBand, disturbance: [f64; 3], noise: f64, steps: usize) -> Vec<Vec<f64>> {
    drive_banded_model(band, world_model(), disturbance, noise, steps)
}

/// [`drive_banded`] with the observer learning the residual of `model` (a world-frame model
/// with the hand model's dynamics).
fn drive_banded_model(
    band: NoiseBand,
    model: MatrixModel,
    disturbance: [f64; 3],
    noise: f64,
    steps: usize,
) -> Vec<Vec<f64>> {
    let config = RbfObserverConfig {
        noise_band: band,
        ..RbfObserverConfig::default()
    };
    let mut observer = RbfDisturbanceObserver::new(config, Arc::new(model)).unwrap();
    drive_observer(&mut observer, disturbance, noise, steps)
}

/// The drive of [`drive_banded`] on an observer built by the caller, which can read it after.
fn drive_observer(
    observer: &mut RbfDisturbanceObserver,
    disturbance: [f64; 3],
    noise: f64,
    steps: usize,
) -> Vec<Vec<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut gaussian = move || -> f64 {
        // Sum of 12 uniforms: unit variance, close to Gaussian.
        (0..12).map(|_| rng.random::<f64>()).sum::<f64>() - 6.0
    };
    let command = Command::new(5.0, 0.0);
    let mut truth = Pose::new(0.0, 0.0, 0.0);
    let mut measured = truth;
    let mut estimates = Vec::with_capacity(steps);
    for k in 0..steps {
        let next_truth = Pose::new(
            truth.x + DT * command.v + disturbance[0],
            truth.y + disturbance[1],
            truth.yaw + DT * command.delta + disturbance[2],
        );
        let next_measured = Pose::new(
            next_truth.x + noise * gaussian(),
            next_truth.y + noise * gaussian(),
            next_truth.yaw + 0.1 * noise * gaussian(),
        );
        let outputs = vec![measured.to_vec()];
        let reference = reference_at(k, Pose::new(truth.x, 0.0, 0.0), command);
        let step = observed_step(k, &outputs, &reference, measured, next_measured);
        estimates.push(observer.observe(&step).unwrap());
        truth = next_truth;
        measured = next_measured;
    }
    estimates
}

#[test]
fn the_noise_band_keeps_a_noise_only_estimate_at_zero() {
    // No disturbance, 2 cm pose noise: without the band the estimate chases the noise; with
    // it, the estimate applied stays below a tenth of the noise at (nearly) every step.
    let banded = drive_banded(NoiseBand::default(), [0.0; 3], 0.02, 300);
    let plain = drive_banded(NoiseBand::off(), [0.0; 3], 0.02, 300);
    // Applied estimates larger than a tenth of the noise.
    let applied = banded[20..]
        .iter()
        .filter(|e| e[..2].iter().any(|v| v.abs() > 0.002))
        .count();
    assert!(applied <= 3, "{applied} of 280 steps applied an estimate");
    let rms = |estimates: &[Vec<f64>]| {
        let sum: f64 = estimates.iter().map(|e| e[1] * e[1]).sum();
        (sum / estimates.len() as f64).sqrt()
    };
    // The residual's lateral noise is v(k+1) - v(k); at a fixed input NLMS is the exponential
    // average d_hat = mu sum_i (1 - mu)^i d(k - i) of it, whose variance is
    // mu^2 sigma^2 (1 + mu / (2 - mu)): 0.577 sigma at mu = 0.5.
    let mu: f64 = 0.5;
    let expected_plain = 0.02 * mu * (1.0 + mu / (2.0 - mu)).sqrt();
    assert!(
        (rms(&plain[20..]) / expected_plain - 1.0).abs() < 0.15,
        "{}",
        rms(&plain[20..])
    );
    assert!(
        rms(&banded[20..]) < 0.05 * rms(&plain[20..]),
        "{} against {}",
        rms(&banded[20..]),
        rms(&plain[20..])
    );
}

#[test]
fn the_noise_band_does_not_stop_a_noiseless_disturbance() {
    // Noise-free measurements: the residual's spread is zero, so is the band, and the
    // estimate converges on the constant disturbance as without it.
    let truth = [0.03, -0.02, 0.005];
    let estimates = drive_banded(NoiseBand::default(), truth, 0.0, 100);
    let scored: Vec<[f64; 3]> = estimates[20..].iter().map(|e| [e[0], e[1], e[2]]).collect();
    let truths = vec![truth; scored.len()];
    let accuracy = observer_accuracy(&truths, &scored).unwrap();
    assert!(accuracy > 0.99, "{accuracy}");
    // A disturbance well above the noise band is learnt with noise too; the dead-zone leaves
    // at most its width as a bias: `dead_zone` spreads of the residual's position noise
    // sqrt(2 s_p^2 + (ds s_h)^2), 1.41 mm here (s_p = 1 mm, s_h = 0.1 mrad, ds = 0.55 m).
    let band = NoiseBand::default();
    let noisy = drive_banded(band, [0.0, 0.05, 0.0], 0.001, 200);
    let late = &noisy[100..];
    let mean: f64 = late.iter().map(|e| e[1]).sum::<f64>() / late.len() as f64;
    let bias_bound = band.dead_zone * (2e-6f64 + 0.55e-4f64.powi(2)).sqrt() * 1.1;
    assert!(
        mean < 0.05 + 1e-3 && mean > 0.05 - bias_bound - 1e-3,
        "{mean}"
    );
}

#[test]
fn an_estimate_inside_the_models_own_error_is_not_applied() {
    // The model file's held-out residual covariance: 1 cm per step on x and y, 1 mrad on the
    // yaw (C = [I 0], so C Sigma C' is its pose block).
    let model = || world_model_with_residual_covariance(1e-4, 1e-6);
    // Noise-free: the noise band is zero, and the default model-error floor (one standard
    // deviation) holds back a disturbance of half the model's error on every channel.
    let band = NoiseBand::default();
    assert_eq!(band.model_error, 1.0);
    let inside = drive_banded_model(band, model(), [0.005, -0.005, 0.0005], 0.0, 100);
    assert!(
        inside.iter().all(|e| e.iter().all(|&v| v == 0.0)),
        "{:?}",
        inside[50]
    );
    // The same disturbance is learnt and applied without the floor, or without the
    // covariance in the model.
    let off = NoiseBand {
        model_error: 0.0,
        ..band
    };
    for estimates in [
        drive_banded_model(off, model(), [0.005, -0.005, 0.0005], 0.0, 100),
        drive_banded(band, [0.005, -0.005, 0.0005], 0.0, 100),
    ] {
        let last = &estimates[99];
        assert_abs_diff_eq!(last[0], 0.005, epsilon = 1e-4);
        assert_abs_diff_eq!(last[1], -0.005, epsilon = 1e-4);
        assert_abs_diff_eq!(last[2], 0.0005, epsilon = 1e-5);
    }
    // Three times the model's error stands out and is applied in full, 1.5 times it at
    // half the excess over the floor's double (the firm threshold's ramp), half of it not
    // at all: channel by channel.
    let outside = drive_banded_model(band, model(), [0.03, -0.015, 0.0005], 0.0, 100);
    let last = &outside[99];
    assert_abs_diff_eq!(last[0], 0.03, epsilon = 1e-4);
    assert_abs_diff_eq!(last[1], -0.01, epsilon = 2e-4);
    assert_eq!(last[2], 0.0);
}

/// `learn_into` is the observer's step after its residual: two observers on the local-frame
/// hand model, one driven by `observe_into` and the other handed the same residual
/// (`one_step_residual`) and the heading of the frame it was predicted in, give the same
/// estimates bit for bit on a noisy, disturbed drive; a non-finite residual is a typed error.
#[test]
fn learning_from_a_residual_formed_elsewhere_is_the_observers_own_step() {
    let model = Arc::new(local_model());
    let mut driven =
        RbfDisturbanceObserver::new(RbfObserverConfig::default(), model.clone()).expect("observer");
    let mut handed =
        RbfDisturbanceObserver::new(RbfObserverConfig::default(), model.clone()).expect("observer");
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    let command = Command::new(5.0, 0.05);
    let mut truth = Pose::new(0.0, 0.0, 0.3);
    let mut measured = truth;
    let (mut a, mut b) = (vec![0.0; 3], vec![0.0; 3]);
    let mut applied = 0;
    for k in 0..200 {
        let turn = DT * command.v * command.delta.tan() / WHEELBASE;
        let (sin, cos) = truth.yaw.sin_cos();
        let next_truth = Pose::new(
            truth.x + DT * command.v * cos,
            truth.y + DT * command.v * sin + 0.02,
            truth.yaw + turn,
        );
        let noise = |rng: &mut ChaCha8Rng| 0.002 * (rng.random::<f64>() - 0.5);
        let next_measured = Pose::new(
            next_truth.x + noise(&mut rng),
            next_truth.y + noise(&mut rng),
            next_truth.yaw + 0.1 * noise(&mut rng),
        );
        let outputs = vec![measured.to_vec()];
        let reference = reference_at(k, truth, command);
        let step = observed_step(k, &outputs, &reference, measured, next_measured);
        driven.observe_into(&step, &mut a).expect("observe");
        let residual =
            one_step_residual(&*model, step.window, command, next_measured).expect("residual");
        // The local model predicts in the frame of the measured pose the step starts from.
        handed
            .learn_into(&step, &residual, measured.yaw, &mut b)
            .expect("learn");
        assert_eq!(a, b, "step {k}");
        applied += usize::from(a.iter().any(|v| *v != 0.0));
        truth = next_truth;
        measured = next_measured;
    }
    // The drift is well above the noise: most steps apply an estimate.
    assert!(applied > 150, "{applied} of 200 steps applied an estimate");
    let outputs = vec![measured.to_vec()];
    let reference = reference_at(200, truth, command);
    let step = observed_step(200, &outputs, &reference, measured, measured);
    assert!(matches!(
        handed.learn_into(&step, &[0.0, f64::NAN, 0.0], 0.0, &mut b),
        Err(ObserverError::Core(CoreError::NonFinite { .. }))
    ));
}

/// The sensor's share of the residual against the model's own error: `2 s_p^2 / Sigma_pos`.
/// On a straight drive (whose third differences vanish) with Gaussian pose noise of 3 mm and a
/// model whose one-step position error is 1 mm per axis, the ratio is `2 * 9 = 18`; noise-free
/// it is 0; before the spread's window (2,000 third differences here) is full, and for a model
/// without a residual covariance, it is `None`.
#[test]
fn the_measurement_noise_ratio_is_the_sensors_share_of_the_residual() {
    let ratio_after = |model: MatrixModel, noise: f64, steps: usize| {
        let config = RbfObserverConfig {
            noise_band: NoiseBand {
                window: 2000,
                ..NoiseBand::default()
            },
            ..RbfObserverConfig::default()
        };
        let mut observer = RbfDisturbanceObserver::new(config, Arc::new(model)).unwrap();
        drive_observer(&mut observer, [0.0; 3], noise, steps);
        observer.measurement_noise_ratio()
    };
    let with_covariance = || world_model_with_residual_covariance(1e-6, 1e-8);
    let noisy = ratio_after(with_covariance(), 0.003, 2050).expect("ratio");
    assert!((noisy / 18.0 - 1.0).abs() < 0.15, "{noisy}");
    let clean = ratio_after(with_covariance(), 0.0, 2050).expect("ratio");
    assert!(clean < 1e-12, "{clean}");
    assert_eq!(ratio_after(with_covariance(), 0.003, 4), None);
    assert_eq!(ratio_after(with_covariance(), 0.003, 2000), None);
    assert!(ratio_after(with_covariance(), 0.003, 2004).is_some());
    assert_eq!(ratio_after(world_model(), 0.003, 2050), None);
}

/// The name and message of a refused parameter, asserting it is an invalid parameter.
fn refused<T>(result: Result<T, ObserverError>) -> (&'static str, String) {
    match result {
        Err(error @ ObserverError::Core(CoreError::InvalidParameter { name, .. })) => {
            (name, error.to_string())
        }
        Err(other) => panic!("expected an invalid parameter, got {other}"),
        Ok(_) => panic!("expected an invalid parameter, got a built observer"),
    }
}

#[test]
fn a_noise_band_window_longer_than_any_run_is_refused_naming_window() {
    // 1e12 aborted allocating 8 TB of differences, 1e8 took 3 GB: the window is refused
    // before the observer allocates it.
    for window in [1_000_000_000_000, 100_000_000, NoiseBand::MAX_WINDOW + 1] {
        let config = RbfObserverConfig {
            noise_band: NoiseBand {
                window,
                ..NoiseBand::default()
            },
            ..RbfObserverConfig::default()
        };
        let (name, message) = refused(config.validate());
        assert_eq!(name, "noise_band.window");
        assert!(message.contains("window"), "{message}");
        assert!(message.contains("1000000"), "{message}");
        let (name, _) = refused(RbfDisturbanceObserver::new(config, Arc::new(world_model())));
        assert_eq!(name, "noise_band.window");
    }
}

#[test]
fn a_noise_band_window_of_a_whole_run_still_builds() {
    for window in [50, 2_000, NoiseBand::MAX_WINDOW] {
        let config = RbfObserverConfig {
            noise_band: NoiseBand {
                window,
                ..NoiseBand::default()
            },
            ..RbfObserverConfig::default()
        };
        let observer = RbfDisturbanceObserver::new(config, Arc::new(world_model()));
        assert!(observer.is_ok(), "window {window}");
    }
}

#[test]
fn a_network_too_large_to_learn_is_refused_naming_centres() {
    use rbf_observer::{FeatureMap, RbfCentres, RbfLayer, RbfWidths};
    let stacked = |maps: usize| {
        FeatureMap::Stacked(
            (0..maps)
                .map(|_| FeatureMap::Heading { radius: 0.5 })
                .collect(),
        )
    };
    let too_large = [
        // Ten coordinates along six dimensions: 1e6 Gaussians and the bias.
        (stacked(3), RbfCentres::UniformGrid(vec![0.0; 10])),
        // A hundred coordinates along eight: 1e16, which used to exhaust memory building it.
        (stacked(4), RbfCentres::UniformGrid(vec![0.0; 100])),
        (
            FeatureMap::default(),
            RbfCentres::Grid(vec![vec![0.0; 100_000], vec![0.0; 100_000]]),
        ),
    ];
    for (feature_map, centres) in too_large {
        let config = RbfObserverConfig {
            feature_map: feature_map.clone(),
            centres: centres.clone(),
            ..RbfObserverConfig::default()
        };
        let (name, message) = refused(config.validate());
        assert_eq!(name, "centres", "{message}");
        assert!(message.contains("centres"), "{message}");
        refused(RbfObserver::new(config));
        let layer = RbfLayer::new(feature_map.dim(), &centres, &RbfWidths::Shared(0.2), true);
        assert_eq!(refused(layer).0, "centres");
    }
    // One centre of 25,000,000 coordinates: under the neuron cap, not the coordinates'.
    let layer = RbfLayer::new(
        25_000_000,
        &RbfCentres::UniformGrid(vec![0.0]),
        &RbfWidths::Shared(0.2),
        true,
    );
    let (name, message) = refused(layer);
    assert_eq!(name, "centres");
    assert!(message.contains("20000000 centre coordinates"), "{message}");
}

#[test]
fn a_large_network_within_the_caps_still_builds() {
    use rbf_observer::{FeatureMap, RbfCentres};
    // The paper's three coordinates along six dimensions: 729 Gaussians and the bias.
    let config = RbfObserverConfig {
        feature_map: FeatureMap::Stacked(vec![
            FeatureMap::default(),
            FeatureMap::Heading { radius: 0.5 },
            FeatureMap::Heading { radius: 0.25 },
        ]),
        centres: RbfCentres::UniformGrid(vec![-0.5, 0.0, 0.5]),
        ..RbfObserverConfig::default()
    };
    let observer = RbfObserver::new(config).unwrap();
    assert_eq!(observer.neurons(), 730);
}

#[test]
fn more_output_channels_than_any_robot_measures_are_refused_naming_output_dim() {
    for output_dim in [1_000_000_000_000, RbfObserverConfig::MAX_OUTPUT_DIM + 1] {
        let config = RbfObserverConfig {
            output_dim,
            ..RbfObserverConfig::default()
        };
        let (name, message) = refused(RbfObserver::new(config));
        assert_eq!(name, "output_dim");
        assert!(message.contains("output_dim"), "{message}");
    }
    let config = RbfObserverConfig {
        output_dim: RbfObserverConfig::MAX_OUTPUT_DIM,
        ..RbfObserverConfig::default()
    };
    assert_eq!(RbfObserver::new(config).unwrap().weights().len(), 12);
}
