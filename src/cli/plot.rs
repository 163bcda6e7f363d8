//! Figures as PNG, headless: plotters draws into an RGB buffer with the embedded DejaVu font
//! (no system fonts needed), and `png` encodes it. Labels avoid combining accents (p̂, w̄),
//! which the rasteriser places badly: figures say p_hat and w_bar.

use plotters::prelude::*;
use psicert::error::ParseError;
use std::sync::Once;

/// Size of every figure, in pixels.
pub const FIG_SIZE: (u32, u32) = (1200, 560);
/// Size of the trace figure.
pub const TRACE_SIZE: (u32, u32) = (1200, 800);

/// Series colours, in order.
pub const PALETTE: [RGBColor; 7] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(23, 190, 207),
];

fn fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // Registering embedded bytes cannot fail for a valid TTF; a failure would show as
        // FontUnavailable at the first text, which `render` reports.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular());
        let _ = plotters::style::register_font("sans-serif", FontStyle::Bold, dejavu::sans::bold());
    });
}

/// One line of a panel, with optional vertical interval bars (x, lo, hi).
#[derive(Clone, Debug)]
pub struct Series {
    /// Legend text.
    pub label: String,
    /// (x, y) points.
    pub points: Vec<(f64, f64)>,
    /// Error bars (x, lo, hi).
    pub bars: Vec<(f64, f64, f64)>,
    /// Line color.
    pub color: RGBColor,
    /// Dashed line.
    pub dashed: bool,
}

impl Series {
    /// A solid series without bars.
    pub fn new(label: impl Into<String>, points: Vec<(f64, f64)>, color: RGBColor) -> Self {
        Self { label: label.into(), points, bars: Vec::new(), color, dashed: false }
    }
}

/// One chart: axes, series, and labelled vertical marker lines.
#[derive(Clone, Debug, Default)]
pub struct Panel {
    /// Panel title.
    pub title: String,
    /// x-axis label.
    pub x_label: String,
    /// y-axis label.
    pub y_label: String,
    /// The series.
    pub series: Vec<Series>,
    /// Vertical markers (x, label).
    pub vlines: Vec<(f64, String)>,
    /// Step charts (an empirical CDF) instead of straight segments.
    pub steps: bool,
}

fn err(e: impl std::fmt::Display) -> std::io::Error {
    std::io::Error::other(format!("drawing a figure: {e}"))
}

fn range(values: impl Iterator<Item = f64>, pad: f64) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 {
        return (lo - 0.5, hi + 0.5);
    }
    let p = (hi - lo) * pad;
    (lo - p, hi + p)
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    panel: &Panel,
) -> std::io::Result<()> {
    let (x0, x1) = range(panel.series.iter().flat_map(|s| s.points.iter().map(|p| p.0)), 0.04);
    let (y0, y1) = range(
        panel.series.iter().flat_map(|s| s.points.iter().map(|p| p.1).chain(s.bars.iter().flat_map(|b| [b.1, b.2]))),
        0.08,
    );
    // Headroom above the data for the legend (upper left), one line per series.
    let rows = (panel.series.len() + panel.vlines.len()) as f64;
    let y1 = y1 + (y1 - y0) * (0.06 * rows + 0.04);
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(48)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(panel.x_label.as_str())
        .y_desc(panel.y_label.as_str())
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 17))
        .light_line_style(RGBColor(246, 246, 246))
        .draw()
        .map_err(err)?;
    for (x, label) in &panel.vlines {
        chart
            .draw_series(DashedLineSeries::new(vec![(*x, y0), (*x, y1)], 6, 4, BLACK.stroke_width(1)))
            .map_err(err)?
            .label(label.as_str())
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], BLACK));
    }
    for s in &panel.series {
        let color = s.color;
        let style = color.stroke_width(2);
        let pts: Vec<(f64, f64)> = if panel.steps {
            s.points.windows(2).flat_map(|w| [w[0], (w[1].0, w[0].1)]).chain(s.points.last().copied()).collect()
        } else {
            s.points.clone()
        };
        let anno = if s.dashed {
            chart.draw_series(DashedLineSeries::new(pts, 8, 5, style)).map_err(err)?
        } else {
            chart.draw_series(LineSeries::new(pts, style)).map_err(err)?
        };
        anno.label(s.label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], color.stroke_width(2)));
        if !panel.steps {
            chart.draw_series(s.points.iter().map(|&p| Circle::new(p, 4, color.filled()))).map_err(err)?;
        }
        chart
            .draw_series(
                s.bars.iter().map(|&(x, lo, hi)| ErrorBar::new_vertical(x, lo, (lo + hi) / 2.0, hi, color, 10)),
            )
            .map_err(err)?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font(("sans-serif", 15))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(err)?;
    Ok(())
}

