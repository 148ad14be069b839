//! SVG figures, rendered headlessly with plotters. Every figure carries a
//! caption line (scene name, seed, program version) and is written next to
//! the CSV it plots, atomically.

use ductmix_core::output::{CsvTable, write_atomic};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;

pub mod ticks;

use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint, Ranged};
use ticks::Ticks;

/// A linear axis over [lo, hi] whose ticks are given (bold: labelled,
/// light: minor grid lines), so that the labels are ours (`ticks`).
#[derive(Debug, Clone)]
struct TickedAxis {
    lo: f64,
    hi: f64,
    bold: Vec<f64>,
    light: Vec<f64>,
}

impl TickedAxis {
    fn new(lo: f64, hi: f64, t: &Ticks) -> Self {
        Self {
            lo,
            hi,
            bold: t.positions.clone(),
            light: t.minor.clone(),
        }
    }
}

impl Ranged for TickedAxis {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, v: &f64, limit: (i32, i32)) -> i32 {
        if self.hi == self.lo {
            return (limit.0 + limit.1) / 2;
        }
        let t = (v - self.lo) / (self.hi - self.lo);
        let len = limit.1 - limit.0;
        if !t.is_finite() {
            return if t > 0.0 { limit.1 } else { limit.0 };
        }
        if len >= 0 {
            limit.0 + (len as f64 * t + 1e-3).floor() as i32
        } else {
            limit.0 + (len as f64 * t - 1e-3).ceil() as i32
        }
    }

    fn key_points<H: KeyPointHint>(&self, hint: H) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            self.light.clone()
        } else {
            self.bold.clone()
        }
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.lo..self.hi
    }
}

/// One curve or point set.
#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    /// Draw markers instead of a line.
    pub markers: bool,
    /// The standard error of each point's y (empty: none), drawn as a bar
    /// of ±1 standard error.
    pub y_err: Vec<f64>,
    /// Series of one group share a colour (points and the fit through
    /// them); a series without a group has a colour of its own.
    pub group: Option<String>,
}

impl Series {
    pub fn line(name: &str, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            points,
            markers: false,
            y_err: Vec::new(),
            group: None,
        }
    }
    pub fn markers(name: &str, points: Vec<(f64, f64)>) -> Self {
        Self {
            markers: true,
            ..Self::line(name, points)
        }
    }
    /// With ±1 standard-error bars (one per point).
    pub fn with_errors(mut self, y_err: Vec<f64>) -> Self {
        self.y_err = y_err;
        self
    }
    /// In a colour group.
    pub fn in_group(mut self, group: &str) -> Self {
        self.group = Some(group.into());
        self
    }
}

/// A figure with axes.
#[derive(Debug, Clone)]
pub struct Figure {
    pub title: String,
    pub caption: String,
    pub x_label: String,
    pub y_label: String,
    pub log_x: bool,
    pub log_y: bool,
    pub series: Vec<Series>,
    /// Vertical marker lines (x, label).
    pub vlines: Vec<(f64, String)>,
}

const COLORS: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(0, 0, 0),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

fn tr(v: f64, log: bool) -> Option<f64> {
    if log {
        (v > 0.0 && v.is_finite()).then(|| v.log10())
    } else {
        v.is_finite().then_some(v)
    }
}

/// One series as plotted: points in plot coordinates (log10 on a log
/// axis) with their error-bar ends, and its colour.
struct Drawn<'a> {
    series: &'a Series,
    points: Vec<(f64, f64)>,
    bars: Vec<(f64, f64, f64)>,
    colour: RGBColor,
}

/// Where the legend goes and the y range that leaves it room.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LegendCorner {
    UpperRight,
    UpperLeft,
    LowerRight,
    LowerLeft,
}

/// What a figure will draw: the series with data, the legend entries, the
/// axis ticks and any note (degenerate or empty data); `Figure::layout`.
#[derive(Debug, Clone)]
pub struct Layout {
    pub x_range: (f64, f64),
    pub y_range: (f64, f64),
    pub x_ticks: Ticks,
    pub y_ticks: Ticks,
    pub legend: Vec<String>,
    pub legend_corner: LegendCorner,
    pub note: Option<String>,
    /// Error bars drawn (points with a finite, positive standard error).
    pub error_bars: usize,
}

/// Pixels of the plotting area of a panel of `w` × `h` (the chart's margins,
/// label areas and title subtracted).
fn plot_pixels(w: u32, h: u32) -> (f64, f64) {
    (
        (w as f64 - 12.0 - 30.0 - 70.0).max(100.0),
        (h as f64 - 24.0 - 45.0 - 30.0).max(100.0),
    )
}

/// Legend box [px] for `entries` of at most `chars` characters (13 px font).
fn legend_pixels(entries: usize, chars: usize) -> (f64, f64) {
    (50.0 + 7.4 * chars as f64, 20.0 + 16.0 * entries as f64)
}

impl Figure {
    pub fn new(title: &str, caption: &str, x_label: &str, y_label: &str) -> Self {
        Self {
            title: title.into(),
            caption: caption.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            log_x: false,
            log_y: false,
            series: Vec::new(),
            vlines: Vec::new(),
        }
    }

