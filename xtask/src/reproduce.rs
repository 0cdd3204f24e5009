//! `cargo xtask reproduce`: the paper's experiments end to end. Data, the Koopman models,
//! Table 1, every controller on both paths with and without disturbance, the trigger counts,
//! Tables 2 and 3, the observer's accuracy, Figures 4-16, `REPORT.md` and `summary.json`.

use crate::evaluate::{EvaluateConfig, Metrics, evaluate_models};
use crate::report;
use crate::train::{choose_rate_limit, describe, parse_spec_toml, train_model};
use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;
use tracking::control_model::{control_data_config, fit_control_model};
use tracking::koopman_edmd::{KoopmanModel, ModelSpec};
use tracking::metrics::RunMetrics;
use tracking::runner::RunLog;
use tracking::scenario::ControllerSpec;
use tracking::vehicle_sim::{DataConfig, Preset, Profile, generate};
use tracking::{ControllerKind, Scenario, figures, output, plot};
use tracking_core::{Dataset, LiftedModel};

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

/// The lifting of the model scored in Table 1 (fitted on the paper's wide data at 0.02 s).
pub const TABLE1_SPEC: &str = include_str!("../../fixtures/liftings/default.toml");

/// Steering-rate limits (rad/s) among which the Table 1 fit chooses on held-out training runs
/// (no limit is tried too).
pub const TABLE1_RATE_CANDIDATES: [f64; 7] = [0.2, 0.3, 0.35, 0.4, 0.45, 0.5, 0.8];

/// Where the committed copy of the report lives.
pub const DOCS_DIR: &str = "docs/reproduction";

/// Arguments of `cargo xtask reproduce`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output folder (default: `target/reproduce` in the workspace).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Seed of the training data (test data use seed + 1, control data seed + 2).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Also copy REPORT.md, summary.json and the figures to docs/reproduction/.
    #[arg(long)]
    update_docs: bool,
    /// Fail when the numbers differ from the committed docs/reproduction/summary.json.
    #[arg(long)]
    check: bool,
    /// Write into an output folder that holds files other than a previous reproduction.
    #[arg(long)]
    force: bool,
}

/// One closed-loop run in `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// `line` or `double_shift`.
    pub scenario: String,
    /// Whether the disturbance was applied.
    pub disturbed: bool,
    /// Controller name.
    pub controller: String,
    /// `default` (this project's trigger settings) or `paper_literal`.
    pub settings: String,
    /// IAE of the lateral error, m s.
    pub iae: f64,
    /// ITAE of the lateral error, m s^2.
    pub itae: f64,
    /// IAE of the position-error norm, m s.
    pub iae_position: f64,
    /// Number of solves.
    pub solves: usize,
    /// Number of control steps.
    pub steps: usize,
    /// Median solve time, us (machine dependent; not compared by `--check`).
    pub solve_us_median: f64,
    /// 99th percentile solve time, us (machine dependent; not compared by `--check`).
    pub solve_us_p99: f64,
    /// Observer accuracy after 2 s, when an observer ran against a disturbance.
    pub observer_accuracy: Option<f64>,
    /// Fraction of consecutive solves whose optimal cost fell (eq. 50).
    pub cost_decrease_fraction: Option<f64>,
    /// Solves that failed and fell back.
    pub failed_solves: usize,
}

impl RunSummary {
    /// Whether this is the run of `controller` with `settings` on `scenario`, disturbed or not.
    pub fn is(&self, scenario: &str, disturbed: bool, controller: &str, settings: &str) -> bool {
        self.scenario == scenario
            && self.disturbed == disturbed
            && self.controller == controller
            && self.settings == settings
    }
}

/// Table 1 in `summary.json`: yaw NRMSE in percent, paper normalisation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table1Summary {
    /// The Koopman model, by horizon in data steps.
    pub koopman: BTreeMap<String, f64>,
    /// Local linearization, by horizon.
    pub local_linearization: BTreeMap<String, f64>,
}

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Table 1.
    pub table1: Table1Summary,
    /// Every closed-loop run.
    pub runs: Vec<RunSummary>,
}

