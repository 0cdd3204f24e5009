//! Settings out of range are refused before any work, each by a typed error that names the
//! option and its range: a reproduction's seed whose derived seeds would overflow, evaluation
//! counts that would exhaust the memory or the afternoon.

use experiments::ExperimentsError;
use experiments::evaluation::{ComparisonConfig, MAX_HORIZON, MAX_RESPONSE_CASES, evaluate_models};
use experiments::models::{load_model, parse_spec_toml};
use experiments::reproduce::{MAX_SEED, ReproduceConfig, check_seed, run_reporting};
use std::path::Path;
use tracking::tracking_core::{Dataset, Run};

fn repository_root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}

fn spec(name: &str) -> tracking::koopman_edmd::ModelSpec {
    let path = repository_root().join(format!("fixtures/liftings/{name}.toml"));
    parse_spec_toml(&std::fs::read_to_string(path).expect("a shipped lifting")).expect("parses")
}

#[test]
fn a_reproduction_refuses_a_seed_whose_derived_seeds_overflow_before_any_stage() {
    assert!(check_seed(MAX_SEED).is_ok());
    let config = ReproduceConfig {
        seed: u64::MAX,
        table1_lifting: spec("default"),
        table1_rate_candidates: vec![0.4],
        paper_lifting: spec("paper"),
        control_lifting: spec("control"),
        scenarios: Vec::new(),
        robustness_cases: Vec::new(),
    };
    let mut stages = Vec::new();
    let error = run_reporting(&config, &mut |stage| stages.push(stage.to_owned()))
        .err()
        .expect("seed + 1 overflows");
    assert!(
        matches!(
            error,
            ExperimentsError::OutOfRange {
                name: "--seed",
                value: u64::MAX,
                ..
            }
        ),
        "{error}"
    );
    assert_eq!(
        error.to_string(),
        "--seed must be in 0..=18446744073709551612 (the test, control and control test data \
         use seed + 1, + 2 and + 3), got 18446744073709551615"
    );
    // Refused before the first stage began (it panicked in the data stage).
    assert!(stages.is_empty(), "{stages:?}");
}

#[test]
fn evaluation_counts_beyond_their_bounds_are_refused_before_any_work() {
    let model = load_model(&repository_root().join("fixtures/models/control_car.bin"))
        .expect("the committed model");
    // No runs: any work would fail on the data, so the count's error shows it came first.
    let empty = Dataset {
        runs: Vec::<Run>::new(),
    };
    let refused = |config: ComparisonConfig| {
        config.validate().expect_err("out of range");
        evaluate_models(&model, None, &empty, &config)
            .expect_err("out of range")
            .to_string()
    };
    let too_many = refused(ComparisonConfig {
        response_cases: 1_000_000_000,
        ..ComparisonConfig::default()
    });
    assert_eq!(
        too_many,
        "--response-cases must be in 1..=10000, got 1000000000"
    );
    let none = refused(ComparisonConfig {
        response_cases: 0,
        ..ComparisonConfig::default()
    });
    assert!(
        none.starts_with("--response-cases must be in 1..="),
        "{none}"
    );
    // A horizon whose arithmetic overflowed (a panic in the scoring's error message).
    let long = refused(ComparisonConfig {
        horizons: vec![2, usize::MAX],
        ..ComparisonConfig::default()
    });
    assert_eq!(
        long,
        format!(
            "--horizons must be at most 10000 steps each, got {}",
            usize::MAX
        )
    );
    // The bounds themselves are taken.
    let at_bounds = ComparisonConfig {
        horizons: vec![1, MAX_HORIZON],
        response_cases: MAX_RESPONSE_CASES,
        ..ComparisonConfig::default()
    };
    assert!(at_bounds.validate().is_ok());
}
