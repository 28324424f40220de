//! The monitor's state: one [`BedView`] per bed whose daemon was seen, updated from the
//! daemon's view (`daemon/view`), its loop statistics and the service's status replies; every
//! value it cannot show comes with the reason ([`Missing`]).

use std::collections::{BTreeMap, VecDeque};

use ptb_protocol::{DaemonView, LoopStatistics, RunPhase};
use ptbd_core::reference::ReferenceWhtc;

use crate::serve::api::StatusReply;

/// Test time the speed trace keeps, s.
pub const TRACE_S: f64 = 60.0;

/// Something the monitor learned about a bed.
#[derive(Debug, Clone, PartialEq)]
pub enum Update {
    /// The daemon's liveliness token appeared (`true`) or went (`false`).
    Alive(bool),
    /// The daemon's view (`daemon/view`, at its state rate).
    View(DaemonView),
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
    /// The newest view.
    pub view: Option<DaemonView>,
    /// The newest loop statistics.
    pub loop_stats: Option<LoopStatistics>,
    /// The newest status reply.
    pub status: Option<StatusReply>,
    /// `(test_time_s, target km/h, actual km/h)` of the last [`TRACE_S`] of test time.
    pub trace: VecDeque<(f64, f64, f64)>,
    /// When (monitor time, s) the daemon's view last said the bed's token was alive.
    pub bed_seen_at_s: Option<f64>,
    /// When (monitor time, s) the newest view arrived.
    pub view_at_s: Option<f64>,
}

/// Why a value is not on the screen, in the words of the person who reads it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Missing {
    /// No view of this daemon has arrived.
    NoView,
    /// The daemon has no run going on: nothing is commanded.
    NoRun,
    /// The daemon's view says the bed's token is gone (`lost_s` ago, if it was seen).
    BedGone {
        /// Seconds since the monitor last saw the bed alive in a view.
        lost_s: Option<f64>,
    },
    /// The bed is alive but the daemon holds no measurement of it.
    NoMeasurement,
    /// The bed's telemetry reports no storage.
    NoStorage,
    /// Between runs the daemon reads no telemetry.
    BetweenRuns,
    /// The service's status has not answered (or names no loaded test).
    NoTest,
    /// Lock-step runs publish no loop statistics.
    LockStep,
    /// Loop statistics go out once a second: none has arrived yet.
    NotYet,
    /// The reference work so far is zero (the first second of a run).
    NoReferenceYet,
}

impl std::fmt::Display for Missing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Missing::NoView => write!(
                f,
                "no view from the daemon: daemon/view does not reach this monitor \
                 (an older daemon, or a router ACL without it: docs/deployment.md)"
            ),
            Missing::NoRun => write!(f, "nothing commanded (no run going on)"),
            Missing::BedGone { lost_s: Some(s) } => write!(f, "bed token lost {s:.1} s ago"),
            Missing::BedGone { lost_s: None } => {
                write!(f, "no bed: its token is not alive (is the bed running?)")
            }
            Missing::NoMeasurement => write!(f, "no measurement: the bed has sent none yet"),
            Missing::NoStorage => write!(f, "the bed reports no storage"),
            Missing::BetweenRuns => write!(f, "the daemon reads telemetry during a run only"),
            Missing::NoTest => write!(f, "no test loaded (or no status reply)"),
            Missing::LockStep => write!(f, "lock-step runs publish none"),
            Missing::NotYet => write!(f, "none yet (published once a second)"),
            Missing::NoReferenceYet => write!(f, "no reference work yet"),
        }
    }
}

/// A value, or why it is missing.
pub type Shown<T> = Result<T, Missing>;