/// Everything the report is written from.
pub struct Reproduction {
    /// The model scored in Table 1.
    pub table1_model: KoopmanModel,
    /// The held-out test data of Table 1.
    pub test: Dataset,
    /// Table 1 metrics (wide data, 0.02 s).
    pub table1: Metrics,
    /// Metrics of the control model (operation data, 0.1 s).
    pub control: Metrics,
    /// Diagnostics printed by the fits.
    pub fit_notes: Vec<String>,
    /// The runs with their logs.
    pub runs: Vec<(RunSummary, RunLog)>,
    /// The figures written, `(file name, caption)`.
    pub figures: Vec<(String, String)>,
    /// Wall time of the whole reproduction, s.
    pub seconds: f64,
    /// Per stage wall times, s.
    pub stage_seconds: Vec<(String, f64)>,
}

fn progress(stages: u64) -> ProgressBar {
    if std::io::stderr().is_terminal() {
        let bar = ProgressBar::new(stages);
        if let Ok(style) = ProgressStyle::with_template("{bar:30} {pos}/{len} {msg}") {
            bar.set_style(style);
        }
        bar
    } else {
        ProgressBar::hidden()
    }
}

/// The data sets of the reproduction: the paper's protocol (40 x 10 s at 0.02 s from rest,
/// random commands), 10 fresh test runs, and 10 near-operation test runs at 0.1 s for the
/// controller's model (whose training data `fit_control_model` makes).
fn data_sets(seed: u64) -> Result<(Dataset, Dataset, Dataset)> {
    let wide = |runs, seed| DataConfig {
        preset: Preset::Car,
        runs,
        duration: 10.0,
        dt: 0.02,
        seed,
        profile: Profile::Wide,
        ..DataConfig::default()
    };
    let control_test = DataConfig {
        runs: 10,
        ..control_data_config(seed + 3)
    };
    Ok((
        generate(&wide(40, seed)).context("generating the training data")?,
        generate(&wide(10, seed + 1)).context("generating the test data")?,
        generate(&control_test).context("generating the control test data")?,
    ))
}

fn parse_spec(text: &str, name: &str) -> Result<ModelSpec> {
    parse_spec_toml(text).with_context(|| format!("built-in lifting spec {name}"))
}

fn cost_decrease_fraction(log: &RunLog) -> Option<f64> {
    let costs: Vec<f64> = log.records.iter().filter_map(|r| r.cost).collect();
    let pairs = costs.len().checked_sub(1)?;
    (pairs > 0).then(|| costs.windows(2).filter(|w| w[1] < w[0]).count() as f64 / pairs as f64)
}

fn summarise(scenario: &Scenario, disturbed: bool, settings: &str, log: &RunLog) -> RunSummary {
    let metrics = RunMetrics::from_log(log);
    let base = scenario.name.trim_end_matches("_disturbed").to_owned();
    RunSummary {
        scenario: base,
        disturbed,
        controller: log.controller.clone(),
        settings: settings.to_owned(),
        iae: metrics.iae,
        itae: metrics.itae,
        iae_position: metrics.iae_position,
        solves: metrics.solves,
        steps: metrics.steps,
        solve_us_median: metrics.solve_us_median,
        solve_us_p99: metrics.solve_us_p99,
        observer_accuracy: if disturbed {
            metrics.observer_accuracy
        } else {
            None
        },
        cost_decrease_fraction: cost_decrease_fraction(log),
        failed_solves: metrics.failed_solves,
    }
}

