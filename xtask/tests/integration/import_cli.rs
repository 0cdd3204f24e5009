//! `cargo xtask import` as a user meets it: a good bag writes the data set and prints the
//! report; a bad input prints one `error:` line, exits non-zero and leaves no file; an existing
//! output is kept without `--force`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn recording(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../fixtures/recordings")
        .join(name)
}

fn scratch(case: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("xtask-import-{}-{case}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn xtask(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_xtask"))
        .arg("import")
        .args(args)
        .output()
        .unwrap()
}

/// Runs `xtask import` with `args` expecting success; returns its stdout.
fn import_succeeds(args: &[&str]) -> String {
    let output = xtask(args);
    assert!(
        output.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8_lossy(&output.stdout).into_owned()
}

/// Runs `xtask import` with `args` expecting a failure: non-zero exit and exactly one stderr
/// line, starting with `error:` and containing `mention`.
fn import_fails(args: &[&str], mention: &str) {
    let output = xtask(args);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "{args:?} succeeded: {stderr}");
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "{args:?}: not one line: {stderr:?}");
    assert!(
        lines[0].starts_with("error:") && lines[0].contains(mention),
        "{args:?}: {stderr:?}"
    );
}

/// The arguments of `xtask import` of `bag`'s `/odom` poses and `command_topic` commands,
/// writing to `out`.
fn bag_import<'a>(bag: &'a str, command_topic: &'a str, out: &'a str) -> [&'a str; 7] {
    [
        bag,
        "--pose-topic",
        "/odom",
        "--command-topic",
        command_topic,
        "--out",
        out,
    ]
}

#[test]
fn a_bag_imports_and_bad_inputs_leave_no_file() {
    let dir = scratch("bag");
    let out = dir.join("data.csv");
    let out_text = out.to_str().unwrap();
    let bag = recording("circle_odometry_ackermann.mcap");
    let bag_text = bag.to_str().unwrap();
    let import = bag_import(bag_text, "/cmd", out_text);
    let stdout = import_succeeds(&import);
    assert!(
        stdout.contains("runs: 1")
            && stdout.contains("/odom (nav_msgs/msg/Odometry): 501 messages"),
        "{stdout}"
    );
    let written = std::fs::read_to_string(&out).unwrap();
    assert!(written.starts_with("run,t,x,y,yaw,v,delta\n"));
    // The same command again is refused, and the file is kept.
    import_fails(&import, "--force");
    assert_eq!(std::fs::read_to_string(&out).unwrap(), written);

    let missing_out = dir.join("missing.csv");
    let missing_text = missing_out.to_str().unwrap();
    // A missing topic.
    import_fails(
        &bag_import(bag_text, "/nope", missing_text),
        "\"/nope\" not found",
    );
    // A truncated bag, and a file that is not MCAP at all.
    let bytes = std::fs::read(&bag).unwrap();
    let truncated = dir.join("cut.mcap");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let foreign = dir.join("foreign.mcap");
    std::fs::write(&foreign, b"run,t,x\n").unwrap();
    for (file, mention) in [(&truncated, "truncated"), (&foreign, "not an mcap file")] {
        let file = file.to_str().unwrap();
        import_fails(
            &[file, "--command-topic", "/cmd", "--out", missing_text],
            mention,
        );
    }
    // A CSV mapping with an unknown key.
    let csv = recording("circle_logger.csv");
    import_fails(
        &[
            csv.to_str().unwrap(),
            "--columns",
            "t=stamp,speed=v",
            "--out",
            missing_text,
        ],
        "unknown key \"speed\"",
    );
    assert!(!missing_out.exists());
    let leftovers: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|name| name.ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_logger_csv_imports_and_train_names_import_for_a_jittered_file() {
    let dir = scratch("csv");
    let out = dir.join("data.csv");
    let csv = recording("circle_logger.csv");
    import_succeeds(&[
        csv.to_str().unwrap(),
        "--columns",
        "t=stamp,x=pos_x,y=pos_y,yaw=heading,v=speed,delta=steer",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(out.exists());
    // The raw logger file renamed to the data-set columns is jittered: train refuses it and
    // names the import command.
    let raw = std::fs::read_to_string(&csv).unwrap();
    let mut renamed = String::from("run,t,x,y,yaw,v,delta\n");
    for line in raw.lines().skip(1) {
        let fields: Vec<&str> = line.split(',').collect();
        renamed.push_str(&format!(
            "0,{},{},{},{},{},{}\n",
            fields[0], fields[1], fields[2], fields[3], fields[5], fields[6]
        ));
    }
    let jittered = dir.join("jittered.csv");
    std::fs::write(&jittered, renamed).unwrap();
    let train = Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args([
            "train",
            "--data",
            jittered.to_str().unwrap(),
            "--out",
            dir.join("m.bin").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&train.stderr);
    assert!(!train.status.success());
    assert!(stderr.contains("cargo xtask import"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}
