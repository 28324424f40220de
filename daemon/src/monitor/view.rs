//! Draws a [`Fleet`]: the beds as tabs, then the bed on screen: its state and run, the numbers
//! of the run, a speed trace of the last minute, the loop's statistics and the alarms.

use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Block, Borders, Chart, Dataset, GraphType, Paragraph, Tabs, Wrap};
use ratatui::Frame;

use super::model::{BedView, Fleet, Shown, TRACE_S};

/// Draws `fleet` over the whole frame at `now_s` (monitor time, s, for the ages it shows).
pub fn draw(frame: &mut Frame, fleet: &Fleet, now_s: f64) {
    let [tabs, head, body, timing, alarms] = Layout::vertical([
        Constraint::Length(3),
        Constraint::Length(1),
        Constraint::Min(12),
        Constraint::Length(3),
        Constraint::Length(5),
    ])
    .areas(frame.area());
    let names: Vec<&str> = fleet.beds.keys().map(String::as_str).collect();
    frame.render_widget(
        Tabs::new(names)
            .select(fleet.selected_index())
            .highlight_style(Style::new().add_modifier(Modifier::REVERSED))
            .block(
                Block::new()
                    .borders(Borders::ALL)
                    .title(" ptbd monitor: beds ")
                    .title_bottom(Line::from(" ←/→ or Tab: bed · q: quit ").right_aligned()),
            ),
        tabs,
    );
    let Some((id, bed)) = fleet.selected() else {
        frame.render_widget(
            Paragraph::new("no daemon seen yet (tokens ptb/v1/*/alive/daemon)"),
            head,
        );
        return;
    };
    frame.render_widget(Paragraph::new(headline(id, bed)), head);
    let [numbers, chart] =
        Layout::horizontal([Constraint::Length(62), Constraint::Min(20)]).areas(body);
    frame.render_widget(
        Paragraph::new(run_lines(bed, now_s))
            .wrap(Wrap { trim: true })
            .block(Block::new().borders(Borders::ALL).title(" run ")),
        numbers,
    );
    draw_trace(frame, chart, bed);
    frame.render_widget(
        Paragraph::new(loop_line(bed)).block(Block::new().borders(Borders::ALL).title(" loop ")),
        timing,
    );
    // The newest three: alarms (red) before warnings (yellow).
    let mut notices: Vec<Line> = Vec::new();
    if let Some(s) = &bed.status {
        let red = Style::new().fg(Color::Red);
        let yellow = Style::new().fg(Color::Yellow);
        let alarms = s
            .alarms
            .iter()
            .rev()
            .map(|a| Line::styled(a.to_string(), red));
        let warnings = s
            .warnings
            .iter()
            .rev()
            .map(|w| Line::styled(format!("warning {w}"), yellow));
        notices.extend(alarms.chain(warnings).take(3));
    }
    if notices.is_empty() {
        notices.push(Line::from(match bed.status {
            Some(_) => "none",
            None => "unknown: no status reply from the service (ptbd serve answers daemon/status)",
        }));
    }
    frame.render_widget(
        Paragraph::new(notices).block(
            Block::new()
                .borders(Borders::ALL)
                .title(" alarms, faults and warnings "),
        ),
        alarms,
    );
}

fn headline(id: &str, bed: &BedView) -> Line<'static> {
    let state = bed
        .status
        .as_ref()
        .map(|s| s.state.clone())
        .or_else(|| bed.view.map(|v| format!("{:?}", v.phase).to_uppercase()))
        .unwrap_or_else(|| "?".into());
    let run = bed
        .view
        .map(|v| v.run_id)
        .filter(|&r| r != 0)
        .map_or("no run".to_owned(), |r| format!("run {r}"));
    let schedule = bed
        .status
        .as_ref()
        .and_then(|s| s.loaded.as_ref())
        .map_or(String::new(), |l| {
            format!(" · {} at {:.0} kW", l.schedule, l.rated_power_kw)
        });
    Line::from(vec![
        Span::styled(format!(" {id} "), Style::new().add_modifier(Modifier::BOLD)),
        Span::styled(
            format!(" {state} "),
            Style::new().add_modifier(Modifier::REVERSED),
        ),
        Span::raw(format!(
            " {run}{schedule} · daemon {}",
            if bed.alive { "alive" } else { "gone" }
        )),
    ])
}

