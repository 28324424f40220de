//! The chassis model downstream of the dyno connection (spec section 3): measured shaft
//! torque -> simulated final drive -> wheel force; road load and friction brake against it; the
//! net force accelerates the simulated vehicle; its speed at the connection is the next dyno
//! speed set-point.
//!
//! Integrator: forces are sampled once per step (the measured torque is a zero-order hold over
//! the step anyway), speed advances explicitly, position by the trapezoid rule. Then every
//! force's work is `F·Δx` and the works sum to the change of kinetic energy *exactly* (to
//! rounding): `ΣF·Δx = m·(v1 − v0)/dt · (v0 + v1)/2 · dt = Δ(½mv²)`. The reported wheel-hub
//! work is the work the simulated vehicle really received, at any step size. The scheme is
//! exact for constant forces; the speed-dependent drag is first order in dt, with a time
//! constant m/(ρ·A·c_d·v) of minutes against steps of milliseconds. Stopping within a step
//! ends the step at zero speed (no roll-back through zero), with the same energy identity.

use crate::vehicle::GenericVehicle;
use crate::Invalid;

/// Where the dyno is connected: what is hardware on the bed and what is simulated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Connection {
    /// Gearbox output: the final drive is simulated.
    GearboxOutput,
    /// Wheel hubs: the final drive is hardware.
    WheelHub,
}

/// Drivetrain parameters of the chassis model.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct Drivetrain {
    /// Where the dyno is connected.
    pub connection: Connection,
    /// Final drive ratio (connection speed / wheel speed when simulated).
    pub final_drive_ratio: f64,
    /// Final drive efficiency (simulated part only).
    pub final_drive_efficiency: f64,
    /// Dynamic tyre radius, m.
    pub tyre_radius_m: f64,
    /// Inertia of real hardware downstream of the gearbox output, at the connection shaft,
    /// kg·m²; reduces the simulated rotational mass (report ch. 3).
    pub hardware_inertia_kgm2: f64,
    /// Friction brake force at full brake pedal as a deceleration of the test mass, m/s².
    pub max_brake_deceleration_mps2: f64,
}

impl Default for Drivetrain {
    fn default() -> Self {
        Self {
            connection: Connection::GearboxOutput,
            final_drive_ratio: 3.5,
            final_drive_efficiency: 0.96,
            tyre_radius_m: 0.5,
            hardware_inertia_kgm2: 0.0,
            max_brake_deceleration_mps2: 6.0,
        }
    }
}

impl Drivetrain {
    /// Connection shaft speed per vehicle speed, rad per m.
    pub fn shaft_per_vehicle(&self) -> f64 {
        match self.connection {
            Connection::GearboxOutput => self.final_drive_ratio / self.tyre_radius_m,
            Connection::WheelHub => 1.0 / self.tyre_radius_m,
        }
    }

    /// Wheel-hub force from the torque at the connection, N. Driving, the simulated final drive
    /// loses `1 − η` of the power flowing to the wheels; recuperating, the power flows back and
    /// the wheel must deliver `1/η` of what reaches the shaft.
    pub fn wheel_force_n(&self, shaft_torque_nm: f64) -> f64 {
        let ideal = shaft_torque_nm * self.shaft_per_vehicle();
        match self.connection {
            Connection::WheelHub => ideal,
            Connection::GearboxOutput if ideal >= 0.0 => ideal * self.final_drive_efficiency,
            Connection::GearboxOutput => ideal / self.final_drive_efficiency,
        }
    }

    /// Translational mass equivalent of the hardware inertia, kg.
    pub fn hardware_mass_kg(&self) -> f64 {
        self.hardware_inertia_kgm2 * self.shaft_per_vehicle().powi(2)
    }

