//! SVG figures of closed-loop results: plain series data in, a self-contained SVG document out.
//!
//! The paper's section 5 shows every result as a grid of 2-D panels: x-y paths against the
//! reference (Figures 6, 10, 12, 15), states, inputs and errors over time (Figures 4, 5, 7, 13),
//! trigger instants with the prediction horizon (Figures 8, 14), accumulated trigger counts
//! (Figure 9) and true against estimated disturbance (Figures 11, 16). This module draws such
//! grids from plain data ([`Figure`] of [`Panel`]s of [`Series`]) with plotters' SVG backend.
//!
//! Text is written as SVG `<text>` elements naming the `sans-serif` family, so rendering needs
//! no font files and no system library. Axis ranges come from the finite data with a 5 %
//! margin; NaN and infinite points are skipped. Series `i` of every panel gets colour
//! [`PALETTE`]`[i % 8]`, so the same controller keeps its colour across panels when callers
//! keep the same series order.
//!
//! # Example
//!
//! A Figure 8 style panel: trigger instants as markers, the adaptive horizon as a step.
//!
//! ```
//! use tracking::plot::{render_svg, Figure, Panel, Series};
//!
//! let horizon: Vec<(f64, f64)> = (0..30).map(|k| (0.1 * k as f64, (20 - k / 2).max(5) as f64)).collect();
//! let triggers: Vec<(f64, f64)> = [0.0, 0.4, 0.9, 1.7].iter().map(|&t| (t, 1.0)).collect();
//! let panel = Panel::new("APET-MPC", "t [s]", "horizon N / trigger")
//!     .with_series(Series::step("horizon N", horizon))
//!     .with_series(Series::markers("trigger instants", triggers));
//! let svg = render_svg(&Figure::grid("Figure 8", 1, vec![panel]))?;
//! assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
//! # Ok::<(), tracking::plot::PlotError>(())
//! ```

use std::fs;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use serde::{Deserialize, Serialize};

/// Errors of figure rendering and writing.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlotError {
    /// The figure holds no panel.
    #[error("figure {title:?} has no panels")]
    NoPanels {
        /// Title of the offending figure.
        title: String,
    },
    /// The grid needs at least one column.
    #[error("figure {title:?} has {columns} columns; at least 1 is needed")]
    InvalidColumns {
        /// Title of the offending figure.
        title: String,
        /// The requested number of columns.
        columns: usize,
    },
    /// Each grid cell must be at least [`MIN_PANEL_WIDTH_PX`] x [`MIN_PANEL_HEIGHT_PX`], and the
    /// figure at most [`MAX_FIGURE_SIZE_PX`] on either side.
    #[error(
        "figure {title:?} of {width}x{height} px gives {cell_width}x{cell_height} px per panel; \
         panels need at least {MIN_PANEL_WIDTH_PX}x{MIN_PANEL_HEIGHT_PX} px and figures at most \
         {MAX_FIGURE_SIZE_PX} px a side"
    )]
    InvalidSize {
        /// Title of the offending figure.
        title: String,
        /// Figure width in pixels.
        width: u32,
        /// Figure height in pixels.
        height: u32,
        /// Width of one grid cell in pixels.
        cell_width: u32,
        /// Height of one grid cell in pixels.
        cell_height: u32,
    },
    /// A fixed y range must lie within `-/+` [`PLOT_LIMIT`] with `lower < upper`.
    #[error(
        "panel {panel:?} has y range ({lower}, {upper}); it must lie within -/+ {limit:e} with lower < upper",
        limit = PLOT_LIMIT
    )]
    InvalidYRange {
        /// Title of the offending panel.
        panel: String,
        /// Requested lower bound.
        lower: f64,
        /// Requested upper bound.
        upper: f64,
    },
    /// plotters failed while drawing (the in-memory SVG backend itself does no I/O).
    #[error("drawing {part:?} failed: {message}")]
    Drawing {
        /// Title of the panel being drawn, or `figure <title>` for the figure frame.
        part: String,
        /// plotters' description of the failure.
        message: String,
    },
    /// The folder that should hold the file does not exist.
    #[error("folder {} for the figure does not exist", folder.display())]
    MissingFolder {
        /// The missing folder.
        folder: PathBuf,
    },
    /// The path names no file (it is empty or ends in `..`).
    #[error("path {} names no file", path.display())]
    InvalidPath {
        /// The offending path.
        path: PathBuf,
    },
    /// Creating, writing or renaming the file failed.
    #[error("cannot write figure {}: {source}", path.display())]
    Io {
        /// The file that was being written.
        path: PathBuf,
        /// The underlying failure.
        source: std::io::Error,
    },
}

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum SeriesStyle {
    /// Solid polyline through the points in their order.
    #[default]
    Line,
    /// Dashed polyline (`stroke-dasharray` 7 px on, 4 px off), e.g. a reference trajectory.
    Dashed,
    /// Piecewise constant, zero-order hold: `y_i` holds on `[x_i, x_{i+1})`, e.g. the
    /// prediction horizon over time. Points should be sorted by `x`.
    Step,
    /// A filled circle of radius 3 px per point and no line, e.g. trigger instants.
    Markers,
}

/// One labelled data series of a panel.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Series {
    /// Legend text; an empty label gives no legend entry.
    pub label: String,
    /// `(x, y)` pairs in data units, drawn in order; non-finite pairs are skipped (a line joins
    /// its neighbours across them).
    pub points: Vec<(f64, f64)>,
    /// How the points are drawn.
    pub style: SeriesStyle,
}

