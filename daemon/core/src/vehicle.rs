//! The generic vehicle of gtr No. 4 Annex 10 (report ch. 4, spec section 2): every road-load
//! parameter follows from the rated power of the hybrid system.

use serde::Serialize;

/// Standard gravity, m/s² (spec section 2).
pub const GRAVITY_MPS2: f64 = 9.80665;
/// Air density fixed by the regulation, kg/m³ (spec section 2).
pub const AIR_DENSITY_KG_M3: f64 = 1.17;
/// Rotational inertia of the drivetrain as a share of the curb mass (spec section 2).
pub const ROTATIONAL_MASS_FACTOR: f64 = 0.07;
/// Rated powers ptbd accepts, kW. The equations are fitted to heavy-duty vehicles; outside
/// this range they give masses no heavy-duty vehicle has.
pub const RATED_POWER_RANGE_KW: (f64, f64) = (20.0, 1000.0);

/// Test mass above which the curb mass is fixed (spec section 2, eq. 2).
pub const CURB_MASS_BRANCH_KG: f64 = 35240.0;
/// Test mass above which the frontal area is fixed (spec section 2, eq. 3).
pub const FRONTAL_AREA_BRANCH_KG: f64 = 18050.0;

/// Road-load parameters of the generic vehicle for one rated power.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GenericVehicle {
    /// Rated power of the hybrid system, kW.
    pub rated_power_kw: f64,
    /// Vehicle test mass, kg.
    pub test_mass_kg: f64,
    /// Vehicle curb mass, kg.
    pub curb_mass_kg: f64,
    /// Frontal area, m².
    pub frontal_area_m2: f64,
    /// Air drag coefficient.
    pub drag_coefficient: f64,
    /// Rolling resistance coefficient.
    pub rolling_resistance_coefficient: f64,
    /// Rotational mass as a share of curb mass.
    pub rotational_mass_factor: f64,
}

/// A rated power outside [`RATED_POWER_RANGE_KW`] or not a finite number.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "rated power {0} kW is outside the range {lo}-{hi} kW the generic vehicle is defined for",
    lo = RATED_POWER_RANGE_KW.0,
    hi = RATED_POWER_RANGE_KW.1
)]
pub struct RatedPowerError(pub f64);

impl GenericVehicle {
    /// The generic vehicle for a rated power in kW (spec section 2, eq. 1-6).
    pub fn from_rated_power_kw(rated_power_kw: f64) -> Result<Self, RatedPowerError> {
        let (lo, hi) = RATED_POWER_RANGE_KW;
        if !(lo..=hi).contains(&rated_power_kw) {
            return Err(RatedPowerError(rated_power_kw));
        }
        let p = rated_power_kw;
        // eq. 1
        let m_test = 15.1 * p.powf(1.31);
        // eq. 2
        let m_curb = if m_test <= CURB_MASS_BRANCH_KG {
            -7.38e-6 * m_test * m_test + 0.604 * m_test
        } else {
            12120.0
        };
        // eq. 3
        let area = if m_test <= FRONTAL_AREA_BRANCH_KG {
            -1.69e-8 * m_test * m_test + 6.33e-4 * m_test + 1.67
        } else {
            7.59
        };
        // eq. 4
        let c_d = (0.00299 * area - 0.000832) * 2.0 * GRAVITY_MPS2 * 3.6 * 3.6
            / (AIR_DENSITY_KG_M3 * area);
        // eq. 5
        let mu_r = 0.00513 + 17.6 / m_test;
        Ok(Self {
            rated_power_kw,
            test_mass_kg: m_test,
            curb_mass_kg: m_curb,
            frontal_area_m2: area,
            drag_coefficient: c_d,
            rolling_resistance_coefficient: mu_r,
            // eq. 6
            rotational_mass_factor: ROTATIONAL_MASS_FACTOR,
        })
    }

    /// Rated power, W.
    pub fn rated_power_w(&self) -> f64 {
        self.rated_power_kw * 1e3
    }

    /// Mass accelerated in eq. 7: test mass plus the rotational mass equivalent, kg.
    pub fn inertial_mass_kg(&self) -> f64 {
        self.test_mass_kg + self.curb_mass_kg * self.rotational_mass_factor
    }

    /// Steady road load at a speed and gradient, N (eq. 7 without the inertia term, with the
    /// gradient of spec section 3: rolling resistance on cos(alpha), climbing force on
    /// sin(alpha)).
    pub fn road_load_n(&self, speed_mps: f64, gradient_percent: f64) -> f64 {
        let alpha = (gradient_percent / 100.0).atan();
        let weight_n = self.test_mass_kg * GRAVITY_MPS2;
        weight_n * self.rolling_resistance_coefficient * alpha.cos()
            + 0.5
                * AIR_DENSITY_KG_M3
                * self.frontal_area_m2
                * self.drag_coefficient
                * speed_mps
                * speed_mps
            + weight_n * alpha.sin()
    }

    /// Average traction force over one schedule interval from speed `v0` to `v1` in `dt_s`
    /// at a gradient, N (eq. 7; drag on the mean speed).
    pub fn interval_traction_force_n(
        &self,
        v0_mps: f64,
        v1_mps: f64,
        dt_s: f64,
        gradient_percent: f64,
    ) -> f64 {
        let v_mean = 0.5 * (v0_mps + v1_mps);
        // eq. 7
        self.inertial_mass_kg() * (v1_mps - v0_mps) / dt_s
            + self.road_load_n(v_mean, gradient_percent)
    }

