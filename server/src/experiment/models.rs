//! The `models` block of a result: every model and setting the experiment used, in plain
//! numbers, so a result can be reproduced and checked.

use super::Program;
use crate::instrument::Instrument;
use piezo_control::controller::{gabarit, Controller};
use piezo_control::hysteresis::PiModel;
use piezo_control::presets;
use serde_json::{json, Value};

fn pi(p: &PiModel) -> Value {
    json!({ "thresholds_v": p.thresholds(), "weights_um_per_v": p.weights() })
}

fn plant_model(p: &Program) -> Value {
    match &p.plant {
        None => Value::Null,
        Some(m) => json!({
            "hysteresis": pi(&m.hysteresis),
            "dynamics": m.dynamics.summary(),
            "discretisation": m.discretisation,
            "creep": m.creep.summary(),
            "sensor": m.sensor,
            "dac": m.dac,
            "seed": p.spec.seed,
        }),
    }
}

fn controller(p: &Program) -> Value {
    let m = &p.models;
    let mut c = json!({
        "source": p.spec.models,
        "dhat": m.dynamics.summary(),
        "dhat_as_printed_dc_gain": presets::dhat_as_printed().dc_gain(),
        "dhat_normalisation_factor": m.dynamics_normalisation,
        "dhat_invertible": m.dynamics.is_invertible(),
        "crhat": m.creep.summary(),
        "pi": pi(&m.hysteresis),
        "pi_family": presets::pi_family(),
        "pi_inverse": m.hysteresis.inverse().ok().as_ref().map(pi),
        "linear_gain_um_per_v": m.linear_gain_um_per_v,
        "creep_compensation": p.spec.creep_compensation,
        "discretisation": "tustin",
    });
    match &p.controller {
        Controller::Imc(imc) => {
            c["kappa"] = json!(imc.kappa_choice());
            if let Some(tr) = p.spec.tr_s {
                let tau = tr / 3.0;
                c["gabarit"] = json!({
                    "tr_s": tr,
                    "tau_s": tau,
                    "bandwidth_hz": 1.0 / (2.0 * std::f64::consts::PI * tau),
                    "tf": gabarit(tr).ok().map(|w| w.summary()),
                });
            }
        }
        Controller::Pid(pid) => {
            c["pid"] = json!(pid.gains());
            c["pid_rule"] = json!(format!(
                "integral action ki/s with a {} dB gain margin at the phase crossover of k·D̂(jω)/(jω)",
                super::program::PID_GAIN_MARGIN_DB
            ));
        }
        Controller::Open => {}
    }
    c
}

/// The models block.
pub fn models(p: &Program, inst: &Instrument) -> Value {
    json!({
        "plant": inst.plant.to_string(),
        "plant_preset": p.spec.plant,
        "controller": p.spec.controller.map(|c| json!(c)).unwrap_or(json!("open")),
        "sample_rate_hz": p.sample_rate_hz,
        "limits": p.limiter.limits(),
        "displacement_limit_um": inst.displacement_limit_um,
        "controller_models": controller(p),
        "simulated_plant": plant_model(p),
        "sweep": p.sweep,
    })
}
