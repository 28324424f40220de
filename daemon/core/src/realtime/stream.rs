//! The checks every stream of the bed passes before the daemon uses a message of it
//! (measurements, telemetry): the run it names and its order. A bed names the run it follows
//! in each message's `run_id`; a message of another daemon's run, a repeated one or one that
//! went back is not used.

use ptb_protocol::PowertrainTelemetry;

use super::Refused;

/// What [`StreamCheck::check`] decided of a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// New and in order, of this run (or of no run, before the stream named this one).
    Taken,
    /// The same `header.sequence_number` as the last one taken.
    Duplicate,
    /// A lower `header.sequence_number`, or a `bed_time_s` earlier than the last one taken's.
    Reordered,
    /// Of another daemon's run (neither this run nor 0), before the stream named this run.
    ForeignRun,
    /// Of run `.0` (0: none) after the stream had named this run: the bed left the run.
    LeftRun(u64),
}

/// The run and order of one stream of the bed.
#[derive(Debug, Clone, Copy, Default)]
pub struct StreamCheck {
    /// The daemon's run (0: none, every run accepted).
    run_id: u64,
    /// A message of the stream has named this run.
    bound: bool,
    /// Sequence and bed time of the last message taken.
    last: Option<(u64, f64)>,
}

impl StreamCheck {
    /// The checks of a stream of run `run_id` (0: any run).
    pub fn new(run_id: u64) -> Self {
        Self {
            run_id,
            ..Self::default()
        }
    }

    /// The run this stream belongs to.
    pub fn run_id(&self) -> u64 {
        self.run_id
    }

    /// Decides of a message naming run `run_id`, numbered `sequence`, at `bed_time_s`; a
    /// message [`Verdict::Taken`] is the one later messages are ordered against.
    pub fn check(&mut self, run_id: u64, sequence: u64, bed_time_s: f64) -> Verdict {
        let own = self.run_id;
        if own != 0 && run_id != own {
            if self.bound {
                return Verdict::LeftRun(run_id);
            }
            if run_id != 0 {
                return Verdict::ForeignRun;
            }
        }
        self.bound |= own != 0 && run_id == own;
        if let Some((last_sequence, last_time_s)) = self.last {
            if sequence == last_sequence {
                return Verdict::Duplicate;
            }
            if sequence < last_sequence || bed_time_s < last_time_s {
                return Verdict::Reordered;
            }
        }
        self.last = Some((sequence, bed_time_s));
        Verdict::Taken
    }
}

impl Refused {
    /// Counts a message refused as `verdict` says (a message of a run the bed left counts as
    /// of a foreign run); [`Verdict::Taken`] counts nothing.
    pub fn count(&mut self, verdict: Verdict) {
        match verdict {
            Verdict::Taken => {}
            Verdict::Duplicate => self.duplicate += 1,
            Verdict::Reordered => self.reordered += 1,
            Verdict::ForeignRun | Verdict::LeftRun(_) => self.foreign_run += 1,
        }
    }
}

/// The telemetry a run takes from its bed: only this run's (or, before the bed named the run,
/// of no run), each newer than the last one taken. The storage the limits watch and the
/// charge balance of the run come from the telemetry taken, never from a refused one.
#[derive(Debug, Clone, Default)]
pub struct TelemetryFilter {
    check: StreamCheck,
    refused: Refused,
    first: Option<PowertrainTelemetry>,
    newest: Option<PowertrainTelemetry>,
}

impl TelemetryFilter {
    /// The filter of run `run_id` (0: any run).
    pub fn new(run_id: u64) -> Self {
        Self {
            check: StreamCheck::new(run_id),
            ..Self::default()
        }
    }

    /// The run this filter takes telemetry of.
    pub fn run_id(&self) -> u64 {
        self.check.run_id()
    }

    /// Decides of `telemetry`: taken (the newest, and the first if it is), or refused and
    /// counted by [`Self::refused`]; the verdict.
    pub fn take(&mut self, telemetry: &PowertrainTelemetry) -> Verdict {
        let verdict = self.check.check(
            telemetry.run_id,
            telemetry.header.sequence_number,
            telemetry.bed_time_s,
        );
        if verdict == Verdict::Taken {
            self.first.get_or_insert(*telemetry);
            self.newest = Some(*telemetry);
        } else {
            self.refused.count(verdict);
        }
        verdict
    }

