//! `summary.json`: the numbers of a reproduction (Table 1's yaw errors and every closed-loop
//! run), and their comparison with a committed copy.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use tracking::Scenario;
use tracking::metrics::RunMetrics;
use tracking::runner::RunLog;

/// The timings of one closed-loop run, as `summary.json` and the sweep files hold them
/// (machine dependent: `--check` does not compare them).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct RunTimings {
    /// Median solve time, us.
    pub solve_us_median: f64,
    /// 99th percentile solve time, us.
    #[serde(default)]
    pub solve_us_p99: f64,
    /// Largest solve time, us.
    #[serde(default)]
    pub solve_us_max: f64,
    /// Sum of the solve times over the run, ms.
    #[serde(default)]
    pub solve_ms_total: f64,
    /// Sum of the control-step times (observer and `Controller::control`: trigger, lifting,
    /// QP, compensation), ms.
    #[serde(default)]
    pub controller_ms_total: f64,
    /// Largest control-step time, us.
    #[serde(default)]
    pub step_us_max: f64,
}

impl RunTimings {
    /// The timings of a run's metrics.
    pub fn of(metrics: &RunMetrics) -> Self {
        Self {
            solve_us_median: metrics.solve_us_median,
            solve_us_p99: metrics.solve_us_p99,
            solve_us_max: metrics.solve_us_max,
            solve_ms_total: metrics.solve_ms_total,
            controller_ms_total: metrics.controller_ms_total,
            step_us_max: metrics.step_us_max,
        }
    }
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
    /// The run's timings (machine dependent; not compared by `--check`), their fields at this
    /// level of the JSON.
    #[serde(flatten)]
    pub timings: RunTimings,
    /// Observer accuracy after 2 s, when an observer ran against a disturbance.
    pub observer_accuracy: Option<f64>,
    /// Fraction of consecutive solves whose optimal cost fell (eq. 50).
    pub cost_decrease_fraction: Option<f64>,
    /// Solves that failed and fell back.
    pub failed_solves: usize,
    /// Median active-set iterations of a solve, over the solves the active set finished
    /// (deterministic, unlike the times, so `--check` compares it).
    pub active_set_iterations_median: f64,
    /// Most active-set iterations of one solve.
    pub active_set_iterations_max: u32,
    /// Solves the interior-point fallback finished.
    pub interior_point_solves: usize,
    /// The horizon N of the solves (eqs. 35, 38, 39).
    pub horizon: HorizonDistribution,
}

/// The distribution of the horizon N over a run's solves.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HorizonDistribution {
    /// The run's floor N_min.
    pub floor: usize,
    /// Smallest N solved with.
    pub min: usize,
    /// Median N.
    pub median: usize,
    /// Largest N.
    pub max: usize,
    /// Fraction of control steps whose stored plan was made at the floor.
    pub at_floor_fraction: f64,
}

impl HorizonDistribution {
    /// The distribution of `log`'s solve horizons; each step counts the horizon of the plan it
    /// follows (the last solve's).
    pub fn of_log(log: &RunLog, floor: usize) -> Self {
        let mut solved: Vec<usize> = log
            .records
            .iter()
            .filter(|r| r.solved)
            .map(|r| r.horizon)
            .collect();
        solved.sort_unstable();
        let mut current = None;
        let mut at_floor = 0usize;
        for record in &log.records {
            if record.solved {
                current = Some(record.horizon);
            }
            if current.is_some_and(|n| n <= floor) {
                at_floor += 1;
            }
        }
        Self {
            floor,
            min: solved.first().copied().unwrap_or(0),
            median: solved.get(solved.len() / 2).copied().unwrap_or(0),
            max: solved.last().copied().unwrap_or(0),
            at_floor_fraction: at_floor as f64 / log.records.len().max(1) as f64,
        }
    }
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
    /// Local linearization at every prediction start, by horizon.
    pub local_linearization: BTreeMap<String, f64>,
    /// The paper's model class (`fixtures/liftings/paper.toml`), by horizon.
    pub paper_koopman: BTreeMap<String, f64>,
    /// Local linearization once at each run's x0 (the paper's), by horizon.
    pub local_linearization_at_x0: BTreeMap<String, f64>,
    /// Whether every start index from t = 0 was scored (history padded with the rest state).
    pub from_rest: bool,
}

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Table 1.
    pub table1: Table1Summary,
    /// Every closed-loop run.
    pub runs: Vec<RunSummary>,
    /// The Monte Carlo column of Tables 2 and 3 (absent from summaries written before it).
    #[serde(default)]
    pub monte_carlo: Vec<MonteCarloSummary>,
    /// End-of-run open-loop errors of each model on the test runs (Figures 4 and 5), by model.
    #[serde(default)]
    pub open_loop: BTreeMap<String, OpenLoopSummary>,
    /// The model's own one-step error in the nominal RBF-APET-MPC runs.
    #[serde(default)]
    pub nominal_residuals: Vec<NominalResidual>,
}

