//! Configuration errors name the field path and the rule.

mod common;

use bed_sim::{Bed, BedConfig, ConfigError};
use common::{CONVENTIONAL, HYBRID, HYBRID_BUS, HYBRID_TRUCK, SERIAL_BUS};

/// The shipped text with `from` replaced by `to` (which must occur once).
fn edited(text: &str, from: &str, to: &str) -> String {
    assert_eq!(text.matches(from).count(), 1, "`{from}` must occur once");
    text.replacen(from, to, 1)
}

fn error(text: &str) -> ConfigError {
    BedConfig::from_toml_str(text).expect_err("the edited configuration must be refused")
}

#[test]
fn shipped_configurations_are_valid() {
    // The report's vehicles at their rated powers (9.2.1-9.2.3), beside
    // today's 200 kW conventional truck and P2.
    for (text, rated_kw) in [
        (CONVENTIONAL, 200.0),
        (HYBRID, 200.0),
        (HYBRID_TRUCK, 130.0),
        (HYBRID_BUS, 193.0),
        (SERIAL_BUS, 145.0),
    ] {
        let config = BedConfig::from_toml_str(text).unwrap();
        assert_eq!(config.physics_rate_hz, 10_000.0);
        let bed = Bed::new(&config).unwrap();
        let rated = bed.rated_power_w() / 1e3;
        assert!(
            (rated - rated_kw).abs() < 0.01 * rated_kw,
            "{rated} kW, not {rated_kw}"
        );
    }
}

#[test]
fn missing_field_is_named() {
    let text = edited(CONVENTIONAL, "inertia_kgm2 = 4.0\n", "");
    let error = error(&text);
    assert_eq!(error.field(), "dyno.inertia_kgm2");
    assert_eq!(error.to_string(), "dyno.inertia_kgm2 is missing");
}

#[test]
fn missing_section_is_named() {
    let text = edited(
        HYBRID,
        "[powertrain.hybrid.battery]",
        "[powertrain.hybrid.accumulator]",
    );
    let error = error(&text);
    assert_eq!(error.field(), "powertrain.hybrid.accumulator");
    assert!(error.rule().starts_with("is not a known field"), "{error}");
}

#[test]
fn negative_inertia_is_refused() {
    let text = edited(CONVENTIONAL, "inertia_kgm2 = 3.0", "inertia_kgm2 = -3.0");
    let error = error(&text);
    assert_eq!(error.field(), "powertrain.engine.inertia_kgm2");
    assert_eq!(error.rule(), "must be a finite number > 0, got -3");
}

#[test]
fn non_monotonic_torque_table_is_refused() {
    let text = edited(
        CONVENTIONAL,
        "full_load_speed_rpm = [500.0, 600.0, 800.0, 1000.0, 1400.0,",
        "full_load_speed_rpm = [500.0, 600.0, 800.0, 1400.0, 1000.0,",
    );
    let error = error(&text);
    assert_eq!(error.field(), "powertrain.engine.full_load_speed_rpm[4]");
    assert!(error.rule().contains("strictly increasing"), "{error}");
}

#[test]
fn table_lengths_must_match() {
    let text = edited(
        CONVENTIONAL,
        "[-55.0, -75.0, -100.0, -135.0, -175.0]",
        "[-55.0, -75.0]",
    );
    let error = error(&text);
    assert_eq!(error.field(), "powertrain.engine.motoring_torque_nm");
}

#[test]
fn rated_speed_must_exceed_idle() {
    let text = edited(
        CONVENTIONAL,
        "rated_speed_rpm = 1900.0",
        "rated_speed_rpm = 500.0",
    );
    assert_eq!(
        error(&text).to_string(),
        "powertrain.engine.rated_speed_rpm must be > idle_speed_rpm (600), got 500"
    );
}

#[test]
fn rated_speed_must_be_the_speed_of_maximum_power() {
    let text = edited(
        CONVENTIONAL,
        "rated_speed_rpm = 1900.0",
        "rated_speed_rpm = 1200.0",
    );
    let error = error(&text);
    assert_eq!(error.field(), "powertrain.engine.rated_speed_rpm");
    assert!(error.rule().contains("maximum power"), "{error}");
}

#[test]
fn full_load_must_end_at_zero_torque() {
    let text = edited(CONVENTIONAL, "900.0, 600.0, 0.0]", "900.0, 600.0, 100.0]");
    assert_eq!(
        error(&text).field(),
        "powertrain.engine.full_load_torque_nm[10]"
    );
}

#[test]
fn gear_ratios_must_decrease() {
    let text = edited(
        CONVENTIONAL,
        "2.05, 1.60, 1.28, 1.00]",
        "2.05, 1.60, 1.70, 1.00]",
    );
    assert_eq!(error(&text).field(), "powertrain.gearbox.ratios[10]");
}

