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
    /// positive and finite, a duration that is not a whole number of samples (to 1e-9), or bad
    /// noise.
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
        if samples.round() < 1.0 || (samples - samples.round()).abs() > 1e-9 * samples.max(1.0) {
            return Err(VehicleError::Core(CoreError::InvalidParameter {
                name: "duration",
                value: self.duration,
                reason: "must be a positive whole number of sample times dt",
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
}
