//! `cargo xtask`: the project's commands (data generation, simulation, training, evaluation,
//! closed-loop tracking, the paper's reproduction, fixtures). Each command module parses its
//! arguments and calls the `experiments` or `tracking` library; no command imports another.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// `println!` that does not panic when the reader has gone (`cargo xtask evaluate ... | head`):
/// see [`cli::say`]. Defined before the modules so that each of them can use it.
macro_rules! say {
    ($($arg:tt)*) => {
        $crate::cli::say(format_args!($($arg)*))
    };
}

mod cli;
mod evaluate;
mod fixtures;
mod generate_data;
mod import;
mod own_robot;
mod reproduce;
mod robustness;
mod simulate;
mod sweep;
mod track;
mod train;

#[derive(Debug, Parser)]
#[command(
    name = "cargo xtask",
    about = "Data-driven trajectory tracking: project commands"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Generate a training or test data set (CSV `run,t,x,y,yaw,v,delta`).
    GenerateData(generate_data::Args),
    /// Integrate one vehicle model over a CSV of held inputs.
    Simulate(simulate::Args),
    /// Fit a Koopman model to a data set.
    Train(train::Args),
    /// Evaluate a model's h-step predictions against baselines (Table 1).
    Evaluate(evaluate::Args),
    /// Run one controller on one scenario in closed loop.
    Track(track::Args),
    /// Regenerate the paper's experiments, tables and figures.
    Reproduce(reproduce::Args),
    /// Monte Carlo over disturbance seeds and initial offsets.
    Sweep(sweep::Args),
    /// The robustness suite: every controller on noise, disturbance and plant-variation cases.
    Robustness(robustness::Args),
    /// Regenerate everything under `fixtures/`.
    Fixtures(fixtures::Args),
    /// Import a recording (rosbag2 MCAP or a logger's CSV) as a data set on a uniform grid.
    Import(import::Args),
    /// A robot's jittered recording imported, fitted and compared with its clean data.
    OwnRobot(own_robot::Args),
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        // Help and version are what was asked for; they print as clap writes them.
        Err(error) if !error.use_stderr() => error.exit(),
        Err(error) => {
            eprintln!("error: {}", one_line_usage_error(&error.to_string()));
            return ExitCode::from(2);
        }
    };
    let result = match cli.command {
        Command::GenerateData(args) => generate_data::run(args),
        Command::Simulate(args) => simulate::run(args),
        Command::Train(args) => train::run(args),
        Command::Evaluate(args) => evaluate::run(args),
        Command::Track(args) => track::run(args),
        Command::Reproduce(args) => reproduce::run(args),
        Command::Sweep(args) => sweep::run(args),
        Command::Robustness(args) => robustness::run(args),
        Command::Fixtures(args) => fixtures::run(args),
        Command::Import(args) => import::run(args),
        Command::OwnRobot(args) => own_robot::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {}", one_line_report(&error));
            ExitCode::FAILURE
        }
    }
}

/// clap's message in one line: its first line without clap's own `error: `, and the tip
/// that follows it (the usage and the pointer to `--help` are left out).
fn one_line_usage_error(message: &str) -> String {
    let mut lines = message
        .lines()
        .map(str::trim)
        .filter(|line| !line.is_empty() && !line.starts_with("Usage:"))
        .filter(|line| !line.starts_with("For more information"));
    let first = lines.next().unwrap_or("bad arguments");
    let first = first.strip_prefix("error: ").unwrap_or(first);
    match lines.next() {
        Some(tip) => format!("{first} ({tip}); see --help"),
        None => format!("{first}; see --help"),
    }
}

/// One line naming the problem with its causes, each cause once. The library crates' messages
/// end with their source's message (so a caller printing `{}` sees the whole reason) and also
/// return it from `source()`; `anyhow`'s `{:#}` would print that tail twice, so a cause whose
/// message the line already ends with is left out.
fn one_line_report(error: &anyhow::Error) -> String {
    let mut line = String::new();
    let mut previous = String::new();
    for cause in error.chain() {
        let message = cause.to_string();
        if !previous.ends_with(&message) {
            if !line.is_empty() {
                line.push_str(": ");
            }
            line.push_str(&message);
        }
        previous = message;
    }
    line
}

#[cfg(test)]
mod tests {
    use super::one_line_report;

    /// A library-style error: its message ends with its source's, which it also returns.
    #[derive(Debug)]
    struct Outer(Inner);

    #[derive(Debug)]
    struct Inner;

    impl std::fmt::Display for Outer {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            write!(f, "model file m.bin: {}", self.0)
        }
    }

    impl std::fmt::Display for Inner {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str("payload is 76 bytes, its header declares 29569")
        }
    }

    impl std::error::Error for Outer {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            Some(&self.0)
        }
    }

    impl std::error::Error for Inner {}

    #[test]
    fn a_cause_the_message_already_ends_with_is_printed_once() {
        let error = anyhow::Error::new(Outer(Inner)).context("cannot load the model");
        assert_eq!(
            one_line_report(&error),
            "cannot load the model: model file m.bin: payload is 76 bytes, its header declares 29569"
        );
    }

    #[test]
    fn a_cause_the_message_does_not_repeat_is_kept() {
        let error = anyhow::anyhow!("missing column \"run\"").context("cannot read data set d.csv");
        assert_eq!(
            one_line_report(&error),
            "cannot read data set d.csv: missing column \"run\""
        );
    }
}
