//! The `own_loop` example's command line, its source compiled in here: a flag given twice is
//! refused, and a directory given as the pose file is an error naming it with nothing written
//! to stdout.

#[path = "../../examples/own_loop.rs"]
#[allow(dead_code)] // The example's `main` is its binary's entry, not called here.
mod example;

use std::path::{Path, PathBuf};

fn repository_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn arguments(items: &[&str]) -> Vec<String> {
    items.iter().map(|item| (*item).to_owned()).collect()
}

/// The shipped scenario and model, then `rest`.
fn with_files(rest: &[&str]) -> Vec<String> {
    let root = repository_root();
    let mut all = vec![
        "--scenario".to_owned(),
        root.join("fixtures/scenarios/line.toml")
            .display()
            .to_string(),
        "--model".to_owned(),
        root.join("fixtures/models/control_car.bin")
            .display()
            .to_string(),
    ];
    all.extend(arguments(rest));
    all
}

#[test]
fn a_flag_given_twice_is_refused_naming_it() {
    // `--model a --model b` used to run model b silently.
    let once = [
        ("--scenario", "s.toml"),
        ("--model", "m.bin"),
        ("--controller", "mpc"),
        ("--poses", "p.csv"),
        ("--jitter-tolerance", "0.1"),
        ("--max-gap-steps", "3"),
    ];
    let all: Vec<&str> = once
        .iter()
        .flat_map(|(flag, value)| [*flag, *value])
        .collect();
    let parsed = example::parse_args(arguments(&all).into_iter()).expect("each flag once");
    assert_eq!(parsed.model, PathBuf::from("m.bin"));
    assert_eq!(parsed.controller.as_deref(), Some("mpc"));
    for (flag, value) in once {
        let mut twice = all.clone();
        twice.extend([flag, value]);
        let error = match example::parse_args(arguments(&twice).into_iter()) {
            Err(error) => error,
            Ok(_) => panic!("{flag} twice was taken"),
        };
        assert!(error.contains(flag), "{error}");
        assert!(error.contains("twice"), "{error}");
        assert!(!error.contains('\n'), "one line: {error}");
    }
}

#[test]
fn a_directory_as_the_pose_file_writes_nothing_and_names_it() {
    let directory = repository_root().join("fixtures/poses");
    let mut stdout = Vec::new();
    let result = example::run(
        with_files(&["--poses", &directory.display().to_string()]),
        &mut stdout,
    );
    let error = result.expect_err("a directory is not a pose file");
    assert!(error.contains(&directory.display().to_string()), "{error}");
    assert!(error.contains("directory"), "{error}");
    assert!(stdout.is_empty(), "{:?}", String::from_utf8_lossy(&stdout));
    // The pose file itself runs as before: the header, then one command line per pose.
    let file = directory.join("line_jittered.csv");
    let mut stdout = Vec::new();
    example::run(
        with_files(&["--poses", &file.display().to_string()]),
        &mut stdout,
    )
    .unwrap();
    let written = String::from_utf8(stdout).unwrap();
    assert_eq!(written.lines().next(), Some("t,v,delta,status"));
    assert_eq!(written.lines().count(), 31);
}
