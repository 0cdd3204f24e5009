//! Two robustness-suite results compared case by case: the IAE of each controller on each case
//! with one setting (another model, say) over its IAE with a reference setting, summarised per
//! controller. This is how a model's closed-loop cost is measured against another's
//! (`cargo xtask robustness --compare REFERENCE OTHER`).

use crate::robustness::RobustnessReport;
use crate::{ExperimentsError, StepContext};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use tracking::metrics::quantile;

/// The tolerance of the closed-loop target the comparison counts against: IAE at most 5 %
/// above the reference's (issue 14's stability-cost target).
pub const WITHIN_TOLERANCE: f64 = 1.05;

/// One controller's IAE ratios over the cases both results have.
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerComparison {
    /// Controller name.
    pub controller: String,
    /// Cases compared.
    pub cases: usize,
    /// Median over the cases of `iae_median(other) / iae_median(reference)`.
    pub median: f64,
    /// Geometric mean of the same ratios.
    pub geometric_mean: f64,
    /// The largest ratio and its case.
    pub worst: (f64, String),
    /// The smallest ratio and its case.
    pub best: (f64, String),
    /// Cases whose ratio is at most [`WITHIN_TOLERANCE`].
    pub within: usize,
}

/// Compares `other` with `reference`, controller by controller, over the (case, controller)
/// pairs of `reference`; both must hold the same pairs.
///
/// # Errors
/// [`ExperimentsError::SuiteMismatch`] when a pair of one is missing from the other, and
/// [`ExperimentsError::InvalidParameter`] when an IAE is not positive and finite (no ratio;
/// NaN where no seed of the pair completed), after the pair and the result it is in.
pub fn compare(
    reference: &RobustnessReport,
    other: &RobustnessReport,
) -> Result<Vec<ControllerComparison>, ExperimentsError> {
    let key = |s: &crate::robustness::CaseSummary| (s.case.clone(), s.controller.clone());
    let others: BTreeMap<_, f64> = other
        .summaries
        .iter()
        .map(|s| (key(s), s.iae_median))
        .collect();
    if others.len() != reference.summaries.len() {
        return Err(ExperimentsError::SuiteMismatch {
            reason: format!(
                "the reference has {} case-controller pairs, the other {}",
                reference.summaries.len(),
                others.len()
            ),
        });
    }
    let mut ratios: BTreeMap<String, Vec<(f64, String)>> = BTreeMap::new();
    let mut order = Vec::new();
    for summary in &reference.summaries {
        let Some(&iae) = others.get(&key(summary)) else {
            return Err(ExperimentsError::SuiteMismatch {
                reason: format!(
                    "{} on {} is not in the other result",
                    summary.controller, summary.case
                ),
            });
        };
        for (value, which) in [(summary.iae_median, "reference"), (iae, "other")] {
            if !(value.is_finite() && value > 0.0) {
                return Err(ExperimentsError::InvalidParameter {
                    name: "its median IAE",
                    expected: "positive and finite (it is NaN when no seed of it completed)",
                    value,
                })
                .step(|| {
                    format!(
                        "{} on {} in the {which} result",
                        summary.controller, summary.case
                    )
                });
            }
        }
        if !ratios.contains_key(&summary.controller) {
            order.push(summary.controller.clone());
        }
        ratios
            .entry(summary.controller.clone())
            .or_default()
            .push((iae / summary.iae_median, summary.case.clone()));
    }
    Ok(order
        .into_iter()
        .map(|controller| {
            let mut values = ratios.remove(&controller).unwrap_or_default();
            values.sort_by(|a, b| a.0.total_cmp(&b.0));
            let n = values.len();
            let ratios_only: Vec<f64> = values.iter().map(|(r, _)| *r).collect();
            let median = quantile(&ratios_only, 0.5);
            let geometric_mean = (values.iter().map(|(r, _)| r.ln()).sum::<f64>() / n as f64).exp();
            ControllerComparison {
                controller,
                cases: n,
                median,
                geometric_mean,
                worst: values[n - 1].clone(),
                best: values[0].clone(),
                within: values
                    .iter()
                    .filter(|(r, _)| *r <= WITHIN_TOLERANCE)
                    .count(),
            }
        })
        .collect())
}

