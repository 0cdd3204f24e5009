//! Integration tests of the public API: exact recovery of known systems, model files, the
//! rollout, evaluation, and every bad-input error.

use crate::common;
use faer::Mat;
use koopman_edmd::{
    EvaluationConfig, Frame, InputRateLimit, KoopmanError, KoopmanModel, ModelSpec, Observable,
    Persistence, RateSelection, ResponseCase, Scaling, Solver, Structure, h_step_scores,
    h_step_scores_per_run, input_response_error, select_rate_limit,
};
use rand::RngExt;
use tracking_core::{Dataset, InputTransform, LiftedModel, Model, Pose, Run, Window};

fn unscaled(observables: Vec<Observable>) -> ModelSpec {
    ModelSpec {
        scaling: Scaling::None,
        ..ModelSpec::with_observables(observables)
    }
}

/// Fits `data` with the default spec on the outputs alone.
fn fit_on_outputs(data: &Dataset) -> KoopmanModel {
    KoopmanModel::fit(data, &ModelSpec::with_observables(vec![Observable::Output])).expect("fit")
}

const A_TRUE: [[f64; 2]; 2] = [[0.9, 0.2], [-0.1, 0.8]];
const B_TRUE: [f64; 2] = [0.5, -0.3];

fn linear_data(seed: u64) -> Dataset {
    common::simulate(4, 30, 2, 1, seed, |x, u, _| {
        (0..2)
            .map(|i| A_TRUE[i][0] * x[0] + A_TRUE[i][1] * x[1] + B_TRUE[i] * u[0])
            .collect()
    })
}

#[test]
fn linear_system_is_recovered_with_state_only_lifting() {
    let data = linear_data(1);
    for solver in [Solver::Qr, Solver::NormalEquations] {
        let spec = ModelSpec {
            solver,
            ..unscaled(vec![Observable::Output])
        };
        let model = KoopmanModel::fit(&data, &spec).expect("fit");
        for i in 0..2 {
            for j in 0..2 {
                assert!(
                    (model.a()[(i, j)] - A_TRUE[i][j]).abs() < 1e-9,
                    "{solver:?} A"
                );
            }
            assert!((model.b()[(i, 0)] - B_TRUE[i]).abs() < 1e-9, "{solver:?} B");
        }
        // The streaming residual comes from ||Y||^2 - 2 tr(K'V) + tr(K'GK): about sqrt(eps).
        let tolerance = if solver == Solver::Qr { 1e-12 } else { 1e-6 };
        assert!(model.training().residual < tolerance);
        // Eigenvalues 0.85 +- 0.1323i: modulus sqrt(det A) = sqrt(0.74).
        assert!((model.training().spectral_radius - 0.74f64.sqrt()).abs() < 1e-9);
    }
}

#[test]
fn range_scaling_does_not_change_the_recovered_system() {
    // Scaling is a pure column scaling of linear observables, folded back into A, B, C: the
    // predictor is the same.
    let data = linear_data(2);
    let model = fit_on_outputs(&data);
    let predicted = model
        .predict_outputs(&[vec![0.3, -0.2]], &[], &[vec![1.0]])
        .expect("predict");
    let expected = [0.9 * 0.3 + 0.2 * -0.2 + 0.5, -0.1 * 0.3 + 0.8 * -0.2 - 0.3];
    assert!((predicted[0][0] - expected[0]).abs() < 1e-9);
    assert!((predicted[0][1] - expected[1]).abs() < 1e-9);
}

#[test]
fn system_linear_in_chosen_observables_is_recovered_exactly() {
    // x1+ = a x1, x2+ = b x2 + c x1^2 + u is linear in z = [x1, x2, x1^2]:
    // A = [[a, 0, 0], [0, b, c], [0, 0, a^2]], B = [0, 1, 0]'.
    let (a, b, c) = (0.9, 0.5, -0.7);
    let data = common::simulate(3, 40, 2, 1, 3, |x, u, _| {
        vec![a * x[0], b * x[1] + c * x[0] * x[0] + u[0]]
    });
    let spec = unscaled(vec![
        Observable::Output,
        Observable::Polynomial {
            degree: 2,
            components: vec![0],
        },
    ]);
    let model = KoopmanModel::fit(&data, &spec).expect("fit");
    let expected_a = [[a, 0.0, 0.0], [0.0, b, c], [0.0, 0.0, a * a]];
    for i in 0..3 {
        for j in 0..3 {
            assert!((model.a()[(i, j)] - expected_a[i][j]).abs() < 1e-10);
        }
    }
    let expected_b = [0.0, 1.0, 0.0];
    for i in 0..3 {
        assert!((model.b()[(i, 0)] - expected_b[i]).abs() < 1e-10);
    }
    // C selects the state.
    assert_eq!(model.c()[(0, 0)], 1.0);
    assert_eq!(model.c()[(1, 1)], 1.0);
    assert_eq!(model.c()[(0, 2)], 0.0);
}

