//! The `xtask` binary as a user meets it: bad inputs exit non-zero with one `error:` line
//! naming the problem and leave no file behind; `track` on a short scenario writes its log,
//! metrics and figures. Each case runs in its own folder under the system's temporary folder.

use crate::scratch::{Scratch, repository_root, text};
use std::path::PathBuf;
use std::process::Command;

fn model_path() -> PathBuf {
    repository_root().join("fixtures/models/control_car.bin")
}

/// The committed model's path, as an argument for `xtask`.
fn model_arg() -> String {
    text(&model_path())
}

fn line_scenario_text() -> String {
    std::fs::read_to_string(repository_root().join("fixtures/scenarios/line.toml")).unwrap()
}

impl Scratch {
    /// Writes the committed line scenario as `line.toml`; returns its path as an argument.
    fn line_scenario(&self) -> String {
        text(&self.write("line.toml", &line_scenario_text()))
    }
}

/// The arguments of `xtask track` with `controller` on `scenario` and `model`, writing to `out`.
fn track_args<'a>(
    scenario: &'a str,
    controller: &'a str,
    model: &'a str,
    out: &'a str,
) -> [&'a str; 9] {
    [
        "track",
        "--scenario",
        scenario,
        "--controller",
        controller,
        "--model",
        model,
        "--out",
        out,
    ]
}

/// The arguments of `xtask simulate` of the kinematic model from `x0` under `inputs`, writing
/// to `out`.
fn simulate_args<'a>(x0: &'a str, inputs: &'a str, out: &'a str) -> [&'a str; 9] {
    [
        "simulate",
        "--model",
        "kinematic",
        "--x0",
        x0,
        "--inputs",
        inputs,
        "--out",
        out,
    ]
}

#[test]
fn track_with_a_missing_scenario_file_fails_naming_it() {
    let scratch = Scratch::new("cli", "track-missing");
    let missing = scratch.arg("no_such_scenario.toml");
    let out = scratch.arg("out");
    scratch.expect_failure(
        &[
            "track",
            "--scenario",
            &missing,
            "--controller",
            "mpc",
            "--out",
            &out,
        ],
        &["no_such_scenario.toml"],
    );
}

#[test]
fn track_with_a_truncated_model_file_names_the_reason_once() {
    let scratch = Scratch::new("cli", "track-truncated-model");
    let scenario = scratch.line_scenario();
    let bytes = std::fs::read(model_path()).unwrap();
    let truncated = scratch.path("truncated.bin");
    std::fs::write(&truncated, &bytes[..100]).unwrap();
    let out = scratch.arg("out");
    let model = text(&truncated);
    let stderr = scratch.expect_failure(
        &track_args(&scenario, "mpc", &model, &out),
        &["truncated.bin", "its header declares"],
    );
    assert_eq!(
        stderr.matches("its header declares").count(),
        1,
        "the cause is repeated: {stderr:?}"
    );
}

#[test]
fn track_with_an_unknown_controller_fails_naming_it() {
    let scratch = Scratch::new("cli", "track-controller");
    let scenario = scratch.line_scenario();
    let out = scratch.arg("out");
    scratch.expect_failure(
        &track_args(&scenario, "no-such-controller", &model_arg(), &out),
        &["no-such-controller"],
    );
}

#[test]
fn track_with_an_unknown_scenario_key_fails_naming_it() {
    let scratch = Scratch::new("cli", "track-key");
    let broken = line_scenario_text().replace("[run]\n", "[run]\nmystery_setting = 3\n");
    let scenario = text(&scratch.write("broken.toml", &broken));
    let out = scratch.arg("out");
    scratch.expect_failure(
        &track_args(&scenario, "mpc", &model_arg(), &out),
        &["mystery_setting", "broken.toml"],
    );
}

