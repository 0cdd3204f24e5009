//! A user's robot end to end, measured: a preset's near-operation drives recorded as a
//! rosbag2 MCAP bag with jittered stamps (Odometry at 50 Hz, AckermannDriveStamped at 10 Hz),
//! imported onto the 0.1 s grid, fitted with the control recipe, and compared with the same
//! recipe fitted on the clean generated data: the 2 s yaw skill on held-out runs and the
//! closed-loop IAE on the scenarios passed in.

use crate::ExperimentsError;
use crate::control_model::fit_control_model_to;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;
use tracking::koopman_edmd::{EvaluationConfig, KoopmanModel, ModelSpec, h_step_scores};
use tracking::metrics::RunMetrics;
use tracking::recording::cdr::{MessageType, encode_ackermann, encode_odometry};
use tracking::recording::{BagCompression, BagImportConfig, BagWriter, ImportReport, import_mcap};
use tracking::tracking_core::{Command, Dataset, Plant, Pose};
use tracking::vehicle_sim::{
    DataConfig, PlantConfig, Preset, Profile, ReferenceConfig, VehiclePlant, generate,
};
use tracking::{ControllerKind, Scenario, run_scenario};

/// What the study records and compares.
#[derive(Debug, Clone, PartialEq)]
pub struct OwnRobotConfig {
    /// The robot.
    pub preset: Preset,
    /// Runs fitted.
    pub training_runs: usize,
    /// Runs held out for the yaw skill (the last ones of the recording).
    pub held_out_runs: usize,
    /// Length of a run, s.
    pub duration: f64,
    /// Control step of the commands and of the model, s.
    pub dt: f64,
    /// Pose rate of the recording, Hz (a multiple of `1 / dt`).
    pub pose_rate_hz: f64,
    /// Half-width of the uniform stamp jitter, s.
    pub jitter: f64,
    /// Seed of the drives and of the jitter.
    pub seed: u64,
}

impl Default for OwnRobotConfig {
    /// The `hunter` preset: 40 + 10 runs of 45 s, commands at 10 Hz, poses at 50 Hz, 2 ms of
    /// jitter.
    fn default() -> Self {
        Self {
            preset: Preset::Hunter,
            training_runs: 40,
            held_out_runs: 10,
            duration: 45.0,
            dt: 0.1,
            pose_rate_hz: 50.0,
            jitter: 0.002,
            seed: 3,
        }
    }
}

impl OwnRobotConfig {
    /// The clean generated drives: near-operation commands held `dt`, the preset's plant.
    pub fn data_config(&self) -> DataConfig {
        DataConfig {
            preset: self.preset,
            runs: self.training_runs + self.held_out_runs,
            duration: self.duration,
            dt: self.dt,
            seed: self.seed,
            profile: Profile::Operation,
            ..DataConfig::default()
        }
    }
}

/// Pause between two runs in the recording, s: longer than the import's gap rule (5 steps),
/// so the import splits the runs where they were.
const RUN_PAUSE: f64 = 2.0;

/// Records the command sequences of `clean` on the preset's plant as a rosbag2 bag: each run
/// driven again from its first pose at the preset's reference speed (as the operation profile
/// starts), the commands published every `dt` and the poses sampled at `pose_rate_hz`, every
/// sample instant and command change moved by a uniform jitter of `config.jitter` (the plant
/// integrates between the jittered instants, and the stamps tell them), runs separated by a
/// pause of 2 s.
///
/// # Errors
/// The simulator's error (a diverged run), or the writer's.
pub fn record_bag(clean: &Dataset, config: &OwnRobotConfig) -> Result<Vec<u8>, ExperimentsError> {
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ 0x6a09_e667_f3bc_c908);
    let mut jitter = || config.jitter * (2.0 * rng.random::<f64>() - 1.0);
    let mut bag = BagWriter::new(BagCompression::Zstd)?;
    let odom = bag.add_topic("/odom", MessageType::Odometry)?;
    let cmd = bag.add_topic("/ackermann_cmd", MessageType::AckermannDriveStamped)?;
    let per_step = (config.pose_rate_hz * config.dt).round().max(1.0) as usize;
    let pose_period = config.dt / per_step as f64;
    let mut run_start = 1.0;
    for run in &clean.runs {
        let mut plant = VehiclePlant::new(PlantConfig {
            preset: config.preset,
            ..PlantConfig::default()
        })?;
        let start = Pose::from_slice(&run.outputs[0]).unwrap_or_default();
        let speed = config.preset.reference_speed();
        plant.reset(start, speed);
        // Events in time order: pose samples and command changes, each at its jittered instant.
        let mut events: Vec<(f64, Event)> = Vec::new();
        for (k, input) in run.inputs.iter().enumerate() {
            let command = Command::from_slice(input).unwrap_or_default();
            events.push((k as f64 * config.dt + jitter(), Event::Command(command)));
        }
        for j in 0..=run.inputs.len() * per_step {
            let t = j as f64 * pose_period;
            let t = if j == 0 { 0.0 } else { t + jitter() };
            events.push((t, Event::Pose));
        }
        events.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut now = events[0].0.min(0.0);
        let mut command = Command::new(speed, 0.0);
        for (t, event) in events {
            if t > now {
                plant
                    .step(command, t - now)
                    .map_err(ExperimentsError::Prediction)?;
                now = t;
            }
            let stamp = run_start + t;
            let log_time = (stamp * 1e9).round() as u64;
            match event {
                Event::Command(next) => {
                    command = next;
                    bag.write(cmd, log_time, &encode_ackermann(stamp, next.v, next.delta))?;
                }
                Event::Pose => {
                    let pose = plant.pose();
                    let message = encode_odometry(stamp, pose.x, pose.y, pose.yaw, command.v);
                    bag.write(odom, log_time, &message)?;
                }
            }
        }
        run_start += run.inputs.len() as f64 * config.dt + RUN_PAUSE;
    }
    Ok(bag.finish()?)
}

