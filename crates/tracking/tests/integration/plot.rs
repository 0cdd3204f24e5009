//! Integration tests of `tracking::plot`: SVG structure, element counts, aspect and file writes.

use std::fs;
use std::path::PathBuf;

use tracking::plot::{Figure, Panel, PlotError, Series, SeriesStyle, render_svg, write_svg};

/// Checks the document is one `<svg>` element whose tags all balance, and returns the number
/// of elements seen. Text never holds a raw `<`, since the backend escapes it.
fn assert_well_formed(svg: &str) -> usize {
    assert!(
        svg.starts_with("<svg"),
        "document starts with {:?}",
        &svg[..20.min(svg.len())]
    );
    assert!(
        svg.trim_end().ends_with("</svg>"),
        "document does not end with </svg>"
    );
    let mut open: Vec<&str> = Vec::new();
    let mut elements = 0;
    let mut rest = svg;
    while let Some(start) = rest.find('<') {
        let end = start + rest[start..].find('>').expect("unterminated tag");
        let tag = &rest[start + 1..end];
        if let Some(name) = tag.strip_prefix('/') {
            assert_eq!(
                open.pop(),
                Some(name.trim()),
                "mismatched closing tag </{name}>"
            );
        } else {
            elements += 1;
            let name = tag.split_whitespace().next().expect("empty tag");
            if !tag.ends_with('/') {
                open.push(name);
            }
        }
        assert!(
            !open.is_empty() || rest[end + 1..].trim().is_empty(),
            "content after the root element closed"
        );
        rest = &rest[end + 1..];
    }
    assert!(open.is_empty(), "unclosed tags {open:?}");
    elements
}

/// Polylines of data series and legend samples: drawn 2 px wide, while axes and ticks are
/// 1 px wide.
fn series_polylines(svg: &str) -> Vec<&str> {
    svg.lines()
        .filter(|line| line.starts_with("<polyline") && line.contains("stroke-width=\"2\""))
        .collect()
}

/// The `(x, y)` pixel vertices of one polyline element.
fn vertices(polyline: &str) -> Vec<(i32, i32)> {
    let start = polyline.find("points=\"").expect("polyline without points") + 8;
    let end = start + polyline[start..].find('"').expect("unterminated points");
    polyline[start..end]
        .split_whitespace()
        .map(|pair| {
            let (x, y) = pair.split_once(',').expect("vertex without comma");
            (x.parse().expect("x pixel"), y.parse().expect("y pixel"))
        })
        .collect()
}

fn scratch_folder(name: &str) -> PathBuf {
    let folder = std::env::temp_dir().join(format!("tracking-plot-{}-{name}", std::process::id()));
    let _ = fs::remove_dir_all(&folder);
    fs::create_dir_all(&folder).expect("create scratch folder");
    folder
}

fn path_panel() -> Panel {
    let reference: Vec<(f64, f64)> = (0..=40).map(|k| (0.5 * k as f64, 5.0)).collect();
    let robot: Vec<(f64, f64)> = (0..=40)
        .map(|k| {
            let x = 0.5 * k as f64;
            (x, 5.0 - 5.0 * (-0.4 * x).exp())
        })
        .collect();
    Panel {
        equal_aspect: true,
        ..Panel::new("Tracking trajectory", "x [m]", "y [m]")
    }
    .with_series(Series::dashed("reference y = 5", reference))
    .with_series(Series::line("APET-MPC", robot))
}

fn trigger_panel() -> Panel {
    let horizon: Vec<(f64, f64)> = (0..=30)
        .map(|k| (0.1 * k as f64, (20 - k).max(5) as f64))
        .collect();
    let triggers = vec![
        (0.0, 1.0),
        (0.3, 1.0),
        (f64::NAN, 1.0),
        (1.1, 1.0),
        (2.0, 1.0),
        (2.9, 1.0),
    ];
    Panel::new("Triggering time and horizon", "t [s]", "N")
        .with_series(Series::step("prediction horizon", horizon))
        .with_series(Series::markers("trigger instants", triggers))
}