#[test]
fn shift_speeds_must_not_hunt() {
    for (from, to, field) in [
        (
            "upshift_speed_low_load_rpm = 1200.0",
            "upshift_speed_low_load_rpm = 900.0",
            "powertrain.gearbox.upshift_speed_low_load_rpm",
        ),
        (
            "downshift_speed_full_load_rpm = 1100.0",
            "downshift_speed_full_load_rpm = 1500.0",
            "powertrain.gearbox.upshift_speed_full_load_rpm",
        ),
    ] {
        let error = error(&edited(CONVENTIONAL, from, to));
        assert_eq!(error.field(), field);
        assert!(error.rule().contains("largest ratio step"), "{error}");
    }
    let text = edited(
        CONVENTIONAL,
        "launch_speed_rpm = 800.0",
        "launch_speed_rpm = 1300.0",
    );
    assert_eq!(error(&text).field(), "powertrain.clutch.launch_speed_rpm");
}

#[test]
fn unknown_field_is_named() {
    let text = edited(
        CONVENTIONAL,
        "[shaft]\n",
        "[shaft]\nstiffnes_nm_per_rad = 1.0\n",
    );
    let error = error(&text);
    assert_eq!(error.field(), "shaft.stiffnes_nm_per_rad");
    assert!(error.rule().starts_with("is not a known field"), "{error}");
}

#[test]
fn wrong_type_is_named() {
    let text = edited(CONVENTIONAL, "noise_seed = 1", "noise_seed = \"one\"");
    let error = error(&text);
    assert_eq!(error.field(), "load_cell.noise_seed");
    assert!(error.rule().starts_with("is invalid"), "{error}");
}

#[test]
fn syntax_error_gives_the_line() {
    let error = error("physics_rate_hz = = 3\n");
    assert_eq!(error.field(), "(document)");
    assert!(error.rule().contains("line 1"), "{error}");
}

#[test]
fn too_low_physics_rate_is_refused_for_stability() {
    let text = edited(
        CONVENTIONAL,
        "physics_rate_hz = 10000",
        "physics_rate_hz = 2000",
    );
    let error = error(&text);
    assert_eq!(error.field(), "physics_rate_hz");
    assert!(error.rule().starts_with("must be >= "), "{error}");
}

#[test]
fn a_huge_physics_rate_is_refused_instead_of_hanging_the_bed() {
    for rate in ["1e12", "inf", "0"] {
        let text = edited(
            CONVENTIONAL,
            "physics_rate_hz = 10000",
            &format!("physics_rate_hz = {rate}"),
        );
        let error = error(&text);
        assert_eq!(error.field(), "physics_rate_hz", "{rate}");
        assert!(
            error.rule().starts_with("must be within [1, 100000]"),
            "{error}"
        );
    }
}

#[test]
fn load_cell_cutoff_must_be_below_nyquist() {
    let text = edited(CONVENTIONAL, "cutoff_hz = 200.0", "cutoff_hz = 6000.0");
    assert_eq!(error(&text).field(), "load_cell.cutoff_hz");
}

#[test]
fn hybrid_rules_name_their_fields() {
    let text = edited(HYBRID, "soc_target = 0.5", "soc_target = 0.95");
    let error = error(&text);
    assert_eq!(error.field(), "powertrain.hybrid.strategy.soc_target");
    let text = edited(
        HYBRID,
        "max_speed_rpm = 3000.0\n# Efficiency",
        "max_speed_rpm = 2000.0\n# Efficiency",
    );
    let error = self::error(&text);
    assert_eq!(error.field(), "powertrain.hybrid.emachine.max_speed_rpm");
    let text = edited(HYBRID, "soc_max = 0.85", "soc_max = 0.1");
    assert_eq!(
        self::error(&text).field(),
        "powertrain.hybrid.battery.soc_max"
    );
}

#[test]
fn validation_of_a_changed_config_is_repeated_by_the_bed() {
    let mut config = BedConfig::from_toml_str(CONVENTIONAL).unwrap();
    config.shaft.stiffness_nm_per_rad = f64::NAN;
    let error = Bed::new(&config).err().expect("NaN stiffness is refused");
    assert_eq!(error.field(), "shaft.stiffness_nm_per_rad");
}

