//! Axis ranges, tick positions and tick label formatting.
//!
//! Log axes are handled in log10 space: data x becomes log10(x) and ticks sit at decades.

use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint, Ranged};
use std::ops::Range;

/// A linear coordinate with hand-picked major (labelled) and minor (grid only) ticks.
#[derive(Debug, Clone)]
pub(super) struct Axis {
    pub lo: f64,
    pub hi: f64,
    pub major: Vec<f64>,
    pub minor: Vec<f64>,
    log: bool,
    decimals: usize,
    sci: bool,
}

impl Ranged for Axis {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, v: &f64, limit: (i32, i32)) -> i32 {
        let t = (v - self.lo) / (self.hi - self.lo);
        let px = limit.0 as f64 + t * (limit.1 - limit.0) as f64;
        px.clamp(-1e6, 1e6).round() as i32
    }

    fn key_points<H: KeyPointHint>(&self, hint: H) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            self.minor.clone()
        } else {
            self.major.clone()
        }
    }

    fn range(&self) -> Range<f64> {
        self.lo..self.hi
    }
}

/// Data range widened by `margin` (a fraction of the span); degenerate ranges get a fixed pad.
pub(super) fn padded(bounds: Option<(f64, f64)>, margin: f64) -> (f64, f64) {
    let (lo, hi) = bounds.unwrap_or((0.0, 1.0));
    let span = hi - lo;
    if !span.is_finite() {
        return (lo.max(-f64::MAX / 4.0), hi.min(f64::MAX / 4.0));
    }
    if span <= 1e-12 * lo.abs().max(hi.abs()) || span == 0.0 {
        let pad = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
        return (lo - pad, hi + pad);
    }
    (lo - span * margin, hi + span * margin)
}

/// A "nice" step (1, 2, 2.5 or 5 times a power of ten) giving about `target` intervals.
fn nice_step(span: f64, target: usize) -> f64 {
    let raw = span / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let m = [1.0, 2.0, 2.5, 5.0, 10.0]
        .into_iter()
        .find(|&m| m * mag >= raw * (1.0 - 1e-9))
        .unwrap_or(10.0);
    m * mag
}

/// Multiples of `step` inside `lo..=hi` (at most 200 of them).
fn multiples(lo: f64, hi: f64, step: f64) -> Vec<f64> {
    let (k0, k1) = ((lo / step - 1e-9).ceil(), (hi / step + 1e-9).floor());
    if !(step > 0.0 && k0.is_finite() && k1.is_finite()) || k1 - k0 > 200.0 {
        return vec![];
    }
    (k0 as i64..=k1 as i64).map(|k| k as f64 * step).collect()
}

impl Axis {
    /// A linear axis over `lo..hi` with about `target` labelled intervals.
    pub fn linear(lo: f64, hi: f64, target: usize) -> Self {
        let step = nice_step(hi - lo, target);
        let major = multiples(lo, hi, step);
        let e = (step * (1.0 + 1e-9)).log10().floor();
        let half = ((step / 10f64.powf(e)) - 2.5).abs() < 1e-6;
        let decimals = (-e).max(0.0) as usize + usize::from(half);
        let big = lo.abs().max(hi.abs());
        let sci = big >= 1e6 || big < 1e-3 || !step.is_finite();
        Axis {
            lo,
            hi,
            major,
            minor: vec![],
            log: false,
            decimals,
            sci,
        }
    }

    /// A log10 axis over `lo..hi` (exponents): decades labelled, 2..9 as minor grid lines;
    /// less than two decades in range falls back to 1-2-5 labels, then to linear ticks.
    pub fn log(lo: f64, hi: f64, target: usize) -> Self {
        let decades: Vec<f64> = multiples(lo, hi, 1.0);
        let within = |v: &f64| (lo..=hi).contains(v);
        let (d0, d1) = (lo.floor() as i64, hi.ceil() as i64);
        let mut minor = vec![];
        for d in d0.max(-400)..d1.min(400) {
            minor.extend((2..10).map(|m| d as f64 + (m as f64).log10()));
        }
        minor.retain(within);
        let mut major = decades;
        if major.len() < 2 {
            major = minor.iter().copied().filter(|t| is_125(*t)).collect();
            major.extend(multiples(lo, hi, 1.0));
            major.sort_by(f64::total_cmp);
        }
        if major.len() < 2 {
            let lin = Axis::linear(10f64.powf(lo), 10f64.powf(hi), target);
            major = lin
                .major
                .iter()
                .filter(|v| **v > 0.0)
                .map(|v| v.log10())
                .collect();
        }
        Axis {
            lo,
            hi,
            major,
            minor,
            log: true,
            decimals: 0,
            sci: false,
        }
    }

    /// The tick label of value `v` (in axis space).
    pub fn label(&self, v: f64) -> String {
        let text = if self.log {
            log_label(v)
        } else if self.sci {
            format!("{v:.1e}")
        } else {
            let tiny = (self.hi - self.lo).abs() * 1e-9;
            let v = if v.abs() < tiny { 0.0 } else { v };
            format!("{v:.*}", self.decimals)
        };
        text.replace('-', "\u{2212}")
    }
}

fn is_125(t: f64) -> bool {
    let m = 10f64.powf(t - t.floor());
    (m - 2.0).abs() < 1e-6 || (m - 5.0).abs() < 1e-6
}

const SUPERSCRIPT: [char; 10] = ['⁰', '¹', '²', '³', '⁴', '⁵', '⁶', '⁷', '⁸', '⁹'];

/// Label of 10^t: plain numbers from 0.001 to 100000, else 10 with a superscript exponent.
fn log_label(t: f64) -> String {
    let v = 10f64.powf(t);
    if (-3.0..=5.0).contains(&t) {
        let decimals = (-(v.log10() + 1e-9).floor()).max(0.0) as usize;
        return format!("{v:.decimals$}");
    }
    let e = t.round() as i64;
    let digits: String = e
        .unsigned_abs()
        .to_string()
        .chars()
        .map(|c| SUPERSCRIPT[c.to_digit(10).unwrap_or(0) as usize])
        .collect();
    format!("10{}{digits}", if e < 0 { "\u{207B}" } else { "" })
}