#[test]
fn figure_is_well_formed_svg_holding_every_title_and_label() {
    let figure = Figure::grid("Figure 6 and 8", 2, vec![path_panel(), trigger_panel()]);
    let svg = render_svg(&figure).expect("render");
    assert!(assert_well_formed(&svg) > 10);
    for text in [
        "Figure 6 and 8",
        "Tracking trajectory",
        "Triggering time and horizon",
        "reference y = 5",
        "APET-MPC",
        "prediction horizon",
        "trigger instants",
        "x [m]",
        "t [s]",
    ] {
        assert!(svg.contains(text), "missing {text:?}");
    }
    assert!(svg.contains("font-family=\"sans-serif\""));
}

#[test]
fn each_drawn_series_gives_one_element_plus_one_legend_sample() {
    // Three line-like series with labels (series + legend sample each), one without a label
    // (series only), one with no finite point (nothing), and markers with 5 finite points.
    let panel = trigger_panel()
        .with_series(Series::line("Line", vec![(0.0, 3.0), (3.0, 8.0)]))
        .with_series(Series::dashed("Dashed", vec![(0.0, 6.0), (3.0, 9.0)]))
        .with_series(Series::line("", vec![(0.0, 10.0), (3.0, 12.0)]))
        .with_series(Series::line("never drawn", vec![(f64::NAN, 1.0)]));
    let svg = render_svg(&Figure::grid("", 1, vec![panel])).expect("render");
    assert_well_formed(&svg);
    assert_eq!(series_polylines(&svg).len(), 3 * 2 + 1);
    assert_eq!(svg.matches("<circle").count(), 5 + 1);
    assert_eq!(svg.matches("stroke-dasharray").count(), 2);
    assert!(!svg.contains("never drawn"));
}

#[test]
fn step_series_holds_each_value_until_the_next_sample() {
    let panel = Panel::new("", "t [s]", "N").with_series(Series::new(
        "",
        vec![(0.0, 20.0), (1.0, 10.0), (2.0, 5.0)],
        SeriesStyle::Step,
    ));
    let svg = render_svg(&Figure::grid("", 1, vec![panel])).expect("render");
    let polylines = series_polylines(&svg);
    assert_eq!(polylines.len(), 1);
    let path = vertices(polylines[0]);
    // (0,20) (1,20) (1,10) (2,10) (2,5): horizontal, vertical, horizontal, vertical.
    assert_eq!(path.len(), 5);
    assert_eq!(path[0].1, path[1].1);
    assert_eq!(path[1].0, path[2].0);
    assert_eq!(path[2].1, path[3].1);
    assert_eq!(path[3].0, path[4].0);
    assert!(
        path[0].1 < path[2].1 && path[2].1 < path[4].1,
        "y pixels grow downwards"
    );
}

#[test]
fn non_finite_points_are_skipped_and_never_printed() {
    let points = vec![
        (0.0, 0.0),
        (f64::NAN, 1.0),
        (1.0, f64::INFINITY),
        (2.0, 2.0),
        (3.0, f64::NEG_INFINITY),
        (4.0, 4.0),
    ];
    let panel = Panel::new("gaps", "x", "y").with_series(Series::line("", points));
    let svg = render_svg(&Figure::grid("", 1, vec![panel])).expect("render");
    assert_well_formed(&svg);
    for bad in ["NaN", "inf", "Inf"] {
        assert!(!svg.contains(bad), "output holds {bad:?}");
    }
    let polylines = series_polylines(&svg);
    assert_eq!(polylines.len(), 1);
    // The three finite points lie on y = x, so they stay collinear in pixels.
    let path = vertices(polylines[0]);
    assert_eq!(path.len(), 3);
    let (dx1, dy1) = (path[1].0 - path[0].0, path[1].1 - path[0].1);
    let (dx2, dy2) = (path[2].0 - path[1].0, path[2].1 - path[1].1);
    assert!((dx1 - dx2).abs() <= 1 && (dy1 - dy2).abs() <= 1, "{path:?}");
}