impl BedView {
    fn apply(&mut self, update: Update, at_s: f64) {
        match update {
            Update::Alive(alive) => self.alive = alive,
            Update::View(v) => {
                // A new run (or time going back): a new trace.
                if self.trace.back().is_some_and(|&(t, ..)| v.test_time_s < t) {
                    self.trace.clear();
                }
                if v.phase != RunPhase::Idle {
                    self.trace.push_back((
                        v.test_time_s,
                        v.target_speed_mps * 3.6,
                        v.vehicle_speed_mps * 3.6,
                    ));
                }
                while self
                    .trace
                    .front()
                    .is_some_and(|&(t, ..)| t < v.test_time_s - TRACE_S)
                {
                    self.trace.pop_front();
                }
                if v.bed_alive {
                    self.bed_seen_at_s = Some(at_s);
                }
                self.view_at_s = Some(at_s);
                self.view = Some(v);
            }
            Update::Loop(m) => self.loop_stats = Some(m),
            Update::Status(s) => self.status = Some(*s),
        }
    }

    /// The newest view, or why there is none.
    pub fn view(&self) -> Shown<&DaemonView> {
        self.view.as_ref().ok_or(Missing::NoView)
    }

    /// `(accelerator, brake, set-point rad/s)` last commanded, or why there are none.
    pub fn commanded(&self) -> Shown<(f64, f64, f64)> {
        let v = self.view()?;
        match v.phase {
            RunPhase::Running | RunPhase::Stopping => {
                Ok((v.accelerator, v.brake, v.setpoint_speed_rad_s))
            }
            _ => Err(Missing::NoRun),
        }
    }

    /// `(shaft torque N·m, shaft speed rad/s, age s)` of the newest measurement the daemon
    /// holds, or why there is none, at `now_s` (monitor time).
    pub fn measured(&self, now_s: f64) -> Shown<(f64, f64, f64)> {
        let v = self.view()?;
        if !v.bed_alive {
            return Err(Missing::BedGone {
                lost_s: self.bed_seen_at_s.map(|t| (now_s - t).max(0.0)),
            });
        }
        if !v.measurement_present {
            return Err(Missing::NoMeasurement);
        }
        Ok((v.shaft_torque_nm, v.shaft_speed_rad_s, v.measurement_age_s))
    }

    /// The storage's SOC in percent, or why there is none.
    pub fn soc_percent(&self) -> Shown<f64> {
        let v = self.view()?;
        if v.storage_present {
            Ok(v.storage_soc * 100.0)
        } else if !matches!(v.phase, RunPhase::Running | RunPhase::Stopping) {
            Err(Missing::BetweenRuns)
        } else {
            Err(Missing::NoStorage)
        }
    }

    /// The loop statistics, or why there are none.
    pub fn loop_stats(&self) -> Shown<&LoopStatistics> {
        match (&self.loop_stats, &self.status) {
            (Some(l), _) => Ok(l),
            (None, Some(s)) if s.clock == "lockstep" => Err(Missing::LockStep),
            (None, _) if self.view.is_none_or(|v| v.phase == RunPhase::Idle) => Err(Missing::NoRun),
            (None, _) => Err(Missing::NotYet),
        }
    }

    /// Positive reference work (report ch. 5.1, the WHTC de-normalised with the loaded rated
    /// power) over the test time so far, kWh, or why there is none.
    pub fn reference_work_so_far_kwh(&self) -> Shown<f64> {
        let rated_kw = self
            .status
            .as_ref()
            .and_then(|s| s.loaded.as_ref())
            .ok_or(Missing::NoTest)?
            .rated_power_kw;
        let t_s = self.view()?.test_time_s.max(0.0).floor() as usize;
        Ok(ReferenceWhtc::embedded().positive_work_j(rated_kw, 0, t_s) / 3.6e6)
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

    /// Applies an update of `bed` that arrived at `at_s` (monitor time, s: the clock is the
    /// caller's).
    pub fn apply(&mut self, bed: &str, update: Update, at_s: f64) {
        self.beds
            .entry(bed.to_owned())
            .or_default()
            .apply(update, at_s);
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
