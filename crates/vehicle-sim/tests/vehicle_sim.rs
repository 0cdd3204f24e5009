//! Integration tests of `vehicle-sim` against published vectors (CommonRoad 2020a derivatives,
//! the closed-form kinematic circle, the double shift of eq. (53)) and closed forms.

use serde_json::Value;
use std::sync::Arc;
use tracking_core::{Command, CoreError, Model, Plant, Pose, Window};
use vehicle_sim::{
    BodyForces, DataConfig, DisturbanceChannel, DisturbanceConfig, DisturbanceTerm,
    FixedPointLinearization, GRAVITY, KinematicBicycle, KinematicSingleTrack, MeasurementNoise,
    ModelOptions, ModelRegistry, PlantConfig, PlantModel, PlantVariation, Preset, Profile,
    ReferenceConfig, Signal, SingleTrack, State, Vehicle, VehicleError, VehicleModel,
    VehicleParameters, VehiclePlant, advance, double_shift_y, generate, undisturbed,
};

fn commonroad() -> Value {
    serde_json::from_str(include_str!("../../../fixtures/vectors/commonroad.json")).unwrap()
}

fn references() -> Value {
    serde_json::from_str(include_str!("../../../fixtures/vectors/references.json")).unwrap()
}

fn numbers(value: &Value) -> Vec<f64> {
    value
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect()
}

#[test]
fn parameter_sets_match_the_vectors() {
    let vectors = commonroad();
    for name in VehicleParameters::NAMES {
        let p = VehicleParameters::by_name(name).unwrap();
        let v = &vectors["vehicles"][name];
        let close = |a: f64, b: &Value| (a - b.as_f64().unwrap()).abs() < 1e-12;
        assert!(close(p.wheelbase(), &v["wheelbase"]), "{name}");
        assert!(close(p.mass, &v["mass"]) && close(p.inertia_z, &v["I_z"]));
        assert!(close(p.cog_height, &v["h_s"]) && close(p.friction, &v["mu"]));
        assert!(close(p.cornering_stiffness_front, &v["C_Sf"]));
        assert!(close(p.steering.max, &v["steering"]["max"]));
        assert!(close(
            p.longitudinal.v_switch,
            &v["longitudinal"]["v_switch"]
        ));
    }
    assert!(matches!(
        VehicleParameters::by_name("tesla"),
        Err(VehicleError::UnknownVehicle { .. })
    ));
}

#[test]
fn ks_and_st_derivatives_match_commonroad_to_1e_12() {
    let vectors = commonroad();
    let derivatives = &vectors["derivatives"];
    let input = numbers(&derivatives["input"]);
    let u = [input[0], input[1]];
    let parameters = VehicleParameters::bmw_320i();

    let x = numbers(&derivatives["ks"]["x"]);
    let expected = numbers(&derivatives["ks"]["f"]);
    let f = KinematicSingleTrack { parameters }.derivative(&[x[0], x[1], x[2], x[3], x[4]], u);
    for (got, want) in f.iter().zip(&expected) {
        assert!((got - want).abs() < 1e-12, "ks {got} vs {want}");
    }

    let x = numbers(&derivatives["st"]["x"]);
    let expected = numbers(&derivatives["st"]["f"]);
    let state: [f64; 7] = x.try_into().unwrap();
    let f = SingleTrack { parameters }.derivative(&state, u);
    for (got, want) in f.iter().zip(&expected) {
        assert!((got - want).abs() < 1e-12, "st {got} vs {want}");
    }
}

#[test]
fn st_low_speed_branch_follows_the_document() {
    // Below 0.1 m/s: d beta = l_r u_1 / (l_wb cos^2(delta) (1 + (tan(delta) l_r / l_wb)^2)),
    // checked against a hand evaluation of the document's formula.
    let p = VehicleParameters::bmw_320i();
    let (delta, rate) = (0.3f64, 0.2);
    let state = [0.0, 0.0, delta, 0.05, 0.0, 0.0, 0.0];
    let f = SingleTrack { parameters: p }.derivative(&state, [rate, 0.0]);
    let lwb = p.lf + p.lr;
    let ratio = delta.tan() * p.lr / lwb;
    let expected = p.lr * rate / (lwb * delta.cos().powi(2) * (1.0 + ratio * ratio));
    assert!((f[6] - expected).abs() < 1e-15);
    // The package's typo would square tan(delta) inside the bracket: a different value.
    let typo = p.lr * rate
        / (lwb * delta.cos().powi(2) * (1.0 + (delta.tan().powi(2) * p.lr / lwb).powi(2)));
    assert!((f[6] - typo).abs() > 1e-4);
}

#[test]
fn kinematic_circle_matches_closed_form_at_dt_0_02() {
    let vectors = references();
    let circle = &vectors["kinematic_circle"];
    let bicycle = KinematicBicycle::new(circle["wheelbase"].as_f64().unwrap()).unwrap();
    let command = Command::new(
        circle["v"].as_f64().unwrap(),
        circle["delta"].as_f64().unwrap(),
    );
    let exact = numbers(&circle["exact_final_state"]);
    let mut pose = Pose::default();
    for _ in 0..100 {
        pose = bicycle.step(pose, command, 0.02, 1);
    }
    for (got, want) in pose.to_array().iter().zip(&exact) {
        assert!((got - want).abs() < 1e-9, "{got} vs {want}");
    }
    // The kinematic preset's plant integrates the same model (internal steps of 0.01 s).
    let mut plant = VehiclePlant::new(PlantConfig {
        preset: Preset::Kinematic,
        ..PlantConfig::default()
    })
    .unwrap();
    plant.reset(Pose::default(), 0.0);
    let l = 2.6;
    let step = plant.step(Command::new(5.0, 0.2), 2.0).unwrap();
    let yaw = 5.0 * 0.2f64.tan() / l * 2.0;
    let radius = l / 0.2f64.tan();
    assert!((step.true_pose.x - radius * yaw.sin()).abs() < 1e-8);
    assert!((step.true_pose.y - radius * (1.0 - yaw.cos())).abs() < 1e-8);
}

