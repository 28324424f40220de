//! The linear part of the bed — output shaft inertia, elastic shaft, dyno
//! rotor under its PI speed controller, load-cell low-pass — as one
//! state-space system, discretised exactly (matrix exponential) for a
//! sub-step with the powertrain torque and the set-point acceleration held.
//!
//! State `x = [ω_o, ω_d, θ, I, F, r]` (output and dyno speeds, shaft twist,
//! controller integral, filtered torque, speed reference), inputs
//! `u = [T_p, a]` (powertrain torque, reference acceleration), with the shaft
//! torque `S = k·θ + c·(ω_o − ω_d)` and the dyno torque
//! `T_d = kp·(r − ω_d) + I + J_d·a`:
//!
//! ```text
//! J_o·ω_o' = T_p − S          θ' = ω_o − ω_d      F' = 2π·f_c·(S − F)
//! J_d·ω_d' = S + T_d          I' = ki·(r − ω_d)   r' = a
//! ```
//!
//! `[x; u]' = [[A, B], [0, 0]]·[x; u]` gives `x(h) = Φ·x(0) + Γ·u` with
//! `[[Φ, Γ], [0, I]] = exp([[A, B], [0, 0]]·h)`: exact for any `h` as long as
//! the dyno torque stays within its torque and rate limits (the bed checks
//! that and otherwise integrates the sub-step with the reference
//! integrator). `J_o` changes with the gear and the clutch, so the
//! discretisations are kept per `(J_o, h)` in a small cache.

use std::f64::consts::TAU;

use nalgebra::{SMatrix, SVector};

use crate::config::BedConfig;

/// Number of state variables.
const STATES: usize = 6;
/// Number of inputs.
const INPUTS: usize = 2;
/// Discretisations kept (gears × clutch states of the built-in powertrains
/// need at most 25); beyond this, the oldest entry is replaced.
const CACHE_ENTRIES: usize = 64;

/// The state vector `[ω_o, ω_d, θ, I, F, r]`.
pub(crate) type State = SVector<f64, STATES>;

/// Indices into [`State`].
pub(crate) mod index {
    /// Output shaft speed, rad/s.
    pub(crate) const OUTPUT_SPEED: usize = 0;
    /// Dyno rotor speed, rad/s.
    pub(crate) const DYNO_SPEED: usize = 1;
    /// Shaft twist, rad.
    pub(crate) const TWIST: usize = 2;
    /// Speed controller integral, N·m.
    pub(crate) const INTEGRAL: usize = 3;
    /// Load-cell filter output, N·m.
    pub(crate) const FILTERED: usize = 4;
    /// Speed reference, rad/s.
    pub(crate) const REFERENCE: usize = 5;
}

/// One discretisation: `x(h) = Φ·x(0) + Γ·u`.
#[derive(Clone, Debug)]
struct Discrete {
    inertia_bits: u64,
    h_bits: u64,
    phi: SMatrix<f64, STATES, STATES>,
    gamma: SMatrix<f64, STATES, INPUTS>,
}

/// The linear part's parameters and its cache of discretisations.
#[derive(Clone, Debug)]
pub(crate) struct LinearPlant {
    stiffness_nm_per_rad: f64,
    damping_nm_s_per_rad: f64,
    dyno_inertia_kgm2: f64,
    kp_nm_s_per_rad: f64,
    ki_nm_per_rad: f64,
    filter_rate_per_s: f64,
    cache: Vec<Discrete>,
    last: usize,
    next_replaced: usize,
}

impl LinearPlant {
    /// The linear part of the bed a configuration describes.
    pub(crate) fn new(config: &BedConfig) -> Self {
        Self {
            stiffness_nm_per_rad: config.shaft.stiffness_nm_per_rad,
            damping_nm_s_per_rad: config.shaft.damping_nm_s_per_rad,
            dyno_inertia_kgm2: config.dyno.inertia_kgm2,
            kp_nm_s_per_rad: config.dyno.speed_kp_nm_s_per_rad,
            ki_nm_per_rad: config.dyno.speed_ki_nm_per_rad,
            filter_rate_per_s: TAU * config.load_cell.cutoff_hz,
            cache: Vec::with_capacity(CACHE_ENTRIES),
            last: 0,
            next_replaced: 0,
        }
    }

    /// The state after `h_s` from `state` with the powertrain torque
    /// `torque_nm` on an output inertia of `output_inertia_kgm2` and the
    /// reference ramping at `acceleration_rad_s2`.
    pub(crate) fn advance(
        &mut self,
        state: &State,
        torque_nm: f64,
        acceleration_rad_s2: f64,
        output_inertia_kgm2: f64,
        h_s: f64,
    ) -> State {
        let discrete = self.discrete(output_inertia_kgm2, h_s);
        discrete.phi * state
            + discrete.gamma * SVector::<f64, INPUTS>::new(torque_nm, acceleration_rad_s2)
    }

    /// The dyno torque in N·m the continuous controller applies in `state`
    /// with the reference ramping at `acceleration_rad_s2`.
    pub(crate) fn dyno_torque_nm(&self, state: &State, acceleration_rad_s2: f64) -> f64 {
        self.kp_nm_s_per_rad * (state[index::REFERENCE] - state[index::DYNO_SPEED])
            + state[index::INTEGRAL]
            + self.dyno_inertia_kgm2 * acceleration_rad_s2
    }

    /// The shaft torque in N·m in `state`.
    pub(crate) fn shaft_torque_nm(&self, state: &State) -> f64 {
        self.stiffness_nm_per_rad * state[index::TWIST]
            + self.damping_nm_s_per_rad * (state[index::OUTPUT_SPEED] - state[index::DYNO_SPEED])
    }

