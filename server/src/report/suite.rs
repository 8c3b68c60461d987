//! Running a batch of experiments through the instrument's one path (`prepare` → `execute`)
//! on a few worker threads, with progress reported from the calling thread and results in
//! job order whatever the scheduling (every run is deterministic: fixed seeds).

use crate::experiment::execute::{execute, prepare, RunError};
use crate::experiment::{ExperimentResult, Recording, State};
use crate::instrument::Instrument;
use crate::spec::Spec;
use anyhow::{anyhow, Context, Result};
use piezo_control::plant::PlantModel;
use serde_json::Value;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;

/// Records up to this many samples are kept whole (a 2-cycle 0.1 Hz sine has 400 000).
pub const KEEP_WHOLE_SAMPLES: usize = 500_000;
/// Longer records are min/max decimated (on y) to this many buckets.
pub const TRACE_BUCKETS: usize = 4000;

/// One experiment to run.
#[derive(Debug, Clone)]
pub struct Job {
    /// A unique name within the batch (e.g. `"fig3c"`).
    pub key: String,
    /// The spec, as a client would send it.
    pub spec: Value,
    /// Replace the spec's simulated plant by this one (robustness studies).
    pub plant: Option<PlantModel>,
    /// Keep the full-rate recording (identification needs it).
    pub keep_full: bool,
    /// A run that fails (a safety trip on a perturbed plant) is a result, not an error of
    /// the batch: its `Run` carries the failed result and an empty trace.
    pub may_fail: bool,
}

impl Job {
    /// A job on the spec's own plant, keeping only the trace.
    pub fn new(key: impl Into<String>, spec: Value) -> Self {
        Self {
            key: key.into(),
            spec,
            plant: None,
            keep_full: false,
            may_fail: false,
        }
    }

    /// Plant time the job will cover, roughly (s): the scheduling weight.
    fn weight(&self) -> f64 {
        let f = |k: &str| self.spec.get(k).and_then(Value::as_f64);
        match self.spec.get("kind").and_then(Value::as_str) {
            Some("creep") => f("duration_s").unwrap_or(600.0),
            Some("sine") => f("cycles").unwrap_or(2.0) / f("frequency_hz").unwrap_or(1.0),
            Some("bode") => 40.0,
            _ => f("duration_s").unwrap_or(0.1),
        }
    }
}

/// The samples of a run that the report keeps: every sample of a short record, the min/max
/// of y per bucket (with u and yr at the same ticks) of a long one.
#[derive(Debug, Clone, Default)]
pub struct Trace {
    /// Times (s).
    pub t_s: Vec<f64>,
    /// Reference (µm; NaN in open loop).
    pub yr_um: Vec<f64>,
    /// Displacement (µm).
    pub y_um: Vec<f64>,
    /// Applied voltage (V).
    pub u_v: Vec<f64>,
}

impl Trace {
    /// Reduce a recording (see the type's doc).
    pub fn of(rec: &Recording) -> Self {
        let n = rec.len();
        let idx: Vec<usize> = if n <= KEEP_WHOLE_SAMPLES {
            (0..n).collect()
        } else {
            minmax_indices(&rec.y_um, TRACE_BUCKETS)
        };
        let fs = rec.sample_rate_hz;
        Self {
            t_s: idx.iter().map(|&k| k as f64 / fs).collect(),
            yr_um: idx.iter().map(|&k| rec.yr_um[k]).collect(),
            y_um: idx.iter().map(|&k| rec.y_um[k]).collect(),
            u_v: idx.iter().map(|&k| rec.u_v[k]).collect(),
        }
    }
}

/// Indices of the minimum and the maximum of each of `buckets` consecutive runs, in order.
fn minmax_indices(y: &[f64], buckets: usize) -> Vec<usize> {
    let size = y.len().div_ceil(buckets.max(1)).max(1);
    let mut out = Vec::with_capacity(2 * buckets);
    for (b, chunk) in y.chunks(size).enumerate() {
        let (mut lo, mut hi) = (0, 0);
        for (k, v) in chunk.iter().enumerate() {
            if *v < chunk[lo] {
                lo = k;
            }
            if *v > chunk[hi] {
                hi = k;
            }
        }
        let (a, c) = (lo.min(hi), lo.max(hi));
        out.push(b * size + a);
        if c != a {
            out.push(b * size + c);
        }
    }
    out
}