#[test]
fn bilinear_system_is_recovered_exactly() {
    // x+ = 0.9 x + 0.2 u + 0.3 u x (scalar): A = 0.9, B = 0.2, N = 0.3.
    let data = common::simulate(3, 30, 1, 1, 4, |x, u, _| {
        vec![0.9 * x[0] + 0.2 * u[0] + 0.3 * u[0] * x[0]]
    });
    let spec = ModelSpec {
        structure: Structure::Bilinear,
        ..unscaled(vec![Observable::Output])
    };
    let model = KoopmanModel::fit(&data, &spec).expect("fit");
    assert!((model.a()[(0, 0)] - 0.9).abs() < 1e-10);
    assert!((model.b()[(0, 0)] - 0.2).abs() < 1e-10);
    assert!((model.bilinear()[0][(0, 0)] - 0.3).abs() < 1e-10);
}

#[test]
fn coarser_stride_fits_the_two_step_map() {
    // Inputs held over pairs of steps: x(k+2) = a^2 x(k) + (a + 1) b u.
    let (a, b) = (0.8, 0.5);
    let mut data = common::simulate(2, 40, 1, 1, 5, |x, u, _| vec![a * x[0] + b * u[0]]);
    for run in &mut data.runs {
        for k in (1..run.inputs.len()).step_by(2) {
            run.inputs[k] = run.inputs[k - 1].clone();
        }
        for k in 0..run.inputs.len() {
            run.outputs[k + 1] = vec![a * run.outputs[k][0] + b * run.inputs[k][0]];
        }
    }
    // Only offset 0 sees held pairs; keep it by dropping the first sample of offset 1 runs.
    let spec = ModelSpec {
        stride: 2,
        ..unscaled(vec![Observable::Output])
    };
    let even_only = Dataset {
        runs: data
            .runs
            .iter()
            .map(|run| {
                let coarse = koopman_edmd::resample_dataset(
                    &Dataset {
                        runs: vec![run.clone()],
                    },
                    2,
                )
                .expect("resample");
                let mut fine = coarse.runs[0].clone();
                fine.dt = 0.1;
                // Back to a run that stride 1 reads as the coarse one.
                fine
            })
            .collect(),
    };
    let model = KoopmanModel::fit(&even_only, &unscaled(vec![Observable::Output])).expect("fit");
    assert!((model.a()[(0, 0)] - a * a).abs() < 1e-10);
    assert!((model.b()[(0, 0)] - (a + 1.0) * b).abs() < 1e-10);
    // The stride option itself gives a model at twice the sample time.
    let strided = KoopmanModel::fit(&data, &spec).expect("fit");
    assert!((strided.sample_time() - 0.2).abs() < 1e-12);
}

/// Kinematic unicycle data `(x, y, yaw)` with inputs `(v, delta)`, yaw rate `v tan(delta)`.
fn car_data(runs: usize, steps: usize, seed: u64) -> Dataset {
    let dt = 0.05;
    common::seeded_runs(runs, dt, seed, |rng| {
        let mut pose = [
            rng.random_range(-5.0..5.0),
            rng.random_range(-5.0..5.0),
            0.0,
        ];
        pose[2] = rng.random_range(-3.0..3.0);
        let mut outputs = vec![pose.to_vec()];
        let mut inputs = Vec::new();
        let mut command = [1.0, 0.0];
        for k in 0..steps {
            if k % 10 == 0 {
                command = [rng.random_range(0.5..2.0), rng.random_range(-0.4..0.4)];
            }
            let (v, delta) = (command[0], command[1]);
            let yaw_rate = v * f64::tan(delta);
            // Exact arc over the step.
            let yaw_next = pose[2] + yaw_rate * dt;
            if yaw_rate.abs() > 1e-12 {
                pose[0] += v / yaw_rate * (yaw_next.sin() - pose[2].sin());
                pose[1] -= v / yaw_rate * (yaw_next.cos() - pose[2].cos());
            } else {
                pose[0] += v * dt * pose[2].cos();
                pose[1] += v * dt * pose[2].sin();
            }
            pose[2] = yaw_next;
            outputs.push(pose.to_vec());
            inputs.push(command.to_vec());
        }
        (outputs, inputs)
    })
}

fn car_spec(frame: Frame) -> ModelSpec {
    ModelSpec {
        frame,
        frame_lags: if frame == Frame::Pose {
            vec![0, 1, 3, 6]
        } else {
            vec![0]
        },
        input_transform: InputTransform::SpeedTimesTanSteer,
        structure: Structure::Bilinear,
        ridge: 1e-9,
        ..ModelSpec::with_observables(vec![
            Observable::Output,
            Observable::Constant,
            Observable::SinCos {
                components: vec![2],
            },
            Observable::InputDelays {
                components: vec![0, 1],
                delays: 2,
            },
        ])
    }
}