fn value(v: Option<f64>, width: usize, decimals: usize) -> String {
    v.map_or(format!("{:>width$}", "-"), |v| {
        format!("{v:>width$.decimals$}")
    })
}

/// `label` and the text of `shown`, or the reason it is missing (dimmed).
fn line(label: &str, shown: Shown<String>) -> Line<'static> {
    match shown {
        Ok(text) => Line::from(format!("{label:<12}{text}")),
        Err(why) => Line::from(vec![
            Span::raw(format!("{label:<12}")),
            Span::styled(format!("- {why}"), Style::new().fg(Color::DarkGray)),
        ]),
    }
}

fn run_lines(bed: &BedView, now_s: f64) -> Vec<Line<'static>> {
    let view = bed.view();
    if let Err(why) = view {
        return vec![Line::styled(
            why.to_string(),
            Style::new().fg(Color::DarkGray),
        )];
    }
    let duration = bed
        .status
        .as_ref()
        .and_then(|s| s.loaded.as_ref())
        .map(|l| l.duration_s);
    let work = view.map(|v| v.system_work_j / 3.6e6);
    let reference = bed.reference_work_so_far_kwh();
    let ratio = work
        .as_ref()
        .ok()
        .zip(reference.as_ref().ok())
        .filter(|&(_, &r)| r > 0.0)
        .map(|(w, r)| w / r);
    vec![
        line(
            "test time",
            view.map(|v| {
                format!(
                    "{} of {} s",
                    value(Some(v.test_time_s), 8, 1),
                    value(duration, 6, 0)
                )
            }),
        ),
        line(
            "speed",
            view.map(|v| {
                format!(
                    "{:5.1} target  {:5.1} actual km/h",
                    v.target_speed_mps * 3.6,
                    v.vehicle_speed_mps * 3.6
                )
            }),
        ),
        line(
            "gradient",
            view.map(|v| format!("{:5.2} %", v.gradient_percent)),
        ),
        line(
            "pedals",
            bed.commanded()
                .map(|(a, b, _)| format!("{a:5.2} accelerator {b:5.2} brake")),
        ),
        line(
            "set-point",
            bed.commanded().map(|(.., s)| format!("{s:7.2} rad/s")),
        ),
        line(
            "shaft",
            bed.measured(now_s).map(|(t, w, age)| {
                let stale = if age > 1.0 {
                    format!(" ({age:.1} s old)")
                } else {
                    String::new()
                };
                format!("{t:7.0} N·m at {w:6.2} rad/s{stale}")
            }),
        ),
        line(
            "wheel power",
            view.map(|v| format!("{:7.1} kW", v.wheel_power_w / 1e3)),
        ),
        line(
            "system work",
            work.map(|w| {
                format!(
                    "{w:6.3} of ref {} kWh ({})",
                    match &reference {
                        Ok(r) => format!("{r:6.3}"),
                        Err(_) => "     -".into(),
                    },
                    value(ratio, 5, 3).trim()
                )
            }),
        ),
        line(
            "storage SOC",
            bed.soc_percent().map(|soc| format!("{soc:6.1} %")),
        ),
        line(
            "rejected",
            view.map(|v| format!("{:6} messages", v.rejected_messages)),
        ),
    ]
}

