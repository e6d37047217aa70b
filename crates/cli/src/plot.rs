//! Line plots as PNG files (loss curves), drawn without a plotting dependency: axes with tick
//! labels, a log or linear y axis, several series with a legend, in a built-in 3×5 pixel font.

use std::path::Path;

use anyhow::{Context, Result, bail};

use edf_data::atomic::write_file;

/// An RGB colour.
pub type Rgb = [u8; 3];

/// One line of a plot.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend text (lower-case letters, digits and `.-+()/:=%_` render; others as blanks).
    pub name: String,
    /// Line colour.
    pub color: Rgb,
    /// `(x, y)` points in drawing order; non-finite points (and, on a log axis, points ≤ 0) are
    /// skipped and break the line.
    pub points: Vec<(f64, f64)>,
}

/// A plot's labels and axis type.
#[derive(Debug, Clone)]
pub struct PlotSpec {
    /// Title above the plot.
    pub title: String,
    /// x-axis label.
    pub x_label: String,
    /// y-axis label.
    pub y_label: String,
    /// Log-scaled y axis (base 10).
    pub log_y: bool,
    /// Image size in pixels.
    pub size: (usize, usize),
}

struct Canvas {
    w: usize,
    h: usize,
    px: Vec<u8>,
}

impl Canvas {
    fn new(w: usize, h: usize) -> Self {
        Self {
            w,
            h,
            px: vec![255; w * h * 3],
        }
    }

    fn set(&mut self, x: i64, y: i64, c: Rgb) {
        if x >= 0 && y >= 0 && (x as usize) < self.w && (y as usize) < self.h {
            let i = (y as usize * self.w + x as usize) * 3;
            self.px[i..i + 3].copy_from_slice(&c);
        }
    }

