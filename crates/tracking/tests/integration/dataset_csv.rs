//! Data-set CSV files: round trips, atomic writes, and one typed error per kind of bad input.

use tracking::dataset_csv::{
    DatasetCsvError, read_dataset, read_dataset_from, write_dataset, write_dataset_to,
};
use tracking::tracking_core::{Dataset, Run};

fn sample_data() -> Dataset {
    let run = |offset: f64, transitions: usize| Run {
        dt: 0.02,
        outputs: (0..=transitions)
            .map(|k| {
                vec![
                    offset + k as f64 * 0.1,
                    -0.5 * k as f64,
                    0.1 / 3.0 * k as f64,
                ]
            })
            .collect(),
        inputs: (0..transitions)
            .map(|k| vec![5.0 + k as f64, -0.25])
            .collect(),
    };
    Dataset {
        runs: vec![run(0.0, 3), run(1e-20, 2)],
    }
}

/// A bad input and the check its error must pass.
type Case = (String, fn(&DatasetCsvError) -> bool);

fn read(text: &str) -> Result<Dataset, DatasetCsvError> {
    read_dataset_from(text.as_bytes())
}

#[test]
fn round_trip_preserves_every_value() {
    let data = sample_data();
    let mut bytes = Vec::new();
    write_dataset_to(&mut bytes, &data).unwrap();
    let text = String::from_utf8(bytes).unwrap();
    // Shortest round-trip formatting, signed zero included.
    assert!(text.starts_with("run,t,x,y,yaw,v,delta\n0,0,0,-0,0,5,-0.25\n"));
    // The last row of each run has empty inputs.
    assert!(text.contains("\n0,0.06,0.30000000000000004,-1.5,0.1,,\n"));
    let back = read(&text).unwrap();
    assert_eq!(back.runs.len(), 2);
    for (a, b) in back.runs.iter().zip(&data.runs) {
        assert_eq!(a.outputs, b.outputs);
        assert_eq!(a.inputs, b.inputs);
        assert!((a.dt - b.dt).abs() < 1e-15);
    }
}

#[test]
fn columns_may_come_in_any_order() {
    let text = "t,run,delta,v,x,y,yaw\n0,0,0.1,2,0,0,0\n0.5,0,,,1,0,0\n";
    let data = read(text).unwrap();
    assert_eq!(data.runs[0].inputs, vec![vec![2.0, 0.1]]);
    assert!((data.runs[0].dt - 0.5).abs() < 1e-15);
}

#[test]
fn each_bad_input_has_its_error() {
    let header = "run,t,x,y,yaw,v,delta\n";
    let cases: Vec<Case> = vec![
        (String::new(), |e| {
            matches!(e, DatasetCsvError::Empty { .. })
        }),
        (header.to_owned(), |e| {
            matches!(e, DatasetCsvError::Empty { .. })
        }),
        ("run,t,x,y,yaw,v\n0,0,0,0,0,1\n".to_owned(), |e| {
            matches!(e, DatasetCsvError::MissingColumn { column: "delta" })
        }),
        (
            "run,t,x,y,yaw,v,delta,z\n".to_owned(),
            |e| matches!(e, DatasetCsvError::UnknownColumn { column } if column == "z"),
        ),
        (format!("{header}0,0,0,abc,0,1,0\n0,1,0,0,0,,\n"), |e| {
            matches!(
                e,
                DatasetCsvError::MalformedNumber {
                    line: 2,
                    column: "y",
                    ..
                }
            )
        }),
        (format!("{header}0,0,0,0,NaN,1,0\n0,1,0,0,0,,\n"), |e| {
            matches!(
                e,
                DatasetCsvError::NonFinite {
                    line: 2,
                    column: "yaw",
                    ..
                }
            )
        }),
        (format!("{header}0,0,0,0,0,1,0\n0,0,0,0,0,,\n"), |e| {
            matches!(
                e,
                DatasetCsvError::TimeNotIncreasing {
                    line: 3,
                    run: 0,
                    ..
                }
            )
        }),
        (
            format!("{header}0,0,0,0,0,1,0\n0,1,0,0,0,1,0\n0,3,0,0,0,,\n"),
            |e| {
                matches!(
                    e,
                    DatasetCsvError::NonUniformDt {
                        line: 4,
                        run: 0,
                        ..
                    }
                )
            },
        ),
        (
            format!("{header}0,0,0,0,0,1,0\n0,1,0,0,0,,\n1,0,0,0,0,1,0\n1,2,0,0,0,,\n"),
            |e| matches!(e, DatasetCsvError::NonUniformDt { run: 1, .. }),
        ),
        (
            format!("{header}0,0,0,0,0,1,0\n0,1,0,0,0,,\n1,0,0,0,0,,\n"),
            |e| matches!(e, DatasetCsvError::ShortRun { run: 1, rows: 1 }),
        ),
        (
            format!("{header}0,0,0,0,0,,\n0,1,0,0,0,1,0\n0,2,0,0,0,,\n"),
            |e| {
                matches!(
                    e,
                    DatasetCsvError::MissingValue {
                        line: 2,
                        column: "v"
                    }
                )
            },
        ),
        (
            format!(
                "{header}0,0,0,0,0,1,0\n0,1,0,0,0,,\n1,0,0,0,0,1,0\n1,1,0,0,0,,\n0,2,0,0,0,,\n"
            ),
            |e| matches!(e, DatasetCsvError::RunNotContiguous { line: 6, run: 0 }),
        ),
        (format!("{header}0,0,0,0\n"), |e| {
            matches!(e, DatasetCsvError::Csv { .. })
        }),
    ];
    for (text, expected) in cases {
        let error = read(&text).unwrap_err();
        assert!(expected(&error), "{text:?} gave {error:?}");
        // Messages are one lower-case line.
        let message = error.to_string();
        assert!(!message.contains('\n'));
    }
}

#[test]
fn files_are_written_atomically_and_not_overwritten() {
    let folder = std::env::temp_dir().join(format!("dataset_csv_test_{}", std::process::id()));
    std::fs::create_dir_all(&folder).unwrap();
    let path = folder.join("data.csv");
    let _ = std::fs::remove_file(&path);
    assert!(matches!(
        read_dataset(&path),
        Err(DatasetCsvError::MissingFile { .. })
    ));
    let data = sample_data();
    write_dataset(&path, &data, false).unwrap();
    assert!(matches!(
        write_dataset(&path, &data, false),
        Err(DatasetCsvError::OutputExists { .. })
    ));
    write_dataset(&path, &data, true).unwrap();
    assert_eq!(
        read_dataset(&path).unwrap().runs[1].outputs,
        data.runs[1].outputs
    );
    // An invalid data set leaves nothing behind: no output, no temporary file.
    let bad = Dataset {
        runs: vec![Run {
            dt: 0.1,
            outputs: vec![vec![0.0, 0.0]; 2],
            inputs: vec![vec![1.0, 0.0]],
        }],
    };
    let other = folder.join("bad.csv");
    assert!(matches!(
        write_dataset(&other, &bad, false),
        Err(DatasetCsvError::InvalidData { .. })
    ));
    let entries: Vec<_> = std::fs::read_dir(&folder)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(entries, vec![std::ffi::OsString::from("data.csv")]);
    std::fs::remove_dir_all(&folder).unwrap();
}
