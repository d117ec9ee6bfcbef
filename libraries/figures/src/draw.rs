//! Drawing a [`Figure`] with plotters onto any backend: the same code fills the SVG and the
//! PNG, so the two files always show the same picture.
use std::sync::OnceLock;

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::{
    Axes, BarChart, Figure, FigureError, LatentMap, Limit, LineChart, Panel, Rgb, Timeline,
};

/// Height of the strip above the panels that holds the figure's title (px).
pub(crate) const TITLE_HEIGHT: u32 = 50;
/// The family the bundled font is registered under (plotters' default family).
const FONT: &str = "sans-serif";
const TITLE_PT: u32 = 24;
const CAPTION_PT: u32 = 18;
const AXIS_PT: u32 = 16;
const TICK_PT: u32 = 14;
const LEGEND_PT: u32 = 14;

type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;
type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// Registers DejaVu Sans once per process: plotters' `ab_glyph` fonts come only from
/// registration, never from the system.
fn font_ready() -> Result<(), FigureError> {
    static LOADED: OnceLock<bool> = OnceLock::new();
    let loaded = LOADED.get_or_init(|| {
        plotters::style::register_font(
            FONT,
            FontStyle::Normal,
            include_bytes!("../fonts/DejaVuSans.ttf"),
        )
        .is_ok()
    });
    if *loaded {
        Ok(())
    } else {
        Err(FigureError::Font)
    }
}

/// The figure as an SVG document.
pub(crate) fn svg(fig: &Figure, size: (u32, u32)) -> Result<String, FigureError> {
    font_ready()?;
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, size).into_drawing_area();
        render(fig, &root)?;
        root.present().map_err(|e| drawing(fig, e))?;
    }
    Ok(text)
}

/// The figure as 8-bit RGB pixels, row by row.
pub(crate) fn rgb(fig: &Figure, (w, h): (u32, u32)) -> Result<Vec<u8>, FigureError> {
    font_ready()?;
    let mut pixels = vec![255u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
        render(fig, &root)?;
        root.present().map_err(|e| drawing(fig, e))?;
    }
    Ok(pixels)
}

fn drawing(fig: &Figure, e: impl std::fmt::Display) -> FigureError {
    FigureError::Draw {
        figure: fig.title.clone(),
        problem: e.to_string(),
    }
}

fn render<DB: DrawingBackend>(
    fig: &Figure,
    root: &DrawingArea<DB, Shift>,
) -> Result<(), FigureError> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| drawing(fig, e);
    root.fill(&WHITE).map_err(err)?;
    let (top, body) = root.split_vertically(TITLE_HEIGHT);
    let (w, _) = top.dim_in_pixel();
    top.draw_text(
        &fig.title,
        &TextStyle::from((FONT, TITLE_PT))
            .color(&BLACK)
            .pos(Pos::new(HPos::Center, VPos::Center)),
        (w as i32 / 2, TITLE_HEIGHT as i32 / 2),
    )
    .map_err(err)?;
    let columns = fig.columns.clamp(1, fig.panels.len().max(1));
    let rows = fig.panels.len().div_ceil(columns).max(1);
    for (panel, area) in fig.panels.iter().zip(body.split_evenly((rows, columns))) {
        match panel {
            Panel::Lines(c) => lines(&area, c),
            Panel::Bars(c) => bars(&area, c),
            Panel::Latent(m) => latent(&area, m),
            Panel::Timeline(t) => timeline(&area, t),
        }
        .map_err(err)?;
    }
    Ok(())
}

fn color(c: Rgb) -> RGBColor {
    RGBColor(c.0, c.1, c.2)
}

/// The range of `values`, widened by `pad` of its length on both sides (a flat series gets a
/// unit range around its value, so its line sits mid-panel rather than on an edge).
fn extent(values: impl Iterator<Item = f64>, pad: f64) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 * lo.abs().max(1.0) {
        return (lo - 1.0, hi + 1.0);
    }
    let d = (hi - lo) * pad;
    (lo - d, hi + d)
}