#[test]
fn panel_without_finite_data_is_drawn_with_a_note() {
    let panel = Panel::new("no runs yet", "t [s]", "d")
        .with_series(Series::line("disturbance", vec![(f64::NAN, f64::NAN)]))
        .with_series(Series::markers("estimate", Vec::new()));
    let svg = render_svg(&Figure::grid("", 1, vec![panel])).expect("render");
    assert_well_formed(&svg);
    assert!(svg.contains("no finite data"));
    assert!(svg.contains("no runs yet"));
    assert!(series_polylines(&svg).is_empty());
    assert_eq!(svg.matches("<circle").count(), 0);
}

/// Pixels per data unit along x and y of the single unlabelled series polyline, a rectangle
/// 10 units wide and 2 units high.
fn rectangle_scales(figure: &Figure) -> (f64, f64) {
    let svg = render_svg(figure).expect("render");
    let polylines = series_polylines(&svg);
    assert_eq!(polylines.len(), 1);
    let path = vertices(polylines[0]);
    let width_px = f64::from(
        path.iter().map(|v| v.0).max().unwrap() - path.iter().map(|v| v.0).min().unwrap(),
    );
    let height_px = f64::from(
        path.iter().map(|v| v.1).max().unwrap() - path.iter().map(|v| v.1).min().unwrap(),
    );
    (width_px / 10.0, height_px / 2.0)
}

fn rectangle_figure(equal_aspect: bool, width: u32, height: u32) -> Figure {
    let rectangle = vec![(0.0, 0.0), (10.0, 0.0), (10.0, 2.0), (0.0, 2.0), (0.0, 0.0)];
    let panel = Panel {
        equal_aspect,
        ..Panel::new("", "x [m]", "y [m]")
    }
    .with_series(Series::line("", rectangle));
    Figure {
        title: String::new(),
        panels: vec![panel],
        columns: 1,
        width,
        height,
    }
}

#[test]
fn equal_aspect_keeps_one_metre_equally_long_on_both_axes() {
    // Wide and tall cells exercise both branches (widen y, widen x). Pixels are integers, so
    // each side may be off by 1 px: a relative tolerance of 2 px over the shorter side.
    for (width, height) in [(900, 300), (300, 800)] {
        let (x_scale, y_scale) = rectangle_scales(&rectangle_figure(true, width, height));
        let tolerance = 2.0 / (2.0 * y_scale).min(10.0 * x_scale);
        assert!(
            (x_scale / y_scale - 1.0).abs() < tolerance,
            "{width}x{height}: {x_scale} px/m in x, {y_scale} px/m in y"
        );
    }
    // Without the option the 10 x 2 rectangle fills a tall 300 x 800 cell, stretched in y by
    // far more than the tolerance.
    let (x_scale, y_scale) = rectangle_scales(&rectangle_figure(false, 300, 800));
    assert!(y_scale > 5.0 * x_scale, "{x_scale} vs {y_scale}");
}

#[test]
fn degenerate_and_fixed_ranges_render_readable_axes() {
    let constant = Panel::new("constant", "t [s]", "v [m/s]")
        .with_series(Series::line("v = 3", vec![(0.0, 3.0), (5.0, 3.0)]));
    let fixed = Panel {
        y_range: Some((-2.0, 2.0)),
        ..Panel::new("fixed", "t [s]", "delta [rad]")
    }
    .with_series(Series::line("delta = 1", vec![(0.0, 1.0), (5.0, 1.0)]));
    let svg = render_svg(&Figure::grid("", 2, vec![constant, fixed])).expect("render");
    assert_well_formed(&svg);
    let polylines = series_polylines(&svg);
    // Series, legend, series, legend.
    assert_eq!(polylines.len(), 4);
    let flat = vertices(polylines[0]);
    assert_eq!(flat[0].1, flat[1].1);
    assert!(flat[1].0 > flat[0].0);
    // The fixed range (-2, 2) puts y = 1 a quarter of the way down the plotting area, and
    // its end ticks are labelled. The constant panel's range is widened to 3 -/+ 0.15.
    for tick in [">\n-2\n<", ">\n2\n<", ">\n3\n<"] {
        assert!(svg.contains(tick), "missing tick label {tick:?}");
    }
}

