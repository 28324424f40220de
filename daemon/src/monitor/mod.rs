//! What a monitor knows of every bed ([`model`]) and how the terminal draws it ([`view`]),
//! without a terminal or a network, so a scripted stream of updates renders the same text every
//! time (the tests draw on ratatui's `TestBackend`); [`watch`] is the edge that feeds the model
//! from Zenoh, for `ptbd monitor` (`cli/monitor.rs`, the terminal) and `ptbd web` (`web/`).

pub mod model;
pub mod view;
pub mod watch;

pub use model::{BedView, Fleet, Missing, Shown, Update};
