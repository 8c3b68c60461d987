//! Rate-independent hysteresis: the play operator, the Prandtl-Ishlinskii operator (Eq. 2)
//! and its exact analytic inverse (Eq. 5).

mod compensator;
mod pi;
mod play;

pub use compensator::Compensator;
pub use pi::{PiFamily, PiModel, PiOperator};
pub use play::play;
