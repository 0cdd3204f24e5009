//! `cargo xtask own-robot`: a robot's recording end to end, measured: the `hunter` preset's
//! drives recorded as a rosbag2 bag with 2 ms of stamp jitter, imported, fitted with the
//! control recipe, and compared with the recipe fitted on the clean generated data (2 s yaw
//! skill on held-out runs, closed-loop IAE on a 1 m offset line and the double shift at the
//! preset's speed).

use crate::cli;
use anyhow::Context;
use experiments::own_robot::{OwnRobotConfig, run_study};
use std::path::PathBuf;
use tracking::Scenario;
use tracking::vehicle_sim::{Preset, ReferenceConfig};

/// Arguments of the command.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Vehicle preset of the robot.
    #[arg(long, default_value = "hunter")]
    preset: String,
    /// Half-width of the uniform stamp jitter, s.
    #[arg(long, default_value_t = 0.002)]
    jitter: f64,
    /// Seed of the drives and the jitter.
    #[arg(long, default_value_t = 3)]
    seed: u64,
    /// Also write the recorded bag here (`.mcap`).
    #[arg(long)]
    bag: Option<PathBuf>,
    /// Overwrite the bag if it exists.
    #[arg(long)]
    force: bool,
}

/// The scenarios of the study for `preset`: the repository's line and double shift, driven by
/// that preset at its reference speed, the line starting 1 m off.
fn scenarios(preset: Preset) -> anyhow::Result<Vec<Scenario>> {
    let speed = preset.reference_speed();
    let mut out = Vec::new();
    for (name, text) in cli::SCENARIOS {
        if name != "line" && name != "double_shift" {
            continue;
        }
        let mut scenario =
            Scenario::from_toml(text).with_context(|| format!("built-in scenario {name}"))?;
        scenario.plant.preset = preset;
        scenario.run.initial_speed = Some(speed);
        scenario.reference = match scenario.reference {
            ReferenceConfig::Line { heading, .. } => ReferenceConfig::Line {
                start: [0.0, 1.0],
                heading,
                speed,
            },
            ReferenceConfig::DoubleShift { x_start, x_end, .. } => ReferenceConfig::DoubleShift {
                x_start,
                x_end,
                speed,
            },
            other => other,
        };
        scenario.name = format!("{name}_{}", preset.name());
        scenario.validate()?;
        out.push(scenario);
    }
    Ok(out)
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let preset: Preset = args.preset.parse()?;
    if let Some(path) = args
        .bag
        .as_ref()
        .filter(|path| path.exists() && !args.force)
    {
        anyhow::bail!("{} exists; pass --force to overwrite it", path.display());
    }
    let config = OwnRobotConfig {
        preset,
        jitter: args.jitter,
        seed: args.seed,
        ..OwnRobotConfig::default()
    };
    let spec = cli::built_in_spec(cli::CONTROL_LIFTING, "control.toml")?;
    let scenarios = scenarios(preset)?;
    let (study, bag) = run_study(&config, &spec, &scenarios, &["mpc", "apet-mpc"])?;
    println!(
        "{} runs of {} s of the {} preset recorded: Odometry at {} Hz, commands every {} s, stamps jittered by +-{} ms",
        config.training_runs + config.held_out_runs,
        config.duration,
        preset.name(),
        config.pose_rate_hz,
        config.dt,
        1e3 * config.jitter
    );
    println!("{}", study.import);
    println!(
        "{} runs imported; {} fitted, {} held out\n",
        study.imported_runs, config.training_runs, config.held_out_runs
    );
    print!("{}", study.table());
    if let Some(path) = &args.bag {
        std::fs::write(path, &bag).with_context(|| format!("cannot write {}", path.display()))?;
        println!("wrote {} ({} bytes)", path.display(), bag.len());
    }
    Ok(())
}
