//! Bad input to the identification functions is an `IdentError` naming the argument,
//! never a panic (nor a hang): named cases, then random records, NaN and all.

use piezo_control::ident::{
    fit_creep, fit_dynamics, fit_pi_family, fit_pi_weights, CreepConfig, DynamicsConfig,
    IdentError, PiStart,
};
use proptest::prelude::*;

const FS: f64 = 20_000.0;

fn ramp(n: usize) -> Vec<f64> {
    (0..n).map(|k| (k as f64 * 0.01).sin()).collect()
}

#[test]
fn empty_nan_short_and_mismatched_records_are_named() {
    let u = ramp(100);
    let mut y_nan = ramp(100);
    y_nan[40] = f64::NAN;
    for start in [PiStart::Rest, PiStart::Periodic] {
        assert_eq!(
            fit_pi_family(&[], &[], start, 10, None),
            Err(IdentError::Empty("u_v"))
        );
        assert_eq!(
            fit_pi_family(&u, &y_nan, start, 10, None),
            Err(IdentError::NonFinite("y_um"))
        );
        assert_eq!(
            fit_pi_family(&u, &u[..99], start, 10, None),
            Err(IdentError::Length("u_v and y_um"))
        );
        assert!(matches!(
            fit_pi_family(&u[..3], &u[..3], start, 10, None),
            Err(IdentError::TooShort { name: "u_v", .. })
        ));
        assert_eq!(
            fit_pi_weights(&u, &y_nan, start, &[0.0, 1.0]),
            Err(IdentError::NonFinite("y_um"))
        );
        assert_eq!(
            fit_pi_weights(&u, &u, start, &[0.0, f64::INFINITY]),
            Err(IdentError::NonFinite("thresholds_v"))
        );
    }
    let d = DynamicsConfig::default();
    assert_eq!(fit_dynamics(&[], FS, 0, d), Err(IdentError::Empty("y_um")));
    assert_eq!(
        fit_dynamics(&y_nan, FS, 0, d),
        Err(IdentError::NonFinite("y_um"))
    );
    assert_eq!(
        fit_dynamics(&u, f64::NAN, 0, d),
        Err(IdentError::NonFinite("fs_hz"))
    );
    assert_eq!(
        fit_dynamics(&u, -1.0, 0, d),
        Err(IdentError::OutOfRange("fs_hz"))
    );
    assert!(matches!(
        fit_dynamics(&u[..30], FS, 0, d),
        Err(IdentError::TooShort { .. })
    ));
    assert!(matches!(
        fit_dynamics(&u, FS, 100, d),
        Err(IdentError::OutOfRange(_))
    ));
    let bad_window = DynamicsConfig { window_s: 0.0, ..d };
    assert_eq!(
        fit_dynamics(&ramp(2000), FS, 0, bad_window),
        Err(IdentError::OutOfRange("config.window_s"))
    );
    let bad_sensor = DynamicsConfig {
        sensor_bandwidth_hz: Some(f64::NAN),
        ..d
    };
    assert_eq!(
        fit_dynamics(&ramp(2000), FS, 0, bad_sensor),
        Err(IdentError::NonFinite("config.sensor_bandwidth_hz"))
    );
    let c = CreepConfig::default();
    assert_eq!(
        fit_creep(&[], FS, 0, 10.0, c),
        Err(IdentError::Empty("y_um"))
    );
    assert_eq!(
        fit_creep(&y_nan, FS, 0, 10.0, c),
        Err(IdentError::NonFinite("y_um"))
    );
    assert_eq!(
        fit_creep(&u, FS, 0, 0.0, c),
        Err(IdentError::OutOfRange("amplitude_v (must be non-zero)"))
    );
    assert_eq!(
        fit_creep(&u, FS, 0, f64::NAN, c),
        Err(IdentError::NonFinite("amplitude_v"))
    );
    assert!(matches!(
        fit_creep(&u, FS, 0, 10.0, c),
        Err(IdentError::TooShort { .. })
    ));
    let bad_k = CreepConfig {
        hf_gain_um_per_v: -1.0,
        ..c
    };
    assert_eq!(
        fit_creep(&ramp(10_000), FS, 0, 10.0, bad_k),
        Err(IdentError::OutOfRange("config.hf_gain_um_per_v"))
    );
}

/// Ordinary numbers, huge values or none at all: finite records that are garbage.
fn sample() -> impl Strategy<Value = f64> {
    prop_oneof![
        20 => -30.0f64..30.0,
        1 => Just(-1e300),
        1 => Just(1e300),
        1 => Just(0.0),
        1 => Just(f64::MIN_POSITIVE),
    ]
}

/// A record of up to `max` samples; one time in four one sample is NaN or infinite.
fn series(max: usize) -> impl Strategy<Value = Vec<f64>> {
    let bad = prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY)];
    (
        prop::collection::vec(sample(), 0..max),
        prop::option::weighted(0.25, (any::<prop::sample::Index>(), bad)),
    )
        .prop_map(|(mut v, bad)| {
            if let (false, Some((i, x))) = (v.is_empty(), bad) {
                let k = i.index(v.len());
                v[k] = x;
            }
            v
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn pi_fits_never_panic(u in series(120), y in series(120), operators in 0usize..14, periodic: bool, r in series(8)) {
        let start = if periodic { PiStart::Periodic } else { PiStart::Rest };
        let _ = fit_pi_family(&u, &y, start, operators, None);
        let n = u.len().min(y.len());
        let _ = fit_pi_family(&u[..n], &y[..n], start, operators, None);
        let _ = fit_pi_weights(&u[..n], &y[..n], start, &r);
    }

    #[test]
    fn dynamics_fit_never_panics(y in series(400), step in 0usize..500, fs in prop_oneof![Just(FS), 1.0f64..1e6, Just(f64::NAN)], window in prop_oneof![Just(0.05), -1.0f64..1.0], delay in 0usize..3, sensor in prop::option::of(1.0f64..1e5)) {
        let config = DynamicsConfig { window_s: window, delay_samples: delay, sensor_bandwidth_hz: sensor, prewarp_hz: None, exact_zoh: true };
        let _ = fit_dynamics(&y, fs, step, config);
    }

    #[test]
    fn creep_fit_never_panics(y in series(400), step in 0usize..500, fs in prop_oneof![Just(100.0), 1.0f64..1e6], amplitude in prop_oneof![sample(), Just(f64::NAN)], discard in prop_oneof![Just(0.0), -1.0f64..1.0], points in 0usize..50) {
        let config = CreepConfig { delay_samples: 1, discard_s: discard, points, hf_gain_um_per_v: 3e-4 };
        let _ = fit_creep(&y, fs, step, amplitude, config);
    }
}