/// Runs every experiment and returns the results (no files written).
///
/// # Errors
/// When data generation, a fit, an evaluation or a scenario fails.
pub fn reproduce(seed: u64, bar: &ProgressBar) -> Result<Reproduction> {
    let start = Instant::now();
    let mut stage_seconds = Vec::new();
    let mut stage = |name: &str, since: &mut Instant| {
        stage_seconds.push((name.to_owned(), since.elapsed().as_secs_f64()));
        *since = Instant::now();
    };
    let mut since = Instant::now();

    bar.set_message("data");
    let (train, test, control_test) = data_sets(seed)?;
    stage("data generation", &mut since);
    bar.inc(1);

    bar.set_message("Table 1 model");
    // The steering-rate limit is chosen from the training data, not taken from the spec.
    let (table1_spec, selection_notes) = choose_rate_limit(
        &train,
        &parse_spec(TABLE1_SPEC, "default")?,
        1,
        TABLE1_RATE_CANDIDATES.to_vec(),
        None,
    )?;
    let (table1_model, fit_notes) = train_model(&train, &table1_spec)?;
    let table1_notes = format!("{selection_notes}{fit_notes}");
    let table1 = evaluate_models(
        &table1_model,
        &test,
        &EvaluateConfig {
            horizons: vec![2, 5, 10, 100],
            ..EvaluateConfig::default()
        },
    )?;
    stage("Table 1 fit and evaluation", &mut since);
    bar.inc(1);

    bar.set_message("control model");
    let control_model = fit_control_model(seed + 2).context("fitting the control model")?;
    let control_notes = describe(&control_model);
    let control = evaluate_models(
        &control_model,
        &control_test,
        &EvaluateConfig {
            horizons: vec![1, 5, 10, 20],
            ..EvaluateConfig::default()
        },
    )?;
    stage("control model fit and evaluation", &mut since);
    bar.inc(1);

    bar.set_message("closed loops");
    let model: Arc<dyn LiftedModel> = Arc::new(control_model);
    let mut runs = Vec::new();
    for (name, text) in SCENARIOS {
        let scenario = Scenario::from_toml(text).with_context(|| format!("scenario {name}"))?;
        let disturbed = !scenario.plant.disturbance.is_empty();
        let literal = scenario.controller.paper_literal();
        let mut plan: Vec<(ControllerKind, &ControllerSpec, &str)> = ControllerKind::all()
            .map(|kind| (kind, &scenario.controller, "default"))
            .collect();
        plan.extend(
            ControllerKind::all()
                .filter(|kind| kind.entry().paper_literal_run)
                .map(|kind| (kind, &literal, "paper_literal")),
        );
        for (kind, spec, settings) in plan {
            let log = tracking::run_scenario(&scenario, kind, spec, Arc::clone(&model))
                .with_context(|| format!("{} on {name}", kind.name()))?;
            runs.push((summarise(&scenario, disturbed, settings, &log), log));
        }
    }
    stage("closed-loop runs", &mut since);
    bar.inc(1);

    Ok(Reproduction {
        table1_model,
        test,
        table1,
        control,
        fit_notes: vec![table1_notes, control_notes],
        runs,
        figures: Vec::new(),
        seconds: start.elapsed().as_secs_f64(),
        stage_seconds,
    })
}

/// The summary of a reproduction.
pub fn summary(reproduction: &Reproduction) -> Summary {
    let yaw = |metrics: &crate::evaluate::ModelMetrics| {
        metrics
            .nrmse_range
            .get("yaw")
            .map(|by_h| {
                by_h.iter()
                    .filter(|(h, _)| ["2", "5", "10"].contains(&h.as_str()))
                    .map(|(h, v)| (h.clone(), *v))
                    .collect()
            })
            .unwrap_or_default()
    };
    Summary {
        table1: Table1Summary {
            koopman: yaw(&reproduction.table1.koopman),
            local_linearization: yaw(&reproduction.table1.local_linearization),
        },
        runs: reproduction.runs.iter().map(|(s, _)| s.clone()).collect(),
    }
}

