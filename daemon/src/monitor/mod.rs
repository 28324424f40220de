//! `ptbd monitor`'s pure part: what it knows of every bed ([`model`]) and how it draws it
//! ([`view`]), without a terminal or a network, so a scripted stream of updates renders the same
//! text every time (the tests draw on ratatui's `TestBackend`). The terminal and the Zenoh
//! subscriptions are in `cli/monitor.rs`.

pub mod model;
pub mod view;

pub use model::{BedView, Fleet, Update};
