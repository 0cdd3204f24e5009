//! The files experiments write: one closed-loop run's log, metrics and figures, and a whole
//! reproduction (figures, `summary.json`, `metrics.json`, `REPORT.md`).

use crate::ExperimentsError;
use crate::report;
use crate::reproduce::Reproduction;
use crate::reproduction_figures::render_figures;
use crate::robustness::{self, SuiteRuns};
use crate::summary::Summary;
use crate::sweep::Shard;
#[cfg(test)]
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use tracking::metrics::RunMetrics;
use tracking::runner::RunLog;
use tracking::{TrackingError, figures, output, plot};

/// The files [`write_run`] writes, in order; `disturbance.svg` only for a run with an
/// estimate.
pub const RUN_OUTPUTS: [&str; 7] = [
    "log.csv",
    "metrics.json",
    "path.svg",
    "errors.svg",
    "inputs.svg",
    "triggers.svg",
    "disturbance.svg",
];

/// Writes the log, metrics and figures of one run into `dir`. Every output is checked before
/// the first is written, so a refusal leaves the folder as it was; with `force`, an output of
/// an earlier run that this run does not write (its `disturbance.svg`) is removed, so the
/// folder holds one run.
///
/// # Errors
/// When a file exists and `force` is not set, or cannot be written.
pub fn write_run(
    dir: &Path,
    log: &RunLog,
    metrics: &RunMetrics,
    force: bool,
) -> Result<(), ExperimentsError> {
    let with_estimate = log.records.iter().any(|r| r.d_hat.is_some());
    let written = if with_estimate {
        &RUN_OUTPUTS[..]
    } else {
        &RUN_OUTPUTS[..RUN_OUTPUTS.len() - 1]
    };
    let paths: Vec<PathBuf> = written.iter().map(|name| dir.join(name)).collect();
    refuse_to_overwrite(paths.iter().map(PathBuf::as_path), force)?;
    std::fs::create_dir_all(dir).map_err(|source| ExperimentsError::Io {
        path: dir.to_owned(),
        source,
    })?;
    let stale = dir.join(RUN_OUTPUTS[RUN_OUTPUTS.len() - 1]);
    if force && !with_estimate && stale.is_file() {
        std::fs::remove_file(&stale).map_err(|source| ExperimentsError::Io {
            path: stale.clone(),
            source,
        })?;
    }
    // Everything is rendered first and written beside its place, then moved in: a failure
    // on the way (a full disk, a file that cannot be replaced) leaves the folder as it was,
    // not a new log beside the old metrics.
    let mut contents = vec![output::log_to_csv(log)?, pretty_json(metrics)?];
    let title = &log.controller;
    let mut figures_to_write = vec![
        figures::path_figure(title, &[log]),
        figures::errors_figure(title, &[log]),
        figures::inputs_figure(title, &[log]),
        figures::triggers_figure(title, &[log]),
    ];
    if with_estimate {
        figures_to_write.push(figures::disturbance_figure(title, log));
    }
    for figure in &figures_to_write {
        contents.push(plot::render_svg(figure)?.into_bytes());
    }
    write_all_or_none(&paths, &contents)
}

/// `value` as pretty JSON with a final newline, as [`output::write_json`] writes it.
fn pretty_json(value: &impl serde::Serialize) -> Result<Vec<u8>, ExperimentsError> {
    let mut text = serde_json::to_string_pretty(value).map_err(TrackingError::from)?;
    text.push('\n');
    Ok(text.into_bytes())
}

