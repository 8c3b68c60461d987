//! Identification as experiments: the open-loop runs of Fig. 3 (0.1 Hz 10 V sine, 10 V
//! step over 50 ms, 10 V step over the creep window) run through the instrument's own path,
//! then P̂ by the Levenberg–Marquardt family fit and by NNLS free weights, D̂ from the short
//! step, Ĉr from the long one. The product is a [`ModelSet`] the controllers can use
//! ([`ModelSet::controller_models`], `"models": "identified"`).

use super::suite::{Job, Run};
use crate::experiment::program::ControllerModels;
use anyhow::{anyhow, Context, Result};
use piezo_control::ident::{
    align, fit_creep, fit_dynamics, fit_pi_family, fit_pi_weights, CreepConfig, CreepFit,
    DynamicsConfig, DynamicsFit, PiFit, PiStart,
};
use piezo_control::plant::PlantModel;
use serde::Serialize;
use serde_json::json;

/// Amplitude of the identification experiments (V): the paper's 10 V.
pub const IDENT_AMPLITUDE_V: f64 = 10.0;
/// Play operators of the fitted PI (the paper's J).
pub const PI_OPERATORS: usize = 10;
/// Sensor bandwidth assumed by the D̂ fit (Hz): the Keyence LC2420's datasheet figure,
/// known to the instrument as part of its hardware description.
pub const SENSOR_BANDWIDTH_HZ: f64 = 5000.0;

/// The identification jobs; their keys are `fig3a`, `fig3b`, `fig3c` (they are also the
/// paper's Fig. 3 experiments).
pub fn jobs(creep_s: f64) -> Vec<Job> {
    let a = IDENT_AMPLITUDE_V;
    let full = |key: &str, spec| Job {
        keep_full: true,
        ..Job::new(key, spec)
    };
    vec![
        full(
            "fig3a",
            json!({"kind": "sine", "loop": "open", "amplitude": a, "frequency_hz": 0.1, "cycles": 2}),
        ),
        full(
            "fig3b",
            json!({"kind": "step", "loop": "open", "amplitude": a, "duration_s": 0.05}),
        ),
        full(
            "fig3c",
            json!({"kind": "creep", "loop": "open", "amplitude": a, "duration_s": creep_s}),
        ),
    ]
}

/// The identified models and how well they fit.
#[derive(Debug, Clone, Serialize)]
pub struct ModelSet {
    /// P̂ by the (α, β, γ) family fit (Levenberg–Marquardt): the one the controllers use.
    pub pi_family: PiFit,
    /// P̂ by free non-negative weights over fixed thresholds `j·A/J` (NNLS), for comparison.
    pub pi_weights: PiFit,
    /// D̂ from the 10 V step (normalised, D̂(0) = 1).
    pub dynamics: DynamicsFit,
    /// Ĉr from the long 10 V step.
    pub creep: CreepFit,
}

impl ModelSet {
    /// The controller models of this set (P̂ from the family fit).
    pub fn controller_models(&self) -> Result<ControllerModels> {
        ControllerModels::identified(
            &self.dynamics.tf,
            self.creep.tf.clone(),
            self.pi_family.model.clone(),
        )
        .map_err(|e| anyhow!("the identified models are not usable: {e}"))
    }
}

/// The `identified` block of the report: the headline fit numbers beside the simulated
/// plant's truth (None on hardware), and the whole model set.
#[derive(Debug, Clone, Serialize)]
pub struct Identified {
    pub pi_fit_rms_pct: f64,
    pub pi_weights_fit_rms_pct: f64,
    /// φ̂(10 V) of the family fit and of the plant (µm).
    pub pi_loading_10v_um: f64,
    pub true_pi_loading_10v_um: Option<f64>,
    pub resonance_hz: f64,
    pub true_resonance_hz: Option<f64>,
    pub damping: f64,
    pub true_damping: Option<f64>,
    pub dynamics_fit_rms_pct: f64,
    pub creep_fit_rms_pct: f64,
    pub creep_dc_gain_um_per_v: f64,
    pub true_creep_dc_gain_um_per_v: Option<f64>,
    pub creep_time_constants_s: [f64; 2],
    pub models: ModelSet,
}

fn full(r: &Run) -> Result<&crate::experiment::Recording> {
    r.full
        .as_ref()
        .ok_or_else(|| anyhow!("{}: the identification needs the full recording", r.key))
}

/// Fit the models to the three identification runs; `truth` is the simulated plant.
pub fn identify(
    sine: &Run,
    step: &Run,
    creep: &Run,
    truth: Option<&PlantModel>,
) -> Result<Identified> {
    let rec = full(sine)?;
    let (u, y) = align(&rec.u_v, &rec.y_um, 1)?;
    // The last of the two cycles: a periodic steady state.
    let half = u.len() / 2;
    let (u, y) = (&u[half..], &y[half..]);
    let pi_family =
        fit_pi_family(u, y, PiStart::Periodic, PI_OPERATORS, None).context("PI family fit")?;
    let thresholds: Vec<f64> = (0..PI_OPERATORS)
        .map(|j| j as f64 * IDENT_AMPLITUDE_V / PI_OPERATORS as f64)
        .collect();
    let pi_weights =
        fit_pi_weights(u, y, PiStart::Periodic, &thresholds).context("PI weights fit")?;
    let rec = full(step)?;
    let at = step.step_tick.unwrap_or(0) as usize;
    let config = DynamicsConfig {
        sensor_bandwidth_hz: Some(SENSOR_BANDWIDTH_HZ),
        ..DynamicsConfig::default()
    };
    let dynamics = fit_dynamics(&rec.y_um, rec.sample_rate_hz, at, config).context("D̂ fit")?;
    let rec = full(creep)?;
    let at = creep.step_tick.unwrap_or(0) as usize;
    let creep = fit_creep(
        &rec.y_um,
        rec.sample_rate_hz,
        at,
        IDENT_AMPLITUDE_V,
        CreepConfig::default(),
    )
    .context("Ĉr fit")?;
    let resonance = truth.and_then(|m| m.dynamics.modes().into_iter().find(|m| m.damping < 0.1));
    Ok(Identified {
        pi_fit_rms_pct: pi_family.fit_rms_pct,
        pi_weights_fit_rms_pct: pi_weights.fit_rms_pct,
        pi_loading_10v_um: pi_family.model.loading_curve(IDENT_AMPLITUDE_V),
        true_pi_loading_10v_um: truth.map(|m| m.hysteresis.loading_curve(IDENT_AMPLITUDE_V)),
        resonance_hz: dynamics.resonance_hz,
        true_resonance_hz: resonance.map(|m| m.frequency_hz),
        damping: dynamics.damping,
        true_damping: resonance.map(|m| m.damping),
        dynamics_fit_rms_pct: dynamics.fit_rms_pct,
        creep_fit_rms_pct: creep.fit_rms_pct,
        creep_dc_gain_um_per_v: creep.dc_gain_um_per_v,
        true_creep_dc_gain_um_per_v: truth.and_then(|m| m.creep.dc_gain()),
        creep_time_constants_s: creep.time_constants_s,
        models: ModelSet {
            pi_family,
            pi_weights,
            dynamics,
            creep,
        },
    })
}
