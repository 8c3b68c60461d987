//! Axis ranges, tick positions and tick label formatting.
//!
//! Log axes are handled in log10 space: data x becomes log10(x) and ticks sit at decades.

use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint, Ranged};
use std::ops::Range;

/// How tick values are written.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Labels {
    /// Fixed-point with this many decimals.
    Fixed(usize),
    /// Each value as m×10ⁿ with 1 <= |m| < 10.
    Scientific,
    /// Log axis values as plain numbers (1, 10, 100 or 200, 500).
    LogPlain,
    /// Log axis values as powers of ten (10⁻⁶, 2×10⁻⁶).
    LogPower,
}

/// A linear coordinate with hand-picked major (labelled) and minor (grid only) ticks.
#[derive(Debug, Clone)]
pub(super) struct Axis {
    pub lo: f64,
    pub hi: f64,
    pub major: Vec<f64>,
    pub minor: Vec<f64>,
    labels: Labels,
}

impl Ranged for Axis {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, v: &f64, limit: (i32, i32)) -> i32 {
        let t = (v - self.lo) / (self.hi - self.lo);
        let px = f64::from(limit.0) + t * f64::from(limit.1 - limit.0);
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
    if span <= 1e-9 * lo.abs().max(hi.abs()) || span == 0.0 {
        let pad = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
        return (lo - pad, hi + pad);
    }
    (lo - span * margin, hi + span * margin)
}

/// A "nice" step (1, 2, 2.5 or 5 times a power of ten) giving about `target` intervals
/// between the ticks that fall inside `lo..=hi`, and if possible no more than `max`.
fn nice_step(lo: f64, hi: f64, target: f64, max: f64) -> f64 {
    let target = target.max(1.0);
    let e = ((hi - lo) / target).log10().floor();
    let score = |m: f64, step: f64| {
        let intervals = (multiples(lo, hi, step).len() as f64 - 1.0).max(0.5);
        let crowded = if intervals > max.max(1.0) { 10.0 } else { 0.0 };
        (intervals / target).ln().abs() + crowded + if m == 2.5 { 0.25 } else { 0.0 }
    };
    let powers = (-1..=1).map(|d| 10f64.powf(e + f64::from(d)));
    let steps = powers.flat_map(|p| [1.0, 2.0, 2.5, 5.0].map(|m| (m, m * p)));
    let best = steps.map(|(m, step)| (score(m, step), step));
    best.min_by(|a, b| a.0.total_cmp(&b.0)).map_or(1.0, |b| b.1)
}

/// Decimals needed to write multiples of `step`.
fn decimals(step: f64) -> usize {
    let e = (step * (1.0 + 1e-9)).log10().floor();
    let half = ((step / 10f64.powf(e)) - 2.5).abs() < 1e-6;
    ((-e).max(0.0) as usize + usize::from(half)).min(15)
}

/// Multiples of `step` inside `lo..=hi` (at most 200 of them).
fn multiples(lo: f64, hi: f64, step: f64) -> Vec<f64> {
    let (k0, k1) = ((lo / step - 1e-9).ceil(), (hi / step + 1e-9).floor());
    let finite = step.is_finite() && k0.is_finite() && k1.is_finite();
    if !(step > 0.0 && finite) || k1 - k0 > 200.0 {
        return vec![];
    }
    (k0 as i64..=k1 as i64).map(|k| k as f64 * step).collect()
}

impl Axis {
    /// A linear axis over `lo..hi` with about `target` labelled intervals, at most `max`.
    pub fn linear(lo: f64, hi: f64, target: f64, max: f64) -> Self {
        let step = nice_step(lo, hi, target, max);
        let major = multiples(lo, hi, step);
        let big = lo.abs().max(hi.abs());
        let labels = match (1e-3..1e6).contains(&big) || !big.is_finite() {
            true => Labels::Fixed(decimals(step)),
            false => Labels::Scientific,
        };
        Axis {
            lo,
            hi,
            major,
            minor: vec![],
            labels,
        }
    }

    /// A log10 axis over `lo..hi` (exponents): decades labelled, 2..9 as minor grid lines.
    pub fn log(lo: f64, hi: f64, target: f64) -> Self {
        let (major, minor) = log_ticks(lo, hi, target);
        let plain = major.iter().all(|t| (-3.5..4.5).contains(t));
        let labels = if plain {
            Labels::LogPlain
        } else {
            Labels::LogPower
        };
        Axis {
            lo,
            hi,
            major,
            minor,
            labels,
        }
    }

    /// The tick label of value `v` (in axis space).
    pub fn label(&self, v: f64) -> String {
        let tiny = (self.hi - self.lo).abs() * 1e-9;
        let text = match self.labels {
            _ if v.abs() < tiny && !self.is_log() => "0".to_string(),
            Labels::Fixed(d) => format!("{v:.d$}"),
            Labels::Scientific => scientific(v),
            Labels::LogPlain => plain(10f64.powf(v)),
            Labels::LogPower => power(v),
        };
        text.replace('-', "\u{2212}")
    }

    fn is_log(&self) -> bool {
        matches!(self.labels, Labels::LogPlain | Labels::LogPower)
    }
}

