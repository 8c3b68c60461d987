//! `piezo-control`: the mathematics of piezo-lab, and nothing else.
//!
//! **Architecture invariant:** this crate performs no I/O, spawns no threads, reads no clock
//! and knows nothing about JSON, tokio or the server. Every `step`/`compute`/`at` method is
//! allocation-free and infallible; everything it needs is validated and allocated by a
//! constructor. Results are deterministic for the same inputs and seed.

pub mod controller;
pub mod error;
pub mod hysteresis;
pub mod ident;
pub mod limits;
pub mod lti;
pub mod metrics;
pub mod plant;
pub mod presets;
pub mod reference;

pub use error::Error;