#[derive(Debug, Clone, Copy)]
enum Event {
    Command(Command),
    Pose,
}

/// The import settings of the recorded bag: its topics, the model's grid.
pub fn import_config(config: &OwnRobotConfig) -> BagImportConfig {
    let mut import = BagImportConfig::new("/odom", "/ackermann_cmd");
    import.resample.dt = config.dt;
    import
}

/// One model's figures.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelFigures {
    /// What it was fitted on.
    pub name: &'static str,
    /// Skill of the 2 s yaw prediction on its held-out runs, %.
    pub yaw_skill_2s: f64,
    /// Closed-loop IAE per (scenario, controller), m s.
    pub iae: Vec<(String, &'static str, f64)>,
}

/// The study's result.
#[derive(Debug, Clone)]
pub struct OwnRobotStudy {
    /// What the import read.
    pub import: ImportReport,
    /// Runs the import produced.
    pub imported_runs: usize,
    /// The model fitted on the imported recording.
    pub imported: ModelFigures,
    /// The model fitted on the clean generated data.
    pub clean: ModelFigures,
}

/// Splits a data set into its first `training` runs and the rest.
fn split(data: &Dataset, training: usize) -> (Dataset, Dataset) {
    let (a, b) = data.runs.split_at(training.min(data.runs.len()));
    (Dataset { runs: a.to_vec() }, Dataset { runs: b.to_vec() })
}

