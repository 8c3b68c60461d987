//! Exact zero-order-hold discretisation in modal form, for simulating a continuous plant
//! driven by a DAC: the input is constant over each period, and the sampled output equals the
//! continuous system's output at the sampling instants, to rounding error.
//!
//! `H(s) = d + Σ_i r_i / (s − p_i)` (distinct poles). Each mode `ẋ = p x + u` held over T:
//! `x⁺ = e^{pT} x + (e^{pT} − 1)/p · u`, written `x⁺ = x + m x + b u` with `m = expm1(pT)` so
//! that poles within 10⁻⁷ of z = 1 (the creep poles at 20 kHz) keep full precision.

use super::tf::TransferFunction;
use crate::error::{positive, Error};
use nalgebra::Complex;

#[derive(Debug, Clone, Copy)]
struct RealMode {
    m: f64,
    b: f64,
    r: f64,
    x: f64,
}

#[derive(Debug, Clone, Copy)]
struct PairMode {
    m: Complex<f64>,
    b: Complex<f64>,
    r: Complex<f64>,
    x: Complex<f64>,
}

/// [`ZohModal::hold_with`] for R real modes and P pairs: straight-line code.
#[inline(always)]
fn hold_fixed<const R: usize, const P: usize>(
    reals: &mut [RealMode; R],
    pairs: &mut [PairMode; P],
    direct: f64,
    input: impl FnOnce() -> f64,
) -> (f64, f64, f64) {
    let mut tr = [0.0; R];
    let mut tp = [Complex::new(0.0, 0.0); P];
    let mut free = 0.0;
    for i in 0..R {
        tr[i] = reals[i].x + reals[i].m * reals[i].x;
        free += reals[i].r * tr[i];
    }
    for i in 0..P {
        tp[i] = pairs[i].x + pairs[i].m * pairs[i].x;
        free += 2.0 * (pairs[i].r * tp[i]).re;
    }
    let u = input();
    for i in 0..R {
        reals[i].x = tr[i] + reals[i].b * u;
    }
    for i in 0..P {
        pairs[i].x = tp[i] + pairs[i].b * u;
    }
    (free, direct, u)
}

/// A continuous system discretised exactly for piecewise-constant inputs.
///
/// Thread and timing contract: built off the realtime thread; `hold` is called once per tick,
/// never allocates or fails.
#[derive(Debug, Clone)]
pub struct ZohModal {
    d: f64,
    /// `d + Σ r·b` over the modes: the output's direct dependence on the held input.
    direct: f64,
    reals: Vec<RealMode>,
    pairs: Vec<PairMode>,
}

/// `e^z − 1` without cancellation for small |z|.
fn expm1(z: Complex<f64>) -> Complex<f64> {
    if z.norm() < 1e-2 {
        // Taylor to z⁶: the remainder |z|⁷/5040 < 2·10⁻¹⁸.
        let mut term = z;
        let mut sum = z;
        for k in 2..=6 {
            term *= z / k as f64;
            sum += term;
        }
        sum
    } else {
        z.exp() - 1.0
    }
}

impl ZohModal {
    /// Discretise a proper H(s) with distinct poles at `sample_rate_hz`.
    pub fn new(tf: &TransferFunction, sample_rate_hz: f64) -> Result<Self, Error> {
        let ts = 1.0 / positive(sample_rate_hz, "sample_rate_hz")?;
        if tf.relative_degree() < 0 {
            return Err(Error::Unrealisable(
                "transfer function is improper (more zeros than poles)",
            ));
        }
        let poles = tf.poles();
        let d = if tf.relative_degree() == 0 {
            tf.zpk_gain()
        } else {
            0.0
        };
        let (mut reals, mut pairs) = (Vec::new(), Vec::new());
        for (i, p) in poles.iter().enumerate() {
            if p.im < 0.0 {
                continue;
            }
            let mut den = Complex::new(1.0, 0.0);
            for (j, q) in poles.iter().enumerate() {
                if j != i {
                    den *= p - q;
                }
            }
            if den.norm() <= 1e-12 * p.norm().max(1.0).powi(poles.len() as i32 - 1) {
                return Err(Error::Unrealisable(
                    "repeated poles: the modal ZOH realisation needs distinct poles",
                ));
            }
            let num: Complex<f64> = tf.zeros().iter().map(|z| p - z).product();
            let r = num * tf.zpk_gain() / den;
            let m = expm1(p * ts);
            let b = if p.norm() == 0.0 {
                Complex::new(ts, 0.0)
            } else {
                m / p
            };
            if p.im == 0.0 {
                reals.push(RealMode {
                    m: m.re,
                    b: b.re,
                    r: r.re,
                    x: 0.0,
                });
            } else {
                pairs.push(PairMode {
                    m,
                    b,
                    r,
                    x: Complex::new(0.0, 0.0),
                });
            }
        }
        let direct = d
            + reals.iter().map(|q| q.r * q.b).sum::<f64>()
            + pairs.iter().map(|q| 2.0 * (q.r * q.b).re).sum::<f64>();
        Ok(Self {
            d,
            direct,
            reals,
            pairs,
        })
    }

    /// Hold `u` for one period; return the output at the end of it (the next sampling
    /// instant), `d·u + Σ r_i x_i`.
    #[inline]
    pub fn hold(&mut self, u: f64) -> f64 {
        let mut y = self.d * u;
        for q in self.reals.iter_mut() {
            q.x += q.m * q.x + q.b * u;
            y += q.r * q.x;
        }
        for q in self.pairs.iter_mut() {
            q.x += q.m * q.x + q.b * u;
            y += 2.0 * (q.r * q.x).re;
        }
        y
    }