    /// Checks the parameters; the error names the field and the rule.
    pub fn validate(&self) -> Result<(), Invalid> {
        let positive = |v: f64, name: &str| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Invalid::new(
                    format!("drivetrain.{name}"),
                    v,
                    "must be a finite number > 0",
                ))
            }
        };
        positive(self.final_drive_ratio, "final_drive_ratio")?;
        // A heavy-duty tyre: 0.3-0.7 m; the bounds leave room for any wheel a lab meets.
        if !(0.1..=2.0).contains(&self.tyre_radius_m) {
            return Err(Invalid::new(
                "drivetrain.tyre_radius_m",
                self.tyre_radius_m,
                "must be in 0.1-2 m",
            ));
        }
        if !(0.5..=50.0).contains(&self.final_drive_ratio) {
            return Err(Invalid::new(
                "drivetrain.final_drive_ratio",
                self.final_drive_ratio,
                "must be in 0.5-50",
            ));
        }
        positive(
            self.max_brake_deceleration_mps2,
            "max_brake_deceleration_mps2",
        )?;
        if !(self.final_drive_efficiency > 0.5 && self.final_drive_efficiency <= 1.0) {
            return Err(Invalid::new(
                "drivetrain.final_drive_efficiency",
                self.final_drive_efficiency,
                "must be in (0.5, 1]",
            ));
        }
        if !(self.hardware_inertia_kgm2.is_finite() && self.hardware_inertia_kgm2 >= 0.0) {
            return Err(Invalid::new(
                "drivetrain.hardware_inertia_kgm2",
                self.hardware_inertia_kgm2,
                "must be >= 0",
            ));
        }
        Ok(())
    }
}

/// Inputs of one chassis step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ChassisInput {
    /// Measured torque at the connection (dyno load cell), N·m.
    pub shaft_torque_nm: f64,
    /// Brake pedal, 0..1.
    pub brake: f64,
    /// Road gradient, %.
    pub gradient_percent: f64,
}

/// Results of one chassis step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ChassisOutput {
    /// Vehicle speed at the end of the step, m/s.
    pub speed_mps: f64,
    /// Mean acceleration over the step, m/s².
    pub acceleration_mps2: f64,
    /// Distance covered in the step, m.
    pub distance_m: f64,
    /// Propulsion force at the wheel hubs from the powertrain (negative when recuperating or
    /// engine braking), N.
    pub wheel_force_n: f64,
    /// Wheel-hub power at the step's mean speed, W.
    pub wheel_power_w: f64,
    /// Wheel-hub work of the step (`F_wheel·Δx`), J.
    pub wheel_work_j: f64,
    /// Friction brake force (>= 0, acting against motion), N.
    pub friction_brake_force_n: f64,
    /// Road load (rolling, air, climbing), N.
    pub road_load_n: f64,
    /// Dyno speed set-point at the connection, rad/s.
    pub setpoint_speed_rad_s: f64,
    /// Its time derivative, rad/s².
    pub setpoint_acceleration_rad_s2: f64,
}

/// Energy bookkeeping of the chassis since the start, J.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EnergyLedger {
    /// Work of the powertrain at the wheel hubs (signed sum).
    pub wheel_j: f64,
    /// Work against road load (signed: a downhill gives energy back).
    pub road_load_j: f64,
    /// Work dissipated by the friction brake (>= 0).
    pub friction_brake_j: f64,
}

/// The simulated vehicle.
#[derive(Debug, Clone)]
pub struct Chassis {
    vehicle: GenericVehicle,
    drivetrain: Drivetrain,
    mass_kg: f64,
    speed_mps: f64,
    distance_m: f64,
    ledger: EnergyLedger,
}

