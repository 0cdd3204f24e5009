//! What the commands share: the repository's paths and built-in inputs (lifting specs,
//! scenarios), and file reading with the file named in the error.

use anyhow::Context;
use experiments::fixtures::CONTROL_MODEL_PATH;
use experiments::models::parse_spec_toml;
use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use tracking::Scenario;
use tracking::koopman_edmd::{KoopmanModel, ModelSpec};
use tracking::tracking_core::Dataset;

/// The control lifting (`fixtures/liftings/control.toml`), built in.
pub const CONTROL_LIFTING: &str = include_str!("../../fixtures/liftings/control.toml");

/// The lifting of the model scored in Table 1 (fitted on the paper's wide data at 0.02 s).
pub const TABLE1_LIFTING: &str = include_str!("../../fixtures/liftings/default.toml");

/// The paper's model class (state, constant and thin-plate RBFs of the yaw, raw inputs),
/// fitted beside ours in `reproduce`.
pub const PAPER_LIFTING: &str = include_str!("../../fixtures/liftings/paper.toml");

/// The scenario files the reproduction runs, built in so that it needs nothing but the
/// binary (the same files are in `fixtures/scenarios/`).
pub const SCENARIOS: [(&str, &str); 4] = [
    ("line", include_str!("../../fixtures/scenarios/line.toml")),
    (
        "line_disturbed",
        include_str!("../../fixtures/scenarios/line_disturbed.toml"),
    ),
    (
        "double_shift",
        include_str!("../../fixtures/scenarios/double_shift.toml"),
    ),
    (
        "double_shift_disturbed",
        include_str!("../../fixtures/scenarios/double_shift_disturbed.toml"),
    ),
];

/// Writes one line to stdout (the `say!` macro). A reader that went away (`| head`) is not
/// the command's failure: the line is dropped and the command goes on to write its files,
/// where `println!` would panic with exit status 101 and leave them unwritten. Another
/// error of stdout is said once on stderr per line.
pub fn say(line: std::fmt::Arguments<'_>) {
    use std::io::Write as _;
    let mut stdout = std::io::stdout().lock();
    match writeln!(stdout, "{line}").and_then(|()| stdout.flush()) {
        Err(error) if error.kind() != std::io::ErrorKind::BrokenPipe => {
            let _ = writeln!(std::io::stderr(), "warning: stdout: {error}");
        }
        _ => {}
    }
}

/// The workspace root (the parent of this crate's folder), so that default paths do not
/// depend on the folder the command is run from.
pub fn workspace_root() -> PathBuf {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    manifest.parent().unwrap_or(manifest).to_path_buf()
}

/// A built-in lifting spec, parsed.
///
/// # Errors
/// When the built-in text does not parse (a build defect).
pub fn built_in_spec(text: &str, name: &str) -> anyhow::Result<ModelSpec> {
    parse_spec_toml(text).with_context(|| format!("built-in lifting spec {name}"))
}

/// The built-in scenarios named in `names` (all of them when empty), parsed, in
/// [`SCENARIOS`]' order.
///
/// # Errors
/// When a built-in text does not parse (a build defect).
pub fn built_in_scenarios(names: &[&str]) -> anyhow::Result<Vec<Scenario>> {
    SCENARIOS
        .iter()
        .filter(|(name, _)| names.is_empty() || names.contains(name))
        .map(|(name, text)| {
            Scenario::from_toml(text).with_context(|| format!("built-in scenario {name}"))
        })
        .collect()
}

/// The fingerprint a shard's file records of `model`: of its whole encoded file, the residual
/// covariance included (the `kf-*` filters' process noise), so that models differing only in it
/// are told apart.
pub fn model_fingerprint(model: &KoopmanModel) -> anyhow::Result<String> {
    let residual = model
        .residual_covariance()
        .map(|covariance| covariance.as_ref());
    Ok(experiments::sweep::model_fingerprint(
        &model.to_bytes_with_residual_covariance(residual)?,
    ))
}

/// Checks an output file before the work that makes it: it does not exist (unless `force`),
/// is not a folder, and the folder it goes into exists, so that a refused output costs nothing.
pub fn check_output_file(path: &Path, force: bool) -> anyhow::Result<()> {
    if path.is_dir() {
        anyhow::bail!("output {} is a folder, not a file", path.display());
    }
    experiments::outputs::refuse_to_overwrite([path], force)?;
    if let Some(folder) = path
        .parent()
        .filter(|folder| !folder.as_os_str().is_empty())
        && !folder.is_dir()
    {
        anyhow::bail!(
            "output {}: the folder {} does not exist",
            path.display(),
            folder.display()
        );
    }
    Ok(())
}

/// Whether `a` and `b` name the same existing file (through links and relative paths).
pub fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
}

/// Refuses an output that names one of the command's inputs: `--force` overwrites an earlier
/// output, never what the command reads.
pub fn refuse_input_as_output(output: &Path, inputs: &[&Path]) -> anyhow::Result<()> {
    if let Some(input) = inputs.iter().find(|input| same_file(input, output)) {
        anyhow::bail!(
            "the output {} would overwrite the input {}: name another output",
            output.display(),
            input.display()
        );
    }
    Ok(())
}

/// Reads a data set file.
///
/// # Errors
/// Naming the file and the problem.
pub fn read_data(path: &Path) -> anyhow::Result<Dataset> {
    tracking::dataset_csv::read_dataset(path)
        .with_context(|| format!("cannot read data set {}", path.display()))
}

/// Reads a model file, the committed control model when `path` is `None`.
///
/// # Errors
/// Naming the file and the problem.
pub fn load_model(path: Option<&Path>) -> anyhow::Result<KoopmanModel> {
    let path = path.map_or_else(|| workspace_root().join(CONTROL_MODEL_PATH), Path::to_owned);
    Ok(experiments::models::load_model(&path)?)
}

/// Writes a generated repository file at `relative` under `root`, creating its folder.
///
/// # Errors
/// When the folder cannot be created or the file written.
pub fn write_repository_file(root: &Path, relative: &str, bytes: &[u8]) -> anyhow::Result<()> {
    let path = root.join(relative);
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    Ok(tracking::dataset_csv::write_atomically(&path, bytes, true)?)
}

/// A progress bar of `length` steps drawn with `template` on a terminal, hidden otherwise.
pub fn progress_bar(length: u64, template: &str) -> ProgressBar {
    if !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(length);
    if let Ok(style) = ProgressStyle::with_template(template) {
        bar.set_style(style);
    }
    bar
}
