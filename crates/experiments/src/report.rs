//! `REPORT.md`, built from a [`Reproduction`] and its [`Summary`] section by section: every
//! paper table beside ours, and the console summary. A sentence that states a measured fact is
//! computed from the results; the few that are not yet are marked `Not computed` in the code.

use crate::evaluation::{ModelComparison, ModelScores};
use crate::reproduce::Reproduction;
use crate::summary::{RunSummary, Summary};
use std::fmt::Write as _;
use tracking::event_trigger::ThresholdRule;
use tracking::tracking_core::Model;

/// The paper's Table 1 (yaw NRMSE, %), by horizon: Koopman, local linearization.
const PAPER_TABLE1: [(&str, f64, f64); 3] = [
    ("2", 3.15, 13.62),
    ("5", 13.47, 85.47),
    ("10", 27.52, 106.39),
];
/// The paper's Tables 2 and 3 (IAE, ITAE) by scenario and controller.
const PAPER_TRACKING: [(&str, &str, f64, f64); 6] = [
    ("line", "mpc", 20.9313, 48.1824),
    ("line", "apet-mpc", 21.2709, 54.4401),
    ("line", "rbf-apet-mpc", 15.0126, 8.3118),
    ("double_shift", "mpc", 29.1750, 47.5305),
    ("double_shift", "apet-mpc", 32.1276, 67.2070),
    ("double_shift", "rbf-apet-mpc", 13.1459, 7.0501),
];
/// The paper's solve counts (periodic MPC, APET-MPC) and observer accuracy (%).
const PAPER_TRIGGERS: [(&str, usize, usize, f64); 2] =
    [("line", 301, 130, 94.73), ("double_shift", 301, 138, 92.78)];

/// The differences between this reproduction and the paper, one Markdown item each.
const DIFFERENCES: [&str; 7] = [
    "- The plant is not CarSim: a CommonRoad single-track car behind a steering-rate limit of 0.4 rad/s and a speed loop. Its commands are not its states, which is what any data-driven model of it has to learn.",
    "- Table 1: the paper does not say which observables it used; ours (pose-frame, delayed and filtered commands, speed x cos/sin yaw products, a bilinear term) were chosen by the skill score and the input response, not by the range NRMSE, which rewards holding still. The steering command passes through a rate limit before the model sees it, the rate chosen by the fit on held-out training runs (the table in the fit diagnostics).",
    "- IAE and ITAE: the paper does not define e_x; we integrate the lateral (cross-track) error by the trapezoid rule at 0.1 s. Our plant starts at 5 m/s; the paper's initial speed is not given.",
    "- The disturbance: the paper's \"random external disturbance\" is not specified; ours is a lateral drift velocity (bias, slow oscillation, band-limited noise) and an oscillating yaw rate, in the scenario files.",
    "- The trigger: the paper gives neither L_f nor epsilon_bar of eq. (37), and a fixed metric threshold either fires on sensor noise alone or misses what matters; our default normalises the lateral and heading deviation by the covariance measurement noise alone would give it (the noise estimated online) and compares it with a chi-square quantile, one setting for every scenario (see the event-trigger crate's README). The `paper_literal` runs take the paper's settings as far as this plant allows; \"The paper's literal settings\" above lists each one as configured and marks the differences that remain.",
    "- The observer: the paper does not give its network input or weight update; ours (tracking errors as input, a bias neuron, normalised gradient with projection) are in the rbf-observer crate's README. By default its estimate is carried in the prediction rather than subtracted from the input through (C B)^+ (eq. 41), and applied only where it stands out of the model's own held-out one-step error; its residual is the lift's of eq. (23) while the measured poses' noise is below the model's own one-step error and a Kalman filter's where the noise is above it (`residual = \"auto\"`, for noisy sensors). The paper's eq. (41) is run as `paper_eq41` (the lift's residual, every estimate applied), with the singular values of C B it inverts, in its own section above.",
    "- Stability (eq. 50): the cost fell between consecutive solves only in the fraction of cases shown above; the linear model is not the plant, so the paper's monotonic-decrease argument does not carry over, and the terminal set guarantees nothing on the real plant.",
];

/// `REPORT.md`: the sections in order.
pub fn markdown(reproduction: &Reproduction, summary: &Summary) -> String {
    let mut out = header_section(reproduction);
    out.push_str(&table1_section(reproduction, summary));
    out.push_str(&open_loop_section(
        summary,
        reproduction.data_sets.test.duration,
    ));
    out.push_str(&control_model_section(reproduction));
    out.push_str(&trigger_counts_section(summary));
    out.push_str(&literal_settings_section(
        reproduction.literal_settings.as_ref(),
        summary,
    ));
    for (number, scenario, label) in [
        (2, "line", "straight line"),
        (3, "double_shift", "double shift"),
    ] {
        out.push_str(&tracking_section(summary, number, scenario, label));
        out.push_str(&monte_carlo_section(summary, number, scenario));
    }
    out.push_str(&observer_section(summary));
    out.push_str(&compensation_section(reproduction, summary));
    out.push_str(&horizon_section(summary));
    out.push_str(&nominal_observer_section(summary));
    out.push_str(&observer_experiments_section(summary));
    if let Some(robustness) = &reproduction.robustness {
        out.push('\n');
        out.push_str(&crate::robustness::report_section(robustness));
    }
    out.push_str(&figures_section(reproduction));
    out.push_str(&differences_section());
    out.push_str(&inconsistencies_section());
    out
}

/// The title, how the report was made, and the stage timings.
pub fn header_section(reproduction: &Reproduction) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "# Reproduction of the paper's experiments\n");
    // Not computed (issue 13): the plant's description restates the `car` preset.
    let _ = writeln!(
        out,
        "Made by `cargo xtask reproduce` in {:.1} s on this machine ({} cores). Every number below \
         that is not the paper's was computed by that run; `summary.json` holds Table 1's yaw \
         rows, every closed-loop run, the Monte Carlo, the open-loop end errors and the nominal \
         model errors (what `--check` compares, timings aside). The plant is this \
         project's `car` preset (CommonRoad single-track model of a BMW 320i behind rate-limited \
         steering and a speed loop), not CarSim, so the paper's numbers are shown beside ours, not \
         expected to equal them.\n",
        reproduction.seconds, reproduction.cores
    );
    let _ = writeln!(out, "| stage | seconds |\n|---|---:|");
    for (stage, seconds) in &reproduction.stage_seconds {
        let _ = writeln!(out, "| {stage} | {seconds:.2} |");
    }
    out
}

/// Table 1 beside the paper's, the protocol it was measured on, and the full tables.
pub fn table1_section(reproduction: &Reproduction, summary: &Summary) -> String {
    let mut out = String::new();
    let data = &reproduction.data_sets;
    let _ = writeln!(out, "\n## Table 1: prediction error of the yaw angle\n");
    let starts = if summary.table1.from_rest {
        format!(
            "from every start index from t = 0 (the runs start from rest, so the model's {}-step \
             history before t = 0 is the rest state: the window is padded with the first pose \
             and zero commands)",
            reproduction.table1_model.history()
        )
    } else {
        format!(
            "from every start index from step {} on (the model's history)",
            reproduction.table1.first_start
        )
    };
    let _ = writeln!(
        out,
        "Models fitted on {} runs x {} s at {} s {}, scored on {} fresh runs {starts}. Horizons in data steps. \"ours\" is this \
         project's lifting; \"paper class\" is the paper's (`fixtures/liftings/paper.toml`: \
         state, constant, thin-plate RBFs of the yaw, raw inputs) fitted on the same data; local \
         linearization \"at x0\" is linearised once at each run's initial state and first \
         command, as the paper does, and \"per start\" at every prediction start.\n",
        data.train.runs,
        data.train.duration,
        data.train.dt,
        match data.train.profile {
            tracking::vehicle_sim::Profile::Wide => {
                "from rest with random commands (the paper's protocol)"
            }
            tracking::vehicle_sim::Profile::Operation => {
                "near the operating point (the `operation` profile, not the paper's protocol)"
            }
        },
        reproduction.test.runs.len(),
    );
    let _ = writeln!(
        out,
        "| horizon | paper Koopman | ours Koopman | paper class Koopman | paper local lin. | ours local lin. at x0 | ours local lin. per start |\n|---:|---:|---:|---:|---:|---:|---:|"
    );
    let t1 = &summary.table1;
    let value = |map: &std::collections::BTreeMap<String, f64>, h: &str| {
        map.get(h)
            .map_or_else(|| "-".to_owned(), |v| format!("{v:.3} %"))
    };
    for (h, paper_k, paper_l) in PAPER_TABLE1 {
        let _ = writeln!(
            out,
            "| {h} | {paper_k:.2} % | {} | {} | {paper_l:.2} % | {} | {} |",
            value(&t1.koopman, h),
            value(&t1.paper_koopman, h),
            value(&t1.local_linearization_at_x0, h),
            value(&t1.local_linearization, h),
        );
    }
    let _ = writeln!(out, "\n{}\n", persistence_sentence(&reproduction.table1));
    out.push_str(&model_comparison_tables(
        &reproduction.table1,
        &["2", "5", "10", "100"],
    ));
    out
}

/// Whether persistence's yaw error (range normalisation) is below the paper's Koopman figure
/// at every horizon of the paper's Table 1, said as a sentence.
fn persistence_sentence(table1: &ModelComparison) -> String {
    let persistence: Vec<Option<f64>> = PAPER_TABLE1
        .iter()
        .map(|(h, _, _)| {
            table1
                .persistence
                .nrmse_range
                .get("yaw")
                .and_then(|by_h| by_h.get(*h))
                .copied()
        })
        .collect();
    let below = PAPER_TABLE1
        .iter()
        .zip(&persistence)
        .all(|((_, paper_k, _), ours)| ours.is_some_and(|p| p < *paper_k));
    if below {
        "The range normalisation flatters: on this plant predicting no change at all \
         (persistence) already scores below the paper's Koopman figures. The skill score and the \
         input response below say more."
            .to_owned()
    } else {
        let values: Vec<String> = persistence
            .iter()
            .map(|p| p.map_or_else(|| "-".to_owned(), |p| format!("{p:.2} %")))
            .collect();
        format!(
            "Predicting no change at all (persistence) scores {} at horizons 2, 5 and 10 on the \
             yaw angle: not below the paper's Koopman figures at every horizon. The skill score \
             and the input response below say more.",
            values.join(", ")
        )
    }
}

