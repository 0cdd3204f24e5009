//! Scenario files: the shipped ones parse and validate; unknown keys, bad run settings and
//! unknown controller names are typed errors; TOML round trips; the paper's literal trigger
//! settings; keys of the earlier flat `[controller]` table name their new place.

use std::path::{Path, PathBuf};
use tracking::event_trigger::{
    ApetConfig, DeviationMeasure, MeasurementNoise, TerminalRegion, ThresholdRule, TriggerThreshold,
};
use tracking::mpc_qp::{MpcConfig, Weight};
use tracking::rbf_observer::{Compensation, CompensationConfig};
use tracking::scenario::ControllerConfig;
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
        let mpc = &scenario.controller.mpc;
        assert_eq!(mpc.output_weight, Weight::Diagonal(vec![1.0, 1.0, 0.5]));
        assert_eq!(mpc.input_weight, Weight::Diagonal(vec![0.4, 0.4]));
        assert_eq!(mpc.terminal_weight, Weight::Diagonal(vec![0.5, 0.5, 0.5]));
        assert_eq!(mpc.terminal_radius, Some(0.05));
        assert_eq!(mpc.max_horizon, 20);
    }
}

#[test]
fn unknown_keys_are_scenario_errors_naming_the_key() {
    let text = line_text();
    for (section, key) in [
        (None, "top_level_typo"),
        (Some("run"), "run_typo"),
        (Some("controller"), "controller_typo"),
        (Some("controller.mpc"), "mpc_typo"),
        (Some("controller.mpc.bounds"), "bounds_typo"),
        (Some("controller.trigger"), "trigger_typo"),
        (Some("controller.trigger.threshold"), "threshold_typo"),
        (Some("controller.compensation"), "compensation_typo"),
        (Some("observer"), "observer_typo"),
        (Some("plant"), "plant_typo"),
        (Some("reference"), "reference_typo"),
    ] {
        // The threshold table is tagged by its kind; a typo beside a valid kind is refused.
        let line = match section {
            Some("controller.trigger.threshold") => format!("kind = \"chi_square\"\n{key} = 1"),
            _ => format!("{key} = 1"),
        };
        let broken = with_line(&text, section, &line);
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

    // More steps than a run's log can hold: refused when read (it used to abort the process
    // on the log's allocation).
    for (from, to) in [
        ("duration = 30.0", "duration = 1e12"),
        ("control_dt = 0.1", "control_dt = 1e-9"),
    ] {
        let long = text.replace(from, to);
        assert_ne!(long, text);
        let reason = scenario_reason(Scenario::from_toml(&long));
        assert!(
            reason.contains("steps") && reason.contains("1000000"),
            "{reason}"
        );
    }

    let pose = text.replace(
        "initial_pose = [0.0, 0.0, 0.0]",
        "initial_pose = [0.0, nan, 0.0]",
    );
    assert_ne!(pose, text);
    let reason = scenario_reason(Scenario::from_toml(&pose));
    assert!(reason.contains("initial_pose"), "{reason}");

    // Named as the file writes it, not as the MPC crate calls it (max_horizon).
    let horizon = with_line(&text, Some("controller.mpc"), "N0 = 0");
    let reason = scenario_reason(Scenario::from_toml(&horizon));
    assert!(reason.contains("controller.mpc.N0 = 0"), "{reason}");
}

#[test]
fn the_paper_names_set_the_crates_configurations() {
    let text = with_line(
        &line_text(),
        Some("controller.mpc"),
        "Q = [2.0, 2.0, 1.0]\nR = [[0.4, 0.1], [0.1, 0.4]]\nP = [1.0, 1.0, 1.0]\nlambda = 0.1\nN0 = 25\nbounds = { dv_max = 0.4 }",
    );
    let text = with_line(
        &text,
        Some("controller.trigger"),
        "sigma = 3\nN_min = 12\ndeviation = \"euclidean\"",
    );
    let text = with_line(
        &text,
        Some("controller.trigger.threshold"),
        "kind = \"lipschitz\"\nL_f = 1.1\nepsilon_bar = 3e-4",
    );
    let text = with_line(
        &text,
        Some("controller.compensation"),
        "mode = \"input_side\"\ndamping = 0.02",
    );
    let controller = Scenario::from_toml(&text).unwrap().controller;
    let mpc = &controller.mpc;
    assert_eq!(mpc.output_weight, Weight::Diagonal(vec![2.0, 2.0, 1.0]));
    assert_eq!(
        mpc.input_weight,
        Weight::Full(vec![vec![0.4, 0.1], vec![0.1, 0.4]])
    );
    assert_eq!(mpc.terminal_radius, Some(0.1));
    assert_eq!(mpc.max_horizon, 25);
    assert_eq!(mpc.bounds.dv_max, Some(0.4));
    // A bound left out keeps the crate's default.
    assert_eq!(
        mpc.bounds.ddelta_max,
        MpcConfig::default().bounds.ddelta_max
    );
    assert_eq!(
        (controller.trigger.min_gap, controller.trigger.floor),
        (3, 12)
    );
    assert_eq!(
        controller.trigger.threshold,
        ThresholdRule::Lipschitz(TriggerThreshold {
            lipschitz: 1.1,
            epsilon_bar: 3e-4
        })
    );
    assert_eq!(controller.trigger.deviation, DeviationMeasure::Euclidean);
    assert_eq!(
        controller.trigger.growth_step,
        ApetConfig::default().growth_step
    );
    assert_eq!(controller.compensation.mode, Compensation::InputSide);
    assert_eq!(controller.compensation.damping, 0.02);
    assert_eq!(
        controller.terminal_region().unwrap(),
        TerminalRegion {
            weight: [1.0; 3],
            radius: 0.1
        }
    );
}

#[test]
fn defaults_are_the_crates_defaults() {
    let controller = ControllerConfig::default();
    assert_eq!(controller.mpc, MpcConfig::default());
    assert_eq!(controller.trigger, ApetConfig::default());
    assert_eq!(controller.compensation, CompensationConfig::default());
    // A scenario without a [controller] table gets them.
    assert_eq!(
        Scenario::from_toml(&line_text()).unwrap().controller,
        controller
    );
}

#[test]
fn the_planner_bounds_are_the_tighter_of_plant_and_configuration() {
    let controller = ControllerConfig::default();
    let plant = tracking::vehicle_sim::Preset::Hunter.input_bounds();
    let nominal = tracking::tracking_core::Command::new(1.5, 0.0);
    let mpc = controller.mpc_config(plant, nominal);
    assert_eq!(
        mpc.bounds.v_max,
        plant.v_max.min(controller.mpc.bounds.v_max)
    );
    assert_eq!(mpc.bounds.delta_max, 0.461);
    assert_eq!(mpc.bounds.dv_max, controller.mpc.bounds.dv_max);
    assert_eq!(mpc.nominal_command, nominal);
}

#[test]
fn keys_of_the_flat_controller_table_name_their_new_place() {
    let text = line_text();
    for (old, value, new) in [
        (
            "epsilon_bar",
            "1e-3",
            "controller.trigger.threshold.epsilon_bar",
        ),
        ("q", "[1.0, 1.0, 0.5]", "controller.mpc.Q"),
        ("n0", "20", "controller.mpc.N0"),
        ("n_min", "15", "controller.trigger.N_min"),
        ("speed_rate", "0.5", "controller.mpc.bounds.dv_max"),
        (
            "compensation",
            "\"input_side\"",
            "controller.compensation.mode",
        ),
        (
            "compensation_damping",
            "0.01",
            "controller.compensation.damping",
        ),
    ] {
        let old_file = with_line(&text, Some("controller"), &format!("{old} = {value}"));
        let reason = scenario_reason(Scenario::from_toml(&old_file));
        assert!(
            reason.contains(&format!("controller.{old}")) && reason.contains(new),
            "{old}: {reason}"
        );
    }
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
    floor.controller.trigger.floor = 0;
    match floor.validate() {
        Err(TrackingError::Scenario { reason }) => {
            assert!(reason.contains("controller.trigger.N_min = 0"), "{reason}");
        }
        other => panic!("{other:?}"),
    }
    let mut floor_above_n0 = base.clone();
    floor_above_n0.controller.trigger.floor = 25;
    // Named in the file's keys, N_min and N0.
    match floor_above_n0.validate() {
        Err(TrackingError::Scenario { reason }) => {
            assert!(
                reason.contains("N_min = 25") && reason.contains("N0 = 20"),
                "{reason}"
            );
        }
        other => panic!("{other:?}"),
    }
    let mut terminal = base;
    terminal.controller.mpc.terminal_weight = Weight::Diagonal(vec![0.5, 0.5]);
    assert!(terminal.validate().is_err());
    match terminal.controller.terminal_region() {
        Err(TrackingError::Scenario { reason }) => {
            assert!(reason.contains("controller.mpc.P"), "{reason}")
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
    assert_eq!(
        names,
        [
            "mpc",
            "apet-mpc",
            "rbf-mpc",
            "rbf-apet-mpc",
            "kf-mpc",
            "kf-apet-mpc"
        ]
    );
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
    let config = ControllerConfig::default();
    let literal = config.paper_literal();
    assert_eq!(literal.trigger.min_gap, 4);
    assert_eq!(literal.trigger.floor, 5);
    assert_eq!(literal.trigger.deviation, DeviationMeasure::Euclidean);
    // Everything else is kept.
    assert_eq!(
        ControllerConfig {
            trigger: ApetConfig {
                min_gap: config.trigger.min_gap,
                floor: config.trigger.floor,
                deviation: config.trigger.deviation,
                threshold: config.trigger.threshold,
                ..literal.trigger
            },
            ..literal.clone()
        },
        config
    );
    literal.trigger.validate().unwrap();
}

#[test]
fn the_trigger_kinds_are_named_and_unknown_kinds_are_refused() {
    let text = with_line(
        &line_text(),
        Some("controller.trigger"),
        "measurement_noise = { fixed = { position = 0.01, heading = 0.002 } }",
    );
    let text = with_line(
        &text,
        Some("controller.trigger.threshold"),
        "kind = \"chi_square\"\nfalse_alarm = 0.05",
    );
    let trigger = Scenario::from_toml(&text).unwrap().controller.trigger;
    assert_eq!(
        trigger.threshold,
        ThresholdRule::ChiSquare { false_alarm: 0.05 }
    );
    assert_eq!(
        trigger.measurement_noise,
        MeasurementNoise::Fixed {
            position: 0.01,
            heading: 0.002
        }
    );
    assert_eq!(trigger.deviation, DeviationMeasure::Normalised);
    let unknown_kind = with_line(
        &line_text(),
        Some("controller.trigger.threshold"),
        "kind = \"bayes\"",
    );
    let reason = scenario_reason(Scenario::from_toml(&unknown_kind));
    assert!(reason.contains("bayes"), "{reason}");
    let mismatch = with_line(
        &line_text(),
        Some("controller.trigger"),
        "deviation = \"euclidean\"",
    );
    let reason = Scenario::from_toml(&mismatch).unwrap_err().to_string();
    assert!(
        reason.contains("metric") && reason.contains("chi_square"),
        "{reason}"
    );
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

/// `[observer] residual`: `"auto"` by default, its lift's observer with the crate's band and
/// update law and its filter's with the estimate's; the lift with the crate's; the estimate
/// with its own defaults, each key of `[observer.noise_band]` and `update` given overriding
/// only itself; the measured poses' spread refused for the estimate and for `"auto"`; an
/// unknown source and an unknown band key named.
#[test]
fn the_observers_residual_source_sets_its_own_defaults() {
    use tracking::estimated_residual::{ESTIMATE_NOISE_BAND, ESTIMATE_UPDATE};
    use tracking::rbf_observer::{NoiseBand, NoiseSource, UpdateLaw};
    use tracking::scenario::ResidualSource;
    let text = line_text();
    let auto = Scenario::from_toml(&text).unwrap();
    assert_eq!(auto.observer.residual, ResidualSource::Auto);
    for config in [
        auto.observer.observer_config(),
        auto.observer.observer_config_for(ResidualSource::Lift),
    ] {
        assert_eq!(config.noise_band, NoiseBand::default());
        assert_eq!(config.update, UpdateLaw::default());
    }
    let filtered = auto.observer.observer_config_for(ResidualSource::Estimate);
    assert_eq!(filtered.noise_band, ESTIMATE_NOISE_BAND);
    assert_eq!(filtered.update, ESTIMATE_UPDATE);
    let lift =
        Scenario::from_toml(&with_line(&text, Some("observer"), "residual = \"lift\"")).unwrap();
    assert_eq!(lift.observer.residual, ResidualSource::Lift);
    assert_eq!(
        lift.observer.observer_config().noise_band,
        NoiseBand::default()
    );
    assert_eq!(lift.observer.observer_config().update, UpdateLaw::default());
    // A key given with "auto" sets both observers' value, each keeping its other defaults.
    let auto_band = Scenario::from_toml(&with_line(
        &text,
        Some("observer.noise_band"),
        "significance = 3.5",
    ))
    .unwrap();
    assert_eq!(
        auto_band
            .observer
            .observer_config_for(ResidualSource::Estimate)
            .noise_band,
        NoiseBand {
            significance: 3.5,
            ..ESTIMATE_NOISE_BAND
        }
    );
    let estimate = Scenario::from_toml(&with_line(
        &text,
        Some("observer"),
        "residual = \"estimate\"",
    ))
    .unwrap();
    assert_eq!(estimate.observer.residual, ResidualSource::Estimate);
    let config = estimate.observer.observer_config();
    assert_eq!(config.noise_band, ESTIMATE_NOISE_BAND);
    assert_eq!(config.update, ESTIMATE_UPDATE);
    assert_eq!(config.noise_band.source, NoiseSource::Residual);
    // One key given: the rest stay the estimate's.
    let widened = with_line(
        &with_line(&text, Some("observer"), "residual = \"estimate\""),
        Some("observer.noise_band"),
        "significance = 3.5",
    );
    let band = Scenario::from_toml(&widened).unwrap().observer.noise_band();
    assert_eq!(
        band,
        NoiseBand {
            significance: 3.5,
            ..ESTIMATE_NOISE_BAND
        }
    );
    // The same key on the lift keeps the lift's other defaults.
    let lift_band = Scenario::from_toml(&with_line(
        &text,
        Some("observer.noise_band"),
        "significance = 3.5",
    ))
    .unwrap()
    .observer
    .noise_band();
    assert_eq!(
        lift_band,
        NoiseBand {
            significance: 3.5,
            ..NoiseBand::default()
        }
    );
    for residual in ["estimate", "auto"] {
        let measured = with_line(
            &with_line(
                &text,
                Some("observer"),
                &format!("residual = \"{residual}\""),
            ),
            Some("observer.noise_band"),
            "source = \"measurement\"",
        );
        let reason = scenario_reason(Scenario::from_toml(&measured));
        assert!(
            reason.contains("observer.residual")
                && reason.contains("measurement")
                && reason.contains(residual),
            "{reason}"
        );
    }
    // The lift's residual may take its band from the measured poses.
    let lift_measured = with_line(
        &with_line(&text, Some("observer"), "residual = \"lift\""),
        Some("observer.noise_band"),
        "source = \"measurement\"",
    );
    assert!(Scenario::from_toml(&lift_measured).is_ok());
    let unknown = with_line(&text, Some("observer"), "residual = \"filtered\"");
    let reason = scenario_reason(Scenario::from_toml(&unknown));
    assert!(reason.contains("filtered"), "{reason}");
    let typo = with_line(&text, Some("observer.noise_band"), "dead_zones = 1");
    let reason = scenario_reason(Scenario::from_toml(&typo));
    assert!(reason.contains("dead_zones"), "{reason}");
    // A round trip keeps what was given and nothing more.
    let round =
        Scenario::from_toml(&toml::to_string(&Scenario::from_toml(&widened).unwrap()).unwrap())
            .unwrap();
    assert_eq!(
        round.observer,
        Scenario::from_toml(&widened).unwrap().observer
    );
}

#[test]
fn a_value_another_crate_refuses_is_named_by_the_file() {
    // A negative reference speed is the vehicle crate's refusal, a NaN start the shared
    // crate's: both reach the user with the scenario file in front.
    let dir = std::env::temp_dir().join(format!("tracking-scenario-file-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (name, edited, mention) in [
        (
            "reverse.toml",
            line_text().replace("speed = 5.0", "speed = -5.0"),
            "speed = -5",
        ),
        (
            "nan_start.toml",
            line_text().replace("start = [0.0, 5.0]", "start = [nan, 5.0]"),
            "NaN",
        ),
    ] {
        let path = dir.join(name);
        std::fs::write(&path, &edited).unwrap();
        match Scenario::from_file(&path) {
            Err(TrackingError::InScenarioFile {
                path: named,
                source,
            }) => {
                assert_eq!(named, path);
                assert!(source.to_string().contains(mention), "{source}");
                let message = TrackingError::InScenarioFile {
                    path: named,
                    source,
                }
                .to_string();
                assert!(
                    message.starts_with(&path.display().to_string()),
                    "{message}"
                );
            }
            other => panic!("{name}: {other:?}"),
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}
