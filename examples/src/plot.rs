//! PNG line charts of training curves, drawn with nothing but the `png` encoder.
//!
//! A [`Chart`] (or the [`line_chart`] shortcut) renders one panel: white background, light grid
//! lines at "nice" ticks (1, 2 or 5 × 10^k), tick labels (`200k`, `1.2M`, `0.05`, `3e-4`), axis
//! titles, a chart title, several [`Series`] in distinct colours ([`PALETTE`], Tableau 10) with
//! anti-aliased lines, and a legend placed in the emptiest corner of the plot. With smoothing, each
//! series is drawn as a centred moving average over the raw curve, which stays visible behind it
//! as a faint line, as TensorBoard does. A [`Figure`] lays several panels out in a grid, and
//! [`figure_from_csv`] builds a whole figure (the paper's Fig. 3 or Fig. 5) from the CSV logs the
//! study binaries write ([`crate::CSV_HEADER`]).
//!
//! [`Image`] also has the primitives for top-down snapshots (the paper's Fig. 4 and Fig. 6):
//! anti-aliased lines and polylines, filled polygons (a car's rotated rectangle), discs,
//! rectangles and text.
//!
//! Text uses an embedded 5×7 bitmap font (with two descender rows), drawn at twice its size.
//! Points with a non-finite coordinate are skipped and break the line there; a chart with no
//! drawable point says "no data" instead of failing.
//!
//! ```no_run
//! # fn main() -> Result<(), av_examples::plot::PlotError> {
//! use av_examples::plot::{Figure, Series, line_chart};
//!
//! let reward = Series::new("single-agent", (0..200).map(|i| (i as f64 * 5e3, (i as f64 / 40.0).tanh())).collect());
//! let chart = line_chart("Cumulative reward", "steps", "reward", &[reward], Some(9));
//! let mut figure = Figure::new(3).with_title("Intersection training");
//! figure.push(chart);
//! figure.save_png(std::path::Path::new("fig3.png"))?;
//! # Ok(())
//! # }
//! ```

use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter};
use std::path::{Path, PathBuf};

/// An RGB colour, one byte per channel.
pub type Rgb = [u8; 3];

/// Series colours in order (Tableau 10, matplotlib's default cycle).
pub const PALETTE: [Rgb; 10] = [
    [0x1f, 0x77, 0xb4],
    [0xff, 0x7f, 0x0e],
    [0x2c, 0xa0, 0x2c],
    [0xd6, 0x27, 0x28],
    [0x94, 0x67, 0xbd],
    [0x8c, 0x56, 0x4b],
    [0xe3, 0x77, 0xc2],
    [0x7f, 0x7f, 0x7f],
    [0xbc, 0xbd, 0x22],
    [0x17, 0xbe, 0xcf],
];

const WHITE: Rgb = [255, 255, 255];
const TEXT: Rgb = [0x33, 0x33, 0x33];
const TICK_TEXT: Rgb = [0x55, 0x55, 0x55];
const AXIS: Rgb = [0x66, 0x66, 0x66];
const GRID: Rgb = [0xe6, 0xe6, 0xe6];
const LEGEND_BORDER: Rgb = [0xcc, 0xcc, 0xcc];

/// Default size of one chart, pixels.
pub const CHART_WIDTH: u32 = 640;
/// Default size of one chart, pixels.
pub const CHART_HEIGHT: u32 = 420;

/// Errors of reading logs and writing images.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlotError {
    /// A CSV file could not be opened or read.
    #[error("cannot read {}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A CSV file has no header line.
    #[error("{}: empty file (no CSV header)", path.display())]
    EmptyCsv {
        /// The file.
        path: PathBuf,
    },
    /// A requested column is not in a CSV file's header.
    #[error("{}: no column `{column}` (columns: {header})", path.display())]
    MissingColumn {
        /// The file.
        path: PathBuf,
        /// The column asked for.
        column: String,
        /// The file's header line.
        header: String,
    },
    /// A non-empty cell is not a number.
    #[error("{}:{line}: column `{column}` holds `{text}`, not a number", path.display())]
    NotANumber {
        /// The file.
        path: PathBuf,
        /// Line number, from 1 (the header).
        line: usize,
        /// The column.
        column: String,
        /// The cell.
        text: String,
    },
    /// [`figure_from_csv`] was given no file or no column.
    #[error("nothing to plot: no CSV file or no column given")]
    NothingToPlot,
    /// The PNG file could not be created or written.
    #[error("cannot write {}: {source}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// PNG encoding failed.
    #[error("cannot encode {}: {source}", path.display())]
    Encode {
        /// The file.
        path: PathBuf,
        /// The encoder's error.
        source: png::EncodingError,
    },
}

/// An RGB raster, rows top to bottom, 3 bytes per pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    width: u32,
    height: u32,
    pixels: Vec<u8>,
}

impl Image {
    /// A white image (sizes of 0 are raised to 1).
    pub fn new(width: u32, height: u32) -> Self {
        let (width, height) = (width.max(1), height.max(1));
        Self {
            width,
            height,
            pixels: vec![255; width as usize * height as usize * 3],
        }
    }

    /// Width, pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height, pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The RGB bytes, row-major from the top-left corner.
    pub fn pixels(&self) -> &[u8] {
        &self.pixels
    }

    /// The colour at column `x`, row `y`, if inside the image.
    pub fn pixel(&self, x: u32, y: u32) -> Option<Rgb> {
        (x < self.width && y < self.height).then(|| {
            let i = (y as usize * self.width as usize + x as usize) * 3;
            [self.pixels[i], self.pixels[i + 1], self.pixels[i + 2]]
        })
    }

    /// Copies `other` with its top-left corner at (`x`, `y`), clipped to this image.
    pub fn blit(&mut self, other: &Image, x: i64, y: i64) {
        for oy in 0..other.height as i64 {
            for ox in 0..other.width as i64 {
                let (tx, ty) = (x + ox, y + oy);
                if let Some(c) = other.pixel(ox as u32, oy as u32) {
                    self.set_pixel(tx, ty, c);
                }
            }
        }
    }

    /// Writes the image as an 8-bit RGB PNG.
    pub fn save_png(&self, path: &Path) -> Result<(), PlotError> {
        let file = File::create(path).map_err(|source| PlotError::Write {
            path: path.to_path_buf(),
            source,
        })?;
        let encode_error = |source| PlotError::Encode {
            path: path.to_path_buf(),
            source,
        };
        let mut encoder = png::Encoder::new(BufWriter::new(file), self.width, self.height);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().map_err(encode_error)?;
        writer
            .write_image_data(&self.pixels)
            .map_err(encode_error)?;
        writer.finish().map_err(encode_error)
    }

    fn index(&self, x: i64, y: i64) -> Option<usize> {
        (x >= 0 && y >= 0 && x < i64::from(self.width) && y < i64::from(self.height))
            .then(|| (y as usize * self.width as usize + x as usize) * 3)
    }