/// The controllers' model: its data, its scores and the fits' diagnostics.
pub fn control_model_section(reproduction: &Reproduction) -> String {
    let mut out = String::new();
    let data = &reproduction.data_sets;
    let _ = writeln!(out, "\n## The controller's model\n");
    // Not computed (issue 13): that horizon 20 is the MPC's 2 s (the scenarios' N0 and dt).
    let _ = writeln!(
        out,
        "The controllers use a second model, fitted on near-operation data at the control rate \
         ({} runs x {} s at {} s around {} m/s{}), scored on {} fresh such runs; \
         horizon 20 is the MPC's 2 s.\n",
        data.control.runs,
        data.control.duration,
        data.control.dt,
        data.control.preset.reference_speed(),
        if data.control_symmetry.mirrored {
            ", mirrored"
        } else {
            ""
        },
        data.control_test.runs,
    );
    out.push_str(&model_comparison_tables(
        &reproduction.control,
        &["1", "5", "10", "20"],
    ));
    let _ = writeln!(out, "\nFit diagnostics:\n\n```");
    for note in &reproduction.fit_notes {
        let _ = writeln!(out, "{}", note.trim_end());
    }
    let _ = writeln!(out, "```");
    out
}

/// Solves of periodic MPC, APET-MPC and RBF-APET-MPC and the reductions, beside the paper's.
pub fn trigger_counts_section(summary: &Summary) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "\n## Trigger counts\n");
    let _ = writeln!(
        out,
        "| path | disturbed | settings | MPC solves | APET-MPC solves | reduction | paper (301 / APET) | paper reduction | RBF-APET-MPC solves | reduction | MPC solve time, ms | APET-MPC solve time, ms | time ratio | RBF-APET-MPC solve time, ms | time ratio |\n|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    );
    for (scenario, paper_mpc, paper_apet, _) in PAPER_TRIGGERS {
        for disturbed in [false, true] {
            for settings in [
                "default",
                "paper_trigger",
                "paper_literal",
                "paper_eq41",
                "floor_5",
            ] {
                let mpc = get(summary, scenario, disturbed, "mpc", "default");
                let apet = get(summary, scenario, disturbed, "apet-mpc", settings);
                let rbf = get(summary, scenario, disturbed, "rbf-apet-mpc", settings);
                let Some(mpc) = mpc else { continue };
                if apet.is_none() && rbf.is_none() {
                    continue;
                }
                let reduction = |n: usize| 100.0 * (1.0 - n as f64 / mpc.solves as f64);
                let solves = |run: Option<&RunSummary>| {
                    run.map_or_else(
                        || ("-".to_owned(), "-".to_owned()),
                        |r| {
                            (
                                r.solves.to_string(),
                                format!("{:.1} %", reduction(r.solves)),
                            )
                        },
                    )
                };
                let (apet_n, apet_r) = solves(apet);
                let (rbf_n, rbf_r) = solves(rbf);
                let times = |run: Option<&RunSummary>| {
                    run.map_or_else(
                        || ("-".to_owned(), "-".to_owned()),
                        |r| {
                            (
                                format!("{:.2}", r.timings.solve_ms_total),
                                time_ratio(r, mpc),
                            )
                        },
                    )
                };
                let (apet_ms, apet_ratio) = times(apet);
                let (rbf_ms, rbf_ratio) = times(rbf);
                let _ = writeln!(
                    out,
                    "| {scenario} | {disturbed} | {settings} | {} | {apet_n} | {apet_r} | {paper_mpc} / {paper_apet} | {:.2} % | {rbf_n} | {rbf_r} | {:.2} | {apet_ms} | {apet_ratio} | {rbf_ms} | {rbf_ratio} |",
                    mpc.solves,
                    100.0 * (1.0 - paper_apet as f64 / paper_mpc as f64),
                    mpc.timings.solve_ms_total,
                );
            }
        }
    }
    let _ = writeln!(
        out,
        "\nSettings: `default` this project's trigger; `paper_trigger` {}, with this project's \
         horizon regrowth, soft terminal set and feedback between solves; `paper_literal` \
         those with no horizon regrowth, a hard terminal set and the stored plan applied as solved \
         between solves (the section below lists every setting); `paper_eq41` the paper's RBF-APET-MPC, the estimate subtracted \
         from the input through (C B)^+ (eq. 41), the observer on the lift's residual (eq. 23) and every \
         estimate the noise band lets through applied (no model-error threshold, as in the paper); `floor_5` the default with only the horizon \
         floor lowered to 5. Solve time: the sum of the planner's solve times over the run \
         (machine dependent, measured in this reproduction's run); time ratio: the \
         event-triggered controller's total over periodic MPC's.",
        paper_trigger_words()
    );
    let _ = writeln!(out, "\n{}", time_ratio_sentence(summary));
    let _ = writeln!(out, "\n{}", per_solve_sentence(summary));
    out
}

/// The issue-11 target on the solve time of every run: at most this p99 per solve, us.
pub const SOLVE_P99_TARGET_US: f64 = 150.0;

/// Which runs keep the per-solve p99 within [`SOLVE_P99_TARGET_US`], and for the others their
/// p99 and the most active-set iterations one of their solves took, beside the most any run
/// within the target took: what the slow solves are made of.
fn per_solve_sentence(summary: &Summary) -> String {
    let (within, above): (Vec<&RunSummary>, Vec<&RunSummary>) = summary
        .runs
        .iter()
        .partition(|r| r.timings.solve_us_p99 <= SOLVE_P99_TARGET_US);
    let most_within = within
        .iter()
        .map(|r| r.active_set_iterations_max)
        .max()
        .unwrap_or(0);
    let interior_point: usize = summary.runs.iter().map(|r| r.interior_point_solves).sum();
    let mut sentence = format!(
        "Per solve: the p99 is at most {SOLVE_P99_TARGET_US:.0} us in {} of {} runs, whose solves \
         took at most {most_within} active-set iterations each",
        within.len(),
        summary.runs.len()
    );
    if above.is_empty() {
        sentence.push('.');
    } else {
        let listed: Vec<String> = above
            .iter()
            .map(|r| {
                format!(
                    "{} {} {} ({:.1} us, up to {} iterations)",
                    path_label(r),
                    r.controller,
                    r.settings,
                    r.timings.solve_us_p99,
                    r.active_set_iterations_max
                )
            })
            .collect();
        sentence.push_str(&format!("; above it: {}.", listed.join(", ")));
    }
    sentence.push_str(&format!(
        " {interior_point} solves of the reproduction fell through to the interior-point solver."
    ));
    sentence
}

/// The issue-11 targets of APET-MPC's total solve time against periodic MPC's: at most this
/// fraction on a nominal run.
pub const NOMINAL_TIME_RATIO_TARGET: f64 = 0.4;
/// ... and on a disturbed run.
pub const DISTURBED_TIME_RATIO_TARGET: f64 = 0.6;

/// `run`'s total solve time as a percentage of `mpc`'s, or `-` when periodic MPC took no time.
fn time_ratio(run: &RunSummary, mpc: &RunSummary) -> String {
    if mpc.timings.solve_ms_total > 0.0 {
        format!(
            "{:.0} %",
            100.0 * run.timings.solve_ms_total / mpc.timings.solve_ms_total
        )
    } else {
        "-".to_owned()
    }
}

/// A run's path as the report's sentences name it: `line`, `line (disturbed)`.
fn path_label(run: &RunSummary) -> String {
    format!(
        "{}{}",
        run.scenario,
        if run.disturbed { " (disturbed)" } else { "" }
    )
}

/// What the `paper_trigger` settings are, read from [`ApetConfig::paper`] (the trigger the
/// runs use), not restated.
///
/// [`ApetConfig::paper`]: tracking::event_trigger::ApetConfig::paper
fn paper_trigger_words() -> String {
    let paper = tracking::event_trigger::ApetConfig::paper();
    let threshold = match paper.threshold {
        ThresholdRule::Lipschitz(t) => format!(
            "eq. (37)'s threshold with L_f = {} and epsilon_bar = {:e} (the paper gives neither)",
            t.lipschitz, t.epsilon_bar
        ),
        ThresholdRule::ChiSquare { .. } => "this project's chi-square threshold".to_owned(),
    };
    format!(
        "the paper's sigma = {}, floor {}, Euclidean deviation and {threshold}",
        paper.min_gap, paper.floor
    )
}

/// APET-MPC's total solve time against periodic MPC's on each default run, with the targets
/// ([`NOMINAL_TIME_RATIO_TARGET`], [`DISTURBED_TIME_RATIO_TARGET`]) met or missed, and the
/// controller time (trigger, lifting, observer, QP) beside it.
fn time_ratio_sentence(summary: &Summary) -> String {
    let mut parts = Vec::new();
    let mut missed = Vec::new();
    for run in summary
        .runs
        .iter()
        .filter(|r| r.controller == "apet-mpc" && r.settings == "default")
    {
        let Some(mpc) = get(summary, &run.scenario, run.disturbed, "mpc", "default") else {
            continue;
        };
        if mpc.timings.solve_ms_total <= 0.0 {
            continue;
        }
        let ratio = run.timings.solve_ms_total / mpc.timings.solve_ms_total;
        let target = if run.disturbed {
            DISTURBED_TIME_RATIO_TARGET
        } else {
            NOMINAL_TIME_RATIO_TARGET
        };
        let label = path_label(run);
        let controller_ratio = if mpc.timings.controller_ms_total > 0.0 {
            format!(
                "; controller time {:.0} %",
                100.0 * run.timings.controller_ms_total / mpc.timings.controller_ms_total
            )
        } else {
            String::new()
        };
        parts.push(format!(
            "{label} {:.0} % ({:.2} ms against {:.2} ms{controller_ratio})",
            100.0 * ratio,
            run.timings.solve_ms_total,
            mpc.timings.solve_ms_total
        ));
        if ratio > target {
            missed.push(format!("{label} (target {:.0} %)", 100.0 * target));
        }
    }
    if parts.is_empty() {
        return "No APET-MPC run has a periodic MPC run with solve times to compare.".to_owned();
    }
    let verdict = if missed.is_empty() {
        format!(
            "every run is within its target (at most {:.0} % nominal, {:.0} % disturbed)",
            100.0 * NOMINAL_TIME_RATIO_TARGET,
            100.0 * DISTURBED_TIME_RATIO_TARGET
        )
    } else {
        format!("above its target: {}", missed.join(", "))
    };
    format!(
        "APET-MPC's total solve time as a share of periodic MPC's: {}; {verdict}.",
        parts.join(", ")
    )
}