/// The comparison as a Markdown table, one row a controller.
pub fn markdown(rows: &[ControllerComparison]) -> String {
    let mut text = String::from(
        "| controller | cases | median IAE ratio | geometric mean | worst (case) | best (case) | within +5 % |\n|---|---:|---:|---:|---|---|---:|\n",
    );
    for row in rows {
        let _ = writeln!(
            text,
            "| {} | {} | {:.3} | {:.3} | {:.3} ({}) | {:.3} ({}) | {} of {} |",
            row.controller,
            row.cases,
            row.median,
            row.geometric_mean,
            row.worst.0,
            row.worst.1,
            row.best.0,
            row.best.1,
            row.within,
            row.cases
        );
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robustness::{CaseClass, CaseSummary, Failures};

    fn summary(case: &str, controller: &str, iae: f64) -> CaseSummary {
        CaseSummary {
            case: case.to_owned(),
            controller: controller.to_owned(),
            class: CaseClass::Nominal,
            tuning: false,
            seeds: 1,
            iae_median: iae,
            iae_worst: iae,
            iae_ratio_median: None,
            iae_ratio_worst: None,
            worst_seed_ratio: None,
            twin_iae_ratio_median: None,
            solve_ratio_median: None,
            solve_time_ratio_median: None,
            min_gap_share_median: None,
            accuracy_median: None,
            accuracy_worst: None,
            equivalent_accuracy_median: None,
            equivalent_accuracy_worst: None,
            failures: Failures::default(),
        }
    }

    fn report(summaries: Vec<CaseSummary>) -> RobustnessReport {
        RobustnessReport {
            seeds: 1,
            wall_seconds: 0.0,
            threads: 1,
            summaries,
            targets: Vec::new(),
            off_path_starts: None,
        }
    }

    #[test]
    fn ratios_median_geometric_mean_and_count_follow_their_definitions() {
        let reference = report(vec![
            summary("a", "mpc", 1.0),
            summary("b", "mpc", 2.0),
            summary("c", "mpc", 4.0),
            summary("a", "apet-mpc", 1.0),
        ]);
        let other = report(vec![
            summary("c", "mpc", 2.0),
            summary("a", "mpc", 1.02),
            summary("b", "mpc", 8.0),
            summary("a", "apet-mpc", 3.0),
        ]);
        let rows = compare(&reference, &other).expect("same pairs");
        assert_eq!(rows.len(), 2);
        let mpc = &rows[0];
        assert_eq!(mpc.controller, "mpc");
        // Ratios 1.02, 4, 0.5: median 1.02, geometric mean (1.02 * 4 * 0.5)^(1/3).
        assert!((mpc.median - 1.02).abs() < 1e-12);
        assert!((mpc.geometric_mean - 2.04_f64.cbrt()).abs() < 1e-12);
        assert_eq!(mpc.worst, (4.0, "b".to_owned()));
        assert_eq!(mpc.best, (0.5, "c".to_owned()));
        assert_eq!(mpc.within, 2);
        assert_eq!(rows[1].controller, "apet-mpc");
        assert!((rows[1].median - 3.0).abs() < 1e-12);
        assert_eq!(rows[1].within, 0);
        let table = markdown(&rows);
        assert!(table.contains("| mpc | 3 | 1.020 |"), "{table}");
    }

    #[test]
    fn a_written_summary_holding_a_nan_is_read_and_its_pair_named() {
        let dir = std::env::temp_dir().join(format!("experiments-compare-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // As the suite writes it when no seed of a pair completed: NaN, `null` in the file.
        let reference = report(vec![summary("a", "mpc", 1.0), summary("b", "mpc", 2.0)]);
        let mut failed = summary("b", "mpc", f64::NAN);
        failed.seeds = 0;
        let other = report(vec![summary("a", "mpc", 1.5), failed]);
        let paths = [dir.join("reference.json"), dir.join("other.json")];
        for (path, value) in paths.iter().zip([&reference, &other]) {
            tracking::output::write_json(path, value, true).unwrap();
        }
        let written = std::fs::read_to_string(&paths[1]).unwrap();
        assert!(written.contains("\"iae_median\": null"), "{written}");
        let read = crate::outputs::read_json_files::<RobustnessReport>(&paths, "summary")
            .expect("reads what the suite writes");
        assert!(read[1].1.summaries[1].iae_median.is_nan());
        let error = compare(&read[0].1, &read[1].1).expect_err("no ratio without an IAE");
        assert_eq!(
            error.to_string(),
            "mpc on b in the other result: its median IAE must be positive and finite (it is \
             NaN when no seed of it completed), got NaN"
        );
        // The same files the other way round name the reference's pair; without it they
        // compare.
        let error = compare(&read[1].1, &read[0].1).unwrap_err().to_string();
        assert!(
            error.starts_with("mpc on b in the reference result:"),
            "{error}"
        );
        let only_a = |r: &RobustnessReport| report(r.summaries[..1].to_vec());
        let rows = compare(&only_a(&read[0].1), &only_a(&read[1].1)).unwrap();
        assert!((rows[0].median - 1.5).abs() < 1e-12);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn results_of_different_suites_are_refused() {
        let reference = report(vec![summary("a", "mpc", 1.0), summary("b", "mpc", 1.0)]);
        let missing = report(vec![summary("a", "mpc", 1.0)]);
        let other_case = report(vec![summary("a", "mpc", 1.0), summary("z", "mpc", 1.0)]);
        for other in [missing, other_case] {
            let error = compare(&reference, &other).expect_err("different pairs");
            assert!(
                matches!(error, ExperimentsError::SuiteMismatch { .. }),
                "{error}"
            );
        }
        let zero = report(vec![summary("a", "mpc", 0.0), summary("b", "mpc", 1.0)]);
        let error = compare(&reference, &zero).expect_err("no ratio to 0");
        assert_eq!(
            error.to_string(),
            "mpc on a in the other result: its median IAE must be positive and finite (it is \
             NaN when no seed of it completed), got 0"
        );
    }
}