/// Mean, standard deviation and range of one metric over Monte Carlo seeds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation (`n - 1`; 0 for one value).
    pub std: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
}

impl Spread {
    /// The spread of `values`, summed in their order (NaN for none).
    pub fn of(values: &[f64]) -> Self {
        let n = values.len();
        if n == 0 {
            return Self {
                mean: f64::NAN,
                std: f64::NAN,
                min: f64::NAN,
                max: f64::NAN,
            };
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let variance = if n > 1 {
            values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64
        } else {
            0.0
        };
        Self {
            mean,
            std: variance.sqrt(),
            min: values.iter().copied().fold(f64::INFINITY, f64::min),
            max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }
    }
}

/// One row of Tables 2-3 over Monte Carlo disturbance seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MonteCarloSummary {
    /// `line` or `double_shift` (always disturbed).
    pub scenario: String,
    /// Controller name.
    pub controller: String,
    /// Settings label, as in [`RunSummary::settings`].
    pub settings: String,
    /// Number of seeds.
    pub seeds: usize,
    /// IAE of the lateral error over the seeds, m s.
    pub iae: Spread,
    /// ITAE of the lateral error over the seeds, m s^2.
    pub itae: Spread,
}

/// A model's end-of-run open-loop error over the test runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OpenLoopSummary {
    /// On the first test run (the one drawn), position error, m.
    pub first_position: f64,
    /// On the first test run, absolute yaw error, rad.
    pub first_yaw: f64,
    /// Median over the test runs, position error, m.
    pub median_position: f64,
    /// Median over the test runs, absolute yaw error, rad.
    pub median_yaw: f64,
    /// Number of test runs.
    pub runs: usize,
}

impl OpenLoopSummary {
    /// The summary of one model's end errors on the test runs, the first run first.
    pub fn of(errors: &[crate::open_loop::EndError]) -> Self {
        let median = |pick: fn(&crate::open_loop::EndError) -> f64| {
            let values: Vec<f64> = errors.iter().map(pick).collect();
            tracking::metrics::quantile(&values, 0.5)
        };
        Self {
            first_position: errors.first().map_or(f64::NAN, |e| e.position),
            first_yaw: errors.first().map_or(f64::NAN, |e| e.yaw),
            median_position: median(|e| e.position),
            median_yaw: median(|e| e.yaw),
            runs: errors.len(),
        }
    }
}

/// The control model's own one-step error along a nominal RBF-APET-MPC run, and how well the
/// observer's estimate predicted it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NominalResidual {
    /// `line` or `double_shift`.
    pub scenario: String,
    /// Steps scored.
    pub steps: usize,
    /// RMS over steps of the residual's norm (x, y in m, yaw in rad stacked).
    pub rms_residual: f64,
    /// RMS over steps of the estimate's norm.
    pub rms_estimate: f64,
    /// `1 - ||d - d_hat|| / ||d||` over the stacked sequence (1 perfect, 0 no better than
    /// estimating zero, below 0 worse).
    pub estimate_accuracy: f64,
    /// The same accuracy of the estimate at step `k` as a predictor of the error `lag` steps
    /// on, by lag.
    pub accuracy_by_lag: BTreeMap<String, f64>,
    /// The lateral error below which periodic MPC counts as having reached the path, m (the
    /// terminal radius lambda).
    pub settle_radius: f64,
    /// When periodic MPC's lateral error first fell within `settle_radius`, s.
    pub settle_t: Option<f64>,
    /// Share of periodic MPC's nominal IAE accrued before `settle_t`.
    pub iae_share_before_settle: f64,
    /// IAE after `settle_t`, by controller (`mpc`, `apet-mpc`, `rbf-apet-mpc`).
    pub iae_after_settle: BTreeMap<String, f64>,
}