/// Table 2 or 3 (`number`) on `scenario`, beside the paper's, and every run of that path.
pub fn tracking_section(summary: &Summary, number: usize, scenario: &str, label: &str) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "\n## Table {number}: tracking on the {label}\n");
    // Not computed (issue 13): the 30 s duration and the 0.1 s step are the scenarios'.
    let _ = writeln!(
        out,
        "IAE and ITAE (eq. 52) of the lateral (cross-track) error over 30 s, in m s and m s^2. \
         The paper's Table {number} was measured under its random disturbance; ours are shown \
         with ours and without.\n"
    );
    let _ = writeln!(
        out,
        "| controller | paper IAE | ours IAE (disturbed) | difference | paper ITAE | ours ITAE (disturbed) | difference | ours IAE (nominal) | ours ITAE (nominal) |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|"
    );
    for (s, controller, paper_iae, paper_itae) in PAPER_TRACKING {
        if s != scenario {
            continue;
        }
        let settings_rows: &[(&str, &str)] = if controller == "rbf-apet-mpc" {
            &[("default", ""), ("paper_eq41", " (eq. 41, paper's)")]
        } else {
            &[("default", "")]
        };
        for (settings, suffix) in settings_rows {
            let disturbed = get(summary, scenario, true, controller, settings);
            let nominal = get(summary, scenario, false, controller, settings);
            if let (Some(d), Some(n)) = (disturbed, nominal) {
                let _ = writeln!(
                    out,
                    "| {controller}{suffix} | {paper_iae:.4} | {:.4} | {} | {paper_itae:.4} | {:.4} | {} | {:.4} | {:.4} |",
                    d.iae,
                    percent_change(d.iae, paper_iae),
                    d.itae,
                    percent_change(d.itae, paper_itae),
                    n.iae,
                    n.itae
                );
            }
        }
    }
    let _ = writeln!(out, "\nEvery run of this path:\n");
    let _ = writeln!(
        out,
        "| controller | settings | disturbed | IAE | ITAE | IAE vs MPC | IAE of position error | solves | solve time, ms | controller time, ms | solve median, us | solve p99, us | solve max, us | step max, us | active-set iterations, median / most | interior-point solves | observer accuracy | cost fell between solves (eq. 50) | failed solves |\n|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    );
    for run in summary.runs.iter().filter(|r| r.scenario == scenario) {
        let mpc = get(summary, scenario, run.disturbed, "mpc", "default");
        let _ = writeln!(
            out,
            "| {} | {} | {} | {:.4} | {:.4} | {} | {:.3} | {} | {:.2} | {:.2} | {:.0} | {:.0} | {:.0} | {:.0} | {} / {} | {} | {} | {} | {} |",
            run.controller,
            run.settings,
            run.disturbed,
            run.iae,
            run.itae,
            mpc.map_or_else(|| "-".to_owned(), |m| percent_change(run.iae, m.iae)),
            run.iae_position,
            run.solves,
            run.timings.solve_ms_total,
            run.timings.controller_ms_total,
            run.timings.solve_us_median,
            run.timings.solve_us_p99,
            run.timings.solve_us_max,
            run.timings.step_us_max,
            run.active_set_iterations_median,
            run.active_set_iterations_max,
            run.interior_point_solves,
            run.observer_accuracy
                .map_or_else(|| "-".to_owned(), |a| format!("{:.2} %", 100.0 * a)),
            run.cost_decrease_fraction
                .map_or_else(|| "-".to_owned(), |f| format!("{:.0} %", 100.0 * f)),
            run.failed_solves
        );
    }
    out
}

/// The observers' accuracy beside the paper's.
pub fn observer_section(summary: &Summary) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "\n## Observer accuracy\n");
    let _ = writeln!(
        out,
        "Accuracy = 1 - ||d - d_hat|| / ||d|| over the run after {} s, stacked over the three \
         channels, where d is the simulator's true effect of the disturbance over each control \
         step and d_hat the estimate the controller used for that step (so the one-step delay of \
         any residual-based observer counts against it).\n",
        tracking::metrics::ACCURACY_SCORED_FROM
    );
    let _ = writeln!(
        out,
        "| path | paper | ours, RBF-APET-MPC | ours, RBF-MPC |\n|---|---:|---:|---:|"
    );
    for (scenario, _, _, paper) in PAPER_TRIGGERS {
        let value = |controller| {
            get(summary, scenario, true, controller, "default")
                .and_then(|r| r.observer_accuracy)
                .map_or_else(|| "-".to_owned(), |a| format!("{:.2} %", 100.0 * a))
        };
        let _ = writeln!(
            out,
            "| {scenario} | {paper:.2} % | {} | {} |",
            value("rbf-apet-mpc"),
            value("rbf-mpc")
        );
    }
    out
}

/// The paper's eq. (41) compensation: what it gave and the conditioning of C B it inverts.
pub fn compensation_section(reproduction: &Reproduction, summary: &Summary) -> String {
    let mut out = String::from("\n## The paper's compensation, eq. (41)\n\n");
    let sv = &reproduction.cb_singular_values;
    let condition = match sv.as_slice() {
        [largest, .., smallest] if *smallest > 0.0 => format!("{:.3e}", largest / smallest),
        _ => "infinite".to_owned(),
    };
    let values: Vec<String> = sv.iter().map(|v| format!("{v:.3e}")).collect();
    let _ = writeln!(
        out,
        "C B of the control model has singular values {} (condition number {condition}); eq. (41) \
         applies (C B)^+ to the estimate, so a component along the small direction is amplified by \
         up to 1 / {}.\n",
        values.join(", "),
        sv.last()
            .map_or_else(|| "-".to_owned(), |v| format!("{v:.3e}")),
    );
    let _ = writeln!(
        out,
        "| path | disturbed | IAE, eq. (41) | IAE, prediction-side (default) | change |\n|---|---|---:|---:|---:|"
    );
    for run in summary.runs.iter().filter(|r| r.settings == "paper_eq41") {
        if let Some(ours) = get(
            summary,
            &run.scenario,
            run.disturbed,
            &run.controller,
            "default",
        ) {
            let _ = writeln!(
                out,
                "| {} | {} | {:.4} | {:.4} | {} |",
                run.scenario,
                run.disturbed,
                run.iae,
                ours.iae,
                percent_change(run.iae, ours.iae)
            );
        }
    }
    out
}

/// The distribution of the horizon N per run, and whether it adapts.
pub fn horizon_section(summary: &Summary) -> String {
    let mut out = String::from("\n## The adaptive horizon (eqs. 35, 38, 39)\n\n");
    let _ = writeln!(
        out,
        "| path | disturbed | controller | settings | floor | N min | N median | N max | steps at the floor |\n|---|---|---|---|---:|---:|---:|---:|---:|"
    );
    let adaptive: Vec<&RunSummary> = summary
        .runs
        .iter()
        .filter(|r| r.controller.contains("apet"))
        .collect();
    for run in &adaptive {
        let h = &run.horizon;
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {:.0} % |",
            run.scenario,
            run.disturbed,
            run.controller,
            run.settings,
            h.floor,
            h.min,
            h.median,
            h.max,
            100.0 * h.at_floor_fraction
        );
    }
    out.push('\n');
    out.push_str(&horizon_sentence(summary));
    out.push('\n');
    out
}

/// Whether the default APET-MPC runs sit at their floor most of the time, and what a lower
/// floor measured.
fn horizon_sentence(summary: &Summary) -> String {
    let defaults: Vec<&RunSummary> = summary
        .runs
        .iter()
        .filter(|r| r.controller == "apet-mpc" && r.settings == "default")
        .collect();
    if defaults.is_empty() {
        return "No APET-MPC run to measure.".to_owned();
    }
    let mean_at_floor = defaults
        .iter()
        .map(|r| r.horizon.at_floor_fraction)
        .sum::<f64>()
        / defaults.len() as f64;
    let mut comparisons = Vec::new();
    for run in &defaults {
        if let Some(low) = get(summary, &run.scenario, run.disturbed, "apet-mpc", "floor_5") {
            comparisons.push(format!(
                "{}{}: floor {} -> {}, IAE {:.4} -> {:.4} ({}), solves {} -> {}",
                run.scenario,
                if run.disturbed { " disturbed" } else { "" },
                run.horizon.floor,
                low.horizon.floor,
                run.iae,
                low.iae,
                percent_change(low.iae, run.iae),
                run.solves,
                low.solves
            ));
        }
    }
    let measured = if comparisons.is_empty() {
        String::new()
    } else {
        format!(
            " Lowering only the floor measured: {}.",
            comparisons.join("; ")
        )
    };
    let (least, most) = defaults
        .iter()
        .fold((f64::INFINITY, 0.0_f64), |(lo, hi), r| {
            let share = r.horizon.at_floor_fraction;
            (lo.min(share), hi.max(share))
        });
    let longest = defaults.iter().map(|r| r.horizon.max).max().unwrap_or(0);
    let spread = format!(
        "{:.0} % of their steps on average ({:.0} to {:.0} % per run; the longest horizon any of \
         them used is {longest})",
        100.0 * mean_at_floor,
        100.0 * least,
        100.0 * most
    );
    if mean_at_floor > 0.5 {
        format!(
            "Most steps follow a plan made at the floor: the default APET-MPC runs do so in \
             {spread}.{measured}"
        )
    } else {
        format!(
            "The horizon adapts: the default APET-MPC runs follow a plan made at the floor in only \
             {spread}.{measured}"
        )
    }
}

