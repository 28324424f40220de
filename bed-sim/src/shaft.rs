//! The elastic shaft between the powertrain output flange and the dyno:
//! a torsional spring and damper with the twist angle as state.

use crate::config::ShaftConfig;

/// Torsional spring–damper with its twist.
#[derive(Clone, Debug)]
pub(crate) struct Shaft {
    stiffness_nm_per_rad: f64,
    damping_nm_s_per_rad: f64,
    twist_rad: f64,
}

impl Shaft {
    /// An untwisted shaft.
    pub(crate) fn new(config: &ShaftConfig) -> Self {
        Self {
            stiffness_nm_per_rad: config.stiffness_nm_per_rad,
            damping_nm_s_per_rad: config.damping_nm_s_per_rad,
            twist_rad: 0.0,
        }
    }

    /// Shaft torque in N·m, `k·θ + c·(ω_powertrain − ω_dyno)`, positive when
    /// the powertrain drives the dyno.
    pub(crate) fn torque_nm(&self, powertrain_speed_rad_s: f64, dyno_speed_rad_s: f64) -> f64 {
        self.stiffness_nm_per_rad * self.twist_rad
            + self.damping_nm_s_per_rad * (powertrain_speed_rad_s - dyno_speed_rad_s)
    }

    /// Twist in rad.
    pub(crate) fn twist_rad(&self) -> f64 {
        self.twist_rad
    }

    /// Sets the twist after a sub-step integrated outside (module `linear`).
    pub(crate) fn set_twist_rad(&mut self, twist_rad: f64) {
        self.twist_rad = twist_rad;
    }

    /// Advances the twist with the speeds at the end of the sub-step
    /// (semi-implicit Euler).
    pub(crate) fn advance(
        &mut self,
        powertrain_speed_rad_s: f64,
        dyno_speed_rad_s: f64,
        dt_s: f64,
    ) {
        self.twist_rad += dt_s * (powertrain_speed_rad_s - dyno_speed_rad_s);
    }
}
