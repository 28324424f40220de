//! Random pedal and set-point sequences never produce non-finite outputs
//! or a negative engine speed.

mod common;

use bed_sim::{Bed, BedInput};
use common::{assert_sane, config, CONVENTIONAL, HYBRID};
use proptest::prelude::*;

fn step_strategy() -> impl Strategy<Value = (BedInput, f64)> {
    (
        prop_oneof![-50.0..400.0f64, Just(0.0), Just(f64::NAN), Just(1e12)],
        prop_oneof![-300.0..300.0f64, Just(0.0), Just(f64::INFINITY)],
        prop_oneof![-0.5..1.5f64, Just(0.0), Just(1.0), Just(f64::NAN)],
        prop_oneof![-0.5..1.5f64, Just(0.0), Just(1.0)],
        any::<bool>(),
        prop_oneof![1e-4..0.05f64, Just(0.01), Just(0.0), Just(-1.0)],
    )
        .prop_map(|(speed, acceleration, accelerator, brake, drive, dt)| {
            (
                BedInput {
                    setpoint_speed_rad_s: speed,
                    setpoint_acceleration_rad_s2: acceleration,
                    accelerator,
                    brake,
                    drive,
                },
                dt,
            )
        })
}

fn check(text: &str, steps: &[(BedInput, f64)]) {
    let mut bed = Bed::new(&config(text)).unwrap();
    for (input, dt) in steps {
        // Hold each random input for a while so the powertrain reacts.
        for _ in 0..5 {
            let output = bed.step(input, *dt);
            assert_sane(&output);
        }
    }
    assert!(bed.time_s().is_finite());
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 48,
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn conventional_stays_finite(steps in prop::collection::vec(step_strategy(), 1..40)) {
        check(CONVENTIONAL, &steps);
    }

    #[test]
    fn hybrid_stays_finite(steps in prop::collection::vec(step_strategy(), 1..40)) {
        check(HYBRID, &steps);
    }
}
