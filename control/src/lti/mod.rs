//! Linear time-invariant systems: continuous transfer functions in coefficient and
//! zero-pole-gain form, their Tustin discretisation and a numerically sound realisation
//! as a cascade of first- and second-order sections.

mod realise;
mod tf;
mod zoh;

pub use nalgebra::Complex;
pub use realise::{Discretisation, Filter};
pub use tf::{Mode, TfSummary, TransferFunction};
pub use zoh::ZohModal;