/// How the axis of a chart is labelled.
#[derive(Clone, Copy)]
enum Ticks<'a> {
    Numbers,
    /// Category `i` sits at `i`.
    Categories(&'a [String]),
}

/// The label of category `v` (empty between categories).
fn category(names: &[String], v: f64) -> String {
    let i = v.round();
    if (v - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < names.len() {
        names[i as usize].clone()
    } else {
        String::new()
    }
}

/// A captioned chart with its mesh and axis descriptions; every panel starts from this.
fn chart<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    axes: &Axes,
    (x, y): ((f64, f64), (f64, f64)),
    (x_ticks, y_ticks): (Ticks<'_>, Ticks<'_>),
) -> Result<Chart<'a, DB>, DrawingAreaErrorKind<DB::ErrorType>> {
    let y_label_width = match y_ticks {
        Ticks::Numbers => 75,
        Ticks::Categories(names) => {
            40 + 9 * names.iter().map(|n| n.chars().count()).max().unwrap_or(0) as u32
        }
    };
    let mut chart = ChartBuilder::on(area)
        .caption(&axes.title, (FONT, CAPTION_PT))
        .margin(12)
        .x_label_area_size(50)
        .y_label_area_size(y_label_width)
        .build_cartesian_2d(x.0..x.1, y.0..y.1)?;
    let x_names = |v: &f64| match x_ticks {
        Ticks::Numbers => format_tick(*v),
        Ticks::Categories(names) => category(names, *v),
    };
    let y_names = |v: &f64| match y_ticks {
        Ticks::Numbers => format_tick(*v),
        Ticks::Categories(names) => category(names, *v),
    };
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(&axes.x_label)
        .y_desc(&axes.y_label)
        .axis_desc_style((FONT, AXIS_PT))
        .label_style((FONT, TICK_PT))
        .light_line_style(BLACK.mix(0.04))
        .bold_line_style(BLACK.mix(0.12))
        .x_label_formatter(&x_names)
        .y_label_formatter(&y_names);
    // Numbers get a label per ~90 px across and ~45 px up, so they never crowd.
    let (w, h) = area.dim_in_pixel();
    match x_ticks {
        Ticks::Numbers => mesh.x_labels((w as usize / 90).max(3)),
        Ticks::Categories(names) => mesh.disable_x_mesh().x_labels(names.len()),
    };
    match y_ticks {
        Ticks::Numbers => mesh.y_labels((h as usize / 45).max(3)),
        Ticks::Categories(names) => mesh.disable_y_mesh().y_labels(names.len()),
    };
    mesh.draw()?;
    Ok(chart)
}

/// Tick labels with no more digits than they need (plotters prints the float's full
/// expansion, e.g. `0.30000000000000004`).
fn format_tick(v: f64) -> String {
    let text = format!("{:.6}", v);
    let text = text.trim_end_matches('0').trim_end_matches('.');
    if text == "-0" {
        "0".into()
    } else {
        text.into()
    }
}

/// Limits as dashed lines across the chart, each named in the legend.
fn draw_limits<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    limits: &[Limit],
    x: (f64, f64),
) -> DrawResult<DB> {
    for l in limits {
        let style = color(l.color).stroke_width(2);
        chart
            .draw_series(DashedLineSeries::new(
                [(x.0, l.value), (x.1, l.value)],
                8,
                5,
                style,
            ))?
            .label(limit_label(l))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 22, y)], style));
    }
    Ok(())
}