#[test]
fn double_shift_matches_reference_points_to_1e_9() {
    let vectors = references();
    let points = vectors["double_lane_change"]["points"].as_array().unwrap();
    let reference = ReferenceConfig::DoubleShift {
        x_start: 0.0,
        x_end: 200.0,
        speed: 5.0,
    }
    .build(2.6)
    .unwrap();
    for point in points {
        let p = numbers(point);
        let (y, dy, ddy) = double_shift_y(p[0]);
        assert!((y - p[1]).abs() < 1e-9, "Y at {}", p[0]);
        assert!((dy.atan() - p[2]).abs() < 1e-9, "heading at {}", p[0]);
        // The vector's curvature column agrees with the exact second derivative only to
        // 4.9e-8 (checked against a 40-digit evaluation), hence the looser tolerance here.
        let curvature = ddy / (1.0 + dy * dy).powf(1.5);
        assert!((curvature - p[3]).abs() < 1e-7, "curvature at {}", p[0]);
    }
    // Along the arc-length-parametrised reference: the sample whose X is a reference point
    // has that point's Y, heading and curvature (time found by bisection on X).
    for point in points.iter().skip(1) {
        let p = numbers(point);
        let (mut low, mut high) = (0.0, 60.0);
        for _ in 0..200 {
            let mid = 0.5 * (low + high);
            if reference.sample(mid).pose.x < p[0] {
                low = mid;
            } else {
                high = mid;
            }
        }
        let sample = reference.sample(0.5 * (low + high));
        assert!((sample.pose.y - p[1]).abs() < 1e-9);
        assert!((sample.pose.yaw - p[2]).abs() < 1e-9);
        let (_, dy, ddy) = double_shift_y(sample.pose.x);
        let exact = ddy / (1.0 + dy * dy).powf(1.5);
        assert!((sample.curvature - exact).abs() < 1e-9);
        assert!((sample.curvature - p[3]).abs() < 1e-7);
        assert!((sample.command.delta - (2.6 * exact).atan()).abs() < 1e-9);
    }
    // Constant speed along the arc: consecutive samples 0.1 s apart are 0.5 m of arc apart;
    // the chord is shorter than the arc by at most kappa_max^2 ds^3 / 24 = 3.9e-6 m.
    let samples = reference.samples(0.0, 0.1, 300);
    for pair in samples.windows(2) {
        let chord = (pair[1].pose.x - pair[0].pose.x).hypot(pair[1].pose.y - pair[0].pose.y);
        assert!(
            (0.5 - 3.9e-6..=0.5 + 1e-12).contains(&chord),
            "chord {chord}"
        );
    }
}

#[test]
fn references_extrapolate_straight_with_continuous_yaw() {
    let reference = ReferenceConfig::Path {
        points: vec![[0.0, 0.0], [5.0, 5.0], [0.0, 10.0], [-5.0, 5.0], [0.0, 0.5]],
        speed: 2.0,
    }
    .build(2.6)
    .unwrap();
    let length = reference.length();
    let samples = reference.samples(0.0, 0.01, ((length / 2.0 + 5.0) / 0.01) as usize);
    for pair in samples.windows(2) {
        assert!(
            (pair[1].pose.yaw - pair[0].pose.yaw).abs() < 0.05,
            "yaw jump"
        );
    }
    // The loop turns by more than pi: the unwrapped yaw keeps going.
    let end = reference.sample(length / 2.0);
    let beyond = reference.sample(length / 2.0 + 3.0);
    assert!(end.pose.yaw > std::f64::consts::PI);
    assert_eq!(beyond.curvature, 0.0);
    assert!((beyond.pose.yaw - end.pose.yaw).abs() < 1e-12);
    let travelled = (beyond.pose.x - end.pose.x).hypot(beyond.pose.y - end.pose.y);
    assert!((travelled - 6.0).abs() < 1e-9);
    // The paper's line: y = 5 heading +x from (0, 5).
    let line = ReferenceConfig::default().build(2.6).unwrap();
    let sample = line.sample(3.0);
    assert_eq!(sample.pose, Pose::new(15.0, 5.0, 0.0));
    assert_eq!(sample.command, Command::new(5.0, 0.0));
}

#[test]
fn starts_from_rest_match_a_much_finer_integration() {
    for preset in Preset::ALL {
        let config = PlantConfig {
            preset,
            ..PlantConfig::default()
        };
        let mut coarse = VehiclePlant::new(config.clone()).unwrap();
        let mut fine = VehiclePlant::new(config).unwrap();
        let command = Command::new(preset.reference_speed(), 0.3);
        let mut worst: f64 = 0.0;
        for _ in 0..30 {
            let a = coarse.step(command, 0.1).unwrap().true_pose;
            let mut b = fine.pose();
            for _ in 0..500 {
                b = fine.step(command, 2e-4).unwrap().true_pose;
            }
            worst = worst.max((a.x - b.x).abs()).max((a.y - b.y).abs());
            worst = worst.max((a.yaw - b.yaw).abs());
        }
        assert!(worst < 2e-5, "{}: {worst}", preset.name());
    }
}

