//! The committed files under `fixtures/` are what `cargo xtask fixtures` makes (run it after
//! changing a generator), and the shipped lifting specs parse.

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn committed_fixtures_are_fresh() {
    let output = Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args(["fixtures", "--check", "--root"])
        .arg(root())
        .output()
        .expect("xtask runs");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    assert!(stderr.contains("4 fixtures are fresh"), "{stderr}");
}

#[test]
fn a_stale_fixture_is_reported() {
    // A copy of the repository's fixtures with one data set given an extra byte.
    let scratch = std::env::temp_dir().join(format!("xtask-fixtures-{}", std::process::id()));
    let data = scratch.join("fixtures/data");
    std::fs::create_dir_all(&data).unwrap();
    let models = scratch.join("fixtures/models");
    std::fs::create_dir_all(&models).unwrap();
    for name in ["car_wide_small.csv", "car_operation_small.csv"] {
        std::fs::copy(root().join("fixtures/data").join(name), data.join(name)).unwrap();
    }
    std::fs::copy(
        root().join("fixtures/models/control_car.bin"),
        models.join("control_car.bin"),
    )
    .unwrap();
    let changed = data.join("car_wide_small.csv");
    let mut bytes = std::fs::read(&changed).unwrap();
    bytes.push(b'\n');
    std::fs::write(&changed, bytes).unwrap();
    let output = Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args(["fixtures", "--check", "--root"])
        .arg(&scratch)
        .output()
        .expect("xtask runs");
    std::fs::remove_dir_all(&scratch).unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "{stderr}");
    assert!(
        stderr.contains("stale fixtures") && stderr.contains("fixtures/data/car_wide_small.csv"),
        "{stderr}"
    );
    assert!(!stderr.contains("control_car.bin"), "{stderr}");
}

#[test]
fn committed_data_sets_read_back_with_their_shape() {
    // The generator's configuration: 4 runs x 2 s at 0.02 s.
    for name in ["car_wide_small.csv", "car_operation_small.csv"] {
        let data =
            tracking::dataset_csv::read_dataset(&root().join("fixtures/data").join(name)).unwrap();
        assert_eq!(data.runs.len(), 4, "{name}");
        for run in &data.runs {
            assert_eq!(run.transitions(), 100, "{name}");
            assert!((run.dt - 0.02).abs() < 1e-12, "{name}");
        }
    }
}

#[test]
fn every_shipped_lifting_spec_parses_and_default_is_the_library_default() {
    let dir = root().join("fixtures/liftings");
    let mut parsed = 0;
    for entry in std::fs::read_dir(&dir).expect("fixtures/liftings") {
        let path = entry.expect("entry").path();
        if path.extension().is_some_and(|e| e == "toml") {
            let text = std::fs::read_to_string(&path).unwrap();
            let spec = experiments::models::parse_spec_toml(&text)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            if path.file_name().is_some_and(|n| n == "default.toml") {
                assert_eq!(spec, tracking::koopman_edmd::ModelSpec::car_default());
            }
            parsed += 1;
        }
    }
    assert!(parsed >= 3, "parsed {parsed} specs");
}
