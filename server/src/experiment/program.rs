//! From a validated spec to a program: everything the tick loop needs, built and validated
//! off the realtime thread.

use crate::instrument::Instrument;
use crate::spec::{
    ControllerName, CreepName, Kind, LoopKind, ModelsName, PlantName, Spec, SpecError,
};
use piezo_control::controller::{Controller, CreepCompensation, Imc, ImcDesign, Pid, PidDesign};
use piezo_control::limits::Limiter;
use piezo_control::lti::TransferFunction;
use piezo_control::plant::PlantModel;
use piezo_control::presets;
use piezo_control::reference::{
    log_frequencies, plan_sweep, Reference, Shape, SweepPoint, SweepTiming,
};

/// The gain margin of the PID baseline's tuning rule (dB).
pub const PID_GAIN_MARGIN_DB: f64 = 10.0;
/// Residual transient allowed when a Bode point starts measuring (relative).
pub const BODE_SETTLE_TOLERANCE: f64 = 1e-3;

/// The models the controllers use: the paper's (normalised Eq. 3, Eq. 4, the preset PI) by
/// default, or a set identified on the plant ([`ControllerModels::identified`]).
#[derive(Debug, Clone)]
pub struct ControllerModels {
    /// D̂, normalised.
    pub dynamics: TransferFunction,
    /// The factor 1/D̂(0) applied to Eq. 3 as printed.
    pub dynamics_normalisation: f64,
    /// Ĉr (Eq. 4).
    pub creep: TransferFunction,
    /// P̂.
    pub hysteresis: piezo_control::hysteresis::PiModel,
    /// Linear gain of P̂ for the baselines without hysteresis compensation: the secant
    /// φ̂(10 V)/10 V of the loading curve at the identification amplitude (µm/V).
    pub linear_gain_um_per_v: f64,
}

impl ControllerModels {
    /// The paper's models.
    pub fn paper() -> Self {
        let (dynamics, dynamics_normalisation) = presets::dhat();
        let hysteresis = presets::pi_model();
        let linear_gain_um_per_v = hysteresis.loading_curve(10.0) / 10.0;
        Self {
            dynamics,
            dynamics_normalisation,
            creep: presets::crhat(),
            hysteresis,
            linear_gain_um_per_v,
        }
    }

    /// Models identified from data: D̂ (normalised here if it is not already; the factor
    /// applied is kept), Ĉr and P̂. P̂ must be invertible (first threshold 0) and D̂ must
    /// have a finite non-zero DC gain.
    pub fn identified(
        dynamics: &TransferFunction,
        creep: TransferFunction,
        hysteresis: piezo_control::hysteresis::PiModel,
    ) -> Result<Self, piezo_control::Error> {
        let (dynamics, dynamics_normalisation) = dynamics.normalised()?;
        hysteresis.inverse()?;
        let linear_gain_um_per_v = hysteresis.loading_curve(10.0) / 10.0;
        Ok(Self {
            dynamics,
            dynamics_normalisation,
            creep,
            hysteresis,
            linear_gain_um_per_v,
        })
    }
}

/// Everything one experiment needs to run.
#[derive(Debug, Clone)]
pub struct Program {
    /// The validated spec.
    pub spec: Spec,
    /// Loop rate (Hz).
    pub sample_rate_hz: f64,
    /// Ticks to run.
    pub ticks: u64,
    /// The step instant (step and creep).
    pub step_tick: Option<u64>,
    /// The sweep layout (bode).
    pub sweep: Option<Vec<SweepPoint>>,
    /// The reference generator.
    pub reference: Reference,
    /// The controller.
    pub controller: Controller,
    /// The output limiter.
    pub limiter: Limiter,
    /// The simulated plant's model, when the plant is simulated.
    pub plant: Option<PlantModel>,
    /// The models the controller used.
    pub models: ControllerModels,
}

fn internal(e: piezo_control::Error) -> SpecError {
    SpecError {
        field: "spec".into(),
        message: format!("cannot build the experiment: {e}"),
    }
}

impl Program {
    /// Build the program of a validated spec, with the models its `models` field selects:
    /// the paper's, or the instrument's identified set.
    pub fn build(spec: &Spec, inst: &Instrument) -> Result<Self, SpecError> {
        let models = match (spec.models, &inst.identified_models) {
            (ModelsName::Paper, _) => ControllerModels::paper(),
            (ModelsName::Identified, Some(m)) => (**m).clone(),
            (ModelsName::Identified, None) => {
                return Err(SpecError {
                    field: "models".into(),
                    message: "\"identified\": this instrument holds no identified model set".into(),
                })
            }
        };
        Self::build_with_models(spec, inst, models)
    }

    /// Build the program of a validated spec with the given controller models.
    pub fn build_with_models(
        spec: &Spec,
        inst: &Instrument,
        models: ControllerModels,
    ) -> Result<Self, SpecError> {
        let fs = inst.sample_rate_hz;
        let controller = build_controller(spec, &models, fs).map_err(internal)?;
        let (shape, ticks, step_tick, sweep) = layout(spec, &models, fs).map_err(internal)?;
        spec.check_duration(ticks as f64 / fs)?;
        let reference = Reference::new(spec.offset, spec.amplitude, shape, fs).map_err(internal)?;
        let limiter = Limiter::new(inst.limits, fs).map_err(internal)?;
        let plant = spec.plant.map(|p| match p {
            PlantName::Paper => presets::paper_plant(),
            PlantName::Nominal => presets::nominal_plant(),
        });
        Ok(Self {
            spec: spec.clone(),
            sample_rate_hz: fs,
            ticks,
            step_tick,
            sweep,
            reference,
            controller,
            limiter,
            plant,
            models,
        })
    }