#[test]
fn data_is_reproducible_and_within_limits() {
    let config = DataConfig::default();
    let first = generate(&config).unwrap();
    assert_eq!(first.runs.len(), 40);
    assert!(first.runs.iter().all(|run| run.transitions() == 500));
    assert_eq!(first.transitions(), 20_000);
    assert_eq!(first, generate(&config).unwrap());
    let other = generate(&DataConfig {
        seed: 2,
        ..config.clone()
    })
    .unwrap();
    assert_ne!(first, other);
    let bounds = Preset::Car.input_bounds();
    for run in &first.runs {
        assert_eq!(run.outputs[0], vec![0.0, 0.0, 0.0]);
        for input in &run.inputs {
            assert!(bounds.contains(Command::new(input[0], input[1]), 0.0));
        }
    }
    let speeds: Vec<f64> = first
        .runs
        .iter()
        .flat_map(|r| r.inputs.iter().map(|u| u[0]))
        .collect();
    assert!(speeds.iter().cloned().fold(0.0, f64::max) > 9.0);

    let operation = generate(&DataConfig {
        profile: Profile::Operation,
        runs: 10,
        ..config
    })
    .unwrap();
    for run in &operation.runs {
        for input in &run.inputs {
            assert!((4.0 - 1e-12..=6.0 + 1e-12).contains(&input[0]));
            assert!(input[1].abs() <= 0.15 + 1e-12);
        }
        // Rate limits: 0.5 m/s and 0.03 rad per 0.1 s, i.e. per 0.02 s a fifth of that.
        for pair in run.inputs.windows(2) {
            assert!((pair[1][0] - pair[0][0]).abs() <= 0.1 + 1e-12);
            assert!((pair[1][1] - pair[0][1]).abs() <= 0.006 + 1e-12);
        }
    }
}

#[test]
fn constant_velocity_bias_moves_the_pose_by_bias_times_duration() {
    for preset in Preset::ALL {
        let bias = [0.3, -0.2];
        let terms = vec![
            DisturbanceTerm {
                channel: DisturbanceChannel::VelocityX,
                signal: Signal::Constant { value: bias[0] },
            },
            DisturbanceTerm {
                channel: DisturbanceChannel::VelocityY,
                signal: Signal::Constant { value: bias[1] },
            },
        ];
        let mut plant = VehiclePlant::new(PlantConfig {
            preset,
            disturbance: DisturbanceConfig { terms },
            ..PlantConfig::default()
        })
        .unwrap();
        plant.reset(Pose::new(1.0, 2.0, 0.4), preset.reference_speed());
        for duration in [0.02, 0.1, 0.37] {
            let step = plant
                .step(Command::new(preset.reference_speed(), 0.2), duration)
                .unwrap();
            assert!((step.disturbance_effect[0] - bias[0] * duration).abs() < 1e-12);
            assert!((step.disturbance_effect[1] - bias[1] * duration).abs() < 1e-12);
            assert!(step.disturbance_effect[2].abs() < 1e-12);
        }
    }
    // A yaw-rate bias b shifts the yaw by b T (yaw enters no other equation's right side but
    // the positions').
    let mut plant = VehiclePlant::new(PlantConfig {
        preset: Preset::Car,
        disturbance: DisturbanceConfig {
            terms: vec![DisturbanceTerm {
                channel: DisturbanceChannel::YawRate,
                signal: Signal::Constant { value: 0.05 },
            }],
        },
        ..PlantConfig::default()
    })
    .unwrap();
    plant.reset(Pose::default(), 5.0);
    let step = plant.step(Command::new(5.0, 0.1), 0.1).unwrap();
    assert!((step.disturbance_effect[2] - 0.005).abs() < 1e-12);
}

#[test]
fn reset_restarts_noise_and_disturbance() {
    let config = PlantConfig {
        preset: Preset::Hunter,
        disturbance: DisturbanceConfig {
            terms: vec![DisturbanceTerm {
                channel: DisturbanceChannel::VelocityY,
                signal: Signal::BandLimited {
                    std_dev: 0.1,
                    bandwidth: 2.0,
                    seed: 3,
                },
            }],
        },
        noise: MeasurementNoise {
            std_dev: [0.01, 0.01, 0.001],
            seed: 9,
        },
        ..PlantConfig::default()
    };
    let mut plant = VehiclePlant::new(config).unwrap();
    let record = |plant: &mut VehiclePlant| {
        plant.reset(Pose::new(0.0, 0.0, 1.0), 1.5);
        (0..20)
            .map(|_| plant.step(Command::new(1.5, 0.1), 0.1).unwrap())
            .collect::<Vec<_>>()
    };
    let a = record(&mut plant);
    let b = record(&mut plant);
    assert_eq!(a, b);
    assert!(a.iter().any(|s| s.measured != s.true_pose));
}