    /// The series with at least one plottable point, in plot coordinates,
    /// coloured by group.
    fn drawn(&self) -> Vec<Drawn<'_>> {
        let mut groups: Vec<Option<&str>> = Vec::new();
        let mut out = Vec::new();
        for s in &self.series {
            let mut points = Vec::new();
            let mut bars = Vec::new();
            for (i, &(x, y)) in s.points.iter().enumerate() {
                let (Some(px), Some(py)) = (tr(x, self.log_x), tr(y, self.log_y)) else {
                    continue;
                };
                points.push((px, py));
                let e = s.y_err.get(i).copied().unwrap_or(f64::NAN);
                if e.is_finite() && e > 0.0 {
                    // On a log axis a bar reaching zero or below is cut at
                    // the bottom of the frame (NEG_INFINITY, clamped there).
                    let lo = tr(y - e, self.log_y).unwrap_or(f64::NEG_INFINITY);
                    let hi = tr(y + e, self.log_y).unwrap_or(py);
                    bars.push((px, lo, hi));
                }
            }
            if points.is_empty() {
                continue;
            }
            let slot = match s.group.as_deref() {
                Some(g) => match groups.iter().position(|x| *x == Some(g)) {
                    Some(k) => k,
                    None => {
                        groups.push(Some(g));
                        groups.len() - 1
                    }
                },
                None => {
                    groups.push(None);
                    groups.len() - 1
                }
            };
            out.push(Drawn {
                series: s,
                points,
                bars,
                colour: COLORS[slot % COLORS.len()],
            });
        }
        out
    }

    /// Ranges, ticks, legend and note of this figure drawn on a panel of
    /// `w` × `h` pixels.
    pub fn layout(&self, w: u32, h: u32) -> Layout {
        self.layout_of(&self.drawn(), w, h)
    }

    fn layout_of(&self, drawn: &[Drawn<'_>], w: u32, h: u32) -> Layout {
        let mut xs: Vec<f64> = Vec::new();
        let mut ys: Vec<f64> = Vec::new();
        for d in drawn {
            for &(x, y) in &d.points {
                xs.push(x);
                ys.push(y);
            }
            for &(_, lo, hi) in &d.bars {
                if lo.is_finite() {
                    ys.push(lo);
                }
                ys.push(hi);
            }
        }
        let mut note = None;
        let minmax = |v: &[f64]| {
            v.iter()
                .fold((f64::MAX, f64::MIN), |a, &x| (a.0.min(x), a.1.max(x)))
        };
        let (mut x0, mut x1) = minmax(&xs);
        let (mut y0, mut y1) = minmax(&ys);
        if xs.is_empty() {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
            note = Some("no data to draw (every value is undefined)".to_string());
        }
        // A range that round-off alone spans (or a single value) is drawn
        // about its value and said to be constant.
        let flat = |a: f64, b: f64| b - a <= 1e-9 * a.abs().max(b.abs()).max(1e-300);
        if flat(x0, x1) {
            let c = 0.5 * (x0 + x1);
            let half = if self.log_x {
                0.5
            } else {
                (0.05 * c.abs())
                    .max(0.5 * (c == 0.0) as u8 as f64)
                    .max(1e-300)
            };
            (x0, x1) = (c - half, c + half);
        }
        if !ys.is_empty() && flat(y0, y1) {
            let c = 0.5 * (y0 + y1);
            let value = if self.log_y { 10f64.powf(c) } else { c };
            let spread = if self.log_y {
                10f64.powf(y1) - 10f64.powf(y0)
            } else {
                y1 - y0
            };
            note = Some(format!(
                "{} is constant: every value is {} (spread {:.1e})",
                self.y_label,
                fmt_value(value),
                spread
            ));
            let half = if self.log_y {
                0.5
            } else if c == 0.0 {
                1.0
            } else {
                0.05 * c.abs()
            };
            (y0, y1) = (c - half, c + half);
        }
        let py = 0.05 * (y1 - y0);
        let px = if drawn
            .iter()
            .any(|d| d.series.markers || d.points.len() == 1)
        {
            0.03 * (x1 - x0)
        } else {
            0.0
        };
        let (x0, x1) = (x0 - px, x1 + px);
        let (y0, mut y1) = (y0 - py, y1 + py);
        // The legend: series with data and marker lines inside the range.
        let mut legend: Vec<String> = drawn
            .iter()
            .filter(|d| !d.series.name.is_empty())
            .map(|d| d.series.name.clone())
            .collect();
        for (x, label) in &self.vlines {
            if let Some(v) = tr(*x, self.log_x) {
                if v >= x0 && v <= x1 && !label.is_empty() {
                    legend.push(label.clone());
                }
            }
        }
        let (pw, ph) = plot_pixels(w, h);
        let chars = legend.iter().map(|l| l.chars().count()).max().unwrap_or(0);
        let (lw, lh) = legend_pixels(legend.len(), chars);
        let (fw, fh) = ((lw + 10.0) / pw, (lh + 10.0) / ph);
        // Samples of what is drawn, in the unit square of the frame (lines
        // sampled along their segments).
        let mut samples: Vec<(f64, f64)> = Vec::new();
        let unit = |x: f64, y: f64, y1: f64| ((x - x0) / (x1 - x0), (y - y0) / (y1 - y0));
        for d in drawn {
            for (k, &(x, y)) in d.points.iter().enumerate() {
                samples.push((x, y));
                if !d.series.markers {
                    if let Some(&(xn, yn)) = d.points.get(k + 1) {
                        for j in 1..16 {
                            let t = j as f64 / 16.0;
                            samples.push((x + t * (xn - x), y + t * (yn - y)));
                        }
                    }
                }
            }
            for &(x, lo, hi) in &d.bars {
                samples.push((x, hi));
                if lo.is_finite() {
                    samples.push((x, lo));
                }
            }
        }
        let inside = |c: LegendCorner, y1: f64| {
            samples
                .iter()
                .filter(|&&(x, y)| {
                    let (u, v) = unit(x, y, y1);
                    let right = u > 1.0 - fw;
                    let left = u < fw;
                    let top = v > 1.0 - fh;
                    let bottom = v < fh;
                    match c {
                        LegendCorner::UpperRight => right && top,
                        LegendCorner::UpperLeft => left && top,
                        LegendCorner::LowerRight => right && bottom,
                        LegendCorner::LowerLeft => left && bottom,
                    }
                })
                .count()
        };
        let corners = [
            LegendCorner::UpperRight,
            LegendCorner::UpperLeft,
            LegendCorner::LowerRight,
            LegendCorner::LowerLeft,
        ];
        let mut legend_corner = LegendCorner::UpperRight;
        if !legend.is_empty() {
            match corners.iter().find(|&&c| inside(c, y1) == 0) {
                Some(&c) => legend_corner = c,
                None if fh < 0.6 => {
                    // Headroom above the data for the legend.
                    let top = samples.iter().map(|p| p.1).fold(f64::MIN, f64::max).max(y0);
                    y1 = y0 + (top - y0) / (1.0 - fh - 0.02);
                }
                None => {
                    legend_corner = *corners
                        .iter()
                        .min_by_key(|&&c| inside(c, y1))
                        .unwrap_or(&LegendCorner::UpperRight);
                }
            }
        }
        let x_ticks = if self.log_x {
            ticks::logarithmic(x0, x1)
        } else {
            ticks::linear(x0, x1, 6)
        };
        let y_ticks = if self.log_y {
            ticks::logarithmic(y0, y1)
        } else {
            ticks::linear(y0, y1, 6)
        };
        Layout {
            x_range: (x0, x1),
            y_range: (y0, y1),
            x_ticks,
            y_ticks,
            legend,
            legend_corner,
            note,
            error_bars: drawn.iter().map(|d| d.bars.len()).sum(),
        }
    }

    /// Draw the chart (axes, series, legend; no caption) on `area`.
    fn draw(&self, area: &DrawingArea<SVGBackend<'_>, Shift>) -> Result<(), String> {
        let drawn = self.drawn();
        let (w, h) = area.dim_in_pixel();
        let lay = self.layout_of(&drawn, w, h);
        let (x0, x1) = lay.x_range;
        let (y0, y1) = lay.y_range;
        let err = |e: DrawingAreaErrorKind<_>| e.to_string();
        let mut chart = ChartBuilder::on(area)
            .caption(&self.title, ("sans-serif", 20))
            .margin(12)
            .margin_right(30)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(
                TickedAxis::new(x0, x1, &lay.x_ticks),
                TickedAxis::new(y0, y1, &lay.y_ticks),
            )
            .map_err(|e| e.to_string())?;
        let xf = |v: &f64| lay.x_ticks.label_at(*v);
        let yf = |v: &f64| lay.y_ticks.label_at(*v);
        chart
            .configure_mesh()
            .x_desc(self.x_label.as_str())
            .y_desc(self.y_label.as_str())
            .x_label_formatter(&xf)
            .y_label_formatter(&yf)
            .label_style(("sans-serif", 13))
            .light_line_style(BLACK.mix(0.05))
            .bold_line_style(BLACK.mix(0.15))
            .draw()
            .map_err(err)?;
        let cap_w = 4.0 * (x1 - x0) / plot_pixels(w, h).0;
        for d in &drawn {
            let c = d.colour;
            let label = d.series.name.as_str();
            let single = d.points.len() == 1;
            if d.series.markers || single {
                let a = chart
                    .draw_series(d.points.iter().map(|&p| Circle::new(p, 3, c.filled())))
                    .map_err(err)?;
                if !label.is_empty() && d.series.markers {
                    a.label(label)
                        .legend(move |(x, y)| Circle::new((x + 10, y), 3, c.filled()));
                }
            }
            if !d.series.markers {
                let a = chart
                    .draw_series(LineSeries::new(d.points.clone(), c.stroke_width(2)))
                    .map_err(err)?;
                if !label.is_empty() {
                    a.label(label).legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                    });
                }
            }
            for &(x, lo, hi) in &d.bars {
                let lo = lo.max(y0);
                let hi = hi.min(y1);
                chart
                    .draw_series([
                        PathElement::new(vec![(x, lo), (x, hi)], c.stroke_width(1)),
                        PathElement::new(vec![(x - cap_w, lo), (x + cap_w, lo)], c.stroke_width(1)),
                        PathElement::new(vec![(x - cap_w, hi), (x + cap_w, hi)], c.stroke_width(1)),
                    ])
                    .map_err(err)?;
            }
        }
        for (x, label) in &self.vlines {
            if let Some(xv) = tr(*x, self.log_x).filter(|v| *v >= x0 && *v <= x1) {
                chart
                    .draw_series(LineSeries::new(
                        vec![(xv, y0), (xv, y1)],
                        BLACK.mix(0.5).stroke_width(1),
                    ))
                    .map_err(err)?
                    .label(label.as_str())
                    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.mix(0.5)));
            }
        }
        if let Some(note) = &lay.note {
            chart
                .plotting_area()
                .draw(&Text::new(
                    note.clone(),
                    (x0 + 0.03 * (x1 - x0), y0 + 0.55 * (y1 - y0)),
                    ("sans-serif", 14),
                ))
                .map_err(err)?;
        }
        if !lay.legend.is_empty() {
            let pos = match lay.legend_corner {
                LegendCorner::UpperRight => SeriesLabelPosition::UpperRight,
                LegendCorner::UpperLeft => SeriesLabelPosition::UpperLeft,
                LegendCorner::LowerRight => SeriesLabelPosition::LowerRight,
                LegendCorner::LowerLeft => SeriesLabelPosition::LowerLeft,
            };
            chart
                .configure_series_labels()
                .position(pos)
                .label_font(("sans-serif", 13))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()
                .map_err(err)?;
        }
        Ok(())
    }

    /// Render to SVG text.
    pub fn render(&self) -> Result<String, String> {
        render_panels(std::slice::from_ref(self), &self.caption)
    }

    pub fn write(&self, path: &Path) -> Result<(), String> {
        let svg = self.render()?;
        write_atomic(path, svg.as_bytes()).map_err(|e| format!("{}: {e}", path.display()))
    }
}

