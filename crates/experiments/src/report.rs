//! `REPORT.md`, built from a [`Reproduction`] and its [`Summary`] section by section: every
//! paper table beside ours, and the console summary. A sentence that states a measured fact is
//! computed from the results; the few that are not yet are marked `Not computed` in the code.

use crate::evaluation::{ModelComparison, ModelScores};
use crate::reproduce::Reproduction;
use crate::summary::{RunSummary, Summary};
use std::fmt::Write as _;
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
    "- The trigger: the paper gives neither L_f nor epsilon_bar of eq. (37), and a fixed metric threshold either fires on sensor noise alone or misses what matters; our default normalises the lateral and heading deviation by the covariance measurement noise alone would give it (the noise estimated online) and compares it with a chi-square quantile, one setting for every scenario (see the event-trigger crate's README). The `paper_literal` runs take the paper's eq. (37) with the Euclidean deviation, sigma = 4 and floor 5, and still keep this project's L_f = 1, epsilon_bar = 2e-5, command-rate bounds, soft terminal set and horizon regrowth (remaining differences, not yet run literally).",
    "- The observer: the paper does not give its network input or weight update; ours (tracking errors as input, a bias neuron, normalised gradient with projection) are in the rbf-observer crate's README. By default its estimate is carried in the prediction rather than subtracted from the input through (C B)^+ (eq. 41); the paper's eq. (41) is run as `paper_eq41`, with the singular values of C B it inverts, in its own section above.",
    "- Stability (eq. 50): the cost fell between consecutive solves only in the fraction of cases shown above; the linear model is not the plant, so the paper's monotonic-decrease argument does not carry over, and the terminal set guarantees nothing on the real plant.",
];

/// `REPORT.md`: the sections in order.
pub fn markdown(reproduction: &Reproduction, summary: &Summary) -> String {
    let mut out = header_section(reproduction);
    out.push_str(&table1_section(reproduction, summary));
    out.push_str(&control_model_section(reproduction));
    out.push_str(&trigger_counts_section(summary));
    for (number, scenario, label) in [
        (2, "line", "straight line"),
        (3, "double_shift", "double shift"),
    ] {
        out.push_str(&tracking_section(summary, number, scenario, label));
    }
    out.push_str(&observer_section(summary));
    out.push_str(&compensation_section(reproduction, summary));
    out.push_str(&horizon_section(summary));
    out.push_str(&nominal_observer_section(summary));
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
         was computed by that run; `summary.json` holds the same numbers. The plant is this \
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
        "Models fitted on {} runs x {} s at {} s from rest with random commands (the paper's \
         protocol), scored on {} fresh runs {starts}. Horizons in data steps. \"ours\" is this \
         project's lifting; \"paper class\" is the paper's (`fixtures/liftings/paper.toml`: \
         state, constant, thin-plate RBFs of the yaw, raw inputs) fitted on the same data; local \
         linearization \"at x0\" is linearised once at each run's initial state and first \
         command, as the paper does, and \"per start\" at every prediction start.\n",
        data.train.runs,
        data.train.duration,
        data.train.dt,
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
            for settings in ["default", "paper_literal", "paper_eq41", "floor_5"] {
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
                        |r| (format!("{:.2}", r.solve_ms_total), time_ratio(r, mpc)),
                    )
                };
                let (apet_ms, apet_ratio) = times(apet);
                let (rbf_ms, rbf_ratio) = times(rbf);
                let _ = writeln!(
                    out,
                    "| {scenario} | {disturbed} | {settings} | {} | {apet_n} | {apet_r} | {paper_mpc} / {paper_apet} | {:.2} % | {rbf_n} | {rbf_r} | {:.2} | {apet_ms} | {apet_ratio} | {rbf_ms} | {rbf_ratio} |",
                    mpc.solves,
                    100.0 * (1.0 - paper_apet as f64 / paper_mpc as f64),
                    mpc.solve_ms_total,
                );
            }
        }
    }
    let _ = writeln!(
        out,
        "\nSettings: `default` this project's trigger; `paper_literal` the paper's sigma = 4, floor 5 \
         and Euclidean deviation; `paper_eq41` the paper's RBF-APET-MPC, the estimate subtracted \
         from the input through (C B)^+ (eq. 41); `floor_5` the default with only the horizon \
         floor lowered to 5. Solve time: the sum of the planner's solve times over the run \
         (machine dependent, measured in this reproduction's run); time ratio: the \
         event-triggered controller's total over periodic MPC's."
    );
    let _ = writeln!(out, "\n{}", time_ratio_sentence(summary));
    out
}

/// The issue-11 targets of APET-MPC's total solve time against periodic MPC's: at most this
/// fraction on a nominal run.
pub const NOMINAL_TIME_RATIO_TARGET: f64 = 0.4;
/// ... and on a disturbed run.
pub const DISTURBED_TIME_RATIO_TARGET: f64 = 0.6;

