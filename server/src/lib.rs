//! `piezo-lab`: the instrument. Experiments (spec → program → run → metrics → result),
//! figures, and (to come) the realtime worker, hardware backends and the web server.

pub mod exec;
pub mod experiment;
pub mod figure;
pub mod instrument;
pub mod report;
pub mod rt;
pub mod spec;
pub mod store;
pub mod web;