/// Whether nominal RBF-APET-MPC beats periodic MPC on each path, said with the numbers.
fn nominal_observer_section(summary: &Summary) -> String {
    let mut out = String::from("\n## The observer without a disturbance\n\n");
    for (scenario, _, _, _) in PAPER_TRIGGERS {
        let mpc = get(summary, scenario, false, "mpc", "default");
        let apet = get(summary, scenario, false, "apet-mpc", "default");
        let rbf = get(summary, scenario, false, "rbf-apet-mpc", "default");
        if let (Some(mpc), Some(apet), Some(rbf)) = (mpc, apet, rbf) {
            // The cause is named only where the numbers show it: the observer's own share is
            // its run against APET-MPC without it.
            let verdict = match (rbf.iae < mpc.iae, rbf.iae < apet.iae) {
                (true, true) => {
                    "below periodic MPC's and below APET-MPC's without the observer: the \
                     observer absorbs model error"
                }
                (true, false) => {
                    "below periodic MPC's, but not below APET-MPC's without the observer: the \
                     gain is the trigger's"
                }
                (false, _) => "not below periodic MPC's",
            };
            let _ = writeln!(
                out,
                "- {scenario}: nominal RBF-APET-MPC IAE {:.4} vs periodic MPC {:.4} ({}), {verdict}; \
                 APET-MPC without the observer {:.4} ({}), so the trigger accounts for {} of it and \
                 the observer for {}.",
                rbf.iae,
                mpc.iae,
                percent_change(rbf.iae, mpc.iae),
                apet.iae,
                percent_change(apet.iae, mpc.iae),
                percent_change(apet.iae, mpc.iae),
                percent_change(rbf.iae, apet.iae),
            );
        }
    }
    out
}

/// Figures 4 and 5 as the paper draws them: each model's error at the end of the open-loop
/// simulation of the test runs (each `duration` s long), and which ends closest.
pub fn open_loop_section(summary: &Summary, duration: f64) -> String {
    let mut out = String::from("\n## Figures 4 and 5: open-loop simulation of the test runs\n\n");
    if summary.open_loop.is_empty() {
        out.push_str("No open-loop simulation was run.\n");
        return out;
    }
    let runs = summary
        .open_loop
        .values()
        .map(|s| s.runs)
        .max()
        .unwrap_or(0);
    let _ = writeln!(
        out,
        "Each test run simulated open loop from its initial state with its recorded inputs (the \
         paper's Figures 4 and 5): the Koopman models rolled out once from the lift of the initial \
         window, local linearization once at x0. Error at the end of the run ({duration} s):\n"
    );
    let _ = writeln!(
        out,
        "| model | first run (drawn): position error, m | yaw error, rad | median of {runs} runs: position error, m | yaw error, rad |\n|---|---:|---:|---:|---:|"
    );
    for (model, s) in &summary.open_loop {
        let _ = writeln!(
            out,
            "| {model} | {:.3} | {:.3} | {:.3} | {:.3} |",
            s.first_position, s.first_yaw, s.median_position, s.median_yaw
        );
    }
    out.push('\n');
    out.push_str(&open_loop_sentence(summary));
    out.push('\n');
    out
}

/// Which model's open-loop simulation ends closest to the plant (median position error), and
/// whether ours ends closer than local linearization at x0, as the paper's figures show.
fn open_loop_sentence(summary: &Summary) -> String {
    let best = summary
        .open_loop
        .iter()
        .filter(|(_, s)| s.median_position.is_finite())
        .min_by(|a, b| a.1.median_position.total_cmp(&b.1.median_position));
    let ours = summary.open_loop.get("Koopman (ours)");
    let linear = summary.open_loop.get("local linearization at x0");
    let mut text = match best {
        Some((model, s)) => format!(
            "Closest at the end of the run (median position error): {model}, {:.3} m.",
            s.median_position
        ),
        None => "No model ended with a finite error.".to_owned(),
    };
    if let (Some(ours), Some(linear)) = (ours, linear) {
        if ours.median_position < linear.median_position {
            let _ = write!(
                text,
                " As in the paper's figures, our Koopman model ends closer to the plant than local \
                 linearization at x0 ({:.3} m against {:.3} m).",
                ours.median_position, linear.median_position
            );
        } else {
            let _ = write!(
                text,
                " Unlike the paper's figures, our Koopman model does not end closer to the plant \
                 than local linearization at x0 ({:.3} m against {:.3} m).",
                ours.median_position, linear.median_position
            );
        }
    }
    text
}

/// One setting of the paper beside the value the `paper_literal` runs used.
#[derive(Debug, Clone, PartialEq)]
pub struct LiteralRow {
    /// The setting.
    pub setting: &'static str,
    /// The paper's value.
    pub paper: String,
    /// The value run.
    pub run: String,
    /// Whether the run took the paper's value (false where the paper gives none).
    pub same: bool,
}

fn weight_text(weight: &tracking::mpc_qp::Weight) -> String {
    match weight {
        tracking::mpc_qp::Weight::Diagonal(values) => format!(
            "diag({})",
            values
                .iter()
                .map(|v| format!("{v}"))
                .collect::<Vec<_>>()
                .join(", ")
        ),
        tracking::mpc_qp::Weight::Full(rows) => format!("full {rows:?}"),
    }
}

fn is_diagonal(weight: &tracking::mpc_qp::Weight, paper: &[f64]) -> bool {
    matches!(weight, tracking::mpc_qp::Weight::Diagonal(values) if values.as_slice() == paper)
}

/// The paper's settings (section 5, eqs. 33-39, 41) beside those of `config`, one row each.
pub fn literal_rows(config: &tracking::scenario::ControllerConfig) -> Vec<LiteralRow> {
    use tracking::rbf_observer::Compensation;
    let trigger = &config.trigger;
    let mut rows = trigger_literal_rows(trigger);
    rows.extend(terminal_literal_rows(&config.mpc));
    rows.extend(weight_literal_rows(&config.mpc));
    rows.extend([
        row(
            "threshold of eq. (37) (L_f, epsilon_bar)",
            "eq. (37), L_f and epsilon_bar not given",
            match &trigger.threshold {
                ThresholdRule::Lipschitz(threshold) => format!(
                    "eq. (37), L_f = {}, epsilon_bar = {}",
                    threshold.lipschitz, threshold.epsilon_bar
                ),
                ThresholdRule::ChiSquare { false_alarm } => {
                    format!("chi-square quantile, false alarm {false_alarm}")
                }
            },
            false,
        ),
        row(
            "commands between solves",
            "the stored plan's, as solved (eq. 40)",
            match config.mpc.between_solves {
                tracking::mpc_qp::BetweenSolvesMode::OpenLoop => "the stored plan's".to_owned(),
                tracking::mpc_qp::BetweenSolvesMode::Feedback => {
                    "the stored plan's, corrected by the first-move feedback gain where no input \
                     or rate bound of the plan is active"
                        .to_owned()
                }
                tracking::mpc_qp::BetweenSolvesMode::FeedbackAlways => {
                    "the stored plan's, corrected by the first-move feedback gain".to_owned()
                }
            },
            config.mpc.between_solves == tracking::mpc_qp::BetweenSolvesMode::OpenLoop,
        ),
        row(
            "compensation of RBF-APET-MPC",
            "eq. (41): input side through (C B)^+",
            format!("{:?}", config.compensation.mode),
            config.compensation.mode == Compensation::InputSide,
        ),
    ]);
    rows
}

/// A [`LiteralRow`] of `setting`: the paper's value, the value run, and whether they agree.
fn row(setting: &'static str, paper: &str, run: String, same: bool) -> LiteralRow {
    LiteralRow {
        setting,
        paper: paper.to_owned(),
        run,
        same,
    }
}

/// The trigger's rows: the minimum gap, the horizon floor, the deviation and the regrowth.
fn trigger_literal_rows(trigger: &tracking::event_trigger::ApetConfig) -> Vec<LiteralRow> {
    use tracking::event_trigger::DeviationMeasure;
    vec![
        row(
            "sigma (minimum gap)",
            "4",
            trigger.min_gap.to_string(),
            trigger.min_gap == 4,
        ),
        row(
            "N_min (horizon floor)",
            "5",
            trigger.floor.to_string(),
            trigger.floor == 5,
        ),
        row(
            "deviation of eq. (37)",
            "Euclidean",
            match trigger.deviation {
                DeviationMeasure::Euclidean => "Euclidean".to_owned(),
                other => format!("{other:?}"),
            },
            trigger.deviation == DeviationMeasure::Euclidean,
        ),
        row(
            "horizon regrowth",
            "none (eq. 39: N_(j+1) <= N_j)",
            if trigger.regrowth {
                format!("grows back by {} steps", trigger.growth_step)
            } else {
                "none".to_owned()
            },
            !trigger.regrowth,
        ),
    ]
}

/// The terminal set's rows: the constraint of eq. (36), its radius lambda and `N_0`.
fn terminal_literal_rows(mpc: &tracking::mpc_qp::MpcConfig) -> Vec<LiteralRow> {
    vec![
        row(
            "terminal constraint (eq. 36)",
            "hard",
            match (mpc.terminal_radius, mpc.terminal_hard) {
                (None, _) => "none".to_owned(),
                (Some(_), true) => {
                    "hard: a solve that needs a slack fails and falls back".to_owned()
                }
                (Some(_), false) => format!(
                    "soft: slack penalised {} s + {} s^2",
                    mpc.slack_penalty.linear, mpc.slack_penalty.quadratic
                ),
            },
            mpc.terminal_radius.is_some() && mpc.terminal_hard,
        ),
        row(
            "lambda",
            "0.05",
            mpc.terminal_radius
                .map_or_else(|| "none".to_owned(), |r| format!("{r}")),
            mpc.terminal_radius == Some(0.05),
        ),
        row(
            "N_0",
            "20",
            mpc.max_horizon.to_string(),
            mpc.max_horizon == 20,
        ),
    ]
}