/// A value in a note or colour bar: a few significant digits, integers
/// without decimals.
pub fn fmt_value(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.fract() == 0.0 && v.abs() < 1e6 {
        format!("{v:.0}")
    } else if (1e-3..1e5).contains(&v.abs()) {
        let s = format!("{v:.6}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        format!("{v:.4e}")
    }
}

/// Characters of 13 px sans-serif that fit across `width` px.
fn caption_chars(width: u32) -> usize {
    ((width as f64 - 20.0) / 5.9) as usize
}

/// The caption's lines wrapped at spaces to `width` px.
pub fn wrap_caption(caption: &str, width: u32) -> Vec<String> {
    let max = caption_chars(width);
    let mut lines: Vec<String> = Vec::new();
    for l in caption.lines() {
        let mut cur = String::new();
        for w in l.split(' ') {
            if !cur.is_empty() && cur.chars().count() + 1 + w.chars().count() > max {
                lines.push(std::mem::take(&mut cur));
            }
            if !cur.is_empty() {
                cur.push(' ');
            }
            cur.push_str(w);
        }
        lines.push(cur);
    }
    lines
}

/// Draw wrapped caption lines on a footer area.
fn draw_caption(foot: &DrawingArea<SVGBackend<'_>, Shift>, lines: &[String]) -> Result<(), String> {
    for (i, l) in lines.iter().enumerate() {
        foot.draw(&Text::new(
            l.clone(),
            (10, 8 + 16 * i as i32),
            ("sans-serif", 13),
        ))
        .map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// Footer height [px] for `lines` caption lines.
fn foot_height(lines: usize) -> u32 {
    14 + 16 * lines.max(1) as u32
}

/// Figures stacked vertically in one SVG (panels a, b, ... of a figure)
/// above one caption; the caption may have several lines ('\n') and is
/// wrapped to the figure's width.
pub fn render_panels(panels: &[Figure], caption: &str) -> Result<String, String> {
    let lines = wrap_caption(caption, 800);
    let foot_h = foot_height(lines.len());
    let panel_h = if panels.len() > 1 { 440 } else { 530 };
    let h = panel_h * panels.len().max(1) as u32 + foot_h;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (800, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let (main, foot) = root.split_vertically(h - foot_h);
        let areas = main.split_evenly((panels.len().max(1), 1));
        for (f, area) in panels.iter().zip(&areas) {
            f.draw(area)?;
        }
        draw_caption(&foot, &lines)?;
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(svg)
}

/// The particles seen from above (x–y), coloured by species (paper Fig. 1).
pub fn snapshot(
    path: &Path,
    title: &str,
    caption: &str,
    lx: f64,
    ly: f64,
    particles: &[(f64, f64, u8)],
) -> Result<(), String> {
    let mut svg = String::new();
    {
        let aspect = (lx / ly).clamp(1.0, 6.0);
        let w = 1200u32;
        let lines = wrap_caption(caption, w);
        let foot_h = foot_height(lines.len());
        let h = ((w as f64 / aspect) as u32 + 82).min(872) + foot_h;
        let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let (main, foot) = root.split_vertically(h - foot_h);
        let (xt, yt) = (
            ticks::linear(0.0, lx * 1e3, 10),
            ticks::linear(0.0, ly * 1e3, 4),
        );
        let mut chart = ChartBuilder::on(&main)
            .caption(title, ("sans-serif", 20))
            .margin(10)
            .margin_right(30)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(
                TickedAxis::new(0.0, lx * 1e3, &xt),
                TickedAxis::new(0.0, ly * 1e3, &yt),
            )
            .map_err(|e| e.to_string())?;
        let (xf, yf) = (|v: &f64| xt.label_at(*v), |v: &f64| yt.label_at(*v));
        chart
            .configure_mesh()
            .x_desc("x [mm]")
            .y_desc("y [mm]")
            .x_label_formatter(&xf)
            .y_label_formatter(&yf)
            .disable_mesh()
            .draw()
            .map_err(|e| e.to_string())?;
        let step = (particles.len() / 40_000).max(1);
        for (sp, c) in [(1u8, COLORS[0]), (2u8, COLORS[1])] {
            chart
                .draw_series(
                    particles
                        .iter()
                        .step_by(step)
                        .filter(|p| p.2 == sp)
                        .map(|p| Circle::new((p.0 * 1e3, p.1 * 1e3), 1, c.filled())),
                )
                .map_err(|e| e.to_string())?
                .label(format!("species {sp}"))
                .legend(move |(x, y)| Circle::new((x + 10, y), 4, c.filled()));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|e| e.to_string())?;
        draw_caption(&foot, &lines)?;
        root.present().map_err(|e| e.to_string())?;
    }
    write_atomic(path, svg.as_bytes()).map_err(|e| format!("{}: {e}", path.display()))
}

/// A colour map of cell values over a cross-section (y horizontal, z
/// vertical), in `bands` discrete levels between `vmin` and `vmax` so that
/// band edges read as contour lines (isovels for u/u_b). `cells` are
/// (y0, y1, z0, z1, value) [m].
#[allow(clippy::too_many_arguments)]
pub fn field_map(
    path: &Path,
    title: &str,
    caption: &str,
    label: &str,
    cells: &[(f64, f64, f64, f64, f64)],
    vmin: f64,
    vmax: f64,
    bands: usize,
) -> Result<(), String> {
    let mut svg = String::new();
    {
        let (y0, y1, z0, z1) = cells
            .iter()
            .fold((f64::MAX, f64::MIN, f64::MAX, f64::MIN), |a, c| {
                (a.0.min(c.0), a.1.max(c.1), a.2.min(c.2), a.3.max(c.3))
            });
        let (y0, y1, z0, z1) = if cells.is_empty() {
            (0.0, 1.0, 0.0, 1.0)
        } else {
            (y0, y1, z0, z1)
        };
        let plot_h = 640u32;
        let plot_w = ((plot_h as f64) * (y1 - y0) / (z1 - z0)).clamp(200.0, 1000.0) as u32;
        let w = plot_w + 260;
        let lines = wrap_caption(caption, w);
        let foot_h = foot_height(lines.len());
        let h = plot_h + 82 + foot_h;
        let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let (main, foot) = root.split_vertically(h - foot_h);
        let (left, right) = main.split_horizontally(plot_w + 90);
        let (yt, zt) = (
            ticks::linear(y0 * 1e3, y1 * 1e3, 6),
            ticks::linear(z0 * 1e3, z1 * 1e3, 6),
        );
        let mut chart = ChartBuilder::on(&left)
            .caption(title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(
                TickedAxis::new(y0 * 1e3, y1 * 1e3, &yt),
                TickedAxis::new(z0 * 1e3, z1 * 1e3, &zt),
            )
            .map_err(|e| e.to_string())?;
        let (yf, zf) = (|v: &f64| yt.label_at(*v), |v: &f64| zt.label_at(*v));
        chart
            .configure_mesh()
            .x_desc("y [mm]")
            .y_desc("z [mm]")
            .x_label_formatter(&yf)
            .y_label_formatter(&zf)
            .disable_mesh()
            .draw()
            .map_err(|e| e.to_string())?;
        let bands = bands.max(1);
        let colour = |v: f64| {
            let t = ((v - vmin) / (vmax - vmin)).clamp(0.0, 1.0);
            let b = ((t * bands as f64).floor() as usize).min(bands - 1);
            let t = (b as f64 + 0.5) / bands as f64;
            // A perceptual blue–yellow ramp (viridis endpoints and middle).
            let (r, g, bl) = if t < 0.5 {
                let u = t / 0.5;
                (
                    68.0 + u * (33.0 - 68.0),
                    1.0 + u * (145.0 - 1.0),
                    84.0 + u * (140.0 - 84.0),
                )
            } else {
                let u = (t - 0.5) / 0.5;
                (
                    33.0 + u * (253.0 - 33.0),
                    145.0 + u * (231.0 - 145.0),
                    140.0 + u * (37.0 - 140.0),
                )
            };
            RGBColor(r as u8, g as u8, bl as u8)
        };
        chart
            .draw_series(cells.iter().map(|c| {
                Rectangle::new(
                    [(c.0 * 1e3, c.2 * 1e3), (c.1 * 1e3, c.3 * 1e3)],
                    colour(c.4).filled(),
                )
            }))
            .map_err(|e| e.to_string())?;
        // Colour bar.
        let step = (vmax - vmin) / bands as f64;
        for b in 0..bands {
            let v = vmin + (b as f64 + 0.5) * step;
            let top = 60 + ((bands - 1 - b) * 480 / bands) as i32;
            right
                .draw(&Rectangle::new(
                    [(20, top), (50, top + (480 / bands) as i32)],
                    colour(v).filled(),
                ))
                .map_err(|e| e.to_string())?;
            right
                .draw(&Text::new(
                    ticks::format_tick(vmin + b as f64 * step, step),
                    (56, top + (480 / bands) as i32 - 6),
                    ("sans-serif", 12),
                ))
                .map_err(|e| e.to_string())?;
        }
        right
            .draw(&Text::new(
                ticks::format_tick(vmax, step),
                (56, 54),
                ("sans-serif", 12),
            ))
            .map_err(|e| e.to_string())?;
        right
            .draw(&Text::new(label.to_string(), (10, 30), ("sans-serif", 14)))
            .map_err(|e| e.to_string())?;
        draw_caption(&foot, &lines)?;
        root.present().map_err(|e| e.to_string())?;
    }
    write_atomic(path, svg.as_bytes()).map_err(|e| format!("{}: {e}", path.display()))
}

/// (y0, y1, z0, z1, value) of a field CSV.
fn field_cells(csv: &CsvTable, value: &str) -> Result<Vec<(f64, f64, f64, f64, f64)>, String> {
    let col = |n: &str| {
        csv.column(n)
            .ok_or_else(|| format!("field CSV without column {n}"))
    };
    let (a, b, c, d, v) = (col("y0")?, col("y1")?, col("z0")?, col("z1")?, col(value)?);
    Ok((0..a.len())
        .map(|i| (a[i], b[i], c[i], d[i], v[i]))
        .collect())
}

/// Re-render the figures of a run directory from its CSVs. Each known CSV has
/// a `.fig.json` sidecar with the figure's labels; returns the number drawn.
pub fn rerender(dir: &Path) -> Result<usize, String> {
    if !dir.is_dir() {
        return Err(format!(
            "invalid value for `DIR` = {}: not a directory",
            dir.display()
        ));
    }
    let mut n = 0;
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .map_err(|e| e.to_string())?
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .collect();
    entries.sort();
    for p in entries {
        let name = p
            .file_name()
            .and_then(|s| s.to_str())
            .unwrap_or("")
            .to_string();
        if let Some(stem) = name.strip_suffix(".fig.json") {
            let spec: FigureSpec =
                serde_json::from_str(&std::fs::read_to_string(&p).map_err(|e| e.to_string())?)
                    .map_err(|e| format!("{}: {e}", p.display()))?;
            let csv = CsvTable::read(&dir.join(&spec.csv)).map_err(|e| e.to_string())?;
            spec.write_svg(&dir.join(format!("{stem}.svg")), &csv)?;
            n += 1;
        }
    }
    Ok(n)
}

/// How a figure is made from a CSV (stored beside it as `NAME.fig.json`).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct FigureSpec {
    pub kind: String,
    pub csv: String,
    pub title: String,
    pub caption: String,
    pub x: String,
    pub x_label: String,
    pub y_label: String,
    /// (column, legend name, markers).
    pub curves: Vec<(String, String, bool)>,
    #[serde(default)]
    pub log_x: bool,
    #[serde(default)]
    pub log_y: bool,
    #[serde(default)]
    pub vlines: Vec<(f64, String)>,
    #[serde(default)]
    pub lx: f64,
    #[serde(default)]
    pub ly: f64,
    /// Kind "panels": x–y panels of the same CSV stacked in one SVG (their
    /// own captions unused: the figure's caption is drawn once).
    #[serde(default)]
    pub panels: Vec<FigureSpec>,
    /// The standard-error column of a curve (curve column → its column),
    /// drawn as ±1 SE bars.
    #[serde(default)]
    pub errors: BTreeMap<String, String>,
    /// The colour group of a curve (curve column → group): a fit shares the
    /// colour of its points.
    #[serde(default)]
    pub groups: BTreeMap<String, String>,
    /// Factor on the x column before drawing (1e3: a CSV in metres drawn in
    /// millimetres, the length unit of every figure).
    #[serde(default = "unit_scale")]
    pub x_scale: f64,
}

fn unit_scale() -> f64 {
    1.0
}

/// (x, y, species) of a snapshot CSV (columns x, y, species).
fn snapshot_points(csv: &CsvTable) -> Result<Vec<(f64, f64, u8)>, String> {
    let col = |n: &str| {
        csv.column(n)
            .ok_or_else(|| format!("snapshot CSV without column {n}"))
    };
    let (x, y, s) = (col("x")?, col("y")?, col("species")?);
    Ok(x.iter()
        .zip(&y)
        .zip(&s)
        .map(|((x, y), s)| (*x, *y, *s as u8))
        .collect())
}

impl FigureSpec {
    /// An x–y figure of columns of `csv` against column `x`; `curves` are
    /// (column, legend, markers).
    #[allow(clippy::too_many_arguments)]
    pub fn xy(
        csv: &str,
        title: &str,
        caption: &str,
        x: &str,
        x_label: &str,
        y_label: &str,
        curves: &[(&str, &str, bool)],
    ) -> Self {
        Self {
            kind: "xy".into(),
            csv: csv.into(),
            title: title.into(),
            caption: caption.into(),
            x: x.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            curves: curves
                .iter()
                .map(|(a, b, c)| (a.to_string(), b.to_string(), *c))
                .collect(),
            log_x: false,
            log_y: false,
            vlines: vec![],
            lx: 0.0,
            ly: 0.0,
            panels: vec![],
            errors: BTreeMap::new(),
            groups: BTreeMap::new(),
            x_scale: 1.0,
        }
    }

    /// Standard-error columns of curves: (curve column, error column).
    pub fn with_errors(mut self, errors: &[(&str, &str)]) -> Self {
        self.errors
            .extend(errors.iter().map(|(a, b)| (a.to_string(), b.to_string())));
        self
    }

    /// Colour groups of curves: (curve column, group).
    pub fn grouped(mut self, groups: &[(&str, &str)]) -> Self {
        self.groups
            .extend(groups.iter().map(|(a, b)| (a.to_string(), b.to_string())));
        self
    }

    /// The x column is a length in metres, drawn in millimetres (the x
    /// label should say mm).
    pub fn x_in_mm(mut self) -> Self {
        self.x_scale = 1e3;
        self
    }

    /// x–y panels of one CSV stacked in one figure with one caption.
    pub fn panels(csv: &str, title: &str, caption: &str, panels: Vec<FigureSpec>) -> Self {
        Self {
            kind: "panels".into(),
            panels,
            ..Self::xy(csv, title, caption, "", "", "", &[])
        }
    }

    /// Write the SVG of this spec from its CSV table.
    fn write_svg(&self, path: &Path, csv: &CsvTable) -> Result<(), String> {
        match self.kind.as_str() {
            "field" => self.write_field(path, csv),
            "snapshot" => {
                let pts = snapshot_points(csv)?;
                snapshot(path, &self.title, &self.caption, self.lx, self.ly, &pts)
            }
            "panels" => {
                let figs = self
                    .panels
                    .iter()
                    .map(|p| p.figure(csv))
                    .collect::<Result<Vec<_>, _>>()?;
                let svg = render_panels(&figs, &self.caption)?;
                write_atomic(path, svg.as_bytes()).map_err(|e| format!("{}: {e}", path.display()))
            }
            _ => self.figure(csv)?.write(path),
        }
    }

    /// A snapshot of particles from `csv` (columns x, y, species) in a box lx × ly.
    pub fn snapshot(csv: &str, title: &str, caption: &str, lx: f64, ly: f64) -> Self {
        Self {
            kind: "snapshot".into(),
            lx,
            ly,
            ..Self::xy(csv, title, caption, "x", "x", "y", &[])
        }
    }

    /// A banded colour map of column `value` of a field CSV (columns y0,
    /// y1, z0, z1 and the value) between `vmin` (stored in lx) and `vmax` (ly).
    pub fn field(
        csv: &str,
        title: &str,
        caption: &str,
        value: &str,
        label: &str,
        vmin: f64,
        vmax: f64,
    ) -> Self {
        Self {
            kind: "field".into(),
            lx: vmin,
            ly: vmax,
            ..Self::xy(csv, title, caption, value, label, "", &[])
        }
    }

    fn write_field(&self, path: &Path, csv: &CsvTable) -> Result<(), String> {
        let cells = field_cells(csv, &self.x)?;
        field_map(
            path,
            &self.title,
            &self.caption,
            &self.x_label,
            &cells,
            self.lx,
            self.ly,
            10,
        )
    }

    pub fn figure(&self, csv: &CsvTable) -> Result<Figure, String> {
        // Sidecars written before lengths were drawn in mm: a position axis
        // in metres is drawn in mm too, so that one figure family keeps one
        // unit.
        let (x_label, x_scale) = match self.x_label.strip_suffix(" [m]") {
            Some(a) if self.x_scale == 1.0 && (a == "x" || a == "y") => (format!("{a} [mm]"), 1e3),
            _ => (self.x_label.clone(), self.x_scale),
        };
        let mut f = Figure::new(&self.title, &self.caption, &x_label, &self.y_label);
        f.log_x = self.log_x;
        f.log_y = self.log_y;
        f.vlines = self.vlines.clone();
        if self.kind == "snapshot" || self.kind == "field" || self.kind == "panels" {
            return Ok(f);
        }
        let x = csv
            .column(&self.x)
            .ok_or_else(|| format!("{}: no column {}", self.csv, self.x))?;
        for (col, name, markers) in &self.curves {
            let y = csv
                .column(col)
                .ok_or_else(|| format!("{}: no column {col}", self.csv))?;
            let pts = x.iter().map(|v| v * x_scale).zip(y).collect();
            let mut series = Series::line(name, pts);
            series.markers = *markers;
            if let Some(ec) = self.errors.get(col) {
                series.y_err = csv
                    .column(ec)
                    .ok_or_else(|| format!("{}: no column {ec}", self.csv))?;
            } else if let Some(e) = csv.column(&format!("{col}_stderr")) {
                // A column's standard error beside it (sidecars older than
                // the `errors` map).
                series.y_err = e;
            }
            // A fit `C_fit` shares the colour of its points `C`.
            series.group = self.groups.get(col).cloned().or_else(|| {
                let base = col.strip_suffix("_fit").unwrap_or(col);
                self.curves
                    .iter()
                    .any(|(c, _, _)| c == base && c != col)
                    .then(|| base.to_string())
                    .or_else(|| {
                        self.curves
                            .iter()
                            .any(|(c, _, _)| c == &format!("{col}_fit"))
                            .then(|| col.clone())
                    })
            });
            f.series.push(series);
        }
        Ok(f)
    }

    /// Write the CSV, the sidecar and the SVG.
    pub fn write_all(&self, dir: &Path, stem: &str, csv: &CsvTable) -> Result<(), String> {
        csv.write(&dir.join(&self.csv)).map_err(|e| e.to_string())?;
        let json = serde_json::to_string_pretty(self).map_err(|e| e.to_string())?;
        write_atomic(&dir.join(format!("{stem}.fig.json")), json.as_bytes())
            .map_err(|e| e.to_string())?;
        self.write_svg(&dir.join(format!("{stem}.svg")), csv)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The text of every `<text>` element of an SVG.
    fn texts(svg: &str) -> Vec<String> {
        svg.split("<text")
            .skip(1)
            .filter_map(|t| {
                let body = &t[t.find('>')? + 1..];
                Some(body[..body.find("</text>")?].trim().to_string())
            })
            .map(|t| {
                t.replace("&lt;", "<")
                    .replace("&gt;", ">")
                    .replace("&amp;", "&")
            })
            .collect()
    }

    /// Thin strokes (error bars and their caps) in the colour `hex`.
    fn thin_strokes(svg: &str, hex: &str) -> usize {
        svg.split("<polyline")
            .skip(1)
            .filter(|p| {
                let p = &p[..p.find("/>").unwrap_or(p.len())];
                p.contains(&format!("stroke=\"{hex}\"")) && p.contains("stroke-width=\"1\"")
            })
            .count()
    }

    #[test]
    fn figure_renders_svg_with_caption() {
        let mut f = Figure::new("t", "scene x, seed 1, ductmix 0.1", "x", "y");
        f.series
            .push(Series::line("a", vec![(0.0, 0.0), (1.0, 1.0)]));
        f.series.push(Series::markers("b", vec![(0.5, 0.2)]));
        let s = f.render().unwrap();
        assert!(s.starts_with("<svg") && s.contains("seed 1"));
    }

    #[test]
    fn error_bars_are_drawn_for_every_point_with_a_standard_error() {
        let pts: Vec<(f64, f64)> = (0..5).map(|i| (i as f64, 10.0 + i as f64)).collect();
        let mut f = Figure::new("t", "c", "Rλ", "dΛ/dx [1/m]");
        f.series.push(Series::markers("cases", pts.clone()));
        assert_eq!(thin_strokes(&f.render().unwrap(), "#1F77B4"), 0);
        f.series[0].y_err = vec![0.5, 0.5, f64::NAN, 0.5, 0.0];
        let svg = f.render().unwrap();
        // A bar is a vertical stroke and two caps; NaN and zero draw none.
        assert_eq!(thin_strokes(&svg, "#1F77B4"), 3 * 3);
        assert_eq!(f.layout(800, 530).error_bars, 3);
        // The bars fit in the range.
        let lay = f.layout(800, 530);
        assert!(
            lay.y_range.0 <= 9.5 && lay.y_range.1 >= 14.0,
            "{:?}",
            lay.y_range
        );
    }

    #[test]
    fn the_legend_lists_exactly_the_series_that_have_data() {
        let mut f = Figure::new("t", "c", "x [mm]", "Λ");
        f.series
            .push(Series::markers("particles", vec![(1.0, 2.0), (2.0, 3.0)]));
        f.series
            .push(Series::line("fit", vec![(1.0, 2.1), (2.0, 2.9)]));
        f.series.push(Series::line(
            "D = ν_t/Sc_t (duct scenes)",
            vec![(1.0, f64::NAN), (2.0, f64::NAN)],
        ));
        f.vlines.push((50.0, "outside the range".into()));
        let lay = f.layout(800, 530);
        assert_eq!(lay.legend, ["particles", "fit"]);
        let t = texts(&f.render().unwrap());
        assert!(t.iter().any(|s| s == "particles") && t.iter().any(|s| s == "fit"));
        assert!(
            !t.iter()
                .any(|s| s.contains("duct scenes") || s.contains("outside"))
        );
        // A line of one point is still drawn (as a marker) and listed.
        let mut g = Figure::new("t", "c", "x", "y");
        g.series.push(Series::line("one rung", vec![(1.0, 1.0)]));
        assert_eq!(g.layout(800, 530).legend, ["one rung"]);
        assert!(g.render().unwrap().contains("<circle"));
    }

    #[test]
    fn a_fit_takes_the_colour_of_its_points() {
        let mut f = Figure::new("t", "c", "x", "y");
        for (k, g) in ["300", "500"].iter().enumerate() {
            let pts: Vec<(f64, f64)> = (0..4).map(|i| (i as f64, (k + i) as f64)).collect();
            f.series
                .push(Series::markers(&format!("Rλ = {g}"), pts.clone()).in_group(g));
            f.series
                .push(Series::line(&format!("fit {g}"), pts).in_group(g));
        }
        let d = f.drawn();
        assert_eq!(d[0].colour, d[1].colour);
        assert_eq!(d[2].colour, d[3].colour);
        assert_ne!(d[0].colour, d[2].colour);
    }

    #[test]
    fn ticks_are_distinct_readable_and_the_legend_hides_no_data() {
        // Values that fill the whole frame: the legend gets headroom.
        let pts: Vec<(f64, f64)> = (0..=20)
            .map(|i| (i as f64 * 0.05, if i % 2 == 0 { 0.0 } else { 1.0 }))
            .collect();
        let mut f = Figure::new("t", "c", "x", "y");
        f.series.push(Series::markers("zigzag", pts.clone()));
        let lay = f.layout(800, 530);
        let t = texts(&f.render().unwrap());
        for ticks in [&lay.x_ticks, &lay.y_ticks] {
            let mut l = ticks.labels.clone();
            l.dedup();
            assert_eq!(l.len(), ticks.labels.len(), "{:?}", ticks.labels);
            assert!(
                ticks
                    .labels
                    .iter()
                    .all(|s| s != "-0" && !s.starts_with("-0.0"))
            );
            for s in &ticks.labels {
                assert!(t.contains(s), "tick {s} not drawn");
            }
        }
        // Headroom: the data stay below the legend box's fraction of the frame.
        let (y0, y1) = lay.y_range;
        assert!(
            y1 > 1.1 && (1.0 - y0) / (y1 - y0) < 0.9,
            "{:?}",
            lay.y_range
        );
        // Data only in the upper right: the legend goes elsewhere.
        let mut g = Figure::new("t", "c", "x", "y");
        g.series.push(Series::markers(
            "corner",
            vec![(0.0, 0.0), (0.9, 0.9), (0.95, 0.95), (1.0, 1.0)],
        ));
        assert_ne!(g.layout(800, 530).legend_corner, LegendCorner::UpperRight);
    }

    #[test]
    fn log_axes_are_real_with_decade_ticks() {
        let mut f = Figure::new("t", "c", "t [s]", "⟨Δy²⟩ [m²]");
        f.log_x = true;
        f.log_y = true;
        f.series.push(Series::line(
            "msd",
            (1..=50)
                .map(|i| (i as f64 * 1e-4, (i as f64 * 1e-4).powi(2)))
                .collect(),
        ));
        let lay = f.layout(800, 530);
        assert!(
            lay.y_ticks.labels.iter().all(|l| l.starts_with("10")),
            "{:?}",
            lay.y_ticks.labels
        );
        assert!(lay.y_ticks.labels.contains(&"10⁻⁷".to_string()));
        let t = texts(&f.render().unwrap());
        // The axis says what it is, not "log10 ...".
        assert!(t.iter().any(|s| s == "t [s]") && !t.iter().any(|s| s.contains("log10")));
    }

    #[test]
    fn a_degenerate_plot_says_so() {
        let mut f = Figure::new("t", "c", "x [mm]", "Λ");
        f.series.push(Series::markers(
            "PDE with D_E",
            (0..10)
                .map(|i| (i as f64, 20.0 - 3e-10 * (i % 2) as f64))
                .collect(),
        ));
        let lay = f.layout(800, 530);
        let note = lay.note.clone().expect("a note");
        assert!(note.contains("constant") && note.contains("20"), "{note}");
        let mut l = lay.y_ticks.labels.clone();
        l.dedup();
        assert_eq!(
            l.len(),
            lay.y_ticks.labels.len(),
            "{:?}",
            lay.y_ticks.labels
        );
        assert!(texts(&f.render().unwrap()).contains(&note));
        // No data at all: said too.
        let mut g = Figure::new("t", "c", "x", "y");
        g.series.push(Series::line("none", vec![(0.0, f64::NAN)]));
        assert!(g.layout(800, 530).note.unwrap().contains("no data"));
    }

    #[test]
    fn an_old_sidecar_gets_its_error_bars_fit_colour_and_mm() {
        // A `.fig.json` written before the errors and groups maps existed.
        let spec: FigureSpec = serde_json::from_str(
            r#"{"kind":"xy","csv":"lambda.csv","title":"t","caption":"c","x":"x","x_label":"x [m]","y_label":"Λ",
                "curves":[["lambda","Λ",true],["lambda_fit","fit",false]]}"#,
        )
        .unwrap();
        let mut csv = CsvTable::new(&["x", "lambda", "lambda_stderr", "lambda_fit"]);
        csv.push(vec![0.001, 0.5, 0.05, 0.45]);
        csv.push(vec![0.002, 1.0, 0.07, 1.05]);
        let f = spec.figure(&csv).unwrap();
        assert_eq!(f.x_label, "x [mm]");
        assert_eq!(f.series[0].points[1].0, 2.0);
        assert_eq!(f.series[0].y_err, [0.05, 0.07]);
        let d = f.drawn();
        assert_eq!(d[0].colour, d[1].colour);
    }

    #[test]
    fn long_captions_wrap_inside_the_figure() {
        let cap = "word ".repeat(80);
        let lines = wrap_caption(&cap, 800);
        assert!(lines.len() >= 3);
        assert!(
            lines
                .iter()
                .all(|l| l.chars().count() <= caption_chars(800))
        );
        let mut svg = String::new();
        let path = std::env::temp_dir().join(format!("ductmix-snap-{}.svg", std::process::id()));
        snapshot(&path, "Fig. 1", &cap, 0.025, 0.002, &[(0.001, 0.001, 1)]).unwrap();
        svg.push_str(&std::fs::read_to_string(&path).unwrap());
        std::fs::remove_file(&path).ok();
        let wrapped = texts(&svg).iter().filter(|t| t.starts_with("word")).count();
        assert_eq!(wrapped, wrap_caption(&cap, 1200).len());
    }
}