    /// Average traction power over one schedule interval, W (eq. 8).
    pub fn interval_traction_power_w(
        &self,
        v0_mps: f64,
        v1_mps: f64,
        dt_s: f64,
        gradient_percent: f64,
    ) -> f64 {
        // eq. 8
        self.interval_traction_force_n(v0_mps, v1_mps, dt_s, gradient_percent)
            * 0.5
            * (v0_mps + v1_mps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn spec_check_values_at_130_kw() {
        let v = GenericVehicle::from_rated_power_kw(130.0).unwrap();
        assert!(close(v.test_mass_kg, 8876.5, 0.1), "{}", v.test_mass_kg);
        assert!(close(v.curb_mass_kg, 4779.9, 0.1), "{}", v.curb_mass_kg);
        assert!(
            close(v.frontal_area_m2, 5.96, 0.005),
            "{}",
            v.frontal_area_m2
        );
        assert!(close(v.rolling_resistance_coefficient, 0.0071, 0.00005));
        assert!(
            close(v.drag_coefficient, 0.619, 0.0005),
            "{}",
            v.drag_coefficient
        );
    }

    #[test]
    fn spec_check_values_at_400_kw() {
        // Report Figure 5.5: 400 kW gives a 38.7 t vehicle; both fixed branches apply.
        let v = GenericVehicle::from_rated_power_kw(400.0).unwrap();
        assert!(close(v.test_mass_kg, 38_700.0, 50.0), "{}", v.test_mass_kg);
        assert_eq!(v.curb_mass_kg, 12120.0);
        assert_eq!(v.frontal_area_m2, 7.59);
        let c_d = (0.00299 * 7.59 - 0.000832) * 2.0 * GRAVITY_MPS2 * 3.6 * 3.6 / (1.17 * 7.59);
        assert!(close(v.drag_coefficient, c_d, 1e-12));
        assert!(close(
            v.rolling_resistance_coefficient,
            0.00513 + 17.6 / v.test_mass_kg,
            1e-15
        ));
    }

    /// Rated power at which eq. 1 gives exactly `mass_kg`.
    fn power_for_mass(mass_kg: f64) -> f64 {
        (mass_kg / 15.1).powf(1.0 / 1.31)
    }

    #[test]
    fn curb_mass_branch_at_35240_kg() {
        let p = power_for_mass(CURB_MASS_BRANCH_KG);
        let below = GenericVehicle::from_rated_power_kw(p * (1.0 - 1e-9)).unwrap();
        let above = GenericVehicle::from_rated_power_kw(p * (1.0 + 1e-9)).unwrap();
        assert!(
            below.test_mass_kg <= CURB_MASS_BRANCH_KG && above.test_mass_kg > CURB_MASS_BRANCH_KG
        );
        let m = below.test_mass_kg;
        assert!(close(
            below.curb_mass_kg,
            -7.38e-6 * m * m + 0.604 * m,
            1e-9
        ));
        assert_eq!(above.curb_mass_kg, 12120.0);
        // The two branches nearly meet at the boundary (12119.5 kg vs 12120 kg).
        assert!(
            close(below.curb_mass_kg, 12120.0, 1.0),
            "{}",
            below.curb_mass_kg
        );
    }

    #[test]
    fn frontal_area_branch_at_18050_kg() {
        let p = power_for_mass(FRONTAL_AREA_BRANCH_KG);
        let below = GenericVehicle::from_rated_power_kw(p * (1.0 - 1e-9)).unwrap();
        let above = GenericVehicle::from_rated_power_kw(p * (1.0 + 1e-9)).unwrap();
        assert!(
            below.test_mass_kg <= FRONTAL_AREA_BRANCH_KG
                && above.test_mass_kg > FRONTAL_AREA_BRANCH_KG
        );
        let m = below.test_mass_kg;
        assert!(close(
            below.frontal_area_m2,
            -1.69e-8 * m * m + 6.33e-4 * m + 1.67,
            1e-12
        ));
        assert_eq!(above.frontal_area_m2, 7.59);
        assert!(
            close(below.frontal_area_m2, 7.59, 0.01),
            "{}",
            below.frontal_area_m2
        );
    }

    #[test]
    fn rated_power_outside_range_is_refused() {
        for p in [0.0, 19.9, 1000.1, f64::NAN, f64::INFINITY, -5.0] {
            assert!(GenericVehicle::from_rated_power_kw(p).is_err(), "{p}");
        }
        assert!(GenericVehicle::from_rated_power_kw(20.0).is_ok());
        assert!(GenericVehicle::from_rated_power_kw(1000.0).is_ok());
    }

    #[test]
    fn road_load_on_gradient() {
        let v = GenericVehicle::from_rated_power_kw(200.0).unwrap();
        let flat = v.road_load_n(0.0, 0.0);
        assert!(close(
            flat,
            v.test_mass_kg * GRAVITY_MPS2 * v.rolling_resistance_coefficient,
            1e-9
        ));
        // 5 % climb: weight times sin(atan(0.05)) on top of a slightly smaller rolling term.
        let alpha = 0.05_f64.atan();
        let w = v.test_mass_kg * GRAVITY_MPS2;
        let expect = w * v.rolling_resistance_coefficient * alpha.cos() + w * alpha.sin();
        assert!(close(v.road_load_n(0.0, 5.0), expect, 1e-9));
    }
}
