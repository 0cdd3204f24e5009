//! `summary.json`: the numbers of a reproduction (Table 1's yaw errors and every closed-loop
//! run), and their comparison with a committed copy.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use tracking::Scenario;
use tracking::metrics::RunMetrics;
use tracking::runner::RunLog;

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

impl RunSummary {
    /// The summary of the run `log` of `scenario` with the trigger `settings` label.
    pub fn of_run(scenario: &Scenario, disturbed: bool, settings: &str, log: &RunLog) -> Self {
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
}

/// Differences between two summaries, timings aside (relative tolerance 1e-9).
pub fn compare(previous: &Summary, current: &Summary) -> Vec<String> {
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1e-12);
    let mut differences = Vec::new();
    for (name, old, new) in [
        (
            "table1 koopman",
            &previous.table1.koopman,
            &current.table1.koopman,
        ),
        (
            "table1 local_linearization",
            &previous.table1.local_linearization,
            &current.table1.local_linearization,
        ),
    ] {
        if old.len() != new.len()
            || old
                .iter()
                .any(|(h, v)| new.get(h).is_none_or(|w| !close(*v, *w)))
        {
            differences.push(format!("{name}: {old:?} -> {new:?}"));
        }
    }
    if previous.runs.len() != current.runs.len() {
        differences.push(format!(
            "{} runs -> {} runs",
            previous.runs.len(),
            current.runs.len()
        ));
    }
    for (old, new) in previous.runs.iter().zip(&current.runs) {
        let same = old.scenario == new.scenario
            && old.disturbed == new.disturbed
            && old.controller == new.controller
            && old.settings == new.settings
            && close(old.iae, new.iae)
            && close(old.itae, new.itae)
            && close(old.iae_position, new.iae_position)
            && old.solves == new.solves
            && old.steps == new.steps
            && old.failed_solves == new.failed_solves
            && match (old.observer_accuracy, new.observer_accuracy) {
                (Some(a), Some(b)) => close(a, b),
                (None, None) => true,
                _ => false,
            };
        if !same {
            differences.push(format!(
                "{} {} disturbed={} {}: IAE {} -> {}, solves {} -> {}",
                old.scenario,
                old.settings,
                old.disturbed,
                old.controller,
                old.iae,
                new.iae,
                old.solves,
                new.solves
            ));
        }
    }
    differences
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
                local_linearization: BTreeMap::from([("2".to_owned(), 13.0)]),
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
                solve_us_median: 10.0,
                solve_us_p99: 100.0,
                observer_accuracy: None,
                cost_decrease_fraction: Some(0.5),
                failed_solves: 0,
            }],
        }
    }

    #[test]
    fn compare_ignores_timings_and_reports_a_changed_number() {
        let previous = summary();
        let mut timings = summary();
        timings.runs[0].solve_us_median = 99.0;
        assert!(compare(&previous, &timings).is_empty());
        let mut changed = summary();
        changed.runs[0].iae = 1.0 + 1e-6;
        assert_eq!(compare(&previous, &changed).len(), 1);
        let mut table1 = summary();
        table1.table1.koopman.insert("2".to_owned(), 3.1);
        assert_eq!(compare(&previous, &table1).len(), 1);
    }
}
