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

/// The `delta` of the first data-set row of `path`.
fn first_delta(path: &Path) -> f64 {
    let text = std::fs::read_to_string(path).unwrap();
    let row = text.lines().nth(1).unwrap();
    row.rsplit(',').next().unwrap().parse().unwrap()
}

#[test]
fn a_twist_command_topic_needs_its_reading_said_and_an_ackermann_one_refuses_it() {
    let dir = scratch("twist");
    let out = dir.join("data.csv");
    let out_text = out.to_str().unwrap();
    let twist = recording("circle_pose_twist_yaw_rate.mcap");
    let twist_text = twist.to_str().unwrap();
    // The review's command: it wrote delta = 0.247 (the yaw rate) without a word.
    import_fails(
        &bag_import(twist_text, "/cmd", out_text),
        "circle_pose_twist_yaw_rate.mcap: command topic \"/cmd\" is geometry_msgs/msg/Twist, \
         whose angular.z is a yaw rate by ROS convention or a steering angle on some robots: say \
         which with --twist-angular yaw-rate (with --wheelbase) or --twist-angular steering",
    );
    assert!(!out.exists());
    // Said, each reading gives its own angle: the drive's 0.3 rad from the yaw rate, the yaw
    // rate's value itself read as an angle.
    let mut yaw_rate = bag_import(twist_text, "/cmd", out_text).to_vec();
    yaw_rate.extend(["--twist-angular", "yaw-rate", "--wheelbase", "2.5"]);
    import_succeeds(&yaw_rate);
    assert!(
        (first_delta(&out) - 0.3).abs() < 1e-9,
        "{}",
        first_delta(&out)
    );
    let mut steering = bag_import(twist_text, "/cmd", out_text).to_vec();
    steering.extend(["--twist-angular", "steering", "--force"]);
    import_succeeds(&steering);
    assert!(
        (first_delta(&out) - 0.2475).abs() < 1e-3,
        "{}",
        first_delta(&out)
    );
    // An angle needs no wheelbase: given, it is refused rather than ignored.
    let unused = dir.join("unused_wheelbase.csv");
    let mut with_wheelbase = bag_import(twist_text, "/cmd", unused.to_str().unwrap()).to_vec();
    with_wheelbase.extend(["--twist-angular", "steering", "--wheelbase", "2.5"]);
    import_fails(
        &with_wheelbase,
        "--wheelbase given, but command topic \"/cmd\" is read as a steering angle",
    );
    assert!(!unused.exists());

    let ackermann = recording("circle_odometry_ackermann.mcap");
    let missing = dir.join("missing.csv");
    for (extra, options) in [
        (&["--twist-angular", "steering"][..], "--twist-angular"),
        (&["--wheelbase", "2.5"][..], "--wheelbase"),
    ] {
        let mut args = bag_import(
            ackermann.to_str().unwrap(),
            "/cmd",
            missing.to_str().unwrap(),
        )
        .to_vec();
        args.extend(extra);
        import_fails(
            &args,
            &format!(
                "{options} given, but command topic \"/cmd\" is \
                 ackermann_msgs/msg/AckermannDriveStamped, whose steering_angle is read as it \
                 is: drop {options}"
            ),
        );
    }
    assert!(!missing.exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_odometry_command_topic_names_its_type() {
    let dir = scratch("odom-command");
    let out = dir.join("data.csv");
    let bag = recording("circle_odometry_ackermann.mcap");
    // It said "empty recording: no command sample in /odom".
    import_fails(
        &bag_import(bag.to_str().unwrap(), "/odom", out.to_str().unwrap()),
        "topic \"/odom\" has message type \"nav_msgs/msg/Odometry\", which is not a command type \
         (supported: ackermann_msgs/msg/AckermannDriveStamped, geometry_msgs/msg/Twist, \
         geometry_msgs/msg/TwistStamped)",
    );
    assert!(!out.exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_csv_in_milliseconds_with_a_comment_line_or_a_nan_is_named() {
    let dir = scratch("csv-review");
    let out = dir.join("data.csv");
    let logger = std::fs::read_to_string(recording("circle_logger.csv")).unwrap();
    let mut lines: Vec<String> = logger.lines().map(str::to_owned).collect();
    let millis: Vec<String> = lines
        .iter()
        .enumerate()
        .map(|(index, line)| match (index, line.split_once(',')) {
            (0, _) | (_, None) => line.clone(),
            (_, Some((t, rest))) => {
                let t: f64 = t.parse().unwrap();
                format!("{:.0},{rest}", t * 1e3)
            }
        })
        .collect();
    let commented = format!("# logger v2\n{logger}");
    let mut fields: Vec<String> = lines[99].split(',').map(str::to_owned).collect();
    fields[1] = "NaN".to_owned();
    lines[99] = fields.join(",");
    let cases = [
        (
            "millis.csv",
            millis.join("\n") + "\n",
            "hint: the time column's median step is 20, 200 grid steps: are the stamps \
             milliseconds? the time column must be in seconds",
        ),
        (
            "commented.csv",
            commented,
            "csv: column \"stamp\" (mapped to t) is not in the header, which reads 1 field: \
             \"# logger v2\" (a comment line? the header must be the file's first line)",
        ),
        (
            "nan.csv",
            lines.join("\n") + "\n",
            "nan.csv: csv line 100, column \"pos_x\": non-finite x = NaN",
        ),
    ];
    for (name, text, mention) in cases {
        let input = dir.join(name);
        std::fs::write(&input, text).unwrap();
        import_fails(
            &[
                input.to_str().unwrap(),
                "--columns",
                "t=stamp,x=pos_x,y=pos_y,yaw=heading,v=speed,delta=steer",
                "--out",
                out.to_str().unwrap(),
            ],
            mention,
        );
    }
    assert!(!out.exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_csv_refuses_a_bags_options_and_a_bag_a_csvs() {
    let dir = scratch("csv-twist");
    let out = dir.join("data.csv");
    let csv = recording("circle_logger.csv");
    let columns = "t=stamp,x=pos_x,y=pos_y,yaw=heading,v=speed,delta=steer";
    for (options, mention) in [
        (
            &["--twist-angular", "yaw-rate"][..],
            "--twist-angular does not apply to a CSV",
        ),
        (&["--wheelbase", "2.5"][..], "--wheelbase does not apply"),
        (&["--command-topic", "/cmd"][..], "--command-topic does not"),
        (&["--pose-topic", "/odom"][..], "--pose-topic does not"),
        (&["--min-speed", "0.1"][..], "--min-speed does not"),
        (
            &["--pose-topic", "/odom", "--wheelbase", "2.5"][..],
            "--pose-topic, --wheelbase do not apply",
        ),
    ] {
        let mut args = vec![
            csv.to_str().unwrap(),
            "--columns",
            columns,
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(options);
        import_fails(&args, mention);
        assert!(!out.exists(), "{options:?} left {}", out.display());
    }
    let bag = recording("circle_odometry_ackermann.mcap");
    import_fails(
        &[
            bag.to_str().unwrap(),
            "--columns",
            columns,
            "--out",
            out.to_str().unwrap(),
        ],
        "--columns does not apply to an MCAP bag",
    );
    assert!(!out.exists());
    import_fails(
        &["--write-fixtures", "--out", out.to_str().unwrap()],
        "--write-fixtures regenerates fixtures/recordings/ and takes no recording or --out",
    );
    assert!(!out.exists());
}
