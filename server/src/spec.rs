//! The experiment spec of API.md: parsed strictly (unknown fields refused), every field
//! validated, defaults resolved, before anything moves.

use crate::instrument::Instrument;
use serde::{Deserialize, Serialize};

/// Experiment kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    /// Step response.
    Step,
    /// Sinusoid (hysteresis loop, tracking).
    Sine,
    /// Stepped-sine frequency response.
    Bode,
    /// Long step (creep).
    Creep,
}

/// Open or closed loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LoopKind {
    /// `u = amplitude·r(t) + offset` in volts.
    Open,
    /// A controller tracks the reference in µm.
    Closed,
}

/// The closed-loop controller names of API.md.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ControllerName {
    /// The paper's NR-IMC.
    Nrimc,
    /// IMC without compensation.
    Imc,
    /// Inverse feedforward.
    Inverse,
    /// PID baseline.
    Pid,
}

/// API.md's `creep_compensation`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CreepName {
    /// Cancel creep at the input.
    Input,
    /// Eq. 6 literally.
    Output,
    /// No compensation.
    None,
}

/// Simulated plant presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlantName {
    /// Calibrated to the paper's stated figures.
    Paper,
    /// Exactly the controller's models.
    Nominal,
}

/// Which models the controllers use (extension of API.md's spec: `"models"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelsName {
    /// The paper's models: normalised Eq. 3, Eq. 4 and the preset PI (the default).
    #[default]
    Paper,
    /// The model set identified on this instrument's plant (`piezo-lab reproduce`, or the
    /// identification experiments); refused when the instrument holds none.
    Identified,
}

/// Fast (as fast as the CPU allows, sim only) or realtime pacing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Pace {
    /// Plant time runs as fast as the CPU allows.
    Fast,
    /// One tick per sample period of wall time.
    Realtime,
}

/// The spec as sent (API.md "Experiment spec").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawSpec {
    pub kind: Kind,
    #[serde(rename = "loop")]
    pub loop_kind: LoopKind,
    pub controller: Option<ControllerName>,
    pub creep_compensation: Option<CreepName>,
    pub plant: Option<PlantName>,
    pub pace: Option<Pace>,
    pub amplitude: Option<f64>,
    pub offset: Option<f64>,
    pub duration_s: Option<f64>,
    pub frequency_hz: Option<f64>,
    pub cycles: Option<u32>,
    pub f_start_hz: Option<f64>,
    pub f_stop_hz: Option<f64>,
    pub points: Option<u32>,
    pub tr_s: Option<f64>,
    /// Extension: the seed of the simulated sensor noise (default 1).
    pub seed: Option<u64>,
    /// Extension: the controller's models, `"paper"` (default) or `"identified"`.
    pub models: Option<ModelsName>,
}

/// A spec with every default resolved and every range checked.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Spec {
    pub kind: Kind,
    #[serde(rename = "loop")]
    pub loop_kind: LoopKind,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub controller: Option<ControllerName>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub creep_compensation: Option<CreepName>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plant: Option<PlantName>,
    pub pace: Pace,
    pub amplitude: f64,
    pub offset: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub duration_s: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frequency_hz: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cycles: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub f_start_hz: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub f_stop_hz: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub points: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tr_s: Option<f64>,
    pub seed: u64,
    /// The controller's models (open loop: recorded, unused).
    pub models: ModelsName,
}

/// A spec that is refused: the field and what is wrong with it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct SpecError {
    /// The offending field (dotted path), or "spec" for the document as a whole.
    pub field: String,
    /// What is wrong.
    pub message: String,
}

fn err(field: &str, message: impl Into<String>) -> SpecError {
    SpecError {
        field: field.to_string(),
        message: message.into(),
    }
}

/// Longest experiment accepted, in plant time (API.md: 1 hour).
pub const MAX_PLANT_TIME_S: f64 = 3600.0;
/// Most Bode points accepted.
pub const MAX_BODE_POINTS: u32 = 400;
/// Default step window (s).
pub const DEFAULT_STEP_S: f64 = 0.1;
/// Default creep window (s): 10 minutes.
pub const DEFAULT_CREEP_S: f64 = 600.0;

/// Parse JSON text into a raw spec; the error names the field (path) that failed.
pub fn parse(text: &str) -> Result<RawSpec, SpecError> {
    let de = &mut serde_json::Deserializer::from_str(text);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner().to_string();
        // serde names unknown fields in its message; the path is then the parent (".").
        let field = match inner.strip_prefix("unknown field `") {
            Some(rest) => rest.split('`').next().unwrap_or("spec").to_string(),
            None if path == "." || path.is_empty() => {
                missing_field(&inner).unwrap_or("spec").to_string()
            }
            None => path,
        };
        err(&field, inner)
    })
}