#[test]
fn a_frame_lag_no_run_is_long_enough_for_is_refused() {
    // 6 runs of 60 transitions: a lag of 60 adds no pair (the pairs of the other lags would
    // be fitted in silence).
    let data = car_data(6, 60, 6);
    for lag in [60, 100_000_000] {
        let spec = ModelSpec {
            frame_lags: vec![0, lag],
            ..car_spec(Frame::Pose)
        };
        match KoopmanModel::fit(&data, &spec) {
            Err(KoopmanError::InvalidSetting { name, reason }) => {
                assert_eq!(name, "frame_lags");
                assert!(reason.contains(&format!("lag {lag} ")), "{reason}");
            }
            other => panic!("lag {lag}: {other:?}"),
        }
    }
    let shorter = ModelSpec {
        frame_lags: vec![0, 59],
        ..car_spec(Frame::Pose)
    };
    assert!(KoopmanModel::fit(&data, &shorter).is_ok());
}

#[test]
fn prediction_equals_hand_written_rollout() {
    let data = car_data(6, 60, 6);
    let model = KoopmanModel::fit(&data, &car_spec(Frame::World)).expect("fit");
    let run = &data.runs[2];
    let window = run.window(10, model.history()).expect("window");
    let future = &run.inputs[10..20];
    let predicted = model.predict(window, future).expect("predict");
    let lifted = model.lift(window).expect("lift");
    assert!(lifted.frame.is_none());
    let n = model.lifted_dim();
    let mut z = Mat::from_fn(n, 1, |i, _| lifted.z[i]);
    for (step, command) in future.iter().enumerate() {
        let u = [command[0], command[0] * command[1].tan()];
        let mut next = model.a() * &z;
        for i in 0..n {
            for j in 0..2 {
                next[(i, 0)] += model.b()[(i, j)] * u[j];
                for l in 0..n {
                    next[(i, 0)] += u[j] * model.bilinear()[j][(i, l)] * z[(l, 0)];
                }
            }
        }
        z = next;
        let y = model.c() * &z;
        for c in 0..3 {
            assert!((y[(c, 0)] - predicted[step][c]).abs() < 1e-10);
        }
    }
}

#[test]
fn pose_frame_prediction_is_equivariant_under_rigid_motion() {
    let data = car_data(8, 60, 7);
    let model = KoopmanModel::fit(&data, &car_spec(Frame::Pose)).expect("fit");
    let run = &data.runs[0];
    let history = model.history();
    let window = run.window(20, history).expect("window");
    let future = &run.inputs[20..40];
    let predicted = model.predict(window, future).expect("predict");
    // Move the whole window by a rigid motion: predictions must move with it.
    let motion = Pose::new(30.0, -12.0, 1.1);
    let moved: Vec<Vec<f64>> = window
        .outputs
        .iter()
        .map(|y| Pose::new(y[0], y[1], y[2]).from_frame(motion).to_vec())
        .collect();
    let moved_window = Window {
        outputs: &moved,
        inputs: window.inputs,
    };
    let moved_prediction = model.predict(moved_window, future).expect("predict");
    for (p, q) in predicted.iter().zip(&moved_prediction) {
        let expected = Pose::new(p[0], p[1], p[2]).from_frame(motion);
        assert!((q[0] - expected.x).abs() < 1e-9);
        assert!((q[1] - expected.y).abs() < 1e-9);
        assert!((q[2] - expected.yaw).abs() < 1e-9);
    }
    assert!(model.lift(window).expect("lift").frame.is_some());
    // And the bilinear pose-frame model predicts the arc well over 1 s.
    let truth = &run.outputs[40];
    let last = predicted.last().expect("20 steps");
    assert!(
        (last[0] - truth[0]).hypot(last[1] - truth[1]) < 0.05,
        "{last:?} vs {truth:?}"
    );
}

#[test]
fn model_file_round_trip_is_bit_exact() {
    let data = car_data(4, 50, 8);
    let spec = ModelSpec {
        observables: vec![
            Observable::Output,
            Observable::Constant,
            Observable::Rbf {
                kernel: koopman_edmd::RbfKernel::ThinPlate,
                count: 5,
                width: 0.7,
                components: vec![2],
                selection: koopman_edmd::CentreSelection::KmeansPlusPlus,
                seed: 3,
                centres: None,
            },
            Observable::FilteredInputs {
                components: vec![0],
                time_constants: vec![0.2],
                window_factor: 3.0,
            },
        ],
        ..car_spec(Frame::World)
    };
    let model = KoopmanModel::fit(&data, &spec).expect("fit");
    let bytes = model.to_bytes().expect("encode");
    let loaded = KoopmanModel::from_bytes(&bytes).expect("decode");
    assert_eq!(loaded.to_bytes().expect("encode"), bytes);
    for i in 0..model.lifted_dim() {
        for j in 0..model.lifted_dim() {
            assert_eq!(model.a()[(i, j)].to_bits(), loaded.a()[(i, j)].to_bits());
        }
    }
    let from_json = KoopmanModel::from_json(&model.to_json().expect("json")).expect("parse");
    assert_eq!(from_json.to_bytes().expect("encode"), bytes);
    // The commands' ranges over the training data, each its min and max, kept by the file.
    let mut expected = [[f64::INFINITY, f64::NEG_INFINITY]; 2];
    for u in data.runs.iter().flat_map(|run| &run.inputs) {
        for (range, &value) in expected.iter_mut().zip(u) {
            *range = [range[0].min(value), range[1].max(value)];
        }
    }
    assert_eq!(model.training().command_ranges, expected);
    assert_eq!(loaded.training().command_ranges, expected);
    // A description written before the ranges were recorded reads with none.
    let mut older: serde_json::Value =
        serde_json::from_str(&model.to_json().expect("json")).expect("v");
    older["training"]
        .as_object_mut()
        .expect("the training metadata")
        .remove("command_ranges")
        .expect("recorded");
    let older = KoopmanModel::from_json(&older.to_string()).expect("an older description");
    assert!(older.training().command_ranges.is_empty());
    // The JSON carries A, B, C and the centres for other languages.
    let value: serde_json::Value =
        serde_json::from_str(&model.to_json().expect("json")).expect("v");
    assert_eq!(
        value["A"].as_array().map(Vec::len),
        Some(model.lifted_dim())
    );
    assert!(value["lifting"]["observables"][2]["centres"].is_array());
    // Predictions agree bit for bit.
    let run = &data.runs[1];
    let window = run.window(12, model.history()).expect("window");
    assert_eq!(
        model.predict(window, &run.inputs[12..20]).expect("p"),
        loaded.predict(window, &run.inputs[12..20]).expect("p")
    );
}

