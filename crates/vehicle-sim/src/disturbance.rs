//! Seeded, composable disturbances (constant, step, sinusoid, band-limited random) acting on
//! the world-frame velocities or as body forces, and seeded Gaussian measurement noise.

use crate::error::VehicleError;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tracking_core::CoreError;
use tracking_core::Pose;

/// Where a disturbance term acts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DisturbanceChannel {
    /// Added to `x'` (world frame), m/s.
    VelocityX,
    /// Added to `y'` (world frame), m/s.
    VelocityY,
    /// Added to `yaw'`, rad/s.
    YawRate,
    /// Lateral force at the centre of gravity, N (single-track model only).
    LateralForce,
    /// Yaw moment, N m (single-track model only).
    YawMoment,
}

impl DisturbanceChannel {
    /// The snake-case name used in configuration files.
    pub fn name(self) -> &'static str {
        match self {
            Self::VelocityX => "velocity_x",
            Self::VelocityY => "velocity_y",
            Self::YawRate => "yaw_rate",
            Self::LateralForce => "lateral_force",
            Self::YawMoment => "yaw_moment",
        }
    }

    /// True for the channels that need a model with tyre forces (the single-track model).
    pub fn is_force(self) -> bool {
        matches!(self, Self::LateralForce | Self::YawMoment)
    }
}

/// A scalar signal of time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Signal {
    /// `d(t) = value`.
    Constant {
        /// Value, in the channel's unit.
        value: f64,
    },
    /// `d(t) = value` for `t >= t0`, else 0.
    Step {
        /// Switching time, s.
        t0: f64,
        /// Value after the switch.
        value: f64,
    },
    /// `d(t) = amplitude sin(frequency t + phase)`.
    Sinusoid {
        /// Amplitude, in the channel's unit.
        amplitude: f64,
        /// Angular frequency, rad/s.
        frequency: f64,
        /// Phase, rad.
        phase: f64,
    },
    /// Band-limited random signal: white noise through a first-order low-pass filter of corner
    /// frequency `bandwidth` (rad/s), stationary standard deviation `std_dev`, sampled on a
    /// 0.01 s grid (started from its stationary distribution) and linearly interpolated.
    BandLimited {
        /// Stationary standard deviation, in the channel's unit.
        std_dev: f64,
        /// Corner frequency of the filter, rad/s.
        bandwidth: f64,
        /// Seed of the generator.
        seed: u64,
    },
}

/// Grid of the band-limited random signal, s.
const RANDOM_GRID: f64 = 0.01;

impl Signal {
    /// Checks that every parameter is finite (and the random signal's bandwidth positive and
    /// its deviation non-negative).
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) naming the parameter.
    pub fn validate(&self) -> Result<(), VehicleError> {
        let check = |name: &'static str, value: f64, ok: bool, reason: &'static str| {
            if value.is_finite() && ok {
                Ok(())
            } else {
                Err(VehicleError::Core(CoreError::InvalidParameter {
                    name,
                    value,
                    reason,
                }))
            }
        };
        match *self {
            Self::Constant { value } => check("value", value, true, "must be finite"),
            Self::Step { t0, value } => {
                check("t0", t0, true, "must be finite")?;
                check("value", value, true, "must be finite")
            }
            Self::Sinusoid {
                amplitude,
                frequency,
                phase,
            } => {
                check("amplitude", amplitude, true, "must be finite")?;
                check("frequency", frequency, true, "must be finite")?;
                check("phase", phase, true, "must be finite")
            }
            Self::BandLimited {
                std_dev, bandwidth, ..
            } => {
                check("std_dev", std_dev, std_dev >= 0.0, "must be non-negative")?;
                check("bandwidth", bandwidth, bandwidth > 0.0, "must be positive")
            }
        }
    }
}

/// One disturbance term: a signal on a channel. In a file it is one flat table,
/// `channel = "velocity_y"`, `kind = "sinusoid"` and the signal's fields; an unknown key is an
/// error (the flat form is read through a private mirror of its fields, since serde cannot refuse unknown keys
/// of a flattened field).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "TermFields")]
pub struct DisturbanceTerm {
    /// Where it acts.
    pub channel: DisturbanceChannel,
    /// What it is.
    #[serde(flatten)]
    pub signal: Signal,
}

