//! Line plots for the benchmark reports, drawn with plotters' bitmap backend: linear or
//! logarithmic axes, solid or dashed polylines, markers, tick labels, axis labels, a title
//! and a legend. Text is DejaVu Sans (`bench/assets/`, embedded in the binary) through
//! plotters' ab_glyph renderer, so a plot looks the same on every machine, with or without
//! system fonts. The result is an RGB [`Image`] with samples in `[0, 1]`, ready for
//! [`iterfx::io::image::write_png8`].

use anyhow::anyhow;
use iterfx::math::Real;
use iterfx::raster::{Image, Plane};
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use std::sync::OnceLock;

/// An 8-bit sRGB colour.
pub type Rgb = [u8; 3];

/// A palette of distinguishable colours (Tableau 10).
pub const PALETTE: [Rgb; 8] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
];

/// The font of every label (DejaVu Sans 2.37; licence in `bench/assets/`).
const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
/// The family name the font is registered under with plotters.
const FAMILY: &str = "sans-serif";

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Marker {
    None,
    Circle,
    Square,
    Triangle,
    Diamond,
    Cross,
}

/// One polyline of the plot, drawn in point order.
#[derive(Clone, Debug)]
pub struct Series {
    /// The legend entry; series without a name are left out of the legend.
    pub name: String,
    pub color: Rgb,
    pub points: Vec<(Real, Real)>,
    pub dashed: bool,
    pub marker: Marker,
}

impl Series {
    /// A solid polyline with circle markers.
    pub fn new(name: &str, color: Rgb, points: Vec<(Real, Real)>) -> Self {
        Series {
            name: name.to_string(),
            color,
            points,
            dashed: false,
            marker: Marker::Circle,
        }
    }

    pub fn dashed(mut self, dashed: bool) -> Self {
        self.dashed = dashed;
        self
    }

    pub fn marker(mut self, marker: Marker) -> Self {
        self.marker = marker;
        self
    }
}

/// A line plot. Ranges default to the data's (positive values only on log axes) plus a
/// margin of 4 % (of the decades on log axes).
#[derive(Clone, Debug)]
pub struct LinePlot {
    pub title: String,
    pub series: Vec<Series>,
    pub x_label: String,
    pub y_label: String,
    pub log_x: bool,
    pub log_y: bool,
    pub x_range: Option<(Real, Real)>,
    pub y_range: Option<(Real, Real)>,
}

/// The data range of one axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Axis {
    pub lo: Real,
    pub hi: Real,
    pub log: bool,
}

impl Axis {
    /// Whether `v` can be drawn on this axis (finite, and positive on a log axis).
    fn drawable(&self, v: Real) -> bool {
        v.is_finite() && (!self.log || v > 0.0)
    }

    fn contains(&self, v: Real) -> bool {
        (self.lo..=self.hi).contains(&v)
    }

    /// Where `v` lies in the axis' own space: `log10 v` on a log axis, else `v`.
    fn axis_space(self, v: Real) -> Real {
        if self.log {
            v.log10()
        } else {
            v
        }
    }

    fn value_at(self, u: Real) -> Real {
        if self.log {
            (10.0 as Real).powf(u)
        } else {
            u
        }
    }