/// The cost's rows: Q, R, P, the input-rate weight and the command-rate bounds.
fn weight_literal_rows(mpc: &tracking::mpc_qp::MpcConfig) -> Vec<LiteralRow> {
    vec![
        row(
            "Q",
            "diag(1, 1, 0.5)",
            weight_text(&mpc.output_weight),
            is_diagonal(&mpc.output_weight, &[1.0, 1.0, 0.5]),
        ),
        row(
            "R",
            "diag(0.4, 0.4)",
            weight_text(&mpc.input_weight),
            is_diagonal(&mpc.input_weight, &[0.4, 0.4]),
        ),
        row(
            "P",
            "diag(0.5, 0.5, 0.5)",
            weight_text(&mpc.terminal_weight),
            is_diagonal(&mpc.terminal_weight, &[0.5, 0.5, 0.5]),
        ),
        row(
            "input-rate weight",
            "none",
            mpc.rate_weight
                .as_ref()
                .map_or_else(|| "none".to_owned(), weight_text),
            mpc.rate_weight.is_none(),
        ),
        row(
            "command-rate bounds per step",
            "not given",
            match (mpc.bounds.dv_max, mpc.bounds.ddelta_max) {
                (None, None) => "none".to_owned(),
                (dv, dd) => format!(
                    "speed {}, steering {}",
                    dv.map_or_else(|| "none".to_owned(), |v| format!("{v} m/s")),
                    dd.map_or_else(|| "none".to_owned(), |v| format!("{v} rad"))
                ),
            },
            mpc.bounds.dv_max.is_none() && mpc.bounds.ddelta_max.is_none(),
        ),
    ]
}

/// The paper's settings beside those the `paper_literal` runs used, and what the hard
/// terminal set and the shrink-only horizon measured.
pub fn literal_settings_section(
    literal: Option<&tracking::scenario::ControllerConfig>,
    summary: &Summary,
) -> String {
    let mut out = String::from("\n## The paper's literal settings\n\n");
    let Some(config) = literal else {
        out.push_str("No `paper_literal` run was made.\n");
        return out;
    };
    let rows = literal_rows(config);
    let _ = writeln!(
        out,
        "The `paper_literal` runs, setting by setting, as configured (a remaining difference is \
         marked):\n\n| setting | paper | run | |\n|---|---|---|---|"
    );
    for row in &rows {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} |",
            row.setting,
            row.paper,
            row.run,
            if row.same {
                "same"
            } else if row.paper == "not given" {
                "**difference** (the paper gives none)"
            } else {
                "**difference**"
            }
        );
    }
    let remaining: Vec<&str> = rows.iter().filter(|r| !r.same).map(|r| r.setting).collect();
    let _ = writeln!(
        out,
        "\n{} of {} settings as the paper's; remaining differences: {}.\n",
        rows.len() - remaining.len(),
        rows.len(),
        if remaining.is_empty() {
            "none".to_owned()
        } else {
            remaining.join(", ")
        }
    );
    out.push_str(&hard_terminal_sentence(summary));
    out.push('\n');
    out
}

/// How often the hard terminal set was out of reach in the `paper_literal` runs, and what the
/// last two literal settings changed against the paper's trigger alone.
fn hard_terminal_sentence(summary: &Summary) -> String {
    let literal: Vec<&RunSummary> = summary
        .runs
        .iter()
        .filter(|r| r.settings == "paper_literal")
        .collect();
    if literal.is_empty() {
        return "No `paper_literal` run to measure.".to_owned();
    }
    let failed: usize = literal.iter().map(|r| r.failed_solves).sum();
    let solves: usize = literal.iter().map(|r| r.solves).sum();
    let per_run: Vec<String> = literal
        .iter()
        .map(|r| {
            format!(
                "{} {}{}: {} of {}",
                r.controller,
                r.scenario,
                if r.disturbed { " disturbed" } else { "" },
                r.failed_solves,
                r.solves
            )
        })
        .collect();
    let mut text = if failed == 0 {
        format!(
            "The hard terminal set was within reach at every one of the {solves} solves of the \
             literal runs: no solve fell back."
        )
    } else if failed == solves {
        format!(
            "The hard terminal set is infeasible here: it was out of reach at all {solves} solves \
             of the literal runs, each falling back to the stored plan or the local law ({}).",
            per_run.join("; ")
        )
    } else {
        format!(
            "The hard terminal set was out of reach in {failed} of {solves} solves ({:.1} %) of \
             the literal runs, each falling back to the stored plan or the local law ({}).",
            100.0 * failed as f64 / solves.max(1) as f64,
            per_run.join("; ")
        )
    };
    let mut changes = Vec::new();
    for run in literal.iter().filter(|r| r.controller == "apet-mpc") {
        if let Some(soft) = get(
            summary,
            &run.scenario,
            run.disturbed,
            "apet-mpc",
            "paper_trigger",
        ) {
            changes.push(format!(
                "{}{}: IAE {:.4} -> {:.4} ({}), solves {} -> {}",
                run.scenario,
                if run.disturbed { " disturbed" } else { "" },
                soft.iae,
                run.iae,
                percent_change(run.iae, soft.iae),
                soft.solves,
                run.solves
            ));
        }
    }
    if !changes.is_empty() {
        let _ = write!(
            text,
            " Against the paper's trigger alone (`paper_trigger`: soft terminal set, regrowth, \
             feedback between solves), the hard terminal set, the shrink-only horizon and the \
             stored plan applied open loop between solves together changed APET-MPC's {}.",
            changes.join("; ")
        );
    }
    text
}

/// The Monte Carlo column of Table 2 or 3: each row over the disturbance seeds beside its
/// single run and the paper's.
pub fn monte_carlo_section(summary: &Summary, number: usize, scenario: &str) -> String {
    let rows: Vec<&crate::summary::MonteCarloSummary> = summary
        .monte_carlo
        .iter()
        .filter(|m| m.scenario == scenario)
        .collect();
    let mut out = String::new();
    let Some(first) = rows.first() else {
        return out;
    };
    let _ = writeln!(
        out,
        "\nTable {number} over {} disturbance seeds (the disturbance's random parts and the \
         measurement noise reseeded, same start), beside the single run above:\n",
        first.seeds
    );
    let _ = writeln!(
        out,
        "| controller | settings | paper IAE | single run IAE | IAE mean | IAE std | IAE min - max | paper ITAE | single run ITAE | ITAE mean | ITAE std | ITAE min - max |\n|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    );
    let mut outside = Vec::new();
    for m in &rows {
        let paper = PAPER_TRACKING
            .iter()
            .find(|(s, c, _, _)| *s == scenario && *c == m.controller)
            .map_or(("-".to_owned(), "-".to_owned()), |(_, _, iae, itae)| {
                (format!("{iae:.4}"), format!("{itae:.4}"))
            });
        let single = get(summary, scenario, true, &m.controller, &m.settings);
        let single_text = |pick: fn(&RunSummary) -> f64| {
            single.map_or_else(|| "-".to_owned(), |r| format!("{:.4}", pick(r)))
        };
        if let Some(r) = single {
            if r.iae < m.iae.min || r.iae > m.iae.max {
                outside.push(format!("{} ({})", m.controller, m.settings));
            }
        }
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {:.4} | {:.4} | {:.4} - {:.4} | {} | {} | {:.4} | {:.4} | {:.4} - {:.4} |",
            m.controller,
            m.settings,
            paper.0,
            single_text(|r| r.iae),
            m.iae.mean,
            m.iae.std,
            m.iae.min,
            m.iae.max,
            paper.1,
            single_text(|r| r.itae),
            m.itae.mean,
            m.itae.std,
            m.itae.min,
            m.itae.max,
        );
    }
    out.push('\n');
    out.push_str(&monte_carlo_sentence(&rows, scenario, &outside));
    out.push('\n');
    out
}

/// The controllers ordered by mean IAE over the seeds against the paper's order, and the
/// single runs that fall outside their seeds' range.
fn monte_carlo_sentence(
    rows: &[&crate::summary::MonteCarloSummary],
    scenario: &str,
    outside: &[String],
) -> String {
    let defaults: Vec<&&crate::summary::MonteCarloSummary> =
        rows.iter().filter(|m| m.settings == "default").collect();
    let mut ours: Vec<(&str, f64)> = defaults
        .iter()
        .map(|m| (m.controller.as_str(), m.iae.mean))
        .collect();
    ours.sort_by(|a, b| a.1.total_cmp(&b.1));
    let mut paper: Vec<(&str, f64)> = PAPER_TRACKING
        .iter()
        .filter(|(s, c, _, _)| *s == scenario && ours.iter().any(|(o, _)| o == c))
        .map(|(_, c, iae, _)| (*c, *iae))
        .collect();
    paper.sort_by(|a, b| a.1.total_cmp(&b.1));
    let order = |list: &[(&str, f64)]| list.iter().map(|(c, _)| *c).collect::<Vec<_>>().join(" < ");
    let same = ours
        .iter()
        .map(|(c, _)| *c)
        .eq(paper.iter().map(|(c, _)| *c));
    let mut text = format!(
        "By mean IAE over the seeds: {}; the paper's: {} ({}).",
        order(&ours),
        order(&paper),
        if same {
            "the same order"
        } else {
            "a different order"
        }
    );
    if outside.is_empty() {
        text.push_str(" Every single run's IAE lies within its seeds' range.");
    } else {
        let _ = write!(
            text,
            " The single run lies outside its seeds' IAE range for {}.",
            outside.join(", ")
        );
    }
    text
}