impl RunSummary {
    /// The summary of the run `log` of `scenario` with the trigger `settings` label.
    pub fn of_run(
        scenario: &Scenario,
        disturbed: bool,
        settings: &str,
        floor: usize,
        log: &RunLog,
    ) -> Self {
        let metrics = RunMetrics::from_log(log);
        let base = scenario.name.trim_end_matches("_disturbed").to_owned();
        Self {
            scenario: base,
            disturbed,
            controller: log.controller.clone(),
            settings: settings.to_owned(),
            iae: metrics.iae,
            itae: metrics.itae,
            iae_position: metrics.iae_position,
            solves: metrics.solves,
            steps: metrics.steps,
            timings: RunTimings::of(&metrics),
            observer_accuracy: if disturbed {
                metrics.observer_accuracy
            } else {
                None
            },
            cost_decrease_fraction: cost_decrease_fraction(log),
            failed_solves: metrics.failed_solves,
            active_set_iterations_median: metrics.active_set_iterations_median,
            active_set_iterations_max: metrics.active_set_iterations_max,
            interior_point_solves: metrics.interior_point_solves,
            horizon: HorizonDistribution::of_log(log, floor),
        }
    }
}

/// Relative tolerance of [`compare`] on real numbers (`|a - b| <= 1e-9 max(|a|, |b|)`, with an
/// absolute floor of 1e-12); integers, strings, booleans and missing values must match exactly.
pub const COMPARE_RELATIVE_TOLERANCE: f64 = 1e-9;

/// Whether a field of `summary.json` is a machine-dependent timing, which [`compare`] skips: its
/// name has a `us`, `ms` or `seconds` word (`solve_us_median`, `solve_ms_total`, `step_us_max`).
pub fn is_timing_field(name: &str) -> bool {
    name.split('_')
        .any(|word| matches!(word, "us" | "ms" | "seconds"))
}

/// Differences between two summaries: every field of both, walked as JSON, timings aside
/// ([`is_timing_field`]), reals within [`COMPARE_RELATIVE_TOLERANCE`]. Each difference names
/// the field's path (`runs[3].iae: 1.0 -> 1.1`); a field present on one side only is one.
pub fn compare(previous: &Summary, current: &Summary) -> Vec<String> {
    let mut differences = Vec::new();
    match (
        serde_json::to_value(previous),
        serde_json::to_value(current),
    ) {
        (Ok(old), Ok(new)) => compare_values("", &old, &new, &mut differences),
        (Err(error), _) | (_, Err(error)) => {
            differences.push(format!("a summary cannot be serialised: {error}"));
        }
    }
    differences
}

fn compare_values(
    path: &str,
    old: &serde_json::Value,
    new: &serde_json::Value,
    out: &mut Vec<String>,
) {
    use serde_json::Value;
    let close = |a: f64, b: f64| {
        (a - b).abs() <= (COMPARE_RELATIVE_TOLERANCE * a.abs().max(b.abs())).max(1e-12)
    };
    match (old, new) {
        (Value::Object(a), Value::Object(b)) => {
            let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
            for key in keys {
                if is_timing_field(key) {
                    continue;
                }
                let field = if path.is_empty() {
                    key.clone()
                } else {
                    format!("{path}.{key}")
                };
                match (a.get(key), b.get(key)) {
                    (Some(x), Some(y)) => compare_values(&field, x, y, out),
                    (x, y) => out.push(format!(
                        "{field}: {} -> {}",
                        x.map_or_else(|| "absent".to_owned(), Value::to_string),
                        y.map_or_else(|| "absent".to_owned(), Value::to_string)
                    )),
                }
            }
        }
        (Value::Array(a), Value::Array(b)) => {
            if a.len() != b.len() {
                out.push(format!("{path}: {} entries -> {}", a.len(), b.len()));
            }
            for (index, (x, y)) in a.iter().zip(b).enumerate() {
                compare_values(&format!("{path}[{index}]"), x, y, out);
            }
        }
        (Value::Number(a), Value::Number(b)) if a.is_f64() || b.is_f64() => {
            match (a.as_f64(), b.as_f64()) {
                (Some(x), Some(y)) if close(x, y) => {}
                _ => out.push(format!("{path}: {a} -> {b}")),
            }
        }
        (a, b) if a == b => {}
        (a, b) => out.push(format!("{path}: {a} -> {b}")),
    }
}

