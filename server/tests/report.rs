//! The paper reproduction end to end, reduced (30 s creep windows instead of 600 s, no
//! robustness study) to stay well under a minute: the files exist and parse, every row has
//! every field, and the creep ablation shows Eq. 6 (`output`) leaving more creep in the
//! physical output than `input`.

use piezo_lab::instrument::{Instrument, PlantUri};
use piezo_lab::report::{reproduce_with, ReportConfig};
use piezo_lab::spec::PlantName;
use serde_json::Value;
use std::cell::RefCell;

const IDS: [&str; 14] = [
    "dhat_dc_gain",
    "fig3a_amplitude_um",
    "fig3a_hysteresis_pct",
    "fig3b_overshoot_pct",
    "fig3c_creep_pct",
    "fig6a_settling_time_s",
    "fig6a_overshoot_pct",
    "fig6b_bandwidth_hz",
    "fig6b_peak_gain_db",
    "closed_hysteresis_pct",
    "closed_creep_pct",
    "ablation_creep_input_pct",
    "ablation_creep_output_pct",
    "ablation_creep_none_pct",
];

fn row<'a>(rows: &'a [Value], id: &str) -> &'a Value {
    rows.iter()
        .find(|r| r["id"] == id)
        .unwrap_or_else(|| panic!("row {id} missing"))
}

#[test]
fn reduced_reproduction_end_to_end() {
    let out = std::env::temp_dir().join(format!("piezo-lab-report-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let inst = Instrument::new(PlantUri::Sim(PlantName::Paper));
    let config = ReportConfig {
        creep_s: 30.0,
        threads: 2,
        robustness: false,
    };
    let seen = RefCell::new(vec![]);
    let progress = |f: f64, what: &str| seen.borrow_mut().push((f, what.to_string()));
    let report = reproduce_with(&inst, &out, &config, &progress).unwrap();
    // Progress is monotone from 0 to 1.
    let seen = seen.into_inner();
    assert!(seen.windows(2).all(|w| w[0].0 <= w[1].0 + 1e-12));
    assert_eq!(seen.first().unwrap().0, 0.0);
    assert_eq!(seen.last().unwrap().0, 1.0);

    for f in ["report.html", "report.md", "report.json"] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.starts_with("<!doctype html>") && html.ends_with("</html>\n"));
    // Self-contained: no external resource.
    assert!(!html.contains("src=\"http") && !html.contains("href=\"http"));
    assert!(html.contains("data:image/svg+xml;base64,"));
    for name in &report.figures {
        let svg = std::fs::read_to_string(out.join(format!("{name}.svg"))).unwrap();
        assert!(svg.contains("<svg"), "{name}.svg");
        let png = std::fs::read(out.join(format!("{name}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{name}.png");
    }
    for name in [
        "fig3a",
        "fig3b",
        "fig3c",
        "fig6a",
        "fig6b",
        "compare_step",
        "creep_ablation",
    ] {
        assert!(report.figures.iter().any(|f| f == name), "figure {name}");
    }

    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert!(!std::fs::read_to_string(out.join("report.json"))
        .unwrap()
        .contains("NaN"));
    let rows = json["rows"].as_array().unwrap();
    for id in IDS {
        let r = row(rows, id);
        for field in [
            "id",
            "quantity",
            "unit",
            "stated",
            "predicted",
            "measured",
            "agrees",
            "predicted_agrees",
            "note",
            "tolerance",
        ] {
            assert!(r.get(field).is_some(), "{id}.{field}");
        }
        // A flag exists exactly when both of its values do.
        assert_eq!(
            r["agrees"].is_null(),
            r["stated"].is_null() || r["measured"].is_null(),
            "{id}"
        );
        assert_eq!(
            r["predicted_agrees"].is_null(),
            r["stated"].is_null() || r["predicted"].is_null(),
            "{id}"
        );
    }
    let m = |id: &str| row(rows, id)["measured"].as_f64().unwrap();
    // The ablation: Eq. 6 keeps the modelled creep in y (a few % over 30 s), input removes it.
    let (input, output, none) = (
        m("ablation_creep_input_pct"),
        m("ablation_creep_output_pct"),
        m("ablation_creep_none_pct"),
    );
    assert!(output > input + 1.0, "output {output} vs input {input}");
    assert!(input < 0.5 && none < 0.5, "input {input}, none {none}");
    // Known disagreement: the paper's 113 Hz bandwidth is neither predicted nor measured.
    let bw = row(rows, "fig6b_bandwidth_hz");
    assert_eq!(bw["agrees"], false);
    assert_eq!(bw["predicted_agrees"], false);
    assert!((bw["measured"].as_f64().unwrap() - 31.8).abs() < 3.0);
    // Identification on a plant whose truth is known.
    let id = &json["identified"];
    let (f, t) = (
        id["resonance_hz"].as_f64().unwrap(),
        id["true_resonance_hz"].as_f64().unwrap(),
    );
    assert!((f - t).abs() / t < 0.01, "{f} vs {t}");
    assert!(id["pi_fit_rms_pct"].as_f64().unwrap() < 1.0);
    // The comparison has every controller.
    let ctl: Vec<&str> = json["comparison"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["controller"].as_str().unwrap())
        .collect();
    for c in ["open", "inverse", "imc", "pid", "nrimc"] {
        assert!(ctl.contains(&c), "{c}");
    }
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn robustness_study_has_twenty_cases_or_more() {
    assert!(piezo_lab::report::robustness::cases().len() >= 20);
}