#[test]
fn fixed_point_linearization_is_exact_on_the_straight_line() {
    // On the kinematic preset at the line's operating point (heading 0, v = 5, delta = 0) the
    // linearization's straight-ahead prediction is exact, and a small steering input gives
    // the first-order response dy = v dt (yaw), dyaw = v tan(delta) dt / L.
    let preset = Preset::Kinematic;
    let model = FixedPointLinearization::new(
        preset.wheelbase(),
        Pose::new(0.0, 5.0, 0.0),
        Command::new(5.0, 0.0),
        0.1,
    )
    .unwrap();
    let outputs = vec![vec![2.0, 5.0, 0.0]];
    let window = Window {
        outputs: &outputs,
        inputs: &[],
    };
    let straight = model.predict(window, &vec![vec![5.0, 0.0]; 20]).unwrap();
    assert!((straight[19][0] - 12.0).abs() < 1e-12 && (straight[19][1] - 5.0).abs() < 1e-12);
    let turning = model
        .predict(window, &[vec![5.0, 0.01], vec![5.0, 0.0]])
        .unwrap();
    let dyaw = 5.0 * 0.01 / 2.6 * 0.1;
    assert!((turning[0][2] - dyaw).abs() < 1e-12);
    assert!((turning[1][1] - (5.0 + 0.5 * dyaw)).abs() < 1e-12);
    // Against the true plant over the MPC horizon, small inputs: Euler holds the heading over
    // each step, so each step lags the exact lateral motion by v dt^2 |omega| / 2 with
    // |omega| <= v tan(0.01) / L; the errors add up over 20 steps (plus O(yaw^3) terms).
    let mut plant = VehiclePlant::new(PlantConfig {
        preset,
        ..PlantConfig::default()
    })
    .unwrap();
    plant.reset(Pose::new(2.0, 5.0, 0.0), 5.0);
    let inputs: Vec<Vec<f64>> = (0..20)
        .map(|k| vec![5.0, 0.01 * (k as f64 * 0.3).sin()])
        .collect();
    let predicted = model.predict(window, &inputs).unwrap();
    let omega_max = 5.0 * 0.01f64.tan() / 2.6;
    let mut bound = 1e-5;
    for (input, prediction) in inputs.iter().zip(&predicted) {
        bound += 5.0 * 0.1 * 0.1 * omega_max / 2.0;
        let pose = plant
            .step(Command::new(input[0], input[1]), 0.1)
            .unwrap()
            .true_pose;
        assert!((pose.y - prediction[1]).abs() < bound);
        // Yaw differs only by tan(delta) - delta <= 3.4e-7 per unit of v dt / L.
        assert!((pose.yaw - prediction[2]).abs() < 2e-6);
    }
}

#[test]
fn unknown_names_are_typed_errors() {
    assert!(matches!(
        Preset::by_name("bus"),
        Err(VehicleError::UnknownPreset { .. })
    ));
    assert!(matches!(
        ModelRegistry::builtin().build("mb", &ModelOptions::default()),
        Err(VehicleError::UnknownModel { name, known }) if name == "mb" && known == "kinematic, ks, st"
    ));
    assert!(matches!(
        Profile::by_name("narrow"),
        Err(VehicleError::UnknownProfile { .. })
    ));
}

#[test]
fn public_types_are_send_and_sync() {
    fn check<T: Send + Sync>() {}
    check::<VehiclePlant>();
    check::<FixedPointLinearization>();
    check::<vehicle_sim::Reference>();
}

#[test]
fn plant_and_reference_configs_read_from_toml() {
    let text = r#"
        preset = "car"
        noise = { std_dev = [0.01, 0.01, 0.002], seed = 4 }

        [[disturbance.terms]]
        channel = "velocity_y"
        kind = "sinusoid"
        amplitude = 0.2
        frequency = 1
        phase = 0.0

        [[disturbance.terms]]
        channel = "yaw_moment"
        kind = "band_limited"
        std_dev = 300.0
        bandwidth = 2.0
        seed = 11
    "#;
    let config: PlantConfig = toml::from_str(text).unwrap();
    assert_eq!(config.preset, Preset::Car);
    assert_eq!(config.disturbance.terms.len(), 2);
    assert_eq!(
        config.disturbance.terms[0].signal,
        Signal::Sinusoid {
            amplitude: 0.2,
            frequency: 1.0,
            phase: 0.0
        }
    );
    assert!(VehiclePlant::new(config).is_ok());
    let reference: ReferenceConfig =
        toml::from_str("kind = \"double_shift\"\nspeed = 4.0").unwrap();
    assert_eq!(
        reference,
        ReferenceConfig::DoubleShift {
            x_start: 0.0,
            x_end: 200.0,
            speed: 4.0
        }
    );
    let unknown = toml::from_str::<PlantConfig>("preset = \"truck\"");
    assert!(unknown.is_err());
}

