//! ptbd-report: what ptbd makes of a run and its recording, without Zenoh or an async runtime.
//!
//! [`summary`] is a run's result (`summary.json`) and how it is computed from a run's state;
//! [`report`] recomputes it from a recording alone — the same evaluation code over the recorded
//! steps, never the daemon's memory — into `report.json` and the self-contained page
//! [`html`] draws (plotters SVG, no scripts), and exports CSV; [`mdf4`] exports ASAM MDF 4;
//! [`family`] checks a family member's recording against its parent's (`ptbd family`);
//! [`rated_power`] is the rated-power procedure's result file and page; [`replay`]
//! re-simulates a recording through `ptbd_core`.

mod error;
pub mod family;
pub mod file;
pub mod html;
pub mod mdf4;
pub mod rated_power;
pub mod replay;
pub mod report;
pub mod summary;

pub use error::{PlotError, ReportError, WriteError};