/// PNG bytes of an RGB buffer, with the provenance in a `Description` text chunk.
fn encode(buf: &[u8], (w, h): (u32, u32), provenance: &str) -> std::io::Result<Vec<u8>> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.add_text_chunk("Software".into(), format!("psicert {}", env!("CARGO_PKG_VERSION"))).map_err(err)?;
        enc.add_text_chunk("Description".into(), provenance.into()).map_err(err)?;
        let mut writer = enc.write_header().map_err(err)?;
        writer.write_image_data(buf).map_err(err)?;
    }
    Ok(out)
}

/// Renders panels side by side under a title into PNG bytes.
pub fn render(title: &str, panels: &[Panel], size: (u32, u32), provenance: &str) -> std::io::Result<Vec<u8>> {
    fonts();
    let mut buf = vec![255u8; (size.0 * size.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let root = root.titled(title, ("sans-serif", 26)).map_err(err)?;
        for (area, panel) in root.split_evenly((1, panels.len().max(1))).iter().zip(panels) {
            draw_panel(area, panel)?;
        }
        root.present().map_err(err)?;
    }
    encode(&buf, size, provenance)
}

/// Renders a figure as PNG bytes (with the provenance in a text chunk).
pub fn figure_png(title: &str, panels: &[Panel], provenance: &str) -> std::io::Result<Vec<u8>> {
    render(title, panels, FIG_SIZE, provenance)
}

/// One rollout of a trace CSV: per agent, its (x0, x1) path.
#[derive(Clone, Debug, PartialEq)]
pub struct TraceRollout {
    /// The rollout index.
    pub rollout: u64,
    /// Per agent, its (x0, x1) path.
    pub paths: Vec<Vec<(f64, f64)>>,
}

/// Parses the `--trace` CSV (docs/design.md §8); 3-D traces are projected on (x0, x1).
pub fn parse_trace(text: &str) -> Result<Vec<TraceRollout>, ParseError> {
    let fail = |m: String| ParseError(m);
    let mut lines = text.lines().filter(|l| !l.starts_with('#'));
    let header = lines.next().ok_or_else(|| fail("empty trace file".into()))?;
    if !header.starts_with("rollout,step,agent,x0,x1") {
        return Err(fail(format!("not a psicert trace (header `{header}`)")));
    }
    let mut out: Vec<TraceRollout> = Vec::new();
    for (n, line) in lines.enumerate() {
        let f: Vec<&str> = line.split(',').collect();
        let bad = || fail(format!("line {}: `{line}`", n + 2));
        if f.len() < 5 {
            return Err(bad());
        }
        let rollout: u64 = f[0].parse().map_err(|_| bad())?;
        let agent: usize = f[2].parse().map_err(|_| bad())?;
        if agent >= psicert::scenario::MAX_AGENTS {
            return Err(fail(format!(
                "line {}: agent {agent}: a trace holds agents 0..{} (N ≤ {})",
                n + 2,
                psicert::scenario::MAX_AGENTS - 1,
                psicert::scenario::MAX_AGENTS
            )));
        }
        let p: (f64, f64) = (f[3].parse().map_err(|_| bad())?, f[4].parse().map_err(|_| bad())?);
        let most = psicert::scenario::F32_SAMPLED_RANGE.1;
        if !(p.0.abs() <= most && p.1.abs() <= most) {
            return Err(fail(format!("line {}: position ({}, {}): must be finite, at most {most:e}", n + 2, p.0, p.1)));
        }
        if out.last().is_none_or(|r| r.rollout != rollout) {
            out.push(TraceRollout { rollout, paths: Vec::new() });
        }
        let r = out.last_mut().expect("just pushed");
        if r.paths.len() <= agent {
            r.paths.resize(agent + 1, Vec::new());
        }
        r.paths[agent].push(p);
    }
    if out.is_empty() {
        return Err(fail("the trace has no rows".into()));
    }
    Ok(out)
}

/// Trajectories of up to six rollouts, one panel each: paths, start (○) and goal-side end (■),
/// and safety discs of diameter d_s around the agents at the step of closest approach (two
/// discs overlap exactly when the pair is closer than d_s).
pub fn trace_png(
    rollouts: &[TraceRollout],
    d_safe: f64,
    scene: Option<&psicert::Scenario>,
    title: &str,
    provenance: &str,
) -> std::io::Result<Vec<u8>> {
    // A scene's radii, its obstacles (x, y, ρ) and its arena's walls on the plotted axes.
    let radius = |i: usize| scene.map_or(d_safe / 2.0, |sc| sc.radius_of(i));
    let obstacles: Vec<(f64, f64, f64)> =
        scene.map_or(Vec::new(), |sc| sc.obstacle.iter().map(|o| (o.center[0], o.center[1], o.radius)).collect());
    let walls = scene.map(|sc| (sc.arena.x, sc.arena.y));
    fonts();
    let size = TRACE_SIZE;
    let shown = &rollouts[..rollouts.len().min(6)];
    let cols = shown.len().min(3);
    let rows = shown.len().div_ceil(3);
    let mut buf = vec![255u8; (size.0 * size.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let root = root.titled(title, ("sans-serif", 24)).map_err(err)?;
        for (area, r) in root.split_evenly((rows, cols)).iter().zip(shown) {
            let all = || r.paths.iter().flatten();
            let mut xs: Vec<f64> = all().map(|p| p.0).collect();
            let mut ys: Vec<f64> = all().map(|p| p.1).collect();
            for &(ox, oy, rho) in &obstacles {
                xs.extend([ox - rho, ox + rho]);
                ys.extend([oy - rho, oy + rho]);
            }
            if let Some((wx, wy)) = walls {
                xs.extend(wx.into_iter().flatten());
                ys.extend(wy.into_iter().flatten());
            }
            let (x0, x1) = range(xs.into_iter(), 0.0);
            let (y0, y1) = range(ys.into_iter(), 0.0);
            // Equal scales: a square window around the data, padded by a disc radius.
            let half = ((x1 - x0).max(y1 - y0) / 2.0 + d_safe) * 1.05;
            let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
            let mut chart = ChartBuilder::on(area)
                .caption(format!("rollout {}", r.rollout), ("sans-serif", 18))
                .margin(10)
                .x_label_area_size(36)
                .y_label_area_size(46)
                .build_cartesian_2d(cx - half..cx + half, cy - half..cy + half)
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc("x0")
                .y_desc("x1")
                .label_style(("sans-serif", 13))
                .light_line_style(RGBColor(238, 238, 238))
                .draw()
                .map_err(err)?;
            let disc = |c: (f64, f64), rad: f64| -> Vec<(f64, f64)> {
                (0..48)
                    .map(|k| {
                        let t = k as f64 / 48.0 * std::f64::consts::TAU;
                        (c.0 + rad * t.cos(), c.1 + rad * t.sin())
                    })
                    .collect()
            };
            for &(ox, oy, rho) in &obstacles {
                let grey = RGBColor(150, 150, 150);
                chart
                    .draw_series(std::iter::once(Polygon::new(disc((ox, oy), rho), grey.mix(0.6).filled())))
                    .map_err(err)?;
            }
            if let Some((wx, wy)) = walls {
                // An axis without walls spans the window.
                let [xl, xh] = wx.unwrap_or([cx - half, cx + half]);
                let [yl, yh] = wy.unwrap_or([cy - half, cy + half]);
                let frame = vec![(xl, yl), (xh, yl), (xh, yh), (xl, yh), (xl, yl)];
                chart.draw_series(std::iter::once(PathElement::new(frame, BLACK.stroke_width(3)))).map_err(err)?;
            }
            let steps = r.paths.iter().map(|p| p.len()).min().unwrap_or(0);
            let closest = (0..steps)
                .min_by(|&a, &b| {
                    let d = |k: usize| {
                        let mut m = f64::INFINITY;
                        for i in 0..r.paths.len() {
                            for j in i + 1..r.paths.len() {
                                let (p, q) = (r.paths[i][k], r.paths[j][k]);
                                m = m.min((p.0 - q.0).hypot(p.1 - q.1));
                            }
                        }
                        m
                    };
                    d(a).total_cmp(&d(b))
                })
                .unwrap_or(0);
            for (i, path) in r.paths.iter().enumerate() {
                let color = PALETTE[i % PALETTE.len()];
                if let Some(&c) = path.get(closest) {
                    chart
                        .draw_series(std::iter::once(Polygon::new(disc(c, radius(i)), color.mix(0.25).filled())))
                        .map_err(err)?;
                }
                chart
                    .draw_series(LineSeries::new(path.iter().copied(), color.stroke_width(2)))
                    .map_err(err)?
                    .label(format!("agent {i}"))
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
                if let (Some(&a), Some(&b)) = (path.first(), path.last()) {
                    chart.draw_series(std::iter::once(Circle::new(a, 5, color.stroke_width(2)))).map_err(err)?;
                    chart
                        .draw_series(std::iter::once(Rectangle::new(
                            [(b.0 - half * 0.012, b.1 - half * 0.012), (b.0 + half * 0.012, b.1 + half * 0.012)],
                            color.filled(),
                        )))
                        .map_err(err)?;
                }
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .label_font(("sans-serif", 13))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()
                .map_err(err)?;
        }
        root.present().map_err(err)?;
    }
    encode(&buf, size, provenance)
}

/// A heatmap: one cell per (x, y) tick pair coloured by `values[y][x]` on a log scale (white at
/// the smallest, dark blue at the largest), the value written in each cell, and the cells of
/// `marked` framed in black with a "✓" (points certified below a target).
pub struct Heatmap<'a> {
    /// Panel title.
    pub title: &'a str,
    /// x-axis label and one tick label per column.
    pub x: (&'a str, &'a [String]),
    /// y-axis label and one tick label per row (bottom to top).
    pub y: (&'a str, &'a [String]),
    /// Row-major values, `values[row][column]`.
    pub values: &'a [Vec<f64>],
    /// Which cells to mark.
    pub marked: &'a [Vec<bool>],
    /// A line under the title saying what the colour and the marks are.
    pub legend: &'a str,
}

/// Renders a heatmap as PNG bytes (with the provenance in a text chunk).
pub fn heatmap_png(map: &Heatmap, provenance: &str) -> std::io::Result<Vec<u8>> {
    fonts();
    let size = FIG_SIZE;
    let (nx, ny) = (map.x.1.len(), map.y.1.len());
    let mut buf = vec![255u8; (size.0 * size.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let root = root.titled(map.title, ("sans-serif", 26)).map_err(err)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(map.legend, ("sans-serif", 17))
            .margin(16)
            .x_label_area_size(56)
            .y_label_area_size(90)
            .build_cartesian_2d(0.0..nx as f64, 0.0..ny as f64)
            .map_err(err)?;
        let (xt, yt) = (map.x.1, map.y.1);
        let tick = |ticks: &[String], v: f64| {
            let k = v - 0.5;
            if (k - k.round()).abs() < 1e-6 && k >= 0.0 && (k.round() as usize) < ticks.len() {
                ticks[k.round() as usize].clone()
            } else {
                String::new()
            }
        };
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc(map.x.0)
            .y_desc(map.y.0)
            .x_labels(2 * nx + 1)
            .y_labels(2 * ny + 1)
            .x_label_formatter(&|v| tick(xt, *v))
            .y_label_formatter(&|v| tick(yt, *v))
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 17))
            .draw()
            .map_err(err)?;
        let finite: Vec<f64> = map.values.iter().flatten().copied().filter(|v| v.is_finite() && *v > 0.0).collect();
        let (lo, hi) = finite.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
        let shade = |v: f64| -> f64 {
            if !v.is_finite() || v <= 0.0 || hi <= lo {
                return 0.0;
            }
            ((v.ln() - lo.ln()) / (hi.ln() - lo.ln())).clamp(0.0, 1.0)
        };
        for (r, row) in map.values.iter().enumerate() {
            for (c, &v) in row.iter().enumerate() {
                let t = shade(v);
                let colour = RGBColor((255.0 - 224.0 * t) as u8, (255.0 - 174.0 * t) as u8, (255.0 - 75.0 * t) as u8);
                let cell = [(c as f64, r as f64), (c as f64 + 1.0, r as f64 + 1.0)];
                chart.draw_series(std::iter::once(Rectangle::new(cell, colour.filled()))).map_err(err)?;
                let marked = map.marked.get(r).and_then(|m| m.get(c)).copied().unwrap_or(false);
                if marked {
                    let inset = [(c as f64 + 0.03, r as f64 + 0.04), (c as f64 + 0.97, r as f64 + 0.96)];
                    chart.draw_series(std::iter::once(Rectangle::new(inset, BLACK.stroke_width(3)))).map_err(err)?;
                }
                let ink = if t > 0.55 { WHITE } else { BLACK };
                // Rounded up, as a bound must be: never printed tighter than computed.
                let shown = psicert::report::bound_text(v, if v < 1e-3 { 3 } else { 4 }, v < 1e-3, true);
                let text = format!("{}{shown}", if marked { "✓ " } else { "" });
                let style = ("sans-serif", 17).into_font().color(&ink).pos(plotters::style::text_anchor::Pos::new(
                    plotters::style::text_anchor::HPos::Center,
                    plotters::style::text_anchor::VPos::Center,
                ));
                chart
                    .draw_series(std::iter::once(Text::new(text, (c as f64 + 0.5, r as f64 + 0.5), style)))
                    .map_err(err)?;
            }
        }
        root.present().map_err(err)?;
    }
    encode(&buf, size, provenance)
}
