//! The table of the report: one row per quantity, what the paper states, what its own
//! equations predict, what the instrument measures, and whether they agree within a
//! tolerance stated per row. Values that do not exist are None (null in JSON, never NaN).

use serde::Serialize;

/// How close a value must be to the stated one to agree.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Tolerance {
    /// `|value − stated| ≤ abs`.
    Absolute {
        /// In the row's unit.
        abs: f64,
    },
    /// `|value − stated| ≤ rel · |stated|`.
    Relative {
        /// A fraction (0.15 = 15 %).
        rel: f64,
    },
    /// `value ≤ stated` (the paper states a bound, e.g. "hysteresis < 1 %").
    AtMost,
}

impl Tolerance {
    /// Does `value` agree with `stated`? None when either is missing or not finite.
    pub fn agrees(self, stated: Option<f64>, value: Option<f64>) -> Option<bool> {
        let (s, v) = (
            stated.filter(|x| x.is_finite())?,
            value.filter(|x| x.is_finite())?,
        );
        Some(match self {
            Self::Absolute { abs } => (v - s).abs() <= abs,
            Self::Relative { rel } => (v - s).abs() <= rel * s.abs(),
            Self::AtMost => v <= s,
        })
    }

    /// The tolerance in words, in the row's unit.
    pub fn describe(self, unit: &str) -> String {
        match self {
            Self::Absolute { abs } => format!("±{abs} {unit}"),
            Self::Relative { rel } => format!("±{} %", rel * 100.0),
            Self::AtMost => "at most the stated value".into(),
        }
    }
}

/// One row of the table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    /// Stable identifier (e.g. `fig3b_overshoot_pct`).
    pub id: String,
    /// What is measured, in words.
    pub quantity: String,
    /// Unit of `stated`, `predicted`, `measured`.
    pub unit: String,
    /// Where the paper states it.
    pub source: String,
    /// Stated by the paper.
    pub stated: Option<f64>,
    /// Predicted by the paper's own equations (computed by the instrument).
    pub predicted: Option<f64>,
    /// Measured on the instrument.
    pub measured: Option<f64>,
    /// The agreement rule.
    pub tolerance: Tolerance,
    /// `tolerance` in words.
    pub tolerance_text: String,
    /// measured vs stated.
    pub agrees: Option<bool>,
    /// predicted vs stated.
    pub predicted_agrees: Option<bool>,
    /// Why they differ, how the value was obtained, or what to read into an agreement.
    pub note: Option<String>,
}

/// The fields a row is made of, before the flags are computed.
#[derive(Debug, Clone)]
pub struct RowSpec<'a> {
    pub id: &'a str,
    pub quantity: &'a str,
    pub unit: &'a str,
    pub source: &'a str,
    pub stated: Option<f64>,
    pub predicted: Option<f64>,
    pub measured: Option<f64>,
    pub tolerance: Tolerance,
    /// Said whatever the flags are.
    pub note: Option<&'a str>,
}

fn finite(v: Option<f64>) -> Option<f64> {
    v.filter(|x| x.is_finite())
}

impl Row {
    /// Compute the flags and complete the note with the disagreements found.
    pub fn new(s: RowSpec<'_>) -> Self {
        let (stated, predicted, measured) =
            (finite(s.stated), finite(s.predicted), finite(s.measured));
        let agrees = s.tolerance.agrees(stated, measured);
        let predicted_agrees = s.tolerance.agrees(stated, predicted);
        let mut note: Vec<String> = s.note.map(String::from).into_iter().collect();
        if predicted_agrees == Some(false) {
            note.push("predicted ≠ stated".into());
        }
        if agrees == Some(false) {
            note.push("measured ≠ stated".into());
        }
        Self {
            id: s.id.into(),
            quantity: s.quantity.into(),
            unit: s.unit.into(),
            source: s.source.into(),
            stated,
            predicted,
            measured,
            tolerance: s.tolerance,
            tolerance_text: s.tolerance.describe(s.unit),
            agrees,
            predicted_agrees,
            note: (!note.is_empty()).then(|| note.join("; ")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(
        stated: Option<f64>,
        predicted: Option<f64>,
        measured: Option<f64>,
        t: Tolerance,
    ) -> Row {
        Row::new(RowSpec {
            id: "x",
            quantity: "q",
            unit: "Hz",
            source: "s",
            stated,
            predicted,
            measured,
            tolerance: t,
            note: None,
        })
    }

    #[test]
    fn absolute_relative_and_bound_rules() {
        let a = Tolerance::Absolute { abs: 1.0 };
        assert_eq!(a.agrees(Some(28.0), Some(28.9)), Some(true));
        assert_eq!(a.agrees(Some(28.0), Some(29.1)), Some(false));
        assert_eq!(a.agrees(Some(28.0), Some(27.1)), Some(true));
        let r = Tolerance::Relative { rel: 0.15 };
        assert_eq!(r.agrees(Some(113.0), Some(31.8)), Some(false));
        assert_eq!(r.agrees(Some(113.0), Some(128.0)), Some(true));
        assert_eq!(r.agrees(Some(113.0), Some(130.0)), Some(false));
        assert_eq!(Tolerance::AtMost.agrees(Some(1.0), Some(0.4)), Some(true));
        assert_eq!(Tolerance::AtMost.agrees(Some(1.0), Some(1.2)), Some(false));
    }

    #[test]
    fn missing_or_non_finite_values_give_no_flag_and_null() {
        let r = spec(
            Some(1.0),
            Some(f64::NAN),
            None,
            Tolerance::Absolute { abs: 0.1 },
        );
        assert_eq!((r.agrees, r.predicted_agrees), (None, None));
        assert_eq!(r.predicted, None);
        let json = serde_json::to_value(&r).unwrap();
        assert!(json["predicted"].is_null() && json["measured"].is_null());
        let r = spec(None, Some(2.0), Some(2.0), Tolerance::AtMost);
        assert_eq!((r.agrees, r.predicted_agrees), (None, None));
    }

    #[test]
    fn disagreements_are_written_in_the_note() {
        let r = spec(
            Some(113.0),
            Some(31.8),
            Some(31.9),
            Tolerance::Relative { rel: 0.15 },
        );
        assert_eq!((r.agrees, r.predicted_agrees), (Some(false), Some(false)));
        let n = r.note.unwrap();
        assert!(
            n.contains("predicted ≠ stated") && n.contains("measured ≠ stated"),
            "{n}"
        );
        let ok = spec(
            Some(0.0),
            Some(0.0),
            Some(0.3),
            Tolerance::Absolute { abs: 0.5 },
        );
        assert_eq!(ok.note, None);
    }
}
