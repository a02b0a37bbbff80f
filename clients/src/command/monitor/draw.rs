//! The monitor's terminal drawing (ratatui): status line (and learning's, when the law learns),
//! error figures, x_d and y chart and error chart over the time base, latency percentiles per histogram, counters.
//!
//! Drawing only, from the view model (`view::View`): it never reads the bus, the keyboard or the
//! clock (the caller passes `now`), and it computes no figure the plain output does not share.

use super::view::{View, percentiles};
use galfenol_bus::telemetry::HISTOGRAMS;
use ratatui::layout::{Constraint, Layout};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::Line;
use ratatui::widgets::{Axis, Block, Chart, Dataset, GraphType, Paragraph, Row, Table};
use std::time::Instant;

/// Axis bounds around `values`, padded by 5 % (at least 1e-6); [-1, 1] when there are none.
fn bounds(values: impl Iterator<Item = f64>) -> [f64; 2] {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if !lo.is_finite() {
        return [-1.0, 1.0];
    }
    let pad = ((hi - lo) * 0.05).max(1e-6);
    [lo - pad, hi + pad]
}

/// What must catch the eye: a fault, a frozen learning.
fn warning() -> Style {
    Style::default().fg(Color::Red).add_modifier(Modifier::BOLD)
}

/// Draw `view` as it stands at `now` into the whole frame.
pub fn draw(f: &mut ratatui::Frame, view: &View, now: Instant) {
    let learning = view.learning_line();
    let header_lines = 1 + u16::from(learning.is_some());
    let [top, figures, charts, bottom] =
        Layout::vertical([Constraint::Length(2 + header_lines), Constraint::Length(3), Constraint::Min(10), Constraint::Length(8)])
            .areas(f.area());
    let status_style = if view.fault_text().is_empty() { Style::default() } else { warning() };
    let mut header = vec![Line::styled(view.header(now), status_style)];
    if let Some(l) = learning {
        header.push(Line::styled(l, if view.learning_frozen() { warning() } else { Style::default() }));
    }
    f.render_widget(Paragraph::new(header).block(Block::bordered().title(" galfenol monitor (q quits; + − 0 set the time base) ")), top);
    f.render_widget(Paragraph::new(view.error_figures()).block(Block::bordered().title(" tracking error |x_d − y| ")), figures);

    let [left, right] = Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(charts);
    let points: Vec<_> = view.chart_points().0.copied().collect();
    let xd: Vec<(f64, f64)> = points.iter().map(|p| (p.t_s, p.reference_um)).collect();
    let y: Vec<(f64, f64)> = points.iter().map(|p| (p.t_s, p.measured_um)).collect();
    let e: Vec<(f64, f64)> = points.iter().map(|p| (p.t_s, p.error_um)).collect();
    let tb = bounds(points.iter().map(|p| p.t_s));
    let pb = bounds(points.iter().flat_map(|p| [p.reference_um, p.measured_um]));
    let eb = bounds(points.iter().map(|p| p.error_um));
    let time_base = view.time_base_text();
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
    .block(Block::bordered().title(format!(" x_d and y (µm) over {time_base} ")))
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
    .block(Block::bordered().title(format!(" error (µm) over {time_base} ")))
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
    f.render_widget(Paragraph::new(view.counter_text()).block(Block::bordered().title(" counters ")), counts);
}

#[cfg(test)]
mod tests {
    use super::*;
    use ratatui::Terminal;
    use ratatui::backend::TestBackend;

    #[test]
    fn bounds_pad_the_range_and_default_when_empty() {
        assert_eq!(bounds(std::iter::empty()), [-1.0, 1.0]);
        assert_eq!(bounds([0.0, 10.0].into_iter()), [-0.5, 10.5]);
        let [lo, hi] = bounds([3.0, 3.0].into_iter());
        assert!(lo < 3.0 && hi > 3.0, "a flat series still gets a range: [{lo}, {hi}]");
    }

    #[test]
    fn an_empty_view_draws_its_panels_and_waits_for_the_daemon() {
        let view = View::new(2.0);
        let mut terminal = Terminal::new(TestBackend::new(140, 30)).unwrap();
        terminal.draw(|f| draw(f, &view, Instant::now())).unwrap();
        let text: String = terminal.backend().buffer().content().iter().map(|c| c.symbol()).collect();
        for panel in [
            " galfenol monitor (q quits; + − 0 set the time base) ",
            " tracking error |x_d − y| ",
            " x_d and y (µm) over 2.0 s ",
            " error (µm) over 2.0 s ",
            " latency over 2 s ",
            " counters ",
        ] {
            assert!(text.contains(panel), "{panel} missing");
        }
        assert!(text.contains("waiting for the daemon"));
        assert!(text.contains("ticks 0   on time 0   late 0"));
        assert!(!text.contains("learning:"), "no learning line without a snapshot");
    }

    /// The header's text and whether its first cell is drawn in the warning style, row by row.
    fn header_rows(view: &View) -> Vec<(String, bool)> {
        let mut terminal = Terminal::new(TestBackend::new(400, 30)).unwrap();
        terminal.draw(|f| draw(f, view, Instant::now())).unwrap();
        let buffer = terminal.backend().buffer();
        (1..3)
            .map(|y| {
                let row: String = (1..399).map(|x| buffer[(x, y)].symbol()).collect();
                (row.trim_end().to_owned(), buffer[(1, y)].fg == Color::Red && buffer[(1, y)].modifier.contains(Modifier::BOLD))
            })
            .collect()
    }

    #[test]
    fn learning_shows_under_the_status_and_stands_out_when_frozen() {
        use galfenol_bus::PROTOCOL_VERSION;
        use galfenol_bus::telemetry::{StatusFlags, StatusSnapshot, fixed};
        // SAFETY: a plain-old-data message type, for which all-zero bytes are a valid value.
        let mut s: Box<StatusSnapshot> = Box::new(unsafe { std::mem::zeroed() });
        s.protocol_version = PROTOCOL_VERSION;
        s.controller = fixed("hobdob");
        s.learning.phase = 3;
        s.learning.period_ticks = 100;
        let mut view = View::new(2.0);
        view.status.push(&s, Instant::now());
        let rows = header_rows(&view);
        assert!(rows[1].0.starts_with("learning: converged, iteration 0 (period 100 ticks)"), "{rows:?}");
        assert!(!rows[0].1 && !rows[1].1, "nothing to warn of: {rows:?}");
        s.learning.phase = 4;
        s.flags = StatusFlags::LEARNING_FROZEN;
        view.status.push(&s, Instant::now());
        let rows = header_rows(&view);
        assert!(rows[1].0.starts_with("learning: FROZEN (divergence): correction withdrawn"), "{rows:?}");
        assert!(!rows[0].1 && rows[1].1, "the learning line, only it, in the warning style: {rows:?}");
        s.learning.phase = 0;
        s.flags = 0;
        view.status.push(&s, Instant::now());
        let rows = header_rows(&view);
        assert!(rows[1].0.starts_with('─') || rows[1].0.starts_with('└'), "the panel ends after the status line: {rows:?}");
    }
}