impl Series {
    /// A series of the given style.
    pub fn new(label: impl Into<String>, points: Vec<(f64, f64)>, style: SeriesStyle) -> Self {
        Self {
            label: label.into(),
            points,
            style,
        }
    }

    /// A [`SeriesStyle::Line`] series.
    pub fn line(label: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self::new(label, points, SeriesStyle::Line)
    }

    /// A [`SeriesStyle::Dashed`] series.
    pub fn dashed(label: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self::new(label, points, SeriesStyle::Dashed)
    }

    /// A [`SeriesStyle::Step`] series.
    pub fn step(label: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self::new(label, points, SeriesStyle::Step)
    }

    /// A [`SeriesStyle::Markers`] series.
    pub fn markers(label: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self::new(label, points, SeriesStyle::Markers)
    }

    /// The points a figure draws: finite, and within [`PLOT_LIMIT`] in both coordinates.
    fn drawable_points(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        self.points
            .iter()
            .copied()
            .filter(|(x, y)| x.abs() <= PLOT_LIMIT && y.abs() <= PLOT_LIMIT)
    }
}

/// One set of axes with its series.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Panel {
    /// Caption above the axes.
    pub title: String,
    /// x-axis description, with its unit, e.g. `"t [s]"`.
    pub x_label: String,
    /// y-axis description, with its unit.
    pub y_label: String,
    /// Series drawn in order (later ones on top); series `i` gets [`PALETTE`]`[i % 8]`.
    pub series: Vec<Series>,
    /// Keep one data unit in x as long on screen as one in y (x-y paths in metres): the range
    /// of the axis with room to spare is widened about its centre.
    pub equal_aspect: bool,
    /// Fixed y range `(lower, upper)` instead of the data's; with `equal_aspect` it is the
    /// smallest y range shown (it may be widened to keep the aspect).
    pub y_range: Option<(f64, f64)>,
}

impl Panel {
    /// A panel with no series, free aspect and a data-driven y range.
    pub fn new(
        title: impl Into<String>,
        x_label: impl Into<String>,
        y_label: impl Into<String>,
    ) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            ..Self::default()
        }
    }

    /// The panel with `series` appended.
    pub fn with_series(mut self, series: Series) -> Self {
        self.series.push(series);
        self
    }
}

/// A grid of panels filled row by row, with an optional title above.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Figure {
    /// Title above the grid; empty for none.
    pub title: String,
    /// Panels in row-major order; `ceil(panels.len() / columns)` rows.
    pub panels: Vec<Panel>,
    /// Number of grid columns, at least 1.
    pub columns: usize,
    /// Total width in pixels (SVG user units).
    pub width: u32,
    /// Total height in pixels (SVG user units).
    pub height: u32,
}

/// Default width of one grid cell used by [`Figure::grid`], pixels.
pub const DEFAULT_PANEL_WIDTH_PX: u32 = 560;
/// Default height of one grid cell used by [`Figure::grid`], pixels.
pub const DEFAULT_PANEL_HEIGHT_PX: u32 = 400;
/// Largest figure width or height, pixels; plotters works in `i32` pixel coordinates.
pub const MAX_FIGURE_SIZE_PX: u32 = 20_000;
/// Smallest grid cell width that keeps tick labels readable, pixels.
pub const MIN_PANEL_WIDTH_PX: u32 = 280;
/// Smallest grid cell height that keeps tick labels readable, pixels.
pub const MIN_PANEL_HEIGHT_PX: u32 = 220;

impl Figure {
    /// A figure with `columns` columns sized [`DEFAULT_PANEL_WIDTH_PX`] x
    /// [`DEFAULT_PANEL_HEIGHT_PX`] per cell (plus 40 px for a non-empty title). A `columns` of 0
    /// is kept, and [`render_svg`] reports it.
    pub fn grid(title: impl Into<String>, columns: usize, panels: Vec<Panel>) -> Self {
        let title = title.into();
        let rows = panels.len().div_ceil(columns.max(1)).max(1);
        let title_height = if title.is_empty() { 0 } else { TITLE_HEIGHT_PX };
        let to_px = |n: usize| u32::try_from(n).unwrap_or(u32::MAX);
        Self {
            width: DEFAULT_PANEL_WIDTH_PX.saturating_mul(to_px(columns.max(1))),
            height: DEFAULT_PANEL_HEIGHT_PX
                .saturating_mul(to_px(rows))
                .saturating_add(title_height),
            title,
            panels,
            columns,
        }
    }

    fn rows(&self) -> usize {
        self.panels.len().div_ceil(self.columns.max(1))
    }
}

/// Series colours, as `[r, g, b]`: the Okabe-Ito colour-blind safe set without its yellow
/// (too faint on white), then black and grey.
pub const PALETTE: [[u8; 3]; 8] = [
    [0x00, 0x72, 0xB2], // blue
    [0xD5, 0x5E, 0x00], // vermillion
    [0x00, 0x9E, 0x73], // bluish green
    [0xCC, 0x79, 0xA7], // reddish purple
    [0xE6, 0x9F, 0x00], // orange
    [0x56, 0xB4, 0xE9], // sky blue
    [0x00, 0x00, 0x00], // black
    [0x80, 0x80, 0x80], // grey
];

