//! The torque flange on the shaft: a first-order low-pass (discretized
//! exactly per sub-step of the reference integrator; the exact physics
//! advances it as part of the linear system, module `linear`), additive
//! Gaussian noise per reading, and saturation at the measuring range.

use std::f64::consts::TAU;

use crate::config::LoadCellConfig;
use crate::noise::GaussianNoise;

/// The load cell with its filter state and noise generator.
#[derive(Clone, Debug)]
pub(crate) struct LoadCell {
    cutoff_hz: f64,
    noise_std_nm: f64,
    range_nm: f64,
    noise: GaussianNoise,
    filtered_nm: f64,
}

impl LoadCell {
    /// A load cell reading 0 with its noise generator seeded.
    pub(crate) fn new(config: &LoadCellConfig) -> Self {
        Self {
            cutoff_hz: config.cutoff_hz,
            noise_std_nm: config.noise_std_nm,
            range_nm: config.range_nm,
            noise: GaussianNoise::new(config.noise_seed),
            filtered_nm: 0.0,
        }
    }

    /// Filter coefficient for sub-steps of `dt_s`: `1 − exp(−2π·f_c·dt)`.
    pub(crate) fn coefficient(&self, dt_s: f64) -> f64 {
        1.0 - (-TAU * self.cutoff_hz * dt_s).exp()
    }

    /// Feeds the true torque of one sub-step through the low-pass, with the
    /// coefficient from [`LoadCell::coefficient`].
    pub(crate) fn filter(&mut self, true_torque_nm: f64, coefficient: f64) {
        self.filtered_nm += coefficient * (true_torque_nm - self.filtered_nm);
    }

    /// The filter output in N·m (no noise, no saturation).
    pub(crate) fn filtered_nm(&self) -> f64 {
        self.filtered_nm
    }

    /// Sets the filter output after a sub-step integrated outside (module
    /// `linear`).
    pub(crate) fn set_filtered_nm(&mut self, filtered_nm: f64) {
        self.filtered_nm = filtered_nm;
    }

    /// True if `true_torque_nm` is beyond the measuring range.
    pub(crate) fn overrange(&self, true_torque_nm: f64) -> bool {
        true_torque_nm.abs() > self.range_nm
    }

    /// One reading in N·m: filtered, plus noise, within the range.
    pub(crate) fn read(&mut self) -> f64 {
        let noise = if self.noise_std_nm > 0.0 {
            self.noise_std_nm * self.noise.standard_normal()
        } else {
            0.0
        };
        (self.filtered_nm + noise).clamp(-self.range_nm, self.range_nm)
    }
}
