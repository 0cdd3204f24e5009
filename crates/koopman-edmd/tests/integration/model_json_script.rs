//! Runs the numpy recipe `scripts/model_json.py` against the crate: a model with every kind
//! of observable is written as MODEL.json, the script predicts from windows of the training
//! data, and its poses must match `Model::predict` to 1e-9. Without `python3` and numpy the
//! test says it was skipped and checks nothing else.

use koopman_edmd::{
    CentreSelection, InputRateLimit, KoopmanModel, ModelSpec, Observable, RbfKernel,
};
use rand::RngExt;
use std::path::PathBuf;
use std::process::Command as Process;
use tracking_core::{Dataset, Model, Window};

use crate::common;

const SCRIPT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/model_json.py");

/// Kinematic-bicycle runs (wheelbase 2.5 m, dt 0.02 s) under piecewise-constant random
/// commands, so that every observable sees a varied pose and command history.
fn bicycle_runs(seed: u64) -> Dataset {
    let dt = 0.02;
    common::seeded_runs(4, dt, seed, |rng| {
        let mut pose: [f64; 3] = [0.0, 0.0, rng.random_range(-3.0..3.0)];
        let (mut outputs, mut inputs) = (vec![pose.to_vec()], Vec::new());
        let mut command = [5.0, 0.0];
        for k in 0..600 {
            if k % 25 == 0 {
                command = [rng.random_range(1.0..10.0), rng.random_range(-0.4..0.4)];
            }
            let [v, delta] = command;
            pose = [
                pose[0] + dt * v * pose[2].cos(),
                pose[1] + dt * v * pose[2].sin(),
                pose[2] + dt * v * f64::tan(delta) / 2.5,
            ];
            inputs.push(command.to_vec());
            outputs.push(pose.to_vec());
        }
        (outputs, inputs)
    })
}

fn spec_with_every_observable() -> ModelSpec {
    let mut spec = ModelSpec::car_default();
    spec.observables.push(Observable::Polynomial {
        degree: 3,
        components: vec![0, 1, 2],
    });
    spec.observables.push(Observable::Rbf {
        kernel: RbfKernel::Gaussian,
        count: 4,
        width: 1.0,
        components: vec![0, 2],
        selection: CentreSelection::KmeansPlusPlus,
        seed: 3,
        centres: None,
    });
    spec.observables.push(Observable::Rbf {
        kernel: RbfKernel::ThinPlate,
        count: 3,
        width: 1.5,
        components: vec![1],
        selection: CentreSelection::KmeansPlusPlus,
        seed: 4,
        centres: None,
    });
    spec.observables.push(Observable::OutputDelays {
        components: vec![2],
        delays: 2,
    });
    spec.input_rate_limits = vec![InputRateLimit {
        input: 1,
        rate: 0.4,
    }];
    spec.ridge = 1e-6;
    spec
}

/// `Some(reason)` when the script cannot run here.
fn numpy_missing() -> Option<String> {
    match Process::new("python3")
        .args(["-c", "import numpy"])
        .output()
    {
        Err(error) => Some(format!("python3 cannot be started: {error}")),
        Ok(output) if !output.status.success() => Some(format!(
            "python3 has no numpy: {}",
            String::from_utf8_lossy(&output.stderr).trim()
        )),
        Ok(_) => None,
    }
}

fn scratch_dir() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("koopman-model-json-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("create the scratch directory");
    dir
}

#[test]
fn numpy_recipe_reproduces_the_crate_predictions() {
    if let Some(reason) = numpy_missing() {
        println!("SKIPPED numpy_recipe_reproduces_the_crate_predictions: {reason}");
        return;
    }
    let data = bicycle_runs(11);
    let spec = spec_with_every_observable();
    let model = KoopmanModel::fit(&data, &spec).expect("fit");
    assert!(
        spec.observables
            .iter()
            .any(|o| matches!(o, Observable::Polynomial { .. })),
        "the polynomial branch is under test"
    );
    let dir = scratch_dir();
    let model_path = dir.join("MODEL.json");
    std::fs::write(&model_path, model.to_json().expect("json")).expect("write MODEL.json");
    let history = model.history();
    assert!(
        history + 5 < 540,
        "history {history} leaves no window in a 600-step run"
    );
    let mut compared = 0;
    for (run, start) in [(0, history + 5), (1, (history + 540) / 2), (3, 540)] {
        let run = &data.runs[run];
        let outputs = &run.outputs[start - history..=start];
        let inputs = &run.inputs[start - history..start];
        let future: Vec<Vec<f64>> = run.inputs[start..start + 50].to_vec();
        let window = Window { outputs, inputs };
        let expected = model.predict(window, &future).expect("crate prediction");
        let window_path = dir.join(format!("window_{start}.json"));
        let window_json = serde_json::json!({
            "outputs": outputs,
            "inputs": inputs,
            "future": future,
        });
        std::fs::write(&window_path, window_json.to_string()).expect("write the window");
        let output = Process::new("python3")
            .arg(SCRIPT)
            .arg(&model_path)
            .arg(&window_path)
            .output()
            .expect("run the script");
        assert!(
            output.status.success(),
            "script failed: {}",
            String::from_utf8_lossy(&output.stderr)
        );
        let predicted: Vec<Vec<f64>> =
            serde_json::from_slice(&output.stdout).expect("the script prints poses as JSON");
        assert_eq!(predicted.len(), expected.len());
        for (step, (script, crate_pose)) in predicted.iter().zip(&expected).enumerate() {
            for (a, b) in script.iter().zip(crate_pose) {
                assert!(
                    (a - b).abs() <= 1e-9 * (1.0 + b.abs()),
                    "start {start} step {step}: script {script:?}, crate {crate_pose:?}"
                );
            }
            compared += 1;
        }
    }
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(compared, 150);
}
