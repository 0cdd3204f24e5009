//! What a user pays for one closed-loop run: the paper's 30 s scenario (301 control steps) on
//! the `car` preset with the committed control model, per controller.

use criterion::{Criterion, criterion_group, criterion_main};
use std::sync::Arc;
use std::time::Duration;
use tracking::koopman_edmd::KoopmanModel;
use tracking::{ControllerKind, Scenario, run_scenario};
use tracking_core::LiftedModel;

fn scenario(name: &str) -> Scenario {
    let path = format!(
        "{}/../../fixtures/scenarios/{name}.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    Scenario::from_file(std::path::Path::new(&path)).expect("shipped scenario")
}

fn closed_loop(c: &mut Criterion) {
    let bytes = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../fixtures/models/control_car.bin"
    ))
    .expect("committed control model");
    let model: Arc<dyn LiftedModel> =
        Arc::new(KoopmanModel::from_bytes(&bytes).expect("valid model file"));
    let mut group = c.benchmark_group("closed_loop_30s");
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(5));
    for (name, kind) in [
        ("double_shift", ControllerKind::by_name("mpc").unwrap()),
        ("double_shift", ControllerKind::by_name("apet-mpc").unwrap()),
        (
            "double_shift_disturbed",
            ControllerKind::by_name("rbf-apet-mpc").unwrap(),
        ),
    ] {
        let scenario = scenario(name);
        group.bench_function(format!("{name}/{}", kind.name()), |b| {
            b.iter(|| {
                run_scenario(&scenario, kind, &scenario.controller, Arc::clone(&model))
                    .expect("scenario runs")
            });
        });
    }
    group.finish();
}

criterion_group!(benches, closed_loop);
criterion_main!(benches);