fn loop_line(bed: &BedView) -> Line<'static> {
    match bed.loop_stats() {
        Ok(l) => Line::from(format!(
            "{:.0} Hz · {} steps · missed {} · jitter p99 {:.0} µs · round trip p99 {:.0} µs · \
             age p99 {:.0} µs",
            l.rate_hz,
            l.steps,
            l.missed_deadlines,
            l.jitter_us.p99,
            l.rtt_us.p99,
            l.measurement_age_us.p99
        )),
        Err(why) => Line::styled(
            format!("no loop statistics: {why}"),
            Style::new().fg(Color::DarkGray),
        ),
    }
}

fn draw_trace(frame: &mut Frame, area: Rect, bed: &BedView) {
    let target: Vec<(f64, f64)> = bed.trace.iter().map(|&(t, v, _)| (t, v)).collect();
    let actual: Vec<(f64, f64)> = bed.trace.iter().map(|&(t, _, v)| (t, v)).collect();
    let end = bed.trace.back().map_or(TRACE_S, |&(t, ..)| t.max(TRACE_S));
    let top = bed
        .trace
        .iter()
        .map(|&(_, a, b)| a.max(b))
        .fold(10.0_f64, f64::max);
    let top = (top / 10.0).ceil() * 10.0;
    let datasets = vec![
        Dataset::default()
            .name("target")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::new().fg(Color::DarkGray))
            .data(&target),
        Dataset::default()
            .name("actual")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::new().fg(Color::Cyan))
            .data(&actual),
    ];
    let chart = Chart::new(datasets)
        .block(
            Block::new()
                .borders(Borders::ALL)
                .title(" speed, km/h, last 60 s "),
        )
        .x_axis(
            Axis::default()
                .bounds([end - TRACE_S, end])
                .labels([format!("{:.0} s", end - TRACE_S), format!("{end:.0} s")]),
        )
        .y_axis(
            Axis::default()
                .bounds([0.0, top])
                .labels(["0".to_owned(), format!("{top:.0}")]),
        );
    frame.render_widget(chart, area);
}

#[cfg(test)]
mod tests {
    use ptb_protocol::{DaemonView, Header, LoopStatistics, Percentiles, RunPhase};
    use ratatui::backend::TestBackend;
    use ratatui::Terminal;

    use super::*;
    use crate::monitor::{Missing, Update};
    use crate::serve::api::{Loaded, StatusReply};
    use ptbd_core::fault::Alert;

    fn status(state: &str, alarms: &[Alert]) -> StatusReply {
        StatusReply {
            state: state.into(),
            version: "0.1.0".into(),
            uptime_s: 10.0,
            bed: "lab1".into(),
            clock: "realtime".into(),
            run_id: Some("42".into()),
            loaded: Some(Loaded {
                schedule: "C-WTVC".into(),
                rated_power_kw: 200.0,
                rate_hz: 1000.0,
                duration_s: 1800.0,
                certification: false,
                official_schedule: false,
                ignored: vec![],
            }),
            test_time_s: 0.0,
            last_result: None,
            estop_latched: false,
            refused_queries: 0,
            alarms: alarms.to_vec(),
            warnings: vec![Alert::new(
                "limit_measured_torque",
                "limit measured_torque_nm: 28000 N·m above the warning level".into(),
                61.23,
                61_230,
            )],
        }
    }

    /// A view of `lab1` running at `t` s on a ramp to 60 km/h.
    fn running(i: u64) -> DaemonView {
        let t = i as f64 * 0.1;
        let v = (t * 1.0).min(60.0) / 3.6;
        DaemonView {
            test_time_s: t,
            target_speed_mps: v,
            vehicle_speed_mps: v * 0.99,
            gradient_percent: 1.5,
            accelerator: 0.42,
            setpoint_speed_rad_s: 123.45,
            wheel_power_w: 5000.0 * v,
            system_work_j: 1.0e6 * t / 90.0,
            shaft_torque_nm: 812.0,
            shaft_speed_rad_s: 123.4,
            measurement_age_s: 0.0004,
            storage_soc: 0.512,
            steps: i * 100,
            rejected_messages: 3,
            bed_alive: true,
            measurement_present: true,
            storage_present: true,
            ..DaemonView::empty(Header::new(i, 0), RunPhase::Running, 42)
        }
    }