fn missing_field(msg: &str) -> Option<&str> {
    msg.strip_prefix("missing field `")?.split('`').next()
}

fn finite_opt(v: Option<f64>, name: &str) -> Result<Option<f64>, SpecError> {
    match v {
        Some(x) if !x.is_finite() => Err(err(name, "must be a finite number")),
        _ => Ok(v),
    }
}

fn positive_opt(v: Option<f64>, name: &str) -> Result<Option<f64>, SpecError> {
    match finite_opt(v, name)? {
        Some(x) if x <= 0.0 => Err(err(name, format!("must be > 0, got {x}"))),
        v => Ok(v),
    }
}

fn only_for(v: bool, name: &str, wanted: &str) -> Result<(), SpecError> {
    if v {
        Err(err(name, format!("does not apply here: only for {wanted}")))
    } else {
        Ok(())
    }
}

impl RawSpec {
    /// Resolve defaults and check every range against the instrument.
    pub fn validate(&self, inst: &Instrument) -> Result<Spec, SpecError> {
        let closed = self.loop_kind == LoopKind::Closed;
        only_for(
            !closed && self.controller.is_some(),
            "controller",
            "closed loop",
        )?;
        let controller = closed.then(|| self.controller.unwrap_or(ControllerName::Nrimc));
        let uses_imc = matches!(
            controller,
            Some(ControllerName::Nrimc | ControllerName::Imc)
        );
        only_for(
            !uses_imc && self.tr_s.is_some(),
            "tr_s",
            "the nrimc and imc controllers",
        )?;
        let creep = self.creep_for(controller)?;
        let (plant, pace) = self.plant_and_pace(inst)?;
        let amplitude = finite_opt(self.amplitude, "amplitude")?
            .ok_or_else(|| err("amplitude", "is required"))?;
        let offset = finite_opt(self.offset, "offset")?.unwrap_or(0.0);
        self.check_range(inst, closed, amplitude, offset)?;
        let tr_s = positive_opt(self.tr_s, "tr_s")?;
        if let Some(tr) = tr_s {
            let ts = 1.0 / inst.sample_rate_hz;
            if !(10.0 * ts..=10.0).contains(&tr) {
                return Err(err(
                    "tr_s",
                    format!(
                        "must lie between {} s (10 samples) and 10 s, got {tr}",
                        10.0 * ts
                    ),
                ));
            }
        }
        let mut spec = Spec {
            kind: self.kind,
            loop_kind: self.loop_kind,
            controller,
            creep_compensation: creep,
            plant,
            pace,
            amplitude,
            offset,
            duration_s: None,
            frequency_hz: None,
            cycles: None,
            f_start_hz: None,
            f_stop_hz: None,
            points: None,
            tr_s: uses_imc.then(|| tr_s.unwrap_or(inst.tr_s)),
            seed: self.seed.unwrap_or(1),
            models: self.models_for(inst)?,
        };
        self.kind_fields(inst, &mut spec)?;
        Ok(spec)
    }

    fn models_for(&self, inst: &Instrument) -> Result<ModelsName, SpecError> {
        let m = self.models.unwrap_or_default();
        if m == ModelsName::Identified && inst.identified_models.is_none() {
            return Err(err(
                "models",
                "\"identified\": this instrument holds no identified model set yet (run the identification first, e.g. `piezo-lab reproduce`)",
            ));
        }
        Ok(m)
    }

    fn creep_for(
        &self,
        controller: Option<ControllerName>,
    ) -> Result<Option<CreepName>, SpecError> {
        match controller {
            Some(ControllerName::Nrimc) => Ok(Some(self.creep_compensation.unwrap_or(CreepName::Input))),
            Some(ControllerName::Inverse) => match self.creep_compensation.unwrap_or(CreepName::Input) {
                CreepName::Output => Err(err(
                    "creep_compensation",
                    "\"output\" needs feedback; the inverse controller is feedforward only (use \"input\" or \"none\")",
                )),
                c => Ok(Some(c)),
            },
            _ => {
                only_for(self.creep_compensation.is_some(), "creep_compensation", "the nrimc and inverse controllers")?;
                Ok(None)
            }
        }
    }

    fn plant_and_pace(&self, inst: &Instrument) -> Result<(Option<PlantName>, Pace), SpecError> {
        if inst.is_hardware() {
            only_for(
                self.plant.is_some(),
                "plant",
                "simulated plants (this instrument drives hardware)",
            )?;
            if self.pace == Some(Pace::Fast) {
                return Err(err(
                    "pace",
                    "\"fast\" is for simulated plants only; hardware always runs in realtime",
                ));
            }
            return Ok((None, Pace::Realtime));
        }
        Ok((
            Some(self.plant.unwrap_or(inst.default_plant)),
            self.pace.unwrap_or(Pace::Fast),
        ))
    }