/// Major and minor ticks (exponents) of a log axis over `lo..hi`: decades; when fewer than
/// two, also 2 and 5 times decades, or all of 1..9 times decades if they fit; else linear.
fn log_ticks(lo: f64, hi: f64, target: f64) -> (Vec<f64>, Vec<f64>) {
    let target = target.max(1.0) as usize;
    let decades = multiples(lo, hi, 1.0);
    let every = decades.len().div_ceil(target + 1).max(1);
    if every > 1 {
        // Too many decades to label them all: label every few, grid the others.
        return decades
            .iter()
            .partition(|d| (**d as i64) % every as i64 == 0);
    }
    let mut minor = vec![];
    for d in (lo.floor() as i64).max(-400)..(hi.ceil() as i64).min(400) {
        minor.extend((2..10).map(|m| d as f64 + f64::from(m).log10()));
    }
    minor.retain(|v| (lo..=hi).contains(v));
    let mut major = decades;
    if major.len() < 2 {
        let all = major.len() + minor.len() <= target + 1;
        major.extend(minor.iter().filter(|t| all || mantissa(**t) % 3 == 2));
        major.sort_by(f64::total_cmp);
    }
    if major.len() < 2 {
        let (t, max) = (target as f64, target as f64 * 1.5);
        let lin = Axis::linear(10f64.powf(lo), 10f64.powf(hi), t, max).major;
        major = lin
            .iter()
            .filter(|v| **v > 0.0)
            .map(|v| v.log10())
            .collect();
    }
    (major, minor)
}

/// The leading digit of 10^t, for t in a 1..9 times a decade.
fn mantissa(t: f64) -> u32 {
    10f64.powf(t - t.floor()).round() as u32
}

/// A positive number with up to six significant digits, trailing zeros trimmed.
fn plain(v: f64) -> String {
    let d = (5.0 - v.log10().floor()).clamp(0.0, 12.0) as usize;
    let s = format!("{v:.d$}");
    match s.contains('.') {
        true => s.trim_end_matches('0').trim_end_matches('.').to_string(),
        false => s,
    }
}

/// `v` written as m×10ⁿ with 1 <= |m| < 10.
fn scientific(v: f64) -> String {
    let mut e = v.abs().log10().floor();
    let mut m = (v / 10f64.powf(e) * 1e6).round() / 1e6;
    if m.abs() >= 10.0 {
        (m, e) = (m / 10.0, e + 1.0);
    }
    let sign = if m < 0.0 { "-" } else { "" };
    format!("{sign}{}×10{}", plain(m.abs()), sup(e as i32))
}

/// 10^t written as 10ⁿ or m×10ⁿ.
fn power(t: f64) -> String {
    let e = (t + 1e-9).floor();
    let m = 10f64.powf(t - e);
    let e = e.clamp(-999.0, 999.0) as i32;
    match (m - 1.0).abs() < 1e-6 {
        true => format!("10{}", sup(e)),
        false => format!("{}×10{}", plain(m), sup(e)),
    }
}

/// An integer in superscript digits.
fn sup(e: i32) -> String {
    const DIGITS: [char; 10] = ['⁰', '¹', '²', '³', '⁴', '⁵', '⁶', '⁷', '⁸', '⁹'];
    let digits = e.unsigned_abs().to_string();
    let digits = digits
        .chars()
        .map(|c| DIGITS[c.to_digit(10).unwrap_or(0) as usize]);
    (e < 0)
        .then_some('\u{207B}')
        .into_iter()
        .chain(digits)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labels(a: &Axis) -> Vec<String> {
        a.major.iter().map(|v| a.label(*v)).collect()
    }

    #[test]
    fn linear_labels_are_tidy() {
        assert_eq!(
            labels(&Axis::linear(-0.3, 1.05, 6.0, 9.0)),
            ["−0.2", "0", "0.2", "0.4", "0.6", "0.8", "1.0"]
        );
        assert_eq!(
            labels(&Axis::linear(0.0, 1.0e7, 5.0, 9.0)),
            ["0", "2×10⁶", "4×10⁶", "6×10⁶", "8×10⁶", "1×10⁷"]
        );
        assert_eq!(
            labels(&Axis::linear(-2.2e-5, 2.2e-5, 4.0, 9.0)),
            ["−2×10⁻⁵", "−1×10⁻⁵", "0", "1×10⁻⁵", "2×10⁻⁵"]
        );
    }

    #[test]
    fn log_labels_use_decades() {
        let (lo, hi) = (0.0, 2000f64.log10());
        assert_eq!(labels(&Axis::log(lo, hi, 6.0)), ["1", "10", "100", "1000"]);
        assert_eq!(
            labels(&Axis::log(2f64.log10(), 4f64.log10() + 0.01, 6.0)),
            ["2", "3", "4"]
        );
        let wide = labels(&Axis::log(-6.0, 6.0, 6.0));
        assert_eq!(wide, ["10⁻⁶", "10⁻⁴", "10⁻²", "10⁰", "10²", "10⁴", "10⁶"]);
    }
}
