//! SVG figures, rendered headlessly with plotters. Every figure carries a
//! caption line (scene name, seed, program version) and is written next to
//! the CSV it plots, atomically.

use ductmix_core::output::{CsvTable, write_atomic};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// One curve or point set.
#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    /// Draw markers instead of a line.
    pub markers: bool,
}

impl Series {
    pub fn line(name: &str, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            points,
            markers: false,
        }
    }
    pub fn markers(name: &str, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            points,
            markers: true,
        }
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

const COLORS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(0, 0, 0),
];

fn tr(v: f64, log: bool) -> Option<f64> {
    if log {
        (v > 0.0 && v.is_finite()).then(|| v.log10())
    } else {
        v.is_finite().then_some(v)
    }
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

    /// Draw the chart (axes, series, legend; no caption) on `area`.
    fn draw(&self, area: &DrawingArea<SVGBackend<'_>, Shift>) -> Result<(), String> {
        let pts: Vec<(f64, f64)> = self
            .series
            .iter()
            .flat_map(|s| {
                s.points
                    .iter()
                    .filter_map(|&(x, y)| Some((tr(x, self.log_x)?, tr(y, self.log_y)?)))
            })
            .collect();
        let (mut x0, mut x1, mut y0, mut y1) = pts
            .iter()
            .fold((f64::MAX, f64::MIN, f64::MAX, f64::MIN), |a, p| {
                (a.0.min(p.0), a.1.max(p.0), a.2.min(p.1), a.3.max(p.1))
            });
        if pts.is_empty() {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        if x1 - x0 <= 0.0 {
            x1 = x0 + 1.0;
        }
        if y1 - y0 <= 0.0 {
            y1 = y0 + 1.0;
        }
        let py = 0.05 * (y1 - y0);
        // Markers at the ends of the range stay inside the frame.
        let px = if self.series.iter().any(|s| s.markers) {
            0.03 * (x1 - x0)
        } else {
            0.0
        };
        let xl = if self.log_x {
            format!("log10 {}", self.x_label)
        } else {
            self.x_label.clone()
        };
        let yl = if self.log_y {
            format!("log10 {}", self.y_label)
        } else {
            self.y_label.clone()
        };
        let mut chart = ChartBuilder::on(area)
            .caption(&self.title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d((x0 - px)..(x1 + px), (y0 - py)..(y1 + py))
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc(xl)
            .y_desc(yl)
            .draw()
            .map_err(|e| e.to_string())?;
        for (i, s) in self.series.iter().enumerate() {
            let c = COLORS[i % COLORS.len()];
            let data: Vec<(f64, f64)> = s
                .points
                .iter()
                .filter_map(|&(x, y)| Some((tr(x, self.log_x)?, tr(y, self.log_y)?)))
                .collect();
            if s.markers {
                chart
                    .draw_series(data.iter().map(|&p| Circle::new(p, 3, c.filled())))
                    .map_err(|e| e.to_string())?
                    .label(&s.name)
                    .legend(move |(x, y)| Circle::new((x + 10, y), 3, c.filled()));
            } else {
                chart
                    .draw_series(LineSeries::new(data, c.stroke_width(2)))
                    .map_err(|e| e.to_string())?
                    .label(&s.name)
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                    });
            }
        }
        for (x, label) in &self.vlines {
            if let Some(xv) = tr(*x, self.log_x) {
                chart
                    .draw_series(LineSeries::new(
                        vec![(xv, y0 - py), (xv, y1 + py)],
                        BLACK.mix(0.5).stroke_width(1),
                    ))
                    .map_err(|e| e.to_string())?
                    .label(label.as_str())
                    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.mix(0.5)));
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|e| e.to_string())?;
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

/// Characters of 13 px sans-serif that fit across an 800 px figure.
const CAPTION_CHARS: usize = 118;

/// Figures stacked vertically in one SVG (panels a, b, ... of a figure)
/// above one caption; the caption may have several lines ('\n').
pub fn render_panels(panels: &[Figure], caption: &str) -> Result<String, String> {
    // Lines longer than the figure is wide are wrapped at spaces.
    let mut lines: Vec<String> = Vec::new();
    for l in caption.lines() {
        let mut cur = String::new();
        for w in l.split(' ') {
            if !cur.is_empty() && cur.chars().count() + 1 + w.chars().count() > CAPTION_CHARS {
                lines.push(std::mem::take(&mut cur));
            }
            if !cur.is_empty() {
                cur.push(' ');
            }
            cur.push_str(w);
        }
        lines.push(cur);
    }
    let foot_h = 14 + 16 * lines.len().max(1) as u32;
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
        for (i, l) in lines.iter().enumerate() {
            foot.draw(&Text::new(
                l.clone(),
                (10, 8 + 16 * i as i32),
                ("sans-serif", 13),
            ))
            .map_err(|e| e.to_string())?;
        }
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
        let h = ((w as f64 / aspect) as u32 + 110).min(900);
        let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let (main, foot) = root.split_vertically(h - 28);
        let mut chart = ChartBuilder::on(&main)
            .caption(title, ("sans-serif", 20))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..lx * 1e3, 0.0..ly * 1e3)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("x [mm]")
            .y_desc("y [mm]")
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
        foot.draw(&Text::new(caption.to_string(), (10, 6), ("sans-serif", 13)))
            .map_err(|e| e.to_string())?;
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
        let (w, h) = (plot_w + 260, plot_h + 110);
        let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let (main, foot) = root.split_vertically(h - 28);
        let (left, right) = main.split_horizontally(plot_w + 90);
        let mut chart = ChartBuilder::on(&left)
            .caption(title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(y0 * 1e3..y1 * 1e3, z0 * 1e3..z1 * 1e3)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("y [mm]")
            .y_desc("z [mm]")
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
                    format!("{:.2}", vmin + b as f64 * step),
                    (56, top + (480 / bands) as i32 - 6),
                    ("sans-serif", 12),
                ))
                .map_err(|e| e.to_string())?;
        }
        right
            .draw(&Text::new(
                format!("{:.2}", vmax),
                (56, 54),
                ("sans-serif", 12),
            ))
            .map_err(|e| e.to_string())?;
        right
            .draw(&Text::new(label.to_string(), (10, 30), ("sans-serif", 14)))
            .map_err(|e| e.to_string())?;
        foot.draw(&Text::new(caption.to_string(), (10, 6), ("sans-serif", 13)))
            .map_err(|e| e.to_string())?;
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
        }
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
        let mut f = Figure::new(&self.title, &self.caption, &self.x_label, &self.y_label);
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
            let pts = x.iter().copied().zip(y).collect();
            f.series.push(Series {
                name: name.clone(),
                points: pts,
                markers: *markers,
            });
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

    #[test]
    fn figure_renders_svg_with_caption() {
        let mut f = Figure::new("t", "scene x, seed 1, ductmix 0.1", "x", "y");
        f.series
            .push(Series::line("a", vec![(0.0, 0.0), (1.0, 1.0)]));
        f.series.push(Series::markers("b", vec![(0.5, 0.2)]));
        let s = f.render().unwrap();
        assert!(s.starts_with("<svg") && s.contains("seed 1"));
    }
}