    fn line(&mut self, (x0, y0): (i64, i64), (x1, y1): (i64, i64), c: Rgb, thick: i64) {
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let (mut x, mut y, mut err) = (x0, y0, dx + dy);
        loop {
            for a in 0..thick {
                for b in 0..thick {
                    self.set(x + a, y + b, c);
                }
            }
            if x == x1 && y == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    /// Text at `(x, y)` (top-left), glyphs scaled by `s`.
    fn text(&mut self, x: i64, y: i64, s: &str, c: Rgb, scale: i64) {
        for (k, ch) in s.chars().enumerate() {
            let rows = glyph(ch);
            let gx = x + k as i64 * 4 * scale;
            for (r, bits) in rows.iter().enumerate() {
                for col in 0..3 {
                    if bits & (4 >> col) != 0 {
                        for a in 0..scale {
                            for b in 0..scale {
                                self.set(gx + col * scale + a, y + r as i64 * scale + b, c);
                            }
                        }
                    }
                }
            }
        }
    }

    /// Vertical text, bottom to top.
    fn text_up(&mut self, x: i64, y: i64, s: &str, c: Rgb, scale: i64) {
        for (k, ch) in s.chars().enumerate() {
            let rows = glyph(ch);
            let gy = y - k as i64 * 4 * scale;
            for (r, bits) in rows.iter().enumerate() {
                for col in 0..3 {
                    if bits & (4 >> col) != 0 {
                        for a in 0..scale {
                            for b in 0..scale {
                                self.set(x + r as i64 * scale + a, gy - col * scale - b, c);
                            }
                        }
                    }
                }
            }
        }
    }
}

/// The width in pixels of `s` at `scale`.
fn text_width(s: &str, scale: i64) -> i64 {
    (s.chars().count() as i64 * 4 - 1).max(0) * scale
}

/// A 3×5 glyph: five rows, bit 4 = left column.
fn glyph(c: char) -> [u8; 5] {
    match c.to_ascii_lowercase() {
        '0' | 'o' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 3, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' | 's' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        '+' => [0, 2, 7, 2, 0],
        '(' => [1, 2, 2, 2, 1],
        ')' => [4, 2, 2, 2, 4],
        '/' => [1, 1, 2, 4, 4],
        ':' => [0, 2, 0, 2, 0],
        '=' => [0, 7, 0, 7, 0],
        '%' => [5, 1, 2, 4, 5],
        '_' => [0, 0, 0, 0, 7],
        'a' => [2, 5, 7, 5, 5],
        'b' => [6, 5, 6, 5, 6],
        'c' => [7, 4, 4, 4, 7],
        'd' => [6, 5, 5, 5, 6],
        'e' => [7, 4, 6, 4, 7],
        'f' => [7, 4, 6, 4, 4],
        'g' => [7, 4, 5, 5, 7],
        'h' => [5, 5, 7, 5, 5],
        'i' => [7, 2, 2, 2, 7],
        'j' => [1, 1, 1, 5, 7],
        'k' => [5, 5, 6, 5, 5],
        'l' => [4, 4, 4, 4, 7],
        'm' => [5, 7, 7, 5, 5],
        'n' => [6, 5, 5, 5, 5],
        'p' => [7, 5, 7, 4, 4],
        'q' => [7, 5, 5, 7, 1],
        'r' => [6, 5, 6, 5, 5],
        't' => [7, 2, 2, 2, 2],
        'u' => [5, 5, 5, 5, 7],
        'v' => [5, 5, 5, 5, 2],
        'w' => [5, 5, 7, 7, 5],
        'x' => [5, 5, 2, 5, 5],
        'y' => [5, 5, 2, 2, 2],
        'z' => [7, 1, 2, 4, 7],
        _ => [0; 5],
    }
}

/// "Nice" tick positions covering `[lo, hi]` (about `n` of them).
fn ticks(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    let span = (hi - lo).max(1e-12);
    let raw = span / n.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let mut t = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while t <= hi + 1e-9 * span {
        out.push(if t.abs() < 1e-12 * span { 0.0 } else { t });
        t += step;
    }
    out
}

fn fmt_tick(v: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if !(1e-3..1e5).contains(&a) {
        format!("{v:.0e}")
    } else if a >= 10.0 || (v - v.round()).abs() < 1e-9 {
        format!("{v:.0}")
    } else {
        let s = format!("{v:.6}");
        s.trim_end_matches('0').trim_end_matches('.').to_owned()
    }
}

/// A model's `loss.png` in `dir`: the total loss (black) and its two parts (red, blue) of each
/// step in `steps`, as moving averages over a 25th of the history (1 to 50 steps), on a log
/// axis; `curves` are `(legend, values)` with one value per step. Nothing is drawn for an empty
/// history.
///
/// # Errors
/// As [`line_plot`].
pub fn loss_curves(
    dir: &Path,
    name: &str,
    steps: &[u64],
    curves: [(&str, Vec<f64>); 3],
) -> Result<()> {
    if steps.is_empty() {
        return Ok(());
    }
    let window = (steps.len() / 25).clamp(1, 50);
    let colors: [Rgb; 3] = [[20, 20, 20], [214, 39, 40], [31, 119, 180]];
    let series: Vec<Series> = curves
        .into_iter()
        .zip(colors)
        .map(|((legend, values), color)| {
            let raw: Vec<(f64, f64)> = steps.iter().map(|&s| s as f64).zip(values).collect();
            Series {
                name: legend.into(),
                color,
                points: moving_average(&raw, window),
            }
        })
        .collect();
    line_plot(
        &dir.join("loss.png"),
        &PlotSpec {
            title: format!("{name} training loss (moving average of {window})"),
            x_label: "step".into(),
            y_label: "loss".into(),
            log_y: true,
            size: (720, 420),
        },
        &series,
    )
}

/// Draws `series` into a PNG at `path` (written atomically).
///
/// # Errors
/// When no series has a drawable point, or on I/O failure.
pub fn line_plot(path: &Path, spec: &PlotSpec, series: &[Series]) -> Result<()> {
    let (w, h) = spec.size;
    let ty = |y: f64| if spec.log_y { y.log10() } else { y };
    let ok = |&(x, y): &(f64, f64)| x.is_finite() && y.is_finite() && (!spec.log_y || y > 0.0);
    let pts: Vec<(f64, f64)> = series
        .iter()
        .flat_map(|s| s.points.iter().copied().filter(ok))
        .map(|(x, y)| (x, ty(y)))
        .collect();
    if pts.is_empty() {
        bail!("{}: nothing to plot (no finite points)", path.display());
    }
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in &pts {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    if y1 - y0 < 1e-9 {
        (y0, y1) = (y0 - 0.5, y1 + 0.5);
    }
    let pad = 0.04 * (y1 - y0);
    (y0, y1) = (y0 - pad, y1 + pad);
    if spec.log_y {
        (y0, y1) = (y0.floor().min(y0), y1.ceil().max(y1));
    }
    let (left, right, top, bottom) = (70i64, 16i64, 34i64, 44i64);
    let (pw, ph) = (w as i64 - left - right, h as i64 - top - bottom);
    if pw < 50 || ph < 50 {
        bail!("{}: image {w}×{h} is too small for a plot", path.display());
    }
    let mut c = Canvas::new(w, h);
    let map = |x: f64, y: f64| {
        (
            left + ((x - x0) / (x1 - x0) * pw as f64).round() as i64,
            top + ph - ((y - y0) / (y1 - y0) * ph as f64).round() as i64,
        )
    };
    let (grid, ink) = ([225, 225, 225], [40, 40, 40]);
    // Grid and tick labels.
    for t in ticks(x0, x1, 6) {
        let (px, _) = map(t, y0);
        c.line((px, top), (px, top + ph), grid, 1);
        let s = fmt_tick(t);
        c.text(px - text_width(&s, 2) / 2, top + ph + 6, &s, ink, 2);
    }
    let yt: Vec<f64> = if spec.log_y {
        (y0.ceil() as i64..=y1.floor() as i64)
            .map(|e| e as f64)
            .collect()
    } else {
        ticks(y0, y1, 6)
    };
    for t in yt {
        let (_, py) = map(x0, t);
        c.line((left, py), (left + pw, py), grid, 1);
        let s = if spec.log_y {
            fmt_tick(10f64.powf(t))
        } else {
            fmt_tick(t)
        };
        c.text(left - 6 - text_width(&s, 2), py - 5, &s, ink, 2);
    }
    // Frame.
    for (a, b) in [
        ((left, top), (left + pw, top)),
        ((left, top + ph), (left + pw, top + ph)),
        ((left, top), (left, top + ph)),
        ((left + pw, top), (left + pw, top + ph)),
    ] {
        c.line(a, b, ink, 1);
    }
    // Series.
    for s in series {
        let mut prev: Option<(i64, i64)> = None;
        for p in &s.points {
            if !ok(p) {
                prev = None;
                continue;
            }
            let q = map(p.0, ty(p.1));
            if let Some(a) = prev {
                c.line(a, q, s.color, 2);
            }
            prev = Some(q);
        }
    }
    // Labels and legend.
    c.text(left, 10, &spec.title, ink, 2);
    c.text(
        left + pw / 2 - text_width(&spec.x_label, 2) / 2,
        h as i64 - 16,
        &spec.x_label,
        ink,
        2,
    );
    c.text_up(
        8,
        top + ph / 2 + text_width(&spec.y_label, 2) / 2,
        &spec.y_label,
        ink,
        2,
    );
    let mut ly = top + 8;
    for s in series {
        let lx = left + pw - 10 - text_width(&s.name, 2) - 22;
        c.line((lx, ly + 4), (lx + 16, ly + 4), s.color, 3);
        c.text(lx + 22, ly, &s.name, ink, 2);
        ly += 16;
    }
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, w as u32, h as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut wr = enc.write_header().context("encoding PNG")?;
        wr.write_image_data(&c.px).context("encoding PNG")?;
    }
    Ok(write_file(path, &bytes)?)
}

/// A trailing moving average over `window` points (shorter at the start).
pub fn moving_average(points: &[(f64, f64)], window: usize) -> Vec<(f64, f64)> {
    let window = window.max(1);
    let mut sum = 0.0;
    let mut out = Vec::with_capacity(points.len());
    for (i, &(x, y)) in points.iter().enumerate() {
        sum += y;
        if i >= window {
            sum -= points[i - window].1;
        }
        out.push((x, sum / (i + 1).min(window) as f64));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        assert_eq!(
            ticks(0.0, 100.0, 5),
            vec![0.0, 20.0, 40.0, 60.0, 80.0, 100.0]
        );
        let t = ticks(0.013, 0.087, 4);
        assert!(t.first().unwrap() >= &0.013 && t.last().unwrap() <= &0.087);
        assert_eq!(fmt_tick(0.02), "0.02");
        assert_eq!(fmt_tick(1500.0), "1500");
    }

    #[test]
    fn moving_average_of_a_constant_is_the_constant() {
        let p: Vec<_> = (0..10).map(|i| (i as f64, 2.0)).collect();
        assert!(
            moving_average(&p, 3)
                .iter()
                .all(|&(_, y)| (y - 2.0).abs() < 1e-12)
        );
        let m = moving_average(&[(0.0, 0.0), (1.0, 2.0), (2.0, 4.0)], 2);
        assert_eq!(m[2].1, 3.0);
    }

    #[test]
    fn plot_writes_a_png_with_ink_and_refuses_empty_data() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("loss.png");
        let spec = PlotSpec {
            title: "pick-low".into(),
            x_label: "step".into(),
            y_label: "loss".into(),
            log_y: true,
            size: (480, 320),
        };
        let s = Series {
            name: "loss".into(),
            color: [200, 30, 30],
            points: (1..50).map(|i| (i as f64, 10.0 / i as f64)).collect(),
        };
        line_plot(&path, &spec, std::slice::from_ref(&s)).unwrap();
        let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
        let mut r = dec.read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size().unwrap()];
        let info = r.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (480, 320));
        let red = buf.chunks(3).filter(|p| p == &[200, 30, 30]).count();
        assert!(red > 100, "the series is drawn ({red} pixels)");
        let empty = Series {
            points: vec![(0.0, f64::NAN)],
            ..s
        };
        assert!(line_plot(&path, &spec, &[empty]).is_err());
    }
}