    /// The modes: the direct term d, then `(m, b, r)` per real mode and per complex pair
    /// (one of each pair; its conjugate is implied), with `x ← x + m·x + b·u` and
    /// `y = d·u + Σ r·x` (pairs: `2·Re(r·x)`).
    #[allow(clippy::type_complexity)]
    pub fn modes(&self) -> (f64, Vec<[f64; 3]>, Vec<[Complex<f64>; 3]>) {
        (
            self.d,
            self.reals.iter().map(|q| [q.m, q.b, q.r]).collect(),
            self.pairs.iter().map(|q| [q.m, q.b, q.r]).collect(),
        )
    }

    /// One held period whose input is known only part-way through the tick: the state's
    /// own share of the output (`free`) is computed first, then `input()` is called, then the
    /// state advances with the input it returned. Returns `(free, direct, input)`; the output
    /// is `free + direct · input`, the same as `hold(input)` to rounding. A plant uses this so
    /// that its hysteresis output reaches the measurement through one multiply-add.
    #[inline]
    pub fn hold_with(&mut self, input: impl FnOnce() -> f64) -> (f64, f64, f64) {
        macro_rules! fixed {
            ($(($r:literal, $p:literal)),*) => {
                match (self.reals.len(), self.pairs.len()) {
                    $(($r, $p) => {
                        let (Some(re), Some(pa)) = (
                            self.reals.first_chunk_mut::<$r>(),
                            self.pairs.first_chunk_mut::<$p>(),
                        ) else {
                            unreachable!("lengths matched")
                        };
                        return hold_fixed(re, pa, self.direct, input);
                    })*
                    _ => {}
                }
            };
        }
        fixed!(
            (1, 0),
            (2, 0),
            (3, 0),
            (0, 1),
            (1, 1),
            (2, 1),
            (0, 2),
            (1, 2)
        );
        // Any other shape: the same arithmetic over the slices.
        let mut free = 0.0;
        for q in &self.reals {
            free += q.r * (q.x + q.m * q.x);
        }
        for q in &self.pairs {
            free += 2.0 * (q.r * (q.x + q.m * q.x)).re;
        }
        let u = input();
        for q in self.reals.iter_mut() {
            q.x = (q.x + q.m * q.x) + q.b * u;
        }
        for q in self.pairs.iter_mut() {
            q.x = (q.x + q.m * q.x) + q.b * u;
        }
        (free, self.direct, u)
    }

    /// Back to rest.
    pub fn reset(&mut self) {
        self.reals.iter_mut().for_each(|q| q.x = 0.0);
        self.pairs
            .iter_mut()
            .for_each(|q| q.x = Complex::new(0.0, 0.0));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::presets;

    /// `hold_with` against `hold` for every unrolled shape and for shapes the general
    /// path takes (four real modes; three reals and a pair).
    #[test]
    fn hold_with_is_hold_for_every_shape() {
        let fs = 20_000.0;
        let real = |w: f64| TransferFunction::from_coeffs(&[w], &[1.0, w]).unwrap();
        let pair =
            |w: f64| TransferFunction::from_coeffs(&[w * w], &[1.0, 0.1 * w, w * w]).unwrap();
        for (nr, np) in [
            (1, 0),
            (2, 0),
            (3, 0),
            (0, 1),
            (1, 1),
            (2, 1),
            (0, 2),
            (1, 2),
            (4, 0),
            (3, 1),
        ] {
            let mut h = TransferFunction::from_coeffs(&[1.0], &[1.0]).unwrap();
            for k in 0..nr {
                h = h.mul(&real(200.0 * (k + 1) as f64));
            }
            for k in 0..np {
                h = h.mul(&pair(3000.0 * (k + 1) as f64));
            }
            let mut a = ZohModal::new(&h, fs).unwrap();
            let mut b = a.clone();
            assert_eq!((a.reals.len(), a.pairs.len()), (nr, np));
            for k in 0..4000 {
                let u = (k as f64 * 0.011).sin() + if k > 2000 { 0.5 } else { 0.0 };
                let y = a.hold(u);
                let (free, direct, x) = b.hold_with(|| u);
                assert_eq!(x, u);
                let y2 = free + direct * x;
                assert!(
                    (y - y2).abs() <= 1e-12 * (1.0 + y.abs()),
                    "shape ({nr}, {np}), tick {k}: {y} vs {y2}"
                );
            }
        }
    }

    #[test]
    fn step_response_is_exact_at_the_samples() {
        // Normalised Eq. 3: resonance, real pole, biproper.
        let (d, _) = presets::dhat();
        let fs = 20_000.0;
        let mut z = ZohModal::new(&d, fs).unwrap();
        for k in 1..=2000 {
            let y = z.hold(1.0);
            let exact = d.step_response(k as f64 / fs);
            assert!((y - exact).abs() < 1e-11, "k = {k}: {y} vs {exact}");
        }
    }

    #[test]
    fn creep_poles_keep_their_precision() {
        // Eq. 4 over 20 s: poles at z = 1 − 2·10⁻⁷.
        let cr = presets::crhat();
        let fs = 20_000.0;
        let mut z = ZohModal::new(&cr, fs).unwrap();
        let n = 400_000;
        let mut y = 0.0;
        for _ in 0..n {
            y = z.hold(1.0);
        }
        let exact = cr.step_response(n as f64 / fs);
        assert!((y - exact).abs() < 1e-12, "{y} vs {exact}");
    }

    #[test]
    fn repeated_poles_are_refused() {
        let h = TransferFunction::from_coeffs(&[1.0], &[1.0, 2.0, 1.0]).unwrap();
        assert!(matches!(
            ZohModal::new(&h, 1000.0),
            Err(Error::Unrealisable(_))
        ));
    }
}