/// Writes `contents[i]` to `paths[i]` for every `i`, or none of them: each goes to a
/// temporary file beside its place first, and only when all are written are they renamed into
/// place (a rename within a folder does not fail for lack of space). On a failure the
/// temporary files are removed and the places keep what they held.
///
/// # Errors
/// [`ExperimentsError::Io`] naming the file that could not be written or moved.
pub fn write_all_or_none(paths: &[PathBuf], contents: &[Vec<u8>]) -> Result<(), ExperimentsError> {
    let temporary: Vec<PathBuf> = paths
        .iter()
        .map(|path| {
            let mut name = path.file_name().unwrap_or_default().to_owned();
            name.push(format!(".tmp-{}", std::process::id()));
            path.with_file_name(name)
        })
        .collect();
    let clean_up = |written: &[PathBuf]| {
        for path in written {
            let _ = std::fs::remove_file(path);
        }
    };
    for (index, (path, bytes)) in temporary.iter().zip(contents).enumerate() {
        if let Err(source) = std::fs::write(path, bytes) {
            clean_up(&temporary[..=index]);
            return Err(ExperimentsError::Io {
                path: paths[index].clone(),
                source,
            });
        }
    }
    for (index, (from, to)) in temporary.iter().zip(paths).enumerate() {
        if let Err(source) = std::fs::rename(from, to) {
            clean_up(&temporary[index..]);
            return Err(ExperimentsError::Io {
                path: to.clone(),
                source,
            });
        }
    }
    Ok(())
}

/// Whether `dir` holds only what a reproduction writes (or does not exist), so that writing
/// there overwrites nothing else.
///
/// # Errors
/// When the folder cannot be read.
pub fn holds_only_a_reproduction(dir: &Path) -> Result<bool, ExperimentsError> {
    if !dir.exists() {
        return Ok(true);
    }
    let entries = std::fs::read_dir(dir).map_err(|source| ExperimentsError::Io {
        path: dir.to_owned(),
        source,
    })?;
    Ok(!entries.filter_map(Result::ok).any(|entry| {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        !(name.ends_with(".svg")
            || name == "REPORT.md"
            || name == "summary.json"
            || name == "metrics.json")
    }))
}

/// Draws the figures into `dir` (recording them in `reproduction`), then writes
/// `summary.json`, `metrics.json` (Table 1's) and `REPORT.md`, overwriting earlier ones.
///
/// # Errors
/// When a figure cannot be drawn or a file cannot be written.
pub fn write_reproduction(
    dir: &Path,
    reproduction: &mut Reproduction,
) -> Result<Summary, ExperimentsError> {
    std::fs::create_dir_all(dir).map_err(|source| ExperimentsError::Io {
        path: dir.to_owned(),
        source,
    })?;
    // Everything rendered first, then written whole or not at all: a write that fails
    // leaves the previous reproduction as it was, not new figures beside an old report.
    let rendered = render_figures(reproduction)?;
    reproduction.figures = rendered
        .iter()
        .map(|(file, caption, _)| (file.clone(), caption.clone()))
        .collect();
    let summary = reproduction.summary();
    let mut paths: Vec<PathBuf> = Vec::new();
    let mut contents: Vec<Vec<u8>> = Vec::new();
    for (file, _, svg) in rendered {
        paths.push(dir.join(file));
        contents.push(svg.into_bytes());
    }
    paths.push(dir.join("summary.json"));
    contents.push(pretty_json(&summary)?);
    paths.push(dir.join("metrics.json"));
    contents.push(pretty_json(&reproduction.table1)?);
    paths.push(dir.join("REPORT.md"));
    contents.push(report::markdown(reproduction, &summary).into_bytes());
    write_all_or_none(&paths, &contents)?;
    Ok(summary)
}

/// Refuses to go on when one of `paths` exists and `force` is not set, before anything is
/// computed.
///
/// # Errors
/// [`TrackingError::OutputExists`] naming the first that exists.
pub fn refuse_to_overwrite<'a>(
    paths: impl IntoIterator<Item = &'a Path>,
    force: bool,
) -> Result<(), ExperimentsError> {
    match paths.into_iter().find(|path| path.exists() && !force) {
        Some(path) => Err(TrackingError::OutputExists {
            path: path.to_owned(),
        }
        .into()),
        None => Ok(()),
    }
}

/// Checks, before the work, that files can be written into the output folder `dir`: it is a
/// folder if it exists, and otherwise its nearest existing ancestor is one (the writers create
/// the folders in between), and a file can be made there (a probe, removed at once: only
/// trying tells a read-only or virtual file system, or missing permissions, apart). Each
/// writer checks this again, but only after the work.
///
/// # Errors
/// [`ExperimentsError::OutputLocation`] naming `dir` and what is wrong.
pub fn check_output_folder(dir: &Path) -> Result<(), ExperimentsError> {
    check_folder_of(dir, dir)
}