#[test]
fn references_and_data_sets_too_large_for_f64_or_memory_are_typed_errors() {
    // A path read from a file may hold one wild point; 1e308 used to panic in `f64::clamp`.
    let wild: ReferenceConfig = toml::from_str(
        "kind = \"path\"\npoints = [[0.0, 0.0], [1.0, 0.0], [1e308, 0.0], [2.0, 0.0]]",
    )
    .unwrap();
    match wild.build(2.6) {
        Err(error @ VehicleError::InvalidPath { .. }) => {
            let message = error.to_string();
            assert!(
                message.starts_with("invalid path:") && message.contains("up to point 3"),
                "{message}"
            );
        }
        other => panic!("{other:?}"),
    }
    // 1e200 in its place keeps every length finite, and the path works.
    let far: ReferenceConfig = toml::from_str(
        "kind = \"path\"\npoints = [[0.0, 0.0], [1.0, 0.0], [1e200, 0.0], [2.0, 0.0]]",
    )
    .unwrap();
    let far = far.build(2.6).unwrap();
    let middle = far.at_arc_length(0.5 * far.length()).0;
    assert!(middle.x > 1e199 && middle.x.is_finite() && middle.y.abs() < 1e190);

    // A double shift to 1e308 used to overflow the capacity of its table.
    let long: ReferenceConfig = toml::from_str("kind = \"double_shift\"\nx_end = 1e308").unwrap();
    match long.build(2.6) {
        Err(VehicleError::Core(error @ CoreError::InvalidParameter { name: "x_end", .. })) => {
            assert!(
                error.to_string().contains("at most 500000 m past x_start"),
                "{error}"
            );
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(vehicle_sim::MAX_DOUBLE_SHIFT_CELLS, 1_000_000);

    // `generate-data --duration 1e308` used to overflow, `--duration 1e9 --dt 0.1` to try to
    // allocate 240 GB.
    for (duration, dt) in [(1e308, 0.02), (10.0, 1e-300), (1e9, 0.1)] {
        let config = DataConfig {
            runs: 1,
            duration,
            dt,
            ..DataConfig::default()
        };
        match generate(&config) {
            Err(VehicleError::Core(
                error @ CoreError::InvalidParameter {
                    name: "duration / dt",
                    ..
                },
            )) => {
                let message = error.to_string();
                assert!(
                    message.contains("duration / dt") && message.contains("1000000"),
                    "{message}"
                );
            }
            other => panic!("{duration} s at {dt} s: {other:?}"),
        }
    }
    let at_caps = DataConfig {
        runs: 10,
        duration: 100_000.0,
        dt: 0.1,
        ..DataConfig::default()
    };
    assert_eq!(at_caps.validate(), Ok(()));
    let over = DataConfig {
        runs: 11,
        ..at_caps
    };
    assert!(matches!(
        over.validate(),
        Err(VehicleError::Core(CoreError::InvalidParameter {
            name: "runs",
            ..
        }))
    ));
    assert_eq!(
        (
            vehicle_sim::MAX_DATA_RUN_TRANSITIONS,
            vehicle_sim::MAX_DATA_TRANSITIONS
        ),
        (1_000_000, 10_000_000)
    );
}

proptest::proptest! {
    /// The bicycle's RK4 step against the closed-form arc for any speed, steering and start
    /// heading: one 0.02 s step has a local error of order (omega dt)^5, below 1e-9 here.
    #[test]
    fn bicycle_step_matches_closed_form_arc(
        v in 0.1f64..10.0,
        delta in 0.01f64..0.5,
        yaw0 in -3.0f64..3.0,
    ) {
        let l = 2.6;
        let bicycle = KinematicBicycle::new(l).unwrap();
        let start = Pose::new(1.0, -2.0, yaw0);
        let end = bicycle.step(start, Command::new(v, delta), 0.02, 1);
        let radius = l / delta.tan();
        let turn = v * 0.02 / radius;
        let local = Pose::new(radius * turn.sin(), radius * (1.0 - turn.cos()), turn);
        let exact = local.from_frame(start);
        proptest::prop_assert!((end.x - exact.x).abs() < 1e-9);
        proptest::prop_assert!((end.y - exact.y).abs() < 1e-9);
        proptest::prop_assert!((end.yaw - exact.yaw).abs() < 1e-12);
    }
}

/// An eight-state model added from outside the crate: the kinematic bicycle behind critically
/// damped second-order speed and steering servos, with an odometer. State
/// `x, y, yaw, v, a, delta, delta_rate, s`; input the command `v, delta`.
#[derive(Debug, Clone, Copy)]
struct ServoBicycle {
    wheelbase: f64,
    /// Natural frequency of the speed servo, rad/s.
    speed_frequency: f64,
    /// Natural frequency of the steering servo, rad/s.
    steering_frequency: f64,
}

const SERVO_BICYCLE: ServoBicycle = ServoBicycle {
    wheelbase: 2.6,
    speed_frequency: 4.0,
    steering_frequency: 6.0,
};

impl VehicleModel for ServoBicycle {
    fn state_names(&self) -> &'static [&'static str] {
        &["x", "y", "yaw", "v", "a", "delta", "delta_rate", "s"]
    }
    fn input_names(&self) -> &'static [&'static str] {
        &["v", "delta"]
    }
    fn derivative(&self, x: &[f64], u: &[f64], _forces: BodyForces, rate: &mut [f64]) {
        let (wv, wd) = (self.speed_frequency, self.steering_frequency);
        rate[0] = x[3] * x[2].cos();
        rate[1] = x[3] * x[2].sin();
        rate[2] = x[3] * x[5].tan() / self.wheelbase;
        rate[3] = x[4];
        rate[4] = wv * wv * (u[0] - x[3]) - 2.0 * wv * x[4];
        rate[5] = x[6];
        rate[6] = wd * wd * (u[1] - x[5]) - 2.0 * wd * x[6];
        rate[7] = x[3];
    }
    /// RK4's global error grows as `(w h)^4`: at the fastest servo (6 rad/s) 2.5 ms keeps it
    /// near 1e-10 over these tests (0.01 s gives 5e-8 on a 3 m/s speed step).
    fn max_step(&self, _state: &[f64]) -> f64 {
        0.0025
    }
    fn pose_indices(&self) -> [usize; 3] {
        [0, 1, 2]
    }
    fn initial_state(&self, pose: Pose, speed: f64, state: &mut [f64]) {
        state[..3].copy_from_slice(&pose.to_array());
        state[3] = speed;
    }
}

impl PlantModel for ServoBicycle {
    fn command_input(&self, command: Command, input: &mut [f64]) {
        input.copy_from_slice(&[command.v, command.delta]);
    }
}

/// Critically damped response `e(t) = (e0 + (e0' + w e0) t) exp(-w t)` of `e'' = -w^2 e - 2 w e'`:
/// `(e, e', integral of e from 0 to t)`.
fn critically_damped(e0: f64, de0: f64, w: f64, t: f64) -> (f64, f64, f64) {
    let c = de0 + w * e0;
    let decay = (-w * t).exp();
    let e = (e0 + c * t) * decay;
    let de = (c - w * (e0 + c * t)) * decay;
    let integral = e0 * (1.0 - decay) / w + c * (1.0 - (1.0 + w * t) * decay) / (w * w);
    (e, de, integral)
}

