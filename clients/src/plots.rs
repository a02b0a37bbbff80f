//! Figures for publication, PNG and SVG from one drawing: tracking (reference and output above,
//! error below, as the paper's Fig. 9–11), the hysteresis loop (Fig. 8: displacement against
//! current, and output against reference, with and without compensation), a latency
//! percentile plot, learning control's error per period (log scale), and per-tick tracking error
//! against latency (the load test; PNG only). Drawing only: the data comes from `command::plot`
//! and `command::loadtest`.
//!
//! Text needs a TrueType font, loaded once from the usual system paths (no fontconfig).

use anyhow::{Context, bail};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Width and height of every figure, in pixels (PNG) or user units (SVG).
pub const SIZE: (u32, u32) = (1200, 800);

const FONT_PATHS: [&str; 5] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/liberation-sans/LiberationSans-Regular.ttf",
];

/// Register a sans-serif font with plotters (once).
pub fn ensure_font() -> anyhow::Result<()> {
    static FONT: OnceLock<Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let path = std::env::var_os("GALFENOL_FONT")
            .map(PathBuf::from)
            .into_iter()
            .chain(FONT_PATHS.iter().map(PathBuf::from))
            .find(|p| p.exists());
        let Some(path) = path else {
            return Err(format!(
                "no TrueType font found (tried {}); install Debian's fonts-dejavu-core or set GALFENOL_FONT to a .ttf file",
                FONT_PATHS.join(", ")
            ));
        };
        let bytes = std::fs::read(&path).map_err(|e| format!("reading {}: {e}", path.display()))?;
        plotters::style::register_font("sans-serif", FontStyle::Normal, Box::leak(bytes.into_boxed_slice()))
            .map_err(|_| format!("{} is not a usable font", path.display()))
    })
    .clone()
    .map_err(anyhow::Error::msg)
}

/// One named line.
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

const COLORS: [RGBColor; 5] =
    [RGBColor(31, 119, 180), RGBColor(214, 39, 40), RGBColor(44, 160, 44), RGBColor(148, 103, 189), RGBColor(255, 127, 14)];

/// Above this many points a series is drawn 1 px wide.
const DENSE_POINTS: usize = 2000;

fn range(series: &[&Series], axis: impl Fn(&(f64, f64)) -> f64) -> std::ops::Range<f64> {
    let (lo, hi) = series
        .iter()
        .flat_map(|s| s.points.iter())
        .map(&axis)
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if !lo.is_finite() {
        return 0.0..1.0;
    }
    let pad = ((hi - lo) * 0.05).max(1e-12);
    (lo - pad)..(hi + pad)
}

fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[&Series],
) -> anyhow::Result<()> {
    let xr = range(series, |p| p.0);
    let yr = range(series, |p| p.1);
    let mut builder = ChartBuilder::on(area);
    builder.caption(title, ("sans-serif", 26)).margin(12).x_label_area_size(50).y_label_area_size(80);
    let mut chart = builder.build_cartesian_2d(xr, yr).map_err(|e| anyhow::anyhow!("{e}"))?;
    chart.configure_mesh().x_desc(x_label).y_desc(y_label).label_style(("sans-serif", 16)).draw().map_err(|e| anyhow::anyhow!("{e}"))?;
    for (i, s) in series.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        // Dense series are drawn 1 px wide: plotters' wide lines overshoot their ends on steep
        // segments, by far more than a pixel.
        let width = if s.points.len() > DENSE_POINTS { 1 } else { 2 };
        chart
            .draw_series(LineSeries::new(
                s.points.iter().copied().filter(|p| p.0.is_finite() && p.1.is_finite()),
                color.stroke_width(width),
            ))
            .map_err(|e| anyhow::anyhow!("{e}"))?
            .label(s.name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(3)));
    }
    legend(&mut chart)
}

/// The series labels of every figure: one style.
fn legend<'a, DB: DrawingBackend + 'a, CT: plotters::coord::CoordTranslate>(chart: &mut ChartContext<'a, DB, CT>) -> anyhow::Result<()> {
    legend_at(chart, SeriesLabelPosition::MiddleRight)
}

/// [`legend`] at `position`.
fn legend_at<'a, DB: DrawingBackend + 'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
) -> anyhow::Result<()> {
    chart
        .configure_series_labels()
        .position(position)
        .label_font(("sans-serif", 16))
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| anyhow::anyhow!("{e}"))
}