    /// Sets the pixel at column `x`, row `y` (ignored outside the image).
    pub fn set_pixel(&mut self, x: i64, y: i64, c: Rgb) {
        if let Some(i) = self.index(x, y) {
            self.pixels[i..i + 3].copy_from_slice(&c);
        }
    }

    /// Mixes `c` over the pixel with opacity `alpha`, clamped to [0, 1] (NaN: no change).
    pub fn blend_pixel(&mut self, x: i64, y: i64, c: Rgb, alpha: f32) {
        let alpha = if alpha.is_nan() {
            0.0
        } else {
            alpha.clamp(0.0, 1.0)
        };
        if let Some(i) = self.index(x, y) {
            for (k, &channel) in c.iter().enumerate() {
                let old = f32::from(self.pixels[i + k]);
                self.pixels[i + k] = (old + (f32::from(channel) - old) * alpha).round() as u8;
            }
        }
    }

    /// Fills the `w` × `h` rectangle whose top-left pixel is (`x`, `y`), clipped to the image.
    pub fn fill_rect(&mut self, x: i64, y: i64, w: i64, h: i64, c: Rgb) {
        let (x0, y0) = (x.max(0), y.max(0));
        let x1 = x.saturating_add(w).min(i64::from(self.width));
        let y1 = y.saturating_add(h).min(i64::from(self.height));
        for yy in y0..y1 {
            for xx in x0..x1 {
                self.set_pixel(xx, yy, c);
            }
        }
    }

    /// Draws the one-pixel outline of the rectangle [`fill_rect`](Self::fill_rect) would fill.
    pub fn stroke_rect(&mut self, x: i64, y: i64, w: i64, h: i64, c: Rgb) {
        if w <= 0 || h <= 0 {
            return;
        }
        self.fill_rect(x, y, w, 1, c);
        self.fill_rect(x, y + h - 1, w, 1, c);
        self.fill_rect(x, y, 1, h, c);
        self.fill_rect(x + w - 1, y, 1, h, c);
    }

    /// Draws an anti-aliased line from `a` to `b` (pixel coordinates; pixel (i, j) covers
    /// [i, i + 1) × [j, j + 1)) `width` pixels wide with round ends. Non-finite input draws nothing.
    pub fn draw_line(&mut self, a: (f64, f64), b: (f64, f64), width: f64, c: Rgb) {
        if [a.0, a.1, b.0, b.1].iter().all(|v| v.is_finite()) {
            self.draw_polyline(&[a, b], width, c);
        }
    }

    /// Draws an anti-aliased polyline `width` pixels wide; joints are not blended twice, and a
    /// non-finite point breaks the line.
    pub fn draw_polyline(&mut self, points: &[(f64, f64)], width: f64, c: Rgb) {
        let finite = |p: &(f64, f64)| p.0.is_finite() && p.1.is_finite();
        if !(width.is_finite() && width > 0.0 && points.iter().any(finite)) {
            return;
        }
        let half = width / 2.0;
        let reach = half + 2.0;
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for p in points.iter().filter(|p| finite(p)) {
            (x0, y0, x1, y1) = (x0.min(p.0), y0.min(p.1), x1.max(p.0), y1.max(p.1));
        }
        let clip = |v: f64, hi: u32| v.clamp(-1.0, f64::from(hi) + 1.0) as i64;
        let left = clip(x0 - reach, self.width);
        let top = clip(y0 - reach, self.height);
        let mut mask = Mask::with_bounds(
            left,
            top,
            clip(x1 + reach, self.width) - left + 1,
            clip(y1 + reach, self.height) - top + 1,
        );
        let mut previous: Option<(f64, f64)> = None;
        for (i, p) in points.iter().enumerate() {
            if !finite(p) {
                previous = None;
                continue;
            }
            match previous {
                Some(q) => mask.segment(q, *p, half),
                None if !points.get(i + 1).is_some_and(finite) => mask.segment(*p, *p, half),
                None => {}
            }
            previous = Some(*p);
        }
        mask.composite(self, c);
    }

    /// Fills a polygon (vertices in pixel coordinates, either winding, even-odd rule) with
    /// anti-aliased edges from 4 × 4 samples per pixel. Fewer than 3 finite vertices: nothing.
    pub fn fill_polygon(&mut self, vertices: &[(f64, f64)], c: Rgb) {
        if vertices.len() < 3
            || vertices
                .iter()
                .any(|p| !(p.0.is_finite() && p.1.is_finite()))
        {
            return;
        }
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for p in vertices {
            (x0, y0, x1, y1) = (x0.min(p.0), y0.min(p.1), x1.max(p.0), y1.max(p.1));
        }
        let px0 = (x0.floor().max(0.0)) as i64;
        let py0 = (y0.floor().max(0.0)) as i64;
        let px1 = (x1.ceil().min(f64::from(self.width))) as i64;
        let py1 = (y1.ceil().min(f64::from(self.height))) as i64;
        let inside = |x: f64, y: f64| {
            let mut odd = false;
            let mut j = vertices.len() - 1;
            for (i, &(xi, yi)) in vertices.iter().enumerate() {
                let (xj, yj) = vertices[j];
                if (yi > y) != (yj > y) && x < xi + (y - yi) / (yj - yi) * (xj - xi) {
                    odd = !odd;
                }
                j = i;
            }
            odd
        };
        for py in py0..py1 {
            for px in px0..px1 {
                let mut hits = 0_u8;
                for sy in 0..4 {
                    for sx in 0..4 {
                        let x = px as f64 + (f64::from(sx) + 0.5) / 4.0;
                        let y = py as f64 + (f64::from(sy) + 0.5) / 4.0;
                        hits += u8::from(inside(x, y));
                    }
                }
                if hits > 0 {
                    self.blend_pixel(px, py, c, f32::from(hits) / 16.0);
                }
            }
        }
    }

    /// Fills an anti-aliased disc of `radius` pixels around `center`.
    pub fn fill_circle(&mut self, center: (f64, f64), radius: f64, c: Rgb) {
        if radius.is_finite() && radius > 0.0 {
            self.draw_polyline(&[center], 2.0 * radius, c);
        }
    }

    /// Draws `text` in the embedded 5×7 font magnified `scale` times (at least 1), the top-left
    /// corner of its capital-height box at (`x`, `y`); descenders go 2 × `scale` pixels lower.
    /// Characters outside printable ASCII are drawn as `?`.
    pub fn draw_text(&mut self, x: i64, y: i64, text: &str, scale: u32, c: Rgb) {
        draw_text(self, x, y, text, i64::from(scale.clamp(1, 64)), c);
    }
}

/// Width in pixels of `text` drawn by [`Image::draw_text`] at `scale`.
pub fn text_width(text: &str, scale: u32) -> i64 {
    font_text_width(text, i64::from(scale.clamp(1, 64)))
}

/// One named curve of (x, y) points, drawn in order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Series {
    /// Legend text.
    pub name: String,
    /// The points; any point with a non-finite coordinate is skipped and breaks the line.
    pub points: Vec<(f64, f64)>,
}

