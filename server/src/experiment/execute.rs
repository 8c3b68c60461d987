//! The one path every experiment takes, from the CLI's `run` and the REST API:
//! parse → validate → build → run on the realtime worker (either pace) → analyse → result.

use super::{ExperimentResult, Program, Recording};
use crate::exec::{Executor, ExperimentEvent};
use crate::instrument::Instrument;
use crate::rt::{RtConfig, RtExecutor};
use crate::spec::{self, Pace, SpecError};
use std::sync::Arc;

/// Why an experiment did not produce a result.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The spec was refused before anything moved.
    #[error("invalid spec: {0}")]
    Spec(#[from] SpecError),
    /// Something failed while running or analysing.
    #[error("{0}")]
    Failed(String),
}

/// Parse, validate and build the program of a JSON spec.
pub fn prepare(spec_json: &str, inst: &Instrument) -> Result<Program, SpecError> {
    let raw = spec::parse(spec_json)?;
    let spec = raw.validate(inst)?;
    Program::build(&spec, inst)
}

/// Run a prepared program to its result and recording, through a realtime worker of its
/// own: fast pace on a simulated plant, realtime pace (the default realtime configuration)
/// when the spec asks or the plant is hardware.
pub fn execute(
    program: Program,
    inst: &Instrument,
) -> Result<(ExperimentResult, Recording), RunError> {
    let cfg = if program.spec.pace == Pace::Realtime || inst.is_hardware() {
        RtConfig::realtime()
    } else {
        RtConfig::fast()
    };
    execute_with(program, inst, cfg)
}

/// [`execute`] with a given worker configuration.
pub fn execute_with(
    program: Program,
    inst: &Instrument,
    cfg: RtConfig,
) -> Result<(ExperimentResult, Recording), RunError> {
    let exec = RtExecutor::start(inst.clone(), cfg).map_err(RunError::Failed)?;
    let mut events = exec.events();
    let id = uuid::Uuid::new_v4().to_string();
    exec.submit(id.clone(), program)
        .map_err(|e| RunError::Failed(e.to_string()))?;
    let out = loop {
        match events.blocking_recv() {
            Ok(ExperimentEvent::Finished {
                id: got,
                result,
                recording,
            }) if got == id => {
                let rec = Arc::try_unwrap(recording).unwrap_or_else(|a| (*a).clone());
                break Ok((*result, rec));
            }
            Ok(ExperimentEvent::Ended {
                id: got, result, ..
            }) if got == id => {
                break Err(RunError::Failed(result.error.unwrap_or_else(|| {
                    format!("the experiment ended {:?}", result.state)
                })));
            }
            Ok(_) | Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => {}
            Err(tokio::sync::broadcast::error::RecvError::Closed) => {
                break Err(RunError::Failed("the executor stopped".into()));
            }
        }
    };
    exec.shutdown();
    out
}
