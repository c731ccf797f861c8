//! A tiny self-contained plot rasteriser for benchmark reports: line plots with
//! linear or logarithmic axes, anti-aliased thick (optionally dashed) polylines,
//! markers, tick labels, axis labels, a title and a legend, drawn with an embedded
//! 5×7 bitmap font. The result is an RGB [`Image`] with samples in `[0, 1]`, ready
//! for [`iterfx::io::image::write_png8`].

use iterfx::math::Real;
use iterfx::raster::{Image, Plane};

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

/// A line plot. Ranges default to the data's (positive values only on log axes).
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

/// Where the plot area lies in the image and how data maps onto it.
#[derive(Clone, Copy, Debug)]
struct Layout {
    scale: usize,
    left: Real,
    right: Real,
    top: Real,
    bottom: Real,
    x: Axis,
    y: Axis,
}

#[derive(Clone, Copy, Debug)]
struct Axis {
    lo: Real,
    hi: Real,
    log: bool,
}

impl Axis {
    fn t(&self, v: Real) -> Option<Real> {
        if !v.is_finite() || (self.log && v <= 0.0) {
            return None;
        }
        let (a, b, v) = if self.log {
            (self.lo.log10(), self.hi.log10(), v.log10())
        } else {
            (self.lo, self.hi, v)
        };
        Some((v - a) / (b - a))
    }
}

impl Layout {
    fn map(&self, x: Real, y: Real) -> Option<(Real, Real)> {
        let tx = self.x.t(x)?;
        let ty = self.y.t(y)?;
        Some((
            self.left + tx * (self.right - self.left),
            self.bottom - ty * (self.bottom - self.top),
        ))
    }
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

    /// The pixel position (x right, y down, in pixels of a `w × h` render) of the
    /// data point `(x, y)`; `None` when it cannot be drawn (non-finite, ≤ 0 on a
    /// log axis). Points outside the range map outside the plot area.
    pub fn to_pixel(&self, w: usize, h: usize, x: Real, y: Real) -> Option<(Real, Real)> {
        self.layout(w, h).map(x, y)
    }