impl Series {
    /// A series from a name and its points.
    pub fn new(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            points,
        }
    }
}

/// One line-chart panel; build with [`Chart::new`] and the setters, then [`render`](Self::render).
#[derive(Debug, Clone)]
pub struct Chart<'a> {
    title: &'a str,
    x_label: &'a str,
    y_label: &'a str,
    series: &'a [Series],
    smoothing: Option<usize>,
    width: u32,
    height: u32,
}

/// Renders one chart of [`CHART_WIDTH`] × [`CHART_HEIGHT`] pixels; see [`Chart`]. Empty labels
/// are left out; `smoothing: Some(window)` with `window > 1` draws the centred moving average of
/// each series over its faint raw curve.
pub fn line_chart(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    smoothing: Option<usize>,
) -> Image {
    Chart::new(title, series)
        .x_label(x_label)
        .y_label(y_label)
        .smoothing(smoothing)
        .render()
}

/// Text is drawn at this multiple of the 5×7 font.
const TEXT_SCALE: i64 = 2;
/// Title text scale of a [`Figure`].
const FIGURE_TITLE_SCALE: i64 = 3;

/// The plot area of a chart and the mapping from data to pixel coordinates.
#[derive(Debug, Clone, Copy)]
struct Frame {
    left: i64,
    top: i64,
    width: i64,
    height: i64,
    x_range: (f64, f64),
    y_range: (f64, f64),
}

impl Frame {
    fn px(&self, x: f64) -> f64 {
        let (lo, hi) = self.x_range;
        self.left as f64 + (x - lo) / (hi - lo) * self.width as f64
    }

    fn py(&self, y: f64) -> f64 {
        let (lo, hi) = self.y_range;
        (self.top + self.height) as f64 - (y - lo) / (hi - lo) * self.height as f64
    }
}

impl<'a> Chart<'a> {
    /// A chart of `series` titled `title` (empty for none), [`CHART_WIDTH`] × [`CHART_HEIGHT`],
    /// without axis titles or smoothing.
    pub fn new(title: &'a str, series: &'a [Series]) -> Self {
        Self {
            title,
            x_label: "",
            y_label: "",
            series,
            smoothing: None,
            width: CHART_WIDTH,
            height: CHART_HEIGHT,
        }
    }

    /// The x-axis title (empty for none).
    pub fn x_label(mut self, label: &'a str) -> Self {
        self.x_label = label;
        self
    }

    /// The y-axis title, drawn upwards along the axis (empty for none).
    pub fn y_label(mut self, label: &'a str) -> Self {
        self.y_label = label;
        self
    }

    /// The moving-average window in points (`None`, 0 or 1: no smoothing).
    pub fn smoothing(mut self, window: Option<usize>) -> Self {
        self.smoothing = window;
        self
    }

    /// The image size in pixels, raised to at least 240 × 180.
    pub fn size(mut self, width: u32, height: u32) -> Self {
        self.width = width;
        self.height = height;
        self
    }

    /// Draws the chart.
    pub fn render(&self) -> Image {
        let width = self.width.clamp(240, 16_384);
        let height = self.height.clamp(180, 16_384);
        let mut image = Image::new(width, height);
        let (w, h) = (i64::from(width), i64::from(height));
        let s = TEXT_SCALE;
        let glyph_h = GLYPH_CAP_ROWS * s;

        let bounds = data_bounds(self.series);
        let has_data = bounds.is_some();
        let ((x_lo, x_hi), (y_lo, y_hi)) = bounds.unwrap_or(((0.0, 1.0), (0.0, 1.0)));
        // Training curves start near step 0: anchor the axis there rather than at the first log.
        let x_lo = if x_lo > 0.0 && x_lo < 0.1 * (x_hi - x_lo) {
            0.0
        } else {
            x_lo
        };
        let x_range = widen(x_lo, x_hi, 0.0);
        let y_range = widen(y_lo, y_hi, 0.06);
        // As many ticks as fit without labels touching: y labels need a text line each, x
        // labels their width (estimated against the widest plot area the margins allow).
        let y_room = (h - 120).max(40);
        let (y_ticks, y_labels) = fitted_ticks(y_range, 8, |labels| {
            y_room / (labels.len().max(2) as i64 - 1) >= glyph_h + 12
        });
        let x_room = (w - 140).max(60);
        let (x_ticks, x_labels) = fitted_ticks(x_range, 8, |labels| {
            let widest = labels
                .iter()
                .map(|l| font_text_width(l, s))
                .max()
                .unwrap_or(0);
            x_room / (labels.len().max(2) as i64 - 1) >= widest + 6 * s
        });

        let y_label_room = if self.y_label.is_empty() {
            0
        } else {
            glyph_h + 14
        };
        let widest_y = y_labels
            .iter()
            .map(|l| font_text_width(l, s))
            .max()
            .unwrap_or(0);
        let left = 14 + y_label_room + widest_y + 10;
        let top = if self.title.is_empty() {
            20
        } else {
            16 + glyph_h + 20
        };
        let x_label_room = if self.x_label.is_empty() {
            0
        } else {
            glyph_h + 14
        };
        let bottom = 10 + glyph_h + x_label_room + 16;
        let last_x_half = x_labels.last().map_or(0, |l| font_text_width(l, s) / 2);
        let right = (last_x_half + 10).max(24);
        let frame = Frame {
            left,
            top,
            width: (w - left - right).max(10),
            height: (h - top - bottom).max(10),
            x_range,
            y_range,
        };
        let plot_bottom = frame.top + frame.height;
        let plot_right = frame.left + frame.width;

        // Grid, then axes on top of it.
        for &v in &y_ticks {
            let y = frame.py(v).round() as i64;
            if y >= frame.top && y <= plot_bottom {
                image.fill_rect(frame.left, y, frame.width, 1, GRID);
            }
        }
        for &v in &x_ticks {
            let x = frame.px(v).round() as i64;
            if x >= frame.left && x <= plot_right {
                image.fill_rect(x, frame.top, 1, frame.height, GRID);
            }
        }
        image.fill_rect(frame.left, frame.top, 1, frame.height + 1, AXIS);
        image.fill_rect(frame.left, plot_bottom, frame.width + 1, 1, AXIS);
        for (&v, label) in y_ticks.iter().zip(&y_labels) {
            let y = frame.py(v).round() as i64;
            if y < frame.top || y > plot_bottom {
                continue;
            }
            image.fill_rect(frame.left - 5, y, 5, 1, AXIS);
            let lw = font_text_width(label, s);
            draw_text(
                &mut image,
                frame.left - 9 - lw,
                y - glyph_h / 2,
                label,
                s,
                TICK_TEXT,
            );
        }
        for (&v, label) in x_ticks.iter().zip(&x_labels) {
            let x = frame.px(v).round() as i64;
            if x < frame.left || x > plot_right {
                continue;
            }
            image.fill_rect(x, plot_bottom + 1, 1, 5, AXIS);
            let lw = font_text_width(label, s);
            draw_text(
                &mut image,
                x - lw / 2,
                plot_bottom + 10,
                label,
                s,
                TICK_TEXT,
            );
        }

        if has_data {
            self.draw_series(&mut image, &frame);
        } else {
            let msg = "no data";
            draw_text(
                &mut image,
                frame.left + (frame.width - font_text_width(msg, s)) / 2,
                frame.top + (frame.height - glyph_h) / 2,
                msg,
                s,
                [0x99, 0x99, 0x99],
            );
        }
        if has_data {
            self.draw_legend(&mut image, &frame);
        }

        if !self.title.is_empty() {
            let tw = font_text_width(self.title, s);
            let x = (frame.left + (frame.width - tw) / 2).max(4);
            draw_text_bold(&mut image, x, 16, self.title, s, TEXT);
        }
        if !self.x_label.is_empty() {
            let tw = font_text_width(self.x_label, s);
            let x = frame.left + (frame.width - tw) / 2;
            draw_text(
                &mut image,
                x,
                plot_bottom + 10 + glyph_h + 12,
                self.x_label,
                s,
                TEXT,
            );
        }
        if !self.y_label.is_empty() {
            let tw = font_text_width(self.y_label, s);
            let y_bottom = frame.top + (frame.height + tw) / 2;
            draw_text_up(&mut image, 14, y_bottom, self.y_label, s, TEXT);
        }
        image
    }

