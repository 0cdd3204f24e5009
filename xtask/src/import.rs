//! `cargo xtask import`: a recording (a rosbag2 MCAP bag, or a logger's CSV) to the data-set
//! CSV `run,t,x,y,yaw,v,delta` that `train` reads, resampled onto a uniform grid; and
//! `cargo xtask import --write-fixtures`, which regenerates `fixtures/recordings/`.

use anyhow::Context;
use recording::{
    BagImportConfig, ColumnMapping, Import, ResampleConfig, TwistAngular, import_csv, import_mcap,
};
use std::path::{Path, PathBuf};
use tracking::dataset_csv::{write_atomically, write_dataset};

/// Arguments of the command.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recording: an `.mcap` file, a rosbag2 folder holding one, or a `.csv` file.
    input: Option<PathBuf>,
    /// Input format, `mcap` or `csv` (default: from the file name).
    #[arg(long)]
    format: Option<String>,
    /// Topic of the pose (nav_msgs/msg/Odometry or geometry_msgs/msg/PoseStamped).
    #[arg(long, default_value = "/odom")]
    pose_topic: String,
    /// Topic of the command (ackermann_msgs/msg/AckermannDriveStamped,
    /// geometry_msgs/msg/Twist or TwistStamped).
    #[arg(long, default_value = "/cmd_vel")]
    command_topic: String,
    /// What a Twist's angular.z is: `steering` (an angle, rad) or `yaw-rate` (rad/s, turned
    /// into delta = atan(L omega / v) with --wheelbase).
    #[arg(long, default_value = "steering")]
    twist_angular: String,
    /// Wheelbase, m (needed for --twist-angular yaw-rate).
    #[arg(long)]
    wheelbase: Option<f64>,
    /// Below this speed (m/s) a yaw rate gives no steering angle and the previous one is held.
    #[arg(long, default_value_t = 0.05)]
    min_speed: f64,
    /// Grid step of the data set, s.
    #[arg(long, default_value_t = 0.1)]
    dt: f64,
    /// A gap longer than this many grid steps splits the recording into runs.
    #[arg(long, default_value_t = 5)]
    max_gap_steps: usize,
    /// CSV column mapping, `key=column` pairs for t, x, y, yaw, v, delta
    /// (`t=stamp,x=pos_x,...`); a key not named reads the column of its own name.
    #[arg(long, default_value = "")]
    columns: String,
    /// Output data-set CSV.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Overwrite the output file if it exists.
    #[arg(long)]
    force: bool,
    /// Regenerate the recordings under `fixtures/recordings/` instead of importing.
    #[arg(long)]
    write_fixtures: bool,
}

/// The recording's format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Format {
    Mcap,
    Csv,
}

fn format_of(input: &Path, given: Option<&str>) -> anyhow::Result<Format> {
    match given {
        Some("mcap") => return Ok(Format::Mcap),
        Some("csv") => return Ok(Format::Csv),
        Some(other) => anyhow::bail!("unknown --format {other:?} (expected mcap or csv)"),
        None => {}
    }
    if input.is_dir() {
        return Ok(Format::Mcap);
    }
    match input.extension().and_then(|e| e.to_str()) {
        Some("mcap") => Ok(Format::Mcap),
        Some("csv") => Ok(Format::Csv),
        _ => anyhow::bail!(
            "cannot tell the format of {} from its name: pass --format mcap or --format csv",
            input.display()
        ),
    }
}

/// The `.mcap` file of a rosbag2 folder (the only one in it), or the path itself.
fn mcap_file(input: &Path) -> anyhow::Result<PathBuf> {
    if !input.is_dir() {
        return Ok(input.to_owned());
    }
    let mut found: Vec<PathBuf> = std::fs::read_dir(input)
        .with_context(|| format!("cannot read folder {}", input.display()))?
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|path| path.extension().is_some_and(|e| e == "mcap"))
        .collect();
    found.sort();
    match found.len() {
        1 => Ok(found.remove(0)),
        0 => anyhow::bail!("folder {} holds no .mcap file", input.display()),
        n => anyhow::bail!(
            "folder {} holds {n} .mcap files: name one of them",
            input.display()
        ),
    }
}

fn twist_angular(text: &str) -> anyhow::Result<TwistAngular> {
    match text {
        "steering" => Ok(TwistAngular::SteeringAngle),
        "yaw-rate" => Ok(TwistAngular::YawRate),
        other => anyhow::bail!("unknown --twist-angular {other:?} (expected steering or yaw-rate)"),
    }
}

fn write_fixtures() -> anyhow::Result<()> {
    let root = crate::cli::workspace_root();
    let fixtures = recording::synthetic::recording_fixtures()?;
    for fixture in &fixtures {
        let path = root.join(fixture.path);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("cannot create {}", parent.display()))?;
        }
        write_atomically(&path, &fixture.bytes, true)?;
        eprintln!("wrote {} ({} bytes)", fixture.path, fixture.bytes.len());
    }
    Ok(())
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.write_fixtures {
        return write_fixtures();
    }
    let input = args
        .input
        .as_deref()
        .context("no recording given (cargo xtask import FILE --out DATA.csv)")?;
    let out = args
        .out
        .as_deref()
        .context("no output file given (--out DATA.csv)")?;
    if out.exists() && !args.force {
        anyhow::bail!(
            "output file {} already exists (pass --force to overwrite)",
            out.display()
        );
    }
    let resample = ResampleConfig {
        dt: args.dt,
        max_gap_steps: args.max_gap_steps,
    };
    let format = format_of(input, args.format.as_deref())?;
    let import: Import = match format {
        Format::Mcap => {
            let path = mcap_file(input)?;
            let bytes =
                std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
            let config = BagImportConfig {
                pose_topic: args.pose_topic.clone(),
                command_topic: args.command_topic.clone(),
                twist_angular: twist_angular(&args.twist_angular)?,
                wheelbase: args.wheelbase,
                min_speed: args.min_speed,
                resample,
            };
            import_mcap(&bytes, &config).with_context(|| path.display().to_string())?
        }
        Format::Csv => {
            let mapping = ColumnMapping::parse(&args.columns)?;
            let file = std::fs::File::open(input)
                .with_context(|| format!("cannot read {}", input.display()))?;
            import_csv(std::io::BufReader::new(file), &mapping, &resample)
                .with_context(|| input.display().to_string())?
        }
    };
    println!("{}", import.report);
    write_dataset(out, &import.dataset, args.force)?;
    println!(
        "wrote {} ({} runs, {} samples at dt {} s)",
        out.display(),
        import.dataset.runs.len(),
        import.report.samples(),
        args.dt
    );
    Ok(())
}
