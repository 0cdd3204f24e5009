//! `cargo xtask fixtures [--check]`: regenerates every generated file under `fixtures/`, or
//! checks that the committed ones are fresh. The generators are pure (path and bytes, in
//! [`experiments::fixtures`]); only this command reads and writes the repository.

use crate::cli::{self, CONTROL_LIFTING};
use experiments::fixtures::{Fixture, all_fixtures};
use std::path::{Path, PathBuf};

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

/// Whether the committed copy under `root` is missing or differs from `fixture`.
fn is_stale(root: &Path, fixture: &Fixture) -> bool {
    let Ok(committed) = std::fs::read(root.join(&fixture.path)) else {
        return true;
    };
    !fixture.freshness.is_fresh(&committed, &fixture.bytes)
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let root = args.root.unwrap_or_else(cli::workspace_root);
    if !root.is_dir() {
        anyhow::bail!("--root {} is not a folder", root.display());
    }
    let lifting = cli::built_in_spec(CONTROL_LIFTING, "control")?;
    let scenarios = cli::built_in_scenarios(&["line_disturbed"])?;
    let scenario = scenarios
        .first()
        .ok_or_else(|| anyhow::anyhow!("no built-in scenario line_disturbed"))?;
    let (fixtures, note) = all_fixtures(&lifting, scenario)?;
    eprintln!("{note}");
    let stale: Vec<&Fixture> = fixtures.iter().filter(|f| is_stale(&root, f)).collect();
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
        cli::write_repository_file(&root, &fixture.path, &fixture.bytes)?;
        eprintln!("wrote {}", fixture.path);
    }
    eprintln!("{} fixtures, {} rewritten", fixtures.len(), stale.len());
    Ok(())
}