/// The flat form of a [`DisturbanceTerm`] as read from a file: every signal field optional,
/// unknown keys refused.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TermFields {
    channel: DisturbanceChannel,
    kind: String,
    value: Option<f64>,
    t0: Option<f64>,
    amplitude: Option<f64>,
    frequency: Option<f64>,
    phase: Option<f64>,
    std_dev: Option<f64>,
    bandwidth: Option<f64>,
    seed: Option<u64>,
}

impl TryFrom<TermFields> for DisturbanceTerm {
    type Error = String;

    fn try_from(fields: TermFields) -> Result<Self, Self::Error> {
        let kind = fields.kind.as_str();
        let required = |name: &str, value: Option<f64>| {
            value.ok_or_else(|| format!("disturbance term of kind {kind:?} needs {name:?}"))
        };
        let given: [(&str, bool); 8] = [
            ("value", fields.value.is_some()),
            ("t0", fields.t0.is_some()),
            ("amplitude", fields.amplitude.is_some()),
            ("frequency", fields.frequency.is_some()),
            ("phase", fields.phase.is_some()),
            ("std_dev", fields.std_dev.is_some()),
            ("bandwidth", fields.bandwidth.is_some()),
            ("seed", fields.seed.is_some()),
        ];
        let (signal, allowed): (Signal, &[&str]) = match kind {
            "constant" => (
                Signal::Constant {
                    value: required("value", fields.value)?,
                },
                &["value"],
            ),
            "step" => (
                Signal::Step {
                    t0: required("t0", fields.t0)?,
                    value: required("value", fields.value)?,
                },
                &["t0", "value"],
            ),
            "sinusoid" => (
                Signal::Sinusoid {
                    amplitude: required("amplitude", fields.amplitude)?,
                    frequency: required("frequency", fields.frequency)?,
                    phase: fields.phase.unwrap_or(0.0),
                },
                &["amplitude", "frequency", "phase"],
            ),
            "band_limited" => (
                Signal::BandLimited {
                    std_dev: required("std_dev", fields.std_dev)?,
                    bandwidth: required("bandwidth", fields.bandwidth)?,
                    seed: fields.seed.ok_or_else(|| {
                        format!("disturbance term of kind {kind:?} needs \"seed\"")
                    })?,
                },
                &["std_dev", "bandwidth", "seed"],
            ),
            other => {
                return Err(format!(
                    "unknown disturbance kind {other:?}: expected constant, step, sinusoid or band_limited"
                ));
            }
        };
        if let Some((name, _)) = given
            .iter()
            .find(|(name, present)| *present && !allowed.contains(name))
        {
            return Err(format!(
                "disturbance term of kind {kind:?} takes no {name:?}"
            ));
        }
        Ok(Self {
            channel: fields.channel,
            signal,
        })
    }
}

/// A sum of disturbance terms. The default is no disturbance.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DisturbanceConfig {
    /// The terms, summed per channel.
    #[serde(default)]
    pub terms: Vec<DisturbanceTerm>,
}

impl DisturbanceConfig {
    /// Checks every term.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) naming the first bad parameter.
    pub fn validate(&self) -> Result<(), VehicleError> {
        self.terms
            .iter()
            .try_for_each(|term| term.signal.validate())
    }

    /// True when there are no terms.
    pub fn is_empty(&self) -> bool {
        self.terms.is_empty()
    }
}

/// The disturbance at one instant, summed per channel.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DisturbanceValue {
    /// World-frame velocity added to `x'`, m/s.
    pub velocity_x: f64,
    /// World-frame velocity added to `y'`, m/s.
    pub velocity_y: f64,
    /// Added to `yaw'`, rad/s.
    pub yaw_rate: f64,
    /// Lateral body force, N.
    pub lateral_force: f64,
    /// Yaw moment, N m.
    pub yaw_moment: f64,
}

/// A standard normal variate by the Box-Muller transform.
pub(crate) fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    // 1 - u lies in (0, 1], so the logarithm is finite.
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// The state of a band-limited random term: its samples so far on the grid.
#[derive(Debug, Clone)]
struct RandomTrack {
    rng: ChaCha8Rng,
    samples: Vec<f64>,
    decay: f64,
    std_dev: f64,
}

impl RandomTrack {
    fn new(std_dev: f64, bandwidth: f64, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let first = std_dev * standard_normal(&mut rng);
        Self {
            rng,
            samples: vec![first],
            decay: (-bandwidth * RANDOM_GRID).exp(),
            std_dev,
        }
    }

