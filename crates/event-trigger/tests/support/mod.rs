//! A straight-road set-up shared by the tests and the bench of `event-trigger`: the step
//! length, the paper's terminal region, the straight reference, and a planner that knows the
//! true path.

use event_trigger::TerminalRegion;
use std::time::Duration;
use tracking_core::{
    Command, DynError, InputBounds, Plan, PlanRequest, PlanStatus, Planner, Pose, ReferenceSample,
};

/// Distance travelled per control step, m (5 m/s at 0.1 s).
pub const STEP_LENGTH: f64 = 0.5;

/// The paper's terminal region: `P = diag(0.5, 0.5, 0.5)`, `lambda = 0.05`.
pub const TERMINAL: TerminalRegion = TerminalRegion {
    weight: [0.5; 3],
    radius: 0.05,
};

/// The straight reference `y = 0` along +x at `STEP_LENGTH` per step, from step `k` on.
pub fn reference_from(k: usize, samples: usize) -> Vec<ReferenceSample> {
    (k..k + samples)
        .map(|s| ReferenceSample {
            t: s as f64 * 0.1,
            pose: Pose::new(s as f64 * STEP_LENGTH, 0.0, 0.0),
            command: Command::new(5.0, 0.0),
            curvature: 0.0,
        })
        .collect()
}

/// A planner that knows the true path: its 20-step plan predicts the reference `y = 0`
/// straight on from the measured `x`, whatever noise the measured `y` and yaw carry, and is
/// returned at once.
pub struct TruthPlanner;

impl Planner for TruthPlanner {
    fn max_horizon(&self) -> usize {
        20
    }
    fn bounds(&self) -> InputBounds {
        InputBounds::default()
    }
    fn plan(&mut self, request: &PlanRequest<'_>) -> Result<Plan, DynError> {
        let pose = request
            .window
            .current()
            .and_then(Pose::from_slice)
            .ok_or("no pose")?;
        Ok(Plan {
            commands: vec![Command::new(5.0, 0.0); request.horizon],
            predicted: (1..=request.horizon)
                .map(|i| Pose::new(pose.x + i as f64 * STEP_LENGTH, 0.0, 0.0))
                .collect(),
            cost: 1.0,
            status: PlanStatus::Solved,
            method: tracking_core::SolveMethod::Direct,
            solve_time: Duration::ZERO,
        })
    }
}