    fn discrete(&mut self, output_inertia_kgm2: f64, h_s: f64) -> &Discrete {
        let key = (output_inertia_kgm2.to_bits(), h_s.to_bits());
        let hit = |entry: &Discrete| (entry.inertia_bits, entry.h_bits) == key;
        if !self.cache.get(self.last).is_some_and(hit) {
            self.last = match self.cache.iter().position(hit) {
                Some(found) => found,
                None => {
                    let entry = self.discretise(output_inertia_kgm2, h_s);
                    if self.cache.len() < CACHE_ENTRIES {
                        self.cache.push(entry);
                        self.cache.len() - 1
                    } else {
                        let replaced = self.next_replaced;
                        self.cache[replaced] = entry;
                        self.next_replaced = (replaced + 1) % CACHE_ENTRIES;
                        replaced
                    }
                }
            };
        }
        &self.cache[self.last]
    }

    fn discretise(&self, output_inertia_kgm2: f64, h_s: f64) -> Discrete {
        use index::{DYNO_SPEED, FILTERED, INTEGRAL, OUTPUT_SPEED, REFERENCE, TWIST};
        const TORQUE: usize = STATES;
        const ACCELERATION: usize = STATES + 1;
        let (k, c) = (self.stiffness_nm_per_rad, self.damping_nm_s_per_rad);
        let (j_o, j_d) = (output_inertia_kgm2, self.dyno_inertia_kgm2);
        let (kp, ki, lambda) = (
            self.kp_nm_s_per_rad,
            self.ki_nm_per_rad,
            self.filter_rate_per_s,
        );
        let mut m = SMatrix::<f64, { STATES + INPUTS }, { STATES + INPUTS }>::zeros();
        m[(OUTPUT_SPEED, OUTPUT_SPEED)] = -c / j_o;
        m[(OUTPUT_SPEED, DYNO_SPEED)] = c / j_o;
        m[(OUTPUT_SPEED, TWIST)] = -k / j_o;
        m[(OUTPUT_SPEED, TORQUE)] = 1.0 / j_o;
        m[(DYNO_SPEED, OUTPUT_SPEED)] = c / j_d;
        m[(DYNO_SPEED, DYNO_SPEED)] = -(c + kp) / j_d;
        m[(DYNO_SPEED, TWIST)] = k / j_d;
        m[(DYNO_SPEED, INTEGRAL)] = 1.0 / j_d;
        m[(DYNO_SPEED, REFERENCE)] = kp / j_d;
        m[(DYNO_SPEED, ACCELERATION)] = 1.0;
        m[(TWIST, OUTPUT_SPEED)] = 1.0;
        m[(TWIST, DYNO_SPEED)] = -1.0;
        m[(INTEGRAL, DYNO_SPEED)] = -ki;
        m[(INTEGRAL, REFERENCE)] = ki;
        m[(FILTERED, OUTPUT_SPEED)] = lambda * c;
        m[(FILTERED, DYNO_SPEED)] = -lambda * c;
        m[(FILTERED, TWIST)] = lambda * k;
        m[(FILTERED, FILTERED)] = -lambda;
        m[(REFERENCE, ACCELERATION)] = 1.0;
        let e = (m * h_s).exp();
        Discrete {
            inertia_bits: output_inertia_kgm2.to_bits(),
            h_bits: h_s.to_bits(),
            phi: e.fixed_view::<STATES, STATES>(0, 0).into_owned(),
            gamma: e.fixed_view::<STATES, INPUTS>(0, STATES).into_owned(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plant() -> LinearPlant {
        let text = include_str!("../../configs/bed-sim/conventional.toml");
        LinearPlant::new(&BedConfig::from_toml_str(text).unwrap())
    }

    fn start() -> State {
        State::from([40.0, 41.0, 0.01, -300.0, 50.0, 40.5])
    }

    #[test]
    fn two_half_steps_equal_one_step() {
        let mut plant = plant();
        for inertia in [0.5, 50.0, 700.0] {
            let whole = plant.advance(&start(), 800.0, 3.0, inertia, 1e-3);
            let half = plant.advance(&start(), 800.0, 3.0, inertia, 5e-4);
            let halves = plant.advance(&half, 800.0, 3.0, inertia, 5e-4);
            for (a, b) in whole.iter().zip(halves.iter()) {
                assert!(
                    (a - b).abs() <= 1e-9 * a.abs().max(1.0),
                    "{inertia}: {a} {b}"
                );
            }
        }
    }

    #[test]
    fn a_held_torque_settles_on_the_shaft_and_the_controller() {
        // Constant reference: the shaft carries the torque, the filter reads
        // it, the dyno holds the speed with its integral alone.
        let mut plant = plant();
        let mut state = start();
        for _ in 0..5000 {
            state = plant.advance(&state, 1200.0, 0.0, 50.0, 1e-3);
        }
        assert!((plant.shaft_torque_nm(&state) - 1200.0).abs() < 1e-6);
        assert!((state[index::FILTERED] - 1200.0).abs() < 1e-6);
        assert!((state[index::INTEGRAL] + 1200.0).abs() < 1e-6);
        assert!((state[index::DYNO_SPEED] - 40.5).abs() < 1e-9);
        assert!((state[index::OUTPUT_SPEED] - 40.5).abs() < 1e-9);
        assert!((plant.dyno_torque_nm(&state, 0.0) + 1200.0).abs() < 1e-6);
    }

    #[test]
    fn the_reference_ramps_with_the_acceleration() {
        let mut plant = plant();
        let end = plant.advance(&start(), 0.0, 4.0, 50.0, 0.25);
        assert!((end[index::REFERENCE] - (40.5 + 1.0)).abs() < 1e-12);
    }
}