    /// 90 s of a ramp to 60 km/h, then a stop by the watchdog, on the second of two beds.
    fn scripted() -> Fleet {
        let mut fleet = Fleet::new();
        fleet.apply("lab0", Update::Alive(true), 0.0);
        fleet.apply("lab1", Update::Alive(true), 0.0);
        fleet.apply(
            "lab1",
            Update::Status(Box::new(status("RUNNING", &[]))),
            0.0,
        );
        for i in 0..=900 {
            fleet.apply("lab1", Update::View(running(i)), i as f64 * 0.1);
        }
        let p = |p50, p99| Percentiles {
            p50,
            p99,
            p999: p99,
            max: p99,
        };
        fleet.apply(
            "lab1",
            Update::Loop(LoopStatistics {
                header: Header::new(90, 0),
                test_time_s: 90.0,
                rate_hz: 1000.0,
                steps: 90_000,
                missed_deadlines: 2,
                jitter_us: p(8.0, 61.0),
                compute_us: p(5.0, 20.0),
                measurement_age_us: p(400.0, 900.0),
                rtt_us: p(300.0, 700.0),
                run_id: 42,
            }),
            90.0,
        );
        fleet.apply(
            "lab1",
            Update::Status(Box::new(status(
                "STOPPING",
                &[Alert::new(
                    "stale_measurement",
                    "newest measurement is 20.0 ms old (limit 20.0 ms)".into(),
                    90.0,
                    90_000,
                )],
            ))),
            90.0,
        );
        fleet.select("lab1");
        fleet
    }

    fn render(fleet: &Fleet) -> String {
        render_at(fleet, 90.0)
    }

    fn render_at(fleet: &Fleet, now_s: f64) -> String {
        let mut terminal = Terminal::new(TestBackend::new(116, 26)).unwrap();
        terminal.draw(|f| draw(f, fleet, now_s)).unwrap();
        let buffer = terminal.backend().buffer();
        (0..buffer.area.height)
            .map(|y| {
                (0..buffer.area.width)
                    .map(|x| buffer[(x, y)].symbol())
                    .collect::<String>()
                    .trim_end()
                    .to_owned()
            })
            .collect::<Vec<_>>()
            .join("\n")
    }

    /// The screen of [`scripted`], as `golden.txt` holds it (after a deliberate change of the
    /// layout, `PTBD_UPDATE_GOLDEN=1` writes it anew; look at it before committing).
    #[test]
    fn a_scripted_stream_renders_the_golden_screen() {
        let screen = render(&scripted());
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/src/monitor/golden.txt");
        if std::env::var_os("PTBD_UPDATE_GOLDEN").is_some() {
            std::fs::write(path, format!("{screen}\n")).unwrap();
        }
        let golden = std::fs::read_to_string(path).unwrap();
        assert_eq!(screen, golden.trim_end(), "\n{screen}");
    }

    #[test]
    fn the_numbers_on_screen_are_the_streams() {
        let fleet = scripted();
        let (_, bed) = fleet.selected().unwrap();
        // The trace keeps the last 60 s of test time: 30.0 .. 90.0 s at 10 Hz.
        assert_eq!(bed.trace.len(), 601);
        assert_eq!(bed.trace.front().unwrap().0, 30.0);
        // Reference work over 0-90 s of the embedded WHTC at 200 kW.
        let expected =
            ptbd_core::reference::ReferenceWhtc::embedded().positive_work_j(200.0, 0, 90) / 3.6e6;
        assert_eq!(bed.reference_work_so_far_kwh(), Ok(expected));
        let screen = render(&fleet);
        for text in [
            "lab0",
            "lab1",
            "STOPPING",
            "run 42",
            "C-WTVC at 200 kW",
            "90.0 of   1800 s",
            "60.0 target   59.4 actual km/h",
            "1.50 %",
            "0.42 accelerator",
            "system work  0.278 of ref",
            "rejected         3 messages",
            "90.000 s [stale_measurement] newest measurement is 20.0 ms old",
            "warning 61.230 s [limit_measured_torque] limit measured_torque_nm",
            "storage SOC   51.2 %",
            "shaft           812 N·m at 123.40 rad/s",
            "set-point    123.45 rad/s",
            "1000 Hz · 90000 steps · missed 2 · jitter p99 61 µs · round trip p99 700 µs",
        ] {
            assert!(screen.contains(text), "`{text}` not on\n{screen}");
        }
    }