    /// `fixed` when it is a valid range, else the range of the drawable `values` with a
    /// margin; an empty or single-valued range is widened.
    fn fit(log: bool, fixed: Option<(Real, Real)>, values: impl Iterator<Item = Real>) -> Axis {
        if let Some((lo, hi)) = fixed {
            if lo < hi && (!log || lo > 0.0) {
                return Axis { lo, hi, log };
            }
        }
        let probe = Axis {
            lo: 0.0,
            hi: 0.0,
            log,
        };
        let (mut lo, mut hi) = values
            .filter(|&v| probe.drawable(v))
            .fold((Real::INFINITY, Real::NEG_INFINITY), |(a, b), v| {
                (a.min(v), b.max(v))
            });
        if lo > hi {
            (lo, hi) = if log { (1.0, 10.0) } else { (0.0, 1.0) };
        }
        if log {
            let (mut a, mut b) = (lo.log10(), hi.log10());
            if b - a < 1e-9 {
                a -= 0.5;
                b += 0.5;
            }
            let m = 0.04 * (b - a);
            Axis {
                lo: (10.0 as Real).powf(a - m),
                hi: (10.0 as Real).powf(b + m),
                log,
            }
        } else {
            if hi - lo < 1e-12 * (1.0 + lo.abs()) {
                lo -= 0.5 * (1.0 + lo.abs());
                hi += 0.5 * (1.0 + hi.abs());
            }
            let m = 0.04 * (hi - lo);
            Axis {
                lo: lo - m,
                hi: hi + m,
                log,
            }
        }
    }
}

/// The parts of the polyline `pts` (drawable points) inside the range `x × y`, each a
/// polyline of two points or more: every segment is clipped (Liang–Barsky) where it is
/// straight on the plot, in the axes' own space (log10 on log axes). Plotters itself
/// would pin points outside the range to the border.
fn clip(pts: &[(Real, Real)], x: Axis, y: Axis) -> Vec<Vec<(Real, Real)>> {
    let mut out: Vec<Vec<(Real, Real)>> = Vec::new();
    // Whether the last piece ends at the last segment's unclipped end.
    let mut open = false;
    for w in pts.windows(2) {
        let (a, b) = (w[0], w[1]);
        let (ua, va) = (x.axis_space(a.0), y.axis_space(a.1));
        let (du, dv) = (x.axis_space(b.0) - ua, y.axis_space(b.1) - va);
        let (mut t0, mut t1): (Real, Real) = (0.0, 1.0);
        let bounds = [
            (-du, ua - x.axis_space(x.lo)),
            (du, x.axis_space(x.hi) - ua),
            (-dv, va - y.axis_space(y.lo)),
            (dv, y.axis_space(y.hi) - va),
        ];
        let mut inside = true;
        for (p, q) in bounds {
            if p == 0.0 {
                inside &= q >= 0.0;
            } else if p < 0.0 {
                t0 = t0.max(q / p);
            } else {
                t1 = t1.min(q / p);
            }
        }
        if !inside || t0 > t1 {
            open = false;
            continue;
        }
        let at = |t: Real, end: (Real, Real)| {
            if t == 0.0 || t == 1.0 {
                end
            } else {
                (x.value_at(ua + t * du), y.value_at(va + t * dv))
            }
        };
        let (p, q) = (at(t0, a), at(t1, b));
        match out.last_mut() {
            Some(last) if open && t0 == 0.0 => last.push(q),
            _ => out.push(vec![p, q]),
        }
        open = t1 == 1.0;
    }
    out
}

/// Registers [`FONT`] with plotters once per process.
fn font() -> anyhow::Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    ok.then_some(()).ok_or_else(|| {
        anyhow!("the embedded plot font (bench/assets/DejaVuSans.ttf) is unreadable")
    })
}

/// A plotters error as an [`anyhow::Error`] (its error types borrow the backend).
fn drawing(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow!("drawing the plot: {e}")
}

impl LinePlot {
    pub fn new(title: &str, x_label: &str, y_label: &str) -> Self {
        LinePlot {
            title: title.to_string(),
            series: Vec::new(),
            x_label: x_label.to_string(),
            y_label: y_label.to_string(),
            log_x: false,
            log_y: false,
            x_range: None,
            y_range: None,
        }
    }

    /// The x and y ranges drawn, fitted to the points drawable on both axes.
    pub fn axes(&self) -> (Axis, Axis) {
        let probe = |log| Axis {
            lo: 0.0,
            hi: 0.0,
            log,
        };
        let (px, py) = (probe(self.log_x), probe(self.log_y));
        let points = || {
            self.series
                .iter()
                .flat_map(|s| s.points.iter())
                .filter(|p| px.drawable(p.0) && py.drawable(p.1))
        };
        (
            Axis::fit(self.log_x, self.x_range, points().map(|p| p.0)),
            Axis::fit(self.log_y, self.y_range, points().map(|p| p.1)),
        )
    }