    fn draw_series(&self, image: &mut Image, frame: &Frame) {
        let window = self.smoothing.unwrap_or(0);
        let smoothed = window > 1;
        let mut mask = Mask::new(frame);
        if smoothed {
            for (k, series) in self.series.iter().enumerate() {
                let color = faint(PALETTE[k % PALETTE.len()]);
                mask.clear();
                stroke_polyline(&mut mask, frame, &series.points, 0.7);
                mask.composite(image, color);
            }
        }
        for (k, series) in self.series.iter().enumerate() {
            let color = PALETTE[k % PALETTE.len()];
            mask.clear();
            if smoothed {
                let points = moving_average(&series.points, window);
                stroke_polyline(&mut mask, frame, &points, 1.25);
            } else {
                stroke_polyline(&mut mask, frame, &series.points, 1.1);
            }
            mask.composite(image, color);
        }
    }

    fn draw_legend(&self, image: &mut Image, frame: &Frame) {
        let named: Vec<(usize, &Series)> = self
            .series
            .iter()
            .enumerate()
            .filter(|(_, s)| !s.name.is_empty())
            .collect();
        if named.is_empty() {
            return;
        }
        let s = TEXT_SCALE;
        let row = GLYPH_CAP_ROWS * s + 8;
        let swatch = 26;
        let pad = 10;
        let widest = named
            .iter()
            .map(|(_, series)| font_text_width(&series.name, s))
            .max()
            .unwrap_or(0);
        let lw = pad + swatch + 8 + widest + pad;
        let lh = pad + row * named.len() as i64 - 8 + pad;
        if lw > frame.width - 8 || lh > frame.height - 8 {
            return;
        }
        let inset = 10;
        let (l, t) = (frame.left + inset, frame.top + inset);
        let (r, b) = (
            frame.left + frame.width - inset - lw,
            frame.top + frame.height - inset - lh,
        );
        // Preference order when corners are equally empty: top right, top left, bottom right,
        // bottom left.
        let corners = [(r, t), (l, t), (r, b), (l, b)];
        let (x, y) = corners
            .into_iter()
            .min_by_key(|&(x, y)| ink_in(image, x, y, lw, lh))
            .unwrap_or((r, t));
        for yy in y..y + lh {
            for xx in x..x + lw {
                image.blend_pixel(xx, yy, WHITE, 0.9);
            }
        }
        image.stroke_rect(x, y, lw, lh, LEGEND_BORDER);
        for (i, (k, series)) in named.iter().enumerate() {
            let ty = y + pad + row * i as i64;
            let color = PALETTE[k % PALETTE.len()];
            image.fill_rect(x + pad, ty + GLYPH_CAP_ROWS * s / 2 - 1, swatch, 3, color);
            draw_text(image, x + pad + swatch + 8, ty, &series.name, s, TEXT);
        }
    }
}

/// Pixels of a rectangle that are drawn on: neither white nor grid grey.
fn ink_in(image: &Image, x: i64, y: i64, w: i64, h: i64) -> usize {
    let mut count = 0;
    for yy in y..y + h {
        for xx in x..x + w {
            if let Some(i) = image.index(xx, yy) {
                let p = &image.pixels[i..i + 3];
                let (lo, hi) = (p.iter().min().copied(), p.iter().max().copied());
                if let (Some(lo), Some(hi)) = (lo, hi)
                    && (lo < 215 || hi - lo > 25)
                {
                    count += 1;
                }
            }
        }
    }
    count
}

/// The colour a faint raw curve is drawn in: 30 % of `c` over white.
fn faint(c: Rgb) -> Rgb {
    c.map(|v| (f32::from(v) * 0.3 + 255.0 * 0.7).round() as u8)
}

/// Line coverage over the plot area, so that joints of a polyline are not blended twice.
struct Mask {
    left: i64,
    top: i64,
    width: i64,
    height: i64,
    coverage: Vec<f32>,
}

impl Mask {
    fn new(frame: &Frame) -> Self {
        // One pixel beyond the plot area on each side, so that lines along an edge keep their
        // full width.
        Self::with_bounds(
            frame.left - 1,
            frame.top - 1,
            frame.width + 3,
            frame.height + 3,
        )
    }

    fn with_bounds(left: i64, top: i64, width: i64, height: i64) -> Self {
        let (width, height) = (width.max(1), height.max(1));
        Self {
            left,
            top,
            width,
            height,
            coverage: vec![0.0; (width * height) as usize],
        }
    }

    fn clear(&mut self) {
        self.coverage.fill(0.0);
    }

    /// Strokes segment a-b with a line of half-width `half`, pixel coverage from the distance of
    /// each pixel centre to the segment.
    fn segment(&mut self, a: (f64, f64), b: (f64, f64), half: f64) {
        let reach = half + 1.0;
        let x0 = ((a.0.min(b.0) - reach).floor() as i64).max(self.left);
        let x1 = ((a.0.max(b.0) + reach).ceil() as i64).min(self.left + self.width - 1);
        let y0 = ((a.1.min(b.1) - reach).floor() as i64).max(self.top);
        let y1 = ((a.1.max(b.1) + reach).ceil() as i64).min(self.top + self.height - 1);
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let len2 = dx * dx + dy * dy;
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (cx, cy) = (x as f64 + 0.5, y as f64 + 0.5);
                let t = if len2 > 0.0 {
                    (((cx - a.0) * dx + (cy - a.1) * dy) / len2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let (ex, ey) = (a.0 + t * dx - cx, a.1 + t * dy - cy);
                let distance = (ex * ex + ey * ey).sqrt();
                let cover = (half + 0.5 - distance).clamp(0.0, 1.0) as f32;
                if cover > 0.0 {
                    let i = ((y - self.top) * self.width + (x - self.left)) as usize;
                    if cover > self.coverage[i] {
                        self.coverage[i] = cover;
                    }
                }
            }
        }
    }