const FONT: &str = "sans-serif";
const TITLE_HEIGHT_PX: u32 = 40;
const LINE_WIDTH_PX: u32 = 2;
/// Figure title sizes tried in turn until the title fits the figure width.
const FIGURE_TITLE_SIZES: [f64; 3] = [24.0, 20.0, 16.0];
/// Panel caption sizes tried in turn until the caption fits its cell.
const CAPTION_SIZES: [f64; 4] = [19.0, 17.0, 15.0, 13.0];
/// Legend text sizes tried in turn until the legend box fits in 60 % of the plot width.
const LEGEND_SIZES: [f64; 3] = [14.0, 12.5, 11.0];
/// Legend box width beyond its text, pixels: the 26 px sample area, 8 px padding on both
/// sides and the 8 px margin to the axes.
const LEGEND_EXTRA_WIDTH_PX: f64 = 50.0;
const MARKER_RADIUS_PX: u32 = 3;
/// Relative margin added on each side of the data range.
const RANGE_MARGIN: f64 = 0.05;
/// Number of tick labels asked of plotters per axis.
const X_TICKS: usize = 7;
const Y_TICKS: usize = 6;

/// plotters 0.3's SVG backend writes no dash attribute, so dashed series are drawn as one
/// polyline with this opacity, which [`render_svg`] then rewrites into `stroke-dasharray`.
/// No other element uses it, and user text cannot forge the attribute because the backend
/// escapes `"` in text.
const DASH_TAG_ALPHA: f64 = 0.996;
const DASH_TAG_ATTRIBUTE: &str = "opacity=\"0.996\"";
const DASH_ATTRIBUTES: &str = "opacity=\"1\" stroke-dasharray=\"7 4\"";

/// Renders the figure into an SVG document held in memory.
///
/// # Errors
///
/// [`PlotError::NoPanels`], [`PlotError::InvalidColumns`], [`PlotError::InvalidSize`] and
/// [`PlotError::InvalidYRange`] for an invalid figure; [`PlotError::Drawing`], naming the
/// panel, if plotters fails.
pub fn render_svg(figure: &Figure) -> Result<String, PlotError> {
    validate(figure)?;
    let mut buffer = String::new();
    {
        let root =
            SVGBackend::with_string(&mut buffer, (figure.width, figure.height)).into_drawing_area();
        let figure_part = format!("figure {}", figure.title);
        let drawing_error = |error: DrawingAreaErrorKind<std::io::Error>| PlotError::Drawing {
            part: figure_part.clone(),
            message: error.to_string(),
        };
        root.fill(&WHITE).map_err(drawing_error)?;
        let grid_area = if figure.title.is_empty() {
            root.clone()
        } else {
            let (title_area, rest) = root.split_vertically(TITLE_HEIGHT_PX);
            let available = f64::from(figure.width.saturating_sub(16));
            let (size, title) = fit_text(&figure.title, available, &FIGURE_TITLE_SIZES);
            title_area
                .draw(&Text::new(
                    title,
                    (i32::try_from(figure.width / 2).unwrap_or(0), 10),
                    (FONT, size)
                        .into_font()
                        .style(FontStyle::Bold)
                        .color(&BLACK)
                        .pos(Pos::new(HPos::Center, VPos::Top)),
                ))
                .map_err(drawing_error)?;
            rest
        };
        let cells = grid_area.split_evenly((figure.rows(), figure.columns));
        for (panel, cell) in figure.panels.iter().zip(cells.iter()) {
            let panel_error = |message: String| PlotError::Drawing {
                part: panel.title.clone(),
                message,
            };
            let plot_size = plotting_area_size(cell.dim_in_pixel(), panel).map_err(panel_error)?;
            draw_panel(cell, panel, plot_size).map_err(|error| panel_error(error.to_string()))?;
        }
        root.present().map_err(drawing_error)?;
    }
    Ok(buffer.replace(DASH_TAG_ATTRIBUTE, DASH_ATTRIBUTES))
}

/// Renders the figure and writes it to `path`: the document goes to a temporary file in the
/// same folder, is flushed to disk, and is renamed over `path`, so readers see either the old
/// file or the complete new one, never a partial one.
///
/// # Errors
///
/// Every error of [`render_svg`] (the file is then left untouched);
/// [`PlotError::InvalidPath`] if `path` names no file; [`PlotError::MissingFolder`] if its
/// folder does not exist; [`PlotError::Io`] if creating, writing or renaming fails.
pub fn write_svg(path: &Path, figure: &Figure) -> Result<(), PlotError> {
    let svg = render_svg(figure)?;
    let file_name = path.file_name().ok_or_else(|| PlotError::InvalidPath {
        path: path.to_path_buf(),
    })?;
    let folder = match path.parent() {
        Some(parent) if !parent.as_os_str().is_empty() => parent,
        _ => Path::new("."),
    };
    if !folder.is_dir() {
        return Err(PlotError::MissingFolder {
            folder: folder.to_path_buf(),
        });
    }
    // Unique per process and call, so concurrent writers never share a temporary file.
    static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);
    let temp_path = folder.join(format!(
        ".{}.{}-{}.tmp",
        file_name.to_string_lossy(),
        std::process::id(),
        TEMP_COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let written = (|| {
        let mut file = fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&temp_path)?;
        file.write_all(svg.as_bytes())?;
        file.sync_all()?;
        drop(file);
        fs::rename(&temp_path, path)
    })();
    written.map_err(|source| {
        // Best effort: the temporary file may not exist if its creation was what failed.
        let _ = fs::remove_file(&temp_path);
        PlotError::Io {
            path: path.to_path_buf(),
            source,
        }
    })
}

