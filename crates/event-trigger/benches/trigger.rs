//! Overhead of APET-MPC per control step when the trigger does not fire (deviation check and
//! stored-plan lookup), against a planner that returns a fixed 20-step plan instantly.

use criterion::{Criterion, criterion_group, criterion_main};
use event_trigger::{ApetConfig, apet_mpc};
use std::hint::black_box;
use std::time::Duration;
use tracking_core::{Command, ControlContext, Controller, ReferenceSample, Window};

#[path = "../tests/support/mod.rs"]
mod support;
use support::{TERMINAL, TruthPlanner, reference_from};

fn bench_step(c: &mut Criterion) {
    let reference = reference_from(0, 60);
    let mut apet =
        apet_mpc(TruthPlanner, ApetConfig::default(), TERMINAL, 0).expect("valid config");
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