    fn composite(&self, image: &mut Image, color: Rgb) {
        for row in 0..self.height {
            for col in 0..self.width {
                let cover = self.coverage[(row * self.width + col) as usize];
                if cover > 0.0 {
                    image.blend_pixel(self.left + col, self.top + row, color, cover);
                }
            }
        }
    }
}

/// Strokes the finite runs of `points`; a lone finite point between gaps becomes a dot.
fn stroke_polyline(mask: &mut Mask, frame: &Frame, points: &[(f64, f64)], half: f64) {
    let mut previous: Option<(f64, f64)> = None;
    for (i, &(x, y)) in points.iter().enumerate() {
        if !(x.is_finite() && y.is_finite()) {
            previous = None;
            continue;
        }
        let p = (frame.px(x), frame.py(y));
        match previous {
            Some(q) => mask.segment(q, p, half),
            None => {
                let next_finite = points
                    .get(i + 1)
                    .is_some_and(|&(nx, ny)| nx.is_finite() && ny.is_finite());
                if !next_finite {
                    mask.segment(p, p, half + 0.8);
                }
            }
        }
        previous = Some(p);
    }
}

/// Centred moving average of `window` points (shrinking at the ends) over each finite run of
/// `points`; non-finite points are kept as gaps.
pub fn moving_average(points: &[(f64, f64)], window: usize) -> Vec<(f64, f64)> {
    if window <= 1 {
        return points.to_vec();
    }
    let mut out = points.to_vec();
    let finite = |&(x, y): &(f64, f64)| x.is_finite() && y.is_finite();
    let mut start = 0;
    while start < points.len() {
        if !finite(&points[start]) {
            start += 1;
            continue;
        }
        let end = (start..points.len())
            .find(|&i| !finite(&points[i]))
            .unwrap_or(points.len());
        let run = &points[start..end];
        let mut prefix = Vec::with_capacity(run.len() + 1);
        prefix.push(0.0);
        for &(_, y) in run {
            prefix.push(prefix[prefix.len() - 1] + y);
        }
        let before = (window - 1) / 2;
        let after = window - 1 - before;
        for (i, slot) in out[start..end].iter_mut().enumerate() {
            let lo = i.saturating_sub(before);
            let hi = (i + after + 1).min(run.len());
            slot.1 = (prefix[hi] - prefix[lo]) / (hi - lo) as f64;
        }
        start = end;
    }
    out
}

/// The x and y extent of all finite points, if any.
fn data_bounds(series: &[Series]) -> Option<((f64, f64), (f64, f64))> {
    let mut bounds: Option<((f64, f64), (f64, f64))> = None;
    for &(x, y) in series.iter().flat_map(|s| &s.points) {
        if !(x.is_finite() && y.is_finite()) {
            continue;
        }
        bounds = Some(match bounds {
            None => ((x, x), (y, y)),
            Some(((xl, xh), (yl, yh))) => ((xl.min(x), xh.max(x)), (yl.min(y), yh.max(y))),
        });
    }
    bounds
}

/// `[lo, hi]` padded by `margin` × its span on each side; a single value is widened to a
/// visible range. Extremes are clamped so that the span stays finite.
fn widen(lo: f64, hi: f64, margin: f64) -> (f64, f64) {
    let (lo, hi) = (lo.clamp(-1e300, 1e300), hi.clamp(-1e300, 1e300));
    let span = hi - lo;
    if span <= f64::EPSILON * lo.abs().max(hi.abs()).max(1e-300) {
        let pad = (lo.abs() * 0.1)
            .max(1e-9)
            .max(if lo == 0.0 { 1.0 } else { 0.0 });
        return (lo - pad, hi + pad);
    }
    (lo - span * margin, hi + span * margin)
}

/// Ticks at multiples of 1, 2 or 5 × 10^k inside `[lo, hi]`, about `target` of them.
pub fn nice_ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo {
        return Vec::new();
    }
    let raw = (hi - lo) / target.max(1) as f64;
    let magnitude = 10_f64.powf(raw.log10().floor());
    let normalised = raw / magnitude;
    let step = magnitude
        * if normalised < 1.5 {
            1.0
        } else if normalised < 3.0 {
            2.0
        } else if normalised < 7.0 {
            5.0
        } else {
            10.0
        };
    if !(step.is_finite() && step > 0.0) {
        return vec![lo, hi];
    }
    let first = (lo / step - 1e-9).ceil() as i64;
    let last = (hi / step + 1e-9).floor() as i64;
    (first..=last)
        .take(64)
        .map(|i| {
            let v = i as f64 * step;
            if v == 0.0 { 0.0 } else { v }
        })
        .collect()
}

/// Nice ticks over `range` and their labels: the most ticks (up to `most`) whose labels `fit`.
fn fitted_ticks(
    range: (f64, f64),
    most: usize,
    fit: impl Fn(&[String]) -> bool,
) -> (Vec<f64>, Vec<String>) {
    let mut fallback = None;
    for target in (2..=most).rev() {
        let ticks = nice_ticks(range.0, range.1, target);
        let step = tick_step(&ticks);
        let labels: Vec<String> = ticks.iter().map(|&v| tick_label(v, step)).collect();
        if fit(&labels) {
            return (ticks, labels);
        }
        fallback = Some((ticks, labels));
    }
    fallback.unwrap_or_default()
}

fn tick_step(ticks: &[f64]) -> f64 {
    match ticks {
        [a, b, ..] => b - a,
        _ => 1.0,
    }
}

/// A tick label with just enough digits for ticks `step` apart: `200k`, `1.2M`, `0.05`, `3e-4`.
pub fn tick_label(value: f64, step: f64) -> String {
    if value == 0.0 {
        return "0".to_owned();
    }
    let decimals_for = |step: f64| (-(step.log10() + 1e-9).floor()).max(0.0) as usize;
    let trim = |s: String| {
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_owned()
        } else {
            s
        }
    };
    let magnitude = value.abs();
    for (unit, suffix) in [(1e9, "G"), (1e6, "M"), (1e3, "k")] {
        if magnitude >= unit && step >= unit / 1000.0 {
            let d = decimals_for(step / unit).min(6);
            return format!("{}{suffix}", trim(format!("{:.*}", d, value / unit)));
        }
    }
    if step < 1e-3 {
        // Each value with its own exponent (5e-4, 1e-3, 1.5e-3), digits enough for the step.
        let exponent = magnitude.log10().floor();
        let decimals = (exponent - (step.log10() + 1e-9).floor()).clamp(0.0, 6.0) as usize;
        let mantissa = value / 10_f64.powf(exponent);
        return format!("{}e{exponent}", trim(format!("{mantissa:.decimals$}")));
    }
    trim(format!("{:.*}", decimals_for(step).min(12), value))
}

/// A grid of charts with an optional title above them.
#[derive(Debug, Clone, Default)]
pub struct Figure {
    title: Option<String>,
    columns: usize,
    charts: Vec<Image>,
}

