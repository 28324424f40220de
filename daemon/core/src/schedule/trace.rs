//! Plain speed traces: CSV with the columns `time_s,speed_kmh` and optionally
//! `gradient_percent` (any other column is ignored), e.g. the C-WTVC.

use super::{Schedule, ScheduleError};
use crate::units::kmh_to_mps;

/// Columns of one CSV table by name; every value parsed as a finite number, blanks allowed
/// only where `optional` says so.
pub struct Table {
    headers: Vec<String>,
    rows: Vec<(usize, csv::StringRecord)>,
    source: String,
}

impl Table {
    /// Reads CSV text. `source` names the file in messages.
    pub fn parse(text: &str, source: &str) -> Result<Self, ScheduleError> {
        let mut reader = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .from_reader(text.as_bytes());
        let headers = reader
            .headers()
            .map_err(|e| ScheduleError::Header {
                file: source.to_owned(),
                reason: e.to_string(),
            })?
            .iter()
            .map(str::to_owned)
            .collect();
        let mut rows = Vec::new();
        for record in reader.records() {
            let record = record.map_err(|e| ScheduleError::Csv {
                file: source.to_owned(),
                reason: e.to_string(),
            })?;
            let line = record.position().map_or(0, |p| p.line() as usize);
            rows.push((line, record));
        }
        if rows.is_empty() {
            return Err(ScheduleError::NoRows {
                file: source.to_owned(),
            });
        }
        Ok(Self {
            headers,
            rows,
            source: source.to_owned(),
        })
    }

    /// Whether the table has `column`.
    pub fn has(&self, column: &str) -> bool {
        self.headers.iter().any(|h| h == column)
    }

    fn index(&self, column: &str) -> Result<usize, ScheduleError> {
        self.headers
            .iter()
            .position(|h| h == column)
            .ok_or_else(|| ScheduleError::MissingColumn {
                file: self.source.clone(),
                column: column.to_owned(),
                header: self.headers.join(","),
            })
    }

    /// Values of a column; `None` for blank cells when `blank_ok`.
    pub fn column(&self, column: &str, blank_ok: bool) -> Result<Vec<Option<f64>>, ScheduleError> {
        let idx = self.index(column)?;
        self.rows
            .iter()
            .map(|(line, rec)| {
                let cell = rec.get(idx).unwrap_or("");
                if cell.is_empty() {
                    return if blank_ok {
                        Ok(None)
                    } else {
                        Err(ScheduleError::EmptyCell {
                            file: self.source.clone(),
                            line: *line,
                            column: column.to_owned(),
                        })
                    };
                }
                match cell.parse::<f64>() {
                    Ok(v) if v.is_finite() => Ok(Some(v)),
                    _ => Err(ScheduleError::NotANumber {
                        file: self.source.clone(),
                        line: *line,
                        column: column.to_owned(),
                        cell: cell.to_owned(),
                    }),
                }
            })
            .collect()
    }

    /// Values of a column that must have a number on every row.
    pub fn required(&self, column: &str) -> Result<Vec<f64>, ScheduleError> {
        Ok(self.column(column, false)?.into_iter().flatten().collect())
    }

    /// Line number of row `i` (for messages).
    pub fn line(&self, i: usize) -> usize {
        self.rows[i].0
    }
}

/// Parses a plain speed trace. Times must be >= 0 and strictly increasing, speeds >= 0.
/// Without a `gradient_percent` column the road is flat.
pub fn parse(text: &str, name: &str) -> Result<Schedule, ScheduleError> {
    let table = Table::parse(text, name)?;
    let time_s = table.required("time_s")?;
    let speed_kmh = table.required("speed_kmh")?;
    let gradient = if table.has("gradient_percent") {
        table.required("gradient_percent")?
    } else {
        vec![0.0; time_s.len()]
    };
    for (i, &t) in time_s.iter().enumerate() {
        if t < 0.0 {
            return Err(ScheduleError::NegativeTime {
                file: name.to_owned(),
                line: table.line(i),
                t,
            });
        }
        if i > 0 && t <= time_s[i - 1] {
            return Err(ScheduleError::TraceTimeOrder {
                file: name.to_owned(),
                line: table.line(i),
                t,
                previous: time_s[i - 1],
            });
        }
        if speed_kmh[i] < 0.0 {
            return Err(ScheduleError::NegativeSpeed {
                file: name.to_owned(),
                line: table.line(i),
                speed_kmh: speed_kmh[i],
            });
        }
    }
    Schedule::new(
        name,
        time_s,
        speed_kmh.iter().map(|&v| kmh_to_mps(v)).collect(),
        gradient,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_with_and_without_gradient() {
        let s = parse("time_s,speed_kmh\n0,0\n1,3.6\n2,7.2\n", "a").unwrap();
        assert_eq!(s.target(1.5).speed_mps, 1.5);
        assert_eq!(s.target(1.5).gradient_percent, 0.0);
        let s = parse("time_s,speed_kmh,gradient_percent\n0,0,1\n10,36,3\n", "b").unwrap();
        assert_eq!(s.target(5.0).gradient_percent, 2.0);
        assert!((s.target(5.0).speed_mps - 5.0).abs() < 1e-12);
    }

    #[test]
    fn errors_name_the_line_and_rule() {
        type Case = (&'static str, &'static str, fn(&ScheduleError) -> bool);
        let cases: [Case; 8] = [
            (
                "time_s,speed\n0,0\n1,1\n",
                "missing column `speed_kmh`",
                |e| {
                    matches!(e, ScheduleError::MissingColumn { column, header, .. }
                    if column == "speed_kmh" && header == "time_s,speed")
                },
            ),
            (
                "time_s,speed_kmh\n0,0\n1,NaN\n",
                "line 3: `speed_kmh` = `NaN` is not a finite number",
                |e| matches!(e, ScheduleError::NotANumber { line: 3, cell, .. } if cell == "NaN"),
            ),
            (
                "time_s,speed_kmh\n-1,0\n1,1\n",
                "line 2: time_s = -1 is negative",
                |e| matches!(e, ScheduleError::NegativeTime { line: 2, .. }),
            ),
            (
                "time_s,speed_kmh\n0,0\n2,1\n1,1\n",
                "line 4: time_s = 1 does not increase",
                |e| matches!(e, ScheduleError::TraceTimeOrder { line: 4, previous, .. } if *previous == 2.0),
            ),
            (
                "time_s,speed_kmh\n0,0\n1,-3\n",
                "speed_kmh = -3 is negative",
                |e| matches!(e, ScheduleError::NegativeSpeed { line: 3, .. }),
            ),
            ("time_s,speed_kmh\n0,0\n1,\n", "`speed_kmh` is empty", |e| {
                matches!(e, ScheduleError::EmptyCell { line: 3, .. })
            }),
            (
                "time_s,speed_kmh\n",
                "no data rows",
                |e| matches!(e, ScheduleError::NoRows { file } if file == "f.csv"),
            ),
            (
                "time_s,speed_kmh\n0,0\n1,1,7\n",
                "f.csv: ",
                |e| matches!(e, ScheduleError::Csv { file, .. } if file == "f.csv"),
            ),
        ];
        for (text, want, is) in cases {
            let e = parse(text, "f.csv").unwrap_err();
            assert!(is(&e), "{text:?}: got {e:?}");
            assert!(
                e.to_string().contains(want),
                "{text:?}: got `{e}`, want `{want}`"
            );
        }
    }
}
