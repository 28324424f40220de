//! Draws a [`Fleet`]: the beds as tabs, then the bed on screen: its state and run, the numbers
//! of the run, a speed trace of the last minute, the loop's statistics and the alarms.

use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Block, Borders, Chart, Dataset, GraphType, Paragraph, Tabs};
use ratatui::Frame;

use super::model::{BedView, Fleet, TRACE_S};

/// Draws `fleet` over the whole frame.
pub fn draw(frame: &mut Frame, fleet: &Fleet) {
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
        Layout::horizontal([Constraint::Length(46), Constraint::Min(20)]).areas(body);
    frame.render_widget(
        Paragraph::new(run_lines(bed)).block(Block::new().borders(Borders::ALL).title(" run ")),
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
        notices.push(Line::from("none"));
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
        .or_else(|| bed.state.map(|s| format!("{:?}", s.phase).to_uppercase()))
        .unwrap_or_else(|| "?".into());
    let run = bed
        .state
        .map(|s| s.run_id)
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

fn run_lines(bed: &BedView) -> Vec<Line<'static>> {
    let s = bed.state;
    let duration = bed
        .status
        .as_ref()
        .and_then(|s| s.loaded.as_ref())
        .map(|l| l.duration_s);
    let work = s.map(|s| s.system_work_j / 3.6e6);
    let reference = bed.reference_work_so_far_kwh();
    let ratio = work
        .zip(reference)
        .filter(|&(_, r)| r > 0.0)
        .map(|(w, r)| w / r);
    let soc = bed
        .telemetry
        .filter(|t| t.present & ptb_protocol::present::STORAGE != 0)
        .map(|t| t.storage_soc * 100.0);
    let lines = [
        format!(
            "test time   {} of {} s",
            value(s.map(|s| s.test_time_s), 8, 1),
            value(duration, 6, 0)
        ),
        format!(
            "speed       {} target  {} actual km/h",
            value(s.map(|s| s.target_speed_mps * 3.6), 5, 1),
            value(s.map(|s| s.vehicle_speed_mps * 3.6), 5, 1)
        ),
        format!(
            "gradient    {} %",
            value(s.map(|s| s.gradient_percent), 5, 2)
        ),
        format!(
            "pedals      {} accelerator {} brake",
            value(bed.pedals.map(|p| p.accelerator), 5, 2),
            value(bed.pedals.map(|p| p.brake), 5, 2)
        ),
        format!(
            "set-point   {} rad/s",
            value(bed.setpoint.map(|p| p.speed_rad_s), 7, 2)
        ),
        format!(
            "shaft       {} N·m at {} rad/s",
            value(bed.measurement.map(|m| m.shaft_torque_nm), 7, 0),
            value(bed.measurement.map(|m| m.speed_rad_s), 6, 2)
        ),
        format!(
            "wheel power {} kW",
            value(s.map(|s| s.wheel_power_w / 1e3), 7, 1)
        ),
        format!(
            "system work {} of ref {} kWh ({})",
            value(work, 6, 3),
            value(reference, 6, 3),
            value(ratio, 5, 3).trim()
        ),
        format!("storage SOC {} %", value(soc, 6, 1)),
        format!(
            "rejected    {} messages",
            value(s.map(|s| s.rejected_messages as f64), 6, 0)
        ),
    ];
    lines.into_iter().map(Line::from).collect()
}

fn loop_line(bed: &BedView) -> Line<'static> {
    match bed.loop_stats {
        Some(l) => {
            Line::from(format!(
            "{:.0} Hz · {} steps · missed {} · jitter p99 {:.0} µs · round trip p99 {:.0} µs · \
             age p99 {:.0} µs",
            l.rate_hz, l.steps, l.missed_deadlines, l.jitter_us.p99, l.rtt_us.p99,
            l.measurement_age_us.p99
        ))
        }
        None => Line::from("no loop statistics (lock-step runs publish none)"),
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
    use ptb_protocol::{
        DaemonState, DriverPedals, Header, LoopStatistics, Percentiles, PowertrainTelemetry,
        RunPhase,
    };
    use ratatui::backend::TestBackend;
    use ratatui::Terminal;

    use super::*;
    use crate::monitor::Update;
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

    /// 90 s of a ramp to 60 km/h, then a stop by the watchdog, on the second of two beds.
    fn scripted() -> Fleet {
        let mut fleet = Fleet::new();
        fleet.apply("lab0", Update::Alive(true));
        fleet.apply("lab1", Update::Alive(true));
        fleet.apply("lab1", Update::Status(Box::new(status("RUNNING", &[]))));
        for i in 0..=900 {
            let t = i as f64 * 0.1;
            let v = (t * 1.0).min(60.0) / 3.6;
            fleet.apply(
                "lab1",
                Update::State(DaemonState {
                    header: Header::new(i, 0),
                    phase: RunPhase::Running,
                    test_time_s: t,
                    target_speed_mps: v,
                    vehicle_speed_mps: v * 0.99,
                    gradient_percent: 1.5,
                    wheel_force_n: 5000.0,
                    wheel_power_w: 5000.0 * v,
                    system_work_j: 1.0e6 * t / 90.0,
                    steps: i * 100,
                    rejected_messages: 3,
                    run_id: 42,
                }),
            );
        }
        fleet.apply(
            "lab1",
            Update::Pedals(DriverPedals {
                header: Header::new(9000, 0),
                test_time_s: 90.0,
                accelerator: 0.42,
                brake: 0.0,
                drive_mode: ptb_protocol::DriveMode::Drive,
                run_id: 42,
            }),
        );
        fleet.apply(
            "lab1",
            Update::Telemetry(PowertrainTelemetry {
                header: Header::new(9000, 0),
                bed_time_s: 90.0,
                present: ptb_protocol::present::STORAGE,
                storage_soc: 0.512,
                storage_voltage_v: 650.0,
                storage_current_a: 10.0,
                storage_energy_j: 1.0e7,
                engine_speed_rad_s: 0.0,
                engine_torque_nm: 0.0,
                emachine_speed_rad_s: 0.0,
                emachine_torque_nm: 0.0,
                gear: 0,
                shifting: false,
            }),
        );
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
        );
        fleet.select("lab1");
        fleet
    }

    fn render(fleet: &Fleet) -> String {
        let mut terminal = Terminal::new(TestBackend::new(100, 26)).unwrap();
        terminal.draw(|f| draw(f, fleet)).unwrap();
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
        assert_eq!(bed.reference_work_so_far_kwh(), Some(expected));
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
            "1000 Hz · 90000 steps · missed 2 · jitter p99 61 µs · round trip p99 700 µs",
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