    fn axis(&self, log: bool, fixed: Option<(Real, Real)>, values: Vec<Real>) -> Axis {
        if let Some((lo, hi)) = fixed {
            if lo < hi && (!log || lo > 0.0) {
                return Axis { lo, hi, log };
            }
        }
        let vals: Vec<Real> = values
            .into_iter()
            .filter(|v| v.is_finite() && (!log || *v > 0.0))
            .collect();
        let (mut lo, mut hi) = vals
            .iter()
            .fold((Real::INFINITY, Real::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        if vals.is_empty() {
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

    fn layout(&self, w: usize, h: usize) -> Layout {
        let scale = (w.min(h) / 400).max(1);
        let s = scale as Real;
        let x = self.axis(
            self.log_x,
            self.x_range,
            self.series
                .iter()
                .flat_map(|sr| sr.points.iter().map(|p| p.0))
                .collect(),
        );
        let y = self.axis(
            self.log_y,
            self.y_range,
            self.series
                .iter()
                .flat_map(|sr| sr.points.iter().map(|p| p.1))
                .collect(),
        );
        let label_chars = ticks(y)
            .iter()
            .filter(|t| t.label.is_some())
            .map(|t| t.label.as_ref().map_or(0, |l| l.chars().count()))
            .max()
            .unwrap_or(1);
        let left = (label_chars as Real * 6.0 * s + 14.0 * s + 12.0 * s).min(0.4 * w as Real);
        let top = if self.title.is_empty() {
            8.0 * s
        } else {
            20.0 * s
        };
        Layout {
            scale,
            left: left.round(),
            right: (w as Real - 12.0 * s).round().max(left + 1.0),
            top: top.round(),
            bottom: (h as Real - 30.0 * s).round().max(top + 1.0),
            x,
            y,
        }
    }

    /// Render at `w × h` pixels (RGB, samples in `[0, 1]`).
    pub fn render(&self, w: usize, h: usize) -> Image {
        let lay = self.layout(w, h);
        let s = lay.scale as Real;
        let mut c = Canvas::new(w, h);
        let (l, r, t, b) = (lay.left, lay.right, lay.top, lay.bottom);
        let grid = [225, 225, 225];
        let minor_grid = [242, 242, 242];
        let ink = [0, 0, 0];
        // Grid and ticks.
        for tk in ticks(lay.x) {
            let Some((px, _)) = lay.map(tk.value, lay.y.lo.max(Real::MIN_POSITIVE)) else {
                continue;
            };
            if px < l - 0.5 || px > r + 0.5 {
                continue;
            }
            let major = tk.label.is_some();
            c.line(px, t, px, b, s * 0.5, if major { grid } else { minor_grid });
            let len = if major { 5.0 } else { 3.0 } * s;
            c.line(px, b, px, b + len, s * 0.5, ink);
            if let Some(lab) = tk.label {
                c.text(px, b + 7.0 * s, &lab, lay.scale, ink, Align::Center, false);
            }
        }
        for tk in ticks(lay.y) {
            let Some((_, py)) = lay.map(lay.x.lo.max(Real::MIN_POSITIVE), tk.value) else {
                continue;
            };
            if py < t - 0.5 || py > b + 0.5 {
                continue;
            }
            let major = tk.label.is_some();
            c.line(l, py, r, py, s * 0.5, if major { grid } else { minor_grid });
            let len = if major { 5.0 } else { 3.0 } * s;
            c.line(l - len, py, l, py, s * 0.5, ink);
            if let Some(lab) = tk.label {
                c.text(
                    l - 7.0 * s,
                    py - 3.5 * s,
                    &lab,
                    lay.scale,
                    ink,
                    Align::Right,
                    false,
                );
            }
        }
        // Series, clipped to the plot area.
        c.clip = (l, t, r, b);
        for sr in &self.series {
            let pts: Vec<(Real, Real)> = sr
                .points
                .iter()
                .filter_map(|&(x, y)| lay.map(x, y))
                .collect();
            c.polyline(&pts, 1.5 * s, sr.color, sr.dashed, s);
            for &(px, py) in &pts {
                c.marker(px, py, 4.0 * s, sr.marker, sr.color);
            }
        }
        c.clip = (0.0, 0.0, w as Real, h as Real);
        // Frame.
        for (x0, y0, x1, y1) in [(l, t, r, t), (l, b, r, b), (l, t, l, b), (r, t, r, b)] {
            c.line(x0, y0, x1, y1, s * 0.5, ink);
        }
        // Labels and title.
        c.text(
            0.5 * (l + r),
            b + 18.0 * s,
            &self.x_label,
            lay.scale,
            ink,
            Align::Center,
            false,
        );
        c.text(
            4.0 * s,
            0.5 * (t + b),
            &self.y_label,
            lay.scale,
            ink,
            Align::Center,
            true,
        );
        if !self.title.is_empty() {
            c.text(
                0.5 * (l + r),
                6.0 * s,
                &self.title,
                lay.scale,
                ink,
                Align::Center,
                false,
            );
        }
        self.legend(&mut c, &lay);
        c.into_image()
    }

    fn legend(&self, c: &mut Canvas, lay: &Layout) {
        let named: Vec<&Series> = self.series.iter().filter(|s| !s.name.is_empty()).collect();
        if named.is_empty() {
            return;
        }
        let s = lay.scale as Real;
        let chars = named
            .iter()
            .map(|sr| sr.name.chars().count())
            .max()
            .unwrap_or(0);
        let row = 12.0 * s;
        let sample = 24.0 * s;
        let bw = 6.0 * s + sample + 6.0 * s + chars as Real * 6.0 * s + 6.0 * s;
        let bh = named.len() as Real * row + 6.0 * s;
        let x0 = lay.right - bw - 6.0 * s;
        let y0 = lay.top + 6.0 * s;
        c.rect(x0, y0, x0 + bw, y0 + bh, [255, 255, 255]);
        for (x1, y1, x2, y2) in [
            (x0, y0, x0 + bw, y0),
            (x0, y0 + bh, x0 + bw, y0 + bh),
            (x0, y0, x0, y0 + bh),
            (x0 + bw, y0, x0 + bw, y0 + bh),
        ] {
            c.line(x1, y1, x2, y2, 0.5 * s, [160, 160, 160]);
        }
        for (i, sr) in named.iter().enumerate() {
            let cy = y0 + 3.0 * s + (i as Real + 0.5) * row;
            let (lx0, lx1) = (x0 + 6.0 * s, x0 + 6.0 * s + sample);
            c.polyline(&[(lx0, cy), (lx1, cy)], 1.5 * s, sr.color, sr.dashed, s);
            c.marker(0.5 * (lx0 + lx1), cy, 4.0 * s, sr.marker, sr.color);
            c.text(
                lx1 + 6.0 * s,
                cy - 3.5 * s,
                &sr.name,
                lay.scale,
                [0, 0, 0],
                Align::Left,
                false,
            );
        }
    }
}

struct Tick {
    value: Real,
    /// Major ticks are labelled.
    label: Option<String>,
}

/// Tick positions for an axis: decades (plus 2× and 5× when the range is short)
/// labelled on log axes with unlabelled minor ticks; 1-2-5 steps on linear axes.
fn ticks(a: Axis) -> Vec<Tick> {
    let mut out = Vec::new();
    if a.log {
        let (la, lb) = (a.lo.log10(), a.hi.log10());
        let span = lb - la;
        let labelled: &[i32] = if span < 1.2 {
            &[1, 2, 3, 5, 7]
        } else if span < 2.5 {
            &[1, 2, 5]
        } else {
            &[1]
        };
        let step = if span > 8.0 {
            (span / 6.0).ceil() as i32
        } else {
            1
        };
        let (k0, k1) = (la.floor() as i32, lb.ceil() as i32);
        for k in k0..=k1 {
            let decade = (10.0 as Real).powi(k);
            for m in 1..10 {
                let v = m as Real * decade;
                if v < a.lo * (1.0 - 1e-9) || v > a.hi * (1.0 + 1e-9) {
                    continue;
                }
                let lab = labelled.contains(&m) && (m != 1 || k.rem_euclid(step) == 0);
                out.push(Tick {
                    value: v,
                    label: lab.then(|| format_tick(v)),
                });
            }
        }
    } else {
        let span = a.hi - a.lo;
        let raw = span / 6.0;
        let mag = (10.0 as Real).powf(raw.log10().floor());
        let step = [1.0, 2.0, 5.0, 10.0]
            .iter()
            .map(|m| m * mag)
            .find(|st| *st >= raw)
            .unwrap_or(10.0 * mag);
        let mut v = (a.lo / step).ceil() * step;
        while v <= a.hi + 1e-9 * step {
            let vv = if v.abs() < 1e-9 * step { 0.0 } else { v };
            out.push(Tick {
                value: vv,
                label: Some(format_tick(vv)),
            });
            v += step;
        }
    }
    out
}

/// Short tick labels: `0.002`, `0.5`, `20`, `3e-6`, `1e+06`-style for extremes.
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

#[derive(Clone, Copy)]
enum Align {
    Left,
    Center,
    Right,
}

/// Linear-RGB-free canvas: blends 8-bit sRGB colours directly (good enough for plots).
struct Canvas {
    w: usize,
    h: usize,
    px: Vec<[Real; 3]>,
    /// Drawing is restricted to `x0 ≤ x < x1`, `y0 ≤ y < y1` (pixel edges).
    clip: (Real, Real, Real, Real),
}

impl Canvas {
    fn new(w: usize, h: usize) -> Self {
        Canvas {
            w,
            h,
            px: vec![[1.0; 3]; w * h],
            clip: (0.0, 0.0, w as Real, h as Real),
        }
    }

    fn blend(&mut self, x: isize, y: isize, color: Rgb, alpha: Real) {
        if x < 0 || y < 0 || x as usize >= self.w || y as usize >= self.h || alpha <= 0.0 {
            return;
        }
        let (cx, cy) = (x as Real + 0.5, y as Real + 0.5);
        let (x0, y0, x1, y1) = self.clip;
        if cx < x0 - 0.5 || cx > x1 + 0.5 || cy < y0 - 0.5 || cy > y1 + 0.5 {
            return;
        }
        let a = alpha.min(1.0);
        let p = &mut self.px[y as usize * self.w + x as usize];
        for k in 0..3 {
            p[k] = p[k] * (1.0 - a) + a * color[k] as Real / 255.0;
        }
    }

    fn rect(&mut self, x0: Real, y0: Real, x1: Real, y1: Real, color: Rgb) {
        for y in y0.floor() as isize..y1.ceil() as isize {
            for x in x0.floor() as isize..x1.ceil() as isize {
                self.blend(x, y, color, 1.0);
            }
        }
    }

    /// Anti-aliased segment of width `width` (pixels), round caps.
    fn line(&mut self, x0: Real, y0: Real, x1: Real, y1: Real, width: Real, color: Rgb) {
        let half = 0.5 * width.max(1.0);
        let (dx, dy) = (x1 - x0, y1 - y0);
        let len2 = dx * dx + dy * dy;
        let pad = half + 1.0;
        let (bx0, bx1) = (x0.min(x1) - pad, x0.max(x1) + pad);
        let (by0, by1) = (y0.min(y1) - pad, y0.max(y1) + pad);
        // Thin lines of width < 1 are drawn at width 1 with proportional alpha.
        let strength = width.clamp(0.25, 1.0);
        for y in by0.floor().max(-1.0) as isize..=by1.ceil().min(self.h as Real) as isize {
            for x in bx0.floor().max(-1.0) as isize..=bx1.ceil().min(self.w as Real) as isize {
                let (px, py) = (x as Real + 0.5, y as Real + 0.5);
                let t = if len2 > 0.0 {
                    (((px - x0) * dx + (py - y0) * dy) / len2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let (qx, qy) = (x0 + t * dx - px, y0 + t * dy - py);
                let d = (qx * qx + qy * qy).sqrt();
                let cov = (half + 0.5 - d).clamp(0.0, 1.0);
                if cov > 0.0 {
                    self.blend(x, y, color, cov * strength);
                }
            }
        }
    }

    fn polyline(&mut self, pts: &[(Real, Real)], width: Real, color: Rgb, dashed: bool, s: Real) {
        if pts.len() == 1 {
            return;
        }
        let (on, off) = (9.0 * s, 6.0 * s);
        let mut phase = 0.0; // distance along the dash pattern
        for w in pts.windows(2) {
            let ((x0, y0), (x1, y1)) = (w[0], w[1]);
            if !dashed {
                self.line(x0, y0, x1, y1, width, color);
                continue;
            }
            let len = ((x1 - x0).powi(2) + (y1 - y0).powi(2)).sqrt();
            let mut pos = 0.0;
            while pos < len {
                let in_on = phase < on;
                let left = if in_on { on - phase } else { on + off - phase };
                let step = left.min(len - pos);
                if in_on && len > 0.0 {
                    let (a, b) = (pos / len, (pos + step) / len);
                    self.line(
                        x0 + a * (x1 - x0),
                        y0 + a * (y1 - y0),
                        x0 + b * (x1 - x0),
                        y0 + b * (y1 - y0),
                        width,
                        color,
                    );
                }
                pos += step;
                phase = (phase + step) % (on + off);
            }
        }
    }

    /// A filled marker of "radius" `r` (4×4 supersampled coverage).
    fn marker(&mut self, cx: Real, cy: Real, r: Real, m: Marker, color: Rgb) {
        if m == Marker::None {
            return;
        }
        if m == Marker::Cross {
            let k = 0.8 * r;
            self.line(cx - k, cy - k, cx + k, cy + k, 0.5 * r, color);
            self.line(cx - k, cy + k, cx + k, cy - k, 0.5 * r, color);
            return;
        }
        let inside = |dx: Real, dy: Real| -> bool {
            match m {
                Marker::Circle => dx * dx + dy * dy <= r * r,
                Marker::Square => dx.abs() <= 0.85 * r && dy.abs() <= 0.85 * r,
                Marker::Diamond => dx.abs() + dy.abs() <= 1.2 * r,
                Marker::Triangle => {
                    // Upward triangle with its centroid at the centre.
                    let (top, base) = (-1.1 * r, 0.75 * r);
                    dy <= base && dy >= top && dx.abs() <= (dy - top) / (base - top) * 1.1 * r
                }
                Marker::None | Marker::Cross => false,
            }
        };
        let ext = 1.3 * r + 1.0;
        for y in (cy - ext).floor() as isize..=(cy + ext).ceil() as isize {
            for x in (cx - ext).floor() as isize..=(cx + ext).ceil() as isize {
                let mut n = 0;
                for sy in 0..4 {
                    for sx in 0..4 {
                        let px = x as Real + (sx as Real + 0.5) / 4.0;
                        let py = y as Real + (sy as Real + 0.5) / 4.0;
                        if inside(px - cx, py - cy) {
                            n += 1;
                        }
                    }
                }
                if n > 0 {
                    self.blend(x, y, color, n as Real / 16.0);
                }
            }
        }
    }

    /// Text in the 5×7 font at integer `scale`; `(x, y)` is the top of the text at
    /// the alignment point (for vertical text: the left edge, centre of the run).
    #[allow(clippy::too_many_arguments)]
    fn text(
        &mut self,
        x: Real,
        y: Real,
        text: &str,
        scale: usize,
        color: Rgb,
        align: Align,
        vertical: bool,
    ) {
        let n = text.chars().count();
        let adv = 6 * scale;
        let len = (n * adv).saturating_sub(scale) as Real;
        let start = match align {
            Align::Left => 0.0,
            Align::Center => -0.5 * len,
            Align::Right => -len,
        };
        let (x0, y0) = (x.round() as isize, y.round() as isize);
        let st = start.round() as isize;
        for (i, ch) in text.chars().enumerate() {
            let (g, drop) = glyph(ch);
            for (row, bits) in g.iter().enumerate() {
                let row = row + drop;
                for col in 0..5 {
                    if bits & (0x10 >> col) == 0 {
                        continue;
                    }
                    for sy in 0..scale {
                        for sx in 0..scale {
                            // Along the run: u; across: v (downwards for horizontal).
                            let u = st + (i * adv + col * scale + sx) as isize;
                            let v = (row * scale + sy) as isize;
                            let (px, py) = if vertical {
                                // Rotated 90° counter-clockwise: reads bottom to top.
                                (x0 + v, y0 - u)
                            } else {
                                (x0 + u, y0 + v)
                            };
                            self.blend(px, py, color, 1.0);
                        }
                    }
                }
            }
        }
    }

    fn into_image(self) -> Image {
        let mut planes: Vec<Plane> = (0..3).map(|_| Plane::zeros(self.w, self.h)).collect();
        for (i, p) in self.px.iter().enumerate() {
            for k in 0..3 {
                planes[k].data[i] = p[k];
            }
        }
        Image::from_planes(planes)
    }
}

/// Rows of a glyph (bit 4 = leftmost column) and how many rows it is drawn below
/// the line top (lower-case descenders); unknown characters draw as `?`.
fn glyph(c: char) -> ([u8; 7], usize) {
    let code = c as u32;
    match c {
        // Descenders: x-height body in the first five rows, two rows below the baseline.
        'g' => ([0x0f, 0x11, 0x11, 0x11, 0x0f, 0x01, 0x0e], 2),
        'p' => ([0x1e, 0x11, 0x11, 0x11, 0x1e, 0x10, 0x10], 2),
        'q' => ([0x0f, 0x11, 0x11, 0x11, 0x0f, 0x01, 0x01], 2),
        'y' => ([0x11, 0x11, 0x11, 0x11, 0x0f, 0x01, 0x0e], 2),
        'α' => ([0x00, 0x00, 0x0d, 0x12, 0x12, 0x12, 0x0d], 0),
        'β' => ([0x0e, 0x11, 0x1e, 0x11, 0x11, 0x1e, 0x10], 0),
        'ρ' => ([0x0e, 0x11, 0x11, 0x11, 0x1e, 0x10, 0x10], 2),
        '×' => ([0x00, 0x11, 0x0a, 0x04, 0x0a, 0x11, 0x00], 0),
        _ if (32..127).contains(&code) => (FONT[(code - 32) as usize], 0),
        _ => (FONT[('?' as u32 - 32) as usize], 0),
    }
}

/// 5×7 glyphs for ASCII 32–126, one row per byte, top to bottom.
#[rustfmt::skip]
const FONT: [[u8; 7]; 95] = [
    [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00], // ' '
    [0x04, 0x04, 0x04, 0x04, 0x04, 0x00, 0x04], // '!'
    [0x0a, 0x0a, 0x00, 0x00, 0x00, 0x00, 0x00], // '"'
    [0x0a, 0x0a, 0x1f, 0x0a, 0x1f, 0x0a, 0x0a], // '#'
    [0x04, 0x0f, 0x14, 0x0e, 0x05, 0x1e, 0x04], // '$'
    [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03], // '%'
    [0x0c, 0x12, 0x14, 0x08, 0x15, 0x12, 0x0d], // '&'
    [0x04, 0x04, 0x00, 0x00, 0x00, 0x00, 0x00], // "'"
    [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02], // '('
    [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08], // ')'
    [0x00, 0x04, 0x15, 0x0e, 0x15, 0x04, 0x00], // '*'
    [0x00, 0x04, 0x04, 0x1f, 0x04, 0x04, 0x00], // '+'
    [0x00, 0x00, 0x00, 0x00, 0x06, 0x04, 0x08], // ','
    [0x00, 0x00, 0x00, 0x1f, 0x00, 0x00, 0x00], // '-'
    [0x00, 0x00, 0x00, 0x00, 0x00, 0x0c, 0x0c], // '.'
    [0x00, 0x01, 0x02, 0x04, 0x08, 0x10, 0x00], // '/'
    [0x0e, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0e], // '0'
    [0x04, 0x0c, 0x04, 0x04, 0x04, 0x04, 0x0e], // '1'
    [0x0e, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1f], // '2'
    [0x1f, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0e], // '3'
    [0x02, 0x06, 0x0a, 0x12, 0x1f, 0x02, 0x02], // '4'
    [0x1f, 0x10, 0x1e, 0x01, 0x01, 0x11, 0x0e], // '5'
    [0x06, 0x08, 0x10, 0x1e, 0x11, 0x11, 0x0e], // '6'
    [0x1f, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08], // '7'
    [0x0e, 0x11, 0x11, 0x0e, 0x11, 0x11, 0x0e], // '8'
    [0x0e, 0x11, 0x11, 0x0f, 0x01, 0x02, 0x0c], // '9'
    [0x00, 0x0c, 0x0c, 0x00, 0x0c, 0x0c, 0x00], // ':'
    [0x00, 0x0c, 0x0c, 0x00, 0x0c, 0x08, 0x10], // ';'
    [0x02, 0x04, 0x08, 0x10, 0x08, 0x04, 0x02], // '<'
    [0x00, 0x00, 0x1f, 0x00, 0x1f, 0x00, 0x00], // '='
    [0x08, 0x04, 0x02, 0x01, 0x02, 0x04, 0x08], // '>'
    [0x0e, 0x11, 0x01, 0x02, 0x04, 0x00, 0x04], // '?'
    [0x0e, 0x11, 0x01, 0x0d, 0x15, 0x15, 0x0e], // '@'
    [0x0e, 0x11, 0x11, 0x1f, 0x11, 0x11, 0x11], // 'A'
    [0x1e, 0x11, 0x11, 0x1e, 0x11, 0x11, 0x1e], // 'B'
    [0x0e, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0e], // 'C'
    [0x1c, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1c], // 'D'
    [0x1f, 0x10, 0x10, 0x1e, 0x10, 0x10, 0x1f], // 'E'
    [0x1f, 0x10, 0x10, 0x1e, 0x10, 0x10, 0x10], // 'F'
    [0x0e, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0f], // 'G'
    [0x11, 0x11, 0x11, 0x1f, 0x11, 0x11, 0x11], // 'H'
    [0x0e, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0e], // 'I'
    [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0c], // 'J'
    [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11], // 'K'
    [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1f], // 'L'
    [0x11, 0x1b, 0x15, 0x15, 0x11, 0x11, 0x11], // 'M'
    [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11], // 'N'
    [0x0e, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0e], // 'O'
    [0x1e, 0x11, 0x11, 0x1e, 0x10, 0x10, 0x10], // 'P'
    [0x0e, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0d], // 'Q'
    [0x1e, 0x11, 0x11, 0x1e, 0x14, 0x12, 0x11], // 'R'
    [0x0f, 0x10, 0x10, 0x0e, 0x01, 0x01, 0x1e], // 'S'
    [0x1f, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04], // 'T'
    [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0e], // 'U'
    [0x11, 0x11, 0x11, 0x11, 0x11, 0x0a, 0x04], // 'V'
    [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0a], // 'W'
    [0x11, 0x11, 0x0a, 0x04, 0x0a, 0x11, 0x11], // 'X'
    [0x11, 0x11, 0x11, 0x0a, 0x04, 0x04, 0x04], // 'Y'
    [0x1f, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1f], // 'Z'
    [0x0e, 0x08, 0x08, 0x08, 0x08, 0x08, 0x0e], // '['
    [0x00, 0x10, 0x08, 0x04, 0x02, 0x01, 0x00], // '\\'
    [0x0e, 0x02, 0x02, 0x02, 0x02, 0x02, 0x0e], // ']'
    [0x04, 0x0a, 0x11, 0x00, 0x00, 0x00, 0x00], // '^'
    [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x1f], // '_'
    [0x08, 0x04, 0x00, 0x00, 0x00, 0x00, 0x00], // '`'
    [0x00, 0x00, 0x0e, 0x01, 0x0f, 0x11, 0x0f], // 'a'
    [0x10, 0x10, 0x16, 0x19, 0x11, 0x11, 0x1e], // 'b'
    [0x00, 0x00, 0x0e, 0x10, 0x10, 0x11, 0x0e], // 'c'
    [0x01, 0x01, 0x0d, 0x13, 0x11, 0x11, 0x0f], // 'd'
    [0x00, 0x00, 0x0e, 0x11, 0x1f, 0x10, 0x0e], // 'e'
    [0x06, 0x09, 0x08, 0x1c, 0x08, 0x08, 0x08], // 'f'
    [0x00, 0x0f, 0x11, 0x11, 0x0f, 0x01, 0x0e], // 'g'
    [0x10, 0x10, 0x16, 0x19, 0x11, 0x11, 0x11], // 'h'
    [0x04, 0x00, 0x0c, 0x04, 0x04, 0x04, 0x0e], // 'i'
    [0x02, 0x00, 0x06, 0x02, 0x02, 0x12, 0x0c], // 'j'
    [0x10, 0x10, 0x12, 0x14, 0x18, 0x14, 0x12], // 'k'
    [0x0c, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0e], // 'l'
    [0x00, 0x00, 0x1a, 0x15, 0x15, 0x11, 0x11], // 'm'
    [0x00, 0x00, 0x16, 0x19, 0x11, 0x11, 0x11], // 'n'
    [0x00, 0x00, 0x0e, 0x11, 0x11, 0x11, 0x0e], // 'o'
    [0x00, 0x00, 0x1e, 0x11, 0x1e, 0x10, 0x10], // 'p'
    [0x00, 0x00, 0x0d, 0x13, 0x0f, 0x01, 0x01], // 'q'
    [0x00, 0x00, 0x16, 0x19, 0x10, 0x10, 0x10], // 'r'
    [0x00, 0x00, 0x0e, 0x10, 0x0e, 0x01, 0x1e], // 's'
    [0x08, 0x08, 0x1c, 0x08, 0x08, 0x09, 0x06], // 't'
    [0x00, 0x00, 0x11, 0x11, 0x11, 0x13, 0x0d], // 'u'
    [0x00, 0x00, 0x11, 0x11, 0x11, 0x0a, 0x04], // 'v'
    [0x00, 0x00, 0x11, 0x11, 0x15, 0x15, 0x0a], // 'w'
    [0x00, 0x00, 0x11, 0x0a, 0x04, 0x0a, 0x11], // 'x'
    [0x00, 0x00, 0x11, 0x11, 0x0f, 0x01, 0x0e], // 'y'
    [0x00, 0x00, 0x1f, 0x02, 0x04, 0x08, 0x1f], // 'z'
    [0x02, 0x04, 0x04, 0x08, 0x04, 0x04, 0x02], // '{'
    [0x04, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04], // '|'
    [0x08, 0x04, 0x04, 0x02, 0x04, 0x04, 0x08], // '}'
    [0x00, 0x00, 0x08, 0x15, 0x02, 0x00, 0x00], // '~'

];

#[cfg(test)]
mod tests {
    use super::*;

    fn px(img: &Image, x: usize, y: usize) -> [Real; 3] {
        let i = y * img.width + x;
        [
            img.channels[0].data[i],
            img.channels[1].data[i],
            img.channels[2].data[i],
        ]
    }

    #[test]
    fn renders_lines_at_their_mapped_positions() {
        let mut p = LinePlot::new("test plot", "seconds", "rmse");
        p.log_x = true;
        p.log_y = true;
        let red = [220, 0, 0];
        p.series.push(
            Series::new("a", red, vec![(1e-3, 1e-1), (1e-1, 1e-3), (1.0, 2e-3)])
                .marker(Marker::Square),
        );
        p.series
            .push(Series::new("flat", [0, 0, 200], vec![(1e-3, 5e-2), (1.0, 5e-2)]).dashed(true));
        let (w, h) = (600, 400);
        let img = p.render(w, h);
        assert_eq!((img.width, img.height, img.num_channels()), (w, h, 3));
        assert!(img
            .channels
            .iter()
            .all(|c| c.data.iter().all(|v| (0.0..=1.0).contains(v))));
        // Along the first segment (log-linear between the points), pixels are reddish.
        let mut hits = 0;
        for k in 1..10 {
            let t = k as Real / 10.0;
            let x = (10.0 as Real).powf(-3.0 + 2.0 * t);
            let y = (10.0 as Real).powf(-1.0 - 2.0 * t);
            let (fx, fy) = p.to_pixel(w, h, x, y).unwrap();
            let c = px(&img, fx as usize, fy as usize);
            assert!(c != [1.0, 1.0, 1.0], "background on the line at t={t}");
            if c[0] > c[1] + 0.3 && c[0] > c[2] + 0.3 {
                hits += 1;
            }
        }
        assert!(hits >= 8, "only {hits} red samples along the line");
        // A pixel far from every series, inside the plot area, is background or grid.
        let (fx, fy) = p.to_pixel(w, h, 0.5, 0.5).unwrap();
        let c = px(&img, fx as usize, fy as usize);
        assert!(c.iter().all(|v| *v > 0.8), "{c:?}");
        // The dashed line has gaps: along it, some pixels are off.
        let (mut on, mut off) = (0, 0);
        let (x0, y0) = p.to_pixel(w, h, 2e-3, 5e-2).unwrap();
        let (x1, _) = p.to_pixel(w, h, 5e-2, 5e-2).unwrap();
        for x in x0 as usize..x1 as usize {
            let c = px(&img, x, y0 as usize);
            if c[2] > c[0] + 0.3 {
                on += 1;
            } else {
                off += 1;
            }
        }
        assert!(on > 10 && off > 5, "dash pattern: on {on}, off {off}");
        // Text was drawn: the bottom band (tick labels) holds black pixels.
        let (_, by) = p.to_pixel(w, h, 1e-3, 1e-3).unwrap();
        let band_dark = (by as usize + 4..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .filter(|&(x, y)| px(&img, x, y)[0] < 0.2)
            .count();
        assert!(band_dark > 50, "{band_dark}");
    }

    #[test]
    fn tick_labels() {
        assert_eq!(format_tick(0.002), "0.002");
        assert_eq!(format_tick(0.05), "0.05");
        assert_eq!(format_tick(20.0), "20");
        assert_eq!(format_tick(1.0), "1");
        assert_eq!(format_tick(0.25), "0.25");
        assert_eq!(format_tick(3e-6), "3e-6");
        let t = ticks(Axis {
            lo: 0.011,
            hi: 0.2,
            log: true,
        });
        let labels: Vec<String> = t.into_iter().filter_map(|t| t.label).collect();
        assert_eq!(labels, ["0.02", "0.05", "0.1", "0.2"]);
    }
}