    /// Renders at `w × h` pixels (RGB, samples in `[0, 1]`).
    pub fn render(&self, w: usize, h: usize) -> anyhow::Result<Image> {
        font()?;
        let (x, y) = self.axes();
        let mut buf = vec![255u8; w * h * 3];
        {
            let root =
                BitMapBackend::with_buffer(&mut buf, (w as u32, h as u32)).into_drawing_area();
            root.fill(&WHITE).map_err(drawing)?;
            let (xr, yr) = (x.lo..x.hi, y.lo..y.hi);
            match (x.log, y.log) {
                (false, false) => self.draw(&root, (x, y), xr, yr),
                (true, false) => self.draw(&root, (x, y), xr.log_scale(), yr),
                (false, true) => self.draw(&root, (x, y), xr, yr.log_scale()),
                (true, true) => self.draw(&root, (x, y), xr.log_scale(), yr.log_scale()),
            }?;
            root.present().map_err(drawing)?;
        }
        let plane =
            |c: usize| Plane::from_fn(w, h, |i, j| buf[3 * (j * w + i) + c] as Real / 255.0);
        Ok(Image::from_planes(vec![plane(0), plane(1), plane(2)]))
    }

    /// Draws the chart on `root` with coordinates `xc × yc` (linear or log) spanning `axes`.
    fn draw<X, Y>(
        &self,
        root: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
        axes: (Axis, Axis),
        xc: X,
        yc: Y,
    ) -> anyhow::Result<()>
    where
        X: AsRangedCoord<Value = Real>,
        Y: AsRangedCoord<Value = Real>,
        X::CoordDescType: ValueFormatter<Real>,
        Y::CoordDescType: ValueFormatter<Real>,
    {
        let (w, h) = root.dim_in_pixel();
        // Sizes are given for 1200 × 800 and scale with the smaller side.
        let s = w.min(h) as Real / 800.0;
        let px = |v: Real| ((v * s).round() as u32).max(1);
        let mut builder = ChartBuilder::on(root);
        builder
            .margin(px(16.0))
            .x_label_area_size(px(64.0))
            .y_label_area_size(px(96.0));
        if !self.title.is_empty() {
            builder.caption(&self.title, (FAMILY, px(24.0)));
        }
        let mut chart = builder.build_cartesian_2d(xc, yc).map_err(drawing)?;
        chart
            .configure_mesh()
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .x_label_formatter(&|v| format_tick(*v))
            .y_label_formatter(&|v| format_tick(*v))
            .label_style((FAMILY, px(17.0)))
            .axis_desc_style((FAMILY, px(19.0)))
            .bold_line_style(RGBColor(215, 215, 215))
            .light_line_style(RGBColor(240, 240, 240))
            .draw()
            .map_err(drawing)?;
        let (r, width) = (px(5.0) as i32, px(2.5));
        for sr in &self.series {
            let color = RGBColor(sr.color[0], sr.color[1], sr.color[2]);
            let line = color.stroke_width(width);
            let pts: Vec<(Real, Real)> = sr
                .points
                .iter()
                .copied()
                .filter(|&(a, b)| axes.0.drawable(a) && axes.1.drawable(b))
                .collect();
            let pieces = clip(&pts, axes.0, axes.1);
            let anno = if sr.dashed {
                let (dash, gap) = (px(12.0), px(7.0));
                chart.draw_series(
                    pieces
                        .into_iter()
                        .map(|p| DashedPathElement::new(p, dash, gap, line)),
                )
            } else {
                chart.draw_series(pieces.into_iter().map(|p| PathElement::new(p, line)))
            }
            .map_err(drawing)?;
            if !sr.name.is_empty() {
                // The legend's sample: a line (two dashes if dashed) right of the anchor,
                // with the marker in its middle.
                let l = 3 * r + 12;
                let (a, b) = if sr.dashed {
                    (l / 3, 2 * l / 3)
                } else {
                    (l, l)
                };
                let shape: Vec<(i32, i32)> = marker_polygon(sr.marker, r)
                    .into_iter()
                    .map(|(x, y)| (x + l / 2, y))
                    .collect();
                anno.label(sr.name.as_str()).legend(move |at| {
                    EmptyElement::at(at)
                        + PathElement::new(vec![(0, 0), (a, 0)], line)
                        + PathElement::new(vec![(b, 0), (l, 0)], line)
                        + Polygon::new(shape.clone(), color.filled())
                });
            }
            if sr.marker != Marker::None {
                let shape = marker_polygon(sr.marker, r);
                chart
                    .draw_series(
                        pts.iter()
                            .filter(|p| axes.0.contains(p.0) && axes.1.contains(p.1))
                            .map(|&p| {
                                EmptyElement::at(p) + Polygon::new(shape.clone(), color.filled())
                            }),
                    )
                    .map_err(drawing)?;
            }
        }
        if self.series.iter().any(|s| !s.name.is_empty()) {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .margin(px(10.0))
                .legend_area_size(px(44.0))
                .label_font((FAMILY, px(17.0)))
                .background_style(WHITE.mix(0.9))
                .border_style(RGBColor(160, 160, 160))
                .draw()
                .map_err(drawing)?;
        }
        Ok(())
    }
}