/// Draw `f` into `<stem>.png` and `<stem>.svg`; returns both paths.
fn both(
    stem: &Path,
    f: impl Fn(&DrawingArea<BitMapBackend<'_>, Shift>) -> anyhow::Result<()> + Copy,
    g: impl Fn(&DrawingArea<SVGBackend<'_>, Shift>) -> anyhow::Result<()>,
) -> anyhow::Result<Vec<PathBuf>> {
    ensure_font()?;
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    // Each drawn into a temporary file and renamed into place: an old figure stays whole.
    galfenol_trace::durable::replace_with(&png, |tmp| -> anyhow::Result<()> {
        let root = BitMapBackend::new(tmp, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
        f(&root)?;
        root.present().map_err(|e| anyhow::anyhow!("{e}"))
    })
    .map_err(anyhow::Error::msg)?;
    galfenol_trace::durable::replace_with(&svg, |tmp| -> anyhow::Result<()> {
        let root = SVGBackend::new(tmp, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
        g(&root)?;
        root.present().map_err(|e| anyhow::anyhow!("{e}"))
    })
    .map_err(anyhow::Error::msg)?;
    Ok(vec![png, svg])
}

/// Fig. 9–11: x_d and y (µm) against t above, the error (µm) below.
pub fn tracking(stem: &Path, title: &str, reference: &Series, output: &Series, error: &Series) -> anyhow::Result<Vec<PathBuf>> {
    if reference.points.is_empty() {
        bail!("no samples to plot for {title}");
    }
    macro_rules! body {
        ($root:expr) => {{
            let (top, bottom) = $root.split_vertically(SIZE.1 * 3 / 5);
            panel(&top, title, "t [s]", "displacement [µm]", &[reference, output])?;
            panel(&bottom, "tracking error", "t [s]", "x_d − y [µm]", &[error])?;
            Ok(())
        }};
    }
    both(stem, |root| body!(root), |root| body!(root))
}

/// Fig. 8: displacement against current (left) and output against reference (right), one line per
/// controller (with and without compensation).
pub fn hysteresis(stem: &Path, current_loops: &[Series], io_loops: &[Series]) -> anyhow::Result<Vec<PathBuf>> {
    if current_loops.is_empty() && io_loops.is_empty() {
        bail!("no traces to draw the hysteresis loop from");
    }
    let a: Vec<&Series> = current_loops.iter().collect();
    let b: Vec<&Series> = io_loops.iter().collect();
    macro_rules! body {
        ($root:expr) => {{
            let (left, right) = $root.split_horizontally(SIZE.0 / 2);
            panel(&left, "hysteresis: displacement vs current", "current Î [A]", "displacement y [µm]", &a)?;
            panel(&right, "output vs reference", "reference x_d [µm]", "output y [µm]", &b)?;
            Ok(())
        }};
    }
    both(stem, |root| body!(root), |root| body!(root))
}

/// Latency percentile spectrum: latency (µs) against log10(1 / (1 − percentile)).
pub fn latency(stem: &Path, title: &str, spectra: &[Series]) -> anyhow::Result<Vec<PathBuf>> {
    if spectra.iter().all(|s| s.points.is_empty()) {
        bail!("no latency samples to plot");
    }
    let s: Vec<&Series> = spectra.iter().collect();
    both(
        stem,
        |root| panel(root, title, "percentile: log10(1/(1−p)), 1 = p90, 2 = p99, 3 = p99.9", "latency [µs]", &s),
        |root| panel(root, title, "percentile: log10(1/(1−p)), 1 = p90, 2 = p99, 3 = p99.9", "latency [µs]", &s),
    )
}

/// Whether `v` can be drawn on a log axis (not NaN, not infinite, above 0).
pub fn on_log_axis(v: f64) -> bool {
    v.is_finite() && v > 0.0
}

/// One controller's error per learned period: (period index, max |error| in µm).
pub struct PeriodErrors {
    pub controller: String,
    /// max |x_d − y_true| per period.
    pub true_max_um: Vec<(f64, f64)>,
    /// max |x_d − y_meas| per period.
    pub measured_max_um: Vec<(f64, f64)>,
}

/// The values m × 10ⁿ in `range` (positive), for m in `mantissas`, ascending; each the double
/// nearest it (so that it prints as written: 0.002, not 0.0020000000000000005).
fn log_ticks(range: &std::ops::Range<f64>, mantissas: &[f64]) -> Vec<f64> {
    let (lo, hi) = (range.start.log10().floor() as i32, range.end.log10().ceil() as i32);
    (lo..=hi)
        .flat_map(|n| mantissas.iter().map(move |m| if n < 0 { m / 10f64.powi(-n) } else { m * 10f64.powi(n) }))
        .filter(|v| range.contains(v))
        .collect()
}

/// Learning control (DESIGN §9): max |error| per period (µm, log scale) against the period
/// index, one colour per controller, the true error solid and the measured one dashed. Points
/// that a log axis cannot show (NaN: no true position; 0) are left out; a figure with none is an
/// error naming it (nothing is written).
pub fn learning(stem: &Path, title: &str, curves: &[PeriodErrors]) -> anyhow::Result<Vec<PathBuf>> {
    let usable = |p: &&(f64, f64)| p.0.is_finite() && on_log_axis(p.1);
    let points = || curves.iter().flat_map(|c| c.true_max_um.iter().chain(&c.measured_max_um)).filter(usable);
    let (x_lo, x_hi, y_lo, y_hi) = points().fold((f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY), |r, p| {
        (r.0.min(p.0), r.1.max(p.0), r.2.min(p.1), r.3.max(p.1))
    });
    // (A range that is not finite would make plotters look for axis ticks forever.)
    if !(x_lo.is_finite() && x_hi.is_finite() && y_lo.is_finite() && y_hi.is_finite()) {
        bail!("no period with a finite, positive max error to plot in {}", stem.display());
    }
    // Half a period either side; a decade's tenth either side on the log axis.
    let x_range = (x_lo - 0.5)..(x_hi + 0.5);
    let y_range = (y_lo / 1.25)..(y_hi * 1.25);
    // Labels at 1, 2 and 5 × 10ⁿ (every digit if that leaves fewer than two), lines at every
    // digit: plotters' own log ticks repeat each decade's first label.
    let ticks = |mantissas: &[f64]| log_ticks(&y_range, mantissas);
    let mut bold = ticks(&[1.0, 2.0, 5.0]);
    let light = ticks(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]);
    if bold.len() < 2 {
        bold = light.clone();
    }
    macro_rules! body {
        ($root:expr) => {{
            let e = |e| anyhow::anyhow!("{e}");
            let mut builder = ChartBuilder::on($root);
            builder.caption(title, ("sans-serif", 26)).margin(12).x_label_area_size(50).y_label_area_size(80);
            let y_axis = y_range.clone().log_scale().with_key_points(bold.clone()).with_light_points(light.clone());
            let mut chart = builder.build_cartesian_2d(x_range.clone(), y_axis).map_err(e)?;
            chart
                .configure_mesh()
                .x_desc("period")
                .y_desc("max error per period [µm] (log scale)")
                .x_label_formatter(&|v| format!("{v:.0}"))
                .y_label_formatter(&|v| format!("{v}"))
                .label_style(("sans-serif", 16))
                .draw()
                .map_err(e)?;
            for (i, c) in curves.iter().enumerate() {
                let color = COLORS[i % COLORS.len()];
                let sorted = |points: &[(f64, f64)]| {
                    let mut v: Vec<(f64, f64)> = points.iter().filter(usable).copied().collect();
                    v.sort_by(|a, b| a.0.total_cmp(&b.0));
                    v
                };
                chart
                    .draw_series(LineSeries::new(sorted(&c.true_max_um), color.stroke_width(2)))
                    .map_err(e)?
                    .label(format!("{} true", c.controller))
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(3)));
                chart
                    .draw_series(DashedLineSeries::new(sorted(&c.measured_max_um), 8, 5, color.stroke_width(2)))
                    .map_err(e)?
                    .label(format!("{} measured", c.controller))
                    .legend(move |(x, y)| {
                        plotters::element::DashedPathElement::new(vec![(x, y), (x + 20, y)], 6, 3, color.stroke_width(3))
                    });
            }
            // Errors fall from the upper left: the lower left is where the curves are not.
            legend_at(&mut chart, SeriesLabelPosition::LowerLeft)
        }};
    }
    both(stem, |root| body!(root), |root| body!(root))
}

/// A scatter of per-tick |tracking error| (µm, linear) against end-to-end latency (µs, log
/// scale), one colour per series, into `png` only: a run has tens of thousands of ticks per
/// series, too many elements for a useful SVG. Returns the path written.
pub fn error_vs_latency(png: &Path, title: &str, error_label: &str, series: &[Series]) -> anyhow::Result<PathBuf> {
    let usable = |p: &&(f64, f64)| p.0.is_finite() && p.0 > 0.0 && p.1.is_finite();
    if series.iter().all(|s| s.points.iter().filter(usable).count() == 0) {
        bail!("no ticks with both a latency and an error to plot in {}", png.display());
    }
    ensure_font()?;
    let (lo_us, hi_us) = series
        .iter()
        .flat_map(|s| s.points.iter().filter(usable))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| (lo.min(p.0), hi.max(p.0)));
    let top_um = series.iter().flat_map(|s| s.points.iter().filter(usable)).map(|p| p.1.abs()).fold(0.0, f64::max);
    // A decade's tenth either side on the log axis; 5 % head-room on the error axis.
    let x_range = (lo_us / 1.25)..(hi_us * 1.25);
    let y_range = 0.0..(top_um * 1.05).max(1e-12);
    {
        let root = BitMapBackend::new(png, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
        let mut builder = ChartBuilder::on(&root);
        builder.caption(title, ("sans-serif", 26)).margin(12).x_label_area_size(50).y_label_area_size(80);
        let mut chart = builder.build_cartesian_2d(x_range.log_scale(), y_range).map_err(|e| anyhow::anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .x_desc("end-to-end latency, sent − release [µs] (log scale)")
            .y_desc(error_label)
            .label_style(("sans-serif", 16))
            .draw()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        // The last series is drawn first, so the first (the load test's idle profile, the
        // smallest errors) stays visible on top; colours follow the series order.
        for (i, s) in series.iter().enumerate().rev() {
            let color = COLORS[i % COLORS.len()];
            chart
                .draw_series(s.points.iter().filter(usable).map(|&(x, y)| Circle::new((x, y.abs()), 2, color.filled())))
                .map_err(|e| anyhow::anyhow!("{e}"))?
                .label(s.name.clone())
                .legend(move |(x, y)| Circle::new((x + 10, y), 5, color.filled()));
        }
        legend(&mut chart)?;
        root.present().with_context(|| format!("writing {}", png.display()))?;
    }
    Ok(png.to_path_buf())
}

/// One panel of a Bode plot: a measured response with its uncertainty and model responses.
pub struct BodePanel {
    pub title: String,
    /// Unit of the response, for the magnitude axis ("A/V", "µm/V").
    pub unit: String,
    /// (frequency Hz, response, standard deviation of the response).
    pub measured: Vec<(f64, num_complex::Complex64, f64)>,
    /// Named model responses at the same lines.
    pub models: Vec<(String, Vec<(f64, num_complex::Complex64)>)>,
}

/// Phase in degrees, unwrapped along the list.
fn unwrapped_deg(values: impl Iterator<Item = num_complex::Complex64>) -> Vec<f64> {
    let mut out: Vec<f64> = Vec::new();
    for v in values {
        let mut p = v.arg().to_degrees();
        if let Some(&last) = out.last() {
            while p - last > 180.0 {
                p -= 360.0;
            }
            while p - last < -180.0 {
                p += 360.0;
            }
        }
        out.push(p);
    }
    out
}

fn bode_panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, p: &BodePanel) -> anyhow::Result<()> {
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("{e}");
    let (top, bottom) = area.split_vertically(SIZE.1 * 3 / 5);
    let (f_lo, f_hi) = p.measured.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), m| (lo.min(m.0), hi.max(m.0)));
    let f_range = (f_lo / 1.1)..(f_hi * 1.1);
    let db = |v: f64| 20.0 * v.max(1e-300).log10();
    // Magnitude, with the ±2σ band of the measurement.
    let upper: Vec<(f64, f64)> = p.measured.iter().map(|m| (m.0, db(m.1.norm() + 2.0 * m.2))).collect();
    let lower: Vec<(f64, f64)> = p.measured.iter().map(|m| (m.0, db((m.1.norm() - 2.0 * m.2).max(m.1.norm() * 0.1)))).collect();
    let mags: Vec<f64> =
        upper.iter().chain(&lower).map(|q| q.1).chain(p.models.iter().flat_map(|(_, c)| c.iter().map(|q| db(q.1.norm())))).collect();
    let (m_lo, m_hi) = mags.iter().filter(|v| v.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    // (A range that is not finite would make plotters look for axis ticks forever.)
    if !(m_lo.is_finite() && m_hi.is_finite() && f_lo.is_finite() && f_hi.is_finite() && f_lo > 0.0) {
        bail!("{}: no finite response to plot", p.title);
    }
    let mut chart = ChartBuilder::on(&top)
        .caption(&p.title, ("sans-serif", 24))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(f_range.clone().log_scale(), (m_lo - 2.0)..(m_hi + 2.0))
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("frequency [Hz]")
        .y_desc(format!("|G| [dB re 1 {}]", p.unit))
        .x_labels(6)
        .x_label_formatter(&|v| format!("{v:.0}"))
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(e)?;
    let band: Vec<(f64, f64)> = upper.iter().copied().chain(lower.iter().rev().copied()).collect();
    chart
        .draw_series(std::iter::once(Polygon::new(band, COLORS[0].mix(0.25).filled())))
        .map_err(e)?
        .label("measured ± 2σ")
        .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 20, y + 5)], COLORS[0].mix(0.25).filled()));
    chart
        .draw_series(p.measured.iter().map(|m| Circle::new((m.0, db(m.1.norm())), 3, COLORS[0].filled())))
        .map_err(e)?
        .label("measured")
        .legend(|(x, y)| Circle::new((x + 10, y), 4, COLORS[0].filled()));
    for (i, (name, curve)) in p.models.iter().enumerate() {
        let color = COLORS[(i + 1) % COLORS.len()];
        chart
            .draw_series(LineSeries::new(curve.iter().map(|q| (q.0, db(q.1.norm()))), color.stroke_width(2)))
            .map_err(e)?
            .label(name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(3)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerLeft)
        .label_font(("sans-serif", 16))
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;
    // Phase.
    let measured_phase = unwrapped_deg(p.measured.iter().map(|m| m.1));
    let model_phases: Vec<Vec<f64>> = p.models.iter().map(|(_, c)| unwrapped_deg(c.iter().map(|q| q.1))).collect();
    let all = measured_phase.iter().chain(model_phases.iter().flatten());
    let (p_lo, p_hi) = all.filter(|v| v.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    if !(p_lo.is_finite() && p_hi.is_finite()) {
        bail!("{}: no finite phase to plot", p.title);
    }
    let mut chart = ChartBuilder::on(&bottom)
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(f_range.log_scale(), (p_lo - 10.0)..(p_hi + 10.0))
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("frequency [Hz]")
        .y_desc("phase [°]")
        .x_labels(6)
        .x_label_formatter(&|v| format!("{v:.0}"))
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(e)?;
    chart.draw_series(p.measured.iter().zip(&measured_phase).map(|(m, &ph)| Circle::new((m.0, ph), 3, COLORS[0].filled()))).map_err(e)?;
    for (i, ((_, curve), phase)) in p.models.iter().zip(&model_phases).enumerate() {
        let color = COLORS[(i + 1) % COLORS.len()];
        chart.draw_series(LineSeries::new(curve.iter().zip(phase).map(|(q, &ph)| (q.0, ph)), color.stroke_width(2))).map_err(e)?;
    }
    Ok(())
}

/// Bode plots side by side (one panel per measured response), magnitude above phase, the
/// measurement as points in its ±2σ band, the models as lines.
pub fn bode(stem: &Path, panels: &[BodePanel]) -> anyhow::Result<Vec<PathBuf>> {
    if panels.is_empty() || panels.iter().any(|p| p.measured.is_empty()) {
        bail!("no frequency response to plot");
    }
    macro_rules! body {
        ($root:expr) => {{
            let areas = $root.split_evenly((1, panels.len()));
            for (area, p) in areas.iter().zip(panels) {
                bode_panel(area, p)?;
            }
            Ok(())
        }};
    }
    both(stem, |root| body!(root), |root| body!(root))
}

/// Named panels of lines in a grid of `(rows, columns)`, filled row by row: (title, x label, y
/// label, series).
pub fn grid(stem: &Path, layout: (usize, usize), panels: &[(String, String, String, Vec<Series>)]) -> anyhow::Result<Vec<PathBuf>> {
    if panels.iter().all(|p| p.3.iter().all(|s| s.points.is_empty())) {
        bail!("nothing to plot in {}", stem.display());
    }
    macro_rules! body {
        ($root:expr) => {{
            let areas = $root.split_evenly(layout);
            for (area, (title, x, y, series)) in areas.iter().zip(panels) {
                let s: Vec<&Series> = series.iter().collect();
                panel(area, title, x, y, &s)?;
            }
            Ok(())
        }};
    }
    both(stem, |root| body!(root), |root| body!(root))
}

/// The percentile spectrum of a histogram (ns) as points (log10(1/(1−p)), µs).
pub fn spectrum(h: &hdrhistogram::Histogram<u64>) -> Vec<(f64, f64)> {
    let mut points = Vec::new();
    let mut q: f64 = 0.0;
    while q < 0.99999 {
        points.push(((1.0 / (1.0 - q)).log10(), h.value_at_quantile(q) as f64 / 1e3));
        q = 1.0 - (1.0 - q) * 0.9;
    }
    points.push((5.0, h.max() as f64 / 1e3));
    points
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sine(n: usize, a: f64, phase: f64) -> Series {
        Series { name: format!("a{a}"), points: (0..n).map(|k| (k as f64 * 1e-3, a * (k as f64 * 0.01 + phase).sin())).collect() }
    }

    /// Decode a PNG: (width, height, number of distinct pixel values).
    fn inspect_png(path: &Path) -> (u32, u32, usize) {
        let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).unwrap();
        let px = info.color_type.samples();
        let distinct: std::collections::HashSet<&[u8]> = buf[..info.buffer_size()].chunks(px).collect();
        (info.width, info.height, distinct.len())
    }

    #[test]
    fn figures_have_the_size_and_are_not_blank() {
        if ensure_font().is_err() {
            eprintln!("no font on this machine: scripts/test installs fonts-dejavu-core");
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        let files = tracking(&dir.path().join("t"), "test", &sine(500, 2.0, 0.0), &sine(500, 1.9, 0.05), &sine(500, 0.1, 1.0)).unwrap();
        assert_eq!(files.len(), 2);
        let (w, h, colors) = inspect_png(&files[0]);
        assert_eq!((w, h), SIZE);
        assert!(colors > 4, "a blank figure has one or two colours, this has {colors}");
        let svg = std::fs::read_to_string(&files[1]).unwrap();
        assert!(svg.contains("<svg") && svg.contains("polyline") && svg.contains("tracking error"), "SVG has lines and text");
        let files = hysteresis(&dir.path().join("h"), &[sine(300, 1.0, 0.0)], &[sine(300, 2.0, 0.3)]).unwrap();
        assert_eq!(inspect_png(&files[0]).0, SIZE.0);
    }

    /// Does the decoded PNG at `path` hold a pixel of exactly `c`?
    fn has_colour(path: &Path, c: RGBColor) -> bool {
        let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).unwrap();
        let px = info.color_type.samples();
        buf[..info.buffer_size()].chunks(px).any(|p| p[..3] == [c.0, c.1, c.2])
    }

    #[test]
    fn error_vs_latency_png_has_the_size_and_one_colour_per_series() {
        if ensure_font().is_err() {
            eprintln!("no font on this machine: scripts/test installs fonts-dejavu-core");
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        let cloud = |n: usize, base_us: f64, error_um: f64| {
            (0..n).map(|k| (base_us + (k % 97) as f64, error_um * (1.0 + (k % 13) as f64 / 13.0))).collect::<Vec<_>>()
        };
        let series = [
            Series { name: "idle".into(), points: cloud(2000, 12.0, 0.004) },
            // Unusable points (no latency, non-finite error) are left out, not drawn at the edge.
            Series { name: "cpu".into(), points: [cloud(2000, 40.0, 0.008), vec![(0.0, 1.0), (f64::NAN, 1.0), (50.0, f64::NAN)]].concat() },
        ];
        let png_path = dir.path().join("e.png");
        let written = error_vs_latency(&png_path, "test", "|x_d − y_true| [µm]", &series).unwrap();
        assert_eq!(written, png_path);
        let (w, h, colours) = inspect_png(&png_path);
        assert_eq!((w, h), SIZE);
        assert!(colours > 4, "a blank figure has one or two colours, this has {colours}");
        assert!(has_colour(&png_path, COLORS[0]) && has_colour(&png_path, COLORS[1]), "both series are drawn in their colours");
        assert!(!has_colour(&png_path, COLORS[2]), "no third series");
        assert!(!dir.path().join("e.svg").exists(), "PNG only");
    }

    #[test]
    fn error_vs_latency_refuses_an_empty_plot_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("empty.png");
        let e = error_vs_latency(&path, "t", "e", &[Series { name: "idle".into(), points: vec![(0.0, 1.0)] }]).unwrap_err();
        assert!(e.to_string().contains("empty.png"), "{e}");
        assert!(!path.exists());
    }

    #[test]
    fn learning_figure_draws_each_controller_in_its_colour_and_skips_what_a_log_axis_cannot_show() {
        if ensure_font().is_err() {
            eprintln!("no font on this machine: scripts/test installs fonts-dejavu-core");
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        let falling = |from_um: f64| (0..30).map(|k| (k as f64, from_um * 0.9f64.powi(k))).collect::<Vec<_>>();
        let curves = [
            PeriodErrors {
                controller: "hobdob".into(),
                // NaN (no true position) and 0 are left out, not drawn at the edge.
                true_max_um: [falling(0.017), vec![(30.0, f64::NAN), (31.0, 0.0)]].concat(),
                measured_max_um: falling(0.02),
            },
            PeriodErrors { controller: "hob".into(), true_max_um: falling(0.05), measured_max_um: vec![] },
        ];
        let files = learning(&dir.path().join("l"), "learning", &curves).unwrap();
        let (w, h, colours) = inspect_png(&files[0]);
        assert_eq!((w, h), SIZE);
        assert!(colours > 4, "a blank figure has one or two colours, this has {colours}");
        assert!(has_colour(&files[0], COLORS[0]) && has_colour(&files[0], COLORS[1]), "both controllers are drawn in their colours");
        assert!(!has_colour(&files[0], COLORS[2]), "a controller's measured error shares its colour");
        let svg = std::fs::read_to_string(&files[1]).unwrap();
        assert!(svg.contains("hobdob measured") && svg.contains("hob true"), "legend names the series");
    }

    #[test]
    fn log_ticks_are_round_and_inside_the_range() {
        assert_eq!(log_ticks(&(0.0008..0.03), &[1.0, 2.0, 5.0]), [0.001, 0.002, 0.005, 0.01, 0.02]);
        assert_eq!(log_ticks(&(3.0..25.0), &[1.0, 2.0, 5.0]), [5.0, 10.0, 20.0]);
        assert_eq!(log_ticks(&(0.0068..0.0106), &[1.0, 2.0, 5.0]), [0.01]);
        assert_eq!(log_ticks(&(0.0068..0.0106), &[1.0, 7.0, 8.0, 9.0]), [0.007, 0.008, 0.009, 0.01]);
        assert_eq!(format!("{}", log_ticks(&(0.0015..0.0025), &[2.0])[0]), "0.002");
    }

    #[test]
    fn learning_figure_refuses_a_figure_with_no_finite_point_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let curves = [PeriodErrors {
            controller: "hobdob".into(),
            true_max_um: vec![(0.0, f64::NAN), (1.0, f64::INFINITY)],
            measured_max_um: vec![(f64::NAN, 1.0), (2.0, 0.0)],
        }];
        let e = learning(&dir.path().join("nothing"), "learning", &curves).unwrap_err();
        assert!(e.to_string().contains("nothing"), "{e}");
        assert!(!dir.path().join("nothing.png").exists() && !dir.path().join("nothing.svg").exists());
        assert!(learning(&dir.path().join("none"), "learning", &[]).is_err());
    }

    #[test]
    fn spectrum_is_monotone() {
        let mut h = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 1_000_000_000, 3).unwrap();
        for v in 1..10_000u64 {
            h.record(v * 100).unwrap();
        }
        let s = spectrum(&h);
        assert!(s.windows(2).all(|w| w[1].0 > w[0].0 && w[1].1 >= w[0].1));
    }
}
