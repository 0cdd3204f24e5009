//! The RBF observer learning from a Kalman filter's estimate (`[observer] residual =
//! "estimate"`, `tracking::estimated_residual`) on a hand-written world-frame kinematic model
//! driven along a line with a known drift per step: noise-free it converges on the drift (the
//! fixed point of the filter's prior moved by the estimate); with 1 cm of pose noise it learns
//! a drift that the lift's residual cannot tell from the noise, and with noise alone it
//! applies next to nothing. With `residual = "auto"` the observer applies the lift's estimate
//! where the measured noise is below the model's own error and the filter's above it.

use faer::Mat;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;
use tracking::auto_residual::{AppliedResidual, AutoResidualObserver};
use tracking::estimated_residual::EstimatedResidualObserver;
use tracking::kalman::EstimatorConfig;
use tracking::rbf_observer::{RbfDisturbanceObserver, RbfObserverConfig};
use tracking::scenario::{ObserverSpec, ResidualSource};
use tracking::tracking_core::{
    Command, LiftedState, MatrixModel, ObservedStep, Observer, Pose, ReferenceSample, Window,
};

const DT: f64 = 0.1;

/// `z = (x, y, yaw)`, `A = I`, `C = I`: `x += dt v`, `yaw += dt delta`, exact along a line
/// at heading 0.
fn model() -> MatrixModel {
    let b = Mat::from_fn(3, 2, |i, j| match (i, j) {
        (0, 0) | (2, 1) => DT,
        _ => 0.0,
    });
    MatrixModel::linear(
        Mat::identity(3, 3),
        b,
        Mat::identity(3, 3),
        DT,
        |window: Window<'_>| {
            let pose = window
                .current()
                .and_then(Pose::from_slice)
                .ok_or("no current pose")?;
            Ok(LiftedState {
                z: pose.to_vec(),
                frame: None,
            })
        },
    )
}

/// The observer `residual` selects on [`model`], with that source's default band and update
/// law.
fn observer(residual: ResidualSource) -> Box<dyn Observer> {
    observer_on(residual, model())
}

/// The observer `residual` selects on `model`.
fn observer_on(residual: ResidualSource, model: MatrixModel) -> Box<dyn Observer> {
    let spec = ObserverSpec {
        residual,
        ..ObserverSpec::default()
    };
    let config: RbfObserverConfig = spec.observer_config();
    let estimator = EstimatorConfig::default();
    match residual {
        ResidualSource::Lift => {
            Box::new(RbfDisturbanceObserver::new(config, Arc::new(model)).unwrap())
        }
        ResidualSource::Estimate => Box::new(
            EstimatedResidualObserver::new(config, &estimator, 20, Arc::new(model)).unwrap(),
        ),
        ResidualSource::Auto => Box::new(auto_on(model)),
    }
}

/// Drives `observer` along `y = 0` at 5 m/s for `steps` steps: the true pose moves by the
/// model's step plus `drift` per step and is measured with Gaussian noise of `noise` on x
/// and y (a tenth of it in radians on the yaw). Returns the estimates applied.
fn drive(observer: &mut dyn Observer, drift: [f64; 3], noise: f64, steps: usize) -> Vec<[f64; 3]> {
    drive_with_noise(observer, drift, &|_| noise, steps, &mut |_| {})
}

/// [`drive`] with the noise's standard deviation `noise(k)` at step `k` (the same draws),
/// `inspect` called with the observer after each step.
fn drive_with_noise<O: Observer + ?Sized>(
    observer: &mut O,
    drift: [f64; 3],
    noise: &dyn Fn(usize) -> f64,
    steps: usize,
    inspect: &mut dyn FnMut(&O),
) -> Vec<[f64; 3]> {
    let mut rng = ChaCha8Rng::seed_from_u64(41);
    let mut gaussian = move || -> f64 { (0..12).map(|_| rng.random::<f64>()).sum::<f64>() - 6.0 };
    let command = Command::new(5.0, 0.0);
    let mut truth = Pose::new(0.0, 0.0, 0.0);
    let mut measured = truth;
    let mut estimate = vec![0.0; 3];
    let mut estimates = Vec::with_capacity(steps);
    for k in 0..steps {
        let next_truth = Pose::new(
            truth.x + DT * command.v + drift[0],
            truth.y + drift[1],
            truth.yaw + drift[2],
        );
        let noise = noise(k);
        let next_measured = Pose::new(
            next_truth.x + noise * gaussian(),
            next_truth.y + noise * gaussian(),
            next_truth.yaw + 0.1 * noise * gaussian(),
        );
        let outputs = vec![measured.to_vec()];
        let reference = ReferenceSample {
            t: k as f64 * DT,
            pose: Pose::new(truth.x, 0.0, 0.0),
            command,
            curvature: 0.0,
        };
        let step = ObservedStep {
            step: k + 1,
            window: Window {
                outputs: &outputs,
                inputs: &[],
            },
            pose: measured,
            reference: &reference,
            command,
            measured: next_measured,
        };
        observer
            .observe_into(&step, &mut estimate)
            .expect("observe");
        inspect(observer);
        estimates.push([estimate[0], estimate[1], estimate[2]]);
        truth = next_truth;
        measured = next_measured;
    }
    estimates
}