fn validate(figure: &Figure) -> Result<(), PlotError> {
    if figure.panels.is_empty() {
        return Err(PlotError::NoPanels {
            title: figure.title.clone(),
        });
    }
    if figure.columns == 0 {
        return Err(PlotError::InvalidColumns {
            title: figure.title.clone(),
            columns: figure.columns,
        });
    }
    let title_height = if figure.title.is_empty() {
        0
    } else {
        TITLE_HEIGHT_PX
    };
    let columns = u32::try_from(figure.columns).unwrap_or(u32::MAX);
    let rows = u32::try_from(figure.rows()).unwrap_or(u32::MAX);
    let cell_width = figure.width / columns;
    let cell_height = figure.height.saturating_sub(title_height) / rows;
    if cell_width < MIN_PANEL_WIDTH_PX
        || cell_height < MIN_PANEL_HEIGHT_PX
        || figure.width > MAX_FIGURE_SIZE_PX
        || figure.height > MAX_FIGURE_SIZE_PX
    {
        return Err(PlotError::InvalidSize {
            title: figure.title.clone(),
            width: figure.width,
            height: figure.height,
            cell_width,
            cell_height,
        });
    }
    for panel in &figure.panels {
        let Some((lower, upper)) = panel.y_range else {
            continue;
        };
        if !(lower.abs() <= PLOT_LIMIT && upper.abs() <= PLOT_LIMIT && lower < upper) {
            return Err(PlotError::InvalidYRange {
                panel: panel.title.clone(),
                lower,
                upper,
            });
        }
    }
    Ok(())
}

type PanelResult = Result<(), DrawingAreaErrorKind<std::io::Error>>;

/// Chart layout shared by the sizing pass and the drawing pass, so both agree on the
/// plotting area.
fn chart_builder<'a, 'b>(
    area: &'a DrawingArea<SVGBackend<'b>, Shift>,
    panel: &Panel,
) -> ChartBuilder<'a, 'b, SVGBackend<'b>> {
    let mut builder = ChartBuilder::on(area);
    builder
        .margin_top(6)
        .margin_bottom(8)
        .margin_left(8)
        .margin_right(18)
        .x_label_area_size(48)
        .y_label_area_size(64);
    if !panel.title.is_empty() {
        let available = f64::from(area.dim_in_pixel().0.saturating_sub(16));
        let (size, title) = fit_text(&panel.title, available, &CAPTION_SIZES);
        builder.caption(title, (FONT, size).into_font().color(&BLACK));
    }
    builder
}

/// Plotting area size in pixels `(width, height)` for `panel` in a cell of `cell_size`,
/// measured by building the same chart on a scratch backend.
fn plotting_area_size(cell_size: (u32, u32), panel: &Panel) -> Result<(f64, f64), String> {
    let mut scratch = String::new();
    let area = SVGBackend::with_string(&mut scratch, cell_size).into_drawing_area();
    let chart = chart_builder(&area, panel)
        .build_cartesian_2d(0.0..1.0, 0.0..1.0)
        .map_err(|error| error.to_string())?;
    let (x_pixels, y_pixels) = chart.plotting_area().get_pixel_range();
    Ok((
        f64::from((x_pixels.end - x_pixels.start).max(1)),
        f64::from((y_pixels.end - y_pixels.start).max(1)),
    ))
}

fn draw_panel(
    cell: &DrawingArea<SVGBackend<'_>, Shift>,
    panel: &Panel,
    plot_size: (f64, f64),
) -> PanelResult {
    let has_data = panel
        .series
        .iter()
        .any(|series| series.drawable_points().next().is_some());
    let x_data = finite_extent(
        panel
            .series
            .iter()
            .flat_map(|series| series.drawable_points().map(|(x, _)| x)),
    );
    let y_data = finite_extent(
        panel
            .series
            .iter()
            .flat_map(|series| series.drawable_points().map(|(_, y)| y)),
    );
    let mut x_range = x_data.map_or((0.0, 1.0), padded_range);
    let mut y_range = panel
        .y_range
        .or_else(|| y_data.map(padded_range))
        .unwrap_or((0.0, 1.0));
    if panel.equal_aspect {
        (x_range, y_range) = equal_aspect_ranges(x_range, y_range, plot_size);
    }
    let mut legend = legend_placement(panel, x_range, y_range, plot_size);
    // A fixed y range is the caller's choice and stays as given.
    let crowded_legend_height = legend
        .as_ref()
        .filter(|placement| placement.covered > 0 && panel.y_range.is_none())
        .map(|placement| placement.height_fraction);
    if let Some(height_fraction) = crowded_legend_height {
        // Every corner holds data: raise the top of the y range until the data sits below a
        // strip as tall as the legend box (at most doubling the span).
        let free_fraction = height_fraction.min(0.5);
        y_range.1 = y_range.0 + (y_range.1 - y_range.0) / (1.0 - free_fraction);
        if panel.equal_aspect {
            (x_range, y_range) = equal_aspect_ranges(x_range, y_range, plot_size);
        }
        legend = legend_placement(panel, x_range, y_range, plot_size);
    }

    let mut chart = chart_builder(cell, panel)
        .build_cartesian_2d(x_range.0..x_range.1, y_range.0..y_range.1)?;
    let x_format = tick_formatter(x_range, X_TICKS);
    let y_format = tick_formatter(y_range, Y_TICKS);
    chart
        .configure_mesh()
        .x_desc(panel.x_label.as_str())
        .y_desc(panel.y_label.as_str())
        .x_labels(X_TICKS)
        .y_labels(Y_TICKS)
        .x_label_formatter(&x_format)
        .y_label_formatter(&y_format)
        .label_style((FONT, 14).into_font().color(&BLACK))
        .axis_desc_style((FONT, 15).into_font().color(&BLACK))
        .bold_line_style(RGBColor(0xDD, 0xDD, 0xDD))
        // A minor grid under every major one clutters small panels; plotters skips invisible
        // strokes entirely.
        .light_line_style(TRANSPARENT)
        .axis_style(RGBColor(0x40, 0x40, 0x40))
        .draw()?;

    for (index, series) in panel.series.iter().enumerate() {
        draw_series(
            &mut chart,
            (index, series),
            (x_range, y_range),
            legend.as_ref(),
        )?;
    }

    if !has_data {
        let centre = (0.5 * (x_range.0 + x_range.1), 0.5 * (y_range.0 + y_range.1));
        chart.plotting_area().draw(&Text::new(
            "no finite data",
            centre,
            (FONT, 16)
                .into_font()
                .color(&RGBColor(0x60, 0x60, 0x60))
                .pos(Pos::new(HPos::Center, VPos::Center)),
        ))?;
    }

    if let Some(placement) = legend {
        chart
            .configure_series_labels()
            .position(placement.position)
            .margin(8)
            .legend_area_size(26)
            .label_font((FONT, placement.font_size).into_font().color(&BLACK))
            .background_style(WHITE.mix(0.88))
            .border_style(RGBColor(0xA0, 0xA0, 0xA0))
            .draw()?;
    }
    Ok(())
}