/// `run`'s total solve time as a percentage of `mpc`'s, or `-` when periodic MPC took no time.
fn time_ratio(run: &RunSummary, mpc: &RunSummary) -> String {
    if mpc.solve_ms_total > 0.0 {
        format!("{:.0} %", 100.0 * run.solve_ms_total / mpc.solve_ms_total)
    } else {
        "-".to_owned()
    }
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
        if mpc.solve_ms_total <= 0.0 {
            continue;
        }
        let ratio = run.solve_ms_total / mpc.solve_ms_total;
        let target = if run.disturbed {
            DISTURBED_TIME_RATIO_TARGET
        } else {
            NOMINAL_TIME_RATIO_TARGET
        };
        let label = format!(
            "{}{}",
            run.scenario,
            if run.disturbed { " (disturbed)" } else { "" }
        );
        let controller_ratio = if mpc.controller_ms_total > 0.0 {
            format!(
                "; controller time {:.0} %",
                100.0 * run.controller_ms_total / mpc.controller_ms_total
            )
        } else {
            String::new()
        };
        parts.push(format!(
            "{label} {:.0} % ({:.2} ms against {:.2} ms{controller_ratio})",
            100.0 * ratio,
            run.solve_ms_total,
            mpc.solve_ms_total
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
        "| controller | settings | disturbed | IAE | ITAE | IAE vs MPC | IAE of position error | solves | solve time, ms | controller time, ms | solve median, us | solve p99, us | solve max, us | step max, us | observer accuracy | cost fell between solves (eq. 50) | failed solves |\n|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    );
    for run in summary.runs.iter().filter(|r| r.scenario == scenario) {
        let mpc = get(summary, scenario, run.disturbed, "mpc", "default");
        let _ = writeln!(
            out,
            "| {} | {} | {} | {:.4} | {:.4} | {} | {:.3} | {} | {:.2} | {:.2} | {:.0} | {:.0} | {:.0} | {:.0} | {} | {} | {} |",
            run.controller,
            run.settings,
            run.disturbed,
            run.iae,
            run.itae,
            mpc.map_or_else(|| "-".to_owned(), |m| percent_change(run.iae, m.iae)),
            run.iae_position,
            run.solves,
            run.solve_ms_total,
            run.controller_ms_total,
            run.solve_us_median,
            run.solve_us_p99,
            run.solve_us_max,
            run.step_us_max,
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
        "Accuracy = 1 - ||d - d_hat|| / ||d|| over the run after 2 s, stacked over the three \
         channels, where d is the simulator's true effect of the disturbance over each control \
         step and d_hat the estimate the controller used for that step (so the one-step delay of \
         any residual-based observer counts against it).\n"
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
                "{}{}: IAE {:.4} -> {:.4} ({}), solves {} -> {}",
                run.scenario,
                if run.disturbed { " disturbed" } else { "" },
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
            " Lowering only the floor from {} to 5 measured: {}.",
            defaults[0].horizon.floor,
            comparisons.join("; ")
        )
    };
    if mean_at_floor > 0.5 {
        format!(
            "The horizon is effectively fixed at the floor: the default APET-MPC runs follow a plan \
             made at the floor in {:.0} % of their steps on average.{measured}",
            100.0 * mean_at_floor
        )
    } else {
        format!(
            "The horizon adapts: the default APET-MPC runs follow a plan made at the floor in only \
             {:.0} % of their steps on average.{measured}",
            100.0 * mean_at_floor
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
            let verdict = if rbf.iae < mpc.iae {
                "below periodic MPC's: the observer absorbs model error"
            } else {
                "not below periodic MPC's"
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
        "\ninput-response error over 2 s, % (||d_pred - d_true|| / ||d_true||)\n"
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
            run.solve_ms_total,
            run.solve_us_p99,
            run.solve_us_max,
            run.controller_ms_total,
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
            solve_us_median: 1.0,
            solve_us_p99: 1.0,
            solve_us_max: 1.0,
            solve_ms_total: 1.0,
            controller_ms_total: 1.0,
            step_us_max: 1.0,
            observer_accuracy: None,
            cost_decrease_fraction: None,
            failed_solves: 0,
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
        }
    }

    #[test]
    fn the_time_ratio_sentence_follows_the_totals_and_the_targets() {
        let timed = |controller: &str, disturbed: bool, solve_ms: f64, controller_ms: f64| {
            let mut r = run(controller, "default", 1.0, 0.5);
            r.disturbed = disturbed;
            r.solve_ms_total = solve_ms;
            r.controller_ms_total = controller_ms;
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
    fn the_horizon_sentence_follows_the_fraction_at_the_floor() {
        let fixed = horizon_sentence(&made_up(vec![
            run("apet-mpc", "default", 2.0, 0.9),
            run("apet-mpc", "floor_5", 3.0, 0.9),
        ]));
        assert!(fixed.contains("effectively fixed at the floor"), "{fixed}");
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
