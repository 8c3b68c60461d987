//! Reproduce the paper in one call: identify the `paper` plant from open-loop experiments,
//! run every experiment of PAPER-NOTES' table, a controller comparison and a robustness
//! study, and write `report.html` (self-contained), `report.md`, `report.json` and every
//! figure as SVG and PNG.
//!
//! Entry point for the CLI (`piezo-lab reproduce`) and the web server (`POST
//! /api/reproduce`): [`reproduce`] (the paper's durations) or [`reproduce_with`] (a
//! [`ReportConfig`], e.g. shorter creep windows for tests).

pub mod comparison;
pub mod figures;
pub mod html;
pub mod identify;
pub mod markdown;
pub mod predict;
pub mod robustness;
pub mod rows;
pub mod suite;
pub mod table;

use crate::instrument::Instrument;
use anyhow::{Context, Result};
use serde::Serialize;
use serde_json::json;
use std::path::Path;
use std::time::Instant;
use suite::{find, Job, Run};

/// What the reproduction runs.
#[derive(Debug, Clone, Serialize)]
pub struct ReportConfig {
    /// Window of every creep experiment (s): the paper's 10 minutes.
    pub creep_s: f64,
    /// Worker threads (results do not depend on it).
    pub threads: usize,
    /// Run the robustness study.
    pub robustness: bool,
}

impl Default for ReportConfig {
    /// The paper's experiments: 600 s creep, two workers, robustness included.
    fn default() -> Self {
        Self {
            creep_s: 600.0,
            threads: 2,
            robustness: true,
        }
    }
}

/// One experiment of the report, as listed in `report.json`.
#[derive(Debug, Clone, Serialize)]
pub struct ExperimentSummary {
    pub key: String,
    pub spec: crate::spec::Spec,
    pub metrics: serde_json::Map<String, serde_json::Value>,
    pub plant_time_s: f64,
    pub wall_time_s: f64,
}

/// The report (`report.json`).
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub title: String,
    pub version: String,
    pub generated_at: String,
    pub plant: String,
    pub config: ReportConfig,
    /// Wall time of the whole reproduction, files included (s).
    pub wall_time_s: f64,
    /// Plant time simulated in all experiments (s).
    pub plant_time_s: f64,
    pub identified: identify::Identified,
    pub predictions: predict::Predictions,
    pub rows: Vec<table::Row>,
    pub comparison: Vec<comparison::ComparisonRow>,
    pub robustness: Option<robustness::Robustness>,
    /// Figure files (each as `NAME.svg` and `NAME.png`).
    pub figures: Vec<String>,
    pub experiments: Vec<ExperimentSummary>,
}

/// The paper suite's own jobs beyond identification (keys used by [`rows`]).
fn paper_jobs(creep_s: f64) -> Vec<Job> {
    let closed = |key: &str, v: serde_json::Value| Job::new(key, v);
    vec![
        closed(
            "fig6a",
            json!({"kind": "step", "loop": "closed", "amplitude": 23.0, "duration_s": 0.1}),
        ),
        closed(
            "fig6b",
            json!({"kind": "bode", "loop": "closed", "amplitude": 1.0, "offset": 10.0,
            "f_start_hz": 1.0, "f_stop_hz": 2000.0, "points": 60}),
        ),
        closed(
            "closed_sine",
            json!({"kind": "sine", "loop": "closed", "amplitude": 10.0, "offset": 12.0,
            "frequency_hz": 0.1, "cycles": 2}),
        ),
        closed(
            "closed_creep",
            json!({"kind": "creep", "loop": "closed", "amplitude": 23.0, "duration_s": creep_s}),
        ),
        closed(
            "ablation_output",
            json!({"kind": "creep", "loop": "closed", "amplitude": 23.0,
            "duration_s": creep_s, "creep_compensation": "output"}),
        ),
        closed(
            "ablation_none",
            json!({"kind": "creep", "loop": "closed", "amplitude": 23.0,
            "duration_s": creep_s, "creep_compensation": "none"}),
        ),
    ]
}

/// [`reproduce_with`] the paper's configuration ([`ReportConfig::default`]).
///
/// `inst` must drive a simulated plant (fast pace); `out` is created if needed;
/// `progress(fraction in 0..=1, what just finished)` is called on the calling thread.
/// Takes about a minute in release on two cores.
pub fn reproduce(inst: &Instrument, out: &Path, progress: &dyn Fn(f64, &str)) -> Result<Report> {
    reproduce_with(inst, out, &ReportConfig::default(), progress)
}