impl Chassis {
    /// A vehicle at rest. Fails when the hardware inertia exceeds the simulated rotational mass.
    pub fn new(vehicle: GenericVehicle, drivetrain: Drivetrain) -> Result<Self, Invalid> {
        drivetrain.validate()?;
        let rotational_kg = vehicle.curb_mass_kg * vehicle.rotational_mass_factor;
        if drivetrain.hardware_mass_kg() > rotational_kg {
            return Err(Invalid::new(
                "drivetrain.hardware_inertia_kgm2",
                drivetrain.hardware_inertia_kgm2,
                format!(
                    "is {:.0} kg at the wheels, more than the generic rotational mass {rotational_kg:.0} kg",
                    drivetrain.hardware_mass_kg()
                ),
            ));
        }
        // eq. 7: test mass plus 7 % of curb mass, less what the hardware really spins.
        let mass_kg = vehicle.inertial_mass_kg() - drivetrain.hardware_mass_kg();
        Ok(Self {
            vehicle,
            drivetrain,
            mass_kg,
            speed_mps: 0.0,
            distance_m: 0.0,
            ledger: EnergyLedger::default(),
        })
    }

    /// Vehicle speed, m/s.
    pub fn speed_mps(&self) -> f64 {
        self.speed_mps
    }

    /// Distance since the start, m.
    pub fn distance_m(&self) -> f64 {
        self.distance_m
    }

    /// Mass the simulation accelerates, kg.
    pub fn mass_kg(&self) -> f64 {
        self.mass_kg
    }

    /// The drivetrain parameters.
    pub fn drivetrain(&self) -> &Drivetrain {
        &self.drivetrain
    }

    /// Energy bookkeeping since the start.
    pub fn ledger(&self) -> EnergyLedger {
        self.ledger
    }

    /// Kinetic energy of the simulated mass, J.
    pub fn kinetic_energy_j(&self) -> f64 {
        0.5 * self.mass_kg * self.speed_mps * self.speed_mps
    }

    /// Largest friction brake force, N.
    pub fn max_brake_force_n(&self) -> f64 {
        self.vehicle.test_mass_kg * self.drivetrain.max_brake_deceleration_mps2
    }

    /// Friction brake force for a brake pedal given the powertrain's own braking at the wheels:
    /// the pedal asks for a total braking force; what recuperation (or engine braking) already
    /// delivers is not braked again (spec section 3, "must not brake twice").
    pub fn friction_brake_force_n(&self, brake: f64, wheel_force_n: f64) -> f64 {
        let demand = brake.clamp(0.0, 1.0) * self.max_brake_force_n();
        (demand - (-wheel_force_n).max(0.0)).max(0.0)
    }