/// Fits `spec` on `training` by the control recipe ([`fit_control_model_to`]: the stride to
/// the control step, the mirror copies and the recipe's stability option), scores the 2 s yaw
/// on `held_out` and runs `controllers` on `scenarios`.
fn figures(
    name: &'static str,
    training: Dataset,
    held_out: &Dataset,
    spec: &ModelSpec,
    scenarios: &[Scenario],
    controllers: &[&'static str],
) -> Result<(KoopmanModel, ModelFigures), ExperimentsError> {
    let model = fit_control_model_to(training, spec)?;
    let horizon = (2.0 / tracking::tracking_core::Model::sample_time(&model)).round() as usize;
    let scores = h_step_scores(
        &model,
        held_out,
        &EvaluationConfig {
            horizons: vec![horizon],
            first_start: 0,
        },
    )?;
    let yaw_skill_2s = scores.scores[2][0].nrmse_skill;
    let shared: Arc<KoopmanModel> = Arc::new(model.clone());
    let mut iae = Vec::new();
    for scenario in scenarios {
        for controller in controllers {
            let kind = ControllerKind::by_name(controller)?;
            let log = run_scenario(scenario, kind, &scenario.controller, shared.clone())?;
            iae.push((
                scenario.name.clone(),
                *controller,
                RunMetrics::from_log(&log).iae,
            ));
        }
    }
    Ok((
        model,
        ModelFigures {
            name,
            yaw_skill_2s,
            iae,
        },
    ))
}

/// Runs the study: generates the clean drives, records them as a jittered bag, imports it,
/// fits both models with `spec` and scores them (`controllers` on every scenario, whose
/// plant preset should be the study's).
///
/// # Errors
/// The wrapped error of the generation, recording, import, fits or runs; an import that does
/// not give back one run per recorded run is [`ExperimentsError::InvalidParameter`].
pub fn run_study(
    config: &OwnRobotConfig,
    spec: &ModelSpec,
    scenarios: &[Scenario],
    controllers: &[&'static str],
) -> Result<(OwnRobotStudy, Vec<u8>), ExperimentsError> {
    // A stamp jitter of half a pose period or more reorders the samples: the study measures
    // the import on a recording whose stamps still tell the order.
    let half_pose_period = 0.5 / config.pose_rate_hz;
    if !(config.jitter.is_finite() && config.jitter >= 0.0 && config.jitter < half_pose_period) {
        return Err(ExperimentsError::Core(
            tracking::tracking_core::CoreError::InvalidData {
                what: "jitter",
                reason: format!(
                    "{} s must be non-negative and below half the pose period, {} s at {} Hz",
                    tracking::tracking_core::ReadableNumber(config.jitter),
                    tracking::tracking_core::ReadableNumber(half_pose_period),
                    config.pose_rate_hz
                ),
            },
        ));
    }
    let clean = generate(&config.data_config())?;
    let bag = record_bag(&clean, config)?;
    let imported = import_mcap(&bag, &import_config(config))?;
    let runs = imported.dataset.runs.len();
    if runs != clean.runs.len() {
        return Err(ExperimentsError::InvalidParameter {
            name: "imported runs",
            expected: "one per recorded run",
            value: runs as f64,
        });
    }
    let (imported_training, imported_held_out) = split(&imported.dataset, config.training_runs);
    let (clean_training, clean_held_out) = split(&clean, config.training_runs);
    let (_, imported_figures) = figures(
        "imported recording",
        imported_training,
        &imported_held_out,
        spec,
        scenarios,
        controllers,
    )?;
    let (_, clean_figures) = figures(
        "clean generated data",
        clean_training,
        &clean_held_out,
        spec,
        scenarios,
        controllers,
    )?;
    Ok((
        OwnRobotStudy {
            import: imported.report,
            imported_runs: runs,
            imported: imported_figures,
            clean: clean_figures,
        },
        bag,
    ))
}

impl OwnRobotStudy {
    /// The figures as a Markdown table with the targets checked: yaw skill at most 10 %,
    /// IAE within 10 % of the clean model's.
    pub fn table(&self) -> String {
        let mut text = String::from(
            "| model | 2 s yaw skill (held-out) | scenario | controller | IAE, m s | IAE / clean |\n|---|---|---|---|---|---|\n",
        );
        for figures in [&self.imported, &self.clean] {
            for ((scenario, controller, iae), (_, _, clean)) in
                figures.iae.iter().zip(&self.clean.iae)
            {
                text.push_str(&format!(
                    "| {} | {:.2} % | {scenario} | {controller} | {iae:.4} | {:.3} |\n",
                    figures.name,
                    figures.yaw_skill_2s,
                    iae / clean
                ));
            }
        }
        let worst_ratio = self
            .imported
            .iae
            .iter()
            .zip(&self.clean.iae)
            .map(|((_, _, a), (_, _, b))| a / b)
            .fold(0.0_f64, f64::max);
        text.push_str(&format!(
            "\ntargets: 2 s yaw skill {:.2} % (<= 10 %: {}), worst IAE ratio {:.3} (<= 1.10: {})\n",
            self.imported.yaw_skill_2s,
            if self.imported.yaw_skill_2s <= 10.0 {
                "met"
            } else {
                "missed"
            },
            worst_ratio,
            if worst_ratio <= 1.10 { "met" } else { "missed" },
        ));
        text
    }
}

/// `scenario` driven by `preset` at its reference speed, a line starting 1 m off, named
/// `<name>_<preset>`: the study's scenarios made from the repository's line and double shift.
///
/// # Errors
/// When the changed scenario does not validate.
pub fn robot_scenario(scenario: &Scenario, preset: Preset) -> Result<Scenario, ExperimentsError> {
    let speed = preset.reference_speed();
    let mut scenario = scenario.clone();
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
    scenario.name = format!("{}_{}", scenario.name, preset.name());
    scenario.validate()?;
    Ok(scenario)
}

/// What `cargo xtask own-robot` prints: the recording, the import's report, the split and the
/// [`OwnRobotStudy::table`].
pub fn console_report(config: &OwnRobotConfig, study: &OwnRobotStudy) -> String {
    format!(
        "{} runs of {} s of the {} preset recorded: Odometry at {} Hz, commands every {} s, stamps jittered by +-{} ms\n{}\n{} runs imported; {} fitted, {} held out\n\n{}",
        config.training_runs + config.held_out_runs,
        config.duration,
        config.preset.name(),
        config.pose_rate_hz,
        config.dt,
        1e3 * config.jitter,
        study.import,
        study.imported_runs,
        config.training_runs,
        config.held_out_runs,
        study.table()
    )
}
