//! The core of the `own_loop` example (`tracking::live::run_pose_stream`) on the pose file of
//! `fixtures/poses/`: one command line per pose, the same commands as stepping the
//! controller directly, the missed instant of the dropped pose, and one error naming the
//! line for every bad line.

use std::io::Cursor;
use std::path::{Path, PathBuf};
use tracking::TrackingError;
use tracking::live::{LiveConfig, LiveController, LiveStatus, Measurement, run_pose_stream};
use tracking::tracking_core::Pose;

fn repository_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn controller() -> LiveController {
    let root = repository_root();
    LiveController::from_files(
        &root.join("fixtures/scenarios/line.toml"),
        &root.join("fixtures/models/control_car.bin"),
        Some("rbf-apet-mpc"),
        LiveConfig::default(),
    )
    .expect("shipped files")
}

#[test]
fn the_pose_file_gives_one_command_line_per_pose() {
    let text = std::fs::read_to_string(repository_root().join("fixtures/poses/line_jittered.csv"))
        .expect("fixture");
    let mut written = Vec::new();
    let summary = run_pose_stream(
        &mut controller(),
        Cursor::new(text.as_bytes()),
        &mut written,
    )
    .unwrap();
    let written = String::from_utf8(written).expect("utf-8");
    let mut lines = written.lines();
    assert_eq!(lines.next(), Some("t,v,delta,status"));
    let commands: Vec<Vec<&str>> = lines.map(|line| line.split(',').collect()).collect();

    // The poses, read here by hand: comment lines and the header skipped.
    let poses: Vec<[f64; 5]> = text
        .lines()
        .filter(|line| !line.starts_with('#') && !line.starts_with('t'))
        .map(|line| {
            let values: Vec<f64> = line.split(',').map(|v| v.parse().unwrap()).collect();
            [values[0], values[1], values[2], values[3], values[4]]
        })
        .collect();
    assert_eq!(poses.len(), 30, "31 instants, one dropped");
    assert_eq!(commands.len(), poses.len());
    assert_eq!(summary.poses, 30);
    assert_eq!(summary.computed, 30);
    assert_eq!((summary.holding, summary.restarts), (0, 0));
    // The dropped pose is the one instant missed; every stamp is within the tolerance.
    assert_eq!((summary.missed, summary.late), (1, 0));

    // The same controller stepped directly gives the same commands and statuses.
    let mut direct = controller();
    for (pose, fields) in poses.iter().zip(&commands) {
        let [t, x, y, yaw, v] = *pose;
        let output = direct
            .step(&Measurement {
                t,
                pose: Pose::new(x, y, yaw),
                speed: Some(v),
            })
            .unwrap();
        assert_eq!(fields[0].parse::<f64>().unwrap(), t);
        assert_eq!(fields[1].parse::<f64>().unwrap(), output.command.v);
        assert_eq!(fields[2].parse::<f64>().unwrap(), output.command.delta);
        let expected = match output.status {
            LiveStatus::Started => "started",
            LiveStatus::Computed {
                missed: 0,
                late: 0.0,
            } => "computed",
            LiveStatus::Computed {
                missed: 1,
                late: 0.0,
            } => "computed;missed=1",
            other => panic!("t = {t}: {other:?}"),
        };
        assert_eq!(fields[3], expected, "t = {t}");
    }
    // The pose of 1.5 s is the one dropped: the next computes 1.6 s and misses one instant.
    let missed: Vec<&str> = commands
        .iter()
        .filter(|fields| fields[3] == "computed;missed=1")
        .map(|fields| fields[0])
        .collect();
    assert_eq!(missed, ["1.6002"]);
}

/// Runs the stream core on `text` and returns the error and the lines written before it.
fn failing(text: &str) -> (TrackingError, Vec<String>) {
    let mut written = Vec::new();
    let error = run_pose_stream(
        &mut controller(),
        Cursor::new(text.as_bytes()),
        &mut written,
    )
    .expect_err("a bad line");
    let lines = String::from_utf8(written)
        .expect("utf-8")
        .lines()
        .map(str::to_owned)
        .collect();
    (error, lines)
}

/// `error` is the one-line error of line `line` of `text`, naming `needle`.
fn assert_pose_line_error(error: &TrackingError, text: &str, line: usize, needle: &str) {
    match error {
        TrackingError::PoseLine { line: got, .. } => assert_eq!(*got, line, "{text:?}"),
        other => panic!("{text:?}: {other:?}"),
    }
    let message = error.to_string();
    assert!(message.contains(needle), "{text:?}: {message}");
    assert!(!message.contains('\n'), "one line: {message}");
}

#[test]
fn a_stream_without_a_pose_is_an_error() {
    for (text, lines) in [
        ("", 0),
        ("t,x,y,yaw\n", 1),
        ("\u{feff}t,x,y,yaw,v\n\n# no poses yet\n", 3),
    ] {
        let (error, written) = failing(text);
        assert!(
            matches!(error, TrackingError::NoPoses { lines: got } if got == lines),
            "{text:?}: {error:?}"
        );
        assert!(error.to_string().contains("no pose"), "{error}");
        // Only the command header was written.
        assert_eq!(written, ["t,v,delta,status"], "{text:?}");
    }
}

