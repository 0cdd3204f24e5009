//! `cargo xtask own-robot`: a robot's recording end to end, measured: the `hunter` preset's
//! drives recorded as a rosbag2 bag with 2 ms of stamp jitter, imported, fitted with the
//! control recipe, and compared with the recipe fitted on the clean generated data (2 s yaw
//! skill on held-out runs, closed-loop IAE on a 1 m offset line and the double shift at the
//! preset's speed).

use crate::cli;
use anyhow::Context;
use experiments::own_robot::{OwnRobotConfig, console_report, robot_scenario, run_study};
use std::path::PathBuf;
use tracking::vehicle_sim::Preset;

/// Arguments of the command.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Vehicle preset of the robot.
    #[arg(long, default_value = "hunter")]
    preset: String,
    /// Half-width of the uniform stamp jitter, s.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0.002)]
    jitter: f64,
    /// Seed of the drives and the jitter.
    #[arg(long, allow_negative_numbers = true, default_value_t = 3)]
    seed: u64,
    /// Also write the recorded bag here (`.mcap`).
    #[arg(long)]
    bag: Option<PathBuf>,
    /// Overwrite the bag if it exists.
    #[arg(long)]
    force: bool,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let preset: Preset = args.preset.parse()?;
    if let Some(bag) = &args.bag {
        crate::cli::check_output_file(bag, args.force)?;
    }
    let config = OwnRobotConfig {
        preset,
        jitter: args.jitter,
        seed: args.seed,
        ..OwnRobotConfig::default()
    };
    let spec = cli::built_in_spec(cli::CONTROL_LIFTING, "control.toml")?;
    // The repository's line and double shift, driven by the robot.
    let scenarios = cli::built_in_scenarios(&["line", "double_shift"])?
        .iter()
        .map(|scenario| robot_scenario(scenario, preset))
        .collect::<Result<Vec<_>, _>>()?;
    let (study, bag) = run_study(&config, &spec, &scenarios, &["mpc", "apet-mpc"])?;
    say!("{}", console_report(&config, &study).trim_end_matches('\n'));
    if let Some(path) = &args.bag {
        std::fs::write(path, &bag).with_context(|| format!("cannot write {}", path.display()))?;
        say!("wrote {} ({} bytes)", path.display(), bag.len());
    }
    Ok(())
}