    /// The first telemetry taken (the start of the run's charge balance).
    pub fn first(&self) -> Option<PowertrainTelemetry> {
        self.first
    }

    /// The newest telemetry taken.
    pub fn newest(&self) -> Option<PowertrainTelemetry> {
        self.newest
    }

    /// Telemetry refused, by reason.
    pub fn refused(&self) -> Refused {
        self.refused
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::realtime::limits::Storage;
    use ptb_protocol::{present, Header};

    fn telemetry(run_id: u64, sequence: u64, bed_time_s: f64, soc: f64) -> PowertrainTelemetry {
        PowertrainTelemetry {
            header: Header::new(sequence, 0),
            bed_time_s,
            present: present::STORAGE,
            storage_soc: soc,
            storage_voltage_v: 600.0,
            storage_current_a: 10.0,
            storage_energy_j: soc * 1e7,
            engine_speed_rad_s: 0.0,
            engine_torque_nm: 0.0,
            emachine_speed_rad_s: 0.0,
            emachine_torque_nm: 0.0,
            gear: 0,
            shifting: false,
            run_id,
        }
    }

    #[test]
    fn foreign_and_out_of_order_telemetry_is_refused_counted_and_never_used() {
        let mut filter = TelemetryFilter::new(7);
        // Before the bed names the run: its own telemetry of no run is taken.
        assert_eq!(filter.take(&telemetry(0, 1, 0.01, 0.60)), Verdict::Taken);
        // Another bed's (another run), however new, is refused.
        assert_eq!(
            filter.take(&telemetry(9, 100, 5.0, 0.10)),
            Verdict::ForeignRun
        );
        assert_eq!(filter.take(&telemetry(7, 2, 0.02, 0.59)), Verdict::Taken);
        assert_eq!(
            filter.take(&telemetry(9, 101, 5.1, 0.10)),
            Verdict::LeftRun(9)
        );
        // This run's, repeated or gone back, is refused.
        assert_eq!(
            filter.take(&telemetry(7, 2, 0.02, 0.20)),
            Verdict::Duplicate
        );
        assert_eq!(
            filter.take(&telemetry(7, 1, 0.03, 0.20)),
            Verdict::Reordered
        );
        assert_eq!(
            filter.take(&telemetry(7, 3, 0.01, 0.20)),
            Verdict::Reordered
        );
        // Bound, even run 0 is no longer this run's.
        assert_eq!(
            filter.take(&telemetry(0, 4, 0.04, 0.20)),
            Verdict::LeftRun(0)
        );
        assert_eq!(
            filter.refused(),
            Refused {
                duplicate: 1,
                reordered: 2,
                foreign_run: 3,
            }
        );
        // The SOC in use and the charge balance's ends are the taken ones'.
        let newest = filter.newest().unwrap();
        assert_eq!(newest.storage_soc, 0.59);
        assert_eq!(Storage::of(&newest).map(|s| s.soc), Some(0.59));
        assert_eq!(filter.first().unwrap().storage_energy_j, 0.60 * 1e7);
        assert_eq!(filter.take(&telemetry(7, 5, 0.05, 0.58)), Verdict::Taken);
        assert_eq!(filter.newest().unwrap().storage_soc, 0.58);
        assert_eq!(filter.refused().total(), 6);
    }

    #[test]
    fn without_a_run_every_run_is_taken_in_order() {
        let mut filter = TelemetryFilter::new(0);
        assert_eq!(filter.take(&telemetry(3, 1, 0.0, 0.5)), Verdict::Taken);
        assert_eq!(filter.take(&telemetry(4, 2, 0.1, 0.5)), Verdict::Taken);
        assert_eq!(filter.take(&telemetry(4, 2, 0.1, 0.5)), Verdict::Duplicate);
        assert_eq!(filter.refused().total(), 1);
    }
}
