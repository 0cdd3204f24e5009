//! The jittered recording of `experiments::own_robot` read back through the import: one run
//! per drive, the commands as recorded (to the float32 of the Ackermann message), and the
//! poses on the grid close to the generated drives.

use experiments::own_robot::{OwnRobotConfig, import_config, record_bag};
use tracking::vehicle_sim::generate;

#[test]
fn the_recorded_bag_imports_back_to_the_generated_drives() {
    let config = OwnRobotConfig {
        training_runs: 2,
        held_out_runs: 1,
        duration: 10.0,
        ..OwnRobotConfig::default()
    };
    let clean = generate(&config.data_config()).expect("drives");
    let bag = record_bag(&clean, &config).expect("bag");
    let imported = tracking::recording::import_mcap(&bag, &import_config(&config)).expect("import");
    let runs = &imported.dataset.runs;
    assert_eq!(runs.len(), 3, "{}", imported.report);
    let mut worst_position: f64 = 0.0;
    let mut worst_yaw: f64 = 0.0;
    for (run, generated) in runs.iter().zip(&clean.runs) {
        assert!((run.dt - 0.1).abs() < 1e-12);
        // The grid starts at the first pose and ends at the last command: at most one step
        // fewer than generated.
        let steps = run.inputs.len();
        assert!(
            steps + 1 >= generated.inputs.len() && steps <= generated.inputs.len(),
            "{steps} steps of {}",
            generated.inputs.len()
        );
        for (k, (got, sent)) in run.inputs.iter().zip(&generated.inputs).enumerate() {
            for (a, b) in got.iter().zip(sent) {
                // Ackermann fields are float32: 2^-24 relative.
                assert!(
                    (a - b).abs() <= 1e-6 * b.abs().max(1.0),
                    "step {k}: {got:?} vs {sent:?}"
                );
            }
        }
        for (got, sent) in run.outputs.iter().zip(&generated.outputs) {
            worst_position = worst_position.max((got[0] - sent[0]).hypot(got[1] - sent[1]));
            worst_yaw = worst_yaw.max((got[2] - sent[2]).abs());
        }
    }
    println!("worst differences: position {worst_position:.2e} m, yaw {worst_yaw:.2e} rad");
    // Each command change lands up to 2 ms early or late, and each pose is interpolated
    // between 50 Hz samples: at 1.5 m/s, 2 ms of a speed step moves the robot by at most
    // 3 mm, and the steering timing turns the heading by a fraction of a milliradian per
    // change. 5 cm and 0.01 rad over 10 s bound both with room, and are far below what the
    // drives move (15 m and radians).
    assert!(worst_position < 0.05, "{worst_position}");
    assert!(worst_yaw < 0.01, "{worst_yaw}");
}