#[test]
fn track_refuses_to_overwrite_an_existing_log_without_force() {
    let scratch = Scratch::new("cli", "track-exists");
    let scenario = scratch.line_scenario();
    std::fs::create_dir(scratch.path("out")).unwrap();
    let log = scratch.write("out/log.csv", "an earlier run\n");
    let out = scratch.arg("out");
    scratch.expect_failure(
        &track_args(&scenario, "mpc", &model_arg(), &out),
        &["log.csv", "--force"],
    );
    assert_eq!(std::fs::read_to_string(log).unwrap(), "an earlier run\n");
}

#[test]
fn generate_data_refuses_to_overwrite_without_force() {
    let scratch = Scratch::new("cli", "generate-exists");
    let existing = scratch.write("data.csv", "keep me\n");
    scratch.expect_failure(
        &[
            "generate-data",
            "--runs",
            "1",
            "--duration",
            "1",
            "--out",
            &text(&existing),
        ],
        &["data.csv", "--force"],
    );
    assert_eq!(std::fs::read_to_string(existing).unwrap(), "keep me\n");
}

#[test]
fn train_on_a_data_set_with_nan_fails_naming_the_value() {
    let scratch = Scratch::new("cli", "train-nan");
    let data = scratch.write(
        "nan.csv",
        "run,t,x,y,yaw,v,delta\n\
         0,0,0,0,0,5,0\n\
         0,0.1,0.5,NaN,0,5,0\n\
         0,0.2,1.0,0,0,5,0\n",
    );
    let out = scratch.arg("model.bin");
    scratch.expect_failure(
        &["train", "--data", &text(&data), "--out", &out],
        &["nan.csv", "NaN"],
    );
}

#[test]
fn train_with_a_malformed_rate_candidate_fails_naming_it() {
    let scratch = Scratch::new("cli", "train-rates");
    let data = scratch.write(
        "data.csv",
        "run,t,x,y,yaw,v,delta\n\
         0,0,0,0,0,5,0\n\
         0,0.1,0.5,0,0,5,0.1\n\
         0,0.2,1.0,0,0,5,0\n",
    );
    let out = scratch.arg("model.bin");
    scratch.expect_failure(
        &[
            "train",
            "--data",
            &text(&data),
            "--select-rate-limit",
            "1:0.2,fast",
            "--out",
            &out,
        ],
        &["--select-rate-limit", "\"fast\" is not a rate"],
    );
}

#[test]
fn train_on_a_missing_data_set_fails_naming_it() {
    let scratch = Scratch::new("cli", "train-missing");
    let data = scratch.arg("no_such_data.csv");
    let out = scratch.arg("model.bin");
    scratch.expect_failure(
        &["train", "--data", &data, "--out", &out],
        &["no_such_data.csv"],
    );
}

#[test]
fn sweep_with_a_shard_index_out_of_range_fails_naming_it() {
    let scratch = Scratch::new("cli", "sweep-shard");
    let scenario = scratch.line_scenario();
    let model = model_arg();
    let out = scratch.arg("sweep.json");
    scratch.expect_failure(
        &[
            "sweep",
            "--scenario",
            &scenario,
            "--controller",
            "mpc",
            "--model",
            &model,
            "--seeds",
            "2",
            "--shard",
            "3/2",
            "--out",
            &out,
        ],
        &["--shard", "3/2"],
    );
}