fn mean_lateral(estimates: &[[f64; 3]]) -> f64 {
    estimates.iter().map(|e| e[1]).sum::<f64>() / estimates.len() as f64
}

#[test]
fn noise_free_the_estimate_converges_on_the_drift() {
    let drift = [0.0, 0.01, 0.0];
    let estimates = drive(&mut *observer(ResidualSource::Estimate), drift, 0.0, 200);
    for e in &estimates[150..] {
        assert!((e[1] - drift[1]).abs() < 0.02 * drift[1], "{e:?}");
        assert!(e[0].abs() < 1e-4 && e[2].abs() < 1e-5, "{e:?}");
    }
}

#[test]
fn under_noise_it_learns_a_drift_the_lifts_residual_cannot_tell_from_it() {
    // A drift of 3 mm per step under 1 cm of noise: the lift's residual carries the noise of
    // two measurements (1.4 cm), and its noise band applies nothing; the filter's correction
    // carries a fraction of it.
    let drift = [0.0, 0.003, 0.0];
    let lift = drive(&mut *observer(ResidualSource::Lift), drift, 0.01, 400);
    let estimate = drive(&mut *observer(ResidualSource::Estimate), drift, 0.01, 400);
    let (lift_mean, estimate_mean) = (mean_lateral(&lift[200..]), mean_lateral(&estimate[200..]));
    assert!(
        (estimate_mean - drift[1]).abs() < 0.25 * drift[1],
        "estimate {estimate_mean}, lift {lift_mean}"
    );
    assert!(
        (estimate_mean - drift[1]).abs() < 0.5 * (lift_mean - drift[1]).abs(),
        "estimate {estimate_mean}, lift {lift_mean}"
    );
}

#[test]
fn under_noise_alone_it_applies_next_to_nothing() {
    let estimates = drive(
        &mut *observer(ResidualSource::Estimate),
        [0.0; 3],
        0.01,
        400,
    );
    let late = &estimates[50..];
    let rms =
        (late.iter().map(|e| e[0] * e[0] + e[1] * e[1]).sum::<f64>() / late.len() as f64).sqrt();
    // A hundredth of the 1 cm of noise on each axis.
    assert!(rms < 1e-4, "{rms}");
}

/// A first step from the origin at 5 m/s (the window the pose at 0, the next pose 0.5 m
/// ahead) over `outputs` and `reference` ([`first_step_parts`]).
fn first_step<'a>(outputs: &'a [Vec<f64>], reference: &'a ReferenceSample) -> ObservedStep<'a> {
    ObservedStep {
        step: 1,
        window: Window {
            outputs,
            inputs: &[],
        },
        pose: Pose::default(),
        reference,
        command: reference.command,
        measured: Pose::new(0.5, 0.0, 0.0),
    }
}

/// The window and the reference [`first_step`] borrows.
fn first_step_parts() -> (Vec<Vec<f64>>, ReferenceSample) {
    (
        vec![vec![0.0, 0.0, 0.0]],
        ReferenceSample {
            t: 0.0,
            pose: Pose::default(),
            command: Command::new(5.0, 0.0),
            curvature: 0.0,
        },
    )
}

#[test]
fn bad_shapes_are_typed_errors_not_panics() {
    let config = RbfObserverConfig {
        output_dim: 2,
        ..ObserverSpec::default().observer_config()
    };
    assert!(
        EstimatedResidualObserver::new(config, &EstimatorConfig::default(), 20, Arc::new(model()))
            .is_err()
    );
    let (outputs, reference) = first_step_parts();
    let step = first_step(&outputs, &reference);
    // The filter's window must have the model's length.
    let long = vec![vec![0.0; 3], vec![0.0; 3]];
    let wrong = ObservedStep {
        window: Window {
            outputs: &long,
            inputs: &[],
        },
        ..step
    };
    assert!(
        observer(ResidualSource::Estimate)
            .observe_into(&wrong, &mut [0.0; 3])
            .is_err()
    );
    // Both the filter's observer and "auto": an estimate buffer of the wrong length and a
    // non-finite pose are errors, and each goes on from a good step after them.
    for mut observer in [
        observer(ResidualSource::Estimate),
        observer_on(ResidualSource::Auto, model_with_error()),
    ] {
        assert!(observer.observe_into(&step, &mut [0.0; 2]).is_err());
        let nan = ObservedStep {
            measured: Pose::new(f64::NAN, 0.0, 0.0),
            ..step
        };
        assert!(observer.observe_into(&nan, &mut [0.0; 3]).is_err());
        let mut estimate = [1.0; 3];
        observer
            .observe_into(&step, &mut estimate)
            .expect("a good step");
        assert_eq!(estimate, [0.0; 3]);
    }
}

