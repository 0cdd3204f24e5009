//! Scenario files: the shipped ones parse and validate; unknown keys, bad run settings and
//! unknown controller names are typed errors; TOML round trips; the paper's literal trigger
//! settings.

use std::path::{Path, PathBuf};
use tracking::event_trigger::DeviationMeasure;
use tracking::scenario::ControllerSpec;
use tracking::{ControllerKind, Scenario, TrackingError};

fn scenario_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/scenarios")
}

/// The shipped scenario files, sorted by path.
fn shipped() -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(scenario_dir())
        .unwrap()
        .map(|entry| entry.unwrap().path())
        .filter(|path| path.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    files
}

/// The shipped line scenario's text.
fn line_text() -> String {
    std::fs::read_to_string(scenario_dir().join("line.toml")).unwrap()
}

/// The reason of a [`TrackingError::Scenario`]; any other outcome fails the test.
fn scenario_reason(result: Result<Scenario, TrackingError>) -> String {
    match result {
        Err(TrackingError::Scenario { reason }) => reason,
        Err(other) => panic!("expected TrackingError::Scenario, got {other:?}"),
        Ok(scenario) => panic!("expected an error, parsed {scenario:?}"),
    }
}

/// `text` with `line` inserted right after the header `[section]` (or at the top for `None`).
fn with_line(text: &str, section: Option<&str>, line: &str) -> String {
    match section {
        None => format!("{line}\n{text}"),
        Some(section) => {
            let header = format!("[{section}]\n");
            if text.contains(&header) {
                text.replacen(&header, &format!("{header}{line}\n"), 1)
            } else {
                format!("{text}\n{header}{line}\n")
            }
        }
    }
}