#[test]
fn fixed_y_range_clips_lines_instead_of_flattening_them() {
    // sin t on [0, 2 pi] stays within |y| <= 0.5 on three runs: [0, pi/6], [5pi/6, 7pi/6] and
    // [11pi/6, 2pi].
    let sine: Vec<(f64, f64)> = (0..=628)
        .map(|k| (0.01 * k as f64, (0.01 * k as f64).sin()))
        .collect();
    let panel = Panel {
        y_range: Some((-0.5, 0.5)),
        ..Panel::new("clipped", "t [s]", "delta [rad]")
    }
    .with_series(Series::line("", sine));
    let svg = render_svg(&Figure::grid("", 1, vec![panel])).expect("render");
    assert_well_formed(&svg);
    let runs = series_polylines(&svg);
    assert_eq!(runs.len(), 3);
    // No run holds two vertices on the same border row, as clamping onto the border would.
    for run in &runs {
        let path = vertices(run);
        let top = path.iter().map(|v| v.1).min().unwrap();
        let bottom = path.iter().map(|v| v.1).max().unwrap();
        assert!(path.iter().filter(|v| v.1 == top).count() <= 2, "{path:?}");
        assert!(
            path.iter().filter(|v| v.1 == bottom).count() <= 2,
            "{path:?}"
        );
    }
}

/// `(x, y, width, height)` of the legend background, the only rectangle drawn translucent.
fn legend_box(svg: &str) -> (i32, i32, i32, i32) {
    let line = svg
        .lines()
        .find(|line| line.starts_with("<rect") && line.contains("opacity=\"0.88\""))
        .expect("legend background");
    let attribute = |name: &str| -> i32 {
        let start = line.find(&format!(" {name}=\"")).expect("attribute") + name.len() + 3;
        let end = start + line[start..].find('"').expect("closing quote");
        line[start..end].parse().expect("integer attribute")
    };
    (
        attribute("x"),
        attribute("y"),
        attribute("width"),
        attribute("height"),
    )
}

#[test]
fn legend_never_covers_data_when_the_y_range_is_free() {
    // Two waves sweep every corner of the data box, so the legend needs room made above them.
    let wave = |phase: f64| -> Vec<(f64, f64)> {
        (0..=400)
            .map(|k| (0.05 * k as f64, (0.05 * k as f64 + phase).sin()))
            .collect()
    };
    let panel = Panel::new("True and estimated disturbance", "t [s]", "d [m/s]")
        .with_series(Series::line("true", wave(0.0)))
        .with_series(Series::dashed("RBF estimate", wave(0.3)));
    let svg = render_svg(&Figure::grid("", 1, vec![panel])).expect("render");
    let (x, y, width, height) = legend_box(&svg);
    let polylines = series_polylines(&svg);
    assert_eq!(polylines.len(), 4);
    for polyline in &polylines[..2] {
        for (px, py) in vertices(polyline) {
            let inside = px >= x && px <= x + width && py >= y && py <= y + height;
            assert!(
                !inside,
                "vertex ({px}, {py}) under the legend {:?}",
                (x, y, width, height)
            );
        }
    }
}

#[test]
fn label_text_is_escaped_and_cannot_forge_a_dash() {
    let label = "x < y & \"q\" opacity=\"0.996\"";
    let panel = Panel::new("escape <check>", "x", "y")
        .with_series(Series::line(label, vec![(0.0, 0.0), (1.0, 1.0)]));
    let svg = render_svg(&Figure::grid("", 1, vec![panel])).expect("render");
    assert_well_formed(&svg);
    assert!(svg.contains("x &lt; y &amp; &quot;q&quot; opacity=&quot;0.996&quot;"));
    assert!(svg.contains("escape &lt;check&gt;"));
    assert!(!svg.contains("stroke-dasharray"));
}

