//! System identification of the creep-Hammerstein model (Eq. 1, Sec. II-C) from open-loop
//! records: the hysteresis P̂ from a slow sine loop ([`pi`]), the dynamics D̂ from a short
//! step response ([`dynamics`]), the creep Ĉr from a long step response ([`creep`]).
//!
//! # Records
//! Every fit takes the samples the instrument logs at its sample rate `fs`: the voltage
//! `u_v[k]` written at tick k and the displacement `y_um[k]` read at tick k. In the loop a
//! reading reflects the input up to the previous tick (`y = plant.read(); plant.write(u)`),
//! a delay of one sample. The step fits take that delay as `delay_samples` in their
//! configuration; the loop fits expect `y_um[k]` to be the response to `u_v[..=k]`, which
//! [`align`] makes of a logged record.
//!
//! # What is attributed to what
//! A step of `A` volts excites `y = D[P[u]] + Cr[u]`. Right after the step P jumps to
//! `φ(A)` (rate independence) and D rings; once D has settled (tens of ms) only creep moves.
//! [`dynamics`] normalises the short response by its steady value and fits D̂ with D̂(0) =
//! 1 (the creep's rise over 50 ms is below 0.1 % of it); [`creep`] fits the slow drift after
//! that and assigns everything instantaneous to P except a fixed, negligible high-frequency
//! gain of Ĉr (see [`creep::CreepConfig::hf_gain_um_per_v`]).
//!
//! **Invariant:** like the rest of the crate, no I/O, threads or clock; every fit is
//! deterministic (fixed starting points, fixed grids, no randomness).

mod arx;
pub mod creep;
pub mod dynamics;
mod error;
mod lm;
pub mod nnls;
pub mod pi;
mod pi_guess;
mod playback;

pub use creep::{fit_creep, CreepConfig, CreepFit};
pub use dynamics::{fit_dynamics, DynamicsConfig, DynamicsFit};
pub use error::IdentError;
pub use pi::{fit_pi_family, fit_pi_weights, PiFit};
pub use playback::PiStart;

/// Align a logged loop record for the hysteresis fits: with `delay_samples` d between
/// input and reading (1 in the instrument's loop), `y_um[k + d]` is the response to
/// `u_v[..=k]`, so the aligned pair is `(&u_v[..n − d], &y_um[d..])`.
pub fn align<'a>(
    u_v: &'a [f64],
    y_um: &'a [f64],
    delay_samples: usize,
) -> Result<(&'a [f64], &'a [f64]), IdentError> {
    if u_v.len() != y_um.len() {
        return Err(IdentError::Length("u_v and y_um"));
    }
    if delay_samples >= u_v.len() {
        return Err(IdentError::TooShort {
            name: "u_v",
            needed: delay_samples + 1,
            got: u_v.len(),
        });
    }
    let n = u_v.len();
    Ok((&u_v[..n - delay_samples], &y_um[delay_samples..]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn align_drops_the_delay() {
        let u = [1.0, 2.0, 3.0, 4.0];
        let y = [0.0, 10.0, 20.0, 30.0];
        let (a, b) = align(&u, &y, 1).unwrap();
        assert_eq!(a, &[1.0, 2.0, 3.0]);
        assert_eq!(b, &[10.0, 20.0, 30.0]);
        assert_eq!(
            align(&u, &y[..3], 1),
            Err(IdentError::Length("u_v and y_um"))
        );
        assert!(matches!(
            align(&u, &y, 4),
            Err(IdentError::TooShort { name: "u_v", .. })
        ));
    }

    #[test]
    fn results_are_serialisable() {
        fn serialisable<T: serde::Serialize>() {}
        serialisable::<PiFit>();
        serialisable::<DynamicsFit>();
        serialisable::<CreepFit>();
        serialisable::<DynamicsConfig>();
        serialisable::<CreepConfig>();
        serialisable::<PiStart>();
    }
}
