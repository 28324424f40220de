//! The engine–clutch–gearbox chain shared by both powertrains, with an
//! optional torque source on the gearbox input node (the P2 e-machine).
//!
//! Nodes: the engine (inertia `J_e`, integrated here while the clutch is not
//! locked), the gearbox input (`J_in`: gearbox input side plus any rotor on
//! it, rigid with the output while a gear is engaged), the output shaft
//! (`J_o`, integrated by the bed). With ratio `i` the bed sees:
//!
//! | state                     | torque at the output        | inertia at the output       |
//! |---------------------------|-----------------------------|-----------------------------|
//! | gear in, clutch locked    | `gear(T_e + T_in)`          | `J_o + (J_e + J_in)·i²`     |
//! | gear in, clutch slipping  | `gear(T_clutch + T_in)`     | `J_o + J_in·i²`             |
//! | gear in, clutch open      | `gear(T_in)`                | `J_o + J_in·i²`             |
//! | no gear                   | 0                           | `J_o`                       |
//!
//! where `gear(T)` applies the ratio and the mesh efficiency.

use crate::config::{ConfigError, PowertrainConfig};
use crate::telemetry::Telemetry;

use super::clutch::{Clutch, ClutchCommand, ClutchState};
use super::engine::Engine;
use super::gearbox::{Gearbox, ShiftInputs, ShiftPhase};
use super::PowertrainState;

/// What the powertrain control asks of the driveline for one sub-step.
#[derive(Clone, Copy, Debug)]
pub(crate) struct DrivelineRequest {
    /// The brake pedal is pressed: the clutch opens below the launch speed.
    pub(crate) braking: bool,
    /// The engine is to drive (clutch closed); false: it idles decoupled.
    pub(crate) connect_engine: bool,
    /// A slip launch may start (accelerator pressed).
    pub(crate) launch_allowed: bool,
    /// Engine torque demand in N·m (net), before governors, ramps and limits.
    pub(crate) engine_torque_nm: f64,
    /// Torque in N·m applied at the gearbox input node (the e-machine). The
    /// caller scales it by [`Driveline::input_torque_factor`].
    pub(crate) input_torque_nm: f64,
}

/// Engine, clutch and gearbox.
#[derive(Clone, Debug)]
pub(crate) struct Driveline {
    engine: Engine,
    clutch: Clutch,
    gearbox: Gearbox,
    output_inertia_kgm2: f64,
    input_inertia_kgm2: f64,
}

impl Driveline {
    /// A driveline in neutral with the engine idling; `rotor_inertia_kgm2`
    /// is added to the gearbox input node (0 for a conventional powertrain).
    ///
    /// # Errors
    /// A [`ConfigError`] if the configuration has no clutch or gearbox.
    pub(crate) fn new(
        config: &PowertrainConfig,
        rotor_inertia_kgm2: f64,
    ) -> Result<Self, ConfigError> {
        let (clutch, gearbox) = config.driveline()?;
        let engine = Engine::new(&config.engine);
        let clutch = Clutch::new(clutch, engine.inertia_kgm2());
        Ok(Self {
            engine,
            clutch,
            gearbox: Gearbox::new(gearbox),
            output_inertia_kgm2: config.output_inertia_kgm2,
            input_inertia_kgm2: gearbox.input_inertia_kgm2 + rotor_inertia_kgm2,
        })
    }

    /// The engine.
    pub(crate) fn engine(&self) -> &Engine {
        &self.engine
    }

    /// The engine, to command (preconditioning).
    pub(crate) fn engine_mut(&mut self) -> &mut Engine {
        &mut self.engine
    }

    /// The clutch.
    pub(crate) fn clutch(&self) -> &Clutch {
        &self.clutch
    }

    /// The smallest inertia at the output: gearbox in neutral.
    pub(crate) fn min_output_inertia_kgm2(&self) -> f64 {
        self.output_inertia_kgm2
    }

    /// Speed in rad/s of the gearbox input node at `output_speed_rad_s`:
    /// through the engaged gear, or the gear being shifted to (the
    /// synchronizer holds it there), or 0 in neutral.
    pub(crate) fn input_speed_rad_s(&self, output_speed_rad_s: f64) -> f64 {
        self.gearbox
            .engaged_ratio()
            .or(self.gearbox.target_ratio())
            .map_or(0.0, |ratio| ratio * output_speed_rad_s)
    }

    /// Factor 0..1 for torques at the gearbox input node: 0 with no gear
    /// engaged, the shift ramps while shifting, 1 otherwise.
    pub(crate) fn input_torque_factor(&self) -> f64 {
        if self.gearbox.engaged().is_some() {
            self.gearbox.torque_factor()
        } else {
            0.0
        }
    }