/// The outline of a marker of radius `r` pixels around `(0, 0)` (pixels, y down): every
/// marker is a filled polygon (a circle one of 20 sides, a cross a rotated plus); none for
/// [`Marker::None`].
fn marker_polygon(m: Marker, r: i32) -> Vec<(i32, i32)> {
    let rf = r as Real;
    let round = |p: &[(Real, Real)]| -> Vec<(i32, i32)> {
        p.iter()
            .map(|&(x, y)| (x.round() as i32, y.round() as i32))
            .collect()
    };
    match m {
        Marker::None => Vec::new(),
        Marker::Circle => round(
            &(0..20)
                .map(|k| {
                    let a = k as Real * std::f64::consts::TAU / 20.0;
                    (rf * a.cos(), rf * a.sin())
                })
                .collect::<Vec<_>>(),
        ),
        Marker::Square => vec![(-r, -r), (r, -r), (r, r), (-r, r)],
        Marker::Triangle => {
            let t = 1.25 * rf;
            round(&[(0.0, -t), (t, 0.75 * t), (-t, 0.75 * t)])
        }
        Marker::Diamond => {
            let d = 1.35 * rf;
            round(&[(0.0, -d), (d, 0.0), (0.0, d), (-d, 0.0)])
        }
        Marker::Cross => {
            let (a, k) = (1.3 * rf, 0.3 * rf);
            let plus = [
                (k, a),
                (-k, a),
                (-k, k),
                (-a, k),
                (-a, -k),
                (-k, -k),
                (-k, -a),
                (k, -a),
                (k, -k),
                (a, -k),
                (a, k),
                (k, k),
            ];
            let s = std::f64::consts::FRAC_1_SQRT_2;
            round(&plus.map(|(x, y)| (s * (x - y), s * (x + y))))
        }
    }
}

/// Short tick labels: `0.002`, `0.5`, `20`, `3e-6`, `1e6`-style for extremes.
pub fn format_tick(v: Real) -> String {
    if v == 0.0 {
        return "0".to_string();
    }
    let a = v.abs();
    if !(1e-4..1e5).contains(&a) {
        let e = a.log10().floor() as i32;
        let m = v / (10.0 as Real).powi(e);
        let ms = trim(&format!("{m:.1}"));
        return format!("{ms}e{e}");
    }
    // Enough decimals to show two significant digits.
    let decimals = (1 - a.log10().floor() as i32).clamp(0, 6) as usize;
    trim(&format!("{v:.decimals$}"))
}