#[test]
fn bad_model_files_are_typed_errors() {
    let data = linear_data(9);
    let model = fit_on_outputs(&data);
    let bytes = model.to_bytes().expect("encode");
    // Header: magic (8), version (4), payload length (8), CRC-32 of the payload (4).
    assert!(matches!(
        KoopmanModel::from_bytes(&bytes[..bytes.len() - 7]),
        Err(KoopmanError::PayloadLength { .. })
    ));
    assert!(matches!(
        KoopmanModel::from_bytes(&bytes[..5]),
        Err(KoopmanError::FileTooShort { len: 5, .. })
    ));
    assert!(matches!(
        KoopmanModel::from_bytes(&bytes[..20]),
        Err(KoopmanError::FileTooShort {
            len: 20,
            needed: 24
        })
    ));
    let mut foreign = bytes.clone();
    foreign[..4].copy_from_slice(b"\x89PNG");
    assert!(matches!(
        KoopmanModel::from_bytes(&foreign),
        Err(KoopmanError::BadMagic { .. })
    ));
    let mut newer = bytes.clone();
    newer[8..12].copy_from_slice(&4u32.to_le_bytes());
    assert!(matches!(
        KoopmanModel::from_bytes(&newer),
        Err(KoopmanError::UnsupportedVersion {
            found: 4,
            supported: 3
        })
    ));
    // Files of the first two formats (before input rate limits; before the checksum) are
    // refused for their version, whatever follows.
    for version in [1u32, 2] {
        let mut older = bytes[..12].to_vec();
        older[8..12].copy_from_slice(&version.to_le_bytes());
        older.extend_from_slice(&[1, 1, 1]);
        assert!(matches!(
            KoopmanModel::from_bytes(&older),
            Err(KoopmanError::UnsupportedVersion {
                found,
                supported: 3
            }) if found == version
        ));
    }
    // A framed payload (right length and checksum) with a matrix declaring 2^40 values:
    // refused by the decoding limit.
    let mut payload = vec![1, 1]; // rows, cols (varints)
    payload.push(253); // u64 varint marker
    payload.extend_from_slice(&(1u64 << 40).to_le_bytes());
    let mut huge = bytes[..12].to_vec();
    huge.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    huge.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
    huge.extend_from_slice(&payload);
    assert!(matches!(
        KoopmanModel::from_bytes(&huge),
        Err(KoopmanError::Decode { .. })
    ));
    // A corrupted payload byte is caught by the checksum.
    let mut corrupted = bytes.clone();
    corrupted[24] ^= 0x10;
    assert!(matches!(
        KoopmanModel::from_bytes(&corrupted),
        Err(KoopmanError::ChecksumMismatch { .. })
    ));
    assert!(matches!(
        KoopmanModel::from_json("{\"A\": [[1.0]]}"),
        Err(KoopmanError::Decode { .. })
    ));
}