/// The differences of `current` from the summary committed at `path` ([`compare`]).
///
/// # Errors
/// [`ExperimentsError::Io`](crate::ExperimentsError::Io) when the file cannot be read, [`ExperimentsError::Json`](crate::ExperimentsError::Json) when it
/// is not a summary.
pub fn differences_from_file(
    path: &std::path::Path,
    current: &Summary,
) -> Result<Vec<String>, crate::ExperimentsError> {
    let text = std::fs::read_to_string(path).map_err(|source| crate::ExperimentsError::Io {
        path: path.to_owned(),
        source,
    })?;
    let previous: Summary = serde_json::from_str(&text)?;
    Ok(compare(&previous, current))
}

/// The differences of `current` from the summary committed at `path`; `None` when there is
/// no committed summary. A committed file of another shape is, unless `strict`, one
/// difference that says so.
///
/// # Errors
/// Under `strict`, as [`differences_from_file`].
pub fn compare_with_committed(
    path: &std::path::Path,
    current: &Summary,
    strict: bool,
) -> Result<Option<Vec<String>>, crate::ExperimentsError> {
    if !path.exists() {
        return Ok(None);
    }
    match differences_from_file(path, current) {
        Ok(differences) => Ok(Some(differences)),
        Err(error) if !strict => Ok(Some(vec![format!("cannot be compared: {error}")])),
        Err(error) => Err(error),
    }
}

