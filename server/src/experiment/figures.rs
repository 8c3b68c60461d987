//! The figure of each experiment kind, and the files `run --out` writes.

use super::{ExperimentResult, Program, Recording};
use crate::figure::{render_png, render_svg, Axis2, Figure, Panel, Series, Style};
use crate::spec::{Kind, LoopKind};
use anyhow::Context;
use piezo_control::controller::gabarit;
use std::path::Path;

/// Figure size in pixels.
pub const WIDTH_PX: u32 = 1000;
/// Height of one panel in pixels.
pub const PANEL_HEIGHT_PX: u32 = 380;

fn series(label: &str, x: Vec<f64>, y: Vec<f64>, style: Style, colour: usize) -> Series {
    Series {
        label: label.into(),
        x,
        y,
        style,
        colour,
    }
}

fn title(p: &Program) -> String {
    let kind = match p.spec.kind {
        Kind::Step => "Step response",
        Kind::Sine => "Sinusoid",
        Kind::Bode => "Frequency response",
        Kind::Creep => "Creep",
    };
    let ctl = match p.spec.loop_kind {
        LoopKind::Open => "open loop".to_string(),
        LoopKind::Closed => format!(
            "closed loop, {}",
            serde_json::to_value(p.spec.controller)
                .ok()
                .and_then(|v| v.as_str().map(String::from))
                .unwrap_or_default()
        ),
    };
    let plant = p
        .spec
        .plant
        .map(|n| {
            format!(
                ", sim:{}",
                serde_json::to_value(n)
                    .ok()
                    .and_then(|v| v.as_str().map(String::from))
                    .unwrap_or_default()
            )
        })
        .unwrap_or_default();
    format!("{kind} — {ctl}{plant}")
}

fn subtitle(r: &ExperimentResult) -> Option<String> {
    let parts: Vec<String> = r
        .metrics
        .iter()
        .filter_map(|(k, v)| v.as_f64().map(|x| format!("{k} = {}", fmt(x))))
        .collect();
    (!parts.is_empty()).then(|| parts.join("   "))
}

fn fmt(x: f64) -> String {
    if x != 0.0 && (x.abs() < 1e-2 || x.abs() >= 1e4) {
        format!("{x:.3e}")
    } else {
        format!("{x:.4}")
    }
}

fn time_panel(p: &Program, rec: &Recording) -> Panel {
    let t = rec.times_s();
    let mut s = vec![series(
        "y (measured)",
        t.clone(),
        rec.y_um.clone(),
        Style::Solid,
        0,
    )];
    if p.spec.loop_kind == LoopKind::Closed {
        s.insert(
            0,
            series(
                "yr (reference)",
                t.clone(),
                rec.yr_um.clone(),
                Style::Dashed,
                1,
            ),
        );
    }
    Panel {
        x_label: "time (s)".into(),
        y_label: "displacement (µm)".into(),
        log_x: false,
        series: s,
        y2: Some(Axis2 {
            y_label: "u (V)".into(),
            series: vec![series("u (applied)", t, rec.u_v.clone(), Style::Solid, 2)],
        }),
    }
}

fn loop_panel(p: &Program, rec: &Recording) -> Panel {
    let closed = p.spec.loop_kind == LoopKind::Closed;
    let x = if closed { &rec.yr_um } else { &rec.u_v };
    let per = (rec.sample_rate_hz / p.spec.frequency_hz.unwrap_or(1.0)).round() as usize;
    let split = rec.len().saturating_sub(per);
    let mut s = vec![];
    if split > 0 {
        s.push(series(
            "earlier cycles",
            x[..split].to_vec(),
            rec.y_um[..split].to_vec(),
            Style::Solid,
            5,
        ));
    }
    s.push(series(
        "last cycle (metrics)",
        x[split..].to_vec(),
        rec.y_um[split..].to_vec(),
        Style::Solid,
        0,
    ));
    if closed {
        let lo = x.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = x.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        s.push(series(
            "ideal y = yr",
            vec![lo, hi],
            vec![lo, hi],
            Style::Dashed,
            1,
        ));
    }
    Panel {
        x_label: if closed {
            "reference yr (µm)".into()
        } else {
            "input u (V)".into()
        },
        y_label: "displacement y (µm)".into(),
        log_x: false,
        series: s,
        y2: None,
    }
}

