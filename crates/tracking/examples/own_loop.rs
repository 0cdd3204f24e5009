//! The controller in your own loop, as a robot's node would run it: reads `t,x,y,yaw[,v]`
//! pose lines (a file or stdin) and writes `t,v,delta,status` command lines to stdout.
//!
//! ```sh
//! cargo run -p tracking --example own_loop -- --scenario fixtures/scenarios/line.toml \
//!     --model fixtures/models/control_car.bin --poses fixtures/poses/line_jittered.csv
//! ```
//!
//! Options: `--controller NAME` (default `rbf-apet-mpc`), `--jitter-tolerance F` (fraction of
//! a step, default 0.15), `--max-gap-steps N` (default 5); each at most once. A bad line or
//! file, or a stream that ends without a pose, prints one `error:` line and exits with status 1.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use tracking::live::{LiveConfig, LiveController, open_pose_file, run_pose_stream};

const USAGE: &str = "usage: own_loop --scenario S.toml --model M.bin [--controller NAME] \
[--poses POSES.csv] [--jitter-tolerance F] [--max-gap-steps N]";

/// The options, each taking a value.
const OPTIONS: [&str; 6] = [
    "--scenario",
    "--model",
    "--controller",
    "--poses",
    "--jitter-tolerance",
    "--max-gap-steps",
];

/// The command line.
pub(crate) struct Args {
    pub(crate) scenario: PathBuf,
    pub(crate) model: PathBuf,
    pub(crate) controller: Option<String>,
    pub(crate) poses: Option<PathBuf>,
    pub(crate) config: LiveConfig,
}

/// Reads the options (the tests of `tracking` compile this file in to call it).
pub(crate) fn parse_args(mut args: impl Iterator<Item = String>) -> Result<Args, String> {
    let (mut scenario, mut model, mut controller, mut poses) = (None, None, None, None);
    let mut config = LiveConfig::default();
    let mut given: Vec<String> = Vec::new();
    while let Some(flag) = args.next() {
        // A repeated option would silently take its last value (`--model a --model b` runs
        // b): which one was meant is the user's to say.
        if OPTIONS.contains(&flag.as_str()) {
            if given.contains(&flag) {
                return Err(format!("{flag} is given twice; give each option once"));
            }
            given.push(flag.clone());
        }
        let mut value = || args.next().ok_or_else(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--scenario" => scenario = Some(PathBuf::from(value()?)),
            "--model" => model = Some(PathBuf::from(value()?)),
            "--controller" => controller = Some(value()?),
            "--poses" => poses = Some(PathBuf::from(value()?)),
            "--jitter-tolerance" => {
                let text = value()?;
                config.jitter_tolerance = text
                    .parse()
                    .map_err(|_| format!("--jitter-tolerance {text:?} is not a number"))?;
            }
            "--max-gap-steps" => {
                let text = value()?;
                config.max_gap_steps = text
                    .parse()
                    .map_err(|_| format!("--max-gap-steps {text:?} is not a count"))?;
            }
            other => return Err(format!("unknown option {other:?}; {USAGE}")),
        }
    }
    Ok(Args {
        scenario: scenario.ok_or_else(|| format!("--scenario is required; {USAGE}"))?,
        model: model.ok_or_else(|| format!("--model is required; {USAGE}"))?,
        controller,
        poses,
        config,
    })
}

/// Runs the loop for `arguments`, writing the command lines to `stdout` (the tests pass a
/// buffer).
pub(crate) fn run(arguments: Vec<String>, mut stdout: impl Write) -> Result<(), String> {
    if arguments.iter().any(|a| a == "--help" || a == "-h") {
        return writeln!(stdout, "{USAGE}").map_err(|error| format!("stdout: {error}"));
    }
    let args = parse_args(arguments.into_iter())?;
    let mut controller = LiveController::from_files(
        &args.scenario,
        &args.model,
        args.controller.as_deref(),
        args.config,
    )
    .map_err(|error| error.to_string())?;
    for warning in controller.model_warnings() {
        let _ = writeln!(std::io::stderr(), "warning: {warning}");
    }
    let summary = match &args.poses {
        Some(path) => {
            // Opened (and a directory refused) before the command header is written.
            let file = open_pose_file(path).map_err(|error| error.to_string())?;
            run_pose_stream(&mut controller, file, stdout)
        }
        None => run_pose_stream(&mut controller, std::io::stdin().lock(), stdout),
    }
    .map_err(|error| error.to_string())?;
    let mut stderr = std::io::stderr().lock();
    // The summary goes to stderr so that stdout stays the command stream.
    let _ = writeln!(
        stderr,
        "{}: {} poses, {} commands computed ({} late), {} held, {} restarts, {} fallbacks, {} \
         instants missed",
        controller.kind().name(),
        summary.poses,
        summary.computed,
        summary.late,
        summary.holding,
        summary.restarts,
        summary.fallbacks,
        summary.missed
    );
    if summary.missed > 0 {
        // Every controller pays for it: the model steps at the grid, the loop at the poses.
        let _ = writeln!(
            stderr,
            "warning: {} grid instants had no pose of their own: the poses come slower than the \
             model's {} s step (or were dropped), so the controller runs at the pose rate on a \
             model of the step's; give poses at least as often as the step, or fit a model at \
             the pose rate",
            summary.missed,
            controller.control_dt()
        );
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(std::env::args().skip(1).collect(), std::io::stdout().lock()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("error: {message}");
            ExitCode::FAILURE
        }
    }
}
