//! The one path every experiment takes, from the CLI's `run` and (later) the REST API:
//! parse → validate → build → run → analyse → result.

use super::analyse::analyse;
use super::models::models;
use super::run::run_fast;
use super::{ExperimentResult, Program, Recording};
use crate::instrument::Instrument;
use crate::spec::{self, Pace, SpecError};
use std::time::Instant;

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

/// Run a prepared program to its result and recording.
pub fn execute(
    mut program: Program,
    inst: &Instrument,
) -> Result<(ExperimentResult, Recording), RunError> {
    if program.spec.pace == Pace::Realtime || inst.is_hardware() {
        return Err(RunError::Failed(
            "realtime pace is not available yet: run with \"pace\": \"fast\" on a simulated plant"
                .into(),
        ));
    }
    let started = Instant::now();
    let rec = run_fast(&mut program).map_err(|e| RunError::Failed(e.to_string()))?;
    let analysis =
        analyse(&program, &rec).map_err(|e| RunError::Failed(format!("analysis failed: {e}")))?;
    let mut result = ExperimentResult::done(
        uuid::Uuid::new_v4().to_string(),
        program.spec.clone(),
        analysis,
        rec.len() as u64,
        program.plant_time_s(),
    );
    result.wall_time_s = started.elapsed().as_secs_f64();
    result.models = models(&program, inst);
    Ok((result, rec))
}
