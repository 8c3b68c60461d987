//! The instrument's configuration: sample rate, output and displacement limits, the plant
//! it drives, and the models its controllers use.

use crate::experiment::program::ControllerModels;
use crate::spec::PlantName;
use piezo_control::limits::OutputLimits;
use piezo_control::presets;
use std::sync::Arc;

/// Where the instrument's plant is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PlantUri {
    /// The in-process simulator with a preset (`sim:paper`, `sim:nominal`).
    Sim(PlantName),
    /// A UDP hardware-in-the-loop target (`udp://HOST:PORT[?timeout_ms=N]`; what follows
    /// `udp://`, as given: see `rt::udp::driver::UdpTarget`).
    Udp(String),
}

impl PlantUri {
    /// Parse `sim:paper`, `sim:nominal` or `udp://HOST:PORT[?timeout_ms=N]`.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "sim:paper" => Ok(Self::Sim(PlantName::Paper)),
            "sim:nominal" => Ok(Self::Sim(PlantName::Nominal)),
            _ => match s.strip_prefix("udp://") {
                Some(rest) => {
                    crate::rt::udp::driver::UdpTarget::parse(rest)?;
                    Ok(Self::Udp(rest.to_string()))
                }
                _ => Err(format!(
                    "unknown plant {s:?}: expected sim:paper, sim:nominal or udp://HOST:PORT[?timeout_ms=N]"
                )),
            },
        }
    }
}

impl std::fmt::Display for PlantUri {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Sim(PlantName::Paper) => write!(f, "sim:paper"),
            Self::Sim(PlantName::Nominal) => write!(f, "sim:nominal"),
            Self::Udp(a) => write!(f, "udp://{a}"),
        }
    }
}

/// The instrument's fixed settings.
#[derive(Debug, Clone)]
pub struct Instrument {
    /// The plant.
    pub plant: PlantUri,
    /// Preset used when a spec names none (sim only).
    pub default_plant: PlantName,
    /// Loop rate (Hz).
    pub sample_rate_hz: f64,
    /// Output limits enforced after the controller.
    pub limits: OutputLimits,
    /// Closed-loop references must stay within ±this (µm).
    pub displacement_limit_um: f64,
    /// Default gabarit settling time (s): the paper's 15 ms.
    pub tr_s: f64,
    /// The model set identified on this plant, selected by a spec's `"models":
    /// "identified"`; None until an identification has run.
    pub identified_models: Option<Arc<ControllerModels>>,
}

impl Instrument {
    /// The default instrument on a plant.
    pub fn new(plant: PlantUri) -> Self {
        let default_plant = match &plant {
            PlantUri::Sim(p) => *p,
            PlantUri::Udp(_) => PlantName::Paper,
        };
        Self {
            plant,
            default_plant,
            sample_rate_hz: 20_000.0,
            limits: OutputLimits {
                min_v: presets::OUTPUT_MIN_V,
                max_v: presets::OUTPUT_MAX_V,
                // 10 V per 50 µs tick: an open-loop 10 V step (Fig. 3(b)) passes in one tick.
                max_slew_v_per_s: 2e5,
                safe_v: 0.0,
            },
            displacement_limit_um: 40.0,
            tr_s: 0.015,
            identified_models: None,
        }
    }

    /// The same instrument, its controllers able to use `models` (`"models": "identified"`).
    pub fn with_identified_models(mut self, models: ControllerModels) -> Self {
        self.identified_models = Some(Arc::new(models));
        self
    }

    /// Does this instrument drive hardware (not the in-process simulator)?
    pub fn is_hardware(&self) -> bool {
        !matches!(self.plant, PlantUri::Sim(_))
    }
}
