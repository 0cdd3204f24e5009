//! The committed files under `fixtures/` equal what the generators in `tracking::fixtures`
//! make (run `cargo xtask fixtures` after changing a generator).

use std::path::Path;
use tracking::dataset_csv::read_dataset;
use tracking::fixtures::{all_fixtures, data_set_configs, stale_fixtures};

fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}

#[test]
fn committed_fixtures_are_fresh() {
    let fixtures = all_fixtures().unwrap();
    assert!(!fixtures.is_empty());
    let stale: Vec<&str> = stale_fixtures(root(), &fixtures)
        .iter()
        .map(|f| f.path.as_str())
        .collect();
    assert!(
        stale.is_empty(),
        "stale fixtures (run `cargo xtask fixtures`): {stale:?}"
    );
}

#[test]
fn committed_data_sets_read_back_with_their_shape() {
    for (path, config) in data_set_configs() {
        let data = read_dataset(&root().join(&path)).unwrap();
        assert_eq!(data.runs.len(), config.runs, "{path}");
        for run in &data.runs {
            assert_eq!(run.transitions(), config.transitions_per_run());
            assert!((run.dt - config.dt).abs() < 1e-12);
        }
    }
}