#[test]
fn shaft_mode_is_far_below_nyquist_and_damped() {
    // Documented numbers of the shipped bed: J_dyno = 4 kg·m², k = 1e4 N·m/rad,
    // c = 2500 N·m·s/rad; output inertia 0.5 kg·m² in neutral, about 3.7 in
    // 12th gear and 714 in 1st gear (engine 3.0 + gearbox input 0.2, × 14.93²).
    let config = BedConfig::from_toml_str(CONVENTIONAL).unwrap();
    let neutral = config.shaft_natural_frequency_hz(0.5);
    let top = config.shaft_natural_frequency_hz(0.5 + 3.2);
    let first = config.shaft_natural_frequency_hz(0.5 + 3.2 * 14.93 * 14.93);
    assert!((neutral - 23.9).abs() < 0.1, "{neutral}");
    assert!((top - 11.4).abs() < 0.1, "{top}");
    assert!((first - 8.0).abs() < 0.1, "{first}");
    assert!(neutral < config.physics_rate_hz / 2.0 / 100.0);
    assert!(config.shaft_damping_ratio(0.5 + 3.2 * 14.93 * 14.93) > 2.0);
}

#[test]
fn new_model_rules_name_their_fields() {
    let cases = [
        (
            HYBRID_TRUCK,
            "ocv_soc = [0.1, 0.3, 0.5, 0.7, 0.9]",
            "ocv_soc = [0.1, 0.5, 0.3, 0.7, 0.9]",
            "powertrain.hybrid.battery.ocv_soc[2]",
            "must be strictly increasing within (0, 1), got 0.3 after 0.5",
        ),
        (
            HYBRID_TRUCK,
            "charge_capacitance_f = 1300.0",
            "charge_capacitance_f = -1.0",
            "powertrain.hybrid.battery.rc.charge_capacitance_f",
            "must be a finite number > 0, got -1",
        ),
        (
            HYBRID_BUS,
            "max_speed_rpm = 3000.0\n\n# Efficiency",
            "max_speed_rpm = 3000.0\nefficiency = 0.9\n\n# Efficiency",
            "powertrain.hybrid.emachine.efficiency",
            "must be absent when efficiency_map is given (one or the other)",
        ),
        (
            HYBRID_BUS,
            "  [0.50, 0.60, 0.65, 0.65, 0.62],\n  [0.70, 0.85,",
            "  [0.50, 0.60, 0.65, 0.65, 1.62],\n  [0.70, 0.85,",
            "powertrain.hybrid.emachine.efficiency_map.motoring[0][4]",
            "must be within (0, 1], got 1.62",
        ),
        (
            SERIAL_BUS,
            "max_voltage_v = 750.0",
            "max_voltage_v = 850.0",
            "powertrain.serial.capacitor.max_voltage_v",
            "must be <= rated_voltage_v (800), got 850",
        ),
        (
            SERIAL_BUS,
            "max_output_speed_rpm = 1188.0",
            "max_output_speed_rpm = 1500.0",
            "powertrain.serial.strategy.max_output_speed_rpm",
            "must be <= traction_motor.max_speed_rpm / ratio (1333 rpm), got 1500",
        ),
        (
            SERIAL_BUS,
            "time_constant_s = [1.5, 0.9, 0.5]",
            "time_constant_s = [1.5, 0.0, 0.5]",
            "powertrain.engine.boost.time_constant_s[1]",
            "must be a finite number > 0, got 0",
        ),
        (
            HYBRID_TRUCK,
            "cold_full_load_fraction = 0.85",
            "cold_full_load_fraction = 1.5",
            "powertrain.engine.thermal.cold_full_load_fraction",
            "must be within (0, 1], got 1.5",
        ),
    ];
    for (text, from, to, field, rule) in cases {
        let error = error(&edited(text, from, to));
        assert_eq!(error.field(), field, "{error}");
        assert_eq!(error.rule(), rule, "{error}");
    }
}

#[test]
fn a_serial_hybrid_has_no_clutch_and_the_thermal_state_needs_fuel() {
    let clutch = "\n[powertrain.clutch]\nmax_torque_nm = 1000.0\nlaunch_speed_rpm = 800.0\nengagement_time_s = 0.3\n";
    let error = self::error(&format!("{SERIAL_BUS}{clutch}"));
    assert_eq!(error.field(), "powertrain.clutch");
    assert!(
        error
            .rule()
            .starts_with("must be absent for a serial hybrid"),
        "{error}"
    );
    let map_start = SERIAL_BUS.find("[powertrain.engine.fuel_map]").unwrap();
    let map_end = SERIAL_BUS.find("# Coarse thermal state").unwrap();
    let text = format!("{}{}", &SERIAL_BUS[..map_start], &SERIAL_BUS[map_end..]);
    let error = self::error(&text);
    assert_eq!(error.field(), "powertrain.engine.fuel_map");
    assert_eq!(
        error.rule(),
        "is missing: the thermal state is heated by the fuel"
    );
    let error = self::error(&edited(
        CONVENTIONAL,
        "[powertrain.gearbox]",
        "[powertrain.gearbox_x]",
    ));
    assert_eq!(error.field(), "powertrain.gearbox_x");
}
