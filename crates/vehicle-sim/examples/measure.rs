//! Prints the numbers quoted in the crate's README: integration accuracy from rest, the cost of
//! generating the paper's data set, how often the car's actuator limits bind, and facts of the
//! double shift. Run with `cargo run --release -p vehicle-sim --example measure`.

use std::time::Instant;
use tracking_core::{Command, Plant, Pose};
use vehicle_sim::{
    ActuatorLayer, BodyForces, DataConfig, PlantConfig, Preset, Profile, ReferenceConfig,
    SingleTrack, VehicleModel, VehicleParameters, VehiclePlant, double_shift_y, generate,
    integrate,
};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // 1. Starts from rest: 0.1 s steps (internal RK4 steps of the plant) against 2e-4 s steps.
    for preset in Preset::ALL {
        let config = PlantConfig {
            preset,
            ..PlantConfig::default()
        };
        let mut coarse = VehiclePlant::new(config.clone())?;
        let mut fine = VehiclePlant::new(config)?;
        let command = Command::new(preset.reference_speed(), 0.3);
        let mut worst: f64 = 0.0;
        for _ in 0..30 {
            let a = coarse.advance(command, 0.1)?.true_pose;
            let mut b = fine.pose();
            for _ in 0..500 {
                b = fine.advance(command, 2e-4)?.true_pose;
            }
            worst = worst.max((a.x - b.x).abs().max((a.y - b.y).abs()));
        }
        println!(
            "start from rest, {}: max position deviation over 3 s = {worst:.2e} m",
            preset.name()
        );
    }

    // 2. The same start of the ST car with a fixed 0.01 s RK4 step (no low-speed splitting).
    let model = SingleTrack {
        parameters: VehicleParameters::bmw_320i(),
    };
    let actuator = ActuatorLayer::default();
    let command = Command::new(5.0, 0.3);
    let f = |_t: f64, x: &[f64], rate: &mut [f64]| {
        let u = actuator.inputs(&model.parameters, command, x[2], x[3]);
        VehicleModel::derivative(&model, x, &u, BodyForces::default(), rate);
    };
    let mut end = [0.0; 7];
    integrate(&f, &|_| 0.01, 0.0, &mut end, 3.0)?;
    let mut peak_slip: f64 = 0.0;
    let mut state = [0.0; 7];
    for _ in 0..300 {
        integrate(&f, &|_| 0.01, 0.0, &mut state, 0.01)?;
        peak_slip = peak_slip.max(state[6].abs());
    }
    let mut fine = [0.0; 7];
    integrate(&f, &|_| 2e-5, 0.0, &mut fine, 3.0)?;
    println!(
        "fixed 0.01 s RK4 from rest, car: position error after 3 s {:.2e} m (vs 2e-5 s steps), peak |slip angle| {peak_slip:.3} rad",
        (end[0] - fine[0]).hypot(end[1] - fine[1])
    );

    // 3. The paper's data set (40 runs x 10 s at 0.02 s) for the car, both profiles.
    for profile in [Profile::Wide, Profile::Operation] {
        let config = DataConfig {
            profile,
            ..DataConfig::default()
        };
        let start = Instant::now();
        let data = generate(&config)?;
        let elapsed = start.elapsed();
        let yaw: Vec<f64> = data
            .runs
            .iter()
            .flat_map(|r| r.outputs.iter().map(|o| o[2]))
            .collect();
        let (min, max) = yaw
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), y| (a.min(*y), b.max(*y)));
        println!(
            "car {} data: {} transitions in {:.1} ms, yaw range {:.2} rad",
            profile.name(),
            data.transitions(),
            elapsed.as_secs_f64() * 1e3,
            max - min
        );
        // 4. How often the actuator limits bind along those runs.
        let mut plant = VehiclePlant::new(PlantConfig::default())?;
        let (mut steering_limited, mut acceleration_limited, mut samples) =
            (0usize, 0usize, 0usize);
        for run in &data.runs {
            let first = &run.outputs[0];
            let speed = if profile == Profile::Wide { 0.0 } else { 5.0 };
            plant.reset(Pose::new(first[0], first[1], first[2]), speed);
            for input in &run.inputs {
                let command = Command::new(input[0], input[1]);
                let state = plant.vehicle().state().to_vec();
                let raw_rate = actuator.steering_gain * (command.delta.clamp(-0.5, 0.5) - state[2]);
                let raw_acceleration = actuator.speed_gain * (command.v - state[3]);
                let [rate, acceleration] =
                    actuator.inputs(&model.parameters, command, state[2], state[3]);
                steering_limited += usize::from((rate - raw_rate).abs() > 1e-12);
                acceleration_limited +=
                    usize::from((acceleration - raw_acceleration).abs() > 1e-12);
                samples += 1;
                plant.advance(command, run.dt)?;
            }
        }
        println!(
            "car {}: steering-rate limit active in {:.1} % of samples, acceleration limit in {:.1} %",
            profile.name(),
            100.0 * steering_limited as f64 / samples as f64,
            100.0 * acceleration_limited as f64 / samples as f64
        );
    }

    // 5. Double shift facts on a 1 mm grid of X.
    let (mut y_max, mut x_y_max, mut k_max, mut x_k_max) = (f64::MIN, 0.0, 0.0f64, 0.0);
    for i in 0..=200_000 {
        let x = i as f64 * 1e-3;
        let (y, dy, ddy) = double_shift_y(x);
        let kappa = ddy / (1.0 + dy * dy).powf(1.5);
        if y > y_max {
            (y_max, x_y_max) = (y, x);
        }
        if kappa.abs() > k_max {
            (k_max, x_k_max) = (kappa.abs(), x);
        }
    }
    let reference = ReferenceConfig::DoubleShift {
        x_start: 0.0,
        x_end: 200.0,
        speed: 5.0,
    }
    .build(2.6)?;
    println!(
        "double shift: Y_max = {y_max:.4} m at X = {x_y_max:.2}, |kappa|_max = {k_max:.6} 1/m at X = {x_k_max:.2}, Y(200) = {:.4} m, arc length to X = 200: {:.4} m",
        double_shift_y(200.0).0,
        reference.length()
    );
    Ok(())
}
