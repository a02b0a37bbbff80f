//! `galfenol monitor`: watch a running daemon. A TUI (ratatui) with the tracking error now / max /
//! rms over a window, x_d and y and the error on charts, latency percentiles per histogram, the
//! counters, the real-time status and learning control's state (when the law learns); or
//! `--plain`, one line per second for logs and scripts.
//!
//! This module is the command: its arguments, attaching, and the loop that takes what arrived on
//! the bus into the view model (`view`) and shows it, drawn (`draw`) or as a plain line. It never
//! formats a figure itself, and it never affects the daemon: attaches and detaches at any time, as
//! many at once as the daemon allows.

mod draw;
mod view;

use crate::cli::MonitorArgs;
use crate::exit::BadInput;
use crate::telemetry::Client;
use ratatui::crossterm::event::{self, Event, KeyCode};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use view::View;

pub fn run(args: MonitorArgs) -> anyhow::Result<()> {
    let Some(mut client) = Client::attach(&args.daemon.instance, "galfenol-monitor")? else {
        return Err(BadInput(format!(
            "no daemon is running for instance \"{}\" (it has no telemetry services); start one with scripts/run or galfenold --instance {}",
            args.daemon.instance, args.daemon.instance
        ))
        .into());
    };
    if !(args.window_s.is_finite() && args.window_s > 0.0) {
        return Err(BadInput(format!("--window-s must be a positive number of seconds, got {}", args.window_s)).into());
    }
    let stop = galfenol_edge::stop_on_signals()?;
    let mut view = View::new(args.window_s);
    if args.plain { plain(&mut client, &mut view, &stop, args.lines) } else { tui(&mut client, &mut view, &stop) }
}

/// Take every snapshot and batch queued on the bus into `view`.
fn refresh(client: &mut Client, view: &mut View) -> anyhow::Result<()> {
    client.poll(|s, _lost| view.status.push(s, Instant::now()), |b, lost| view.trace.push(b, lost))
}

/// `--plain`: one line a second (refreshing every 20 ms in between), `lines` of them or until a
/// signal.
fn plain(client: &mut Client, view: &mut View, stop: &AtomicBool, lines: Option<u64>) -> anyhow::Result<()> {
    use std::io::Write;
    let mut printed = 0u64;
    let started = Instant::now();
    while !stop.load(Ordering::Relaxed) && lines.is_none_or(|n| printed < n) {
        let until = Instant::now() + Duration::from_secs(1);
        while Instant::now() < until && !stop.load(Ordering::Relaxed) {
            refresh(client, view)?;
            std::thread::sleep(Duration::from_millis(20));
        }
        println!("{}", view.plain_line(Instant::now(), started));
        let _ = std::io::stdout().flush();
        printed += 1;
    }
    Ok(())
}

/// The TUI: refresh and redraw every 100 ms until `q`, Esc or a signal (`+` and `-` halve and
/// double the periods of the reference on the charts, `0` goes back to 4); the terminal is restored
/// whatever happens.
fn tui(client: &mut Client, view: &mut View, stop: &AtomicBool) -> anyhow::Result<()> {
    let mut terminal = ratatui::init();
    let result = (|| -> anyhow::Result<()> {
        while !stop.load(Ordering::Relaxed) {
            refresh(client, view)?;
            terminal.draw(|f| draw::draw(f, view, Instant::now()))?;
            if event::poll(Duration::from_millis(100))?
                && let Event::Key(k) = event::read()?
            {
                match k.code {
                    KeyCode::Char('q') | KeyCode::Esc => break,
                    KeyCode::Char('+' | '=') => view.time_base.narrow(),
                    KeyCode::Char('-' | '_') => view.time_base.widen(),
                    KeyCode::Char('0') => view.time_base = Default::default(),
                    _ => {}
                }
            }
        }
        Ok(())
    })();
    ratatui::restore();
    result
}
