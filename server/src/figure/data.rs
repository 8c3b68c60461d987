//! Data preparation: bounds, min/max decimation and splitting at gaps.

/// Inclusive bounds of the finite points of one or more series.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Bounds {
    pub x: (f64, f64),
    pub y: (f64, f64),
}

impl Bounds {
    fn point(x: f64, y: f64) -> Self {
        Bounds {
            x: (x, x),
            y: (y, y),
        }
    }

    pub fn union(a: Option<Self>, b: Option<Self>) -> Option<Self> {
        match (a, b) {
            (Some(a), Some(b)) => Some(Bounds {
                x: (a.x.0.min(b.x.0), a.x.1.max(b.x.1)),
                y: (a.y.0.min(b.y.0), a.y.1.max(b.y.1)),
            }),
            (a, b) => a.or(b),
        }
    }
}

fn valid((x, y): (f64, f64)) -> bool {
    x.is_finite() && y.is_finite()
}

/// One pass over `n` points: bounds of the finite ones and whether any is not finite.
pub(super) fn scan(n: usize, pt: impl Fn(usize) -> (f64, f64)) -> (Option<Bounds>, bool) {
    let mut bounds: Option<Bounds> = None;
    let mut gaps = false;
    for i in 0..n {
        let (x, y) = pt(i);
        if valid((x, y)) {
            bounds = Bounds::union(bounds, Some(Bounds::point(x, y)));
        } else {
            gaps = true;
        }
    }
    (bounds, gaps)
}

/// Indices to keep from bucket `a..b`: the min and the max of y in sample order, plus the
/// first non-finite point as a gap marker (`None`) when `gaps` is set.
fn bucket(a: usize, b: usize, pt: &impl Fn(usize) -> (f64, f64)) -> [Option<(usize, bool)>; 3] {
    let (mut lo, mut hi, mut gap) = (None::<(usize, f64)>, None::<(usize, f64)>, None);
    for i in a..b {
        let p = pt(i);
        if !valid(p) {
            gap = gap.or(Some(i));
            continue;
        }
        if lo.is_none_or(|(_, v)| p.1 < v) {
            lo = Some((i, p.1));
        }
        if hi.is_none_or(|(_, v)| p.1 > v) {
            hi = Some((i, p.1));
        }
    }
    let mut picks = [
        lo.map(|l| (l.0, true)),
        hi.map(|h| (h.0, true)),
        gap.map(|g| (g, false)),
    ];
    if picks[0].map(|p| p.0) == picks[1].map(|p| p.0) {
        picks[1] = None;
    }
    picks.sort_by_key(|p| p.map_or(usize::MAX, |p| p.0));
    picks
}

/// Min/max decimation of `n` points given by `pt`; non-finite points become NaN gap markers.
pub(super) fn decimate(
    n: usize,
    max_points: usize,
    gaps: bool,
    pt: impl Fn(usize) -> (f64, f64),
) -> (Vec<f64>, Vec<f64>) {
    let (mut xs, mut ys) = (Vec::new(), Vec::new());
    if n <= max_points {
        (xs, ys) = (0..n).map(&pt).unzip();
        return (xs, ys);
    }
    let buckets = max_points / if gaps { 3 } else { 2 };
    if buckets == 0 {
        if let Some(p) = (0..n)
            .map(&pt)
            .find(|&p| valid(p))
            .filter(|_| max_points > 0)
        {
            return (vec![p.0], vec![p.1]);
        }
        return (xs, ys);
    }
    let edge = |k: usize| (k as u128 * n as u128 / buckets as u128) as usize;
    for k in 0..buckets {
        for (i, keep) in bucket(edge(k), edge(k + 1), &pt).into_iter().flatten() {
            let p = if keep { pt(i) } else { (f64::NAN, f64::NAN) };
            xs.push(p.0);
            ys.push(p.1);
        }
    }
    (xs, ys)
}

/// Splits points at non-finite values into drawable runs.
pub(super) fn segments(xs: &[f64], ys: &[f64]) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
    for p in xs.iter().copied().zip(ys.iter().copied()) {
        match (valid(p), out.last_mut()) {
            (true, Some(run)) => run.push(p),
            (false, Some(run)) if !run.is_empty() => out.push(Vec::new()),
            _ => {}
        }
    }
    out.retain(|r| !r.is_empty());
    out
}
