//! CommonRoad vehicle parameter sets (Althoff & Wuersching, "CommonRoad: Vehicle Models",
//! version 2020a): vehicles 1 (Ford Escort), 2 (BMW 320i) and 3 (VW Vanagon), in SI units.

use crate::error::VehicleError;
use serde::{Deserialize, Serialize};

/// Steering limits of a CommonRoad vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SteeringLimits {
    /// Smallest steering angle, rad.
    pub min: f64,
    /// Largest steering angle, rad.
    pub max: f64,
    /// Smallest steering rate, rad/s.
    pub rate_min: f64,
    /// Largest steering rate, rad/s.
    pub rate_max: f64,
}

/// Longitudinal limits of a CommonRoad vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LongitudinalLimits {
    /// Largest acceleration magnitude, m/s^2.
    pub a_max: f64,
    /// Smallest speed, m/s.
    pub v_min: f64,
    /// Largest speed, m/s.
    pub v_max: f64,
    /// Speed above which the engine limits acceleration to `a_max v_switch / v`, m/s.
    pub v_switch: f64,
}

/// Parameters of a CommonRoad vehicle as used by the KS and ST models.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VehicleParameters {
    /// Distance from the centre of gravity to the front axle `l_f`, m.
    pub lf: f64,
    /// Distance from the centre of gravity to the rear axle `l_r`, m.
    pub lr: f64,
    /// Mass `m`, kg.
    pub mass: f64,
    /// Yaw moment of inertia `I_z`, kg m^2.
    pub inertia_z: f64,
    /// Height of the centre of gravity `h_s`, m.
    pub cog_height: f64,
    /// Friction coefficient `mu`.
    pub friction: f64,
    /// Front cornering stiffness coefficient `C_Sf`, 1/rad.
    pub cornering_stiffness_front: f64,
    /// Rear cornering stiffness coefficient `C_Sr`, 1/rad.
    pub cornering_stiffness_rear: f64,
    /// Steering limits.
    pub steering: SteeringLimits,
    /// Longitudinal limits.
    pub longitudinal: LongitudinalLimits,
}

impl VehicleParameters {
    /// The names accepted by [`VehicleParameters::by_name`].
    pub const NAMES: [&'static str; 3] = ["ford_escort", "bmw_320i", "vw_vanagon"];

    /// Wheelbase `l_wb = l_f + l_r`, m (computed as the CommonRoad package does).
    pub fn wheelbase(&self) -> f64 {
        self.lf + self.lr
    }

    /// CommonRoad vehicle 1, Ford Escort.
    pub fn ford_escort() -> Self {
        Self {
            lf: 0.88392,
            lr: 1.50876,
            mass: 1225.8878467253344,
            inertia_z: 1538.8533713561394,
            cog_height: 0.59436,
            friction: 1.0489,
            cornering_stiffness_front: 20.898083706740398,
            cornering_stiffness_rear: 20.898083706740398,
            steering: SteeringLimits {
                min: -0.91,
                max: 0.91,
                rate_min: -0.4,
                rate_max: 0.4,
            },
            longitudinal: LongitudinalLimits {
                a_max: 11.5,
                v_min: -13.9,
                v_max: 45.8,
                v_switch: 4.755,
            },
        }
    }

    /// CommonRoad vehicle 2, BMW 320i.
    pub fn bmw_320i() -> Self {
        Self {
            lf: 1.1561957064,
            lr: 1.4227170936,
            mass: 1093.2952334674046,
            inertia_z: 1791.5995300122856,
            cog_height: 0.61373004,
            friction: 1.0489,
            cornering_stiffness_front: 20.898083706740398,
            cornering_stiffness_rear: 20.898083706740398,
            steering: SteeringLimits {
                min: -1.066,
                max: 1.066,
                rate_min: -0.4,
                rate_max: 0.4,
            },
            longitudinal: LongitudinalLimits {
                a_max: 11.5,
                v_min: -13.9,
                v_max: 50.8,
                v_switch: 7.319,
            },
        }
    }

    /// CommonRoad vehicle 3, VW Vanagon.
    pub fn vw_vanagon() -> Self {
        Self {
            lf: 1.1507916024,
            lr: 1.3211363976000001,
            mass: 1478.8979637767998,
            inertia_z: 2473.1176915564442,
            cog_height: 0.804490644,
            friction: 1.0489,
            cornering_stiffness_front: 20.898083706740398,
            cornering_stiffness_rear: 20.898083706740398,
            steering: SteeringLimits {
                min: -1.023,
                max: 1.023,
                rate_min: -0.4,
                rate_max: 0.4,
            },
            longitudinal: LongitudinalLimits {
                a_max: 11.5,
                v_min: -11.2,
                v_max: 41.7,
                v_switch: 7.824,
            },
        }
    }

    /// The parameter set of a CommonRoad vehicle by name (`ford_escort`, `bmw_320i`,
    /// `vw_vanagon`).
    ///
    /// # Errors
    /// [`VehicleError::UnknownVehicle`] for any other name.
    pub fn by_name(name: &str) -> Result<Self, VehicleError> {
        match name {
            "ford_escort" => Ok(Self::ford_escort()),
            "bmw_320i" => Ok(Self::bmw_320i()),
            "vw_vanagon" => Ok(Self::vw_vanagon()),
            _ => Err(VehicleError::UnknownVehicle {
                name: name.to_owned(),
            }),
        }
    }

    /// CommonRoad's steering constraint: the steering rate clipped to its limits, and zero when
    /// the steering angle is at a limit and the rate would push further.
    pub fn constrain_steering_rate(&self, steering_angle: f64, steering_rate: f64) -> f64 {
        let limits = &self.steering;
        if (steering_angle <= limits.min && steering_rate <= 0.0)
            || (steering_angle >= limits.max && steering_rate >= 0.0)
        {
            0.0
        } else {
            steering_rate.clamp(limits.rate_min, limits.rate_max)
        }
    }

    /// CommonRoad's acceleration constraint: `|a| <= a_max`, the engine limit
    /// `a <= a_max v_switch / v` above `v_switch`, and zero at a speed limit when `a` would push
    /// further.
    pub fn constrain_acceleration(&self, speed: f64, acceleration: f64) -> f64 {
        let limits = &self.longitudinal;
        let upper = if speed > limits.v_switch {
            limits.a_max * limits.v_switch / speed
        } else {
            limits.a_max
        };
        if (speed <= limits.v_min && acceleration <= 0.0)
            || (speed >= limits.v_max && acceleration >= 0.0)
        {
            0.0
        } else if acceleration <= -limits.a_max {
            -limits.a_max
        } else if acceleration >= upper {
            upper
        } else {
            acceleration
        }
    }
}