#[test]
fn an_eight_state_model_is_one_impl_and_one_name() {
    let mut registry = ModelRegistry::builtin();
    registry.register("servo_bicycle", |_| Ok(Box::new(SERVO_BICYCLE)));
    assert_eq!(registry.names(), ["kinematic", "ks", "st", "servo_bicycle"]);
    let model = registry
        .build("servo_bicycle", &ModelOptions::default())
        .unwrap();
    assert_eq!(model.state_names().len(), 8);
    let dt = 0.1;

    // 1. Speed step straight ahead at heading 0.3 from 2 m/s to 5 m/s (steering stays 0):
    // v - 5 is critically damped, x and y follow the odometer along the heading.
    let yaw0 = 0.3f64;
    let mut state = State::zeros(8).unwrap();
    model.initial_state(Pose::new(1.0, -2.0, yaw0), 2.0, &mut state);
    for k in 1..=30 {
        advance(
            &*model,
            &[5.0, 0.0],
            &undisturbed,
            0.0,
            &mut state,
            dt,
            None,
        )
        .unwrap();
        let t = k as f64 * dt;
        let (e, de, integral) = critically_damped(-3.0, 0.0, 4.0, t);
        let s = 5.0 * t + integral;
        let exact = [
            1.0 + s * yaw0.cos(),
            -2.0 + s * yaw0.sin(),
            yaw0,
            5.0 + e,
            de,
            0.0,
            0.0,
            s,
        ];
        for (got, want) in state.iter().zip(&exact) {
            assert!((got - want).abs() < 1e-8, "t = {t}: {got} vs {want}");
        }
    }

    // 2. At the servos' fixed point (v = 5, delta = 0.2) the bicycle drives the closed-form
    // circle of radius L / tan(delta).
    let mut state = State::from_slice(&[0.0, 0.0, 0.0, 5.0, 0.0, 0.2, 0.0, 0.0]).unwrap();
    for _ in 0..20 {
        advance(
            &*model,
            &[5.0, 0.2],
            &undisturbed,
            0.0,
            &mut state,
            dt,
            None,
        )
        .unwrap();
    }
    let radius = 2.6 / 0.2f64.tan();
    let turn = 5.0 * 2.0 / radius;
    let exact = [
        radius * turn.sin(),
        radius * (1.0 - turn.cos()),
        turn,
        5.0,
        0.0,
        0.2,
        0.0,
        10.0,
    ];
    for (got, want) in state.iter().zip(&exact) {
        assert!((got - want).abs() < 1e-8, "{got} vs {want}");
    }

    // 3. Through the plant's path (a `Vehicle` of the model): steering at standstill from 0 to
    // 0.3 rad is critically damped and the pose does not move.
    let vehicle = Vehicle::new(Arc::new(SERVO_BICYCLE)).unwrap();
    let mut state = vehicle.full_state();
    for k in 1..=10 {
        state = vehicle
            .simulate(&state, Command::new(0.0, 0.3), 0.0, dt, None)
            .unwrap();
        let (e, de, _) = critically_damped(-0.3, 0.0, 6.0, k as f64 * dt);
        assert!((state[5] - (0.3 + e)).abs() < 1e-8);
        assert!((state[6] - de).abs() < 1e-8);
        assert_eq!(vehicle.pose_of(&state), Pose::default());
    }
}

#[test]
fn advance_refuses_the_durations_the_plant_refuses() {
    // The free function once integrated nothing for a negative or zero duration (Ok(0)) and
    // blamed a NaN one on too many sub-steps; it now gives the plant's error.
    let model = Preset::Car.model();
    let mut plant = VehiclePlant::new(PlantConfig::default()).unwrap();
    for duration in [-0.1, 0.0, -0.0, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut state = State::zeros(7).unwrap();
        model.initial_state(Pose::default(), 2.0, &mut state);
        let before = state;
        let free = advance(
            &*model,
            &[5.0, 0.0],
            &undisturbed,
            0.0,
            &mut state,
            duration,
            None,
        );
        let expected = plant.advance(Command::new(1.0, 0.0), duration).unwrap_err();
        match free {
            Err(error @ VehicleError::Core(CoreError::InvalidParameter { name, .. })) => {
                assert_eq!(name, "duration", "{error}");
                assert_eq!(error.to_string(), expected.to_string());
            }
            other => panic!("{duration}: {other:?}"),
        }
        assert_eq!(state, before, "{duration}: the state is left as it was");
    }
}

#[test]
fn the_car_cuts_a_step_into_the_closed_form_number_of_substeps() {
    // At or above 2 m/s the ST limit is 0.01 s: a 0.1 s step is 10 sub-steps. Below, the limit
    // is 0.005 v at the step's start (never under 0.5 ms); the car accelerates towards 5 m/s,
    // so the limit only grows and the count is ceil(0.1 / (0.005 v0)).
    let model = Preset::Car.model();
    for (v0, count) in [(5.0, 10), (2.0, 10), (1.5, 14), (1.0, 20), (0.0, 200)] {
        let mut state = State::zeros(7).unwrap();
        model.initial_state(Pose::default(), v0, &mut state);
        let taken = advance(
            &*model,
            &[5.0, 0.0],
            &undisturbed,
            0.0,
            &mut state,
            0.1,
            None,
        )
        .unwrap();
        assert_eq!(taken, count, "from {v0} m/s");
    }
}