/// The legend of `labels`, in the corner whose legend-sized box covers the fewest `points`
/// (the data, and samples along limit lines and bars).
fn legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    points: impl Iterator<Item = (f64, f64)>,
    labels: &[String],
    (x, y): ((f64, f64), (f64, f64)),
) -> DrawResult<DB> {
    let count = labels.len();
    let longest = labels.iter().map(|l| l.chars().count()).max().unwrap_or(0);
    if count == 0 {
        return Ok(());
    }
    // The legend's box as fractions of the plotting area (~8 px per character at 14 pt).
    let (pw, ph) = chart.plotting_area().dim_in_pixel();
    let w = (longest * 8 + 60) as f64 / f64::from(pw.max(1));
    let h = (count * 20 + 30) as f64 / f64::from(ph.max(1));
    // Candidate boxes, preferred in this order: upper, middle, lower; right before left.
    use SeriesLabelPosition as P;
    let corners = [
        (P::UpperRight, 1.0 - h / 2.0, false),
        (P::UpperLeft, 1.0 - h / 2.0, true),
        (P::MiddleRight, 0.5, false),
        (P::MiddleLeft, 0.5, true),
        (P::LowerRight, h / 2.0, false),
        (P::LowerLeft, h / 2.0, true),
    ];
    let mut covered = [0usize; 6];
    for (px, py) in points {
        let (fx, fy) = ((px - x.0) / (x.1 - x.0), (py - y.0) / (y.1 - y.0));
        for (c, (_, centre, left)) in covered.iter_mut().zip(&corners) {
            let across = if *left { fx < w } else { fx > 1.0 - w };
            *c += usize::from(across && (fy - centre).abs() < h / 2.0);
        }
    }
    let best = (0..corners.len()).min_by_key(|&i| covered[i]).unwrap_or(0);
    chart
        .configure_series_labels()
        .position(corners[best].0.clone())
        .margin(10)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.3))
        .label_font((FONT, LEGEND_PT))
        .draw()
}

/// Points along each limit line, so that the legend avoids them too.
fn along_limits(limits: &[Limit], x: (f64, f64)) -> impl Iterator<Item = (f64, f64)> + '_ {
    limits.iter().flat_map(move |l| {
        (0..=40).map(move |i| (x.0 + (x.1 - x.0) * f64::from(i) / 40.0, l.value))
    })
}

fn limit_label(l: &Limit) -> String {
    format!("{} ({})", l.label, format_tick(l.value))
}

/// The legend's labels: the series', then the limits' as [`draw_limits`] names them.
fn legend_labels<'s>(series: impl Iterator<Item = &'s str>, limits: &[Limit]) -> Vec<String> {
    series
        .map(str::to_owned)
        .chain(limits.iter().map(limit_label))
        .collect()
}

fn lines<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, c: &LineChart) -> DrawResult<DB> {
    let xs = c.series.iter().flat_map(|s| {
        s.points
            .iter()
            .map(|p| p.0)
            .chain(s.band.iter().map(|b| b.0))
    });
    let ys = c
        .series
        .iter()
        .flat_map(|s| {
            s.points
                .iter()
                .map(|p| p.1)
                .chain(s.band.iter().flat_map(|b| [b.1, b.2]))
        })
        .chain(c.limits.iter().map(|l| l.value));
    let range = (extent(xs, 0.0), extent(ys, 0.08));
    let mut chart = chart(area, &c.axes, range, (Ticks::Numbers, Ticks::Numbers))?;
    // Bands first, so that every line is drawn over them.
    for s in c.series.iter().filter(|s| !s.band.is_empty()) {
        let outline: Vec<(f64, f64)> = s
            .band
            .iter()
            .map(|b| (b.0, b.2))
            .chain(s.band.iter().rev().map(|b| (b.0, b.1)))
            .collect();
        chart.draw_series(std::iter::once(Polygon::new(
            outline,
            color(s.color).mix(0.18).filled(),
        )))?;
    }
    for s in &c.series {
        let style = color(s.color).stroke_width(2);
        let points = s.points.iter().copied();
        let drawn = if s.dashed {
            chart.draw_series(DashedLineSeries::new(points, 6, 4, style))?
        } else {
            chart.draw_series(LineSeries::new(points, style))?
        };
        drawn
            .label(&s.label)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 22, y)], style));
    }
    draw_limits(&mut chart, &c.limits, range.0)?;
    let labels = legend_labels(c.series.iter().map(|s| s.label.as_str()), &c.limits);
    legend(
        &mut chart,
        c.series
            .iter()
            .flat_map(|s| s.points.iter().copied())
            .chain(along_limits(&c.limits, range.0)),
        &labels,
        range,
    )
}

