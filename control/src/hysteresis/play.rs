//! The play (backlash) operator, the building block of Prandtl-Ishlinskii models.

/// One step of the play operator of threshold `r >= 0`:
/// `w(t) = max(u(t) - r, min(u(t) + r, w(t⁻)))` (PAPER-NOTES, Eq. 2's Q_ρ).
///
/// Rate independent by construction: the output depends on the order of the input's
/// values, not on their timing. Realtime safe: two comparisons (written so that they
/// compile to `minsd`/`maxsd`; `f64::max`'s NaN rules cost several instructions more). A NaN
/// input leaves the state unchanged.
#[inline(always)]
pub fn play(u: f64, r: f64, w_prev: f64) -> f64 {
    let hi = u + r;
    let lo = u - r;
    let w = if w_prev > hi { hi } else { w_prev };
    if w < lo {
        lo
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_threshold_is_identity() {
        for &u in &[-3.0, 0.0, 1.5, 7.25] {
            assert_eq!(play(u, 0.0, 123.0), u);
        }
    }

    #[test]
    fn output_stays_inside_the_band() {
        let r = 0.5;
        let mut w = 0.0;
        for k in 0..1000 {
            let u = (k as f64 * 0.037).sin() * 3.0;
            w = play(u, r, w);
            assert!(w >= u - r - 1e-15 && w <= u + r + 1e-15);
        }
    }

    #[test]
    fn nan_input_leaves_the_state_alone() {
        assert_eq!(play(f64::NAN, 0.5, 0.25), 0.25);
    }

    #[test]
    fn holds_inside_the_band() {
        // Starting at w = 0, any input within ±r leaves the output at 0.
        let mut w = 0.0;
        for &u in &[0.2, -0.4, 0.49, -0.1] {
            w = play(u, 0.5, w);
            assert_eq!(w, 0.0);
        }
        assert_eq!(play(1.0, 0.5, w), 0.5);
    }
}
