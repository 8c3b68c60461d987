//! Figures of experiments, drawn with plotters to SVG and PNG (fonts embedded, no system fonts needed).
//!
//! A [`Figure`] is a title, an optional subtitle (e.g. a line of key metrics) and panels
//! stacked vertically. Each [`Panel`] has its own axes, an optional secondary y axis on the
//! right and a legend above the plot when it shows more than one series. Series may hold
//! millions of samples: each is min/max-decimated to about two points per horizontal pixel
//! before drawing. Non-finite samples are gaps; on log-x panels so are samples with x <= 0.

mod axis;
mod data;
mod draw;
mod panel;
mod png;

use anyhow::{bail, Result};
use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};
use std::sync::OnceLock;

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    Solid,
    Dashed,
    Points,
}

/// One data series; `x` and `y` are paired by index (the longer one is cut to the shorter).
#[derive(Debug, Clone)]
pub struct Series {
    pub label: String,
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    pub style: Style,
    /// Index into a fixed, colour-blind-safe palette (Okabe-Ito); wraps around.
    pub colour: usize,
}

/// One plot with its own axes.
#[derive(Debug, Clone)]
pub struct Panel {
    pub x_label: String,
    pub y_label: String,
    pub log_x: bool,
    pub series: Vec<Series>,
    /// Optional secondary y axis on the right.
    pub y2: Option<Axis2>,
}

/// A secondary y axis and the series plotted against it.
#[derive(Debug, Clone)]
pub struct Axis2 {
    pub y_label: String,
    pub series: Vec<Series>,
}

/// A whole figure: panels are stacked vertically and share nothing.
#[derive(Debug, Clone)]
pub struct Figure {
    pub title: String,
    /// E.g. a line of key metrics under the title.
    pub subtitle: Option<String>,
    pub panels: Vec<Panel>,
}

const FONT_BYTES: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");
/// Family name used for all text; in SVG it doubles as the CSS `font-family` list.
const FONT_FAMILY: &str = "DejaVu Sans, Verdana, sans-serif";
const MAX_SIDE: u32 = 8192;

/// Registers the embedded font with plotters, once per process.
fn ensure_font() -> Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        [FONT_FAMILY, "sans-serif"]
            .iter()
            .all(|name| register_font(name, FontStyle::Normal, FONT_BYTES).is_ok())
    });
    if !ok {
        bail!("the embedded DejaVu Sans font could not be loaded");
    }
    Ok(())
}

fn check(fig: &Figure, width_px: u32, height_px: u32) -> Result<()> {
    if fig.panels.is_empty() {
        bail!("figure {:?} has no panels", fig.title);
    }
    let min_h = 120 + 60 * fig.panels.len() as u32;
    if !(200..=MAX_SIDE).contains(&width_px) || !(min_h..=MAX_SIDE).contains(&height_px) {
        bail!("figure size {width_px}x{height_px} px is out of range (200..={MAX_SIDE} wide, {min_h}..={MAX_SIDE} high)");
    }
    ensure_font()
}

/// Points kept per series: about two per horizontal pixel.
fn budget(width_px: u32) -> usize {
    2 * width_px as usize
}

/// Renders `fig` as an SVG document of `width_px` by `height_px`.
pub fn render_svg(fig: &Figure, width_px: u32, height_px: u32) -> Result<String> {
    check(fig, width_px, height_px)?;
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, (width_px, height_px)).into_drawing_area();
        let theme = draw::Theme::new(width_px, height_px, 1, false);
        draw::figure(&root, fig, &theme, budget(width_px))?;
    }
    Ok(out)
}

/// Renders `fig` as PNG file bytes of `width_px` by `height_px` (drawn at twice the size and
/// averaged down, for smooth lines, unless the image is very large).
pub fn render_png(fig: &Figure, width_px: u32, height_px: u32) -> Result<Vec<u8>> {
    check(fig, width_px, height_px)?;
    let ss = if u64::from(width_px) * u64::from(height_px) <= 4_000_000 {
        2
    } else {
        1
    };
    let (w, h) = (width_px * ss, height_px * ss);
    let mut buf = vec![255u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        let theme = draw::Theme::new(width_px, height_px, ss, true);
        draw::figure(&root, fig, &theme, budget(width_px))?;
    }
    let rgb = png::downsample(&buf, w, h, ss);
    Ok(png::encode_rgb(width_px, height_px, &rgb))
}

/// Min/max decimation: a series longer than `max_points` is reduced per bucket to its min and its max (in sample order) so peaks survive.
///
/// Only the first `min(x.len(), y.len())` samples count. Buckets are consecutive runs of
/// samples; a sample with a non-finite x or y is a gap, kept as one NaN marker per bucket
/// (then three points per bucket are budgeted). The result never exceeds `max_points`.
pub fn decimate_minmax(x: &[f64], y: &[f64], max_points: usize) -> (Vec<f64>, Vec<f64>) {
    let n = x.len().min(y.len());
    let pt = |i: usize| (x[i], y[i]);
    let gaps = n > max_points && data::scan(n, pt).1;
    data::decimate(n, max_points, gaps, pt)
}
