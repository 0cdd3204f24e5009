//! Checks of Section 4.3 on a trigger log: how often the optimal cost decreases from one
//! trigger to the next, the claim `V(k_{j+1}) < V(k_j)` of eq. (50).

use crate::controller::TriggerRecord;
use serde::{Deserialize, Serialize};

/// Counts of consecutive successful solves whose optimal cost fell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct CostDecrease {
    /// Pairs `(V(k_j), V(k_{j+1}))` of consecutive successful solves.
    pub pairs: usize,
    /// Pairs with `V(k_{j+1}) < V(k_j)`.
    pub decreases: usize,
}

impl CostDecrease {
    /// `decreases / pairs`, or `None` without a pair.
    pub fn fraction(&self) -> Option<f64> {
        (self.pairs > 0).then(|| self.decreases as f64 / self.pairs as f64)
    }
}

/// How often eq. (50) held over a trigger log: failed solves are skipped, each successful
/// solve's cost is compared with the previous successful one.
pub fn cost_decrease(records: &[TriggerRecord]) -> CostDecrease {
    let costs: Vec<f64> = records
        .iter()
        .filter(|r| r.outcome.is_ok())
        .filter_map(|r| r.cost)
        .collect();
    let mut count = CostDecrease::default();
    for pair in costs.windows(2) {
        count.pairs += 1;
        if pair[1] < pair[0] {
            count.decreases += 1;
        }
    }
    count
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;
    use tracking_core::{PlanStatus, SolveReason};

    fn record(cost: Option<f64>, ok: bool) -> TriggerRecord {
        TriggerRecord {
            step: 0,
            t: 0.0,
            reason: SolveReason::Threshold,
            interval: None,
            deviation: None,
            threshold: None,
            n_hat: None,
            horizon: 10,
            outcome: if ok {
                Ok(PlanStatus::Solved)
            } else {
                Err(tracking_core::SolveFailure::EmptyPlan)
            },
            cost,
            method: tracking_core::SolveMethod::Direct,
            solve_time: Duration::ZERO,
        }
    }

    #[test]
    fn counts_decreases_between_successful_solves() {
        let log = [
            record(Some(5.0), true),
            record(Some(4.0), true),
            record(None, false),
            record(Some(4.5), true),
            record(Some(1.0), true),
        ];
        // Pairs (5, 4), (4, 4.5), (4.5, 1): two decreases.
        let count = cost_decrease(&log);
        assert_eq!(
            count,
            CostDecrease {
                pairs: 3,
                decreases: 2
            }
        );
        assert_eq!(count.fraction(), Some(2.0 / 3.0));
        assert_eq!(cost_decrease(&log[..1]).fraction(), None);
    }
}
