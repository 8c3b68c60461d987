//! `report.md`: the report's tables in Markdown, figures linked as files beside it.

use super::html::num;
use super::Report;
use std::fmt::Write;

fn flag(v: Option<bool>) -> &'static str {
    match v {
        Some(true) => "✅ agrees",
        Some(false) => "❌ differs",
        None => "—",
    }
}

/// The Markdown document.
pub fn render(r: &Report) -> String {
    let mut m = format!(
        "# {}\n\npiezo-lab {} · plant `{}` · {} · creep window {} s · wall time {:.1} s\n\n",
        r.title, r.version, r.plant, r.generated_at, r.config.creep_s, r.wall_time_s
    );
    m += "## Stated / predicted / measured\n\n| id | quantity | unit | stated | predicted | measured | tolerance | predicted vs stated | measured vs stated | note |\n|---|---|---|---|---|---|---|---|---|---|\n";
    for x in &r.rows {
        let _ = writeln!(
            m,
            "| `{}` | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            x.id,
            x.quantity,
            x.unit,
            num(x.stated),
            num(x.predicted),
            num(x.measured),
            x.tolerance_text,
            flag(x.predicted_agrees),
            flag(x.agrees),
            x.note.as_deref().unwrap_or("").replace('|', "/")
        );
    }
    let i = &r.identified;
    let _ = write!(m, "\n## Identification\n\n- PI family (LM) fit RMS {:.3} % of range; free weights (NNLS) {:.3} %\n- φ̂(10 V) = {} µm (truth {})\n- D̂ resonance {} Hz (truth {}), ζ = {} (truth {}), fit RMS {} %\n- Ĉr(0) = {} µm/V (truth {}), time constants {} s and {} s, fit RMS {} %\n\n",
        i.pi_fit_rms_pct, i.pi_weights_fit_rms_pct, num(Some(i.pi_loading_10v_um)), num(i.true_pi_loading_10v_um), num(Some(i.resonance_hz)), num(i.true_resonance_hz), num(Some(i.damping)), num(i.true_damping), num(Some(i.dynamics_fit_rms_pct)), num(Some(i.creep_dc_gain_um_per_v)), num(i.true_creep_dc_gain_um_per_v), num(Some(i.creep_time_constants_s[0])), num(Some(i.creep_time_constants_s[1])), num(Some(i.creep_fit_rms_pct)));
    m += "## Controller comparison\n\n| controller | step overshoot (%) | settling (ms) | steady-state error (%) | sine hysteresis (%) | tracking RMS (µm) | creep (%) |\n|---|---|---|---|---|---|---|\n";
    for c in &r.comparison {
        let _ = writeln!(
            m,
            "| {} | {} | {} | {} | {} | {} | {} |",
            c.label,
            num(c.step_overshoot_pct),
            num(c.step_settling_time_s.map(|x| x * 1e3)),
            num(c.step_steady_state_error_pct),
            num(c.sine_hysteresis_pct),
            num(c.sine_tracking_rms_um),
            num(c.creep_pct)
        );
    }
    if let Some(rob) = &r.robustness {
        let _ = write!(m, "\n## Robustness\n\n{} of {} cases break ({}).\n\n| plant | ss error (%) | overshoot (%) | settling (ms) | hysteresis (%) | verdict |\n|---|---|---|---|---|---|\n", rob.broken, rob.cases.len(), rob.criteria);
        for c in &rob.cases {
            let _ = writeln!(
                m,
                "| {} | {} | {} | {} | {} | {} |",
                c.name,
                num(c.steady_state_error_pct),
                num(c.overshoot_pct),
                num(c.settling_time_s.map(|x| x * 1e3)),
                num(c.hysteresis_pct),
                c.reason
                    .as_deref()
                    .map_or("holds".into(), |r| format!("breaks: {r}"))
            );
        }
    }
    m += "\n## Figures\n\n";
    for f in &r.figures {
        let _ = writeln!(m, "![{f}]({f}.svg)\n");
    }
    m
}
