//! The monitor's terminal UI (ratatui): status line, error figures, x_d and y chart, error chart,
//! latency percentiles per histogram, counters. `q` or Esc quits. Drawing only; the data is
//! `command::monitor::View`.

use crate::command::monitor::{View, percentiles};
use crate::telemetry::Client;
use galfenol_bus::telemetry::HISTOGRAMS;
use ratatui::crossterm::event::{self, Event, KeyCode};
use ratatui::layout::{Constraint, Layout};
use ratatui::style::{Color, Style};
use ratatui::symbols::Marker;
use ratatui::text::Line;
use ratatui::widgets::{Axis, Block, Chart, Dataset, GraphType, Paragraph, Row, Table};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

fn bounds(values: impl Iterator<Item = f64>) -> [f64; 2] {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if !lo.is_finite() {
        return [-1.0, 1.0];
    }
    let pad = ((hi - lo) * 0.05).max(1e-6);
    [lo - pad, hi + pad]
}

pub fn run(client: &mut Client, view: &mut View, stop: &AtomicBool) -> anyhow::Result<()> {
    let mut terminal = ratatui::init();
    let result = (|| -> anyhow::Result<()> {
        while !stop.load(Ordering::Relaxed) {
            view.update(client)?;
            terminal.draw(|f| draw(f, view))?;
            if event::poll(Duration::from_millis(100))?
                && let Event::Key(k) = event::read()?
                && matches!(k.code, KeyCode::Char('q') | KeyCode::Esc)
            {
                break;
            }
        }
        Ok(())
    })();
    ratatui::restore();
    result
}

fn draw(f: &mut ratatui::Frame, view: &View) {
    let [top, figures, charts, bottom] =
        Layout::vertical([Constraint::Length(3), Constraint::Length(3), Constraint::Min(10), Constraint::Length(8)]).areas(f.area());
    let stale = match view.stale_for() {
        Some(age) if age > Duration::from_secs(2) => format!("  — NO STATUS FOR {:.0} s: the daemon has stopped", age.as_secs_f64()),
        None => "  — waiting for the daemon".into(),
        _ => String::new(),
    };
    let style = if view.fault_text().is_empty() {
        ratatui::style::Style::default()
    } else {
        ratatui::style::Style::default().fg(ratatui::style::Color::Red).add_modifier(ratatui::style::Modifier::BOLD)
    };
    f.render_widget(
        Paragraph::new(format!("{}{stale}", view.status_line()))
            .style(style)
            .block(Block::bordered().title(" galfenol monitor (q quits) ")),
        top,
    );
    let err = view
        .error_stats()
        .map_or("—".into(), |(now, max, rms)| format!("now {now:+.4} µm   max {max:.4} µm   rms {rms:.4} µm   over {} s", view.window_s));
    f.render_widget(Paragraph::new(err).block(Block::bordered().title(" tracking error |x_d − y| ")), figures);

    let [left, right] = Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(charts);
    let xd: Vec<(f64, f64)> = view.samples.iter().map(|s| (s.0, s.1)).collect();
    let y: Vec<(f64, f64)> = view.samples.iter().map(|s| (s.0, s.2)).collect();
    let e: Vec<(f64, f64)> = view.samples.iter().map(|s| (s.0, s.3)).collect();
    let tb = bounds(view.samples.iter().map(|s| s.0));
    let pb = bounds(view.samples.iter().flat_map(|s| [s.1, s.2]));
    let eb = bounds(view.samples.iter().map(|s| s.3));
    let axis_labels =
        |b: [f64; 2], digits: usize| vec![Line::from(format!("{:.*}", digits, b[0])), Line::from(format!("{:.*}", digits, b[1]))];
    let position = Chart::new(vec![
        Dataset::default()
            .name("x_d")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(Color::Cyan))
            .data(&xd),
        Dataset::default().name("y").marker(Marker::Braille).graph_type(GraphType::Line).style(Style::default().fg(Color::Yellow)).data(&y),
    ])
    .block(Block::bordered().title(" x_d and y (µm) "))
    .x_axis(Axis::default().title("t s").bounds(tb).labels(axis_labels(tb, 2)))
    .y_axis(Axis::default().bounds(pb).labels(axis_labels(pb, 3)));
    f.render_widget(position, left);
    let error = Chart::new(vec![
        Dataset::default()
            .name("error")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(Color::Red))
            .data(&e),
    ])
    .block(Block::bordered().title(" error (µm) "))
    .x_axis(Axis::default().title("t s").bounds(tb).labels(axis_labels(tb, 2)))
    .y_axis(Axis::default().bounds(eb).labels(axis_labels(eb, 4)));
    f.render_widget(error, right);

    let [lat, counts] = Layout::horizontal([Constraint::Percentage(60), Constraint::Percentage(40)]).areas(bottom);
    let rows: Vec<Row> =
        HISTOGRAMS.iter().enumerate().map(|(i, name)| Row::new(vec![name.to_string(), percentiles(&view.merged(i))])).collect();
    f.render_widget(
        Table::new(rows, [Constraint::Length(14), Constraint::Min(30)])
            .block(Block::bordered().title(format!(" latency over {} s ", view.window_s))),
        lat,
    );
    let c = view.last.map(|s| s.counters).unwrap_or_default();
    let fields = crate::command::monitor::counter_fields(&c, view.batches_lost);
    let text = fields
        .chunks(3)
        .map(|row| row.iter().map(|(label, v)| format!("{label} {v}")).collect::<Vec<_>>().join("   "))
        .collect::<Vec<_>>()
        .join("\n");
    f.render_widget(Paragraph::new(text).block(Block::bordered().title(" counters ")), counts);
}