    /// True when in drive (a gear selected, or shifting between gears).
    pub(crate) fn ready(&self) -> bool {
        self.gearbox.in_drive()
    }

    /// True while the clutch slips, or a shift is in progress (but for its
    /// neutral phase) or may start within `horizon_s` (see
    /// [`crate::Powertrain::transient`] and `Gearbox::shift_near`).
    pub(crate) fn transient(&self, horizon_s: f64) -> bool {
        self.gearbox.shift_near(horizon_s)
            || matches!(
                self.clutch.state(),
                ClutchState::Launching | ClutchState::Engaging
            )
    }

    /// Advances the gearbox for the sub-step: the shift schedule (neutral
    /// when `drive` is false; `load` is the accelerator) and any shift in
    /// progress. Call before [`Driveline::step`], so that the torques the
    /// caller computes for the gearbox input see the gear of this sub-step.
    pub(crate) fn update_gearbox(
        &mut self,
        drive: bool,
        load: f64,
        output_speed_rad_s: f64,
        dt_s: f64,
    ) {
        self.gearbox.update(
            &ShiftInputs {
                drive,
                load,
                output_speed_rad_s,
                clutch: self.clutch.state(),
                idle_speed_rad_s: self.engine.idle_speed_rad_s(),
            },
            dt_s,
        );
    }

    /// Advances clutch and engine by `dt_s` with the output shaft at
    /// `output_speed_rad_s`; returns the torque and inertia at the output.
    pub(crate) fn step(
        &mut self,
        request: &DrivelineRequest,
        output_speed_rad_s: f64,
        dt_s: f64,
    ) -> PowertrainState {
        let idle = self.engine.idle_speed_rad_s();
        let Some(ratio) = self.gearbox.engaged_ratio() else {
            self.clutch.open();
            let target = match self.gearbox.target_ratio() {
                Some(ratio) if request.connect_engine => (ratio * output_speed_rad_s).max(idle),
                _ => idle,
            };
            let demand = self.engine.governor_torque_nm(target);
            self.engine.update_torque(demand, dt_s);
            self.engine.accelerate(0.0, dt_s);
            return PowertrainState {
                output_torque_nm: 0.0,
                output_inertia_kgm2: self.output_inertia_kgm2,
            };
        };

        let input_speed = ratio * output_speed_rad_s;
        let command = ClutchCommand {
            connect: request.connect_engine,
            launch_allowed: request.launch_allowed,
            open_below_rad_s: if request.braking {
                self.clutch.launch_speed_rad_s()
            } else {
                idle
            },
            engage_now: self.gearbox.phase() == Some(ShiftPhase::TorqueUp),
        };
        self.clutch
            .update(&command, &self.engine, input_speed, dt_s);
        let state = self.clutch.state();
        if state == ClutchState::Locked {
            self.engine.set_speed(input_speed);
        }
        let demand = match state {
            ClutchState::Locked | ClutchState::Engaging => {
                request.engine_torque_nm * self.gearbox.torque_factor()
            }
            ClutchState::Launching => request.engine_torque_nm,
            ClutchState::Open => {
                let target = if request.connect_engine && input_speed >= idle {
                    input_speed
                } else {
                    idle
                };
                self.engine.governor_torque_nm(target)
            }
        };
        self.engine.update_torque(demand, dt_s);

        let reflection = ratio * ratio;
        let (input_torque, inertia) = if state == ClutchState::Locked {
            self.clutch.set_locked_torque(self.engine.torque_nm());
            (
                self.engine.torque_nm() + request.input_torque_nm,
                self.output_inertia_kgm2
                    + (self.engine.inertia_kgm2() + self.input_inertia_kgm2) * reflection,
            )
        } else {
            let clutch_torque = self.clutch.slip_torque_nm(&self.engine, input_speed);
            self.engine.accelerate(clutch_torque, dt_s);
            (
                clutch_torque + request.input_torque_nm,
                self.output_inertia_kgm2 + self.input_inertia_kgm2 * reflection,
            )
        };
        PowertrainState {
            output_torque_nm: self.gearbox.output_torque_nm(input_torque, ratio),
            output_inertia_kgm2: inertia,
        }
    }

    /// Engine and gear telemetry (`present` = ENGINE | GEAR).
    pub(crate) fn telemetry(&self) -> Telemetry {
        Telemetry {
            present: Telemetry::ENGINE | Telemetry::GEAR,
            engine_speed_rad_s: self.engine.speed_rad_s(),
            engine_torque_nm: self.engine.torque_nm(),
            gear: self.gearbox.gear_number(),
            shifting: self.gearbox.shifting(),
            ..Telemetry::default()
        }
    }
}