fn trim(s: &str) -> String {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rgb(img: &Image, x: usize, y: usize) -> [Real; 3] {
        let i = y * img.width + x;
        [0, 1, 2].map(|c| img.channels[c].data[i])
    }

    /// Pixels within 0.12 of `c` in every channel, in the rectangle `[x0, x1) × [y0, y1)`.
    fn count(img: &Image, c: Rgb, (x0, x1): (usize, usize), (y0, y1): (usize, usize)) -> usize {
        let c = c.map(|v| v as Real / 255.0);
        (y0..y1)
            .flat_map(|y| (x0..x1).map(move |x| (x, y)))
            .filter(|&(x, y)| {
                let p = rgb(img, x, y);
                (0..3).all(|k| (p[k] - c[k]).abs() < 0.12)
            })
            .count()
    }

    fn two_series() -> LinePlot {
        let mut p = LinePlot::new("test plot", "seconds", "rmse against the reference");
        p.log_x = true;
        p.log_y = true;
        p.series.push(
            Series::new(
                "a",
                [220, 0, 0],
                vec![(1e-3, 1e-1), (1e-1, 1e-3), (1.0, 2e-3)],
            )
            .marker(Marker::Square),
        );
        p.series.push(
            Series::new("flat", [0, 0, 200], vec![(1e-3, 5e-2), (1.0, 5e-2)])
                .dashed(true)
                .marker(Marker::None),
        );
        p
    }

    #[test]
    fn a_plot_shows_its_series_labels_and_legend() {
        let p = two_series();
        let (w, h) = (1200, 800);
        let img = p.render(w, h).unwrap();
        assert_eq!((img.width, img.height, img.num_channels()), (w, h, 3));
        assert!(img
            .channels
            .iter()
            .all(|c| c.data.iter().all(|v| (0.0..=1.0).contains(v))));
        // Mostly white background.
        let white = count(&img, [255, 255, 255], (0, w), (0, h));
        assert!(white > w * h / 2, "{white}");
        // Both series are drawn, each in its colour, the left half of the plot included
        // (the lines, not only the legend in the upper right).
        for c in [[220, 0, 0], [0, 0, 200]] {
            let n = count(&img, c, (0, w / 2), (0, h));
            assert!(n > 100, "{c:?}: {n} pixels");
        }
        // The solid line is longer in pixels than the dashed one of a similar length.
        let red = count(&img, [220, 0, 0], (0, w), (0, h));
        let blue = count(&img, [0, 0, 200], (0, w), (0, h));
        assert!(blue < red, "dashed {blue} vs solid {red}");
        // Black ink below the plot area (tick labels, x label), left of it (tick labels,
        // the rotated y label), above it (the title).
        let ink = |(x0, x1): (usize, usize), (y0, y1): (usize, usize)| {
            (y0..y1)
                .flat_map(|y| (x0..x1).map(move |x| (x, y)))
                .filter(|&(x, y)| rgb(&img, x, y).iter().all(|&v| v < 0.5))
                .count()
        };
        assert!(
            ink((0, w), (h - 50, h)) > 100,
            "{}",
            ink((0, w), (h - 50, h))
        );
        assert!(ink((0, 40), (0, h)) > 50, "{}", ink((0, 40), (0, h)));
        assert!(
            ink((w / 4, 3 * w / 4), (0, 45)) > 50,
            "{}",
            ink((w / 4, 3 * w / 4), (0, 45))
        );
    }

    #[test]
    fn titles_labels_and_names_change_the_picture() {
        let a = two_series().render(1200, 800).unwrap();
        let mut q = two_series();
        q.series[0].name.clear();
        q.series[1].name.clear();
        let b = q.render(1200, 800).unwrap();
        // Without names there is no legend: the upper right corner differs.
        let differ = (900..1200)
            .flat_map(|x| (0..200).map(move |y| (x, y)))
            .filter(|&(x, y)| rgb(&a, x, y) != rgb(&b, x, y))
            .count();
        assert!(differ > 200, "{differ}");
    }

    #[test]
    fn undrawable_points_and_empty_plots_render() {
        // Non-positive values on log axes and non-finite ones are left out, not an error.
        let mut p = LinePlot::new("", "x", "y");
        p.log_y = true;
        p.series.push(Series::new(
            "s",
            PALETTE[0],
            vec![
                (0.0, 0.0),
                (1.0, -1.0),
                (Real::NAN, 1.0),
                (2.0, 1e-3),
                (3.0, 1e-2),
            ],
        ));
        let (x, y) = p.axes();
        assert!(x.lo < 2.0 && x.lo > 1.9 && x.hi > 3.0 && x.hi < 3.1 && !x.log);
        assert!(y.lo < 1e-3 && y.lo > 5e-4 && y.hi > 1e-2 && y.hi < 2e-2 && y.log);
        assert!(count(&p.render(400, 300).unwrap(), PALETTE[0], (0, 400), (0, 300)) > 20);
        let empty = LinePlot::new("", "", "").render(400, 300).unwrap();
        assert_eq!((empty.width, empty.height), (400, 300));
        // A fixed range is kept as given.
        let mut p = LinePlot::new("", "x", "y");
        p.y_range = Some((1e-17, 1e6));
        p.log_y = true;
        assert_eq!(
            p.axes().1,
            Axis {
                lo: 1e-17,
                hi: 1e6,
                log: true
            }
        );
    }

    #[test]
    fn lines_leaving_the_range_are_cut_at_its_border() {
        let lin = Axis {
            lo: 0.0,
            hi: 1.0,
            log: false,
        };
        // In, out through the top (cut at y = 1), back in: two pieces.
        let pieces = clip(&[(0.0, 0.5), (0.5, 1.5), (1.0, 0.5)], lin, lin);
        assert_eq!(
            pieces,
            [vec![(0.0, 0.5), (0.25, 1.0)], vec![(0.75, 1.0), (1.0, 0.5)]]
        );
        // Wholly outside: nothing; wholly inside: the polyline itself.
        assert!(clip(&[(2.0, 0.5), (3.0, 0.5)], lin, lin).is_empty());
        let inside = [(0.1, 0.1), (0.2, 0.3), (0.9, 0.9)];
        assert_eq!(clip(&inside, lin, lin), [inside.to_vec()]);
        // On a log axis the cut is where the line is straight on the plot: from 1e-4 to
        // 1e4 at x 0 → 1, the border 1e-2 of the range [1e-2, 1e2] is crossed at x = 0.25.
        let log = Axis {
            lo: 1e-2,
            hi: 1e2,
            log: true,
        };
        let cut = clip(&[(0.0, 1e-4), (1.0, 1e4)], lin, log);
        assert_eq!(cut.len(), 1);
        let [(x0, y0), (x1, y1)] = [cut[0][0], cut[0][1]];
        assert!(
            (x0 - 0.25).abs() < 1e-12 && (y0 - 1e-2).abs() < 1e-14,
            "{x0} {y0}"
        );
        assert!(
            (x1 - 0.75).abs() < 1e-12 && (y1 - 1e2).abs() < 1e-10,
            "{x1} {y1}"
        );
    }

    #[test]
    fn tick_labels() {
        assert_eq!(format_tick(0.002), "0.002");
        assert_eq!(format_tick(0.05), "0.05");
        assert_eq!(format_tick(20.0), "20");
        assert_eq!(format_tick(1.0), "1");
        assert_eq!(format_tick(0.25), "0.25");
        assert_eq!(format_tick(3e-6), "3e-6");
        assert_eq!(format_tick(1e6), "1e6");
    }
}