#[test]
fn every_bad_line_is_one_error_naming_it() {
    let cases = [
        ("t,x,y,yaw\n0,0,0,0\n0.1,0.5,zero,0\n", 3, "field 3 (y)"),
        ("0,0,0,0\n0.1,0.5,0\n", 2, "3 fields"),
        ("0,0,0,0\n0.1,0.5,0,0,5,9\n", 2, "6 fields"),
        ("0,0,0,0\n0.1,0.5,0,NaN\n", 2, "non-finite yaw"),
        ("0,0,0,0\n0.1,0.5,0,0\n0.1,1,0,0\n", 3, "repeats"),
        ("0,0,0,0\n0.1,0.5,0,0\n0.05,1,0,0\n", 3, "goes back"),
        ("time,x,y,heading\n0,0,0,0\n", 1, "header"),
    ];
    for (text, line, needle) in cases {
        let (error, written) = failing(text);
        assert_pose_line_error(&error, text, line, needle);
        // The header, and a command for each good pose before the bad line.
        let good_poses = text
            .lines()
            .take(line - 1)
            .filter(|l| l.starts_with(|c: char| c.is_ascii_digit()))
            .count();
        assert_eq!(written.len(), 1 + good_poses, "{text:?}: {written:?}");
    }
}

/// What the stream core writes for `text`, which must be read without an error.
fn commands_of(text: &str) -> String {
    let mut written = Vec::new();
    run_pose_stream(
        &mut controller(),
        Cursor::new(text.as_bytes()),
        &mut written,
    )
    .unwrap_or_else(|error| panic!("{text:?}: {error}"));
    String::from_utf8(written).expect("utf-8")
}

#[test]
fn a_byte_order_mark_and_quotes_are_read_as_the_data_set_reader_reads_them() {
    // A spreadsheet's CSV export opens with a UTF-8 byte-order mark and may quote every
    // field; the data-set reader (the csv crate) takes both, the pose stream refused them.
    let plain = "t,x,y,yaw,v\n0,0,0,0.46365,5\n0.1005,0.5025,0.2450,0.44385,5\n";
    let expected = commands_of(plain);
    assert_eq!(expected.lines().count(), 3, "{expected}");
    let quoted_header = "\"t\",\"x\",\"y\",\"yaw\",\"v\"\n0,0,0,0.46365,5\n\
                         0.1005,0.5025,0.2450,0.44385,5\n";
    let quoted_fields = "\"t\",\"x\",\"y\",\"yaw\",\"v\"\r\n\"0\",\"0\",\"0\",\"0.46365\",\"5\"\r\n\
                         \" 0.1005\",0.5025,\"0.2450\",0.44385,\"5\"\r\n";
    let variants = [
        format!("\u{feff}{plain}"),
        quoted_header.to_owned(),
        format!("\u{feff}{quoted_header}"),
        quoted_fields.to_owned(),
        format!("\u{feff}# a comment first\n{plain}"),
        // No header: the mark opens the first pose.
        format!("\u{feff}{}", &plain["t,x,y,yaw,v\n".len()..]),
    ];
    for text in &variants {
        assert_eq!(commands_of(text), expected, "{text:?}");
    }
    // The data-set reader reads the same mark and quotes.
    let dataset = "\u{feff}\"run\",\"t\",\"x\",\"y\",\"yaw\",\"v\",\"delta\"\n\
                   \"0\",\"0\",0,0,0,1,0\n0,0.1,0.1,0,0,,\n";
    tracking::dataset_csv::read_dataset_from(dataset.as_bytes()).expect("data-set reader");
}

#[test]
fn a_byte_order_mark_past_the_start_or_a_bad_quoted_field_is_one_error_naming_the_line() {
    let cases = [
        ("0,0,0,0\n\u{feff}0.1,0.5,0,0\n", 2, "byte-order mark"),
        ("\u{feff}\u{feff}t,x,y,yaw\n0,0,0,0\n", 1, "byte-order mark"),
        ("\"t\",\"x\",\"y\",\"heading\"\n0,0,0,0\n", 1, "header"),
        (
            "0,0,0,0\n0.1,\"0.5\",\"zero\",0\n",
            2,
            "field 3 (y) = \"zero\"",
        ),
        ("0,0,0,0\n\"0.1,0.5\",0,0\n", 2, "field 1 (t)"),
    ];
    for (text, line, needle) in cases {
        let (error, _) = failing(text);
        assert_pose_line_error(&error, text, line, needle);
    }
}

#[test]
fn a_directory_given_as_the_pose_file_is_an_error_naming_it() {
    // A directory opens on Unix and fails only when read, after the command header was out,
    // as "pose stream: Is a directory" without the path.
    let directory = repository_root().join("fixtures/poses");
    match tracking::live::open_pose_file(&directory) {
        Err(error @ TrackingError::Io { .. }) => {
            let message = error.to_string();
            assert!(
                message.contains(&directory.display().to_string()),
                "{message}"
            );
            assert!(message.contains("directory"), "{message}");
        }
        Err(other) => panic!("{other:?}"),
        Ok(_) => panic!("a directory was opened as a pose file"),
    }
    let missing = directory.join("no such file.csv");
    assert!(matches!(
        tracking::live::open_pose_file(&missing),
        Err(TrackingError::Io { path, .. }) if path == missing
    ));
    // A pose file opens and streams as before.
    let file = tracking::live::open_pose_file(&directory.join("line_jittered.csv")).unwrap();
    let mut written = Vec::new();
    let summary = run_pose_stream(&mut controller(), file, &mut written).unwrap();
    assert_eq!(summary.poses, 30);
}