/// [`check_output_folder`] for the folder an output file goes into (the current folder for a
/// bare name), naming the file.
///
/// # Errors
/// [`ExperimentsError::OutputLocation`] naming `file` and what is wrong.
pub fn check_output_file_folder(file: &Path) -> Result<(), ExperimentsError> {
    let folder = file
        .parent()
        .filter(|folder| !folder.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    check_folder_of(file, folder)
}

/// [`check_output_folder`] of `dir`, the errors naming `output`.
fn check_folder_of(output: &Path, dir: &Path) -> Result<(), ExperimentsError> {
    let refuse = |reason: String| ExperimentsError::OutputLocation {
        path: output.to_owned(),
        reason,
    };
    let current = Path::new(".");
    let existing = dir
        .ancestors()
        .map(|path| {
            if path.as_os_str().is_empty() {
                current
            } else {
                path
            }
        })
        .find(|path| path.exists())
        .unwrap_or(current);
    let named = |path: &Path| {
        if path == output {
            "it".to_owned()
        } else {
            path.display().to_string()
        }
    };
    if !existing.is_dir() {
        return Err(refuse(format!(
            "{} is a file, not a folder",
            named(existing)
        )));
    }
    let probe = existing.join(format!(".write-probe-{}.tmp", std::process::id()));
    std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&probe)
        .map_err(|error| {
            refuse(format!(
                "cannot create files in {}: {error}",
                named(existing)
            ))
        })?;
    std::fs::remove_file(&probe).map_err(|error| {
        refuse(format!(
            "cannot remove the probe {}: {error}",
            probe.display()
        ))
    })
}

/// Writes `value` as `dir/name` (JSON, overwriting), creating `dir`; returns the path.
///
/// # Errors
/// When the folder cannot be created or the file written.
pub fn write_json_into<T: serde::Serialize>(
    dir: &Path,
    name: &str,
    value: &T,
) -> Result<PathBuf, ExperimentsError> {
    std::fs::create_dir_all(dir).map_err(|source| ExperimentsError::CannotAccess {
        action: "create",
        path: dir.to_owned(),
        source,
    })?;
    let path = dir.join(name);
    output::write_json(&path, value, true)?;
    Ok(path)
}

/// Copies every file of `from` into `to` (created if needed), overwriting: a reproduction
/// copied to the committed `docs/reproduction/`.
///
/// # Errors
/// When a folder cannot be read or created, or a file cannot be copied.
pub fn copy_folder(from: &Path, to: &Path) -> Result<(), ExperimentsError> {
    let io = |path: &Path| {
        let path = path.to_owned();
        move |source| ExperimentsError::Io { path, source }
    };
    std::fs::create_dir_all(to).map_err(io(to))?;
    for entry in std::fs::read_dir(from).map_err(io(from))? {
        let entry = entry.map_err(io(from))?;
        std::fs::copy(entry.path(), to.join(entry.file_name())).map_err(io(&entry.path()))?;
    }
    Ok(())
}

/// Reads JSON files of one kind (sweep shards, robustness runs), each with its path.
///
/// # Errors
/// [`ExperimentsError::CannotAccess`] or [`ExperimentsError::NotA`] (`what` it should be)
/// naming the file.
pub fn read_json_files<T: serde::de::DeserializeOwned>(
    paths: &[PathBuf],
    what: &'static str,
) -> Result<Vec<(PathBuf, T)>, ExperimentsError> {
    paths
        .iter()
        .map(|path| {
            let text =
                std::fs::read_to_string(path).map_err(|source| ExperimentsError::CannotAccess {
                    action: "read",
                    path: path.clone(),
                    source,
                })?;
            let value = serde_json::from_str(&text).map_err(|source| ExperimentsError::NotA {
                what,
                path: path.clone(),
                source,
            })?;
            Ok((path.clone(), value))
        })
        .collect()
}

/// The files of `cargo xtask robustness` in its output folder: the raw runs (one file per
/// shard), the summary, the tables and the IAE-ratio figure.
#[derive(Debug, Clone, PartialEq)]
pub struct RobustnessOutputs {
    /// `runs.json`, or `runs-I-of-N.json` for a shard.
    pub runs: PathBuf,
    /// `summary.json`.
    pub summary: PathBuf,
    /// `robustness.md`.
    pub markdown: PathBuf,
    /// `robustness.svg`.
    pub figure: PathBuf,
}

