//! The official WHVC table of gtr No. 4 Annex 1(b): speed in km/h and the road-gradient
//! coefficients a0, a1, a2, printed only where the gradient changes (blank seconds hold the
//! last value). The gradient is r_g = a2·P² + a1·P + a0 with P the rated power in kW (eq. 9).
//!
//! File layout: CSV with the header `time_s,speed_kmh,a0,a1,a2`, one row per second.

use super::trace::Table;
use super::{Schedule, ScheduleError};

/// Where the official table is published (quoted in every message about a missing table).
pub const OFFICIAL_SOURCE: &str =
    "UNECE ECE/TRANS/180/Add.4/Amend.3 (gtr No. 4, Annex 1(b), WHVC with road gradients)";
/// Last second of the WHVC.
pub const WHVC_END_S: u32 = 1800;

/// Gradient coefficients of one second (eq. 9).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coefficients {
    /// Constant term, %.
    pub a0: f64,
    /// Linear term, % per kW.
    pub a1: f64,
    /// Quadratic term, % per kW².
    pub a2: f64,
}

impl Coefficients {
    /// Road gradient at a rated power, % (eq. 9).
    pub fn gradient_percent(&self, rated_power_kw: f64) -> f64 {
        // eq. 9
        self.a2 * rated_power_kw * rated_power_kw + self.a1 * rated_power_kw + self.a0
    }
}

/// A parsed table in the Annex 1(b) layout; may cover only part of the cycle.
#[derive(Debug, Clone, PartialEq)]
pub struct OfficialTable {
    first_s: u32,
    speed_kmh: Vec<f64>,
    coefficients: Vec<Coefficients>,
    source: String,
}

/// Latest second an official table may cover (a day).
pub(crate) const MAX_TABLE_S: f64 = 86_400.0;

impl OfficialTable {
    /// Parses the table. Seconds must be whole and consecutive; the first row must carry
    /// coefficients (blank cells hold the previous row's value).
    pub fn parse(text: &str, source: &str) -> Result<Self, ScheduleError> {
        let table = Table::parse(text, source)?;
        let time_s = table.required("time_s")?;
        let speed_kmh = table.required("speed_kmh")?;
        let cols = [
            table.column("a0", true)?,
            table.column("a1", true)?,
            table.column("a2", true)?,
        ];
        let Some(&first) = time_s.first() else {
            return Err(ScheduleError::NoRows {
                file: source.to_owned(),
            });
        };
        // A WHVC lasts 1800 s; a day bounds any table so that no second count overflows.
        let last = first + (time_s.len() - 1) as f64;
        if last > MAX_TABLE_S {
            return Err(ScheduleError::TableTooLong {
                file: source.to_owned(),
                line: table.line(0),
                first,
                rows: time_s.len(),
            });
        }
        if first < 0.0 || first.fract() != 0.0 {
            return Err(ScheduleError::FirstSecond {
                file: source.to_owned(),
                line: table.line(0),
                first,
            });
        }
        let mut coefficients: Vec<Coefficients> = Vec::with_capacity(time_s.len());
        for (i, &t) in time_s.iter().enumerate() {
            let want = first + i as f64;
            if t != want {
                return Err(ScheduleError::NotConsecutive {
                    file: source.to_owned(),
                    line: table.line(i),
                    t,
                    want,
                });
            }
            if speed_kmh[i] < 0.0 {
                return Err(ScheduleError::NegativeSpeed {
                    file: source.to_owned(),
                    line: table.line(i),
                    speed_kmh: speed_kmh[i],
                });
            }
            let cell = |c: usize| cols[c][i];
            let held = coefficients.last().copied();
            let row = match (cell(0), cell(1), cell(2), held) {
                (Some(a0), Some(a1), Some(a2), _) => Coefficients { a0, a1, a2 },
                (None, None, None, Some(prev)) => prev,
                (None, None, None, None) => {
                    return Err(ScheduleError::FirstCoefficients {
                        file: source.to_owned(),
                        line: table.line(i),
                    })
                }
                _ => {
                    return Err(ScheduleError::PartialCoefficients {
                        file: source.to_owned(),
                        line: table.line(i),
                    })
                }
            };
            coefficients.push(row);
        }
        Ok(Self {
            first_s: first as u32,
            speed_kmh,
            coefficients,
            source: source.to_owned(),
        })
    }

    /// First second covered.
    pub fn first_s(&self) -> u32 {
        self.first_s
    }

    /// Last second covered.
    pub fn last_s(&self) -> u32 {
        self.first_s + self.speed_kmh.len() as u32 - 1
    }

    /// Whether the table is a complete WHVC: every second from 0 (or 1) to 1800.
    pub fn is_complete(&self) -> bool {
        self.first_s <= 1 && self.last_s() >= WHVC_END_S
    }

    /// The complete WHVC at a rated power, or an error that says what is missing and where the
    /// official table is published.
    pub fn complete_schedule(&self, rated_power_kw: f64) -> Result<Schedule, ScheduleError> {
        if !self.is_complete() {
            let mut missing = Vec::new();
            if self.first_s > 1 {
                missing.push(format!("0-{}", self.first_s - 1));
            }
            if self.last_s() < WHVC_END_S {
                missing.push(format!("{}-{WHVC_END_S}", self.last_s() + 1));
            }
            return Err(ScheduleError::IncompleteWhvc {
                file: self.source.clone(),
                first_s: self.first_s,
                last_s: self.last_s(),
                missing: missing.join(" and "),
            });
        }
        self.schedule(rated_power_kw)
    }

