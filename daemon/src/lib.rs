//! ptbd: the gtr No. 4 Annex 10 powertrain-method test-bed controller.
//!
//! The crate has a pure core and thin edges.
//!
//! **Core** (no I/O, no clock, no threads; inputs + `dt` -> outputs, deterministic):
//! [`vehicle`] (generic vehicle, eq. 1-6), [`schedule`] (target speed and gradient; official
//! table, traces, Minicycle method), [`reference`] (reference WHTC), [`cycle_work`] (work of a
//! schedule, eq. 7-8), [`chassis`] (road load, final drive, brake, set-point), [`driver`]
//! (look-ahead, PID and replay drivers), [`evaluation`] (work, eq. 10, tolerance, regression),
//! [`comparison`] (component work and regressions against a reference run, shifts excluded),
//! [`ideal`] (an ideal powertrain for tests and benchmarks).
//!
//! **Edges** (files, network, wall clock): [`catalog`] resolves schedule names and files,
//! [`config`] parses run configurations, [`link`] reaches the bed (in process or over Zenoh),
//! [`runner`] drives a run to its end, [`realtime`] runs the loop on its own thread at a fixed
//! rate against a live bed, [`summary`] is its result.

pub mod catalog;
pub mod chassis;
pub mod comparison;
pub mod config;
pub mod controller;
pub mod cycle_work;
pub mod driver;
pub mod evaluation;
pub mod ideal;
pub mod link;
pub mod realtime;
pub mod record;
pub mod reference;
pub mod runner;
pub mod schedule;
pub mod summary;
pub mod units;
pub mod vehicle;
