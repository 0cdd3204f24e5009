//! The RBF observer learning from a Kalman filter's estimate (`[observer] residual =
//! "estimate"`, `tracking::estimated_residual`) on a hand-written world-frame kinematic model
//! driven along a line with a known drift per step: noise-free it converges on the drift (the
//! fixed point of the filter's prior moved by the estimate); with 1 cm of pose noise it learns
//! a drift that the lift's residual cannot tell from the noise, and with noise alone it
//! applies next to nothing.

use faer::Mat;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;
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

/// The observer `residual` selects, with that source's default band and update law.
fn observer(residual: ResidualSource) -> Box<dyn Observer> {
    let spec = ObserverSpec {
        residual,
        ..ObserverSpec::default()
    };
    let config: RbfObserverConfig = spec.observer_config();
    let model = Arc::new(model());
    match residual {
        ResidualSource::Lift => Box::new(RbfDisturbanceObserver::new(config, model).unwrap()),
        ResidualSource::Estimate => Box::new(
            EstimatedResidualObserver::new(config, &EstimatorConfig::default(), 20, model).unwrap(),
        ),
    }
}

/// Drives `observer` along `y = 0` at 5 m/s for `steps` steps: the true pose moves by the
/// model's step plus `drift` per step and is measured with Gaussian noise of `noise` on x
/// and y (a tenth of it in radians on the yaw). Returns the estimates applied.
fn drive(observer: &mut dyn Observer, drift: [f64; 3], noise: f64, steps: usize) -> Vec<[f64; 3]> {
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
    let mut observer = observer(ResidualSource::Estimate);
    let outputs = vec![vec![0.0, 0.0, 0.0]];
    let reference = ReferenceSample {
        t: 0.0,
        pose: Pose::default(),
        command: Command::new(5.0, 0.0),
        curvature: 0.0,
    };
    let step = ObservedStep {
        step: 1,
        window: Window {
            outputs: &outputs,
            inputs: &[],
        },
        pose: Pose::default(),
        reference: &reference,
        command: reference.command,
        measured: Pose::new(0.5, 0.0, 0.0),
    };
    // An estimate buffer of the wrong length, a window of the wrong length, a non-finite pose.
    assert!(observer.observe_into(&step, &mut [0.0; 2]).is_err());
    let long = vec![vec![0.0; 3], vec![0.0; 3]];
    let wrong = ObservedStep {
        window: Window {
            outputs: &long,
            inputs: &[],
        },
        ..step
    };
    assert!(observer.observe_into(&wrong, &mut [0.0; 3]).is_err());
    let nan = ObservedStep {
        measured: Pose::new(f64::NAN, 0.0, 0.0),
        ..step
    };
    assert!(observer.observe_into(&nan, &mut [0.0; 3]).is_err());
    // And it goes on from a good step after them.
    let mut estimate = [1.0; 3];
    observer
        .observe_into(&step, &mut estimate)
        .expect("a good step");
    assert_eq!(estimate, [0.0; 3]);
}