impl Figure {
    /// An empty figure laying charts out `columns` per row (at least 1).
    pub fn new(columns: usize) -> Self {
        Self {
            title: None,
            columns: columns.max(1),
            charts: Vec::new(),
        }
    }

    /// Sets the title drawn above the grid.
    pub fn with_title(mut self, title: impl Into<String>) -> Self {
        self.title = Some(title.into());
        self
    }

    /// Appends a chart (filled row by row).
    pub fn push(&mut self, chart: Image) {
        self.charts.push(chart);
    }

    /// The charts so far.
    pub fn charts(&self) -> &[Image] {
        &self.charts
    }

    /// Draws the grid: every cell as large as the largest chart, charts centred in their cells.
    pub fn render(&self) -> Image {
        let columns = self.columns.min(self.charts.len()).max(1) as i64;
        let rows = ((self.charts.len() as i64 + columns - 1) / columns).max(1);
        let cell_w = self
            .charts
            .iter()
            .map(|c| i64::from(c.width))
            .max()
            .unwrap_or(320);
        let cell_h = self
            .charts
            .iter()
            .map(|c| i64::from(c.height))
            .max()
            .unwrap_or(120);
        let title_h = match &self.title {
            Some(t) if !t.is_empty() => GLYPH_CAP_ROWS * FIGURE_TITLE_SCALE + 32,
            _ => 0,
        };
        let gap = 8;
        let width = columns * cell_w + (columns + 1) * gap;
        let height = title_h + rows * cell_h + (rows + 1) * gap;
        let mut image = Image::new(
            u32::try_from(width).unwrap_or(u32::MAX),
            u32::try_from(height).unwrap_or(u32::MAX),
        );
        if let Some(title) = self.title.as_deref().filter(|t| !t.is_empty()) {
            let tw = font_text_width(title, FIGURE_TITLE_SCALE);
            draw_text_bold(
                &mut image,
                ((width - tw) / 2).max(4),
                18,
                title,
                FIGURE_TITLE_SCALE,
                TEXT,
            );
        }
        if self.charts.is_empty() {
            let msg = "no charts";
            draw_text(
                &mut image,
                (width - font_text_width(msg, TEXT_SCALE)) / 2,
                title_h + (height - title_h) / 2 - GLYPH_CAP_ROWS,
                msg,
                TEXT_SCALE,
                [0x99, 0x99, 0x99],
            );
        }
        for (i, chart) in self.charts.iter().enumerate() {
            let (row, col) = (i as i64 / columns, i as i64 % columns);
            let x = gap + col * (cell_w + gap) + (cell_w - i64::from(chart.width)) / 2;
            let y = title_h + gap + row * (cell_h + gap) + (cell_h - i64::from(chart.height)) / 2;
            image.blit(chart, x, y);
        }
        image
    }

    /// Renders and writes the figure as a PNG.
    pub fn save_png(&self, path: &Path) -> Result<(), PlotError> {
        self.render().save_png(path)
    }
}

/// Reads `(x, y)` points from a CSV log: one list per column of `y_columns`, x from `x_column`.
///
/// The first line is the header; cells are comma-separated, an empty cell (an optional signal
/// that was off, such as `gail_reward`) is a missing value and that row is skipped for that
/// column. When x goes back (a run resumed from an earlier checkpoint appends its rows), the
/// points at or after the new x are dropped, as TensorBoard does on a restart. Short rows (a
/// line cut off by a crash) have their missing cells treated as empty.
pub fn csv_series(
    path: &Path,
    x_column: &str,
    y_columns: &[&str],
) -> Result<Vec<Vec<(f64, f64)>>, PlotError> {
    let read_error = |source| PlotError::Read {
        path: path.to_path_buf(),
        source,
    };
    let file = File::open(path).map_err(read_error)?;
    let mut lines = BufReader::new(file).lines();
    let header = match lines.next() {
        Some(line) => line.map_err(read_error)?,
        None => {
            return Err(PlotError::EmptyCsv {
                path: path.to_path_buf(),
            });
        }
    };
    let header = header.trim_end_matches('\r').to_owned();
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let find = |column: &str| {
        names
            .iter()
            .position(|n| *n == column)
            .ok_or_else(|| PlotError::MissingColumn {
                path: path.to_path_buf(),
                column: column.to_owned(),
                header: header.clone(),
            })
    };
    let x_index = find(x_column)?;
    let y_indices = y_columns
        .iter()
        .map(|c| find(c))
        .collect::<Result<Vec<_>, _>>()?;
    let mut out = vec![Vec::new(); y_columns.len()];
    let mut previous_x = f64::NEG_INFINITY;
    for (n, line) in lines.enumerate() {
        let line = line.map_err(read_error)?;
        let line = line.trim_end_matches('\r');
        if line.trim().is_empty() {
            continue;
        }
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        let number = |index: usize, column: &str| -> Result<Option<f64>, PlotError> {
            match cells.get(index).copied() {
                None | Some("") => Ok(None),
                Some(text) => text
                    .parse::<f64>()
                    .map(Some)
                    .map_err(|_| PlotError::NotANumber {
                        path: path.to_path_buf(),
                        line: n + 2,
                        column: column.to_owned(),
                        text: text.to_owned(),
                    }),
            }
        };
        let Some(x) = number(x_index, x_column)?.filter(|x| x.is_finite()) else {
            continue;
        };
        if x <= previous_x {
            for points in &mut out {
                points.retain(|&(px, _)| px < x);
            }
        }
        previous_x = x;
        for ((points, &index), column) in out.iter_mut().zip(&y_indices).zip(y_columns) {
            if let Some(y) = number(index, column)?.filter(|y| y.is_finite()) {
                points.push((x, y));
            }
        }
    }
    Ok(out)
}

/// Smoothing window [`figure_from_csv`] uses for a series of `points` points: about 1/25 of the
/// curve, none below 20 points.
pub fn auto_smoothing(points: usize) -> Option<usize> {
    (points >= 20).then(|| (points / 25).clamp(3, 101) | 1)
}

/// Builds a figure from CSV logs and writes it as a PNG to `out`.
///
/// Each `(column, title)` of `columns` is one chart, in a grid of up to three per row; each
/// `(label, path)` of `csv_paths` is one series in every chart (for example the single- and
/// multi-agent runs, or the two racing cars), plotted against `x_column`. Curves are smoothed with
/// [`auto_smoothing`] over their faint raw values. Every column must be in every file's header
/// (the binaries all write [`crate::CSV_HEADER`]).
pub fn figure_from_csv(
    csv_paths: &[(&str, &Path)],
    columns: &[(&str, &str)],
    x_column: &str,
    out: &Path,
) -> Result<(), PlotError> {
    if csv_paths.is_empty() || columns.is_empty() {
        return Err(PlotError::NothingToPlot);
    }
    let y_columns: Vec<&str> = columns.iter().map(|(c, _)| *c).collect();
    let mut per_file = Vec::with_capacity(csv_paths.len());
    for (_, path) in csv_paths {
        per_file.push(csv_series(path, x_column, &y_columns)?);
    }
    let mut figure = Figure::new(columns.len().min(3));
    for (c, (_, title)) in columns.iter().enumerate() {
        let series: Vec<Series> = csv_paths
            .iter()
            .zip(&per_file)
            .map(|((label, _), data)| Series::new(*label, data[c].clone()))
            .collect();
        let longest = series.iter().map(|s| s.points.len()).max().unwrap_or(0);
        figure.push(
            Chart::new(title, &series)
                .x_label(x_column)
                .smoothing(auto_smoothing(longest))
                .size(560, 380)
                .render(),
        );
    }
    figure.save_png(out)
}

