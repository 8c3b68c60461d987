//! The web instrument: `piezo-lab serve`. REST per API.md, WebSocket telemetry, the
//! embedded panel, the token, and the task that persists what the executor reports.

pub mod app;
pub mod assets;
pub mod auth;
pub mod control;
pub mod error;
pub mod experiments;
pub mod openapi;
pub mod progress;
pub mod recorder;
pub mod reports;
pub mod serve;
pub mod telemetry;
