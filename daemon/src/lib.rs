//! ptbd: the gtr No. 4 Annex 10 powertrain-method test-bed controller — the edges around the
//! pure core [`ptbd_core`] (vehicle, schedules, chassis, drivers, evaluation, the control step,
//! the real-time loop's policies).
//!
//! Everything here touches sockets, threads or the clock; configurations are parsed by
//! `ptbd_config` (with what only Zenoh can check of them in [`zenoh_checks`]), recordings are
//! written and read by `ptbd_record`, summaries, reports, exports and replay are `ptbd_report`.
//! [`link`] reaches the bed (in process with feature `sim`, or over Zenoh in lock-step),
//! [`runner`] drives a lock-step run to its end, [`realtime`] runs the loop on its own thread
//! against a live bed, [`cycle`] is the one path of a cycle (recorder, loop, finish, the core's
//! outcome, summary, report), [`procedure`] a test of one or more cycles, [`rated_power`] runs
//! the rated-power procedure (report ch. 7), [`serve`] is the daemon as a lab service
//! (`ptbd serve`), [`live`] its live view in Foxglove, [`integrity`] a run's manifest,
//! signature and verification, [`access`] the lab's Zenoh credentials, [`monitor`] what
//! `ptbd monitor` and [`web`] (`ptbd web`) show of every daemon.

pub mod access;
pub mod cycle;
pub mod integrity;
pub mod link;
pub mod live;
pub mod logs;
pub mod monitor;
pub mod procedure;
pub mod rated_power;
pub mod realtime;
pub mod runner;
pub mod serve;
pub mod stop;
pub mod web;
pub mod zenoh_checks;
