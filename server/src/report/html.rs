//! `report.html`: one self-contained page (figures embedded as data: URIs of their SVG, no
//! external resources) with the paper table's agreements flagged in colour.

use super::table::Row;
use super::Report;
use std::fmt::Write;

const CSS: &str = r#"
body{font:16px/1.55 "Charter","Georgia","DejaVu Serif",serif;color:#1d1d1f;background:#fbfbf8;margin:0}
main{max-width:1080px;margin:0 auto;padding:32px 40px 80px}
h1{font:600 30px/1.25 "Helvetica Neue","DejaVu Sans",sans-serif;margin:0 0 6px}
h2{font:600 21px/1.3 "Helvetica Neue","DejaVu Sans",sans-serif;margin:44px 0 10px;border-bottom:1px solid #ddd;padding-bottom:4px}
.meta{color:#666;font-size:14px}
.cards{display:flex;gap:14px;flex-wrap:wrap;margin:22px 0}
.card{background:#fff;border:1px solid #e2e2dc;border-radius:8px;padding:12px 16px;min-width:150px}
.card b{display:block;font:600 24px "DejaVu Sans",sans-serif}
.card span{color:#666;font-size:13px}
table{border-collapse:collapse;width:100%;font:13.5px/1.4 "DejaVu Sans",sans-serif;background:#fff}
th,td{border:1px solid #e2e2dc;padding:6px 8px;vertical-align:top;text-align:left}
th{background:#f1f1ec;font-weight:600}
td.n{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
.ok{background:#e3f4e1;color:#155d1a;font-weight:600}
.bad{background:#fbe3e0;color:#9b1c12;font-weight:600}
.na{color:#999}
td.note{color:#444;font-size:12.5px;min-width:300px}
td.q{max-width:260px}
code{font:13px "DejaVu Sans Mono",monospace;background:#f1f1ec;padding:1px 4px;border-radius:3px}
figure{margin:26px 0;background:#fff;border:1px solid #e2e2dc;border-radius:8px;padding:10px}
figure img{width:100%;height:auto;display:block}
figcaption{font-size:13px;color:#555;margin-top:6px}
ul.notes li{margin-bottom:6px}
"#;

fn esc(s: &str) -> String {
    let e = s
        .replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;");
    // `name` → <code>name</code>, as in the Markdown.
    e.split('`')
        .enumerate()
        .map(|(i, part)| {
            if i % 2 == 1 {
                format!("<code>{part}</code>")
            } else {
                part.to_string()
            }
        })
        .collect()
}

/// A number for the table: up to 4 significant digits, "—" for none.
pub fn num(v: Option<f64>) -> String {
    match v {
        None => "—".into(),
        Some(0.0) => "0".into(),
        Some(x) if x.abs() >= 1000.0 => format!("{x:.0}"),
        Some(x) => {
            let digits = (3 - x.abs().log10().floor() as i32).clamp(0, 6) as usize;
            format!("{x:.digits$}")
        }
    }
}

fn flag(v: Option<bool>) -> String {
    match v {
        Some(true) => r#"<td class="ok">agrees</td>"#.into(),
        Some(false) => r#"<td class="bad">differs</td>"#.into(),
        None => r#"<td class="na">—</td>"#.into(),
    }
}

fn row(r: &Row) -> String {
    format!(
        "<tr><td class=q><b>{}</b><br><code>{}</code><br><small>{}</small></td><td>{}</td><td class=n>{}</td><td class=n>{}</td><td class=n>{}</td><td>{}</td>{}{}<td class=note>{}</td></tr>",
        esc(&r.quantity), r.id, esc(&r.source), esc(&r.unit), num(r.stated), num(r.predicted), num(r.measured),
        esc(&r.tolerance_text), flag(r.predicted_agrees), flag(r.agrees), esc(r.note.as_deref().unwrap_or(""))
    )
}

/// Base64 (standard alphabet, padded).
pub fn base64(data: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(data.len().div_ceil(3) * 4);
    for c in data.chunks(3) {
        let b = [c[0], *c.get(1).unwrap_or(&0), *c.get(2).unwrap_or(&0)];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for i in 0..4 {
            if i <= c.len() {
                out.push(A[(n >> (18 - 6 * i) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

fn cards(r: &Report) -> String {
    let count =
        |f: fn(&Row) -> Option<bool>, v: bool| r.rows.iter().filter(|x| f(x) == Some(v)).count();
    let card = |b: String, s: &str| format!("<div class=card><b>{b}</b><span>{s}</span></div>");
    let mut h = String::from("<div class=cards>");
    h += &card(
        format!(
            "{} / {}",
            count(|x| x.agrees, true),
            count(|x| x.agrees, true) + count(|x| x.agrees, false)
        ),
        "measured agrees with the paper",
    );
    h += &card(
        format!(
            "{} / {}",
            count(|x| x.predicted_agrees, true),
            count(|x| x.predicted_agrees, true) + count(|x| x.predicted_agrees, false)
        ),
        "paper's equations agree with its text",
    );
    h += &card(
        format!("{:.1} Hz", r.identified.resonance_hz),
        "identified resonance",
    );
    h += &card(
        format!("{:.2} %", r.identified.pi_fit_rms_pct),
        "PI fit RMS (of range)",
    );
    h += &card(format!("{:.0} s", r.plant_time_s), "plant time simulated");
    h += &card(format!("{:.1} s", r.wall_time_s), "wall time");
    h + "</div>"
}

fn identified(r: &Report) -> String {
    let i = &r.identified;
    let f = i.models.pi_family.family;
    let line = |q: &str, v: String, t: String| {
        format!("<tr><td>{q}</td><td class=n>{v}</td><td class=n>{t}</td></tr>")
    };
    let mut h = String::from(
        "<table><tr><th>identified</th><th>value</th><th>simulated plant's truth</th></tr>",
    );
    h += &line(
        "PI family α, β, γ (J = 10), LM",
        f.map_or("—".into(), |f| {
            format!(
                "{:.4} V, {:.4} µm/V, {:.4} 1/V",
                f.alpha_v, f.beta, f.gamma_per_v
            )
        }),
        "1 V, 1.4302 µm/V, 0.6003 1/V".into(),
    );
    h += &line(
        "PI family fit RMS (% of range)",
        num(Some(i.pi_fit_rms_pct)),
        "—".into(),
    );
    h += &line(
        "PI free weights (NNLS) fit RMS (%)",
        num(Some(i.pi_weights_fit_rms_pct)),
        "—".into(),
    );
    h += &line(
        "φ̂(10 V) (µm)",
        num(Some(i.pi_loading_10v_um)),
        num(i.true_pi_loading_10v_um),
    );
    h += &line(
        "D̂ resonance (Hz)",
        num(Some(i.resonance_hz)),
        num(i.true_resonance_hz),
    );
    h += &line("D̂ damping ζ", num(Some(i.damping)), num(i.true_damping));
    h += &line(
        "D̂ step fit RMS (%)",
        num(Some(i.dynamics_fit_rms_pct)),
        "—".into(),
    );
    h += &line(
        "Ĉr(0) (µm/V)",
        num(Some(i.creep_dc_gain_um_per_v)),
        num(i.true_creep_dc_gain_um_per_v),
    );
    h += &line(
        "Ĉr time constants (s)",
        format!(
            "{} , {}",
            num(Some(i.creep_time_constants_s[0])),
            num(Some(i.creep_time_constants_s[1]))
        ),
        "8.33 , 250".into(),
    );
    h += &line(
        "Ĉr fit RMS (% of drift)",
        num(Some(i.creep_fit_rms_pct)),
        "—".into(),
    );
    h + "</table>"
}

fn comparison(r: &Report) -> String {
    let mut h = String::from("<table><tr><th>controller</th><th>step overshoot (%)</th><th>step settling (ms)</th><th>steady-state error (%)</th><th>sine hysteresis (%)</th><th>tracking RMS (µm)</th><th>creep (%)</th></tr>");
    for c in &r.comparison {
        let _ = write!(h, "<tr><td>{}</td><td class=n>{}</td><td class=n>{}</td><td class=n>{}</td><td class=n>{}</td><td class=n>{}</td><td class=n>{}</td></tr>",
            esc(&c.label), num(c.step_overshoot_pct), num(c.step_settling_time_s.map(|x| x * 1e3)), num(c.step_steady_state_error_pct),
            num(c.sine_hysteresis_pct), num(c.sine_tracking_rms_um), num(c.creep_pct));
    }
    h + "</table>"
}

fn robustness(r: &Report) -> String {
    let Some(rob) = &r.robustness else {
        return "<p>Not run.</p>".into();
    };
    let mut h = format!("<p>{} of {} cases break; {}.</p><table><tr><th>plant</th><th>steady-state error (%)</th><th>overshoot (%)</th><th>settling (ms)</th><th>hysteresis (%)</th><th>tracking RMS (µm)</th><th>verdict</th></tr>", rob.broken, rob.cases.len(), esc(&rob.criteria));
    for c in &rob.cases {
        let v = if c.breaks {
            format!(
                "<td class=bad>breaks: {}</td>",
                esc(c.reason.as_deref().unwrap_or(""))
            )
        } else {
            "<td class=ok>holds</td>".into()
        };
        let _ = write!(h, "<tr><td>{}</td><td class=n>{}</td><td class=n>{}</td><td class=n>{}</td><td class=n>{}</td><td class=n>{}</td>{v}</tr>",
            esc(&c.name), num(c.steady_state_error_pct), num(c.overshoot_pct), num(c.settling_time_s.map(|x| x * 1e3)), num(c.hysteresis_pct), num(c.tracking_rms_um));
    }
    h + "</table>"
}

const NOTES: &[&str] = &[
    "Eq. 3 as printed has D̂(0) = 0.9215, not 1 as the text says; the instrument normalises it.",
    "Normalised Eq. 3 overshoots about 50 % on a step; Fig. 3(b) shows 35 %. The simulated plant moves Eq. 3's real pole to 1541 rad/s to show 35 %.",
    "Eq. 4 gives about a quarter of the creep stated for Fig. 3(c) (22.5 %, 6.3 µm); the simulated plant scales Eq. 4 by 4.39.",
    "The gabarit W = 1/(1 + (tr/3)s) with tr = 15 ms has a −3 dB bandwidth of 31.8 Hz; the paper states 113 Hz for Fig. 6(b). Both cannot hold; the instrument measures what W predicts.",
    "Eq. 6 compensates creep by regulating o = y − Ĉr·u: the modelled creep then stays in the physical output y. The instrument's default (`input`) cancels it before the inverse instead.",
    "The open-loop figures of the simulated `paper` plant were calibrated to the paper's stated values (Fig. 3): agreement there is by construction; the closed-loop rows are the test.",
];

/// The page.
pub fn render(r: &Report, figures: &[(String, String, Vec<u8>)]) -> String {
    let mut h = format!("<!doctype html><html lang=en><head><meta charset=utf-8><meta name=viewport content=\"width=device-width\"><title>{}</title><style>{CSS}</style></head><body><main>", esc(&r.title));
    let _ = write!(h, "<h1>{}</h1><p class=meta>piezo-lab {} · plant <code>{}</code> · {} · creep window {} s · every experiment through the instrument's own path (spec → program → tick loop → metrics)</p>",
        esc(&r.title), r.version, r.plant, r.generated_at, r.config.creep_s);
    h += &cards(r);
    h += "<h2>The paper's numbers: stated, predicted by its equations, measured</h2><p>Stated: what the paper's text and figures say. Predicted: what the paper's own equations (3, 4, 6, 13) give, computed in closed form by the instrument. Measured: on the simulated plant, by the same metric definitions. Each row's tolerance is stated; “differs” is flagged, not hidden.</p>";
    h += "<table><tr><th>quantity</th><th>unit</th><th>stated</th><th>predicted</th><th>measured</th><th>tolerance</th><th>predicted vs stated</th><th>measured vs stated</th><th>note</th></tr>";
    for x in &r.rows {
        h += &row(x);
    }
    h += "</table><h2>What is doubtful in the paper</h2><ul class=notes>";
    for n in NOTES {
        let _ = write!(h, "<li>{}</li>", esc(n));
    }
    h += "</ul><h2>Identification (open loop, 10 V, on the plant)</h2>";
    h += &identified(r);
    h += "<h2>Figures</h2>";
    for (name, svg, _) in figures {
        let _ = write!(h, "<figure id=\"{name}\"><img alt=\"{name}\" src=\"data:image/svg+xml;base64,{}\"><figcaption><code>{name}.svg</code> · <code>{name}.png</code></figcaption></figure>", base64(svg.as_bytes()));
    }
    h += "<h2>Controller comparison (not in the paper)</h2><p>Same plant, same experiments: 23 µm step (0.1 s), 0.1 Hz sine 2–22 µm, 23 µm step over the creep window. Open loop drives u = target / (φ̂(10 V)/10 V).</p>";
    h += &comparison(r);
    h += "<h2>Robustness (not in the paper)</h2><p>NR-IMC with the paper's models, unchanged, on plants perturbed from <code>paper</code>.</p>";
    h += &robustness(r);
    h + "</main></body></html>\n"
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_rfc4648_vectors() {
        for (i, o) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(i.as_bytes()), o);
        }
    }

    #[test]
    fn escapes_and_code_spans() {
        assert_eq!(esc("a < b & `c`"), "a &lt; b &amp; <code>c</code>");
    }

    #[test]
    fn numbers_never_show_nan() {
        assert_eq!(num(None), "—");
        assert_eq!(num(Some(0.9215)), "0.9215");
        assert_eq!(num(Some(113.0)), "113.0");
    }
}