fn find<'a>(
    reproduction: &'a Reproduction,
    scenario: &str,
    disturbed: bool,
    controller: &str,
    settings: &str,
) -> Option<&'a RunLog> {
    reproduction
        .runs
        .iter()
        .find(|(s, _)| s.is(scenario, disturbed, controller, settings))
        .map(|(_, log)| log)
}

/// Writes Figures 4-16 (and two more) into `dir`; returns `(file, caption)` pairs.
///
/// # Errors
/// When a figure cannot be drawn or written.
pub fn write_figures(
    dir: &Path,
    reproduction: &Reproduction,
    prediction_figures: Vec<(String, String, plot::Figure)>,
) -> Result<Vec<(String, String)>> {
    let mut written = Vec::new();
    let mut emit = |file: &str, caption: &str, figure: plot::Figure| -> Result<()> {
        plot::write_svg(&dir.join(file), &figure)?;
        written.push((file.to_owned(), caption.to_owned()));
        Ok(())
    };
    for (file, caption, figure) in prediction_figures {
        emit(&file, &caption, figure)?;
    }
    for (scenario, label, first) in [
        ("line", "straight line", 6),
        ("double_shift", "double shift", 12),
    ] {
        let pair: Vec<&RunLog> = ["mpc", "apet-mpc"]
            .iter()
            .filter_map(|c| find(reproduction, scenario, false, c, "default"))
            .collect();
        let triple: Vec<&RunLog> = ["mpc", "apet-mpc", "rbf-apet-mpc"]
            .iter()
            .filter_map(|c| find(reproduction, scenario, true, c, "default"))
            .collect();
        let fig = |n: usize| format!("fig{n:02}");
        emit(
            &format!("{}_{scenario}_path.svg", fig(first)),
            &format!("Figure {first}: tracking of the {label}, MPC and APET-MPC, no disturbance."),
            figures::path_figure(&format!("{label}: MPC and APET-MPC"), &pair),
        )?;
        if scenario == "line" {
            emit(
                "fig07_line_errors.svg",
                "Figure 7: lateral and heading errors on the straight line.",
                figures::errors_figure("straight line: errors", &pair),
            )?;
            emit(
                "fig08_09_line_triggers.svg",
                "Figures 8 and 9: triggering instants with the prediction horizon, and accumulated solves, on the straight line.",
                figures::triggers_figure("straight line: triggers", &pair),
            )?;
            emit(
                "fig10_line_disturbed_paths.svg",
                "Figure 10: tracking of the straight line under the disturbance, MPC, APET-MPC and RBF-APET-MPC.",
                figures::path_figure("straight line, disturbed", &triple),
            )?;
        } else {
            emit(
                "fig13_double_shift_inputs.svg",
                "Figure 13 (inputs): speed and steering commands on the double shift.",
                figures::inputs_figure("double shift: commands", &pair),
            )?;
            emit(
                "fig13_double_shift_errors.svg",
                "Figure 13 (states): lateral and heading errors on the double shift.",
                figures::errors_figure("double shift: errors", &pair),
            )?;
            emit(
                "fig14_double_shift_triggers.svg",
                "Figure 14: triggering instants with the prediction horizon, and accumulated solves, on the double shift.",
                figures::triggers_figure("double shift: triggers", &pair),
            )?;
            emit(
                "fig15_double_shift_disturbed_paths.svg",
                "Figure 15: tracking of the double shift under the disturbance, MPC, APET-MPC and RBF-APET-MPC.",
                figures::path_figure("double shift, disturbed", &triple),
            )?;
        }
        if let Some(log) = find(reproduction, scenario, true, "rbf-apet-mpc", "default") {
            let (n, file) = if scenario == "line" {
                (11, "fig11_line_disturbance.svg")
            } else {
                (16, "fig16_double_shift_disturbance.svg")
            };
            emit(
                file,
                &format!(
                    "Figure {n}: true disturbance effect per control step and the RBF observer's estimate ({label}, RBF-APET-MPC)."
                ),
                figures::disturbance_figure(&format!("{label}: disturbance and estimate"), log),
            )?;
        }
        let literal: Vec<RunLog> = [("apet-mpc", "default"), ("apet-mpc", "paper_literal")]
            .iter()
            .filter_map(|(c, settings)| {
                find(reproduction, scenario, false, c, settings).map(|log| RunLog {
                    controller: format!("{c} ({})", settings.replace('_', " ")),
                    ..log.clone()
                })
            })
            .collect();
        if literal.len() == 2 {
            emit(
                &format!("extra_{scenario}_literal_triggers.svg"),
                &format!(
                    "Extra: APET-MPC triggers and horizon on the {label}, this project's default settings against the paper's literal ones (sigma = 4, floor 5, Euclidean deviation)."
                ),
                figures::triggers_figure(
                    &format!("{label}: APET-MPC, default and paper-literal settings"),
                    &literal.iter().collect::<Vec<_>>(),
                ),
            )?;
        }
    }
    Ok(written)
}