// ---------------------------------------------------------------------------------------------
// The bitmap font.

/// Glyph rows from the top: 7 rows of cap height, then 2 descender rows.
const GLYPH_ROWS: usize = 9;
const GLYPH_CAP_ROWS: i64 = 7;
const GLYPH_WIDTH: i64 = 5;
/// Horizontal advance per character, in font pixels (glyph plus one column of spacing).
const GLYPH_ADVANCE: i64 = 6;

/// ASCII 0x20..=0x7E, each glyph as up to 9 space-separated rows of 5 cells (`#` on, `.` off).
const FONT_SOURCE: [&str; 95] = [
    "",                                                      // ' '
    "..#.. ..#.. ..#.. ..#.. ..#.. ..... ..#..",             // !
    ".#.#. .#.#. .#.#.",                                     // "
    ".#.#. .#.#. ##### .#.#. ##### .#.#. .#.#.",             // #
    "..#.. .#### #.#.. .###. ..#.# ####. ..#..",             // $
    "##... ##..# ...#. ..#.. .#... #..## ...##",             // %
    ".##.. #..#. #.#.. .#... #.#.# #..#. .##.#",             // &
    "..#.. ..#.. .#...",                                     // '
    "...#. ..#.. .#... .#... .#... ..#.. ...#.",             // (
    ".#... ..#.. ...#. ...#. ...#. ..#.. .#...",             // )
    "..... ..#.. #.#.# .###. #.#.# ..#.. .....",             // *
    "..... ..#.. ..#.. ##### ..#.. ..#.. .....",             // +
    "..... ..... ..... ..... ..... .##.. ..#.. .#...",       // ,
    "..... ..... ..... .###. ..... ..... .....",             // -
    "..... ..... ..... ..... ..... .##.. .##..",             // .
    "..... ....# ...#. ..#.. .#... #.... .....",             // /
    ".###. #...# #..## #.#.# ##..# #...# .###.",             // 0
    "..#.. .##.. ..#.. ..#.. ..#.. ..#.. .###.",             // 1
    ".###. #...# ....# ...#. ..#.. .#... #####",             // 2
    "##### ...#. ..#.. ...#. ....# #...# .###.",             // 3
    "...#. ..##. .#.#. #..#. ##### ...#. ...#.",             // 4
    "##### #.... ####. ....# ....# #...# .###.",             // 5
    "..##. .#... #.... ####. #...# #...# .###.",             // 6
    "##### ....# ...#. ..#.. .#... .#... .#...",             // 7
    ".###. #...# #...# .###. #...# #...# .###.",             // 8
    ".###. #...# #...# .#### ....# ...#. .##..",             // 9
    "..... .##.. .##.. ..... .##.. .##.. .....",             // :
    "..... .##.. .##.. ..... .##.. ..#.. .#...",             // ;
    "...#. ..#.. .#... #.... .#... ..#.. ...#.",             // <
    "..... ..... ##### ..... ##### ..... .....",             // =
    ".#... ..#.. ...#. ....# ...#. ..#.. .#...",             // >
    ".###. #...# ....# ...#. ..#.. ..... ..#..",             // ?
    ".###. #...# ....# .##.# #.#.# #.#.# .###.",             // @
    ".###. #...# #...# ##### #...# #...# #...#",             // A
    "####. #...# #...# ####. #...# #...# ####.",             // B
    ".###. #...# #.... #.... #.... #...# .###.",             // C
    "###.. #..#. #...# #...# #...# #..#. ###..",             // D
    "##### #.... #.... ####. #.... #.... #####",             // E
    "##### #.... #.... ####. #.... #.... #....",             // F
    ".###. #...# #.... #.### #...# #...# .####",             // G
    "#...# #...# #...# ##### #...# #...# #...#",             // H
    ".###. ..#.. ..#.. ..#.. ..#.. ..#.. .###.",             // I
    "..### ...#. ...#. ...#. ...#. #..#. .##..",             // J
    "#...# #..#. #.#.. ##... #.#.. #..#. #...#",             // K
    "#.... #.... #.... #.... #.... #.... #####",             // L
    "#...# ##.## #.#.# #.#.# #...# #...# #...#",             // M
    "#...# #...# ##..# #.#.# #..## #...# #...#",             // N
    ".###. #...# #...# #...# #...# #...# .###.",             // O
    "####. #...# #...# ####. #.... #.... #....",             // P
    ".###. #...# #...# #...# #.#.# #..#. .##.#",             // Q
    "####. #...# #...# ####. #.#.. #..#. #...#",             // R
    ".#### #.... #.... .###. ....# ....# ####.",             // S
    "##### ..#.. ..#.. ..#.. ..#.. ..#.. ..#..",             // T
    "#...# #...# #...# #...# #...# #...# .###.",             // U
    "#...# #...# #...# #...# #...# .#.#. ..#..",             // V
    "#...# #...# #...# #.#.# #.#.# #.#.# .#.#.",             // W
    "#...# #...# .#.#. ..#.. .#.#. #...# #...#",             // X
    "#...# #...# .#.#. ..#.. ..#.. ..#.. ..#..",             // Y
    "##### ....# ...#. ..#.. .#... #.... #####",             // Z
    ".###. .#... .#... .#... .#... .#... .###.",             // [
    "..... #.... .#... ..#.. ...#. ....# .....",             // \
    ".###. ...#. ...#. ...#. ...#. ...#. .###.",             // ]
    "..#.. .#.#. #...#",                                     // ^
    "..... ..... ..... ..... ..... ..... ..... #####",       // _
    ".#... ..#..",                                           // `
    "..... ..... .###. ....# .#### #...# .####",             // a
    "#.... #.... ####. #...# #...# #...# ####.",             // b
    "..... ..... .###. #.... #.... #...# .###.",             // c
    "....# ....# .#### #...# #...# #...# .####",             // d
    "..... ..... .###. #...# ##### #.... .###.",             // e
    "..##. .#..# .#... ###.. .#... .#... .#...",             // f
    "..... ..... .#### #...# #...# #...# .#### ....# .###.", // g
    "#.... #.... #.##. ##..# #...# #...# #...#",             // h
    "..#.. ..... .##.. ..#.. ..#.. ..#.. .###.",             // i
    "...#. ..... ..##. ...#. ...#. ...#. ...#. #..#. .##..", // j
    "#.... #.... #..#. #.#.. ##... #.#.. #..#.",             // k
    ".##.. ..#.. ..#.. ..#.. ..#.. ..#.. .###.",             // l
    "..... ..... ##.#. #.#.# #.#.# #.#.# #.#.#",             // m
    "..... ..... #.##. ##..# #...# #...# #...#",             // n
    "..... ..... .###. #...# #...# #...# .###.",             // o
    "..... ..... ####. #...# #...# #...# ####. #.... #....", // p
    "..... ..... .#### #...# #...# #...# .#### ....# ....#", // q
    "..... ..... #.##. ##..# #.... #.... #....",             // r
    "..... ..... .#### #.... .###. ....# ####.",             // s
    ".#... .#... ###.. .#... .#... .#..# ..##.",             // t
    "..... ..... #...# #...# #...# #..## .##.#",             // u
    "..... ..... #...# #...# #...# .#.#. ..#..",             // v
    "..... ..... #...# #...# #.#.# #.#.# .#.#.",             // w
    "..... ..... #...# .#.#. ..#.. .#.#. #...#",             // x
    "..... ..... #...# #...# #...# #...# .#### ....# .###.", // y
    "..... ..... ##### ...#. ..#.. .#... #####",             // z
    "...#. ..#.. ..#.. .#... ..#.. ..#.. ...#.",             // {
    "..#.. ..#.. ..#.. ..#.. ..#.. ..#.. ..#.. ..#..",       // |
    ".#... ..#.. ..#.. ...#. ..#.. ..#.. .#...",             // }
    "..... ..... .#... #.#.# ...#. ..... .....",             // ~
];