type Chart<'a, 'b> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Draws one series, clipped to the axes' box `x_range` x `y_range`, and its legend sample; a
/// series with no finite point is skipped, legend entry included.
fn draw_series(
    chart: &mut Chart<'_, '_>,
    (index, series): (usize, &Series),
    (x_range, y_range): ((f64, f64), (f64, f64)),
    legend: Option<&LegendPlacement>,
) -> PanelResult {
    let points: Vec<(f64, f64)> = series.drawable_points().collect();
    if points.is_empty() {
        return Ok(());
    }
    let [red, green, blue] = PALETTE[index % PALETTE.len()];
    let colour = RGBColor(red, green, blue);
    let line_style = match series.style {
        SeriesStyle::Dashed => ShapeStyle {
            color: RGBAColor(red, green, blue, DASH_TAG_ALPHA),
            filled: false,
            stroke_width: LINE_WIDTH_PX,
        },
        _ => colour.stroke_width(LINE_WIDTH_PX),
    };
    // plotters clamps out-of-range points onto the border, which would fake saturation under
    // a fixed y range; clipping cuts the path at the border instead.
    let annotation = match series.style {
        SeriesStyle::Line | SeriesStyle::Dashed | SeriesStyle::Step => {
            let path = if series.style == SeriesStyle::Step {
                step_path(&points)
            } else {
                points
            };
            chart.draw_series(
                clip_polyline(&path, x_range, y_range)
                    .into_iter()
                    .map(|piece| PathElement::new(piece, line_style)),
            )?
        }
        SeriesStyle::Markers => {
            let marker_style = colour.filled();
            chart.draw_series(
                points
                    .into_iter()
                    .filter(|&point| inside_box(point, x_range, y_range))
                    .map(move |point| Circle::new(point, MARKER_RADIUS_PX, marker_style)),
            )?
        }
    };
    let legend = legend.filter(|_| !series.label.is_empty());
    if let Some(legend) = legend {
        annotation.label(shorten_to_width(
            &series.label,
            legend.label_width,
            legend.font_size,
        ));
        if series.style == SeriesStyle::Markers {
            let marker_style = colour.filled();
            annotation
                .legend(move |(x, y)| Circle::new((x + 10, y), MARKER_RADIUS_PX, marker_style));
        } else {
            annotation
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], line_style));
        }
    }
    Ok(())
}

/// Zero-order-hold staircase through `points`: `(x_i, y_i), (x_{i+1}, y_i), (x_{i+1},
/// y_{i+1}), ...`, so `y_i` holds on `[x_i, x_{i+1})`.
fn step_path(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut path = Vec::with_capacity(2 * points.len());
    for pair in points.windows(2) {
        path.push(pair[0]);
        path.push((pair[1].0, pair[0].1));
    }
    if let Some(&last) = points.last() {
        path.push(last);
    }
    path
}

fn inside_box((x, y): (f64, f64), x_range: (f64, f64), y_range: (f64, f64)) -> bool {
    x >= x_range.0 && x <= x_range.1 && y >= y_range.0 && y <= y_range.1
}

/// Parameter interval `[t0, t1]` of the part of segment `start + t (end - start)`, `t` in
/// `[0, 1]`, inside the box (Liang-Barsky), or `None` if the segment misses it.
fn clip_segment(
    start: (f64, f64),
    end: (f64, f64),
    x_range: (f64, f64),
    y_range: (f64, f64),
) -> Option<(f64, f64)> {
    let (dx, dy) = (end.0 - start.0, end.1 - start.1);
    let (mut t0, mut t1) = (0.0_f64, 1.0_f64);
    // Each pair (p, q) is one border: the point is inside it while t p <= q.
    for (p, q) in [
        (-dx, start.0 - x_range.0),
        (dx, x_range.1 - start.0),
        (-dy, start.1 - y_range.0),
        (dy, y_range.1 - start.1),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
        }
    }
    (t0 <= t1).then_some((t0, t1))
}