fn bars<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, c: &BarChart) -> DrawResult<DB> {
    let value = |s: usize, k: usize| c.series[s].values.get(k).copied().flatten();
    let ys = c
        .series
        .iter()
        .flat_map(|s| s.values.iter().flatten().copied())
        .chain(c.limits.iter().map(|l| l.value))
        .chain([0.0]);
    let (lo, hi) = extent(ys, 0.0);
    // Room above the tallest bar for its value and the legend.
    let y = (lo.min(0.0), hi + 0.3 * (hi - lo));
    let x = (-0.5, c.categories.len() as f64 - 0.5);
    let mut chart = chart(
        area,
        &c.axes,
        (x, y),
        (Ticks::Categories(&c.categories), Ticks::Numbers),
    )?;
    // In each category the series with a value there share 80 % of its width.
    let present: Vec<Vec<usize>> = (0..c.categories.len())
        .map(|k| {
            (0..c.series.len())
                .filter(|&s| value(s, k).is_some())
                .collect()
        })
        .collect();
    let slot = |s: usize, k: usize| -> Option<(f64, f64, f64)> {
        let v = value(s, k)?;
        let at = present[k].iter().position(|&p| p == s)?;
        let width = 0.8 / present[k].len() as f64;
        let left = k as f64 - 0.4 + at as f64 * width;
        Some((left + 0.04 * width, left + 0.96 * width, v))
    };
    // Per series, (left, right, value) of its bars.
    let rects: Vec<Vec<(f64, f64, f64)>> = (0..c.series.len())
        .map(|s| (0..c.categories.len()).filter_map(|k| slot(s, k)).collect())
        .collect();
    for (series, rects) in c.series.iter().zip(&rects) {
        let fill = color(series.color).filled();
        chart
            .draw_series(
                rects
                    .iter()
                    .map(|&(a, b, v)| Rectangle::new([(a, 0.0), (b, v)], fill)),
            )?
            .label(&series.label)
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 16, y + 6)], fill));
        if let Some(decimals) = c.value_decimals {
            let style = TextStyle::from((FONT, TICK_PT))
                .color(&BLACK)
                .pos(Pos::new(HPos::Center, VPos::Bottom));
            chart.draw_series(rects.iter().map(|&(a, b, v)| {
                Text::new(
                    format!("{v:.decimals$}"),
                    ((a + b) / 2.0, v.max(0.0)),
                    style.clone(),
                )
            }))?;
        }
    }
    draw_limits(&mut chart, &c.limits, x)?;
    // The legend avoids whole bars, not only their tops.
    let covered = rects.iter().flatten().flat_map(|&(a, b, v)| {
        [0.0, 0.25, 0.5, 0.75, 1.0]
            .into_iter()
            .flat_map(move |f| [(a, v * f), (b, v * f)])
    });
    let labels = legend_labels(c.series.iter().map(|s| s.label.as_str()), &c.limits);
    legend(
        &mut chart,
        covered.chain(along_limits(&c.limits, x)),
        &labels,
        (x, y),
    )
}