#[test]
fn track_writes_log_metrics_and_figures() {
    let scratch = Scratch::new("cli", "track-ok");
    let short = line_scenario_text().replace("duration = 30.0", "duration = 3.0");
    assert!(short.contains("duration = 3.0"));
    let scenario = text(&scratch.write("line_3s.toml", &short));
    let out = scratch.path("out");
    let output = scratch.run(&track_args(&scenario, "mpc", &model_arg(), &text(&out)));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "stderr: {stderr}");
    let stdout = String::from_utf8(output.stdout).unwrap();
    assert!(stdout.contains("31 solves in 31 steps"), "{stdout}");

    // 3 s at 0.1 s: 31 steps, one row each after the header.
    let mut reader = csv::Reader::from_path(out.join("log.csv")).unwrap();
    let header = reader.headers().unwrap().clone();
    let step_column = header.iter().position(|h| h == "step").unwrap();
    let t_column = header.iter().position(|h| h == "t").unwrap();
    let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
    assert_eq!(rows.len(), 31);
    for (index, row) in rows.iter().enumerate() {
        assert_eq!(row[step_column].parse::<usize>().unwrap(), index);
        let t: f64 = row[t_column].parse().unwrap();
        assert!((t - 0.1 * index as f64).abs() < 1e-12);
    }

    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(metrics["steps"], 31);
    assert_eq!(metrics["solves"], 31);
    let iae = metrics["iae"].as_f64().unwrap();
    // The 5 m offset cannot close faster than the car turns: the first 0.1 s alone is nearly
    // 0.5 m s; never worse than holding 5 m for 3 s.
    assert!(iae > 0.45 && iae < 15.0, "IAE {iae}");

    for figure in ["path.svg", "errors.svg", "inputs.svg", "triggers.svg"] {
        let svg = std::fs::read_to_string(out.join(figure)).unwrap();
        assert!(
            svg.contains("<svg") && svg.trim_end().ends_with("</svg>"),
            "{figure}"
        );
    }
    // No observer ran, so no disturbance figure.
    assert!(!out.join("disturbance.svg").exists());
}

#[test]
fn simulate_writes_the_states_and_refuses_bad_inputs() {
    let scratch = Scratch::new("cli", "simulate");
    let inputs = text(&scratch.write("inputs.csv", "t,v,delta\n0,2,0\n0.5,2,0\n1,,\n"));
    let out = scratch.arg("states.csv");
    let args = simulate_args("0,0,0", &inputs, &out);
    let output = scratch.run(&args);
    assert!(output.status.success(), "{output:?}");
    // Straight at 2 m/s: x = 2 t exactly (RK4 integrates a constant rate exactly).
    let states = std::fs::read_to_string(&out).unwrap();
    let last: Vec<f64> = states
        .lines()
        .last()
        .unwrap()
        .split(',')
        .map(|field| field.parse().unwrap())
        .collect();
    assert_eq!(states.lines().next(), Some("t,x,y,yaw"));
    approx_eq(last[0], 1.0);
    approx_eq(last[1], 2.0);
    approx_eq(last[2], 0.0);
    scratch.expect_failure(&args, &["states.csv exists", "--force"]);
    let other_out = scratch.arg("other.csv");
    scratch.expect_failure(
        &simulate_args("0,0", &inputs, &other_out),
        &["initial state", "has 3"],
    );
    let nan = text(&scratch.write("nan.csv", "t,v,delta\n0,NaN,0\n1,,\n"));
    scratch.expect_failure(
        &simulate_args("0,0,0", &nan, &other_out),
        &["line 2, column v", "non-finite"],
    );
}

fn approx_eq(value: f64, expected: f64) {
    assert!((value - expected).abs() < 1e-12, "{value} != {expected}");
}

#[test]
fn robustness_compare_of_a_result_with_itself_gives_ratio_one_everywhere() {
    let scratch = Scratch::new("cli", "robustness-compare-self");
    let summary = text(&repository_root().join("docs/robustness/summary.json"));
    let output = scratch.run(&["robustness", "--compare", &summary, &summary]);
    let stdout = String::from_utf8(output.stdout).unwrap();
    assert!(output.status.success(), "{stdout}");
    let rows: Vec<&str> = stdout
        .lines()
        .filter(|l| l.starts_with("| "))
        .skip(1)
        .collect();
    assert!(!rows.is_empty(), "{stdout}");
    for row in rows {
        let cells: Vec<&str> = row.split('|').map(str::trim).collect();
        // controller, cases, median, geometric mean, worst, best, within.
        assert_eq!(cells[3], "1.000", "{row}");
        assert_eq!(cells[4], "1.000", "{row}");
        assert_eq!(cells[7], format!("{} of {}", cells[2], cells[2]), "{row}");
    }
}

#[test]
fn robustness_compare_with_a_foreign_file_fails_naming_it() {
    let scratch = Scratch::new("cli", "robustness-compare-foreign");
    let summary = text(&repository_root().join("docs/robustness/summary.json"));
    let foreign = scratch.write("not-a-summary.json", "{\"runs\": []}");
    scratch.expect_failure(
        &["robustness", "--compare", &summary, &text(&foreign)],
        &["not-a-summary.json"],
    );
}

