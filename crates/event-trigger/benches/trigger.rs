//! Overhead of APET-MPC per control step when the trigger does not fire (deviation check and
//! stored-plan lookup), against a planner that returns a fixed 20-step plan instantly.

use criterion::{Criterion, criterion_group, criterion_main};
use event_trigger::{ApetConfig, TerminalRegion, apet_mpc};
use std::hint::black_box;
use std::time::Duration;
use tracking_core::{
    Command, ControlContext, Controller, DynError, InputBounds, Plan, PlanRequest, PlanStatus,
    Planner, Pose, ReferenceSample, Window,
};

struct StraightPlanner;

impl Planner for StraightPlanner {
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
                .map(|i| Pose::new(pose.x + 0.5 * i as f64, pose.y, pose.yaw))
                .collect(),
            cost: 1.0,
            status: PlanStatus::Solved,
            method: tracking_core::SolveMethod::Direct,
            solve_time: Duration::ZERO,
        })
    }
}

fn bench_step(c: &mut Criterion) {
    let reference: Vec<ReferenceSample> = (0..60)
        .map(|s| ReferenceSample {
            t: s as f64 * 0.1,
            pose: Pose::new(0.5 * s as f64, 0.0, 0.0),
            command: Command::new(5.0, 0.0),
            curvature: 0.0,
        })
        .collect();
    let terminal = TerminalRegion {
        weight: [0.5; 3],
        radius: 0.05,
    };
    let mut apet =
        apet_mpc(StraightPlanner, ApetConfig::default(), terminal, 0).expect("valid config");
    let start = vec![vec![0.0, 0.0, 0.0]];
    fn context<'a>(
        step: usize,
        outputs: &'a [Vec<f64>],
        reference: &'a [ReferenceSample],
    ) -> ControlContext<'a> {
        ControlContext {
            step,
            t: 0.1 * step as f64,
            window: Window {
                outputs,
                inputs: &[],
            },
            reference: &reference[step..],
            disturbance: None,
            previous_command: Command::new(5.0, 0.0),
        }
    }
    apet.control(&context(0, &start, &reference));
    // Step 5 of the plan, on the prediction: checked against the threshold, not fired.
    let on_plan = vec![vec![2.5, 0.0, 0.0]];
    c.bench_function("apet_step_without_solve", |b| {
        b.iter(|| black_box(apet.control(black_box(&context(5, &on_plan, &reference)))))
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(500))
        .sample_size(20);
    targets = bench_step
}
criterion_main!(benches);
