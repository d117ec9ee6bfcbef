//! Figures from plain data, written as SVG (for pages) and PNG (for anything else).
//!
//! A [`Figure`] is a title and a grid of panels, each one of four kinds: a [`LineChart`]
//! (series over x, optionally with a band such as ±2σ, and horizontal limit lines), a
//! [`BarChart`] (values per category, one bar per series that has a value there), a
//! [`LatentMap`] (points coloured by time and a path over a heat map) and a [`Timeline`] (one
//! row per condition, marked where it held). The callers decide what to show; this crate only
//! draws, so it knows nothing of models, recordings or zenoh.
//!
//! Text is drawn with DejaVu Sans, bundled in the crate (`fonts/`), so the PNGs look the same
//! on every machine and no system font library is needed.
use std::path::{Path, PathBuf};

mod draw;

/// An sRGB colour.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rgb(pub u8, pub u8, pub u8);

impl Rgb {
    pub const BLACK: Rgb = Rgb(30, 30, 30);
    pub const GREY: Rgb = Rgb(150, 150, 150);
    pub const RED: Rgb = Rgb(214, 39, 40);
}

/// Distinct colours for series, in the order callers should use them (matplotlib's "tab10",
/// which people read easily and which survives greyscale printing reasonably).
pub const PALETTE: [Rgb; 8] = [
    Rgb(31, 119, 180),
    Rgb(255, 127, 14),
    Rgb(44, 160, 44),
    Rgb(148, 103, 189),
    Rgb(140, 86, 75),
    Rgb(227, 119, 194),
    Rgb(23, 190, 207),
    Rgb(188, 189, 34),
];

/// A figure: a title over panels laid out in `columns` columns, each `panel_size` pixels.
#[derive(Clone, Debug)]
pub struct Figure {
    pub title: String,
    pub panels: Vec<Panel>,
    pub columns: usize,
    pub panel_size: (u32, u32),
}

#[derive(Clone, Debug)]
pub enum Panel {
    Lines(LineChart),
    Bars(BarChart),
    Latent(LatentMap),
    Timeline(Timeline),
}

/// Axis descriptions of a panel; the labels should carry units, e.g. "time (s)".
#[derive(Clone, Debug, Default)]
pub struct Axes {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
}

/// Series over x, with optional bands, and horizontal limits.
#[derive(Clone, Debug)]
pub struct LineChart {
    pub axes: Axes,
    pub series: Vec<Series>,
    pub limits: Vec<Limit>,
}

#[derive(Clone, Debug)]
pub struct Series {
    pub label: String,
    pub color: Rgb,
    pub points: Vec<(f64, f64)>,
    /// `(x, low, high)`: a shaded band around the line (empty: none).
    pub band: Vec<(f64, f64, f64)>,
    /// Dashed instead of solid (e.g. raw data under the processed line).
    pub dashed: bool,
}

impl Series {
    /// A solid line without a band.
    pub fn line(label: impl Into<String>, color: Rgb, points: Vec<(f64, f64)>) -> Series {
        Series {
            label: label.into(),
            color,
            points,
            band: Vec::new(),
            dashed: false,
        }
    }
}

/// A horizontal reference line (a threshold, a clearance), drawn dashed and named in the
/// legend.
#[derive(Clone, Debug)]
pub struct Limit {
    pub label: String,
    pub value: f64,
    pub color: Rgb,
}

/// Values per category; in each category the series that have a value share its width, so
/// disjoint series (e.g. shared and private dims) give full-width bars.
#[derive(Clone, Debug)]
pub struct BarChart {
    pub axes: Axes,
    pub categories: Vec<String>,
    pub series: Vec<BarSeries>,
    pub limits: Vec<Limit>,
    /// Print each bar's value above it, with this many decimals.
    pub value_decimals: Option<usize>,
}

#[derive(Clone, Debug)]
pub struct BarSeries {
    pub label: String,
    pub color: Rgb,
    /// One per category; `None`: no bar there.
    pub values: Vec<Option<f64>>,
}

/// A 2-D latent space: a heat map behind points coloured by time and a path.
#[derive(Clone, Debug)]
pub struct LatentMap {
    pub axes: Axes,
    pub heat: Heat,
    /// `(x, y, t)` with `t` in 0..1 (normalised time), coloured along a time scale.
    pub points: Vec<(f64, f64, f64)>,
    pub points_label: String,
    pub path: Vec<(f64, f64)>,
    pub path_label: String,
}

/// Values on a regular grid over `x_range` × `y_range`: `values[iy][ix]`.
#[derive(Clone, Debug)]
pub struct Heat {
    pub label: String,
    pub x_range: (f64, f64),
    pub y_range: (f64, f64),
    pub values: Vec<Vec<f64>>,
}

/// Conditions over time: one row each, shaded over the spans where it held.
#[derive(Clone, Debug)]
pub struct Timeline {
    pub axes: Axes,
    pub x_range: (f64, f64),
    pub rows: Vec<TimelineRow>,
}

#[derive(Clone, Debug)]
pub struct TimelineRow {
    pub label: String,
    /// `(start, end)` in x units.
    pub spans: Vec<(f64, f64)>,
}

#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    #[error("the bundled font could not be loaded")]
    Font,
    #[error("figure `{figure}`, panel `{panel}`: {problem}")]
    Data {
        figure: String,
        panel: String,
        problem: String,
    },
    #[error("figure `{figure}`: drawing failed: {problem}")]
    Draw { figure: String, problem: String },
    #[error("cannot write {}: {source}; check that the directory exists and is writable", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot encode {} as PNG: {source}", path.display())]
    Png {
        path: PathBuf,
        source: png::EncodingError,
    },
}

/// The two files a figure was written to, and their size in pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct Written {
    pub svg: PathBuf,
    pub png: PathBuf,
    pub size: (u32, u32),
}

impl Figure {
    /// The figure's size in pixels: the panel grid plus the title's strip.
    pub fn size(&self) -> (u32, u32) {
        let columns = self.columns.clamp(1, self.panels.len().max(1));
        let rows = self.panels.len().div_ceil(columns).max(1);
        (
            self.panel_size.0 * columns as u32,
            self.panel_size.1 * rows as u32 + draw::TITLE_HEIGHT,
        )
    }

    /// Writes `dir/stem.svg` and `dir/stem.png`. The data are checked first, so a bad value
    /// names its panel instead of producing a broken picture.
    pub fn write(&self, dir: &Path, stem: &str) -> Result<Written, FigureError> {
        draw::check(self)?;
        let size = self.size();
        let svg = dir.join(format!("{stem}.svg"));
        let png_path = dir.join(format!("{stem}.png"));
        let text = draw::svg(self, size)?;
        std::fs::write(&svg, text).map_err(|source| FigureError::Write {
            path: svg.clone(),
            source,
        })?;
        let pixels = draw::rgb(self, size)?;
        write_png(&png_path, size, &pixels)?;
        Ok(Written {
            svg,
            png: png_path,
            size,
        })
    }
}

fn write_png(path: &Path, (w, h): (u32, u32), rgb: &[u8]) -> Result<(), FigureError> {
    let file = std::fs::File::create(path).map_err(|source| FigureError::Write {
        path: path.to_owned(),
        source,
    })?;
    let png_error = |source| FigureError::Png {
        path: path.to_owned(),
        source,
    };
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(png_error)?;
    writer.write_image_data(rgb).map_err(png_error)?;
    writer.finish().map_err(png_error)
}

#[cfg(test)]
mod tests;