#[test]
fn a_refused_output_is_refused_before_the_work_and_leaves_the_folder_as_it_was() {
    let scratch = Scratch::new("cli", "refused-outputs");
    let model = text(&repository_root().join("fixtures/models/control_car.bin"));
    let data = text(&repository_root().join("fixtures/data/car_operation_small.csv"));
    let line = scratch.line_scenario();
    // A figure of an earlier run: track refuses it before writing its log.
    std::fs::create_dir_all(scratch.path("run")).unwrap();
    scratch.write("run/path.svg", "mine");
    scratch.expect_failure(
        &[
            "track",
            "--scenario",
            &line,
            "--controller",
            "mpc",
            "--out",
            "run",
        ],
        &["path.svg", "--force"],
    );
    // evaluate's metrics.json is not replaced without --force.
    std::fs::create_dir_all(scratch.path("eval")).unwrap();
    scratch.write("eval/metrics.json", "precious");
    scratch.expect_failure(
        &[
            "evaluate", "--model", &model, "--data", &data, "--out", "eval",
        ],
        &["metrics.json", "--force"],
    );
    assert_eq!(
        std::fs::read_to_string(scratch.path("eval/metrics.json")).unwrap(),
        "precious"
    );
    // A merge's output is checked before its inputs are read.
    scratch.write("merged.json", "mine");
    scratch.expect_failure(
        &["sweep", "--merge", "absent.json", "--out", "merged.json"],
        &["merged.json", "--force"],
    );
    // A file output into a folder that does not exist is refused before the data are made.
    scratch.expect_failure(
        &["generate-data", "--runs", "1", "--out", "missing/data.csv"],
        &["missing", "does not exist"],
    );
    // train: the JSON form's name for the binary, a missing folder, a folder in the way.
    std::fs::create_dir_all(scratch.path("taken.json")).unwrap();
    for (out, mention) in [
        ("model.json", "(.bin)"),
        ("missing/model.bin", "does not exist"),
        ("taken.bin", "is a folder"),
    ] {
        scratch.expect_failure(
            &["train", "--for-control", "--data", &data, "--out", out],
            &[mention],
        );
    }
}

#[test]
fn runs_that_end_early_or_have_no_seed_are_errors_not_results() {
    let scratch = Scratch::new("cli", "early-end");
    // At 1e308 m/s the plant diverges at the first step.
    let fast = text(&scratch.write(
        "fast.toml",
        &line_scenario_text().replace(
            "initial_pose = [0.0, 0.0, 0.0]",
            "initial_pose = [0.0, 0.0, 0.0]\ninitial_speed = 1e308",
        ),
    ));
    scratch.expect_failure(
        &[
            "track",
            "--scenario",
            &fast,
            "--controller",
            "mpc",
            "--out",
            "run",
        ],
        &["ended early", "diverged", "nothing written"],
    );
    scratch.expect_failure(
        &[
            "sweep",
            "--scenario",
            &fast,
            "--controller",
            "mpc",
            "--seeds",
            "2",
            "--out",
            "s.json",
        ],
        &["ended early", "seed"],
    );
    let line = scratch.line_scenario();
    scratch.expect_failure(
        &[
            "sweep",
            "--scenario",
            &line,
            "--controller",
            "mpc",
            "--seeds",
            "0",
            "--out",
            "s.json",
        ],
        &["seeds", "at least one seed"],
    );
    // A test run shorter than the model's history.
    let model = text(&repository_root().join("fixtures/models/control_car.bin"));
    let short = text(&scratch.write(
        "short.csv",
        "run,t,x,y,yaw,v,delta\n0,0,0,0,0,5,0\n0,0.1,0.5,0,0,5,0\n0,0.2,1.0,0,0,5,0\n",
    ));
    scratch.expect_failure(
        &["evaluate", "--model", &model, "--data", &short],
        &["run 0", "2 steps", "history"],
    );
    scratch.expect_failure(
        &[
            "evaluate",
            "--model",
            &model,
            "--data",
            &short,
            "--horizons",
            "2,2",
        ],
        &["horizons", "named once"],
    );
}