impl RobustnessOutputs {
    /// The files in `dir` for `shard`.
    pub fn new(dir: &Path, shard: Shard) -> Self {
        let runs = if shard == Shard::ALL {
            "runs.json".to_owned()
        } else {
            format!("runs-{}-of-{}.json", shard.index, shard.count)
        };
        Self {
            runs: dir.join(runs),
            summary: dir.join("summary.json"),
            markdown: dir.join("robustness.md"),
            figure: dir.join("robustness.svg"),
        }
    }

    /// The four paths, in the order written.
    pub fn paths(&self) -> [&Path; 4] {
        [&self.runs, &self.summary, &self.markdown, &self.figure]
    }

    /// Writes `runs`, their summary, tables and figure; returns the tables (Markdown).
    ///
    /// # Errors
    /// When a file exists and `force` is not set, or cannot be written.
    pub fn write(&self, runs: &SuiteRuns, force: bool) -> Result<String, ExperimentsError> {
        if let Some(dir) = self.runs.parent() {
            std::fs::create_dir_all(dir).map_err(|source| ExperimentsError::CannotAccess {
                action: "create",
                path: dir.to_owned(),
                source,
            })?;
        }
        output::write_json(&self.runs, runs, force)?;
        let summary = robustness::report(runs);
        output::write_json(&self.summary, &summary, force)?;
        let text = robustness::markdown(&summary);
        output::write_bytes(&self.markdown, text.as_bytes(), force)?;
        plot::write_svg(&self.figure, &robustness::figure(&summary))?;
        Ok(text)
    }
}