/// A finished job.
#[derive(Debug, Clone)]
pub struct Run {
    /// The job's key.
    pub key: String,
    /// The validated spec.
    pub spec: Spec,
    /// The step instant (step, creep).
    pub step_tick: Option<u64>,
    /// The result document.
    pub result: ExperimentResult,
    /// The kept samples.
    pub trace: Trace,
    /// The full recording, when the job asked for it.
    pub full: Option<Recording>,
}

impl Run {
    /// A metric of the result, None when absent or null.
    pub fn metric(&self, name: &str) -> Option<f64> {
        self.result.metrics.get(name).and_then(Value::as_f64)
    }
}

fn run_one(job: &Job, inst: &Instrument) -> Result<Run> {
    let text = job.spec.to_string();
    let mut program = prepare(&text, inst).with_context(|| format!("{}: {text}", job.key))?;
    if let Some(p) = &job.plant {
        program = program.with_plant(p.clone());
    }
    let (spec, step_tick) = (program.spec.clone(), program.step_tick);
    let fs = program.sample_rate_hz;
    let (result, rec) = match execute(program, inst) {
        Ok(done) => done,
        Err(RunError::Failed(why)) if job.may_fail => {
            let failed =
                ExperimentResult::ended(String::new(), spec.clone(), State::Failed, Some(why));
            (failed, Recording::with_capacity(fs, 0))
        }
        Err(e) => return Err(anyhow!(e)).with_context(|| job.key.clone()),
    };
    Ok(Run {
        key: job.key.clone(),
        spec,
        step_tick,
        result,
        trace: Trace::of(&rec),
        full: job.keep_full.then_some(rec),
    })
}

/// Run `jobs` on `threads` workers (longest first); `progress(fraction, key)` is called on
/// the calling thread after each job, `fraction` going from `from` to `to`. The runs come
/// back in the order of `jobs`. The first failure is returned after the batch stops.
pub fn run_all(
    inst: &Instrument,
    jobs: &[Job],
    threads: usize,
    progress: &dyn Fn(f64, &str),
    (from, to): (f64, f64),
) -> Result<Vec<Run>> {
    let mut order: Vec<usize> = (0..jobs.len()).collect();
    order.sort_by(|a, b| jobs[*b].weight().total_cmp(&jobs[*a].weight()));
    let total: f64 = jobs.iter().map(Job::weight).sum::<f64>().max(1e-9);
    let next = AtomicUsize::new(0);
    let mut out: Vec<Option<Run>> = vec![None; jobs.len()];
    let (tx, rx) = mpsc::channel::<(usize, Result<Run>)>();
    std::thread::scope(|s| -> Result<()> {
        for _ in 0..threads.clamp(1, jobs.len().max(1)) {
            let (tx, next, order) = (tx.clone(), &next, &order);
            s.spawn(move || loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(&j) = order.get(i) else { break };
                if tx.send((j, run_one(&jobs[j], inst))).is_err() {
                    break;
                }
            });
        }
        drop(tx);
        let mut done = 0.0;
        for (j, r) in rx {
            let run = match r {
                Ok(run) => run,
                Err(e) => {
                    next.store(usize::MAX / 2, Ordering::Relaxed);
                    return Err(e);
                }
            };
            done += jobs[j].weight();
            progress((from + (to - from) * done / total).min(to), &jobs[j].key);
            out[j] = Some(run);
        }
        Ok(())
    })?;
    out.into_iter()
        .zip(jobs)
        .map(|(r, j)| r.ok_or_else(|| anyhow!("{}: did not run", j.key)))
        .collect()
}

/// Find a run by key.
pub fn find<'a>(runs: &'a [Run], key: &str) -> Result<&'a Run> {
    runs.iter()
        .find(|r| r.key == key)
        .ok_or_else(|| anyhow!("no run {key:?} in the batch"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minmax_keeps_extremes_in_order() {
        let y: Vec<f64> = (0..1000).map(|k| ((k as f64) * 0.1).sin()).collect();
        let idx = minmax_indices(&y, 10);
        assert!(idx.windows(2).all(|w| w[0] < w[1]));
        assert!(idx.len() <= 20);
        let max = idx.iter().map(|&k| y[k]).fold(f64::MIN, f64::max);
        let true_max = y.iter().copied().fold(f64::MIN, f64::max);
        assert_eq!(max, true_max);
    }
}