/// [`model`] with a one-step residual covariance of 1 mm per position axis (and 0.1 mrad on
/// the yaw): the model's own error the `auto` rule weighs the measured noise against.
fn model_with_error() -> MatrixModel {
    let sigma = Mat::from_fn(3, 3, |i, j| match (i, j) {
        (0, 0) | (1, 1) => 1e-6,
        (2, 2) => 1e-8,
        _ => 0.0,
    });
    MatrixModel {
        process_noise: Some(sigma),
        ..model()
    }
}

/// `"auto"` with each source's default settings on `model`, as the concrete type.
fn auto_on(model: MatrixModel) -> AutoResidualObserver {
    let spec = ObserverSpec::default();
    AutoResidualObserver::new(
        spec.observer_config_for(ResidualSource::Lift),
        spec.observer_config_for(ResidualSource::Estimate),
        &EstimatorConfig::default(),
        20,
        Arc::new(model),
    )
    .unwrap()
}

#[test]
fn auto_applies_the_lifts_estimate_noise_free_and_the_filters_under_noise() {
    let drift = [0.0, 0.003, 0.0];
    let run = |residual: ResidualSource, noise: f64, steps: usize| {
        drive(
            &mut *observer_on(residual, model_with_error()),
            drift,
            noise,
            steps,
        )
    };
    // Noise-free, the measured poses' third differences vanish: the lift's estimates, bit for
    // bit, at every step.
    assert_eq!(
        run(ResidualSource::Auto, 0.0, 200),
        run(ResidualSource::Lift, 0.0, 200)
    );
    // Under 1 cm of noise (twice 1 cm^2 against the model's 1 mm^2): the lift's estimates
    // until the spread's window of 50 third differences is full (the first 52 steps: the
    // 53rd measured pose gives the 50th), the filter's from then on, bit for bit.
    let lift = run(ResidualSource::Lift, 0.01, 300);
    let estimate = run(ResidualSource::Estimate, 0.01, 300);
    let mut auto = auto_on(model_with_error());
    let chosen = drive(&mut auto, drift, 0.01, 300);
    assert_eq!(chosen[..52], lift[..52]);
    assert_eq!(chosen[52..], estimate[52..]);
    assert_eq!(auto.applied(), AppliedResidual::Estimate);
    assert_eq!(auto.estimate_share(), (248, 300));
    // And the filter's estimate is the one that finds the drift (the previous test).
    assert!((mean_lateral(&chosen[200..]) - drift[1]).abs() < 0.25 * drift[1]);
    assert!(auto.estimate_observer().is_some());
    // Without the model's error in the file there is nothing to weigh the noise against:
    // the lift's estimates throughout, and no filter is built.
    let lift = drive(&mut *observer(ResidualSource::Lift), drift, 0.01, 300);
    let auto = drive(&mut *observer(ResidualSource::Auto), drift, 0.01, 300);
    assert_eq!(auto, lift);
    assert!(auto_on(model()).estimate_observer().is_none());
}

/// Noise that appears in the middle of a run: the filter's observer pauses once the first
/// window shows a noise-free sensor, starts afresh when the noise shows, and its estimate is
/// applied only after it has run a window of its own; until then the lift's, bit for bit.
#[test]
fn auto_restarts_the_filter_when_noise_appears() {
    let drift = [0.0, 0.003, 0.0];
    let noise = |k: usize| if k < 100 { 0.0 } else { 0.01 };
    let lift = drive_with_noise(
        &mut *observer_on(ResidualSource::Lift, model_with_error()),
        drift,
        &noise,
        400,
        &mut |_| {},
    );
    let mut auto = auto_on(model_with_error());
    let mut states = Vec::with_capacity(400);
    let chosen = drive_with_noise(&mut auto, drift, &noise, 400, &mut |observer| {
        states.push((observer.filter_running(), observer.applied()));
    });
    // The first window: the filter runs; then it pauses, noise-free.
    assert!(states[..52].iter().all(|&(running, _)| running));
    let paused = states
        .iter()
        .position(|&(running, _)| !running)
        .expect("a pause");
    assert_eq!(paused, 53);
    // It starts again once the noise dominates the window's median, some 25 noisy steps in.
    let restart = paused
        + states[paused..]
            .iter()
            .position(|&(running, _)| running)
            .expect("a restart");
    assert!((110..=140).contains(&restart), "restarted at {restart}");
    // Its estimate is applied after a window of its own (50 steps), the lift's before, bit
    // for bit.
    let first = states
        .iter()
        .position(|&(_, applied)| applied == AppliedResidual::Estimate)
        .expect("the filter's estimate applied");
    assert_eq!(first, restart + 49);
    assert_eq!(chosen[..first], lift[..first]);
    assert!(
        states[first..]
            .iter()
            .all(|&(running, applied)| running && applied == AppliedResidual::Estimate)
    );
    assert_eq!(auto.estimate_share(), (400 - first, 400));
}
