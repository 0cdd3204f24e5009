//! Closed-loop metrics of a run log: IAE and ITAE (eq. 52), RMS and peak errors, solve counts
//! and times, and the observer's accuracy.

use crate::runner::RunLog;
use serde::Serialize;
use tracking_core::SolveMethod;

/// The time from which the observer's accuracy is scored, s: the paper's estimates settle
/// within about 2 s, so the start's transient is left out.
pub const ACCURACY_SCORED_FROM: f64 = 2.0;

/// Metrics of one run. Integrals use the trapezoid rule over the control samples.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunMetrics {
    /// IAE of the lateral (cross-track) error, m s: eq. (52a) with `e_x` the lateral error.
    pub iae: f64,
    /// ITAE of the lateral error, m s^2: eq. (52b).
    pub itae: f64,
    /// IAE of the position-error norm (distance to the reference point), m s.
    pub iae_position: f64,
    /// ITAE of the position-error norm, m s^2.
    pub itae_position: f64,
    /// RMS lateral error over the run, m.
    pub rms_lateral: f64,
    /// Largest lateral error magnitude after the first 10 s, m (the transient excluded).
    pub peak_lateral_after_10s: f64,
    /// RMS heading error, rad.
    pub rms_heading: f64,
    /// Number of optimisation solves (triggers).
    pub solves: usize,
    /// Number of control steps.
    pub steps: usize,
    /// Solves that failed and fell back.
    pub failed_solves: usize,
    /// Median solve time, us.
    pub solve_us_median: f64,
    /// 99th percentile of the solve time, us.
    pub solve_us_p99: f64,
    /// Largest solve time, us.
    pub solve_us_max: f64,
    /// Sum of the solve times over the run, ms: the computation the paper's claim is about.
    pub solve_ms_total: f64,
    /// Sum of the control-step times over the run, ms: trigger, lifting, observer, QP and
    /// compensation, every step ([`StepRecord::step_us`](crate::runner::StepRecord::step_us)).
    pub controller_ms_total: f64,
    /// Largest control-step time, us.
    pub step_us_max: f64,
    /// Median active-set iterations over the solves the active-set method finished (0 when
    /// there were none): with [`Self::active_set_iterations_max`], what the solve times are
    /// made of.
    pub active_set_iterations_median: f64,
    /// Most active-set iterations of one solve (0 when there were none); a bounded solve's
    /// limit below it stops that solve.
    pub active_set_iterations_max: u32,
    /// Solves that the interior-point fallback finished.
    pub interior_point_solves: usize,
    /// `1 - ||d - d_hat|| / ||d||` over the run after [`ACCURACY_SCORED_FROM`] (stacked over steps and the three
    /// channels), when an observer ran and the disturbance was not zero.
    pub observer_accuracy: Option<f64>,
    /// The same accuracy against the disturbance's output-equivalent effect
    /// ([`StepRecord::d_equivalent`](crate::runner::StepRecord::d_equivalent)): what an
    /// estimate of a lumped disturbance on the model's outputs should converge to when the
    /// disturbance acts through the dynamics. Equal to `observer_accuracy` (to rounding) for a
    /// disturbance that moves only the pose.
    pub observer_accuracy_equivalent: Option<f64>,
}

/// Trapezoid integral of `values` sampled every `dt`.
fn trapezoid(values: impl Iterator<Item = f64>, dt: f64) -> f64 {
    let mut total = 0.0;
    let mut previous: Option<f64> = None;
    for value in values {
        if let Some(last) = previous {
            total += 0.5 * (last + value) * dt;
        }
        previous = Some(value);
    }
    total
}

/// The `q`-quantile (0..=1) of `values` by linear interpolation; 0 for an empty slice.
pub fn quantile(values: &[f64], q: f64) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let position = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let low = position.floor() as usize;
    let high = position.ceil() as usize;
    let weight = position - low as f64;
    sorted[low] * (1.0 - weight) + sorted[high] * weight
}