#[test]
fn bad_training_data_are_typed_errors() {
    let spec = ModelSpec::with_observables(vec![Observable::Output, Observable::Constant]);
    // NaN and infinite values.
    let mut nan = linear_data(10);
    nan.runs[1].outputs[3][1] = f64::NAN;
    assert!(matches!(
        KoopmanModel::fit(&nan, &spec),
        Err(KoopmanError::Core(
            tracking_core::CoreError::NonFinite { .. }
        ))
    ));
    let mut infinite = linear_data(10);
    infinite.runs[0].inputs[2][0] = f64::INFINITY;
    assert!(matches!(
        KoopmanModel::fit(&infinite, &spec),
        Err(KoopmanError::Core(
            tracking_core::CoreError::NonFinite { .. }
        ))
    ));
    // Fewer samples than lifted dimensions.
    let short = Dataset {
        runs: vec![Run {
            dt: 0.1,
            outputs: linear_data(10).runs[0].outputs[..4].to_vec(),
            inputs: linear_data(10).runs[0].inputs[..3].to_vec(),
        }],
    };
    assert!(matches!(
        KoopmanModel::fit(&short, &spec),
        Err(KoopmanError::TooFewSamples {
            samples: 3,
            columns: 4
        })
    ));
    // A lifting that looks further back than any run is long: named as such, not as too few
    // samples.
    let deep = ModelSpec::with_observables(vec![
        Observable::Output,
        Observable::OutputDelays {
            components: vec![0],
            delays: 40,
        },
    ]);
    match KoopmanModel::fit(&linear_data(10), &deep) {
        Err(KoopmanError::InvalidSetting { name, reason }) => {
            assert_eq!(name, "lifting history");
            assert!(reason.contains("40 steps back"), "{reason}");
        }
        other => panic!("{other:?}"),
    }
    // A filter time constant of 1e20 s would look back more steps than a window can count:
    // refused naming the observable (it overflowed the window arithmetic).
    let far = ModelSpec::with_observables(vec![
        Observable::Output,
        Observable::FilteredInputs {
            components: vec![0],
            time_constants: vec![1e20, 1.0],
            window_factor: 3.0,
        },
    ]);
    match KoopmanModel::fit(&linear_data(10), &far) {
        Err(KoopmanError::InvalidSetting { name, reason }) => {
            assert_eq!(name, "observables[1]");
            assert!(reason.contains("more than 100000"), "{reason}");
        }
        other => panic!("{other:?}"),
    }
    // The same observable twice adds only equal columns.
    let twice = ModelSpec::with_observables(vec![
        Observable::Output,
        Observable::Constant,
        Observable::Constant,
    ]);
    match KoopmanModel::fit(&linear_data(10), &twice) {
        Err(KoopmanError::InvalidSetting { name, reason }) => {
            assert_eq!(name, "observables[2]");
            assert!(reason.contains("observables[1]"), "{reason}");
        }
        other => panic!("{other:?}"),
    }
    // A constant input column cannot be identified, with or without a ridge.
    let mut constant = linear_data(10);
    for run in &mut constant.runs {
        run.inputs.iter_mut().for_each(|u| u[0] = 0.4);
    }
    for ridge in [0.0, 1e-6] {
        let spec = ModelSpec {
            ridge,
            ..spec.clone()
        };
        assert!(matches!(
            KoopmanModel::fit(&constant, &spec),
            Err(KoopmanError::ConstantInput { index: 0, value }) if value == 0.4
        ));
    }
    // Exactly dependent columns without a ridge (one component delayed twice in one
    // observable; the same observable twice is refused above): rank deficiency naming the
    // columns and suggesting a ridge; a ridge makes it fit.
    let duplicated = ModelSpec::with_observables(vec![
        Observable::Output,
        Observable::Constant,
        Observable::OutputDelays {
            components: vec![0, 0],
            delays: 1,
        },
    ]);
    match KoopmanModel::fit(&linear_data(10), &duplicated) {
        Err(error @ KoopmanError::RankDeficient { .. }) => {
            let message = error.to_string();
            assert!(
                message.contains("ridge") && message.contains("rank 5 of 6"),
                "{message}"
            );
        }
        other => panic!("expected rank deficiency, got {other:?}"),
    }
    let ridged = ModelSpec {
        ridge: 1e-6,
        ..duplicated
    };
    assert!(KoopmanModel::fit(&linear_data(10), &ridged).is_ok());
    // Mismatched columns between runs.
    let mut mismatched = linear_data(10);
    mismatched.runs[2]
        .outputs
        .iter_mut()
        .for_each(|y| y.push(0.0));
    assert!(matches!(
        KoopmanModel::fit(&mismatched, &spec),
        Err(KoopmanError::Core(
            tracking_core::CoreError::InvalidData { .. }
        ))
    ));
    // A component index beyond the data.
    let out_of_range = ModelSpec::with_observables(vec![Observable::SinCos {
        components: vec![5],
    }]);
    assert!(matches!(
        KoopmanModel::fit(&linear_data(10), &out_of_range),
        Err(KoopmanError::InvalidSetting { .. })
    ));
}

