//! The hysteresis compensator `u = P̂⁻¹[v]` of Fig. 5(b) with anti-windup: when the
//! applied output differs from the command (clamped by the limits), the compensator's
//! state is moved to what the applied output implies, so that it stays the exact inverse of
//! the history that was really applied.
//!
//! State map (Krejčí; checked by the property tests below): with forward plays
//! `w_j = Q_{r_j}[u]` and inverse plays `p_j = Q_{z_j}[P[u]]`, `z_j = φ(r_j)`,
//!
//! `p_j = G_j w_j + Σ_{i>j} g_i w_i`, `G_j = Σ_{i≤j} g_i`,
//!
//! a triangular linear map, so the forward state follows from the inverse one
//! (`w_j = (p_j − Σ_{i>j} g_i w_i) / G_j`, from j = J−1 down) and only the inverse is
//! stepped on an unclamped tick: J play operations per tick.

use super::pi::{PiModel, PiOperator};
use crate::error::Error;

/// The inverse PI operator with its forward model, for anti-windup.
///
/// Thread and timing contract: `command` then `applied` once per tick from the worker;
/// neither allocates nor fails.
#[derive(Debug, Clone)]
pub struct Compensator {
    inverse: PiOperator,
    /// `[r_j, g_j, G_j]` of the forward model P̂.
    forward: Vec<[f64; 3]>,
    /// Forward play states, scratch for a clamped tick.
    w: Vec<f64>,
    u_cmd: f64,
    v: f64,
}

impl Compensator {
    /// The compensator of `model` (its exact inverse, Eq. 5), zero initial state.
    pub fn new(model: &PiModel) -> Result<Self, Error> {
        let inverse = model.inverse()?.operator();
        let mut sum = 0.0;
        let forward = model
            .thresholds()
            .iter()
            .zip(model.weights())
            .map(|(&r, &g)| {
                sum += g;
                [r, g, sum]
            })
            .collect();
        Ok(Self {
            inverse,
            forward,
            w: vec![0.0; model.thresholds().len()],
            u_cmd: 0.0,
            v: 0.0,
        })
    }

    /// The command `u = P̂⁻¹[v]` for this tick (not yet committed).
    #[inline]
    pub fn command(&mut self, v: f64) -> f64 {
        self.v = v;
        self.u_cmd = self.inverse.step_pending(v);
        self.u_cmd
    }

    /// Commit the tick with the voltage really applied; returns `v_eff = P̂[u_applied]`
    /// given the history (equal to the commanded `v`, to rounding, when not clamped).
    #[inline]
    pub fn applied(&mut self, u_applied: f64) -> f64 {
        if u_applied == self.u_cmd {
            self.inverse.commit_pending();
            return self.v;
        }
        self.resync(u_applied)
    }

    /// A clamped tick: forward state from the inverse one, one forward step with the
    /// applied input, and back.
    fn resync(&mut self, u: f64) -> f64 {
        let n = self.forward.len();
        let p = self.inverse.states_mut();
        let mut tail = 0.0;
        for j in (0..n).rev() {
            let [_, g, big_g] = self.forward[j];
            self.w[j] = (p[j] - tail) / big_g;
            tail += g * self.w[j];
        }
        let mut v = 0.0;
        for (w, f) in self.w.iter_mut().zip(&self.forward) {
            *w = super::play(u, f[0], *w);
            v += f[1] * *w;
        }
        let mut tail = 0.0;
        for j in (0..n).rev() {
            let [_, g, big_g] = self.forward[j];
            p[j] = big_g * self.w[j] + tail;
            tail += g * self.w[j];
        }
        v
    }

    /// Back to the zero initial state.
    pub fn reset(&mut self) {
        self.inverse.reset();
        self.u_cmd = 0.0;
        self.v = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hysteresis::PiFamily;
    use proptest::prelude::*;

    fn model(a: f64, b: f64, c: f64, n: usize) -> PiModel {
        PiModel::from_family(PiFamily {
            alpha_v: a,
            beta: b,
            gamma_per_v: c,
            operators: n,
        })
        .unwrap()
    }

    proptest! {
        /// Whatever is clamped, the compensator's v_eff is P̂ of the applied history, and its
        /// next command is what a fresh inverse fed with that history would give.
        #[test]
        fn stays_the_exact_inverse_of_what_was_applied(
            a in 0.2f64..1.5, b in 0.5f64..3.0, c in 0.05f64..1.0, n in 1usize..14,
            v in prop::collection::vec(-60.0f64..60.0, 1..200), lim in 1.0f64..12.0,
        ) {
            let m = model(a, b, c, n);
            let mut comp = Compensator::new(&m).unwrap();
            let mut fwd = m.operator();
            let mut reference_inv = m.inverse().unwrap().operator();
            for &x in &v {
                let u_cmd = comp.command(x);
                let expect = reference_inv.peek(x);
                prop_assert!((u_cmd - expect).abs() <= 1e-8 * (1.0 + expect.abs()));
                let u = u_cmd.clamp(-lim, lim);
                let v_eff = comp.applied(u);
                let truth = fwd.step(u);
                prop_assert!((v_eff - truth).abs() <= 1e-8 * (1.0 + truth.abs()), "{} vs {}", v_eff, truth);
                reference_inv.step(truth);
            }
        }

        /// The state map itself: inverse plays of P[u] equal the map of the forward plays.
        #[test]
        fn state_map_holds(a in 0.2f64..1.5, b in 0.5f64..3.0, c in 0.05f64..1.0, n in 1usize..14,
                           u in prop::collection::vec(-20.0f64..20.0, 1..200)) {
            let m = model(a, b, c, n);
            let mut fwd = m.operator();
            let mut inv = m.inverse().unwrap().operator();
            let g = m.weights();
            for &x in &u {
                inv.step(fwd.step(x));
                let w = fwd.states();
                let p = inv.states();
                for j in 0..n {
                    let big_g: f64 = g[..=j].iter().sum();
                    let tail: f64 = (j + 1..n).map(|i| g[i] * w[i]).sum();
                    prop_assert!((p[j] - (big_g * w[j] + tail)).abs() <= 1e-9 * (1.0 + p[j].abs()));
                }
            }
        }
    }
}