    fn extend_to(&mut self, t: f64) {
        let needed = (t.max(0.0) / RANDOM_GRID).ceil() as usize + 2;
        let gain = self.std_dev * (1.0 - self.decay * self.decay).sqrt();
        while self.samples.len() < needed {
            let last = self.samples[self.samples.len() - 1];
            let next = self.decay * last + gain * standard_normal(&mut self.rng);
            self.samples.push(next);
        }
    }

    fn value(&self, t: f64) -> f64 {
        let position = t.max(0.0) / RANDOM_GRID;
        let index = (position.floor() as usize).min(self.samples.len().saturating_sub(2));
        let fraction = (position - index as f64).clamp(0.0, 1.0);
        match (self.samples.get(index), self.samples.get(index + 1)) {
            (Some(a), Some(b)) => a + fraction * (b - a),
            (Some(a), None) => *a,
            _ => 0.0,
        }
    }
}

/// A running disturbance built from a [`DisturbanceConfig`]: deterministic given the seeds.
#[derive(Debug, Clone)]
pub struct Disturbance {
    config: DisturbanceConfig,
    tracks: Vec<Option<RandomTrack>>,
}

impl Disturbance {
    /// Builds the disturbance.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) from [`DisturbanceConfig::validate`].
    pub fn new(config: DisturbanceConfig) -> Result<Self, VehicleError> {
        config.validate()?;
        let mut disturbance = Self {
            config,
            tracks: Vec::new(),
        };
        disturbance.reset();
        Ok(disturbance)
    }

    /// The configuration.
    pub fn config(&self) -> &DisturbanceConfig {
        &self.config
    }

    /// Restarts every random term from its seed.
    pub fn reset(&mut self) {
        self.tracks = self
            .config
            .terms
            .iter()
            .map(|term| match term.signal {
                Signal::BandLimited {
                    std_dev,
                    bandwidth,
                    seed,
                } => Some(RandomTrack::new(std_dev, bandwidth, seed)),
                _ => None,
            })
            .collect();
    }

    /// Generates the random terms up to time `t` (s), so that [`Disturbance::value`] is
    /// defined on `[0, t]`.
    pub fn prepare(&mut self, t: f64) {
        for track in self.tracks.iter_mut().flatten() {
            track.extend_to(t);
        }
    }

    /// The disturbance at time `t` (s); random terms hold their last prepared value beyond
    /// the time passed to [`Disturbance::prepare`].
    pub fn value(&self, t: f64) -> DisturbanceValue {
        let mut value = DisturbanceValue::default();
        for (term, track) in self.config.terms.iter().zip(&self.tracks) {
            let d = match (term.signal, track) {
                (Signal::Constant { value }, _) => value,
                (Signal::Step { t0, value }, _) => {
                    if t >= t0 {
                        value
                    } else {
                        0.0
                    }
                }
                (
                    Signal::Sinusoid {
                        amplitude,
                        frequency,
                        phase,
                    },
                    _,
                ) => amplitude * (frequency * t + phase).sin(),
                (Signal::BandLimited { .. }, Some(track)) => track.value(t),
                (Signal::BandLimited { .. }, None) => 0.0,
            };
            match term.channel {
                DisturbanceChannel::VelocityX => value.velocity_x += d,
                DisturbanceChannel::VelocityY => value.velocity_y += d,
                DisturbanceChannel::YawRate => value.yaw_rate += d,
                DisturbanceChannel::LateralForce => value.lateral_force += d,
                DisturbanceChannel::YawMoment => value.yaw_moment += d,
            }
        }
        value
    }
}

/// Gaussian measurement noise on the pose, independent per component. The default is no
/// noise.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeasurementNoise {
    /// Standard deviations of `(x, y, yaw)`, in m, m, rad.
    pub std_dev: [f64; 3],
    /// Seed of the generator.
    pub seed: u64,
}

impl MeasurementNoise {
    /// Checks that the deviations are finite and non-negative.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) naming the deviation.
    pub fn validate(&self) -> Result<(), VehicleError> {
        for value in self.std_dev {
            if !(value.is_finite() && value >= 0.0) {
                return Err(VehicleError::Core(CoreError::InvalidParameter {
                    name: "measurement noise std_dev",
                    value,
                    reason: "must be finite and non-negative",
                }));
            }
        }
        Ok(())
    }

    /// True when every deviation is zero.
    pub fn is_zero(&self) -> bool {
        self.std_dev.iter().all(|s| *s == 0.0)
    }
}

/// A running measurement-noise generator.
#[derive(Debug, Clone)]
pub struct NoiseGenerator {
    noise: MeasurementNoise,
    rng: ChaCha8Rng,
}

