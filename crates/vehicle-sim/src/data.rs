//! Training data (paper section 5.1): random-command runs of a preset, as a
//! `tracking_core::Dataset` of measured poses `[x, y, yaw]` and held commands `[v, delta]`.

use crate::disturbance::MeasurementNoise;
use crate::error::VehicleError;
use crate::plant::{PlantConfig, VehiclePlant};
use crate::vehicle::{DataRanges, Preset, Profile};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tracking_core::CoreError;
use tracking_core::{Command, Dataset, InputBounds, Plant, Pose, Run};

/// Most transitions of one run, 1,000,000: the cap the scenario loader puts on a run's control
/// steps (`MAX_RUN_STEPS` of `tracking::scenario`), 5.6 hours at the default 0.02 s. A run's
/// samples are allocated up front, so a `duration / dt` that gives more is refused by
/// [`DataConfig::validate`] rather than failing an allocation.
pub const MAX_DATA_RUN_TRANSITIONS: usize = 1_000_000;

/// Most transitions of a whole data set, 10,000,000: ten runs of [`MAX_DATA_RUN_TRANSITIONS`], the
/// cap the recording importer puts on an imported data set (`ResampleConfig::MAX_TOTAL_STEPS`
/// of `recording`). A transition takes some 110 bytes (a pose and a command, each its own
/// vector), so a data set stays near 1 GB.
pub const MAX_DATA_TRANSITIONS: usize = 10_000_000;

/// How to generate a data set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DataConfig {
    /// The plant (default `car`).
    pub preset: Preset,
    /// Number of runs (default 40).
    pub runs: usize,
    /// Duration of each run, s (default 10).
    pub duration: f64,
    /// Sample time, s (default 0.02); `duration / dt` must be an integer.
    pub dt: f64,
    /// Seed (default 1). Run `r` draws from stream `r` of a ChaCha8 generator seeded with it,
    /// so the first runs of a larger set equal a smaller set with the same seed.
    pub seed: u64,
    /// The command profile (default wide).
    pub profile: Profile,
    /// Measurement noise on the recorded poses (default none; its seed is offset per run).
    #[serde(default)]
    pub noise: MeasurementNoise,
}

impl Default for DataConfig {
    /// The paper's set: `car`, 40 runs x 10 s at 0.02 s (20,000 transitions), seed 1, wide.
    fn default() -> Self {
        Self {
            preset: Preset::Car,
            runs: 40,
            duration: 10.0,
            dt: 0.02,
            seed: 1,
            profile: Profile::Wide,
            noise: MeasurementNoise::default(),
        }
    }
}

impl DataConfig {
    /// Transitions per run, `round(duration / dt)`.
    pub fn transitions_per_run(&self) -> usize {
        (self.duration / self.dt).round() as usize
    }

    /// Checks the configuration.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) for no runs, a duration or sample time that is not
    /// positive and finite, a `duration / dt` over [`MAX_DATA_RUN_TRANSITIONS`] (name
    /// `"duration / dt"`), a duration that is not a whole number of samples (to 1e-9), more
    /// than [`MAX_DATA_TRANSITIONS`] transitions over all runs (name `"runs"`), or bad noise.
    pub fn validate(&self) -> Result<(), VehicleError> {
        if self.runs == 0 {
            return Err(VehicleError::Core(CoreError::InvalidParameter {
                name: "runs",
                value: 0.0,
                reason: "must be at least 1",
            }));
        }
        crate::error::positive("duration", self.duration)?;
        crate::error::positive("dt", self.dt)?;
        let samples = self.duration / self.dt;
        // Before the whole-number test, which an infinite ratio passes (`inf - inf` is NaN);
        // the ratio of two positive finite numbers may still overflow to infinity.
        if samples.round() > MAX_DATA_RUN_TRANSITIONS as f64 {
            return Err(VehicleError::Core(CoreError::InvalidParameter {
                name: "duration / dt",
                value: samples,
                reason: "must be at most 1000000 transitions per run",
            }));
        }
        if samples.round() < 1.0 || (samples - samples.round()).abs() > 1e-9 * samples.max(1.0) {
            return Err(VehicleError::Core(CoreError::InvalidParameter {
                name: "duration",
                value: self.duration,
                reason: "must be a positive whole number of sample times dt",
            }));
        }
        let total = self.runs.checked_mul(self.transitions_per_run());
        if total.is_none_or(|total| total > MAX_DATA_TRANSITIONS) {
            return Err(VehicleError::Core(CoreError::InvalidParameter {
                name: "runs",
                value: self.runs as f64,
                reason: "times duration / dt must be at most 10000000 transitions in all",
            }));
        }
        self.noise.validate()
    }
}