    fn check_range(
        &self,
        inst: &Instrument,
        closed: bool,
        amplitude: f64,
        offset: f64,
    ) -> Result<(), SpecError> {
        let peak = offset.abs() + amplitude.abs();
        if closed {
            let lim = inst.displacement_limit_um;
            if peak > lim {
                return Err(err("amplitude", format!("|offset| + |amplitude| = {peak} µm exceeds the displacement limit ±{lim} µm")));
            }
        } else {
            let (lo, hi) = (inst.limits.min_v, inst.limits.max_v);
            let (a, b) = (offset - amplitude.abs(), offset + amplitude.abs());
            if a < lo || b > hi {
                return Err(err("amplitude", format!("the output would span {a} V to {b} V, beyond the output limits {lo} V to {hi} V")));
            }
        }
        Ok(())
    }

    fn kind_fields(&self, inst: &Instrument, spec: &mut Spec) -> Result<(), SpecError> {
        let step_like = matches!(self.kind, Kind::Step | Kind::Creep);
        only_for(
            !step_like && self.duration_s.is_some(),
            "duration_s",
            "step and creep",
        )?;
        only_for(
            self.kind != Kind::Sine && self.frequency_hz.is_some(),
            "frequency_hz",
            "sine",
        )?;
        only_for(
            self.kind != Kind::Sine && self.cycles.is_some(),
            "cycles",
            "sine",
        )?;
        let not_bode = self.kind != Kind::Bode;
        only_for(not_bode && self.f_start_hz.is_some(), "f_start_hz", "bode")?;
        only_for(not_bode && self.f_stop_hz.is_some(), "f_stop_hz", "bode")?;
        only_for(not_bode && self.points.is_some(), "points", "bode")?;
        let f_max = inst.sample_rate_hz / 10.0;
        let check_f = |name: &str, f: f64| {
            if f > f_max {
                Err(err(name, format!("{f} Hz is above fs/10 = {f_max} Hz")))
            } else {
                Ok(f)
            }
        };
        match self.kind {
            Kind::Step | Kind::Creep => {
                let d = positive_opt(self.duration_s, "duration_s")?;
                let d = d.unwrap_or(if self.kind == Kind::Step {
                    DEFAULT_STEP_S
                } else {
                    DEFAULT_CREEP_S
                });
                if self.kind == Kind::Creep && d < 1.0 {
                    return Err(err("duration_s", format!("a creep experiment needs at least 1 s (creep is measured from 0.5 s), got {d}")));
                }
                spec.duration_s = Some(d);
            }
            Kind::Sine => {
                let f = positive_opt(self.frequency_hz, "frequency_hz")?
                    .ok_or_else(|| err("frequency_hz", "is required"))?;
                spec.frequency_hz = Some(check_f("frequency_hz", f)?);
                let c = self.cycles.unwrap_or(2);
                if c == 0 {
                    return Err(err("cycles", "must be at least 1"));
                }
                spec.cycles = Some(c);
            }
            Kind::Bode => {
                let a = positive_opt(self.f_start_hz, "f_start_hz")?.unwrap_or(1.0);
                let b = check_f(
                    "f_stop_hz",
                    positive_opt(self.f_stop_hz, "f_stop_hz")?.unwrap_or(2000.0),
                )?;
                if a >= b {
                    return Err(err(
                        "f_start_hz",
                        format!("must be below f_stop_hz ({a} >= {b})"),
                    ));
                }
                let n = self.points.unwrap_or(40);
                if !(2..=MAX_BODE_POINTS).contains(&n) {
                    return Err(err(
                        "points",
                        format!("must be between 2 and {MAX_BODE_POINTS}, got {n}"),
                    ));
                }
                if self.amplitude == Some(0.0) {
                    return Err(err(
                        "amplitude",
                        "a frequency response needs a non-zero amplitude",
                    ));
                }
                spec.f_start_hz = Some(a);
                spec.f_stop_hz = Some(b);
                spec.points = Some(n);
            }
        }
        Ok(())
    }
}

impl Spec {
    /// Check the total plant time (needs the program's layout, so done after planning); the
    /// error names the field that sets the length.
    pub fn check_duration(&self, plant_time_s: f64) -> Result<(), SpecError> {
        if plant_time_s > MAX_PLANT_TIME_S {
            let field = match self.kind {
                Kind::Step | Kind::Creep => "duration_s",
                Kind::Sine => "cycles",
                Kind::Bode => "points",
            };
            return Err(err(field, format!("the experiment would take {plant_time_s:.1} s of plant time, more than the {MAX_PLANT_TIME_S} s allowed")));
        }
        Ok(())
    }
}
