//! `cargo xtask fixtures [--check]`: regenerates every generated file under `fixtures/`, or
//! checks that the committed ones are fresh.

use std::path::PathBuf;
use tracking::dataset_csv::write_atomically;
use tracking::fixtures::{all_fixtures, stale_fixtures};

/// Arguments of the command.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Compare the generated files with the committed ones instead of writing them.
    #[arg(long)]
    check: bool,
    /// Repository root (default: the workspace this xtask was built from).
    #[arg(long)]
    root: Option<PathBuf>,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let root = args.root.unwrap_or_else(|| {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .parent()
            .map_or_else(|| PathBuf::from("."), PathBuf::from)
    });
    let fixtures = all_fixtures()?;
    let stale = stale_fixtures(&root, &fixtures);
    if args.check {
        if stale.is_empty() {
            eprintln!("{} fixtures are fresh", fixtures.len());
            return Ok(());
        }
        let names: Vec<&str> = stale.iter().map(|f| f.path.as_str()).collect();
        anyhow::bail!(
            "stale fixtures (run `cargo xtask fixtures`): {}",
            names.join(", ")
        );
    }
    for fixture in &stale {
        let path = root.join(&fixture.path);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent)
                .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", parent.display()))?;
        }
        write_atomically(&path, &fixture.bytes, true)?;
        eprintln!("wrote {}", fixture.path);
    }
    eprintln!("{} fixtures, {} rewritten", fixtures.len(), stale.len());
    Ok(())
}