/// Generates the data set.
///
/// Wide profile (the paper's protocol): every run starts at rest at the origin; commands are
/// piecewise constant, `v ~ U[0, wide_speed_max]`, `delta ~ U[-wide_steering_max,
/// wide_steering_max]`, each held for `U[hold_min, hold_max]` seconds (rounded to whole
/// samples, at least one).
///
/// Operation profile: every run starts at the origin moving at the reference speed with a
/// heading `~ U[-pi, pi)`; a target command is drawn inside the operation ranges and held for a
/// random time, and the command moves towards it by at most the operation rates (scaled to
/// `dt`), so commands change as a rate-limited controller's would.
///
/// # Errors
/// As [`DataConfig::validate`], or [`VehicleError::Diverged`].
pub fn generate(config: &DataConfig) -> Result<Dataset, VehicleError> {
    config.validate()?;
    let runs = (0..config.runs)
        .map(|index| generate_run(config, index))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Dataset { runs })
}

/// A uniform draw from `[low, high)`.
fn uniform(rng: &mut ChaCha8Rng, low: f64, high: f64) -> f64 {
    low + (high - low) * rng.random::<f64>()
}

/// The excitation of one run, a command per step: held random commands over the whole input
/// range ([`Profile::Wide`]), or targets around the reference speed that the command follows
/// at the operation rate limits ([`Profile::Operation`]).
struct Excitation {
    profile: Profile,
    dt: f64,
    ranges: DataRanges,
    bounds: InputBounds,
    v_ref: f64,
    command: Command,
    target: Command,
    remaining: usize,
}

impl Excitation {
    /// The next step's command (saturated into the bounds), drawing a new command or target
    /// from `rng` when the last one has been held for its time.
    fn next(&mut self, rng: &mut ChaCha8Rng) -> Command {
        let (ranges, bounds) = (&self.ranges, &self.bounds);
        if self.remaining == 0 {
            match self.profile {
                Profile::Wide => {
                    self.command = Command::new(
                        uniform(rng, 0.0, ranges.wide_speed_max.min(bounds.v_max)),
                        uniform(rng, -ranges.wide_steering_max, ranges.wide_steering_max),
                    );
                }
                Profile::Operation => {
                    let (v_low, v_high) = (
                        (self.v_ref * (1.0 - ranges.operation_speed_fraction)).max(bounds.v_min),
                        (self.v_ref * (1.0 + ranges.operation_speed_fraction)).min(bounds.v_max),
                    );
                    let steer_op = ranges.operation_steering_max.min(bounds.delta_max);
                    self.target = Command::new(
                        uniform(rng, v_low, v_high),
                        uniform(rng, -steer_op, steer_op),
                    );
                }
            }
            let hold = uniform(rng, ranges.hold_min, ranges.hold_max);
            self.remaining = ((hold / self.dt).round() as usize).max(1);
        }
        if self.profile == Profile::Operation {
            let scale = self.dt / 0.1;
            let dv = ranges.operation_speed_rate * scale;
            let dd = ranges.operation_steering_rate * scale;
            let (command, target) = (self.command, self.target);
            self.command = Command::new(
                command.v + (target.v - command.v).clamp(-dv, dv),
                command.delta + (target.delta - command.delta).clamp(-dd, dd),
            );
        }
        self.command = bounds.clamp(self.command);
        self.remaining -= 1;
        self.command
    }
}