/// Parses [`FONT_SOURCE`] into row bit masks (bit 4 is the leftmost column).
const fn parse_font(source: &[&str; 95]) -> [[u8; GLYPH_ROWS]; 95] {
    let mut font = [[0_u8; GLYPH_ROWS]; 95];
    let mut g = 0;
    while g < 95 {
        let bytes = source[g].as_bytes();
        let (mut row, mut col, mut i) = (0, 0, 0);
        while i < bytes.len() {
            match bytes[i] {
                b' ' => {
                    row += 1;
                    col = 0;
                }
                b'#' => {
                    font[g][row] |= 1 << (4 - col);
                    col += 1;
                }
                _ => col += 1,
            }
            i += 1;
        }
        g += 1;
    }
    font
}

const FONT: [[u8; GLYPH_ROWS]; 95] = parse_font(&FONT_SOURCE);

fn glyph(c: char) -> &'static [u8; GLYPH_ROWS] {
    let code = c as u32;
    let index = if (0x20..=0x7E).contains(&code) {
        code - 0x20
    } else {
        u32::from(b'?' - 0x20)
    };
    &FONT[index as usize]
}

/// Width in pixels of `text` drawn at `scale`.
fn font_text_width(text: &str, scale: i64) -> i64 {
    let n = text.chars().count() as i64;
    if n == 0 {
        0
    } else {
        (n * GLYPH_ADVANCE - (GLYPH_ADVANCE - GLYPH_WIDTH)) * scale
    }
}

/// Draws `text` with its cap-height box's top-left corner at (`x`, `y`).
fn draw_text(image: &mut Image, x: i64, y: i64, text: &str, scale: i64, color: Rgb) {
    for (n, c) in text.chars().enumerate() {
        let origin = x + n as i64 * GLYPH_ADVANCE * scale;
        for (row, bits) in glyph(c).iter().enumerate() {
            for col in 0..GLYPH_WIDTH {
                if bits & (1 << (4 - col)) != 0 {
                    image.fill_rect(
                        origin + col * scale,
                        y + row as i64 * scale,
                        scale,
                        scale,
                        color,
                    );
                }
            }
        }
    }
}

/// Draws `text` one pixel thicker horizontally, for titles.
fn draw_text_bold(image: &mut Image, x: i64, y: i64, text: &str, scale: i64, color: Rgb) {
    draw_text(image, x, y, text, scale, color);
    draw_text(image, x + 1, y, text, scale, color);
}

/// Draws `text` reading upwards (rotated a quarter turn anticlockwise), starting at the bottom
/// (`y_bottom`), with the top of the letters at `x_left`.
fn draw_text_up(image: &mut Image, x_left: i64, y_bottom: i64, text: &str, scale: i64, c: Rgb) {
    for (n, ch) in text.chars().enumerate() {
        let origin = n as i64 * GLYPH_ADVANCE;
        for (row, bits) in glyph(ch).iter().enumerate() {
            for col in 0..GLYPH_WIDTH {
                if bits & (1 << (4 - col)) != 0 {
                    image.fill_rect(
                        x_left + row as i64 * scale,
                        y_bottom - (origin + col + 1) * scale,
                        scale,
                        scale,
                        c,
                    );
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn font_rows_fit_five_columns() {
        for (g, source) in FONT_SOURCE.iter().enumerate() {
            let rows: Vec<&str> = source.split(' ').filter(|r| !r.is_empty()).collect();
            assert!(rows.len() <= GLYPH_ROWS, "glyph {g}");
            for row in rows {
                assert_eq!(row.len(), 5, "glyph {g} row `{row}`");
            }
        }
        assert_eq!(glyph('A')[0], 0b01110);
        assert_eq!(glyph('g')[8], 0b01110);
        assert_eq!(glyph('é'), glyph('?'));
    }

    #[test]
    fn ticks_are_nice_and_inside() {
        let t = nice_ticks(-3.7, 12.2, 6);
        assert_eq!(t, vec![-2.0, 0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.0]);
        let t = nice_ticks(0.0, 1.0, 5);
        assert_eq!(t.len(), 6);
        for (i, v) in t.iter().enumerate() {
            assert!((v - 0.2 * i as f64).abs() < 1e-12);
        }
        assert!(nice_ticks(1.0, 1.0, 5).is_empty());
        assert!(nice_ticks(f64::NAN, 1.0, 5).is_empty());
    }

    #[test]
    fn tick_labels_are_short() {
        assert_eq!(tick_label(200_000.0, 200_000.0), "200k");
        assert_eq!(tick_label(1_000_000.0, 200_000.0), "1M");
        assert_eq!(tick_label(1_200_000.0, 200_000.0), "1.2M");
        assert_eq!(tick_label(0.05, 0.05), "0.05");
        assert_eq!(tick_label(-0.5, 0.5), "-0.5");
        assert_eq!(tick_label(3e-4, 1e-4), "3e-4");
        assert_eq!(tick_label(1.5e-3, 5e-4), "1.5e-3");
        assert_eq!(tick_label(2e-3, 5e-4), "2e-3");
        assert_eq!(tick_label(-2.5e-5, 5e-6), "-2.5e-5");
        assert_eq!(tick_label(1500.0, 500.0), "1.5k");
        assert_eq!(tick_label(150.0, 50.0), "150");
        assert_eq!(tick_label(0.0, 0.1), "0");
    }
}