/// The runs of `path` inside the box, each cut where the path crosses the border; a single
/// point is kept if it lies inside.
fn clip_polyline(
    path: &[(f64, f64)],
    x_range: (f64, f64),
    y_range: (f64, f64),
) -> Vec<Vec<(f64, f64)>> {
    if let [point] = path {
        return if inside_box(*point, x_range, y_range) {
            vec![vec![*point]]
        } else {
            Vec::new()
        };
    }
    let at = |start: (f64, f64), end: (f64, f64), t: f64| {
        // Exact end points where the segment is not cut, so runs join without gaps.
        if t == 0.0 {
            start
        } else if t == 1.0 {
            end
        } else {
            (
                start.0 + t * (end.0 - start.0),
                start.1 + t * (end.1 - start.1),
            )
        }
    };
    let mut pieces = Vec::new();
    let mut current: Vec<(f64, f64)> = Vec::new();
    for pair in path.windows(2) {
        let (start, end) = (pair[0], pair[1]);
        match clip_segment(start, end, x_range, y_range) {
            Some((t0, t1)) => {
                // A run in progress ended at this segment's start, inside the box, so t0 = 0.
                if current.is_empty() {
                    current.push(at(start, end, t0));
                }
                current.push(at(start, end, t1));
                if t1 < 1.0 {
                    pieces.push(std::mem::take(&mut current));
                }
            }
            None => {
                if !current.is_empty() {
                    pieces.push(std::mem::take(&mut current));
                }
            }
        }
    }
    if !current.is_empty() {
        pieces.push(current);
    }
    pieces
}

/// Largest coordinate magnitude a figure draws, 1e15 (a diverged run's log can hold values up
/// to `f64::MAX`; padding such a range overflows to infinity, on which plotters' tick search
/// does not end). Points beyond it are left out of the figure as non-finite ones are; the log
/// keeps them.
pub const PLOT_LIMIT: f64 = 1e15;

/// `(min, max)` of the values, or `None` if there are none; callers pass finite values only.
fn finite_extent(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    values.fold(None, |extent, value| match extent {
        None => Some((value, value)),
        Some((lower, upper)) => Some((lower.min(value), upper.max(value))),
    })
}

/// The data range widened by [`RANGE_MARGIN`] of its span on each side; a degenerate range
/// (all values equal to `c`) becomes `c -/+ 5 % of |c|`, or `-/+ 0.5` for `c = 0`.
fn padded_range((lower, upper): (f64, f64)) -> (f64, f64) {
    let span = upper - lower;
    let scale = lower.abs().max(upper.abs());
    if span <= 1e-12 * scale || span == 0.0 {
        let centre = 0.5 * (lower + upper);
        let half = if scale > 0.0 { 0.05 * scale } else { 0.5 };
        (centre - half, centre + half)
    } else {
        (lower - RANGE_MARGIN * span, upper + RANGE_MARGIN * span)
    }
}

/// Widens one of the ranges about its centre so both axes show the same data units per pixel:
/// with `s = max(span_x / width, span_y / height)` the result spans `s * width` by
/// `s * height`.
fn equal_aspect_ranges(
    x_range: (f64, f64),
    y_range: (f64, f64),
    (width, height): (f64, f64),
) -> ((f64, f64), (f64, f64)) {
    let units_per_pixel = ((x_range.1 - x_range.0) / width).max((y_range.1 - y_range.0) / height);
    let about_centre = |(lower, upper): (f64, f64), pixels: f64| {
        let centre = 0.5 * (lower + upper);
        let half = 0.5 * units_per_pixel * pixels;
        (centre - half, centre + half)
    };
    (about_centre(x_range, width), about_centre(y_range, height))
}

/// Tick label formatter for an axis spanning `range` with about `ticks` labels: as many
/// decimals as a tick spacing of `span / (2 ticks)` needs, trailing zeros dropped; scientific
/// notation for very large or very small magnitudes.
fn tick_formatter((lower, upper): (f64, f64), ticks: usize) -> impl Fn(&f64) -> String {
    let span = (upper - lower).abs();
    let magnitude = lower.abs().max(upper.abs());
    let scientific = magnitude >= 1e6 || (magnitude > 0.0 && magnitude < 1e-3);
    let spacing = span / (2.0 * ticks.max(1) as f64);
    let decimals = if spacing > 0.0 {
        (-spacing.log10()).ceil().clamp(0.0, 9.0) as usize
    } else {
        0
    };
    move |value: &f64| format_tick(*value, decimals, scientific, span)
}

fn format_tick(value: f64, decimals: usize, scientific: bool, span: f64) -> String {
    if scientific {
        return format!("{value:.2e}");
    }
    // A tick at zero may arrive as -1e-17 from the tick arithmetic.
    let value = if value.abs() < 1e-9 * span {
        0.0
    } else {
        value
    };
    let text = format!("{value:.decimals$}");
    let text = if text.contains('.') {
        text.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        text
    };
    if text == "-0" { "0".to_string() } else { text }
}

/// Width in pixels that plotters' built-in font metric gives `text` at font size `size`: 0.7 em
/// per byte with em = size / 1.24^2, which plotters also uses to lay out captions and legends.
/// Rendered sans-serif glyphs are narrower, so text that fits this estimate fits on screen.
fn text_width_px(text: &str, size: f64) -> f64 {
    text.len() as f64 * 0.7 * size / (1.24 * 1.24)
}

/// `text`, or its longest prefix that fits `available` pixels at `size` with an ellipsis.
fn shorten_to_width(text: &str, available: f64, size: f64) -> String {
    if text_width_px(text, size) <= available {
        return text.to_string();
    }
    let mut shortened = String::new();
    for character in text.chars() {
        let mut candidate = shortened.clone();
        candidate.push(character);
        candidate.push('\u{2026}');
        if text_width_px(&candidate, size) > available {
            break;
        }
        shortened.push(character);
    }
    shortened.push('\u{2026}');
    shortened
}

/// The first of `sizes` at which `text` fits in `available` pixels, or at the last size the
/// text shortened to fit.
fn fit_text(text: &str, available: f64, sizes: &[f64]) -> (f64, String) {
    for &size in sizes {
        if text_width_px(text, size) <= available {
            return (size, text.to_string());
        }
    }
    let size = sizes.last().copied().unwrap_or(12.0);
    (size, shorten_to_width(text, available, size))
}

