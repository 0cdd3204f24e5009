//! Import cost of a 10-minute recording at 50 Hz with two topics (Odometry and
//! AckermannDriveStamped, zstd chunks, as rosbag2 writes them), generated in memory; and of the
//! same drive as a logger's CSV.

use criterion::{Criterion, criterion_group, criterion_main};
use recording::synthetic::{CircleDrive, circle_bag, circle_csv};
use recording::{
    BagCompression, BagImportConfig, ColumnMapping, MessageType, ResampleConfig, TwistAngular,
    import_csv, import_mcap,
};
use std::hint::black_box;

fn ten_minutes() -> CircleDrive {
    CircleDrive {
        duration: 600.0,
        pose_rate_hz: 50.0,
        command_rate_hz: 50.0,
        ..CircleDrive::default()
    }
}

fn bench_import(c: &mut Criterion) {
    let drive = ten_minutes();
    let bag = circle_bag(
        &drive,
        MessageType::Odometry,
        MessageType::AckermannDriveStamped,
        TwistAngular::SteeringAngle,
        BagCompression::Zstd,
    )
    .expect("bag");
    let mut group = c.benchmark_group("import_10min_50hz_2topics");
    group.sample_size(10);
    for dt in [0.1, 0.02] {
        let config = BagImportConfig {
            resample: ResampleConfig {
                dt,
                max_gap_steps: 5,
            },
            ..BagImportConfig::new("/odom", "/cmd")
        };
        group.bench_function(format!("mcap_zstd_dt_{dt}"), |b| {
            b.iter(|| import_mcap(black_box(&bag), &config).expect("import"))
        });
    }
    let csv = circle_csv(&drive);
    let mapping = ColumnMapping::parse("t=stamp,x=pos_x,y=pos_y,yaw=heading,v=speed,delta=steer")
        .expect("mapping");
    let grid = ResampleConfig::default();
    group.bench_function("csv_dt_0.1", |b| {
        b.iter(|| import_csv(black_box(csv.as_bytes()), &mapping, &grid).expect("import"))
    });
    group.finish();
    eprintln!(
        "bag: {} bytes, {} messages; csv: {} bytes",
        bag.len(),
        2 * (600 * 50 + 1),
        csv.len()
    );
}

criterion_group!(benches, bench_import);
criterion_main!(benches);