impl NoiseGenerator {
    /// Builds the generator.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) from [`MeasurementNoise::validate`].
    pub fn new(noise: MeasurementNoise) -> Result<Self, VehicleError> {
        noise.validate()?;
        Ok(Self {
            noise,
            rng: ChaCha8Rng::seed_from_u64(noise.seed),
        })
    }

    /// Restarts from the seed.
    pub fn reset(&mut self) {
        self.rng = ChaCha8Rng::seed_from_u64(self.noise.seed);
    }

    /// The pose plus one noise draw (no draw is made when the noise is zero, so the noise-free
    /// measurement equals the true pose exactly).
    pub fn measure(&mut self, pose: Pose) -> Pose {
        if self.noise.is_zero() {
            return pose;
        }
        let [sx, sy, syaw] = self.noise.std_dev;
        let dx = sx * standard_normal(&mut self.rng);
        let dy = sy * standard_normal(&mut self.rng);
        let dyaw = syaw * standard_normal(&mut self.rng);
        Pose::new(pose.x + dx, pose.y + dy, pose.yaw + dyaw)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn term(channel: DisturbanceChannel, signal: Signal) -> DisturbanceTerm {
        DisturbanceTerm { channel, signal }
    }

    #[test]
    fn terms_sum_per_channel() {
        let config = DisturbanceConfig {
            terms: vec![
                term(
                    DisturbanceChannel::VelocityY,
                    Signal::Constant { value: 0.1 },
                ),
                term(
                    DisturbanceChannel::VelocityY,
                    Signal::Step {
                        t0: 1.0,
                        value: 0.2,
                    },
                ),
                term(
                    DisturbanceChannel::YawRate,
                    Signal::Sinusoid {
                        amplitude: 0.5,
                        frequency: 2.0,
                        phase: 0.3,
                    },
                ),
            ],
        };
        let disturbance = Disturbance::new(config).unwrap();
        assert!((disturbance.value(0.5).velocity_y - 0.1).abs() < 1e-15);
        assert!((disturbance.value(1.5).velocity_y - 0.3).abs() < 1e-15);
        let expected = 0.5 * (2.0f64 * 0.7 + 0.3).sin();
        assert!((disturbance.value(0.7).yaw_rate - expected).abs() < 1e-15);
    }

    #[test]
    fn band_limited_is_seeded_and_has_its_deviation() {
        let config = DisturbanceConfig {
            terms: vec![term(
                DisturbanceChannel::VelocityX,
                Signal::BandLimited {
                    std_dev: 0.2,
                    bandwidth: 5.0,
                    seed: 7,
                },
            )],
        };
        let mut a = Disturbance::new(config.clone()).unwrap();
        let mut b = Disturbance::new(config).unwrap();
        a.prepare(400.0);
        b.prepare(400.0);
        let samples: Vec<f64> = (0..40_000)
            .map(|k| a.value(k as f64 * 0.01).velocity_x)
            .collect();
        assert_eq!(a.value(12.345), b.value(12.345));
        let mean = samples.iter().sum::<f64>() / samples.len() as f64;
        let var = samples.iter().map(|s| (s - mean).powi(2)).sum::<f64>() / samples.len() as f64;
        // 400 s is about 2000 correlation times (1/5 s): the sample deviation is within 10 %.
        assert!((var.sqrt() - 0.2).abs() < 0.02, "std {}", var.sqrt());
        // Restarting reproduces the sequence.
        let before = a.value(3.21);
        a.reset();
        a.prepare(4.0);
        assert_eq!(a.value(3.21), before);
    }

    #[test]
    fn bad_bandwidth_is_named() {
        let signal = Signal::BandLimited {
            std_dev: 0.1,
            bandwidth: 0.0,
            seed: 1,
        };
        assert!(matches!(
            signal.validate(),
            Err(VehicleError::Core(CoreError::InvalidParameter {
                name: "bandwidth",
                ..
            }))
        ));
    }

    #[test]
    fn config_round_trips_through_json() {
        let config = DisturbanceConfig {
            terms: vec![term(
                DisturbanceChannel::LateralForce,
                Signal::Step {
                    t0: 2.0,
                    value: 300.0,
                },
            )],
        };
        let text = serde_json::to_string(&config).unwrap();
        assert!(text.contains("\"kind\":\"step\""));
        let back: DisturbanceConfig = serde_json::from_str(&text).unwrap();
        assert_eq!(back, config);
    }
}