/// Legend text size and the widest label text allowed, pixels, in a plot `plot_width` pixels
/// wide: the largest size whose box stays within 75 % of the plot width, else the smallest
/// size with labels shortened to keep the box within 90 %.
fn legend_text_layout(longest_label: &str, plot_width: f64) -> (f64, f64) {
    for size in LEGEND_SIZES {
        let text_width = text_width_px(longest_label, size);
        if LEGEND_EXTRA_WIDTH_PX + text_width <= 0.75 * plot_width {
            return (size, text_width);
        }
    }
    let size = LEGEND_SIZES[LEGEND_SIZES.len() - 1];
    (size, (0.9 * plot_width - LEGEND_EXTRA_WIDTH_PX).max(0.0))
}

/// Where the legend goes: the chosen corner, how many data samples its box covers there, and
/// the box height as a fraction of the plotting area's height.
struct LegendPlacement {
    position: SeriesLabelPosition,
    font_size: f64,
    /// Labels wider than this (pixels, at `font_size`) are shortened.
    label_width: f64,
    covered: usize,
    height_fraction: f64,
}

/// The plot corner whose legend box would cover the fewest data points (line segments are
/// sampled between vertices), preferring upper right, upper left, lower right, lower left;
/// `None` if no drawn series has a label.
fn legend_placement(
    panel: &Panel,
    x_range: (f64, f64),
    y_range: (f64, f64),
    (width, height): (f64, f64),
) -> Option<LegendPlacement> {
    let labelled: Vec<&Series> = panel
        .series
        .iter()
        .filter(|series| !series.label.is_empty() && series.drawable_points().next().is_some())
        .collect();
    if labelled.is_empty() {
        return None;
    }
    let longest_label = labelled
        .iter()
        .map(|series| series.label.as_str())
        .max_by_key(|label| label.len())
        .unwrap_or("");
    // Estimated legend box in pixels, with its 8 px margin to the axes; 20 px per row.
    let (font_size, label_width) = legend_text_layout(longest_label, width);
    let box_width = ((LEGEND_EXTRA_WIDTH_PX + label_width) / width).min(1.0);
    let box_height = ((24 + 20 * labelled.len()) as f64 / height).min(1.0);
    let to_unit = |(x, y): (f64, f64)| {
        (
            (x - x_range.0) / (x_range.1 - x_range.0),
            (y - y_range.0) / (y_range.1 - y_range.0),
        )
    };
    let mut samples: Vec<(f64, f64)> = Vec::new();
    for series in &panel.series {
        let points: Vec<(f64, f64)> = series.drawable_points().map(to_unit).collect();
        let path = match series.style {
            SeriesStyle::Step => step_path(&points),
            _ => points,
        };
        if series.style == SeriesStyle::Markers {
            samples.extend(path);
            continue;
        }
        samples.extend(path.first().copied());
        for pair in path.windows(2) {
            const PER_SEGMENT: usize = 8;
            for step in 1..=PER_SEGMENT {
                let fraction = step as f64 / PER_SEGMENT as f64;
                samples.push((
                    pair[0].0 + fraction * (pair[1].0 - pair[0].0),
                    pair[0].1 + fraction * (pair[1].1 - pair[0].1),
                ));
            }
        }
    }
    let corners = [
        (
            SeriesLabelPosition::UpperRight,
            (1.0 - box_width, 1.0),
            (1.0 - box_height, 1.0),
        ),
        (
            SeriesLabelPosition::UpperLeft,
            (0.0, box_width),
            (1.0 - box_height, 1.0),
        ),
        (
            SeriesLabelPosition::LowerRight,
            (1.0 - box_width, 1.0),
            (0.0, box_height),
        ),
        (
            SeriesLabelPosition::LowerLeft,
            (0.0, box_width),
            (0.0, box_height),
        ),
    ];
    let mut best = (SeriesLabelPosition::UpperRight, usize::MAX);
    for (position, (x_lower, x_upper), (y_lower, y_upper)) in corners {
        let covered = samples
            .iter()
            .filter(|(x, y)| *x >= x_lower && *x <= x_upper && *y >= y_lower && *y <= y_upper)
            .count();
        if covered < best.1 {
            best = (position, covered);
        }
    }
    Some(LegendPlacement {
        position: best.0,
        font_size,
        label_width,
        covered: best.1,
        height_fraction: box_height,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_beyond_the_plot_limit_are_left_out_and_such_a_range_is_refused() {
        let series = Series::line("far", vec![(0.0, 1.0), (1.0, 1e308), (2.0, -1e308)]);
        let mut panel = Panel::new("diverged", "t [s]", "y [m]").with_series(series);
        let figure = |panel: &Panel| Figure::grid("far", 1, vec![panel.clone()]);
        // Drawn from the one point within the limit (before the limit this did not return).
        assert!(render_svg(&figure(&panel)).unwrap().contains("<svg"));
        panel.y_range = Some((-1e308, 1e308));
        assert!(matches!(
            render_svg(&figure(&panel)),
            Err(PlotError::InvalidYRange { .. })
        ));
    }

    #[test]
    fn padded_range_adds_five_percent_per_side() {
        let (lower, upper) = padded_range((2.0, 12.0));
        assert!((lower - 1.5).abs() < 1e-12 && (upper - 12.5).abs() < 1e-12);
    }

    #[test]
    fn degenerate_range_is_widened_about_the_value() {
        assert_eq!(padded_range((10.0, 10.0)), (9.5, 10.5));
        assert_eq!(padded_range((0.0, 0.0)), (-0.5, 0.5));
        let (lower, upper) = padded_range((-4.0, -4.0));
        assert!((lower + 4.2).abs() < 1e-12 && (upper + 3.8).abs() < 1e-12);
    }

    #[test]
    fn equal_aspect_widens_the_axis_with_room_to_spare() {
        // 10 m x 2 m of data on 400 x 200 px: x needs 0.025 m/px, y only 0.01 m/px, so y is
        // widened to 0.025 * 200 = 5 m about its centre 1 m.
        let (x, y) = equal_aspect_ranges((0.0, 10.0), (0.0, 2.0), (400.0, 200.0));
        assert_eq!(x, (0.0, 10.0));
        assert!((y.0 + 1.5).abs() < 1e-12 && (y.1 - 3.5).abs() < 1e-12);
        let x_scale = (x.1 - x.0) / 400.0;
        let y_scale = (y.1 - y.0) / 200.0;
        assert!((x_scale - y_scale).abs() < 1e-15);
    }

    #[test]
    fn step_path_holds_each_value_until_the_next_sample() {
        let path = step_path(&[(0.0, 20.0), (1.0, 15.0), (2.0, 5.0)]);
        assert_eq!(
            path,
            vec![
                (0.0, 20.0),
                (1.0, 20.0),
                (1.0, 15.0),
                (2.0, 15.0),
                (2.0, 5.0)
            ]
        );
        assert!(step_path(&[]).is_empty());
    }

    #[test]
    fn clipping_cuts_a_path_where_it_leaves_the_box() {
        let unit = (0.0, 1.0);
        // Up through the top border at x = 0.5, back in at x = 1.5, inside to the end.
        let path = [(0.0, 0.5), (1.0, 1.5), (2.0, 0.5), (2.5, 0.5)];
        let pieces = clip_polyline(&path, (0.0, 3.0), unit);
        assert_eq!(pieces.len(), 2);
        assert_eq!(pieces[0], vec![(0.0, 0.5), (0.5, 1.0)]);
        assert_eq!(pieces[1], vec![(1.5, 1.0), (2.0, 0.5), (2.5, 0.5)]);
        // A path wholly inside is one untouched run; one wholly outside gives none.
        let inside = [(0.1, 0.1), (0.9, 0.9), (0.5, 0.2)];
        assert_eq!(clip_polyline(&inside, unit, unit), vec![inside.to_vec()]);
        assert!(clip_polyline(&[(2.0, 2.0), (3.0, 2.0)], unit, unit).is_empty());
        // A segment crossing the whole box enters and leaves: y = x from -1 to 2.
        let across = clip_polyline(&[(-1.0, -1.0), (2.0, 2.0)], unit, unit);
        assert_eq!(across.len(), 1);
        let run = &across[0];
        assert!((run[0].0).abs() < 1e-12 && (run[1].0 - 1.0).abs() < 1e-12);
    }

    #[test]
    fn text_fitting_shortens_only_what_does_not_fit() {
        // plotters' estimate: 0.7 * size / 1.24^2 px per byte, 6.37 px at size 14.
        assert!((text_width_px("abcdefghij", 14.0) - 63.73).abs() < 0.01);
        assert_eq!(shorten_to_width("short", 100.0, 14.0), "short");
        let shortened = shorten_to_width("a rather long legend label", 60.0, 14.0);
        assert!(shortened.ends_with('\u{2026}'));
        assert!(text_width_px(&shortened, 14.0) <= 60.0);
        assert!(shortened.chars().count() >= 3);
        let (size, text) = fit_text("Figure 12", 1000.0, &CAPTION_SIZES);
        assert_eq!((size, text.as_str()), (19.0, "Figure 12"));
        let (size, _) = fit_text("Figure 12 with a longer caption", 200.0, &CAPTION_SIZES);
        assert!(size < 19.0);
    }

    #[test]
    fn tick_labels_use_the_decimals_the_spacing_needs() {
        // plotters puts at most `ticks` labels at multiples of 1, 2 or 5 x 10^k, so a spacing
        // of at least span / (ticks - 1); half of span / ticks is always finer than that.
        let format = tick_formatter((0.0, 10.0), 5);
        assert_eq!(format(&2.0), "2");
        let format = tick_formatter((0.0, 1.0), 5);
        assert_eq!(format(&0.5), "0.5");
        assert_eq!(format(&(0.1 + 0.2)), "0.3");
        let format = tick_formatter((0.0, 0.1), 5);
        assert_eq!(format(&0.02), "0.02");
        assert_eq!(format(&-1e-18), "0");
        let format = tick_formatter((0.0, 2e6), 5);
        assert_eq!(format(&1e6), "1.00e6");
    }

    #[test]
    fn legend_avoids_the_corner_holding_the_data() {
        // A rising line fills the lower-left and upper-right corners.
        let panel = Panel::new("p", "x", "y")
            .with_series(Series::line("rising", vec![(0.0, 0.0), (1.0, 1.0)]));
        let placement = legend_placement(&panel, (0.0, 1.0), (0.0, 1.0), (400.0, 300.0))
            .expect("one labelled series");
        assert!(matches!(placement.position, SeriesLabelPosition::UpperLeft));
        assert_eq!(placement.covered, 0);
        // Unlabelled series need no legend.
        let unlabelled =
            Panel::new("p", "x", "y").with_series(Series::line("", vec![(0.0, 0.0), (1.0, 1.0)]));
        assert!(legend_placement(&unlabelled, (0.0, 1.0), (0.0, 1.0), (400.0, 300.0)).is_none());
    }
}