    /// Advances the vehicle by `dt_s`.
    pub fn step(&mut self, input: &ChassisInput, dt_s: f64) -> ChassisOutput {
        let v0 = self.speed_mps;
        let wheel_force_n = self.drivetrain.wheel_force_n(input.shaft_torque_nm);
        let road_load_n = self.vehicle.road_load_n(v0, input.gradient_percent);
        let brake_n = self.friction_brake_force_n(input.brake, wheel_force_n);
        let net_n = wheel_force_n - road_load_n - brake_n;
        let (v1, dx) = if v0 <= 0.0 && net_n <= 0.0 {
            // At rest and pushed backwards (or not at all): held, no roll-back (spec section 3).
            (0.0, 0.0)
        } else {
            let a = net_n / self.mass_kg;
            let v1 = v0 + a * dt_s;
            if v1 < 0.0 {
                // Stops within the step at distance v0²/(2|a|).
                (0.0, v0 * v0 / (2.0 * -a))
            } else {
                (v1, 0.5 * (v0 + v1) * dt_s)
            }
        };
        self.speed_mps = v1;
        self.distance_m += dx;
        self.ledger.wheel_j += wheel_force_n * dx;
        self.ledger.road_load_j += road_load_n * dx;
        self.ledger.friction_brake_j += brake_n * dx;
        let k = self.drivetrain.shaft_per_vehicle();
        let acceleration_mps2 = (v1 - v0) / dt_s;
        ChassisOutput {
            speed_mps: v1,
            acceleration_mps2,
            distance_m: dx,
            wheel_force_n,
            wheel_power_w: wheel_force_n * dx / dt_s,
            wheel_work_j: wheel_force_n * dx,
            friction_brake_force_n: brake_n,
            road_load_n,
            setpoint_speed_rad_s: v1 * k,
            setpoint_acceleration_rad_s2: acceleration_mps2 * k,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle::GRAVITY_MPS2;
    use proptest::prelude::*;

    fn vehicle() -> GenericVehicle {
        GenericVehicle::from_rated_power_kw(200.0).unwrap()
    }

    fn wheel_hub() -> Drivetrain {
        Drivetrain {
            connection: Connection::WheelHub,
            ..Drivetrain::default()
        }
    }

    /// The vehicle with only rolling resistance (no air drag).
    fn rolling_only() -> GenericVehicle {
        GenericVehicle {
            drag_coefficient: 0.0,
            ..vehicle()
        }
    }

    #[test]
    fn constant_force_matches_the_analytic_solution() {
        // No drag, no rolling: v = F t / m, x = F t² / (2 m), at any step size.
        let v = GenericVehicle {
            drag_coefficient: 0.0,
            rolling_resistance_coefficient: 0.0,
            ..vehicle()
        };
        for dt in [0.01, 0.001, 0.37] {
            let mut c = Chassis::new(v, wheel_hub()).unwrap();
            let torque = 5000.0;
            let force = torque / 0.5;
            let steps = (20.0 / dt) as usize;
            for _ in 0..steps {
                c.step(
                    &ChassisInput {
                        shaft_torque_nm: torque,
                        ..Default::default()
                    },
                    dt,
                );
            }
            let t = steps as f64 * dt;
            let m = c.mass_kg();
            assert!((c.speed_mps() - force * t / m).abs() < 1e-9, "dt {dt}");
            assert!(
                (c.distance_m() - force * t * t / (2.0 * m)).abs() < 1e-6,
                "dt {dt}"
            );
        }
    }

    #[test]
    fn coast_down_with_rolling_resistance_stops_where_physics_says() {
        // Decelerates at m_test·g·mu_r / m_eff from 20 m/s: stops at t = v0/a after v0²/(2a).
        let v = rolling_only();
        let mut c = Chassis::new(v, wheel_hub()).unwrap();
        let a_roll = v.test_mass_kg * GRAVITY_MPS2 * v.rolling_resistance_coefficient / c.mass_kg();
        c.speed_mps = 20.0;
        let x0 = c.distance_m();
        let t_stop = 20.0 / a_roll;
        let dt = 0.01;
        let mut t = 0.0;
        while c.speed_mps() > 0.0 {
            c.step(&ChassisInput::default(), dt);
            t += dt;
            assert!(t < t_stop + 1.0, "did not stop");
        }
        assert!(
            (t - t_stop).abs() <= dt,
            "stopped at {t}, expected {t_stop}"
        );
        let dist = c.distance_m() - x0;
        let expect = 400.0 / (2.0 * a_roll);
        assert!((dist - expect).abs() < 1e-6 * expect, "{dist} vs {expect}");
        // Held at rest afterwards: no roll-back, even on a downhill... of -0 % and uphill 10 %.
        for g in [0.0, 10.0] {
            let out = c.step(
                &ChassisInput {
                    gradient_percent: g,
                    ..Default::default()
                },
                dt,
            );
            assert_eq!((out.speed_mps, out.distance_m), (0.0, 0.0));
        }
    }

    #[test]
    fn final_drive_efficiency_acts_in_the_direction_of_power_flow() {
        let d = Drivetrain::default();
        let k = d.final_drive_ratio / d.tyre_radius_m;
        assert!((d.wheel_force_n(100.0) - 100.0 * k * 0.96).abs() < 1e-9);
        assert!((d.wheel_force_n(-100.0) + 100.0 * k / 0.96).abs() < 1e-9);
        // Power at the wheel vs at the shaft: less when driving, more when recuperating.
        let shaft_power = |t: f64| t * k; // per m/s of vehicle speed
        assert!(d.wheel_force_n(100.0) < shaft_power(100.0));
        assert!(d.wheel_force_n(-100.0).abs() > shaft_power(-100.0).abs());
        assert_eq!(wheel_hub().wheel_force_n(-100.0), -200.0);
    }

    #[test]
    fn friction_brake_only_supplies_what_recuperation_does_not() {
        let c = Chassis::new(vehicle(), Drivetrain::default()).unwrap();
        let full = c.max_brake_force_n();
        assert_eq!(c.friction_brake_force_n(0.5, 0.0), 0.5 * full);
        assert_eq!(c.friction_brake_force_n(0.5, -0.2 * full), 0.3 * full);
        assert_eq!(c.friction_brake_force_n(0.5, -0.7 * full), 0.0);
        // Positive wheel force (driving while braking) does not reduce the friction brake.
        assert_eq!(c.friction_brake_force_n(0.5, 0.1 * full), 0.5 * full);
    }

    #[test]
    fn set_point_follows_the_connection() {
        let mut c = Chassis::new(vehicle(), Drivetrain::default()).unwrap();
        let out = c.step(
            &ChassisInput {
                shaft_torque_nm: 3000.0,
                ..Default::default()
            },
            0.01,
        );
        assert!((out.setpoint_speed_rad_s - out.speed_mps * 3.5 / 0.5).abs() < 1e-12);
        assert!((out.setpoint_acceleration_rad_s2 - out.acceleration_mps2 * 7.0).abs() < 1e-9);
    }

    #[test]
    fn hardware_inertia_reduces_the_simulated_mass() {
        let d = Drivetrain {
            hardware_inertia_kgm2: 2.0,
            ..Drivetrain::default()
        };
        let c = Chassis::new(vehicle(), d).unwrap();
        assert!((vehicle().inertial_mass_kg() - c.mass_kg() - 2.0 * 49.0).abs() < 1e-9);
        let too_much = Drivetrain {
            hardware_inertia_kgm2: 1e4,
            ..Drivetrain::default()
        };
        assert!(Chassis::new(vehicle(), too_much)
            .unwrap_err()
            .to_string()
            .contains("hardware_inertia_kgm2"));
    }

    proptest! {
        #[test]
        fn energy_ledger_closes_and_speed_never_negative(
            torques in proptest::collection::vec(-8000.0f64..8000.0, 1..400),
            brakes in proptest::collection::vec(0.0f64..1.0, 1..400),
            gradient in -8.0f64..8.0,
            dt in 0.0005f64..0.05,
        ) {
            let mut c = Chassis::new(vehicle(), Drivetrain::default()).unwrap();
            for (i, &t) in torques.iter().enumerate() {
                let brake = brakes[i % brakes.len()];
                let out = c.step(&ChassisInput { shaft_torque_nm: t, brake, gradient_percent: gradient }, dt);
                prop_assert!(out.speed_mps >= 0.0);
            }
            let l = c.ledger();
            let balance = l.wheel_j - l.road_load_j - l.friction_brake_j - c.kinetic_energy_j();
            let scale = l.wheel_j.abs() + l.road_load_j.abs() + l.friction_brake_j + 1.0;
            prop_assert!(balance.abs() <= 1e-9 * scale, "balance {balance} of {scale}");
        }

        #[test]
        fn more_torque_never_means_less_speed(
            base in 0.0f64..6000.0,
            extra in 0.0f64..3000.0,
            steps in 1usize..300,
        ) {
            let mut a = Chassis::new(vehicle(), Drivetrain::default()).unwrap();
            let mut b = a.clone();
            for _ in 0..steps {
                let va = a.step(&ChassisInput { shaft_torque_nm: base, ..Default::default() }, 0.01).speed_mps;
                let vb = b.step(&ChassisInput { shaft_torque_nm: base + extra, ..Default::default() }, 0.01).speed_mps;
                prop_assert!(vb >= va);
            }
        }
    }
}
