//! The clutch between the engine and the gearbox input: open, slipping
//! during a launch (holding the engine at the launch speed), slipping while
//! it engages at speed (capacity ramp, Coulomb friction), or locked.
//!
//! Friction always opposes the slip `ω_engine − ω_input`: the torque passed
//! to the gearbox input has the sign of the slip. The clutch locks when the
//! slip crosses zero (or is below 0.2 rad/s) with enough capacity to hold
//! the engine torque; at that instant the engine speed is set to the input
//! speed, a jump of at most that slip.

use crate::config::ClutchConfig;
use crate::units::rpm_to_rad_s;

use super::engine::Engine;

/// Slip in rad/s below which the clutch counts as synchronous.
const LOCK_SLIP_RAD_S: f64 = 0.2;
/// Speed difference in rad/s within which an open clutch starts to engage
/// at speed (the engine governor matches the speeds first).
const SYNC_WINDOW_RAD_S: f64 = 2.0;
/// Time constant in s of the launch control holding the engine speed.
const LAUNCH_SPEED_TIME_CONSTANT_S: f64 = 0.1;

/// What the clutch is doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum ClutchState {
    /// No torque: the engine is free.
    Open,
    /// Launch from (near) standstill: slipping, holding the engine at the
    /// launch speed and passing its torque.
    Launching,
    /// Engaging at speed: capacity ramps up, Coulomb friction.
    Engaging,
    /// Locked: the engine turns with the gearbox input.
    Locked,
}

/// What the driveline asks of the clutch for one sub-step.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ClutchCommand {
    /// The engine is to drive (be coupled); false opens the clutch.
    pub(crate) connect: bool,
    /// A slip launch from below idle speed may start (accelerator pressed).
    pub(crate) launch_allowed: bool,
    /// A locked clutch opens when the input speed falls below this (rad/s),
    /// so that the engine never stalls.
    pub(crate) open_below_rad_s: f64,
    /// Engage at once, without waiting for the engine speed to match (the
    /// end of a shift).
    pub(crate) engage_now: bool,
}

/// The clutch and its state.
#[derive(Clone, Debug)]
pub(crate) struct Clutch {
    max_torque_nm: f64,
    launch_speed_rad_s: f64,
    engagement_time_s: f64,
    launch_gain_nm_s_per_rad: f64,
    state: ClutchState,
    engaging_for_s: f64,
    last_slip_rad_s: f64,
    torque_nm: f64,
}

impl Clutch {
    /// An open clutch in front of an engine of `engine_inertia_kgm2`.
    pub(crate) fn new(config: &ClutchConfig, engine_inertia_kgm2: f64) -> Self {
        Self {
            max_torque_nm: config.max_torque_nm,
            launch_speed_rad_s: rpm_to_rad_s(config.launch_speed_rpm),
            engagement_time_s: config.engagement_time_s,
            launch_gain_nm_s_per_rad: engine_inertia_kgm2 / LAUNCH_SPEED_TIME_CONSTANT_S,
            state: ClutchState::Open,
            engaging_for_s: 0.0,
            last_slip_rad_s: 0.0,
            torque_nm: 0.0,
        }
    }

    /// The current state.
    pub(crate) fn state(&self) -> ClutchState {
        self.state
    }

    /// Torque in N·m passed to the gearbox input in the last sub-step
    /// (the engine torque when locked).
    pub(crate) fn torque_nm(&self) -> f64 {
        self.torque_nm
    }

    /// Engine speed in rad/s held during a launch.
    pub(crate) fn launch_speed_rad_s(&self) -> f64 {
        self.launch_speed_rad_s
    }

    /// Opens the clutch (the gearbox has no gear engaged).
    pub(crate) fn open(&mut self) {
        self.state = ClutchState::Open;
        self.torque_nm = 0.0;
    }

    /// Updates the state for this sub-step from the command, the engine and
    /// the gearbox input speed.
    pub(crate) fn update(
        &mut self,
        command: &ClutchCommand,
        engine: &Engine,
        input_speed_rad_s: f64,
        dt_s: f64,
    ) {
        let slip = engine.speed_rad_s() - input_speed_rad_s;
        self.state = match self.state {
            _ if !command.connect => ClutchState::Open,
            ClutchState::Locked if input_speed_rad_s < command.open_below_rad_s => {
                ClutchState::Open
            }
            ClutchState::Locked => ClutchState::Locked,
            ClutchState::Open if input_speed_rad_s < engine.idle_speed_rad_s() => {
                if command.launch_allowed {
                    ClutchState::Launching
                } else {
                    ClutchState::Open
                }
            }
            ClutchState::Open if command.engage_now || slip.abs() < SYNC_WINDOW_RAD_S => {
                self.engaging_for_s = 0.0;
                self.last_slip_rad_s = slip;
                ClutchState::Engaging
            }
            ClutchState::Open => ClutchState::Open,
            ClutchState::Launching if !command.launch_allowed => ClutchState::Open,
            ClutchState::Launching if slip <= LOCK_SLIP_RAD_S => ClutchState::Locked,
            ClutchState::Launching => ClutchState::Launching,
            ClutchState::Engaging => {
                self.engaging_for_s += dt_s;
                let crossed = slip * self.last_slip_rad_s <= 0.0 || slip.abs() < LOCK_SLIP_RAD_S;
                self.last_slip_rad_s = slip;
                if crossed && engine.torque_nm().abs() <= self.capacity_nm() {
                    ClutchState::Locked
                } else {
                    ClutchState::Engaging
                }
            }
        };
        if self.state == ClutchState::Open {
            self.torque_nm = 0.0;
        }
    }

    /// Torque in N·m the slipping clutch passes to the gearbox input this
    /// sub-step (0 unless launching or engaging); it is also recorded as the
    /// clutch torque.
    pub(crate) fn slip_torque_nm(&mut self, engine: &Engine, input_speed_rad_s: f64) -> f64 {
        let slip = engine.speed_rad_s() - input_speed_rad_s;
        let torque = match self.state {
            ClutchState::Launching if slip > 0.0 => (engine.torque_nm()
                + self.launch_gain_nm_s_per_rad * (engine.speed_rad_s() - self.launch_speed_rad_s))
                .clamp(0.0, self.max_torque_nm),
            ClutchState::Engaging => {
                let capacity = self.capacity_nm();
                if slip.abs() < LOCK_SLIP_RAD_S {
                    engine.torque_nm().clamp(-capacity, capacity)
                } else {
                    capacity.copysign(slip)
                }
            }
            ClutchState::Launching | ClutchState::Open | ClutchState::Locked => 0.0,
        };
        self.torque_nm = torque;
        torque
    }

    /// Records the torque passed by the locked clutch (the engine torque).
    pub(crate) fn set_locked_torque(&mut self, torque_nm: f64) {
        self.torque_nm = torque_nm;
    }

    /// Capacity in N·m while engaging: ramps from 0 to the maximum over the
    /// engagement time.
    fn capacity_nm(&self) -> f64 {
        self.max_torque_nm * (self.engaging_for_s / self.engagement_time_s).min(1.0)
    }
}