/// What configuration can do for the observer without a disturbance: the model's own
/// one-step error it would have to learn, how well its estimate predicted it, and the
/// observer's variants nominal and disturbed.
pub fn observer_experiments_section(summary: &Summary) -> String {
    let mut out = String::from("\n### Can the observer absorb the model's error?\n\n");
    for r in &summary.nominal_residuals {
        out.push_str(&residual_item(r));
        out.push('\n');
    }
    let variants: Vec<&str> = crate::reproduce::OBSERVER_VARIANTS
        .iter()
        .map(|(label, _)| *label)
        .collect();
    let _ = writeln!(
        out,
        "\nRBF-APET-MPC's IAE against periodic MPC's, by observer setting (configuration only):\n\n| setting | what | line nominal | line disturbed | double_shift nominal | double_shift disturbed |\n|---|---|---:|---:|---:|---:|"
    );
    let cell = |scenario: &str, disturbed: bool, settings: &str| match (
        get(summary, scenario, disturbed, "rbf-apet-mpc", settings),
        get(summary, scenario, disturbed, "mpc", "default"),
    ) {
        (Some(r), Some(m)) => format!("{:.4} ({})", r.iae, percent_change(r.iae, m.iae)),
        _ => "-".to_owned(),
    };
    let mut labelled = vec![("default", "this project's observer")];
    labelled.extend(crate::reproduce::OBSERVER_VARIANTS.iter().copied());
    for (label, what) in &labelled {
        let _ = writeln!(
            out,
            "| {label} | {what} | {} | {} | {} | {} |",
            cell("line", false, label),
            cell("line", true, label),
            cell("double_shift", false, label),
            cell("double_shift", true, label)
        );
    }
    out.push('\n');
    out.push_str(&observer_verdict(summary, &variants));
    out.push('\n');
    out
}

/// One path's nominal model error, the estimate's accuracy by lag and the IAE after the
/// approach, as a Markdown item.
fn residual_item(r: &crate::summary::NominalResidual) -> String {
    // The map's keys sort as text ("10" before "2"): order the lags as numbers.
    let mut by_lag: Vec<(usize, f64)> = r
        .accuracy_by_lag
        .iter()
        .map(|(lag, a)| (lag.parse::<usize>().unwrap_or(usize::MAX), *a))
        .collect();
    by_lag.sort_by_key(|(lag, _)| *lag);
    let lags: Vec<String> = by_lag
        .iter()
        .map(|(lag, a)| format!("lag {lag} {:.1} %", 100.0 * a))
        .collect();
    let mut text = format!(
        "- {}: over {} steps of the nominal RBF-APET-MPC run the control model's own one-step \
         error has an RMS of {:.2e} per step and the estimate an RMS of {:.2e}. The estimate at \
         step k predicted the error at k + lag - 1 (1 = the next step) with an accuracy of {} \
         (100 % exact, 0 % no better than estimating zero); the prediction-side compensation \
         uses the one estimate of its solve for the whole horizon.",
        r.scenario,
        r.steps,
        r.rms_residual,
        r.rms_estimate,
        lags.join(", ")
    );
    match r.settle_t {
        Some(t) => {
            let after = |c: &str| r.iae_after_settle.get(c).copied().unwrap_or(f64::NAN);
            let (mpc, apet, rbf) = (after("mpc"), after("apet-mpc"), after("rbf-apet-mpc"));
            let _ = write!(
                text,
                " Periodic MPC's lateral error first fell within {} m at t = {t:.1} s; {:.1} % of \
                 its IAE accrued before (the approach). After it, IAE: periodic MPC {mpc:.4}, \
                 APET-MPC {apet:.4} ({}), RBF-APET-MPC {rbf:.4} ({}).",
                r.settle_radius,
                100.0 * r.iae_share_before_settle,
                percent_change(apet, mpc),
                percent_change(rbf, mpc),
            );
        }
        None => {
            let _ = write!(
                text,
                " Periodic MPC's lateral error never fell within {} m.",
                r.settle_radius
            );
        }
    }
    text
}

/// Which observer settings beat periodic MPC nominal on both paths without raising the
/// disturbed IAE above the default observer's; otherwise why not, from the measurements.
fn observer_verdict(summary: &Summary, variants: &[&str]) -> String {
    let paths = ["line", "double_shift"];
    let meets = |settings: &str| {
        paths.iter().all(|p| {
            let nominal = get(summary, p, false, "rbf-apet-mpc", settings);
            let mpc = get(summary, p, false, "mpc", "default");
            let disturbed = get(summary, p, true, "rbf-apet-mpc", settings);
            let default = get(summary, p, true, "rbf-apet-mpc", "default");
            match (nominal, mpc, disturbed, default) {
                (Some(n), Some(m), Some(d), Some(base)) => n.iae < m.iae && d.iae <= base.iae,
                _ => false,
            }
        })
    };
    let passing: Vec<&str> = std::iter::once("default")
        .chain(variants.iter().copied())
        .filter(|s| meets(s))
        .collect();
    if !passing.is_empty() {
        return format!(
            "Below periodic MPC's nominal IAE on both paths without a higher disturbed IAE than \
             the default observer's: {}.",
            passing.join(", ")
        );
    }
    let mut reasons = Vec::new();
    for r in &summary.nominal_residuals {
        let next = r.accuracy_by_lag.get("1").copied().unwrap_or(f64::NAN);
        let last_lag = crate::reproduce::ESTIMATE_LAGS
            .last()
            .copied()
            .unwrap_or(1)
            .to_string();
        let far = r
            .accuracy_by_lag
            .get(&last_lag)
            .copied()
            .unwrap_or(f64::NAN);
        if r.iae_share_before_settle > 0.5 {
            reasons.push(format!(
                "on the {} {:.0} % of periodic MPC's IAE is accrued before the run settles on the \
                 path",
                r.scenario,
                100.0 * r.iae_share_before_settle
            ));
        }
        if r.rms_estimate == 0.0 {
            reasons.push(format!(
                "on the {} the applied estimate is zero at every step, so the observer changes \
                 nothing there",
                r.scenario
            ));
        } else if next <= 0.0 {
            reasons.push(format!(
                "on the {} the estimate is no better than zero at predicting even the next \
                 step's model error ({:.1} %)",
                r.scenario,
                100.0 * next
            ));
        } else if far <= 0.0 {
            reasons.push(format!(
                "on the {} the estimate predicts the next step's model error ({:.1} %) but is no \
                 better than zero {last_lag} steps on ({:.1} %), and the prediction-side \
                 compensation uses that one estimate for the whole horizon",
                r.scenario,
                100.0 * next,
                100.0 * far
            ));
        } else {
            let after = |c: &str| r.iae_after_settle.get(c).copied().unwrap_or(f64::NAN);
            reasons.push(format!(
                "on the {} the estimate predicts the model's error well even {last_lag} steps on \
                 ({:.1} %), yet RBF-APET-MPC's IAE after the approach is {} against periodic \
                 MPC's: these measurements do not find the cause",
                r.scenario,
                100.0 * far,
                percent_change(after("rbf-apet-mpc"), after("mpc"))
            ));
        }
    }
    let reason = if reasons.is_empty() {
        "the measurements above show no single cause".to_owned()
    } else {
        reasons.join("; ")
    };
    format!(
        "No observer setting tried is below periodic MPC's nominal IAE on both paths without a \
         higher disturbed IAE than the default observer's: {reason}."
    )
}

/// Where the paper's text and tables disagree, the table side computed from its tables.
pub fn inconsistencies_section() -> String {
    let mut out = String::from("\n## Where the paper is inconsistent\n\n");
    let paper = |scenario: &str, controller: &str| {
        PAPER_TRACKING
            .iter()
            .find(|(s, c, _, _)| *s == scenario && *c == controller)
            .map_or((f64::NAN, f64::NAN), |(_, _, iae, itae)| (*iae, *itae))
    };
    let change = |new: f64, old: f64| 100.0 * (new - old) / old;
    let (_, ds_mpc) = paper("double_shift", "mpc");
    let (_, ds_apet) = paper("double_shift", "apet-mpc");
    let (_, ds_rbf) = paper("double_shift", "rbf-apet-mpc");
    let _ = writeln!(
        out,
        "- Table 3's text gives the ITAE change of APET-MPC and RBF-APET-MPC against MPC as \
         +19.68 % and -85.59 %; its table gives {:+.2} % and {:+.2} %.",
        change(ds_apet, ds_mpc),
        change(ds_rbf, ds_mpc)
    );
    let (_, line_mpc) = paper("line", "mpc");
    let (_, line_rbf) = paper("line", "rbf-apet-mpc");
    let _ = writeln!(
        out,
        "- Section 5.2.1 calls RBF-APET-MPC's ITAE change against MPC on the line an increase of \
         82.75 %; Table 2 gives {:+.2} %, a decrease.",
        change(line_rbf, line_mpc)
    );
    out
}

/// The figures written, with their captions.
pub fn figures_section(reproduction: &Reproduction) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "\n## Figures\n");
    for (file, caption) in &reproduction.figures {
        let _ = writeln!(out, "- [{file}]({file}): {caption}");
    }
    out
}

/// Why our numbers differ from the paper's.
// Not computed (issue 13): these lines restate the setup; the 0.4 rad/s steering-rate limit,
// the "about 45 %" steering response error without a rate limit (stale) and the 0.1 s
// trapezoid step are not taken from the run.
pub fn differences_section() -> String {
    let mut out = String::from("\n## Why our numbers differ from the paper's\n\n");
    for line in DIFFERENCES {
        let _ = writeln!(out, "{line}");
    }
    out
}

fn percent_change(ours: f64, base: f64) -> String {
    if base.abs() < 1e-12 {
        "n/a".to_owned()
    } else {
        format!("{:+.1} %", 100.0 * (ours - base) / base)
    }
}

fn get<'a>(
    summary: &'a Summary,
    scenario: &str,
    disturbed: bool,
    controller: &str,
    settings: &str,
) -> Option<&'a RunSummary> {
    summary
        .runs
        .iter()
        .find(|r| r.is(scenario, disturbed, controller, settings))
}

fn table_value(scores: &ModelScores, skill: bool, state: &str, horizon: &str) -> String {
    let table = if skill {
        &scores.nrmse_skill
    } else {
        &scores.nrmse_range
    };
    table
        .get(state)
        .and_then(|by_h| by_h.get(horizon))
        .map_or_else(|| "-".to_owned(), |v| format!("{v:.2}"))
}