/// Runs the command.
pub fn run(args: Args) -> Result<()> {
    let out = &args
        .out
        .clone()
        .unwrap_or_else(|| crate::workspace_root().join("target/reproduce"));
    if out.exists() && !args.force {
        let foreign = std::fs::read_dir(out)
            .with_context(|| format!("cannot read {}", out.display()))?
            .filter_map(Result::ok)
            .any(|entry| {
                let name = entry.file_name();
                let name = name.to_string_lossy();
                !(name.ends_with(".svg")
                    || name == "REPORT.md"
                    || name == "summary.json"
                    || name == "metrics.json")
            });
        if foreign {
            anyhow::bail!(
                "{} holds files that are not a previous reproduction; pass --force to write there",
                out.display()
            );
        }
    }
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let bar = progress(5);
    let mut reproduction = reproduce(args.seed, &bar)?;
    bar.set_message("figures and report");
    let prediction_figures = report::prediction_figures(&reproduction)?;
    reproduction.figures = write_figures(out, &reproduction, prediction_figures)?;
    let summary = summary(&reproduction);
    output::write_json(&out.join("summary.json"), &summary, true)?;
    output::write_json(&out.join("metrics.json"), &reproduction.table1, true)?;
    let text = report::markdown(&reproduction, &summary);
    output::write_bytes(&out.join("REPORT.md"), text.as_bytes(), true)?;
    bar.inc(1);
    bar.finish_and_clear();
    println!("{}", report::console_summary(&reproduction, &summary));
    println!(
        "wrote {} (REPORT.md, summary.json, {} figures) in {:.1} s",
        out.display(),
        reproduction.figures.len(),
        reproduction.seconds
    );

    let docs = &crate::workspace_root().join(DOCS_DIR);
    if args.update_docs {
        std::fs::create_dir_all(docs)?;
        for entry in std::fs::read_dir(out)? {
            let entry = entry?;
            std::fs::copy(entry.path(), docs.join(entry.file_name()))?;
        }
        println!("copied the report to {}", docs.display());
    }
    let committed = docs.join("summary.json");
    if committed.exists() {
        let text = std::fs::read_to_string(&committed)?;
        let previous: Summary = serde_json::from_str(&text)
            .with_context(|| format!("cannot parse {}", committed.display()))?;
        let differences = report::compare(&previous, &summary);
        if differences.is_empty() {
            println!("the numbers match {} (timings aside)", committed.display());
        } else {
            for difference in &differences {
                eprintln!("differs from {}: {difference}", committed.display());
            }
            if args.check {
                anyhow::bail!(
                    "{} numbers differ from {}",
                    differences.len(),
                    committed.display()
                );
            }
        }
    } else if args.check {
        anyhow::bail!(
            "{} does not exist; run with --update-docs first",
            committed.display()
        );
    }
    Ok(())
}