#[test]
fn a_reader_that_goes_away_does_not_stop_the_command() {
    let scratch = Scratch::new("cli", "closed-stdout");
    let line = scratch.line_scenario();
    // `| head -0`: the pipe's reader is closed before track prints its metrics line.
    let mut child = Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args([
            "track",
            "--scenario",
            &line,
            "--controller",
            "mpc",
            "--out",
            "run",
        ])
        .current_dir(scratch.folder())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let output = child.wait_with_output().unwrap();
    let stderr = String::from_utf8(output.stderr).unwrap();
    // `println!` panicked here with exit status 101.
    assert!(output.status.success(), "{:?}: {stderr}", output.status);
    assert!(!stderr.contains("panicked"), "{stderr}");
    let metrics = std::fs::read_to_string(scratch.path("run/metrics.json")).unwrap();
    assert!(metrics.contains("\"iae\""), "{metrics}");
}

#[test]
fn an_output_that_names_an_input_is_refused_even_with_force() {
    let scratch = Scratch::new("cli", "input-as-output");
    let data = text(&scratch.write(
        "data.csv",
        "run,t,x,y,yaw,v,delta\n0,0,0,0,0,5,0\n0,0.1,0.5,0,0,5,0.1\n0,0.2,1.0,0,0,5,0\n",
    ));
    let before = std::fs::read_to_string(&data).unwrap();
    scratch.expect_failure(
        &["train", "--data", &data, "--out", &data, "--force"],
        &["would overwrite the input", "data.csv"],
    );
    let inputs = text(&scratch.write("inputs.csv", "t,v,delta\n0,2,0\n1,,\n"));
    scratch.expect_failure(
        &simulate_args("0,0,0", &inputs, &inputs)
            .iter()
            .copied()
            .chain(["--force"])
            .collect::<Vec<_>>(),
        &["would overwrite the input", "inputs.csv"],
    );
    assert_eq!(std::fs::read_to_string(&data).unwrap(), before);
}

#[test]
fn options_that_would_be_ignored_or_clamped_are_refused() {
    let scratch = Scratch::new("cli", "ignored-options");
    let data = text(&scratch.write(
        "data.csv",
        "run,t,x,y,yaw,v,delta\n0,0,0,0,0,5,0\n0,0.1,0.5,0,0,5,0.1\n0,0.2,1.0,0,0,5,0\n",
    ));
    let out = scratch.arg("model.bin");
    scratch.expect_failure(
        &[
            "train",
            "--data",
            &data,
            "--stability",
            "unconstrained",
            "--select-stability",
            "unconstrained,constrained",
            "--out",
            &out,
        ],
        &["--stability", "--select-stability", "one of them"],
    );
    let inputs = text(&scratch.write("inputs.csv", "t,v,delta\n0,2,0\n1,,\n"));
    let states = scratch.arg("states.csv");
    scratch.expect_failure(
        &simulate_args("0,0,0", &inputs, &states)
            .iter()
            .copied()
            .chain(["--substeps", "100000000000"])
            .collect::<Vec<_>>(),
        &["--substeps 100000000000", "at most 10000000"],
    );
    // A negative value without `=` reaches the option's own check, not clap's "unexpected
    // argument '-0'".
    scratch.expect_failure(
        &[
            "generate-data",
            "--dt",
            "-0.02",
            "--out",
            &scratch.arg("d.csv"),
        ],
        &["dt = -0.02", "positive"],
    );
}

#[test]
fn track_into_a_file_where_its_folder_goes_is_refused_before_the_run() {
    let scratch = Scratch::new("cli", "track-into-file");
    let scenario = scratch.line_scenario();
    let file = scratch.write("taken", "mine");
    let model = model_arg();
    scratch.expect_failure(
        &track_args(&scenario, "mpc", &model, &text(&file)),
        &["it is a file, not a folder"],
    );
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "mine");
}
