//! The monitor's state: one [`BedView`] per bed whose daemon was seen, updated from the
//! protocol's messages and the service's status replies.

use std::collections::{BTreeMap, VecDeque};

use ptb_protocol::{
    DaemonState, DriverPedals, DynoMeasurement, DynoSetpoint, LoopStatistics, PowertrainTelemetry,
};
use ptbd_core::reference::ReferenceWhtc;

use crate::serve::api::StatusReply;

/// Test time the speed trace keeps, s.
pub const TRACE_S: f64 = 60.0;

/// Something the monitor learned about a bed.
#[derive(Debug, Clone, PartialEq)]
pub enum Update {
    /// The daemon's liveliness token appeared (`true`) or went (`false`).
    Alive(bool),
    /// A `DaemonState`.
    State(DaemonState),
    /// A set-point.
    Setpoint(DynoSetpoint),
    /// Pedals.
    Pedals(DriverPedals),
    /// A measurement.
    Measurement(DynoMeasurement),
    /// Telemetry.
    Telemetry(PowertrainTelemetry),
    /// Loop statistics.
    Loop(LoopStatistics),
    /// A status reply of the service.
    Status(Box<StatusReply>),
}

/// What the monitor shows of one bed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BedView {
    /// The daemon's token is alive.
    pub alive: bool,
    /// The newest state.
    pub state: Option<DaemonState>,
    /// The newest set-point.
    pub setpoint: Option<DynoSetpoint>,
    /// The newest pedals.
    pub pedals: Option<DriverPedals>,
    /// The newest measurement.
    pub measurement: Option<DynoMeasurement>,
    /// The newest telemetry.
    pub telemetry: Option<PowertrainTelemetry>,
    /// The newest loop statistics.
    pub loop_stats: Option<LoopStatistics>,
    /// The newest status reply.
    pub status: Option<StatusReply>,
    /// `(test_time_s, target km/h, actual km/h)` of the last [`TRACE_S`] of test time.
    pub trace: VecDeque<(f64, f64, f64)>,
}

impl BedView {
    fn apply(&mut self, update: Update) {
        match update {
            Update::Alive(alive) => self.alive = alive,
            Update::State(s) => {
                // A new run (or time going back): a new trace.
                if self.trace.back().is_some_and(|&(t, ..)| s.test_time_s < t) {
                    self.trace.clear();
                }
                self.trace.push_back((
                    s.test_time_s,
                    s.target_speed_mps * 3.6,
                    s.vehicle_speed_mps * 3.6,
                ));
                while self
                    .trace
                    .front()
                    .is_some_and(|&(t, ..)| t < s.test_time_s - TRACE_S)
                {
                    self.trace.pop_front();
                }
                self.state = Some(s);
            }
            Update::Setpoint(m) => self.setpoint = Some(m),
            Update::Pedals(m) => self.pedals = Some(m),
            Update::Measurement(m) => self.measurement = Some(m),
            Update::Telemetry(m) => self.telemetry = Some(m),
            Update::Loop(m) => self.loop_stats = Some(m),
            Update::Status(s) => self.status = Some(*s),
        }
    }

    /// Positive reference work (report ch. 5.1, the WHTC de-normalised with the loaded rated
    /// power) over the test time so far, kWh; `None` without a loaded test or state.
    pub fn reference_work_so_far_kwh(&self) -> Option<f64> {
        let rated_kw = self.status.as_ref()?.loaded.as_ref()?.rated_power_kw;
        let t_s = self.state?.test_time_s.max(0.0).floor() as usize;
        Some(ReferenceWhtc::embedded().positive_work_j(rated_kw, 0, t_s) / 3.6e6)
    }
}

/// Every bed seen, and the one on screen.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Fleet {
    /// By bed id.
    pub beds: BTreeMap<String, BedView>,
    selected: usize,
}

impl Fleet {
    /// A fleet that shows `bed` first when it appears.
    pub fn new() -> Self {
        Self::default()
    }

    /// Applies an update of `bed`.
    pub fn apply(&mut self, bed: &str, update: Update) {
        self.beds.entry(bed.to_owned()).or_default().apply(update);
    }

    /// The bed on screen.
    pub fn selected(&self) -> Option<(&str, &BedView)> {
        self.beds
            .iter()
            .nth(self.selected.min(self.beds.len().saturating_sub(1)))
            .map(|(id, v)| (id.as_str(), v))
    }

    /// Index of the bed on screen.
    pub fn selected_index(&self) -> usize {
        self.selected.min(self.beds.len().saturating_sub(1))
    }

    /// Shows the next bed (wrapping).
    pub fn next(&mut self) {
        if !self.beds.is_empty() {
            self.selected = (self.selected_index() + 1) % self.beds.len();
        }
    }

    /// Shows the previous bed (wrapping).
    pub fn previous(&mut self) {
        if !self.beds.is_empty() {
            let n = self.beds.len();
            self.selected = (self.selected_index() + n - 1) % n;
        }
    }

    /// Shows `bed` if it is known.
    pub fn select(&mut self, bed: &str) {
        if let Some(i) = self.beds.keys().position(|b| b == bed) {
            self.selected = i;
        }
    }
}