/// The models of a comparison in table order, with their row names.
fn model_rows(metrics: &ModelComparison) -> Vec<(&'static str, &ModelScores)> {
    let mut rows = vec![("Koopman (ours)", &metrics.koopman)];
    if let Some(paper) = &metrics.paper_koopman {
        rows.push(("Koopman (paper class)", paper));
    }
    rows.push(("local lin. at x0", &metrics.local_linearization_at_x0));
    rows.push(("local lin. per start", &metrics.local_linearization));
    rows.push(("persistence", &metrics.persistence));
    rows
}

/// The range and skill tables of the models at `horizons` and their input-response
/// errors, as Markdown.
pub fn model_comparison_tables(metrics: &ModelComparison, horizons: &[&str]) -> String {
    let mut text = String::new();
    let out = &mut text;
    for (skill, title) in [
        (
            false,
            "paper normalisation: RMSE / (max - min) of the true signal, % (eq. 51)",
        ),
        (
            true,
            "skill: RMSE / RMS of the true h-step change, % (100 % = no better than holding still)",
        ),
    ] {
        let _ = writeln!(out, "\n{title}\n");
        let _ = write!(out, "| model | state |");
        for h in horizons {
            let _ = write!(out, " h = {h} |");
        }
        let _ = write!(out, "\n|---|---|");
        for _ in horizons {
            let _ = write!(out, "---:|");
        }
        out.push('\n');
        for (name, model) in model_rows(metrics) {
            for state in ["x", "y", "yaw"] {
                let _ = write!(out, "| {name} | {state} |");
                for h in horizons {
                    let _ = write!(out, " {} |", table_value(model, skill, state, h));
                }
                out.push('\n');
            }
        }
    }
    let _ = writeln!(
        out,
        "\ninput-response error over {} s, % (||d_pred - d_true|| / ||d_true||)\n",
        metrics.response_duration
    );
    let _ = writeln!(
        out,
        "| model | steering step | speed step |\n|---|---:|---:|"
    );
    for (name, model) in model_rows(metrics) {
        if let Some(response) = model.input_response {
            let _ = writeln!(
                out,
                "| {name} | {:.1} | {:.1} |",
                response.steering, response.speed
            );
        }
    }
    text
}