    /// Each value the monitor cannot show says why: no view at all, the bed's token lost (and
    /// how long ago), no measurement yet, no storage, nothing commanded between runs, no loop
    /// statistics in lock-step, no status reply.
    #[test]
    fn every_missing_value_says_why() {
        let mut fleet = Fleet::new();
        fleet.apply("lab2", Update::Alive(true), 0.0);
        let screen = render_at(&fleet, 1.0);
        assert!(
            screen.contains("│no view from the daemon: daemon/view does not reach this"),
            "{screen}"
        );
        assert!(
            screen.contains("│monitor (an older daemon, or a router ACL without it:"),
            "{screen}"
        );
        assert!(
            screen.contains("unknown: no status reply from the service"),
            "{screen}"
        );

        // The bed's token was alive in the view at 10.0 s, gone from 10.1 s on.
        fleet.apply("lab2", Update::View(running(100)), 10.0);
        let gone = DaemonView {
            bed_alive: false,
            measurement_present: false,
            shaft_torque_nm: 0.0,
            shaft_speed_rad_s: 0.0,
            measurement_age_s: 0.0,
            storage_present: false,
            storage_soc: 0.0,
            ..running(101)
        };
        fleet.apply("lab2", Update::View(gone), 10.1);
        let (_, bed) = fleet.selected().unwrap();
        assert_eq!(
            bed.measured(13.2),
            Err(Missing::BedGone {
                lost_s: Some(3.1999999999999993)
            })
        );
        let screen = render_at(&fleet, 13.2);
        assert!(
            screen.contains("shaft       - bed token lost 3.2 s ago"),
            "{screen}"
        );
        assert!(
            screen.contains("storage SOC - the bed reports no storage"),
            "{screen}"
        );
        assert!(screen.contains("pedals       0.42 accelerator"), "{screen}");

        // Alive, but no measurement yet; between runs nothing is commanded.
        let idle = DaemonView {
            bed_alive: true,
            ..DaemonView::empty(Header::new(200, 0), RunPhase::Idle, 0)
        };
        fleet.apply("lab2", Update::View(idle), 20.0);
        let lockstep = StatusReply {
            clock: "lockstep".into(),
            loaded: None,
            ..status("IDLE", &[])
        };
        fleet.apply("lab2", Update::Status(Box::new(lockstep)), 20.0);
        let screen = render_at(&fleet, 20.0);
        for text in [
            "shaft       - no measurement: the bed has sent none yet",
            "pedals      - nothing commanded (no run going on)",
            "storage SOC - the daemon reads telemetry during a run only",
            "system work  0.000 of ref      - kWh",
            "no loop statistics: lock-step runs publish none",
        ] {
            assert!(screen.contains(text), "`{text}` not on\n{screen}");
        }
    }

    #[test]
    fn keys_switch_beds_and_wrap() {
        let mut fleet = scripted();
        assert_eq!(fleet.selected().unwrap().0, "lab1");
        fleet.next();
        assert_eq!(fleet.selected().unwrap().0, "lab0");
        fleet.previous();
        fleet.previous();
        assert_eq!(fleet.selected().unwrap().0, "lab0");
        assert!(render(&Fleet::new()).contains("no daemon seen yet"));
    }
}
