//! UDP hardware-in-the-loop (docs/HARDWARE.md): the wire [`protocol`], the host-side
//! [`driver`] (a [`super::Backend`]) and the simulated [`target`] behind it.

pub mod driver;
pub mod protocol;
pub mod target;