/// The ST derivative of the `car` preset under `variation` at speed `v`, steering `delta`,
/// commanded to hold both (so the actuators ask for no change), with `forces`.
fn varied_car_rate(variation: &PlantVariation, v: f64, delta: f64, forces: BodyForces) -> [f64; 7] {
    let model = variation.model(Preset::Car).unwrap();
    let state = [0.0, 0.0, delta, v, 0.0, 0.0, 0.0];
    let mut rate = [0.0; 7];
    model.derivative(&state, &[v, delta], forces, &mut rate);
    rate
}

#[test]
fn mass_and_friction_factors_scale_the_single_track_terms() {
    let p = VehicleParameters::bmw_320i();
    let (v, delta) = (5.0, 0.1);
    // A lateral force F adds F / (m v) to the slip-angle rate: with 25 % more mass, F / (1.25 m v).
    let heavy = PlantVariation {
        mass_factor: 1.25,
        ..PlantVariation::default()
    };
    let force = BodyForces {
        lateral_force: 800.0,
        yaw_moment: 0.0,
    };
    let with = varied_car_rate(&heavy, v, delta, force);
    let without = varied_car_rate(&heavy, v, delta, BodyForces::default());
    let expected = 800.0 / (1.25 * p.mass * v);
    assert!((with[6] - without[6] - expected).abs() < 1e-12 * expected.abs().max(1.0));
    // At zero yaw rate, slip and acceleration, the yaw acceleration is
    // mu m / (I_z l_wb) l_f C_Sf g l_r delta: linear in mu and in m (I_z kept).
    let yaw_acceleration = |mu: f64, m: f64| {
        mu * m / (p.inertia_z * p.wheelbase())
            * p.lf
            * p.cornering_stiffness_front
            * GRAVITY
            * p.lr
            * delta
    };
    let wet = PlantVariation {
        friction_factor: 0.6,
        ..PlantVariation::default()
    };
    let rate = varied_car_rate(&wet, v, delta, BodyForces::default());
    let expected = yaw_acceleration(0.6 * p.friction, p.mass);
    assert!(
        (rate[5] - expected).abs() < 1e-9 * expected.abs(),
        "{} {expected}",
        rate[5]
    );
    let expected = yaw_acceleration(p.friction, 1.25 * p.mass);
    assert!((without[5] - expected).abs() < 1e-9 * expected.abs());
}

#[test]
fn actuator_time_constants_and_rate_limit_reach_the_actuators() {
    // The servo asks for (target - delta) / tau; CommonRoad then clips to the rate limit.
    let slow = PlantVariation {
        steering_time_constant: Some(0.5),
        speed_time_constant: Some(2.0),
        ..PlantVariation::default()
    };
    let model = slow.model(Preset::Car).unwrap();
    let state = [0.0, 0.0, 0.0, 5.0, 0.0, 0.0, 0.0];
    let mut rate = [0.0; 7];
    model.derivative(&state, &[6.0, 0.1], BodyForces::default(), &mut rate);
    assert!((rate[2] - 0.1 / 0.5).abs() < 1e-12);
    assert!((rate[3] - 1.0 / 2.0).abs() < 1e-12);
    let limited = PlantVariation {
        steering_rate_limit: Some(0.05),
        ..PlantVariation::default()
    };
    let model = limited.model(Preset::Car).unwrap();
    model.derivative(&state, &[5.0, 0.1], BodyForces::default(), &mut rate);
    assert!((rate[2] - 0.05).abs() < 1e-12);
    // The hunter's lags: delta' = (delta_cmd - delta) / tau_delta.
    let model = slow.model(Preset::Hunter).unwrap();
    let mut rate = [0.0; 5];
    model.derivative(
        &[0.0, 0.0, 0.0, 1.5, 0.0],
        &[1.5, 0.1],
        BodyForces::default(),
        &mut rate,
    );
    assert!((rate[4] - 0.1 / 0.5).abs() < 1e-12);
}

#[test]
fn steering_bias_turns_a_straight_command_into_a_circle() {
    // The kinematic bicycle (L = 2.6 m) commanded straight at 5 m/s with a bias b turns at
    // yaw rate v tan(b) / L.
    let bias = 0.02;
    let mut plant = VehiclePlant::new(PlantConfig {
        preset: Preset::Kinematic,
        variation: PlantVariation {
            steering_bias: bias,
            ..PlantVariation::default()
        },
        ..PlantConfig::default()
    })
    .unwrap();
    plant.reset(Pose::default(), 5.0);
    let mut last = Pose::default();
    for _ in 0..10 {
        last = plant.step(Command::new(5.0, 0.0), 0.1).unwrap().true_pose;
    }
    let expected = 5.0 * bias.tan() / 2.6 * 1.0;
    assert!(
        (last.yaw - expected).abs() < 1e-12,
        "{} {expected}",
        last.yaw
    );
}

#[test]
fn measurement_delay_reports_the_pose_of_one_step_earlier() {
    let config = PlantConfig {
        preset: Preset::Car,
        variation: PlantVariation {
            measurement_delay: 1,
            ..PlantVariation::default()
        },
        ..PlantConfig::default()
    };
    let mut plant = VehiclePlant::new(config).unwrap();
    let start = Pose::new(1.0, -2.0, 0.3);
    plant.reset(start, 5.0);
    let mut previous_true = start;
    for k in 0..15 {
        let step = plant
            .step(Command::new(5.0, 0.05 * (k as f64).sin()), 0.1)
            .unwrap();
        assert_eq!(step.measured, previous_true, "step {k}");
        assert_ne!(step.true_pose, previous_true);
        previous_true = step.true_pose;
    }
}