/// The colour at `f` (0..1) of a scale through `stops`, evenly spaced.
fn along(stops: &[(u8, u8, u8)], f: f64) -> RGBColor {
    let pos = f.clamp(0.0, 1.0) * (stops.len() - 1) as f64;
    let i = (pos.floor() as usize).min(stops.len() - 2);
    let w = pos - i as f64;
    let mix = |a: u8, b: u8| (f64::from(a) + w * (f64::from(b) - f64::from(a))).round() as u8;
    let (a, b) = (stops[i], stops[i + 1]);
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// Low values light, high values dark: the heat map stays a background for the points.
fn heat_color(f: f64) -> RGBColor {
    along(&[(250, 250, 250), (95, 100, 120)], f)
}

/// Viridis (matplotlib's default scale, readable with colour blindness) for time.
fn time_color(t: f64) -> RGBColor {
    along(
        &[
            (68, 1, 84),
            (70, 50, 127),
            (54, 92, 141),
            (39, 127, 143),
            (31, 162, 136),
            (74, 194, 110),
            (160, 219, 57),
            (254, 232, 37),
        ],
        t,
    )
}

fn latent<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, m: &LatentMap) -> DrawResult<DB> {
    let (w, _) = area.dim_in_pixel();
    let (plot, scales) = area.split_horizontally(w.saturating_sub(300));
    let heat = &m.heat;
    let range = (heat.x_range, heat.y_range);
    let mut chart = chart(&plot, &m.axes, range, (Ticks::Numbers, Ticks::Numbers))?;
    let finite = heat.values.iter().flatten().copied();
    let (vmin, vmax) = extent(finite, 0.0);
    let (ny, nx) = (heat.values.len(), heat.values.first().map_or(0, Vec::len));
    let (dx, dy) = (
        (heat.x_range.1 - heat.x_range.0) / nx.max(1) as f64,
        (heat.y_range.1 - heat.y_range.0) / ny.max(1) as f64,
    );
    chart.draw_series(heat.values.iter().enumerate().flat_map(|(iy, row)| {
        row.iter().enumerate().map(move |(ix, &v)| {
            let (x0, y0) = (
                heat.x_range.0 + ix as f64 * dx,
                heat.y_range.0 + iy as f64 * dy,
            );
            Rectangle::new(
                [(x0, y0), (x0 + dx, y0 + dy)],
                heat_color((v - vmin) / (vmax - vmin)).filled(),
            )
        })
    }))?;
    chart
        .draw_series(
            m.points
                .iter()
                .map(|&(x, y, t)| Circle::new((x, y), 3, time_color(t).filled())),
        )?
        .label(&m.points_label)
        .legend(|(x, y)| Circle::new((x + 8, y), 4, time_color(0.5).filled()));
    let path = color(Rgb::RED).stroke_width(3);
    chart
        .draw_series(LineSeries::new(m.path.iter().copied(), path))?
        .label(&m.path_label)
        .legend(move |(x, y)| PathElement::new([(x, y), (x + 22, y)], path));
    legend(
        &mut chart,
        m.points
            .iter()
            .map(|p| (p.0, p.1))
            .chain(m.path.iter().copied()),
        &[m.points_label.clone(), m.path_label.clone()],
        range,
    )?;
    let halves = scales.split_evenly((1, 2));
    colour_scale(&halves[0], &heat.label, (vmin, vmax), heat_color)?;
    colour_scale(&halves[1], "time (normalised)", (0.0, 1.0), time_color)
}

/// A vertical colour bar over `range`, labelled on its right.
fn colour_scale<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    label: &str,
    range: (f64, f64),
    map: fn(f64) -> RGBColor,
) -> DrawResult<DB> {
    let mut chart = ChartBuilder::on(area)
        .margin_top(45)
        .margin_bottom(62)
        .margin_left(20)
        .margin_right(24)
        .right_y_label_area_size(80)
        .build_cartesian_2d(0.0..1.0, range.0..range.1)?;
    let labels = |v: &f64| format_tick(*v);
    chart
        .configure_mesh()
        .disable_x_mesh()
        .disable_y_mesh()
        .disable_x_axis()
        .y_desc(label)
        .axis_desc_style((FONT, TICK_PT))
        .label_style((FONT, TICK_PT - 2))
        .y_labels(6)
        .y_label_formatter(&labels)
        .draw()?;
    const STEPS: usize = 64;
    let step = (range.1 - range.0) / STEPS as f64;
    chart.draw_series((0..STEPS).map(|i| {
        let y0 = range.0 + i as f64 * step;
        Rectangle::new(
            [(0.0, y0), (1.0, y0 + step)],
            map((i as f64 + 0.5) / STEPS as f64).filled(),
        )
    }))?;
    Ok(())
}