#[test]
fn invalid_figures_are_typed_errors() {
    let no_panels = Figure::grid("empty", 1, Vec::new());
    assert!(matches!(
        render_svg(&no_panels),
        Err(PlotError::NoPanels { .. })
    ));

    let no_columns = Figure {
        columns: 0,
        ..Figure::grid("", 1, vec![path_panel()])
    };
    assert!(matches!(
        render_svg(&no_columns),
        Err(PlotError::InvalidColumns { columns: 0, .. })
    ));

    // Two columns of 250 px cells are narrower than the 280 px minimum.
    let narrow = Figure {
        width: 500,
        height: 300,
        ..Figure::grid("", 2, vec![path_panel(), trigger_panel()])
    };
    assert!(matches!(
        render_svg(&narrow),
        Err(PlotError::InvalidSize {
            cell_width: 250,
            cell_height: 300,
            ..
        })
    ));
    let huge = Figure {
        width: 40_000,
        ..Figure::grid("", 1, vec![path_panel()])
    };
    assert!(matches!(
        render_svg(&huge),
        Err(PlotError::InvalidSize { width: 40_000, .. })
    ));

    for (lower, upper) in [
        (1.0, 1.0),
        (2.0, -2.0),
        (f64::NAN, 1.0),
        (0.0, f64::INFINITY),
    ] {
        let panel = Panel {
            y_range: Some((lower, upper)),
            ..Panel::new("bad range", "t", "y")
        };
        match render_svg(&Figure::grid("", 1, vec![panel])) {
            Err(PlotError::InvalidYRange { panel, .. }) => assert_eq!(panel, "bad range"),
            other => panic!("({lower}, {upper}) gave {other:?}"),
        }
    }
}

#[test]
fn write_svg_replaces_an_existing_file_with_the_whole_document() {
    let folder = scratch_folder("replace");
    let path = folder.join("figure.svg");
    fs::write(&path, "old contents, longer than nothing").expect("seed file");
    let figure = Figure::grid("written", 2, vec![path_panel(), trigger_panel()]);
    write_svg(&path, &figure).expect("write");
    assert_eq!(
        fs::read_to_string(&path).expect("read"),
        render_svg(&figure).expect("render")
    );
    // The temporary file was renamed over the target: nothing else is left in the folder.
    let names: Vec<_> = fs::read_dir(&folder)
        .expect("list")
        .map(|entry| entry.expect("entry").file_name())
        .collect();
    assert_eq!(names, vec![std::ffi::OsString::from("figure.svg")]);

    // A figure that fails to render leaves the previous file untouched.
    let before = fs::read_to_string(&path).expect("read");
    let invalid = Figure {
        columns: 0,
        ..figure
    };
    assert!(matches!(
        write_svg(&path, &invalid),
        Err(PlotError::InvalidColumns { .. })
    ));
    assert_eq!(fs::read_to_string(&path).expect("read"), before);
    fs::remove_dir_all(&folder).expect("clean up");
}

#[test]
fn write_svg_into_a_missing_folder_is_a_typed_error() {
    let folder = scratch_folder("missing");
    let missing = folder.join("not-there");
    let figure = Figure::grid("", 1, vec![trigger_panel()]);
    match write_svg(&missing.join("figure.svg"), &figure) {
        Err(PlotError::MissingFolder { folder: reported }) => assert_eq!(reported, missing),
        other => panic!("expected MissingFolder, got {other:?}"),
    }
    assert!(!missing.exists());
    // A directory in place of the file cannot be replaced by a file.
    let occupied = folder.join("occupied.svg");
    fs::create_dir(&occupied).expect("create dir");
    match write_svg(&occupied, &figure) {
        Err(PlotError::Io { path, .. }) => assert_eq!(path, occupied),
        other => panic!("expected Io, got {other:?}"),
    }
    fs::remove_dir_all(&folder).expect("clean up");
}

#[test]
fn public_types_are_send_and_sync() {
    fn assert_send_sync<T: Send + Sync>() {}
    assert_send_sync::<Figure>();
    assert_send_sync::<Panel>();
    assert_send_sync::<Series>();
    assert_send_sync::<PlotError>();
}