impl RunMetrics {
    /// Computes the metrics of a run log.
    pub fn from_log(log: &RunLog) -> Self {
        let dt = log.control_dt;
        let records = &log.records;
        let steps = records.len();
        let lateral = records.iter().map(|r| r.lateral_error.abs());
        let iae = trapezoid(lateral, dt);
        let itae = trapezoid(records.iter().map(|r| r.t * r.lateral_error.abs()), dt);
        let iae_position = trapezoid(records.iter().map(|r| r.position_error), dt);
        let itae_position = trapezoid(records.iter().map(|r| r.t * r.position_error), dt);
        let mean_square = |f: &dyn Fn(&crate::runner::StepRecord) -> f64| {
            if steps == 0 {
                0.0
            } else {
                (records.iter().map(|r| f(r).powi(2)).sum::<f64>() / steps as f64).sqrt()
            }
        };
        let rms_lateral = mean_square(&|r| r.lateral_error);
        let rms_heading = mean_square(&|r| r.heading_error);
        let peak_lateral_after_10s = records
            .iter()
            .filter(|r| r.t >= 10.0 - 1e-9)
            .map(|r| r.lateral_error.abs())
            .fold(0.0, f64::max);
        let solve_times: Vec<f64> = records
            .iter()
            .filter(|r| r.solved)
            .map(|r| r.solve_us)
            .collect();
        let active_set_iterations: Vec<u32> = records
            .iter()
            .filter_map(|r| match r.method {
                Some(SolveMethod::ActiveSet { iterations }) => Some(iterations),
                _ => None,
            })
            .collect();
        let iterations_as_reals: Vec<f64> = active_set_iterations
            .iter()
            .map(|&i| f64::from(i))
            .collect();
        let scored = || {
            records
                .iter()
                .filter(|r| r.t >= ACCURACY_SCORED_FROM - 1e-9)
        };
        let (truth, estimate): (Vec<[f64; 3]>, Vec<[f64; 3]>) = scored()
            .filter_map(|r| r.d_hat.map(|d_hat| (r.d_true, d_hat)))
            .unzip();
        let equivalent: Vec<[f64; 3]> = scored()
            .filter(|r| r.d_hat.is_some())
            .map(|r| r.d_equivalent)
            .collect();
        Self {
            iae,
            itae,
            iae_position,
            itae_position,
            rms_lateral,
            peak_lateral_after_10s,
            rms_heading,
            solves: solve_times.len(),
            steps,
            failed_solves: records.iter().filter(|r| r.solve_failed).count(),
            solve_us_median: quantile(&solve_times, 0.5),
            solve_us_p99: quantile(&solve_times, 0.99),
            solve_us_max: solve_times.iter().copied().fold(0.0, f64::max),
            solve_ms_total: solve_times.iter().sum::<f64>() / 1e3,
            controller_ms_total: records.iter().map(|r| r.step_us).sum::<f64>() / 1e3,
            step_us_max: records.iter().map(|r| r.step_us).fold(0.0, f64::max),
            active_set_iterations_median: quantile(&iterations_as_reals, 0.5),
            active_set_iterations_max: active_set_iterations.iter().copied().max().unwrap_or(0),
            interior_point_solves: records
                .iter()
                .filter(|r| matches!(r.method, Some(SolveMethod::InteriorPoint { .. })))
                .count(),
            observer_accuracy: rbf_observer::observer_accuracy(&truth, &estimate).ok(),
            observer_accuracy_equivalent: rbf_observer::observer_accuracy(&equivalent, &estimate)
                .ok(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trapezoid_integrates_a_line_exactly() {
        // Integral of t over [0, 3] sampled every 0.5 s is 4.5.
        let values = (0..=6).map(|k| k as f64 * 0.5);
        assert!((trapezoid(values, 0.5) - 4.5).abs() < 1e-12);
    }

    /// A record at step `k` with the given solve and step times (zero poses and errors).
    fn record(step: usize, solve_us: Option<f64>, step_us: f64) -> crate::runner::StepRecord {
        use tracking_core::{Command, Pose};
        crate::runner::StepRecord {
            step,
            t: step as f64 * 0.1,
            pose: Pose::default(),
            measured: Pose::default(),
            reference: Pose::default(),
            reference_command: Command::new(0.0, 0.0),
            lateral_error: 0.0,
            heading_error: 0.0,
            position_error: 0.0,
            command: Command::new(0.0, 0.0),
            solved: solve_us.is_some(),
            reason: None,
            solve_failed: false,
            method: None,
            horizon: 0,
            solve_us: solve_us.unwrap_or(0.0),
            step_us,
            cost: None,
            fallback: None,
            d_hat: None,
            d_true: [0.0; 3],
            d_equivalent: [0.0; 3],
        }
    }

    #[test]
    fn time_totals_sum_the_solves_and_every_step() {
        let log = RunLog {
            controller: "x".to_owned(),
            control_dt: 0.1,
            records: vec![
                record(0, Some(300.0), 320.0),
                record(1, None, 2.0),
                record(2, Some(100.0), 130.0),
                record(3, None, 4.0),
            ],
            events: Vec::new(),
        };
        let metrics = RunMetrics::from_log(&log);
        assert_eq!(metrics.solves, 2);
        assert!((metrics.solve_ms_total - 0.4).abs() < 1e-12);
        assert!((metrics.controller_ms_total - 0.456).abs() < 1e-12);
        assert!((metrics.step_us_max - 320.0).abs() < 1e-12);
        assert!((metrics.solve_us_max - 300.0).abs() < 1e-12);
        assert!((metrics.solve_us_median - 200.0).abs() < 1e-12);
    }

    #[test]
    fn solve_methods_are_counted_by_kind() {
        let with = |step: usize, method: Option<SolveMethod>| crate::runner::StepRecord {
            method,
            ..record(step, method.map(|_| 10.0), 12.0)
        };
        let log = RunLog {
            controller: "x".to_owned(),
            control_dt: 0.1,
            records: vec![
                with(0, Some(SolveMethod::ActiveSet { iterations: 7 })),
                with(1, Some(SolveMethod::Direct)),
                with(2, Some(SolveMethod::InteriorPoint { iterations: 12 })),
                with(3, None),
                with(4, Some(SolveMethod::ActiveSet { iterations: 2 })),
                with(5, Some(SolveMethod::ActiveSet { iterations: 3 })),
            ],
            events: Vec::new(),
        };
        let metrics = RunMetrics::from_log(&log);
        // Active-set solves 7, 2 and 3: median 3, most 7; the interior-point solve's 12
        // iterations are not active-set iterations.
        assert_eq!(metrics.active_set_iterations_max, 7);
        assert!((metrics.active_set_iterations_median - 3.0).abs() < 1e-12);
        assert_eq!(metrics.interior_point_solves, 1);
        assert_eq!(metrics.solves, 5);
    }

    #[test]
    fn quantile_interpolates() {
        assert!((quantile(&[4.0, 1.0, 3.0, 2.0], 0.5) - 2.5).abs() < 1e-12);
        assert!((quantile(&[4.0, 1.0, 3.0, 2.0], 1.0) - 4.0).abs() < 1e-12);
        assert_eq!(quantile(&[], 0.5), 0.0);
    }
}