/// The one-line account of a closed-loop run `cargo xtask track` prints: the errors, the
/// solves (and the failed ones, each of which fell back), the timings, the active-set
/// iterations and interior-point solves behind them (and the observer's accuracy when there
/// is one).
pub fn metrics_line(controller: &str, scenario: &str, metrics: &RunMetrics) -> String {
    format!(
        "{} on {}: IAE {:.4} m s, ITAE {:.4} m s^2, {} solves in {} steps{}, solve median {:.0} us, p99 {:.0} us, max {:.0} us, total {:.2} ms; controller total {:.2} ms, worst step {:.0} us; active-set iterations median {}, most {}, {} interior-point solves{}",
        controller,
        scenario,
        metrics.iae,
        metrics.itae,
        metrics.solves,
        metrics.steps,
        match metrics.failed_solves {
            0 => String::new(),
            failed => format!(" ({failed} failed, each fell back)"),
        },
        metrics.solve_us_median,
        metrics.solve_us_p99,
        metrics.solve_us_max,
        metrics.solve_ms_total,
        metrics.controller_ms_total,
        metrics.step_us_max,
        metrics.active_set_iterations_median,
        metrics.active_set_iterations_max,
        metrics.interior_point_solves,
        metrics
            .observer_accuracy
            .map(|a| format!(", observer accuracy {:.2} %", 100.0 * a))
            .unwrap_or_default()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_existing_output_is_refused_without_force_and_json_files_are_named() {
        let dir = std::env::temp_dir().join(format!("experiments-outputs-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("scratch folder");
        let taken = dir.join("taken.json");
        std::fs::write(&taken, "{\"a\": 1}").expect("write");
        let free = dir.join("free.json");
        let refused = refuse_to_overwrite([free.as_path(), taken.as_path()], false)
            .expect_err("taken exists");
        assert!(
            matches!(&refused, ExperimentsError::Tracking(TrackingError::OutputExists { path }) if *path == taken),
            "{refused}"
        );
        assert!(refuse_to_overwrite([taken.as_path()], true).is_ok());
        assert!(refuse_to_overwrite([free.as_path()], false).is_ok());

        let read: Vec<(PathBuf, BTreeMap<String, u32>)> =
            read_json_files(std::slice::from_ref(&taken), "map").expect("a JSON map");
        assert_eq!(read[0].1["a"], 1);
        std::fs::write(&free, "not json").expect("write");
        let bad = read_json_files::<BTreeMap<String, u32>>(std::slice::from_ref(&free), "map")
            .expect_err("not JSON");
        assert_eq!(bad.to_string(), format!("{} is not a map", free.display()));
        let missing = read_json_files::<BTreeMap<String, u32>>(&[dir.join("none.json")], "map")
            .expect_err("missing");
        assert!(missing.to_string().starts_with("cannot read "), "{missing}");
        std::fs::remove_dir_all(&dir).expect("clean up");
    }

    #[test]
    fn a_set_of_files_is_written_whole_or_not_at_all() {
        let dir =
            std::env::temp_dir().join(format!("experiments-all-or-none-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("scratch folder");
        let (log, metrics) = (dir.join("log.csv"), dir.join("metrics.json"));
        std::fs::write(&log, "old log").expect("write");
        std::fs::write(&metrics, "old metrics").expect("write");
        // The third file cannot be written (its folder does not exist): the first two keep
        // what they held and no temporary file is left.
        let blocked = dir.join("missing/figure.svg");
        let paths = [log.clone(), metrics.clone(), blocked.clone()];
        let contents = [
            b"new log".to_vec(),
            b"new metrics".to_vec(),
            b"<svg/>".to_vec(),
        ];
        match write_all_or_none(&paths, &contents) {
            Err(ExperimentsError::Io { path, .. }) => assert_eq!(path, blocked),
            other => panic!("{other:?}"),
        }
        assert_eq!(std::fs::read_to_string(&log).expect("read"), "old log");
        assert_eq!(
            std::fs::read_to_string(&metrics).expect("read"),
            "old metrics"
        );
        let mut left: Vec<_> = std::fs::read_dir(&dir)
            .expect("list")
            .map(|entry| entry.expect("entry").file_name())
            .collect();
        left.sort();
        assert_eq!(left, ["log.csv", "metrics.json"]);
        // Writable, all are replaced.
        write_all_or_none(&paths[..2], &contents[..2]).expect("written");
        assert_eq!(std::fs::read_to_string(&log).expect("read"), "new log");
        assert_eq!(
            std::fs::read_to_string(&metrics).expect("read"),
            "new metrics"
        );
        std::fs::remove_dir_all(&dir).expect("clean up");
    }

    #[test]
    fn an_output_place_that_cannot_hold_files_is_named_and_nothing_is_left() {
        let dir = std::env::temp_dir().join(format!("experiments-places-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("scratch folder");
        let file = dir.join("a_file");
        std::fs::write(&file, "mine").expect("write");
        // A folder that does not exist yet is created by the writers from its nearest
        // existing ancestor.
        assert!(check_output_folder(&dir.join("new/deeper")).is_ok());
        assert!(check_output_file_folder(&dir.join("out.json")).is_ok());
        assert_eq!(
            check_output_folder(&file).unwrap_err().to_string(),
            format!("output {}: it is a file, not a folder", file.display())
        );
        let inside = file.join("x/y");
        assert_eq!(
            check_output_folder(&inside).unwrap_err().to_string(),
            format!(
                "output {}: {} is a file, not a folder",
                inside.display(),
                file.display()
            )
        );
        let below = file.join("out.json");
        assert!(check_output_file_folder(&below).is_err_and(|error| {
            error
                .to_string()
                .starts_with(&format!("output {}: ", below.display()))
        }));
        // The probe is gone: the folder holds what it held.
        let names: Vec<_> = std::fs::read_dir(&dir)
            .expect("list")
            .map(|entry| entry.expect("entry").file_name())
            .collect();
        assert_eq!(names, ["a_file"]);
        std::fs::remove_dir_all(&dir).expect("clean up");
    }

    #[test]
    fn a_shard_writes_its_own_runs_file() {
        let dir = Path::new("out");
        assert_eq!(
            RobustnessOutputs::new(dir, Shard::ALL).runs,
            dir.join("runs.json")
        );
        let shard = Shard { index: 1, count: 3 };
        let outputs = RobustnessOutputs::new(dir, shard);
        assert_eq!(outputs.runs, dir.join("runs-1-of-3.json"));
        assert_eq!(outputs.paths()[1], dir.join("summary.json"));
    }
}
