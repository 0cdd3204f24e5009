//! Settings and outputs the commands cannot honour are refused before the work starts, with one
//! `error:` line naming the problem, a non-zero exit, nothing printed to stdout and no file
//! left: seeds whose derived seeds overflow, counts no run could finish, a model that cannot
//! run the cases, shard files that do not hold their seeds, and output places that cannot
//! be written. Each case runs in its own folder under the system's temporary folder.

use crate::scratch::{Scratch, repository_root, text};
use serde_json::Value;
use std::path::Path;

fn model_arg() -> String {
    text(&repository_root().join("fixtures/models/control_car.bin"))
}

/// Test data at 0.02 s (the committed model's 0.1 s resamples them).
fn data_arg() -> String {
    text(&repository_root().join("fixtures/data/car_operation_small.csv"))
}

/// The committed line scenario cut to 3 s.
fn short_line() -> String {
    let line = std::fs::read_to_string(repository_root().join("fixtures/scenarios/line.toml"))
        .expect("the committed line scenario");
    assert!(line.contains("duration = 30.0"), "{line}");
    line.replace("duration = 30.0", "duration = 3.0")
}

/// A robustness case: 3 s on a line, started on it, no noise or disturbance.
const SHORT_CASE: &str = "[case]\nclass = \"nominal\"\n[scenario]\nname = \"short_line\"\n\
    [scenario.plant]\npreset = \"car\"\n[scenario.reference]\nkind = \"line\"\n\
    start = [0.0, 0.0]\nheading = 0.0\nspeed = 5.0\n[scenario.run]\nduration = 3.0\n\
    control_dt = 0.1\ninitial_pose = [0.0, 0.0, 0.0]\n";

impl Scratch {
    /// Writes `contents` as `name`; returns its path as an argument.
    fn write_arg(&self, name: &str, contents: &str) -> String {
        text(&self.write(name, contents))
    }

    fn read_json(&self, name: &str) -> Value {
        serde_json::from_str(&std::fs::read_to_string(self.path(name)).unwrap()).unwrap()
    }

    fn write_json(&self, name: &str, value: &Value) -> String {
        self.write_arg(name, &serde_json::to_string_pretty(value).unwrap())
    }

    /// Runs `xtask` expecting success; returns its stdout.
    fn expect_success(&self, args: &[&str]) -> String {
        let output = self.run(args);
        assert!(
            output.status.success(),
            "{args:?} failed: {}",
            String::from_utf8_lossy(&output.stderr)
        );
        String::from_utf8(output.stdout).unwrap()
    }
}

/// The seeds of a sweep file's results, in file order.
fn result_seeds(file: &Value) -> Vec<u64> {
    file["results"]
        .as_array()
        .unwrap()
        .iter()
        .map(|result| result["seed"].as_u64().unwrap())
        .collect()
}

#[test]
fn reproduce_refuses_a_seed_whose_derived_seeds_overflow() {
    let scratch = Scratch::new("early", "reproduce-seed");
    // It panicked with "attempt to add with overflow" at seed + 1.
    scratch.expect_failure(
        &[
            "reproduce",
            "--out",
            "rep",
            "--seed",
            "18446744073709551615",
        ],
        &[
            "--seed",
            "0..=18446744073709551612",
            "seed + 1",
            "18446744073709551615",
        ],
    );
}

#[test]
fn evaluate_refuses_counts_beyond_their_bounds() {
    let scratch = Scratch::new("early", "evaluate-counts");
    let (model, data) = (model_arg(), data_arg());
    // An allocation abort at 1e9, minutes at 1e7.
    scratch.expect_failure(
        &[
            "evaluate",
            "--model",
            &model,
            "--data",
            &data,
            "--response-cases",
            "1000000000",
            "--out",
            "eval",
        ],
        &["--response-cases", "1..=10000", "1000000000"],
    );
    // A horizon whose arithmetic overflowed (a panic).
    scratch.expect_failure(
        &[
            "evaluate",
            "--model",
            &model,
            "--data",
            &data,
            "--horizons",
            "2,18446744073709551615",
        ],
        &["--horizons", "at most 10000 steps"],
    );
}