/// Identify, run the suite, write the report files into `out`, return the report.
pub fn reproduce_with(
    inst: &Instrument,
    out: &Path,
    config: &ReportConfig,
    progress: &dyn Fn(f64, &str),
) -> Result<Report> {
    let started = Instant::now();
    progress(0.0, "identification experiments");
    let ident_runs = suite::run_all(
        inst,
        &identify::jobs(config.creep_s),
        config.threads,
        progress,
        (0.0, 0.3),
    )?;
    let truth = inst_truth(inst);
    let identified = identify::identify(
        &ident_runs[0],
        &ident_runs[1],
        &ident_runs[2],
        truth.as_ref(),
    )?;
    progress(0.3, "models identified");
    let inst_id = inst
        .clone()
        .with_identified_models(identified.models.controller_models()?);
    let mut jobs = paper_jobs(config.creep_s);
    jobs.extend(comparison::jobs(config.creep_s));
    if config.robustness {
        jobs.extend(robustness::jobs()?);
    }
    let mut runs = suite::run_all(&inst_id, &jobs, config.threads, progress, (0.3, 0.9))?;
    runs.extend(ident_runs.into_iter().map(|mut r| {
        r.full = None;
        r
    }));
    let predictions = predict::predictions(inst.tr_s, config.creep_s, 23.0, 28.0);
    let mut report = Report {
        title: "Reproduction of “NR-IMC of a piezocantilever” with piezo-lab".into(),
        version: env!("CARGO_PKG_VERSION").into(),
        generated_at: chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Secs, true),
        plant: inst.plant.to_string(),
        config: config.clone(),
        wall_time_s: 0.0,
        plant_time_s: runs.iter().map(|r| r.result.plant_time_s).sum(),
        rows: rows::rows(&runs, &predictions, &identified)?,
        comparison: comparison::table(&runs)?,
        robustness: if config.robustness {
            Some(robustness::study(&runs, inst.tr_s)?)
        } else {
            None
        },
        identified,
        predictions,
        figures: vec![],
        experiments: runs.iter().map(summary).collect(),
    };
    progress(0.9, "figures");
    let figs = figures::all(&report, &runs, config)?;
    write(out, &mut report, &figs, started)?;
    progress(1.0, "report written");
    Ok(report)
}

fn summary(r: &Run) -> ExperimentSummary {
    ExperimentSummary {
        key: r.key.clone(),
        spec: r.result.spec.clone(),
        metrics: r.result.metrics.clone(),
        plant_time_s: r.result.plant_time_s,
        wall_time_s: r.result.wall_time_s,
    }
}

fn inst_truth(inst: &Instrument) -> Option<piezo_control::plant::PlantModel> {
    match inst.plant {
        crate::instrument::PlantUri::Sim(p) => piezo_control::presets::plant(match p {
            crate::spec::PlantName::Paper => "paper",
            crate::spec::PlantName::Nominal => "nominal",
        }),
        _ => None,
    }
}

/// Render every figure, then write the files. The wall time recorded covers everything
/// but the final write of `report.json` itself.
fn write(out: &Path, report: &mut Report, figs: &[figures::Named], started: Instant) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let rendered = figures::render_all(figs, 2)?;
    for (name, svg, png) in &rendered {
        std::fs::write(out.join(format!("{name}.svg")), svg)
            .with_context(|| format!("writing {name}.svg"))?;
        std::fs::write(out.join(format!("{name}.png")), png)
            .with_context(|| format!("writing {name}.png"))?;
    }
    report.figures = rendered.iter().map(|(n, _, _)| n.clone()).collect();
    report.wall_time_s = started.elapsed().as_secs_f64();
    std::fs::write(out.join("report.md"), markdown::render(report)).context("writing report.md")?;
    std::fs::write(out.join("report.html"), html::render(report, &rendered))
        .context("writing report.html")?;
    std::fs::write(
        out.join("report.json"),
        serde_json::to_string_pretty(report)?,
    )
    .context("writing report.json")?;
    Ok(())
}

/// The summary printed on stdout: everything of `report.json` but the per-experiment list
/// and the full model set (both in `report.json`).
pub fn summary_json(r: &Report) -> serde_json::Value {
    let mut v = serde_json::to_value(r).unwrap_or_default();
    if let Some(o) = v.as_object_mut() {
        o.remove("experiments");
        if let Some(i) = o.get_mut("identified").and_then(|i| i.as_object_mut()) {
            i.remove("models");
        }
    }
    v
}

/// Find a run (re-export for the figures).
pub(crate) fn run<'a>(runs: &'a [Run], key: &str) -> Result<&'a Run> {
    find(runs, key)
}