/// A few lines for the terminal.
pub fn console_summary(reproduction: &Reproduction, summary: &Summary) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "Table 1 (yaw NRMSE, paper normalisation): Koopman {:?}, local linearization {:?}",
        summary.table1.koopman, summary.table1.local_linearization
    );
    for run in &summary.runs {
        let _ = writeln!(
            out,
            "{:<13} {:<11} disturbed={:<5} {:<13} IAE {:>8.4} ITAE {:>9.4} solves {:>3} solve {:>6.2} ms (p99 {:>4.0} us, max {:>5.0} us) controller {:>6.2} ms{}",
            run.scenario,
            run.settings,
            run.disturbed,
            run.controller,
            run.iae,
            run.itae,
            run.solves,
            run.timings.solve_ms_total,
            run.timings.solve_us_p99,
            run.timings.solve_us_max,
            run.timings.controller_ms_total,
            run.observer_accuracy
                .map(|a| format!(" accuracy {:.2} %", 100.0 * a))
                .unwrap_or_default()
        );
    }
    let _ = write!(out, "total {:.1} s", reproduction.seconds);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    /// Scores whose yaw range NRMSE at horizons 2, 5, 10 are `yaw`.
    fn scores(yaw: [f64; 3]) -> ModelScores {
        let by_h: BTreeMap<String, f64> = ["2", "5", "10"]
            .iter()
            .zip(yaw)
            .map(|(h, v)| ((*h).to_owned(), v))
            .collect();
        ModelScores {
            nrmse_range: BTreeMap::from([("yaw".to_owned(), by_h)]),
            nrmse_skill: BTreeMap::new(),
            input_response: None,
        }
    }

    fn comparison(persistence_yaw: [f64; 3]) -> ModelComparison {
        ModelComparison {
            koopman: scores([1.0; 3]),
            paper_koopman: None,
            local_linearization: scores([1.0; 3]),
            local_linearization_at_x0: scores([1.0; 3]),
            persistence: scores(persistence_yaw),
            horizons: vec![2, 5, 10],
            dt: 0.02,
            starts: crate::evaluation::StartIndices::EveryFromRest,
            first_start: 0,
            response_duration: 2.0,
        }
    }

    #[test]
    fn the_persistence_sentence_says_what_the_numbers_show() {
        // The paper's Koopman yaw errors are 3.15, 13.47 and 27.52 %.
        let below = persistence_sentence(&comparison([3.0, 13.0, 27.0]));
        assert!(below.contains("already scores below"), "{below}");
        let above = persistence_sentence(&comparison([3.0, 14.0, 27.0]));
        assert!(!above.contains("already scores below"), "{above}");
        assert!(above.contains("3.00 %, 14.00 %, 27.00 %"), "{above}");
    }

    fn run(controller: &str, settings: &str, iae: f64, at_floor: f64) -> RunSummary {
        RunSummary {
            scenario: "line".to_owned(),
            disturbed: false,
            controller: controller.to_owned(),
            settings: settings.to_owned(),
            iae,
            itae: 1.0,
            iae_position: 1.0,
            solves: 100,
            steps: 301,
            timings: crate::summary::RunTimings {
                solve_us_median: 1.0,
                solve_us_p99: 1.0,
                solve_us_max: 1.0,
                solve_ms_total: 1.0,
                controller_ms_total: 1.0,
                step_us_max: 1.0,
            },
            observer_accuracy: None,
            cost_decrease_fraction: None,
            failed_solves: 0,
            active_set_iterations_median: 1.0,
            active_set_iterations_max: 1,
            interior_point_solves: 0,
            horizon: crate::summary::HorizonDistribution {
                floor: 15,
                min: 15,
                median: 15,
                max: 20,
                at_floor_fraction: at_floor,
            },
        }
    }

    fn made_up(runs: Vec<RunSummary>) -> Summary {
        Summary {
            table1: crate::summary::Table1Summary {
                koopman: BTreeMap::new(),
                paper_koopman: BTreeMap::new(),
                local_linearization: BTreeMap::new(),
                local_linearization_at_x0: BTreeMap::new(),
                from_rest: true,
            },
            runs,
            monte_carlo: Vec::new(),
            open_loop: BTreeMap::new(),
            nominal_residuals: Vec::new(),
        }
    }

    fn at(mut run: RunSummary, scenario: &str, disturbed: bool) -> RunSummary {
        run.scenario = scenario.to_owned();
        run.disturbed = disturbed;
        run
    }

    #[test]
    fn the_open_loop_sentence_names_the_closest_model_and_flips_with_the_numbers() {
        let end = |median_position: f64| crate::summary::OpenLoopSummary {
            first_position: 1.0,
            first_yaw: 0.1,
            median_position,
            median_yaw: 0.1,
            runs: 10,
        };
        let mut summary = made_up(Vec::new());
        summary
            .open_loop
            .insert("Koopman (ours)".to_owned(), end(2.0));
        summary
            .open_loop
            .insert("local linearization at x0".to_owned(), end(8.0));
        let closer = open_loop_sentence(&summary);
        assert!(closer.contains("Koopman (ours), 2.000 m"), "{closer}");
        assert!(closer.contains("As in the paper's figures"), "{closer}");
        summary
            .open_loop
            .insert("local linearization at x0".to_owned(), end(1.0));
        let farther = open_loop_sentence(&summary);
        assert!(
            farther.contains("local linearization at x0, 1.000 m"),
            "{farther}"
        );
        assert!(farther.contains("Unlike the paper's figures"), "{farther}");
        assert!(open_loop_section(&made_up(Vec::new()), 10.0).contains("No open-loop"));
    }

    #[test]
    fn the_literal_rows_mark_exactly_the_settings_that_differ() {
        use tracking::scenario::ControllerConfig;
        let literal = crate::reproduce::paper_literal_config(&ControllerConfig::default());
        let rows = literal_rows(&literal);
        let differing: Vec<&str> = rows.iter().filter(|r| !r.same).map(|r| r.setting).collect();
        assert_eq!(
            differing,
            [
                "command-rate bounds per step",
                "threshold of eq. (37) (L_f, epsilon_bar)",
                "compensation of RBF-APET-MPC"
            ]
        );
        // The project's defaults differ in the floor, the deviation, regrowth, the soft set and
        // the feedback between solves.
        let defaults = literal_rows(&ControllerConfig::default());
        for setting in [
            "N_min (horizon floor)",
            "deviation of eq. (37)",
            "horizon regrowth",
            "terminal constraint (eq. 36)",
            "commands between solves",
        ] {
            let row = defaults
                .iter()
                .find(|r| r.setting == setting)
                .expect(setting);
            assert!(!row.same, "{row:?}");
        }
        let regrowth = defaults
            .iter()
            .find(|r| r.setting == "horizon regrowth")
            .expect("row");
        assert_eq!(regrowth.run, "grows back by 20 steps");
        let section = literal_settings_section(Some(&literal), &made_up(Vec::new()));
        assert!(
            section.contains("12 of 15 settings as the paper's"),
            "{section}"
        );
        assert!(
            literal_settings_section(None, &made_up(Vec::new())).contains("No `paper_literal`")
        );
    }

    #[test]
    fn the_hard_terminal_sentence_follows_the_failed_solves() {
        let literal = |failed: usize, solves: usize| {
            let mut r = run("apet-mpc", "paper_literal", 5.0, 0.5);
            r.failed_solves = failed;
            r.solves = solves;
            r
        };
        let reachable = hard_terminal_sentence(&made_up(vec![literal(0, 80)]));
        assert!(
            reachable.contains("within reach at every one of the 80 solves"),
            "{reachable}"
        );
        let some = hard_terminal_sentence(&made_up(vec![
            literal(20, 80),
            run("apet-mpc", "paper_trigger", 4.0, 0.5),
        ]));
        assert!(
            some.contains("out of reach in 20 of 80 solves (25.0 %)"),
            "{some}"
        );
        assert!(some.contains("IAE 4.0000 -> 5.0000 (+25.0 %)"), "{some}");
        let all = hard_terminal_sentence(&made_up(vec![literal(80, 80)]));
        assert!(all.contains("infeasible here"), "{all}");
    }

    #[test]
    fn the_monte_carlo_sentence_compares_orders_and_ranges() {
        let spread = |mean: f64| crate::summary::Spread {
            mean,
            std: 0.1,
            min: mean - 0.5,
            max: mean + 0.5,
        };
        let row = |controller: &str, mean: f64| crate::summary::MonteCarloSummary {
            scenario: "line".to_owned(),
            controller: controller.to_owned(),
            settings: "default".to_owned(),
            seeds: 20,
            iae: spread(mean),
            itae: spread(mean),
        };
        // The paper's line: rbf-apet-mpc 15.01 < mpc 20.93 < apet-mpc 21.27.
        let mut summary = made_up(vec![
            at(run("mpc", "default", 10.0, 0.0), "line", true),
            at(run("apet-mpc", "default", 11.0, 0.0), "line", true),
            at(run("rbf-apet-mpc", "default", 8.0, 0.0), "line", true),
        ]);
        summary.monte_carlo = vec![
            row("mpc", 10.0),
            row("apet-mpc", 11.0),
            row("rbf-apet-mpc", 8.0),
        ];
        let same = monte_carlo_section(&summary, 2, "line");
        assert!(same.contains("(the same order)"), "{same}");
        assert!(
            same.contains("Every single run's IAE lies within"),
            "{same}"
        );
        summary.monte_carlo[2] = row("rbf-apet-mpc", 10.5);
        let different = monte_carlo_section(&summary, 2, "line");
        assert!(
            different.contains("mpc < rbf-apet-mpc < apet-mpc"),
            "{different}"
        );
        assert!(different.contains("(a different order)"), "{different}");
        // The single run at 8.0 lies below 10.5 - 0.5.
        assert!(different.contains("outside its seeds' IAE range for rbf-apet-mpc (default)"));
        assert!(monte_carlo_section(&summary, 3, "double_shift").is_empty());
    }

    #[test]
    fn the_observer_verdict_names_a_passing_setting_or_the_measured_reasons() {
        let runs = |nominal: f64| {
            let mut all = Vec::new();
            for path in ["line", "double_shift"] {
                all.push(at(run("mpc", "default", 10.0, 0.0), path, false));
                all.push(at(
                    run("rbf-apet-mpc", "default", nominal, 0.0),
                    path,
                    false,
                ));
                all.push(at(run("rbf-apet-mpc", "default", 5.0, 0.0), path, true));
            }
            made_up(all)
        };
        let passing = observer_verdict(&runs(9.0), &[]);
        assert!(
            passing.starts_with("Below periodic MPC's nominal IAE"),
            "{passing}"
        );
        assert!(passing.contains(": default."), "{passing}");
        let residual = |share: f64, next: f64, far: f64| crate::summary::NominalResidual {
            scenario: "line".to_owned(),
            steps: 100,
            rms_residual: 1e-3,
            rms_estimate: 1e-3,
            estimate_accuracy: next,
            accuracy_by_lag: BTreeMap::from([("1".to_owned(), next), ("20".to_owned(), far)]),
            settle_radius: 0.05,
            settle_t: Some(3.0),
            iae_share_before_settle: share,
            iae_after_settle: BTreeMap::from([
                ("mpc".to_owned(), 1.0),
                ("rbf-apet-mpc".to_owned(), 1.2),
            ]),
        };
        let mut failing = runs(11.0);
        failing.nominal_residuals = vec![residual(0.9, 0.5, -0.2)];
        let text = observer_verdict(&failing, &[]);
        assert!(text.starts_with("No observer setting tried"), "{text}");
        assert!(
            text.contains("90 % of periodic MPC's IAE is accrued before the run settles"),
            "{text}"
        );
        assert!(
            text.contains("no better than zero 20 steps on (-20.0 %)"),
            "{text}"
        );
        failing.nominal_residuals = vec![residual(0.1, -0.1, -0.2)];
        let text = observer_verdict(&failing, &[]);
        assert!(!text.contains("approach"), "{text}");
        assert!(
            text.contains("even the next step's model error (-10.0 %)"),
            "{text}"
        );
        failing.nominal_residuals = vec![residual(0.1, 0.9, 0.8)];
        let text = observer_verdict(&failing, &[]);
        assert!(text.contains("well even 20 steps on (80.0 %)"), "{text}");
        assert!(text.contains("+20.0 % against periodic MPC's"), "{text}");
    }

    #[test]
    fn the_time_ratio_sentence_follows_the_totals_and_the_targets() {
        let timed = |controller: &str, disturbed: bool, solve_ms: f64, controller_ms: f64| {
            let mut r = run(controller, "default", 1.0, 0.5);
            r.disturbed = disturbed;
            r.timings.solve_ms_total = solve_ms;
            r.timings.controller_ms_total = controller_ms;
            r
        };
        // Nominal 3/10 = 30 % (target 40 %), disturbed 5/10 = 50 % (target 60 %): both met.
        let met = time_ratio_sentence(&made_up(vec![
            timed("mpc", false, 10.0, 20.0),
            timed("apet-mpc", false, 3.0, 5.0),
            timed("mpc", true, 10.0, 20.0),
            timed("apet-mpc", true, 5.0, 8.0),
        ]));
        assert!(
            met.contains("line 30 % (3.00 ms against 10.00 ms; controller time 25 %)"),
            "{met}"
        );
        assert!(met.contains("line (disturbed) 50 %"), "{met}");
        assert!(met.contains("every run is within its target"), "{met}");
        // Nominal 5/10 = 50 % misses its 40 %; disturbed 5/10 still meets 60 %.
        let missed = time_ratio_sentence(&made_up(vec![
            timed("mpc", false, 10.0, 20.0),
            timed("apet-mpc", false, 5.0, 5.0),
            timed("mpc", true, 10.0, 20.0),
            timed("apet-mpc", true, 5.0, 8.0),
        ]));
        assert!(
            missed.contains("above its target: line (target 40 %)"),
            "{missed}"
        );
        assert!(!missed.contains("line (disturbed) (target"), "{missed}");
        // The trigger table carries the same ratio per row.
        let table = trigger_counts_section(&made_up(vec![
            timed("mpc", false, 10.0, 20.0),
            timed("apet-mpc", false, 5.0, 5.0),
        ]));
        assert!(table.contains("| 10.00 | 5.00 | 50 % |"), "{table}");
        // Without periodic MPC there is nothing to compare.
        let alone = time_ratio_sentence(&made_up(vec![timed("apet-mpc", false, 5.0, 5.0)]));
        assert!(alone.starts_with("No APET-MPC run"), "{alone}");
    }

    #[test]
    fn the_per_solve_sentence_names_the_runs_above_the_target() {
        let timed = |controller: &str, p99: f64, iterations: u32, interior_point: usize| {
            let mut r = run(controller, "default", 1.0, 0.5);
            r.timings.solve_us_p99 = p99;
            r.active_set_iterations_max = iterations;
            r.interior_point_solves = interior_point;
            r
        };
        let text = per_solve_sentence(&made_up(vec![
            timed("mpc", 40.0, 12, 0),
            timed("apet-mpc", 150.0, 30, 1),
            timed("rbf-apet-mpc", 210.0, 66, 2),
        ]));
        assert!(
            text.contains("at most 150 us in 2 of 3 runs, whose solves took at most 30"),
            "{text}"
        );
        assert!(
            text.contains("above it: line rbf-apet-mpc default (210.0 us, up to 66 iterations)."),
            "{text}"
        );
        assert!(
            text.contains(" 3 solves of the reproduction fell through"),
            "{text}"
        );
        let all = per_solve_sentence(&made_up(vec![timed("mpc", 40.0, 12, 0)]));
        assert!(
            all.contains(
                "in 1 of 1 runs, whose solves took at most 12 active-set iterations each."
            ),
            "{all}"
        );
    }

    #[test]
    fn the_horizon_sentence_follows_the_fraction_at_the_floor() {
        let fixed = horizon_sentence(&made_up(vec![
            run("apet-mpc", "default", 2.0, 0.9),
            run("apet-mpc", "floor_5", 3.0, 0.9),
        ]));
        assert!(
            fixed.contains("Most steps follow a plan made at the floor"),
            "{fixed}"
        );
        assert!(fixed.contains("90 %"), "{fixed}");
        assert!(fixed.contains("IAE 2.0000 -> 3.0000 (+50.0 %)"), "{fixed}");
        let adapts = horizon_sentence(&made_up(vec![run("apet-mpc", "default", 2.0, 0.2)]));
        assert!(adapts.contains("The horizon adapts"), "{adapts}");
        assert!(!adapts.contains("Lowering"), "{adapts}");
    }

    #[test]
    fn the_nominal_observer_verdict_follows_the_iae() {
        let runs = |rbf_iae| {
            made_up(vec![
                run("mpc", "default", 10.0, 0.0),
                run("apet-mpc", "default", 10.5, 0.9),
                run("rbf-apet-mpc", "default", rbf_iae, 0.9),
            ])
        };
        let below = nominal_observer_section(&runs(9.0));
        assert!(below.contains("-10.0 %), below periodic MPC's"), "{below}");
        let above = nominal_observer_section(&runs(11.0));
        assert!(
            above.contains("+10.0 %), not below periodic MPC's"),
            "{above}"
        );
    }

    #[test]
    fn the_inconsistencies_are_computed_from_the_paper_tables() {
        let text = inconsistencies_section();
        // (67.2070 - 47.5305) / 47.5305 = +41.40 %, (7.0501 - 47.5305) / 47.5305 = -85.17 %,
        // (8.3118 - 48.1824) / 48.1824 = -82.75 %.
        assert!(text.contains("+41.40 % and -85.17 %"), "{text}");
        assert!(text.contains("-82.75 %"), "{text}");
    }
}