/// Generates run `index` of the data set (what [`generate`] collects), so that callers can
/// report progress.
///
/// # Errors
/// As [`generate`].
pub fn generate_run(config: &DataConfig, index: usize) -> Result<Run, VehicleError> {
    config.validate()?;
    let preset = config.preset;
    let transitions = config.transitions_per_run();
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    rng.set_stream(index as u64);
    let mut plant = VehiclePlant::new(PlantConfig {
        preset,
        noise: MeasurementNoise {
            seed: config.noise.seed.wrapping_add(index as u64),
            ..config.noise
        },
        ..PlantConfig::default()
    })?;
    let v_ref = preset.reference_speed();
    let (start_pose, start_speed) = match config.profile {
        Profile::Wide => (Pose::default(), 0.0),
        Profile::Operation => {
            let heading = uniform(&mut rng, -std::f64::consts::PI, std::f64::consts::PI);
            (Pose::new(0.0, 0.0, heading), v_ref)
        }
    };
    plant.reset(start_pose, start_speed);
    let mut outputs = Vec::with_capacity(transitions + 1);
    let mut inputs = Vec::with_capacity(transitions);
    // The start pose is recorded exactly (it is known), later poses with the configured noise.
    outputs.push(plant.pose().to_vec());

    let mut excitation = Excitation {
        profile: config.profile,
        dt: config.dt,
        ranges: preset.data_ranges(),
        bounds: preset.input_bounds(),
        v_ref,
        command: Command::new(start_speed, 0.0),
        target: Command::new(start_speed, 0.0),
        remaining: 0,
    };
    for _ in 0..transitions {
        let command = excitation.next(&mut rng);
        let step = plant.advance(command, config.dt)?;
        inputs.push(command.to_vec());
        outputs.push(step.measured.to_vec());
    }
    let run = Run {
        dt: config.dt,
        outputs,
        inputs,
    };
    run.validate()?;
    Ok(run)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_config_is_typed() {
        let config = DataConfig {
            duration: 1.01,
            ..DataConfig::default()
        };
        assert!(matches!(
            config.validate(),
            Err(VehicleError::Core(CoreError::InvalidParameter {
                name: "duration",
                ..
            }))
        ));
        let config = DataConfig {
            runs: 0,
            ..DataConfig::default()
        };
        assert!(matches!(
            config.validate(),
            Err(VehicleError::Core(CoreError::InvalidParameter {
                name: "runs",
                ..
            }))
        ));
    }

    /// The value and message of the `InvalidParameter` error named `name` that `config`
    /// fails with.
    fn parameter_error(config: &DataConfig, name: &str) -> (f64, String) {
        match config.validate() {
            Err(VehicleError::Core(
                error @ CoreError::InvalidParameter {
                    name: got, value, ..
                },
            )) if got == name => (value, error.to_string()),
            other => panic!("{config:?}: expected {name}, got {other:?}"),
        }
    }

    #[test]
    fn runs_of_too_many_steps_are_refused_naming_duration_over_dt() {
        // 1e308 s and 1e-300 s used to overflow `transitions + 1`, 1e9 s at 0.1 s to try to
        // allocate 240 GB.
        for (duration, dt) in [(1e308, 0.1), (10.0, 1e-300), (1e9, 0.1), (100_000.1, 0.1)] {
            let config = DataConfig {
                runs: 1,
                duration,
                dt,
                ..DataConfig::default()
            };
            let (steps, message) = parameter_error(&config, "duration / dt");
            assert_eq!(steps, duration / dt);
            assert!(
                message.contains("duration / dt")
                    && message.contains("at most 1000000 transitions per run"),
                "{message}"
            );
            // Refused where every run is made, not only by `generate`.
            assert_eq!(
                generate_run(&config, 0).unwrap_err(),
                config.validate().unwrap_err()
            );
        }
        let (_, message) = parameter_error(
            &DataConfig {
                duration: 1e9,
                ..DataConfig::default()
            },
            "duration / dt",
        );
        assert!(message.contains(&MAX_DATA_RUN_TRANSITIONS.to_string()));
    }

    #[test]
    fn data_sets_of_too_many_transitions_are_refused_naming_runs() {
        // Over the total of 1e7: eleven of the longest runs (1e6 transitions each), 20,001 of
        // the paper's runs (500 each), and a count of runs whose product with the transitions
        // overflows `usize`.
        for (runs, duration, dt) in [
            (11, 100_000.0, 0.1),
            (20_001, 10.0, 0.02),
            (usize::MAX, 10.0, 0.02),
        ] {
            let config = DataConfig {
                runs,
                duration,
                dt,
                ..DataConfig::default()
            };
            let (value, message) = parameter_error(&config, "runs");
            assert_eq!(value, runs as f64);
            assert!(
                message.contains("runs")
                    && message.contains(&format!(
                        "at most {MAX_DATA_TRANSITIONS} transitions in all"
                    )),
                "{message}"
            );
        }
    }

    #[test]
    fn data_sets_at_the_caps_are_accepted() {
        // Ten runs of the longest (1e6 transitions each) are the total cap, 1e7.
        for (runs, duration, dt) in [(10, 100_000.0, 0.1), (20_000, 10.0, 0.02), (1, 1.0, 1e-6)] {
            let config = DataConfig {
                runs,
                duration,
                dt,
                ..DataConfig::default()
            };
            assert_eq!(config.validate(), Ok(()), "{config:?}");
            assert!(runs * config.transitions_per_run() <= MAX_DATA_TRANSITIONS);
        }
        // The longest run is generated in full: 1e6 held commands and 1e6 + 1 poses.
        let longest = DataConfig {
            preset: Preset::Kinematic,
            runs: 1,
            duration: 100_000.0,
            dt: 0.1,
            ..DataConfig::default()
        };
        assert_eq!(longest.transitions_per_run(), MAX_DATA_RUN_TRANSITIONS);
        let run = generate_run(&longest, 0).unwrap();
        assert_eq!(run.inputs.len(), MAX_DATA_RUN_TRANSITIONS);
        assert_eq!(run.outputs.len(), MAX_DATA_RUN_TRANSITIONS + 1);
        // Its start is the short run's: run 0 draws the same commands from the same stream.
        let short = generate_run(
            &DataConfig {
                duration: 10.0,
                ..longest.clone()
            },
            0,
        )
        .unwrap();
        assert_eq!(run.inputs[..100], short.inputs[..]);
        assert_eq!(run.outputs[..101], short.outputs[..]);
    }
}