#[test]
fn variation_in_a_plant_table_is_read_and_checked() {
    let config: PlantConfig = toml::from_str(
        "preset = \"car\"\n[variation]\nmass_factor = 1.25\nfriction_factor = 0.6\n",
    )
    .unwrap();
    assert_eq!(config.variation.mass_factor, 1.25);
    assert!(VehiclePlant::new(config).is_ok());
    let unknown = toml::from_str::<PlantConfig>("preset = \"car\"\n[variation]\nmass = 1.25\n");
    assert!(unknown.unwrap_err().to_string().contains("mass"));
    let unsupported: PlantConfig =
        toml::from_str("preset = \"kinematic\"\n[variation]\nfriction_factor = 0.6\n").unwrap();
    assert!(matches!(
        VehiclePlant::new(unsupported),
        Err(VehicleError::UnsupportedVariation {
            option: "friction_factor",
            preset: "kinematic"
        })
    ));
}

/// A plant with `terms` on the `car` preset, reset at `pose` at the reference speed.
fn disturbed_car(terms: Vec<DisturbanceTerm>, pose: Pose) -> VehiclePlant {
    let mut plant = VehiclePlant::new(PlantConfig {
        preset: Preset::Car,
        disturbance: DisturbanceConfig { terms },
        ..PlantConfig::default()
    })
    .unwrap();
    plant.reset(pose, Preset::Car.reference_speed());
    plant
}

/// A steering sequence that turns both ways (the commands the twin must see too).
fn weaving_command(k: usize) -> Command {
    Command::new(Preset::Car.reference_speed(), 0.05 * (0.3 * k as f64).sin())
}

#[test]
fn equivalent_effect_is_the_one_step_effect_for_a_pose_disturbance() {
    // A drift of the pose leaves the velocities alone, so the undisturbed twin moves as the
    // same state would without the drift: the two truths agree to rounding.
    let terms = vec![
        DisturbanceTerm {
            channel: DisturbanceChannel::VelocityY,
            signal: Signal::Sinusoid {
                amplitude: 0.2,
                frequency: 0.7,
                phase: 0.3,
            },
        },
        DisturbanceTerm {
            channel: DisturbanceChannel::YawRate,
            signal: Signal::Constant { value: 0.02 },
        },
    ];
    let mut plant = disturbed_car(terms, Pose::new(1.0, -2.0, 0.4));
    for k in 0..200 {
        let step = plant.step(weaving_command(k), 0.1).unwrap();
        for c in 0..3 {
            let (one_step, equivalent) = (
                step.disturbance_effect[c],
                step.equivalent_disturbance_effect[c],
            );
            assert!(
                (one_step - equivalent).abs() < 1e-12,
                "step {k}, channel {c}: {one_step} against {equivalent}"
            );
        }
    }
}

#[test]
fn equivalent_effect_telescopes_to_the_twin_and_carries_what_a_force_built_up() {
    // A lateral force: against an undisturbed plant driven by the same commands, the equivalent
    // yaw effects sum to the difference of the yaws (exactly, by construction of a
    // difference of yaw changes), and each step's position effect is the difference of the two
    // displacements in their own frames. The one-step effect from the same state leaves out
    // the velocities the force has built up, so the two truths part (they agree to rounding
    // for a pose disturbance, above).
    let terms = vec![DisturbanceTerm {
        channel: DisturbanceChannel::LateralForce,
        signal: Signal::Step {
            t0: 1.0,
            value: 800.0,
        },
    }];
    let start = Pose::new(0.0, 0.0, 0.1);
    let mut plant = disturbed_car(terms, start);
    let mut twin = disturbed_car(Vec::new(), start);
    let (mut yaw_sum, mut gap_norm, mut equivalent_norm) = (0.0, 0.0, 0.0);
    for k in 0..100 {
        let (plant_start, twin_start) = (plant.pose(), twin.pose());
        let step = plant.step(weaving_command(k), 0.1).unwrap();
        let twin_end = twin.step(weaving_command(k), 0.1).unwrap().true_pose;
        let own = |from: Pose, to: Pose| {
            let (sin, cos) = from.yaw.sin_cos();
            let (dx, dy) = (to.x - from.x, to.y - from.y);
            (cos * dx + sin * dy, -sin * dx + cos * dy)
        };
        let (px, py) = own(plant_start, step.true_pose);
        let (tx, ty) = own(twin_start, twin_end);
        let (sin, cos) = plant_start.yaw.sin_cos();
        let expected = [
            cos * (px - tx) - sin * (py - ty),
            sin * (px - tx) + cos * (py - ty),
        ];
        for c in 0..2 {
            assert!((step.equivalent_disturbance_effect[c] - expected[c]).abs() < 1e-12);
        }
        yaw_sum += step.equivalent_disturbance_effect[2];
        let yaw_gap = step.true_pose.yaw - twin_end.yaw;
        assert!((yaw_sum - yaw_gap).abs() < 1e-10, "step {k}");
        if k >= 30 {
            for c in 0..3 {
                gap_norm +=
                    (step.disturbance_effect[c] - step.equivalent_disturbance_effect[c]).powi(2);
                equivalent_norm += step.equivalent_disturbance_effect[c].powi(2);
            }
        }
    }
    assert!(equivalent_norm > 0.0);
    assert!(
        gap_norm > 0.01 * equivalent_norm,
        "the truths differ by {gap_norm:e} against {equivalent_norm:e}"
    );
}
