//! Cost per control step of the observer: one projected NLMS update plus one estimate, for the
//! paper's 2-D grid (10 neurons) and a 4-D stacked input (82 neurons).

use criterion::{Criterion, criterion_group, criterion_main};
use rbf_observer::{FeatureMap, RbfObserver, RbfObserverConfig};
use std::hint::black_box;
use std::time::Duration;

fn bench_update(c: &mut Criterion) {
    let stacked = RbfObserverConfig {
        feature_map: FeatureMap::Stacked(vec![
            FeatureMap::default(),
            FeatureMap::Heading { radius: 0.5 },
        ]),
        ..RbfObserverConfig::default()
    };
    for (name, config, xi) in [
        (
            "update_and_estimate_10_neurons",
            RbfObserverConfig::default(),
            vec![0.1, -0.2],
        ),
        (
            "update_and_estimate_82_neurons",
            stacked,
            vec![0.1, -0.2, 0.4, 0.3],
        ),
    ] {
        let mut observer = RbfObserver::new(config).expect("valid config");
        let residual = [0.03, -0.02, 0.005];
        c.bench_function(name, |b| {
            b.iter(|| {
                observer
                    .try_update(black_box(&xi), black_box(&residual))
                    .expect("valid input");
                black_box(observer.try_estimate(black_box(&xi)).expect("valid input"))
            })
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(500))
        .sample_size(20);
    targets = bench_update
}
criterion_main!(benches);