fn timeline<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, t: &Timeline) -> DrawResult<DB> {
    let n = t.rows.len();
    // The first row on top: row i sits at y = n - 1 - i.
    let names: Vec<String> = t.rows.iter().rev().map(|r| r.label.clone()).collect();
    let y = (-0.5, n as f64 - 0.5);
    let mut chart = chart(
        area,
        &t.axes,
        (t.x_range, y),
        (Ticks::Numbers, Ticks::Categories(&names)),
    )?;
    // A faint lane per row, so a row that never held still reads as "never".
    chart.draw_series((0..n).map(|i| {
        let y = i as f64;
        Rectangle::new(
            [(t.x_range.0, y - 0.4), (t.x_range.1, y + 0.4)],
            BLACK.mix(0.04).filled(),
        )
    }))?;
    for (i, row) in t.rows.iter().enumerate() {
        let y = (n - 1 - i) as f64;
        let fill = color(crate::PALETTE[i % crate::PALETTE.len()]).filled();
        chart.draw_series(
            row.spans
                .iter()
                .map(|&(a, b)| Rectangle::new([(a, y - 0.35), (b, y + 0.35)], fill)),
        )?;
    }
    Ok(())
}

/// Checks a figure's data before anything is drawn: finite values, a shape per kind.
pub(crate) fn check(fig: &Figure) -> Result<(), FigureError> {
    let fail = |panel: &Axes, problem: String| FigureError::Data {
        figure: fig.title.clone(),
        panel: panel.title.clone(),
        problem,
    };
    if fig.panels.is_empty() {
        return Err(FigureError::Data {
            figure: fig.title.clone(),
            panel: String::new(),
            problem: "the figure has no panels".into(),
        });
    }
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    let ordered = |r: (f64, f64)| finite(&[r.0, r.1]) && r.0 < r.1;
    for panel in &fig.panels {
        match panel {
            Panel::Lines(c) => {
                if c.series.iter().all(|s| s.points.is_empty()) {
                    return Err(fail(&c.axes, "no data to draw".into()));
                }
                for s in &c.series {
                    let ok = s.points.iter().all(|p| finite(&[p.0, p.1]))
                        && s.band.iter().all(|b| finite(&[b.0, b.1, b.2]));
                    if !ok {
                        return Err(fail(&c.axes, format!("series `{}` is not finite", s.label)));
                    }
                }
            }
            Panel::Bars(c) => {
                if c.categories.is_empty() {
                    return Err(fail(&c.axes, "no categories".into()));
                }
                for s in &c.series {
                    if s.values.len() != c.categories.len()
                        || !s.values.iter().flatten().all(|v| v.is_finite())
                    {
                        return Err(fail(
                            &c.axes,
                            format!(
                                "series `{}` needs one finite value or none per category ({})",
                                s.label,
                                c.categories.len()
                            ),
                        ));
                    }
                }
            }
            Panel::Latent(m) => {
                let h = &m.heat;
                let width = h.values.first().map_or(0, Vec::len);
                if width == 0
                    || h.values.iter().any(|r| r.len() != width || !finite(r))
                    || !ordered(h.x_range)
                    || !ordered(h.y_range)
                {
                    return Err(fail(
                        &m.axes,
                        "the heat map needs a finite, rectangular grid over increasing ranges"
                            .into(),
                    ));
                }
                let points_ok = m.points.iter().all(|p| finite(&[p.0, p.1, p.2]))
                    && m.path.iter().all(|p| finite(&[p.0, p.1]));
                if !points_ok {
                    return Err(fail(&m.axes, "points or path are not finite".into()));
                }
            }
            Panel::Timeline(t) => {
                let spans_ok = t
                    .rows
                    .iter()
                    .flat_map(|r| &r.spans)
                    .all(|s| finite(&[s.0, s.1]));
                if t.rows.is_empty() || !ordered(t.x_range) || !spans_ok {
                    return Err(fail(
                        &t.axes,
                        "a timeline needs rows, finite spans and an increasing time range".into(),
                    ));
                }
            }
        }
    }
    Ok(())
}