    /// The same program on another simulated plant (robustness studies: a plant perturbed
    /// from a preset while the controller keeps its models). Everything else, the sweep
    /// layout included, is unchanged.
    pub fn with_plant(mut self, plant: PlantModel) -> Self {
        self.plant = Some(plant);
        self
    }

    /// Plant time the program covers (s).
    pub fn plant_time_s(&self) -> f64 {
        self.ticks as f64 / self.sample_rate_hz
    }
}

type Layout = (Shape, u64, Option<u64>, Option<Vec<SweepPoint>>);

fn layout(spec: &Spec, models: &ControllerModels, fs: f64) -> Result<Layout, piezo_control::Error> {
    Ok(match spec.kind {
        Kind::Step | Kind::Creep => {
            let d = spec.duration_s.expect("validated");
            // A short pre-step record so that y_0 is measured and the figure shows the step.
            let pre = (0.1 * d).min(0.01);
            let at = (pre * fs).round() as u64;
            let ticks = at + (d * fs).round() as u64;
            (Shape::Step { at_tick: at }, ticks, Some(at), None)
        }
        Kind::Sine => {
            let f = spec.frequency_hz.expect("validated");
            let ticks = (spec.cycles.expect("validated") as f64 * fs / f).round() as u64;
            (Shape::Sine { frequency_hz: f }, ticks, None, None)
        }
        Kind::Bode => {
            let freqs = log_frequencies(
                spec.f_start_hz.expect("validated"),
                spec.f_stop_hz.expect("validated"),
                spec.points.expect("validated") as usize,
            );
            let timing = SweepTiming::from_decay_rate(
                slowest_mode(spec, models, freqs[0])?,
                BODE_SETTLE_TOLERANCE,
            )?;
            let points = plan_sweep(&freqs, timing, fs);
            let ticks = points.last().map(|p| p.end_tick).unwrap_or(0);
            (
                Shape::Sweep {
                    points: points.clone(),
                    phases: vec![],
                },
                ticks,
                None,
                Some(points),
            )
        }
    })
}

/// The slowest decay rate (1/s) of the modes a sweep rings: D̂'s (the 780 Hz resonance,
/// ζ ≈ 0.005, whatever the loop: the plant and the internal model carry it), and in closed
/// loop those of W and κ. Creep poles, far below the first frequency, are excluded: their
/// drift is removed by the demodulator's linear detrend.
fn slowest_mode(
    spec: &Spec,
    models: &ControllerModels,
    f_start_hz: f64,
) -> Result<f64, piezo_control::Error> {
    let floor = 2.0 * std::f64::consts::PI * f_start_hz / 10.0;
    let mut tfs = vec![models.dynamics.clone()];
    if let Some(tr) = spec.tr_s {
        let design = imc_design(spec, models, 1.0);
        tfs.push(piezo_control::controller::gabarit(tr)?);
        tfs.push(design.kappa(tr)?.0);
    }
    tfs.iter()
        .filter_map(|t| t.slowest_decay_rate(floor))
        .min_by(f64::total_cmp)
        .ok_or(piezo_control::Error::Unrealisable(
            "no mode to derive the Bode settling from",
        ))
}

fn creep(c: Option<CreepName>) -> Option<CreepCompensation> {
    match c {
        Some(CreepName::Input) => Some(CreepCompensation::Input),
        Some(CreepName::Output) => Some(CreepCompensation::Output),
        _ => None,
    }
}

fn imc_design(spec: &Spec, m: &ControllerModels, fs: f64) -> ImcDesign {
    let full = spec.controller != Some(ControllerName::Imc);
    ImcDesign {
        tr_s: spec.tr_s,
        dynamics: m.dynamics.clone(),
        hysteresis: full.then(|| m.hysteresis.clone()),
        linear_gain_um_per_v: m.linear_gain_um_per_v,
        creep: creep(spec.creep_compensation).map(|s| (m.creep.clone(), s)),
        sample_rate_hz: fs,
        prewarp_hz: None,
    }
}

fn build_controller(
    spec: &Spec,
    m: &ControllerModels,
    fs: f64,
) -> Result<Controller, piezo_control::Error> {
    if spec.loop_kind == LoopKind::Open {
        return Ok(Controller::Open);
    }
    Ok(
        match spec.controller.expect("closed loop has a controller") {
            ControllerName::Pid => Controller::Pid(Pid::new(&PidDesign {
                dynamics: m.dynamics.clone(),
                linear_gain_um_per_v: m.linear_gain_um_per_v,
                gain_margin_db: PID_GAIN_MARGIN_DB,
                sample_rate_hz: fs,
            })?),
            _ => Controller::Imc(Box::new(Imc::new(&imc_design(spec, m, fs))?)),
        },
    )
}