    /// The covered part at a rated power, for evaluation of a part of the cycle.
    pub fn schedule(&self, rated_power_kw: f64) -> Result<Schedule, ScheduleError> {
        let gradient = self
            .coefficients
            .iter()
            .map(|c| c.gradient_percent(rated_power_kw))
            .collect();
        let name = if self.is_complete() {
            format!("WHVC ({rated_power_kw} kW)")
        } else {
            format!(
                "WHVC {}-{} s ({rated_power_kw} kW)",
                self.first_s,
                self.last_s()
            )
        };
        Schedule::from_1hz_kmh(name, self.first_s as f64, &self.speed_kmh, gradient)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PART: &str = include_str!("../../../../configs/cycles/whvc_931_1800.csv");

    #[test]
    fn shipped_part_parses_and_holds_blank_seconds() {
        let t = OfficialTable::parse(PART, "whvc_931_1800.csv").unwrap();
        assert_eq!((t.first_s(), t.last_s()), (931, 1800));
        assert!(!t.is_complete());
        let s = t.schedule(100.0).unwrap();
        // t = 959..961 ramp from the held value to the group's last value (printed rows).
        let g = |sec: f64| s.target(sec).gradient_percent;
        let held = Coefficients {
            a0: 0.32,
            a1: -3.63e-3,
            a2: 2.71e-6,
        }
        .gradient_percent(100.0);
        assert!((g(940.0) - held).abs() < 1e-12);
        assert!((g(958.0) - held).abs() < 1e-12);
        let c961 = Coefficients {
            a0: 0.75,
            a1: 1.26e-3,
            a2: 8.03e-7,
        }
        .gradient_percent(100.0);
        assert!((g(961.0) - c961).abs() < 1e-12);
        assert!((g(965.0) - c961).abs() < 1e-12, "blank seconds hold");
        // Speeds as printed; maximum 87.8 km/h at 1689 s (SOURCES.md check).
        assert!((s.target(1689.0).speed_mps * 3.6 - 87.8).abs() < 1e-9);
    }

    #[test]
    fn partial_table_is_refused_as_complete_whvc() {
        let t = OfficialTable::parse(PART, "whvc_931_1800.csv").unwrap();
        let e = t.complete_schedule(200.0).unwrap_err();
        assert!(
            matches!(&e, ScheduleError::IncompleteWhvc { first_s: 931, last_s: 1800, missing, .. }
                if missing == "0-930"),
            "{e:?}"
        );
        assert_eq!(
            e.to_string(),
            "whvc_931_1800.csv: not a complete WHVC table: it has seconds 931-1800 and lacks seconds 0-930. \
             A complete table has speed and gradient coefficients for every second up to 1800 s; the \
             official table is published in UNECE ECE/TRANS/180/Add.4/Amend.3 (gtr No. 4, Annex 1(b), \
             WHVC with road gradients). Install it as configs/cycles/whvc.csv (columns \
             time_s,speed_kmh,a0,a1,a2)."
        );
    }

    #[test]
    fn complete_table_is_accepted() {
        let mut text = String::from("time_s,speed_kmh,a0,a1,a2\n0,0,0.5,0.001,0\n");
        for t in 1..=1800 {
            text.push_str(&format!("{t},{},,,\n", if t < 1800 { 10 } else { 0 }));
        }
        let t = OfficialTable::parse(&text, "full").unwrap();
        assert!(t.is_complete());
        let s = t.complete_schedule(100.0).unwrap();
        assert_eq!(s.duration_s(), 1800.0);
        assert!((s.target(900.0).gradient_percent - 0.6).abs() < 1e-12);
    }

    #[test]
    fn huge_or_empty_tables_are_refused_without_overflow() {
        for (text, words) in [
            (
                "time_s,speed_kmh,a0,a1,a2\n1e19,0,0,0,0\n",
                "ends after 86400 s",
            ),
            (
                "time_s,speed_kmh,a0,a1,a2\n4294967296,0,0,0,0\n",
                "ends after 86400 s",
            ),
            (
                "time_s,speed_kmh,a0,a1,a2\n86400,0,0,0,0\n86401,0,,,\n",
                "ends after 86400 s",
            ),
            ("time_s,speed_kmh,a0,a1,a2\n", "no data rows"),
        ] {
            let e = OfficialTable::parse(text, "t.csv").unwrap_err();
            assert!(
                matches!(
                    e,
                    ScheduleError::TableTooLong { .. } | ScheduleError::NoRows { .. }
                ),
                "{e:?}"
            );
            assert!(e.to_string().contains(words), "{text:?}: {e}");
        }
    }

    #[test]
    fn malformed_tables_name_the_line() {
        let cases = [
            (
                "time_s,speed_kmh,a0,a1,a2\n0,0,,,\n1,0,,,\n",
                "line 2: the first row must carry",
            ),
            (
                "time_s,speed_kmh,a0,a1,a2\n0,0,1,0,0\n2,0,,,\n",
                "line 3: time_s = 2, expected 1",
            ),
            (
                "time_s,speed_kmh,a0,a1,a2\n0,0,1,0,0\n1,0,1,,\n",
                "must be given together",
            ),
            ("time_s,speed_kmh,a0,a1\n0,0,1,0\n", "missing column `a2`"),
            ("time_s,speed_kmh,a0,a1,a2\n0.5,0,1,0,0\n", "whole second"),
        ];
        for (text, want) in cases {
            let e = OfficialTable::parse(text, "t.csv").unwrap_err();
            assert!(
                matches!(
                    e,
                    ScheduleError::FirstCoefficients { line: 2, .. }
                        | ScheduleError::NotConsecutive { line: 3, .. }
                        | ScheduleError::PartialCoefficients { line: 3, .. }
                        | ScheduleError::MissingColumn { .. }
                        | ScheduleError::FirstSecond { line: 2, .. }
                ),
                "{e:?}"
            );
            assert!(e.to_string().contains(want), "got `{e}`, want `{want}`");
        }
    }
}
