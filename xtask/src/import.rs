//! `cargo xtask import`: a recording (a rosbag2 MCAP bag, or a logger's CSV) to the data-set
//! CSV `run,t,x,y,yaw,v,delta` that `train` reads, resampled onto a uniform grid; and
//! `cargo xtask import --write-fixtures`, which regenerates `fixtures/recordings/`.

use anyhow::Context;
use experiments::import::{RecordingFormat, RecordingImport, import_recording};
use recording::ResampleConfig;
use std::path::PathBuf;
use tracking::dataset_csv::write_dataset;

/// Arguments of the command.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recording: an `.mcap` file, a rosbag2 folder holding one, or a `.csv` file.
    input: Option<PathBuf>,
    /// Input format, `mcap` or `csv` (default: from the file name).
    #[arg(long)]
    format: Option<String>,
    /// A bag's topic of the pose (nav_msgs/msg/Odometry or geometry_msgs/msg/PoseStamped);
    /// default /odom.
    #[arg(long)]
    pose_topic: Option<String>,
    /// A bag's topic of the command (ackermann_msgs/msg/AckermannDriveStamped,
    /// geometry_msgs/msg/Twist or TwistStamped); default /cmd_vel.
    #[arg(long)]
    command_topic: Option<String>,
    /// What a Twist's angular.z is: `steering` (an angle, rad) or `yaw-rate` (rad/s, turned
    /// into delta = atan(L omega / v) with --wheelbase). Required for a Twist or TwistStamped
    /// command topic (ROS means a yaw rate, some robots send the angle); refused for an
    /// Ackermann one.
    #[arg(long)]
    twist_angular: Option<String>,
    /// Wheelbase, m (needed for --twist-angular yaw-rate; refused for an Ackermann topic).
    #[arg(long, allow_negative_numbers = true)]
    wheelbase: Option<f64>,
    /// Below this speed (m/s) a bag's yaw rate gives no steering angle and the previous one is
    /// held; default 0.05.
    #[arg(long, allow_negative_numbers = true)]
    min_speed: Option<f64>,
    /// Grid step of the data set, s.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0.1)]
    dt: f64,
    /// A gap longer than this many grid steps splits the recording into runs.
    #[arg(long, allow_negative_numbers = true, default_value_t = 5)]
    max_gap_steps: usize,
    /// A CSV's column mapping, `key=column` pairs for t, x, y, yaw, v, delta
    /// (`t=stamp,x=pos_x,...`); a key not named reads the column of its own name.
    #[arg(long)]
    columns: Option<String>,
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

fn write_fixtures() -> anyhow::Result<()> {
    let root = crate::cli::workspace_root();
    let fixtures = recording::synthetic::recording_fixtures()?;
    for fixture in &fixtures {
        crate::cli::write_repository_file(&root, fixture.path, &fixture.bytes)?;
        eprintln!("wrote {} ({} bytes)", fixture.path, fixture.bytes.len());
    }
    Ok(())
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.write_fixtures {
        // It reads no recording and writes no data set: a file named with it would be
        // ignored in silence.
        if let Some(path) = args.input.as_deref().or(args.out.as_deref()) {
            anyhow::bail!(
                "--write-fixtures regenerates fixtures/recordings/ and takes no recording or \
                 --out ({} given)",
                path.display()
            );
        }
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
    crate::cli::check_output_file(out, args.force)?;
    crate::cli::refuse_input_as_output(out, &[input])?;
    let format = RecordingFormat::of(input, args.format.as_deref())?;
    let settings = RecordingImport {
        pose_topic: args.pose_topic,
        command_topic: args.command_topic,
        twist_angular: args.twist_angular,
        wheelbase: args.wheelbase,
        min_speed: args.min_speed,
        columns: args.columns,
        resample: ResampleConfig {
            dt: args.dt,
            max_gap_steps: args.max_gap_steps,
        },
    };
    let import = import_recording(input, format, &settings)?;
    say!("{}", import.report);
    write_dataset(out, &import.dataset, args.force)?;
    say!(
        "wrote {} ({} runs, {} samples at dt {} s)",
        out.display(),
        import.dataset.runs.len(),
        import.report.samples(),
        args.dt
    );
    Ok(())
}