#[test]
fn every_shipped_scenario_parses_and_validates() {
    let files = shipped();
    let names: Vec<String> = files
        .iter()
        .map(|path| path.file_stem().unwrap().to_string_lossy().into_owned())
        .collect();
    // The paper's two cases, nominal and disturbed (section 5.2), are among them.
    for paper in [
        "double_shift",
        "double_shift_disturbed",
        "line",
        "line_disturbed",
    ] {
        assert!(
            names.iter().any(|n| n == paper),
            "{paper} missing from {names:?}"
        );
    }
    for path in &files {
        let scenario =
            Scenario::from_file(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        scenario.validate().unwrap();
        // A scenario without a separate reference file is complete as text too.
        if scenario.reference_file.is_none() {
            let text = std::fs::read_to_string(path).unwrap();
            assert_eq!(Scenario::from_toml(&text).unwrap(), scenario);
        }
        // The paper's protocol: 30 s at 0.1 s from the origin at 5 m/s, 301 steps.
        assert_eq!(scenario.run.duration, 30.0, "{}", path.display());
        assert_eq!(scenario.run.control_dt, 0.1);
        assert_eq!(scenario.steps(), 301);
        assert_eq!(scenario.run.initial_pose, [0.0; 3]);
        assert_eq!(scenario.initial_speed(), 5.0);
        // The file name is the scenario's name, and only the disturbed ones carry a disturbance.
        let stem = path.file_stem().unwrap().to_string_lossy();
        assert_eq!(scenario.name, stem);
        assert_eq!(
            scenario.plant.disturbance.terms.is_empty(),
            !stem.ends_with("_disturbed"),
            "{}",
            path.display()
        );
        // The paper's weights (section 5.2).
        assert_eq!(scenario.controller.q, [1.0, 1.0, 0.5]);
        assert_eq!(scenario.controller.r, [0.4, 0.4]);
        assert_eq!(scenario.controller.p, [0.5, 0.5, 0.5]);
        assert_eq!(scenario.controller.lambda, 0.05);
        assert_eq!(scenario.controller.n0, 20);
    }
}

#[test]
fn unknown_keys_are_scenario_errors_naming_the_key() {
    let text = line_text();
    for (section, key) in [
        (None, "top_level_typo"),
        (Some("run"), "run_typo"),
        (Some("controller"), "controller_typo"),
        (Some("observer"), "observer_typo"),
        (Some("plant"), "plant_typo"),
        (Some("reference"), "reference_typo"),
    ] {
        let broken = with_line(&text, section, &format!("{key} = 1"));
        let reason = scenario_reason(Scenario::from_toml(&broken));
        assert!(reason.contains(key), "{section:?}: {reason}");
        assert!(!reason.contains('\n'), "one line: {reason}");
    }
}

#[test]
fn invalid_run_settings_are_scenario_errors() {
    let text = line_text();
    let duration = text.replace("duration = 30.0", "duration = -1.0");
    assert_ne!(duration, text);
    let reason = scenario_reason(Scenario::from_toml(&duration));
    assert!(
        reason.contains("duration") && reason.contains("-1"),
        "{reason}"
    );

    let control_dt = text.replace("control_dt = 0.1", "control_dt = 0.0");
    assert_ne!(control_dt, text);
    let reason = scenario_reason(Scenario::from_toml(&control_dt));
    assert!(reason.contains("control_dt"), "{reason}");

    let pose = text.replace(
        "initial_pose = [0.0, 0.0, 0.0]",
        "initial_pose = [0.0, nan, 0.0]",
    );
    assert_ne!(pose, text);
    let reason = scenario_reason(Scenario::from_toml(&pose));
    assert!(reason.contains("initial_pose"), "{reason}");

    let horizon = with_line(&text, Some("controller"), "n0 = 0");
    let reason = scenario_reason(Scenario::from_toml(&horizon));
    assert!(reason.contains("n0"), "{reason}");
}

#[test]
fn invalid_values_set_in_code_fail_validation() {
    let base = Scenario::from_toml(&line_text()).unwrap();
    let mut infinite = base.clone();
    infinite.run.duration = f64::INFINITY;
    assert!(matches!(
        infinite.validate(),
        Err(TrackingError::Scenario { .. })
    ));
    let mut negative_speed = base.clone();
    negative_speed.run.initial_speed = Some(-1.0);
    assert!(matches!(
        negative_speed.validate(),
        Err(TrackingError::Scenario { .. })
    ));
    let mut floor = base.clone();
    floor.controller.n_min = 0;
    assert!(matches!(
        floor.validate(),
        Err(TrackingError::Scenario { .. })
    ));
    let mut terminal = base;
    terminal.controller.p = vec![0.5, 0.5];
    match terminal.validate() {
        Err(TrackingError::Scenario { reason }) => {
            assert!(reason.contains("controller.p"), "{reason}")
        }
        other => panic!("expected a scenario error, got {other:?}"),
    }
}

#[test]
fn unknown_controller_name_is_a_typed_error() {
    match ControllerKind::by_name("nope") {
        Err(TrackingError::UnknownController { name }) => assert_eq!(name, "nope"),
        other => panic!("expected UnknownController, got {other:?}"),
    }
    for kind in ControllerKind::all() {
        assert_eq!(ControllerKind::by_name(kind.name()).unwrap(), kind);
    }
    let names: Vec<&str> = ControllerKind::all().map(|k| k.name()).collect();
    assert_eq!(names, ["mpc", "apet-mpc", "rbf-mpc", "rbf-apet-mpc"]);
}

#[test]
fn toml_round_trip_gives_an_equal_scenario() {
    for path in shipped() {
        let scenario = Scenario::from_file(&path).unwrap();
        let written = scenario.to_toml().unwrap();
        let back = Scenario::from_toml(&written)
            .unwrap_or_else(|e| panic!("{}: {e}\n{written}", path.display()));
        assert_eq!(back, scenario, "{}", path.display());
    }
}

#[test]
fn paper_literal_settings_are_sigma_four_and_floor_five() {
    let spec = ControllerSpec::default();
    let literal = spec.paper_literal();
    assert_eq!(literal.sigma, 4);
    assert_eq!(literal.n_min, 5);
    assert_eq!(literal.deviation, DeviationMeasure::Euclidean);
    // Everything else is kept.
    assert_eq!(
        ControllerSpec {
            sigma: spec.sigma,
            n_min: spec.n_min,
            deviation: spec.deviation,
            ..literal.clone()
        },
        spec
    );
    let apet = literal.apet_config().unwrap();
    assert_eq!(apet.min_gap, 4);
    assert_eq!(apet.horizon.floor, 5);
    assert_eq!(apet.horizon.initial, 20);
    apet.validate().unwrap();
}

#[test]
fn unknown_keys_inside_a_disturbance_term_are_scenario_errors() {
    let text = std::fs::read_to_string(scenario_dir().join("line_disturbed.toml")).unwrap();
    let broken = text.replacen("value = 0.15", "value = 0.15\nterm_typo = 1", 1);
    assert_ne!(broken, text, "the scenario has a constant term");
    let reason = scenario_reason(Scenario::from_toml(&broken));
    assert!(reason.contains("term_typo"), "{reason}");
    // A field of another signal kind is refused too.
    let wrong_field = text.replacen("value = 0.15", "value = 0.15\namplitude = 1.0", 1);
    let reason = scenario_reason(Scenario::from_toml(&wrong_field));
    assert!(reason.contains("amplitude"), "{reason}");
}