#[test]
fn unreadable_specs_are_typed_errors() {
    let simplest = ModelSpec::from_json(r#"{"observables": ["state"]}"#).expect("simplest spec");
    assert_eq!(simplest.observables, vec![Observable::Output]);
    for text in [
        "not json",
        r#"{"observables": ["stat"]}"#,
        r#"{"observables": ["state"], "ridg": 1.0}"#,
        r#"{"observables": []}"#,
        r#"{"observables": [{"kind": "rbf", "kernel": "gaussian", "count": 3, "width": -1.0, "components": [0]}]}"#,
        r#"{"observables": ["state"], "ridge": -1.0}"#,
    ] {
        assert!(
            matches!(
                ModelSpec::from_json(text),
                Err(KoopmanError::InvalidSetting { .. })
            ),
            "{text}"
        );
    }
}

#[test]
fn unstable_fit_is_a_warning_not_an_error() {
    let data = common::simulate(2, 20, 1, 1, 11, |x, u, _| vec![1.05 * x[0] + u[0]]);
    let model = fit_on_outputs(&data);
    assert!((model.training().spectral_radius - 1.05).abs() < 1e-9);
    assert_eq!(model.training().warnings.len(), 1);
}

#[test]
fn a_horizon_longer_than_the_runs_names_the_run_length_it_needs() {
    // Runs of 40 transitions (41 samples); a start 5 steps in leaves at most 35 steps.
    let data = car_data(3, 40, 12);
    let persistence = Persistence {
        dt: 0.05,
        output_dim: 3,
        input_dim: 2,
    };
    let fits = EvaluationConfig {
        horizons: vec![35],
        first_start: 5,
    };
    assert!(h_step_scores(&persistence, &data, &fits).is_ok());
    let too_long = EvaluationConfig {
        horizons: vec![2, 36],
        first_start: 5,
    };
    match h_step_scores(&persistence, &data, &too_long) {
        Err(error @ KoopmanError::InvalidSetting { .. }) => {
            let message = error.to_string();
            assert!(message.contains("horizons"), "{message}");
            assert!(message.contains("h = 36"), "{message}");
            assert!(message.contains("at least 42 samples"), "{message}");
            assert!(message.contains("the longest has 41"), "{message}");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn test_data_that_never_move_are_refused_and_one_constant_output_is_not() {
    let persistence = Persistence {
        dt: 0.05,
        output_dim: 3,
        input_dim: 2,
    };
    let config = EvaluationConfig {
        horizons: vec![2],
        first_start: 0,
    };
    // A robot at rest: every score would be 0 / 0.
    let mut rest = car_data(2, 20, 3);
    for run in &mut rest.runs {
        run.outputs.iter_mut().for_each(|y| y.fill(0.0));
        run.inputs.iter_mut().for_each(|u| u.fill(0.0));
    }
    match h_step_scores(&persistence, &rest, &config) {
        Err(KoopmanError::Core(tracking_core::CoreError::InvalidData { what, reason })) => {
            assert_eq!(what, "test data");
            assert!(reason.contains("no output varies"), "{reason}");
        }
        other => panic!("{other:?}"),
    }
    // A straight drive: the yaw is constant, its scores undefined, the others scored.
    let mut straight = rest.clone();
    for run in &mut straight.runs {
        for (k, y) in run.outputs.iter_mut().enumerate() {
            y[0] = 0.1 * k as f64;
        }
    }
    let scores = h_step_scores(&persistence, &straight, &config).expect("scored");
    assert!(scores.scores[0][0].nrmse_range.is_finite());
    assert!(scores.scores[2][0].nrmse_range.is_nan());
}

#[test]
fn persistence_scores_match_their_definitions() {
    let data = car_data(3, 40, 12);
    let persistence = Persistence {
        dt: 0.05,
        output_dim: 3,
        input_dim: 2,
    };
    let config = EvaluationConfig {
        horizons: vec![1, 4],
        first_start: 0,
    };
    let scores = h_step_scores(&persistence, &data, &config).expect("scores");
    // Predicting no change: the RMSE is the RMS of the true change, so skill is 100 %.
    for component in &scores.scores {
        for score in component {
            assert!((score.nrmse_skill - 100.0).abs() < 1e-9);
        }
    }
    // Independent computation of the range NRMSE of yaw at h = 4.
    let (mut sum, mut count) = (0.0, 0.0);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for run in &data.runs {
        for y in &run.outputs {
            lo = lo.min(y[2]);
            hi = hi.max(y[2]);
        }
        for k in 0..=run.transitions() - 4 {
            sum += (run.outputs[k + 4][2] - run.outputs[k][2]).powi(2);
            count += 1.0;
        }
    }
    let expected = 100.0 * (sum / count).sqrt() / (hi - lo);
    assert!((scores.scores[2][1].nrmse_range - expected).abs() < 1e-9);
    assert_eq!(scores.scores[2][1].pairs, count as usize);
}

#[test]
fn exact_model_has_zero_input_response_error() {
    let data = linear_data(13);
    let model = fit_on_outputs(&data);
    let step = |x: &[f64], u: f64| {
        (0..2)
            .map(|i| A_TRUE[i][0] * x[0] + A_TRUE[i][1] * x[1] + B_TRUE[i] * u)
            .collect::<Vec<f64>>()
    };
    let simulate_from = |x0: &[f64], inputs: &[Vec<f64>]| {
        let mut x = x0.to_vec();
        inputs
            .iter()
            .map(|u| {
                x = step(&x, u[0]);
                x.clone()
            })
            .collect::<Vec<_>>()
    };
    let base: Vec<Vec<f64>> = vec![vec![0.1]; 10];
    let perturbed: Vec<Vec<f64>> = vec![vec![0.3]; 10];
    let x0 = vec![0.2, -0.4];
    let case = ResponseCase {
        outputs: vec![x0.clone()],
        inputs: Vec::new(),
        true_base: simulate_from(&x0, &base),
        true_perturbed: simulate_from(&x0, &perturbed),
        base_inputs: base,
        perturbed_inputs: perturbed,
    };
    let error = input_response_error(&model, std::slice::from_ref(&case)).expect("error");
    assert!(error < 1e-6, "{error}");
    // Persistence predicts no response at all: 100 %.
    let persistence = Persistence {
        dt: 0.1,
        output_dim: 2,
        input_dim: 1,
    };
    let error = input_response_error(&persistence, &[case]).expect("error");
    assert!((error - 100.0).abs() < 1e-9);
}

#[test]
fn public_types_are_send_and_sync() {
    fn check<T: Send + Sync>() {}
    check::<KoopmanModel>();
    check::<ModelSpec>();
    check::<KoopmanError>();
}

#[test]
fn h_step_predictions_of_an_exact_model_match_the_data() {
    let data = linear_data(14);
    let model = KoopmanModel::fit(&data, &unscaled(vec![Observable::Output])).expect("fit");
    let run = &data.runs[1];
    let predictions = koopman_edmd::h_step_predictions(&model, run, 4, 0).expect("predictions");
    // Every start index k with k + 4 <= T.
    assert_eq!(predictions.len(), run.transitions() - 4 + 1);
    for (k, predicted) in &predictions {
        for c in 0..2 {
            assert!((predicted[c] - run.outputs[k + 4][c]).abs() < 1e-9);
        }
    }
}

/// `x+ = 0.9 x + 0.5 s` where the actuator state `s` follows the command `u` at most
/// 0.2 units/s (0.02 per 0.1 s step), from a settled start; commands uniform in
/// `[-amplitude, amplitude]`, each held for `hold` steps.
fn rate_limited_data(seed: u64, runs: usize, hold: usize, amplitude: f64) -> Dataset {
    common::seeded_runs(runs, 0.1, seed, |rng| {
        let mut command: f64 = rng.random_range(-amplitude..amplitude);
        let mut actuator = command;
        let mut outputs = vec![vec![rng.random_range(-1.0..1.0)]];
        let mut inputs = Vec::new();
        for k in 0..300 {
            if k % hold == hold - 1 {
                command = rng.random_range(-amplitude..amplitude);
            }
            actuator += (command - actuator).clamp(-0.02, 0.02);
            let x = outputs.last().expect("non-empty")[0];
            outputs.push(vec![0.9 * x + 0.5 * actuator]);
            inputs.push(vec![command]);
        }
        (outputs, inputs)
    })
}

#[test]
fn a_system_linear_in_the_rate_limited_command_is_recovered_exactly() {
    let data = rate_limited_data(11, 6, 15, 1.0);
    let limited = ModelSpec {
        input_rate_limits: vec![InputRateLimit {
            input: 0,
            rate: 0.2,
        }],
        ..unscaled(vec![Observable::Output])
    };
    let model = KoopmanModel::fit(&data, &limited).expect("fit");
    assert!((model.a()[(0, 0)] - 0.9).abs() < 1e-9);
    assert!((model.b()[(0, 0)] - 0.5).abs() < 1e-9);
    // The limiter needs to cross the command range (about 2) at 0.02 per step first.
    let warmup = model.training().rate_limit_warmup;
    assert!((90..=100).contains(&warmup), "warm-up {warmup}");
    assert_eq!(Model::history(&model), warmup);
    // Settled at x = 0 under u = 0, then a step to 0.1: the actuator ramps over 5 steps.
    let outputs = vec![vec![0.0]; warmup + 1];
    let inputs = vec![vec![0.0]; warmup];
    let window = Window {
        outputs: &outputs,
        inputs: &inputs,
    };
    let predicted = model.predict(window, &vec![vec![0.1]; 8]).expect("predict");
    let mut x = 0.0;
    for (k, y) in predicted.iter().enumerate() {
        let actuator = (0.02 * (k + 1) as f64).min(0.1);
        x = 0.9 * x + 0.5 * actuator;
        assert!((y[0] - x).abs() < 1e-9, "step {k}: {} against {x}", y[0]);
    }
    // Without the limiter the same data are not linear in the command.
    let unlimited = KoopmanModel::fit(&data, &unscaled(vec![Observable::Output])).expect("fit");
    assert!(unlimited.training().residual > 1e-3);
    // A limit on a command the data do not have is named.
    let foreign = ModelSpec {
        input_rate_limits: vec![InputRateLimit {
            input: 3,
            rate: 0.2,
        }],
        ..unscaled(vec![Observable::Output])
    };
    assert!(matches!(
        KoopmanModel::fit(&data, &foreign),
        Err(KoopmanError::InvalidSetting { name, .. }) if name == "input_rate_limits[0].input"
    ));
}

#[test]
fn the_true_rate_limit_is_chosen_from_held_out_runs() {
    // Commands held 4 s, long enough for the actuator to reach each (at most 3 s).
    let data = rate_limited_data(5, 8, 40, 0.3);
    let spec = unscaled(vec![Observable::Output]);
    let selection = RateSelection {
        input: 0,
        candidates: vec![0.1, 0.2, 0.4],
        validation_runs: 2,
        horizon: 20,
    };
    let choice = select_rate_limit(&data, &spec, &selection).expect("selection");
    assert_eq!(
        choice.spec.input_rate_limits,
        vec![InputRateLimit {
            input: 0,
            rate: 0.2
        }]
    );
    let rates: Vec<Option<f64>> = choice.scores.iter().map(|s| s.rate).collect();
    assert_eq!(rates, vec![None, Some(0.1), Some(0.2), Some(0.4)]);
    // The true rate makes the system exactly linear: its rollouts are exact.
    assert!(choice.scores[2].skill < 1e-6, "{:?}", choice.scores);
    assert!(
        choice
            .scores
            .iter()
            .all(|s| s.rate == Some(0.2) || s.skill > 1.0)
    );
    // Bad selections name the field.
    let name_of = |selection: RateSelection| match select_rate_limit(&data, &spec, &selection) {
        Err(KoopmanError::InvalidSetting { name, .. }) => name,
        other => panic!("expected an invalid parameter, got {other:?}"),
    };
    for (bad, field) in [
        (
            RateSelection {
                candidates: vec![],
                ..selection.clone()
            },
            "candidates",
        ),
        (
            RateSelection {
                candidates: vec![f64::NAN],
                ..selection.clone()
            },
            "candidates",
        ),
        (
            RateSelection {
                validation_runs: 8,
                ..selection.clone()
            },
            "validation_runs",
        ),
        (
            RateSelection {
                horizon: 0,
                ..selection.clone()
            },
            "horizon",
        ),
    ] {
        assert_eq!(name_of(bad), field);
    }
}

#[test]
fn per_run_models_score_each_run_with_its_own_model() {
    // Two runs of different linear systems; a model fitted on each run is exact on it.
    let first = linear_data(15);
    let second = common::simulate(4, 30, 2, 1, 16, |x, u, _| {
        vec![0.5 * x[0] + u[0], 0.7 * x[1] - u[0]]
    });
    let spec = unscaled(vec![Observable::Output]);
    let model_first = KoopmanModel::fit(&first, &spec).expect("fit");
    let model_second = KoopmanModel::fit(&second, &spec).expect("fit");
    let test = Dataset {
        runs: vec![first.runs[0].clone(), second.runs[0].clone()],
    };
    let config = EvaluationConfig {
        horizons: vec![1, 3],
        first_start: 0,
    };
    let own =
        h_step_scores_per_run(&[&model_first, &model_second], &test, &config).expect("scores");
    for component in &own.scores {
        for score in component {
            assert!(score.rmse < 1e-9, "{}", score.rmse);
        }
    }
    // One model for both runs is wrong on the second.
    let shared = h_step_scores(&model_first, &test, &config).expect("scores");
    assert!(
        shared.scores[0][1].rmse > 1e-3,
        "{}",
        shared.scores[0][1].rmse
    );
    // Not one model per run is a typed error.
    assert!(matches!(
        h_step_scores_per_run(&[&model_first], &test, &config),
        Err(KoopmanError::Core(
            tracking_core::CoreError::Dimension { .. }
        ))
    ));
}

#[test]
fn degenerate_training_data_name_their_problem() {
    // A stride longer than every run leaves no model step: named, not an index panic.
    let spec = ModelSpec {
        stride: 31,
        ..ModelSpec::with_observables(vec![Observable::Output])
    };
    match KoopmanModel::fit(&linear_data(10), &spec) {
        Err(KoopmanError::InvalidSetting { name, reason }) => {
            assert_eq!(name, "stride");
            assert!(
                reason.contains("31") && reason.contains("31 samples"),
                "{reason}"
            );
        }
        other => panic!("{other:?}"),
    }
    // Outputs of dimension zero: there is nothing to predict.
    let empty_outputs = Dataset {
        runs: vec![Run {
            dt: 0.1,
            outputs: vec![Vec::new(); 11],
            inputs: (0..10).map(|k| vec![0.1 * k as f64]).collect(),
        }],
    };
    let outputs_only = ModelSpec::with_observables(vec![Observable::Output]);
    let result = KoopmanModel::fit(&empty_outputs, &outputs_only);
    assert!(
        matches!(&result, Err(e) if e.to_string().contains("no outputs")),
        "{result:?}"
    );
    // A run of one sample has no transition.
    let single = Dataset {
        runs: vec![Run {
            dt: 0.1,
            outputs: vec![vec![0.3, -0.2]],
            inputs: Vec::new(),
        }],
    };
    let result = KoopmanModel::fit(&single, &outputs_only);
    assert!(
        matches!(&result, Err(e) if e.to_string().contains("at least 2 samples")),
        "{result:?}"
    );
}