fn bode_panels(p: &Program, r: &ExperimentResult) -> Vec<Panel> {
    let fr = r.frequency_response.as_deref().unwrap_or(&[]);
    let f: Vec<f64> = fr.iter().map(|b| b.frequency_hz).collect();
    let mut gain = vec![series(
        "measured",
        f.clone(),
        fr.iter().map(|b| b.gain_db).collect(),
        Style::Points,
        0,
    )];
    let mut phase = vec![series(
        "measured",
        f.clone(),
        fr.iter().map(|b| b.phase_deg).collect(),
        Style::Points,
        0,
    )];
    if let Some((label, model)) = design_model(p) {
        let fine = piezo_control::reference::log_frequencies(f[0], *f.last().unwrap_or(&f[0]), 400);
        let h0 = model.response_hz(f[0]).norm();
        let g: Vec<f64> = fine
            .iter()
            .map(|&x| 20.0 * (model.response_hz(x).norm() / h0).log10())
            .collect();
        let ph = unwrap_deg(
            fine.iter()
                .map(|&x| model.response_hz(x).arg().to_degrees())
                .collect(),
        );
        gain.push(series(label, fine.clone(), g, Style::Dashed, 1));
        phase.push(series(label, fine, ph, Style::Dashed, 1));
    }
    gain.push(series(
        "−3 dB",
        vec![f[0], *f.last().unwrap_or(&f[0])],
        vec![-3.0, -3.0],
        Style::Dashed,
        6,
    ));
    let panel = |y_label: &str, s| Panel {
        x_label: "frequency (Hz)".into(),
        y_label: y_label.into(),
        log_x: true,
        series: s,
        y2: None,
    };
    vec![
        panel("gain (dB, relative to the first point)", gain),
        panel("phase (°)", phase),
    ]
}

fn unwrap_deg(mut v: Vec<f64>) -> Vec<f64> {
    for k in 1..v.len() {
        while v[k] - v[k - 1] > 180.0 {
            v[k] -= 360.0;
        }
        while v[k] - v[k - 1] < -180.0 {
            v[k] += 360.0;
        }
    }
    v
}

fn design_model(p: &Program) -> Option<(&'static str, piezo_control::lti::TransferFunction)> {
    match (p.spec.loop_kind, p.spec.tr_s) {
        (LoopKind::Closed, Some(tr)) => gabarit(tr).ok().map(|w| ("design W(s) (Eq. 13)", w)),
        (LoopKind::Open, _) => Some(("model D(s): Eq. 3 normalised", p.models.dynamics.clone())),
        _ => None,
    }
}

/// The figure of an experiment.
pub fn figure(p: &Program, r: &ExperimentResult, rec: &Recording) -> Figure {
    let panels = match p.spec.kind {
        Kind::Step | Kind::Creep => vec![time_panel(p, rec)],
        Kind::Sine => vec![loop_panel(p, rec), time_panel(p, rec)],
        Kind::Bode => bode_panels(p, r),
    };
    Figure {
        title: title(p),
        subtitle: subtitle(r),
        panels,
    }
}

/// Write `data.csv`, `figure.svg`, `figure.png` and `result.json` into `dir`.
pub fn write_outputs(
    dir: &Path,
    p: &Program,
    r: &ExperimentResult,
    rec: &Recording,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let csv = std::fs::File::create(dir.join("data.csv")).context("creating data.csv")?;
    rec.write_csv(csv).context("writing data.csv")?;
    let fig = figure(p, r, rec);
    let h = PANEL_HEIGHT_PX * fig.panels.len() as u32 + 80;
    std::fs::write(dir.join("figure.svg"), render_svg(&fig, WIDTH_PX, h)?)
        .context("writing figure.svg")?;
    std::fs::write(dir.join("figure.png"), render_png(&fig, WIDTH_PX, h)?)
        .context("writing figure.png")?;
    std::fs::write(dir.join("result.json"), serde_json::to_string_pretty(r)?)
        .context("writing result.json")?;
    Ok(())
}