/// Fraction of consecutive solves whose optimal cost fell (eq. 50); `None` with fewer than
/// two solves.
pub fn cost_decrease_fraction(log: &RunLog) -> Option<f64> {
    let costs: Vec<f64> = log.records.iter().filter_map(|r| r.cost).collect();
    let pairs = costs.len().checked_sub(1)?;
    (pairs > 0).then(|| costs.windows(2).filter(|w| w[1] < w[0]).count() as f64 / pairs as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary() -> Summary {
        Summary {
            table1: Table1Summary {
                koopman: BTreeMap::from([("2".to_owned(), 3.0)]),
                paper_koopman: BTreeMap::from([("2".to_owned(), 4.0)]),
                local_linearization: BTreeMap::from([("2".to_owned(), 13.0)]),
                local_linearization_at_x0: BTreeMap::from([("2".to_owned(), 14.0)]),
                from_rest: true,
            },
            runs: vec![RunSummary {
                scenario: "line".to_owned(),
                disturbed: false,
                controller: "mpc".to_owned(),
                settings: "default".to_owned(),
                iae: 1.0,
                itae: 2.0,
                iae_position: 1.5,
                solves: 301,
                steps: 301,
                timings: RunTimings {
                    solve_us_median: 10.0,
                    solve_us_p99: 100.0,
                    solve_us_max: 200.0,
                    solve_ms_total: 5.0,
                    controller_ms_total: 7.0,
                    step_us_max: 250.0,
                },
                observer_accuracy: None,
                cost_decrease_fraction: Some(0.5),
                failed_solves: 0,
                active_set_iterations_median: 2.0,
                active_set_iterations_max: 9,
                interior_point_solves: 0,
                horizon: HorizonDistribution {
                    floor: 15,
                    min: 15,
                    median: 15,
                    max: 20,
                    at_floor_fraction: 0.9,
                },
            }],
            monte_carlo: vec![MonteCarloSummary {
                scenario: "line".to_owned(),
                controller: "mpc".to_owned(),
                settings: "default".to_owned(),
                seeds: 20,
                iae: Spread::of(&[1.0, 2.0, 3.0]),
                itae: Spread::of(&[2.0, 4.0]),
            }],
            open_loop: BTreeMap::new(),
            nominal_residuals: Vec::new(),
        }
    }

    #[test]
    fn spread_of_known_values() {
        let spread = Spread::of(&[1.0, 2.0, 3.0, 6.0]);
        // mean 3, squared deviations 4 + 1 + 0 + 9 = 14 over n - 1 = 3.
        assert_eq!((spread.mean, spread.min, spread.max), (3.0, 1.0, 6.0));
        assert!((spread.std - (14.0_f64 / 3.0).sqrt()).abs() < 1e-15);
        assert_eq!(Spread::of(&[2.0]).std, 0.0);
        assert!(Spread::of(&[]).mean.is_nan());
    }

    #[test]
    fn compare_ignores_timings_and_reports_every_other_changed_field() {
        let previous = summary();
        let mut timings = summary();
        timings.runs[0].timings.solve_us_median = 99.0;
        timings.runs[0].timings.solve_us_p99 = 999.0;
        timings.runs[0].timings.solve_us_max = 9999.0;
        timings.runs[0].timings.solve_ms_total = 50.0;
        timings.runs[0].timings.controller_ms_total = 70.0;
        timings.runs[0].timings.step_us_max = 2500.0;
        assert!(compare(&previous, &timings).is_empty());
        // Every compared field, changed alone, is one difference naming it.
        type Change = (&'static str, fn(&mut Summary));
        let changes: [Change; 13] = [
            ("monte_carlo[0].iae.std", |s| s.monte_carlo[0].iae.std = 0.5),
            ("runs[0].horizon.median", |s| s.runs[0].horizon.median = 16),
            ("table1.local_linearization_at_x0.2", |s| {
                s.table1
                    .local_linearization_at_x0
                    .insert("2".to_owned(), 1.0);
            }),
            ("runs[0].iae", |s| s.runs[0].iae = 1.0 + 1e-6),
            ("runs[0].itae", |s| s.runs[0].itae = 2.1),
            ("runs[0].iae_position", |s| s.runs[0].iae_position = 1.6),
            ("runs[0].solves", |s| s.runs[0].solves = 300),
            ("runs[0].steps", |s| s.runs[0].steps = 300),
            ("runs[0].failed_solves", |s| s.runs[0].failed_solves = 1),
            ("runs[0].cost_decrease_fraction", |s| {
                s.runs[0].cost_decrease_fraction = Some(0.6);
            }),
            ("runs[0].observer_accuracy", |s| {
                s.runs[0].observer_accuracy = Some(0.9);
            }),
            ("runs[0].settings", |s| s.runs[0].settings = "x".to_owned()),
            ("table1.koopman.2", |s| {
                s.table1.koopman.insert("2".to_owned(), 3.1);
            }),
        ];
        for (field, change) in changes {
            let mut changed = summary();
            change(&mut changed);
            let differences = compare(&previous, &changed);
            assert_eq!(differences.len(), 1, "{field}: {differences:?}");
            assert!(
                differences[0].starts_with(field),
                "{field}: {differences:?}"
            );
        }
        // Within the stated tolerance is no difference; a missing run is one.
        let mut close = summary();
        close.runs[0].iae = 1.0 + 1e-12;
        assert!(compare(&previous, &close).is_empty());
        let mut fewer = summary();
        fewer.runs.clear();
        assert_eq!(
            compare(&previous, &fewer),
            vec!["runs: 1 entries -> 0".to_owned()]
        );
    }

    #[test]
    fn timing_fields_are_named_by_their_unit() {
        for name in [
            "solve_us_median",
            "solve_ms_total",
            "step_us_max",
            "seconds",
        ] {
            assert!(is_timing_field(name), "{name}");
        }
        for name in ["iae", "solves", "horizon_min", "observer_accuracy"] {
            assert!(!is_timing_field(name), "{name}");
        }
    }

    #[test]
    fn a_doctored_committed_summary_fails_the_check() {
        let committed = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../docs/reproduction/summary.json");
        let text = std::fs::read_to_string(&committed).expect("the committed summary");
        let original: Summary = serde_json::from_str(&text).expect("a summary");
        assert!(
            differences_from_file(&committed, &original)
                .expect("readable")
                .is_empty()
        );
        // The same file with one IAE changed by 1 %, written elsewhere.
        let mut doctored = original.clone();
        doctored.runs[0].iae *= 1.01;
        let path = std::env::temp_dir().join(format!(
            "experiments-doctored-summary-{}.json",
            std::process::id()
        ));
        std::fs::write(&path, serde_json::to_string(&doctored).expect("json")).expect("write");
        let differences = differences_from_file(&path, &original).expect("readable");
        std::fs::remove_file(&path).expect("remove");
        assert_eq!(differences.len(), 1, "{differences:?}");
        assert!(
            differences[0].starts_with("runs[0].iae:"),
            "{differences:?}"
        );
        // A file that is not a summary is a typed error, not a pass.
        let garbage = std::env::temp_dir().join(format!(
            "experiments-garbage-summary-{}.json",
            std::process::id()
        ));
        std::fs::write(&garbage, "{\"runs\": 3}").expect("write");
        let result = differences_from_file(&garbage, &original);
        std::fs::remove_file(&garbage).expect("remove");
        assert!(matches!(result, Err(crate::ExperimentsError::Json(_))));
    }
}