#[test]
fn a_far_shard_runs_only_its_seed_and_too_many_seeds_are_refused() {
    let scratch = Scratch::new("early", "far-shard");
    let line = scratch.write_arg("line.toml", &short_line());
    // The last shard of the most seeds: one run, seed 999999.
    scratch.expect_success(&[
        "sweep",
        "--scenario",
        &line,
        "--controller",
        "mpc",
        "--seeds",
        "1000000",
        "--shard",
        "999999/1000000",
        "--out",
        "s.json",
    ]);
    assert_eq!(result_seeds(&scratch.read_json("s.json")), [999_999]);
    let cases = scratch.write_arg("cases/short_line.toml", SHORT_CASE);
    let cases = cases.trim_end_matches("/short_line.toml");
    scratch.expect_success(&[
        "robustness",
        "--cases",
        cases,
        "--controller",
        "mpc",
        "--seeds",
        "1000000",
        "--shard",
        "999999/1000000",
        "--out",
        "r",
    ]);
    let runs = scratch.read_json("r/runs-999999-of-1000000.json");
    let seeds: Vec<u64> = runs["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|run| run["seed"].as_u64().unwrap())
        .collect();
    assert_eq!(seeds, [999_999]);
    // It walked every seed to find the shard's (21 s for 1e10; u64::MAX never ended).
    for seeds in ["1000001", "10000000000"] {
        let shard = format!("0/{seeds}");
        scratch.expect_failure(
            &[
                "sweep",
                "--scenario",
                &line,
                "--controller",
                "mpc",
                "--seeds",
                seeds,
                "--shard",
                &shard,
                "--out",
                "big.json",
            ],
            &["--seeds", "at most 1000000", seeds],
        );
    }
    scratch.expect_failure(
        &[
            "robustness",
            "--seeds",
            "18446744073709551615",
            "--shard",
            "0/18446744073709551615",
            "--out",
            "big",
        ],
        &["--seeds", "at most 1000000", "18446744073709551615"],
    );
}

#[test]
fn robustness_refuses_a_model_that_cannot_run_the_cases_before_running() {
    let scratch = Scratch::new("early", "robustness-model");
    // A model fitted at 0.02 s; the cases run at 0.1 s.
    scratch.expect_success(&[
        "train",
        "--data",
        &data_arg(),
        "--lifting",
        &text(&repository_root().join("fixtures/liftings/paper.toml")),
        "--out",
        "fine.bin",
    ]);
    // It exited 0 with tables of NaN and every file written.
    scratch.expect_failure(
        &[
            "robustness",
            "--model",
            "fine.bin",
            "--seeds",
            "1",
            "--controller",
            "mpc",
            "--out",
            "r",
        ],
        &[
            "case circle",
            "model sample time 0.02 s",
            "run.control_dt 0.1 s",
        ],
    );
}

#[test]
fn robustness_compare_reads_a_summary_holding_null() {
    let scratch = Scratch::new("early", "compare-null");
    let committed = repository_root().join("docs/robustness/summary.json");
    let mut summary: Value =
        serde_json::from_str(&std::fs::read_to_string(&committed).unwrap()).unwrap();
    let first = &mut summary["summaries"][0];
    let (case, controller) = (
        first["case"].as_str().unwrap().to_owned(),
        first["controller"].as_str().unwrap().to_owned(),
    );
    // The suite writes a NaN worst IAE (no seed completed) as null.
    first["iae_worst"] = Value::Null;
    let with_null = scratch.write_json("worst_null.json", &summary);
    let reference = text(&committed);
    let stdout = scratch.expect_success(&["robustness", "--compare", &reference, &with_null]);
    assert!(stdout.contains("| mpc |"), "{stdout}");
    // A pair without a median IAE has no ratio: named, not "invalid type: null".
    summary["summaries"][0]["iae_median"] = Value::Null;
    let with_null = scratch.write_json("median_null.json", &summary);
    scratch.expect_failure(
        &["robustness", "--compare", &reference, &with_null],
        &[
            &format!("{controller} on {case} in the other result"),
            "NaN",
        ],
    );
}

#[test]
fn merges_refuse_a_shard_file_that_does_not_hold_exactly_its_seeds() {
    let scratch = Scratch::new("early", "merge-seeds");
    let line = scratch.write_arg("line.toml", &short_line());
    scratch.expect_success(&[
        "sweep",
        "--scenario",
        &line,
        "--controller",
        "mpc",
        "--seeds",
        "4",
        "--shard",
        "0/1",
        "--out",
        "s.json",
    ]);
    let shard = scratch.read_json("s.json");
    assert_eq!(result_seeds(&shard), [0, 1, 2, 3]);
    let edited = |name: &str, edit: &dyn Fn(&mut Value)| {
        let mut file = shard.clone();
        edit(&mut file);
        scratch.write_json(name, &file)
    };
    let missing = edited("missing.json", &|file| {
        file["results"].as_array_mut().unwrap().pop();
    });
    let foreign = edited("foreign.json", &|file| {
        file["results"][1]["seed"] = 7.into()
    });
    let negative = edited("negative.json", &|file| {
        file["results"][2]["iae"] = (-1.0).into()
    });
    for (file, mentions) in [
        (&missing, vec!["missing.json", "no result for seed 3"]),
        (&foreign, vec!["foreign.json", "seed 7", "not of shard 0/1"]),
        (&negative, vec!["negative.json", "seed 2", "IAE -1"]),
    ] {
        scratch.expect_failure(
            &["sweep", "--merge", file, "--out", "merged.json"],
            &mentions,
        );
    }
    // The robustness suite's shards, alike: each file holds its shard's runs, every one.
    let cases = scratch.write_arg("cases/short_line.toml", SHORT_CASE);
    let cases = cases.trim_end_matches("/short_line.toml");
    for shard in ["0/2", "1/2"] {
        scratch.expect_success(&[
            "robustness",
            "--cases",
            cases,
            "--controller",
            "mpc",
            "--seeds",
            "4",
            "--shard",
            shard,
            "--out",
            "r",
            "--force",
        ]);
    }
    let mut second = scratch.read_json("r/runs-1-of-2.json");
    second["runs"].as_array_mut().unwrap().pop();
    let second = scratch.write_json("r1_missing.json", &second);
    let first = text(&scratch.path("r/runs-0-of-2.json"));
    scratch.expect_failure(
        &["robustness", "--merge", &first, &second, "--out", "merged"],
        &["r1_missing.json", "no run of mpc on short_line for seed 3"],
    );
}

#[test]
fn robustness_settings_are_refused_before_anything_is_printed() {
    let scratch = Scratch::new("early", "robustness-settings");
    // Each printed two notes of the cases and a "17 cases x ..." line before its error.
    for (args, mentions) in [
        (
            &["--controller", "foo"][..],
            &["unknown controller \"foo\""][..],
        ),
        (&["--controller", "mpc", "mpc"], &["\"mpc\"", "named twice"]),
        (
            &["--seeds", "0"],
            &["0 seeds", "at least one case, seed and controller"],
        ),
        (&["--seeds", "1", "--shard", "1/2"], &["0 seeds"]),
    ] {
        let mut command = vec!["robustness", "--out", "r"];
        command.extend_from_slice(args);
        scratch.expect_failure(&command, mentions);
    }
}

#[test]
fn outputs_that_cannot_be_written_are_refused_before_the_work() {
    let scratch = Scratch::new("early", "output-places");
    let file = scratch.write_arg("a_file", "mine");
    let line = scratch.write_arg("line.toml", &short_line());
    // It ran the suite (16 s for 6 seeds), then failed with "File exists".
    scratch.expect_failure(
        &["robustness", "--seeds", "6", "--out", &file],
        &[&file, "is a file, not a folder"],
    );
    // It printed the full tables, then failed.
    let inside = format!("{file}/x");
    scratch.expect_failure(
        &[
            "evaluate",
            "--model",
            &model_arg(),
            "--data",
            &data_arg(),
            "--out",
            &inside,
        ],
        &[&inside, "a_file is a file, not a folder"],
    );
    scratch.expect_failure(&["reproduce", "--out", &file], &[&file, "is a file"]);
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "mine");
    // A folder no file can be created in (a virtual file system): it ran the sweep, then
    // failed on the write.
    let proc_folder = Path::new("/proc");
    if proc_folder.is_dir() && std::fs::File::create(proc_folder.join("xtask-probe")).is_err() {
        scratch.expect_failure(
            &[
                "sweep",
                "--scenario",
                &line,
                "--controller",
                "mpc",
                "--seeds",
                "2",
                "--out",
                "/proc/sweep.json",
            ],
            &["/proc/sweep.json", "cannot create files in /proc"],
        );
        scratch.expect_failure(
            &["robustness", "--seeds", "1", "--out", "/proc/robustness"],
            &["/proc/robustness", "cannot create files in /proc"],
        );
    }
}
