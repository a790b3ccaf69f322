//! A top-down renderer (feature `render`): a small rasteriser of lines, polygons, circles and
//! 3×5-pixel letters into an RGB buffer, encoded as PNG.
//!
//! Image axes: +x world is right, +y world is up (row 0 of the image is the max-y edge).

use std::path::Path;

use nalgebra::{Point2, Vector2};

use crate::checkpoints::Checkpoints;
use crate::collision::Footprint;
use crate::intersection::{BoundaryKind, Intersection};
use crate::map::CellState;
use crate::pose::Pose2;
use crate::track::Track;
use crate::walls::Walls;

/// An RGB colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rgb(pub [u8; 3]);

impl Rgb {
    /// White.
    pub const WHITE: Rgb = Rgb([255, 255, 255]);
    /// Black.
    pub const BLACK: Rgb = Rgb([0, 0, 0]);
    /// Red.
    pub const RED: Rgb = Rgb([220, 40, 40]);
    /// Green.
    pub const GREEN: Rgb = Rgb([30, 160, 60]);
    /// Blue.
    pub const BLUE: Rgb = Rgb([40, 90, 220]);
    /// Orange.
    pub const ORANGE: Rgb = Rgb([240, 140, 20]);
    /// Yellow.
    pub const YELLOW: Rgb = Rgb([240, 200, 30]);
    /// Gray.
    pub const GRAY: Rgb = Rgb([128, 128, 128]);

    /// A distinct colour for car `i`.
    pub fn car(i: usize) -> Rgb {
        const PALETTE: [Rgb; 8] = [
            Rgb([220, 40, 40]),
            Rgb([40, 90, 220]),
            Rgb([30, 160, 60]),
            Rgb([240, 140, 20]),
            Rgb([150, 60, 200]),
            Rgb([20, 170, 180]),
            Rgb([200, 60, 140]),
            Rgb([120, 100, 40]),
        ];
        PALETTE[i % PALETTE.len()]
    }
}

/// An RGB image with a world-to-pixel mapping.
#[derive(Debug, Clone, PartialEq)]
pub struct Canvas {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
    min: Point2<f64>,
    pixels_per_metre: f64,
}

const FONT: [(char, [&str; 5]); 36] = [
    ('A', [" # ", "# #", "###", "# #", "# #"]),
    ('B', ["## ", "# #", "## ", "# #", "## "]),
    ('C', [" ##", "#  ", "#  ", "#  ", " ##"]),
    ('D', ["## ", "# #", "# #", "# #", "## "]),
    ('E', ["###", "#  ", "## ", "#  ", "###"]),
    ('F', ["###", "#  ", "## ", "#  ", "#  "]),
    ('G', [" ##", "#  ", "# #", "# #", " ##"]),
    ('H', ["# #", "# #", "###", "# #", "# #"]),
    ('I', ["###", " # ", " # ", " # ", "###"]),
    ('J', ["  #", "  #", "  #", "# #", " # "]),
    ('K', ["# #", "# #", "## ", "# #", "# #"]),
    ('L', ["#  ", "#  ", "#  ", "#  ", "###"]),
    ('M', ["# #", "###", "# #", "# #", "# #"]),
    ('N', ["## ", "# #", "# #", "# #", "# #"]),
    ('O', ["###", "# #", "# #", "# #", "###"]),
    ('P', ["## ", "# #", "## ", "#  ", "#  "]),
    ('Q', ["###", "# #", "# #", "###", "  #"]),
    ('R', ["## ", "# #", "## ", "# #", "# #"]),
    ('S', [" ##", "#  ", " # ", "  #", "## "]),
    ('T', ["###", " # ", " # ", " # ", " # "]),
    ('U', ["# #", "# #", "# #", "# #", "###"]),
    ('V', ["# #", "# #", "# #", "# #", " # "]),
    ('W', ["# #", "# #", "###", "###", "# #"]),
    ('X', ["# #", "# #", " # ", "# #", "# #"]),
    ('Y', ["# #", "# #", " # ", " # ", " # "]),
    ('Z', ["###", "  #", " # ", "#  ", "###"]),
    ('0', ["###", "# #", "# #", "# #", "###"]),
    ('1', [" # ", "## ", " # ", " # ", "###"]),
    ('2', ["## ", "  #", " # ", "#  ", "###"]),
    ('3', ["## ", "  #", " # ", "  #", "## "]),
    ('4', ["# #", "# #", "###", "  #", "  #"]),
    ('5', ["###", "#  ", "## ", "  #", "## "]),
    ('6', [" ##", "#  ", "###", "# #", "###"]),
    ('7', ["###", "  #", " # ", " # ", " # "]),
    ('8', ["###", "# #", "###", "# #", "###"]),
    ('9', ["###", "# #", "###", "  #", "## "]),
];

impl Canvas {
    /// A canvas showing the world rectangle `[min, max]` at `pixels_per_metre`, filled with
    /// `background`. The size is capped at 8192 pixels a side.
    pub fn new(min: Point2<f64>, max: Point2<f64>, pixels_per_metre: f64, background: Rgb) -> Self {
        let ppm = if pixels_per_metre.is_finite() && pixels_per_metre > 0.0 {
            pixels_per_metre
        } else {
            10.0
        };
        let size = |a: f64, b: f64| (((b - a) * ppm).ceil().clamp(1.0, 8192.0)) as usize;
        let (width, height) = (size(min.x, max.x), size(min.y, max.y));
        let mut rgb = Vec::with_capacity(width * height * 3);
        for _ in 0..width * height {
            rgb.extend_from_slice(&background.0);
        }
        Self {
            width,
            height,
            rgb,
            min,
            pixels_per_metre: ppm,
        }
    }

    /// Width, px.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height, px.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The RGB bytes, row 0 at the top.
    pub fn pixels(&self) -> &[u8] {
        &self.rgb
    }

    /// The colour of pixel (column, row from the top).
    pub fn pixel(&self, x: usize, y: usize) -> Option<Rgb> {
        (x < self.width && y < self.height).then(|| {
            let i = (y * self.width + x) * 3;
            Rgb([self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]])
        })
    }

    /// Pixel coordinates (x right, y down, continuous) of a world point.
    pub fn to_pixel(&self, p: Point2<f64>) -> (f64, f64) {
        (
            (p.x - self.min.x) * self.pixels_per_metre,
            self.height as f64 - (p.y - self.min.y) * self.pixels_per_metre,
        )
    }

    /// The world point at the centre of pixel (x, y).
    pub fn to_world(&self, x: usize, y: usize) -> Point2<f64> {
        Point2::new(
            self.min.x + (x as f64 + 0.5) / self.pixels_per_metre,
            self.min.y + (self.height as f64 - y as f64 - 0.5) / self.pixels_per_metre,
        )
    }

    /// Blends `color` into pixel (x, y) with opacity `alpha` in [0, 1].
    pub fn blend(&mut self, x: i64, y: i64, color: Rgb, alpha: f64) {
        if x < 0 || y < 0 || x as usize >= self.width || y as usize >= self.height {
            return;
        }
        let i = (y as usize * self.width + x as usize) * 3;
        let a = alpha.clamp(0.0, 1.0);
        for k in 0..3 {
            let old = f64::from(self.rgb[i + k]);
            self.rgb[i + k] = (old + (f64::from(color.0[k]) - old) * a).round() as u8;
        }
    }

    /// Fills a polygon (world points, even-odd rule).
    pub fn fill_polygon(&mut self, points: &[Point2<f64>], color: Rgb, alpha: f64) {
        if points.len() < 3 {
            return;
        }
        let px: Vec<(f64, f64)> = points.iter().map(|&p| self.to_pixel(p)).collect();
        if px.iter().any(|(x, y)| !(x.is_finite() && y.is_finite())) {
            return;
        }
        let ymin = px
            .iter()
            .map(|p| p.1)
            .fold(f64::INFINITY, f64::min)
            .floor()
            .max(0.0) as i64;
        let ymax = px
            .iter()
            .map(|p| p.1)
            .fold(f64::NEG_INFINITY, f64::max)
            .ceil()
            .min(self.height as f64) as i64;
        let mut xs = Vec::new();
        for y in ymin..ymax {
            let yc = y as f64 + 0.5;
            xs.clear();
            for i in 0..px.len() {
                let (a, b) = (px[i], px[(i + 1) % px.len()]);
                if (a.1 > yc) != (b.1 > yc) {
                    xs.push(a.0 + (yc - a.1) / (b.1 - a.1) * (b.0 - a.0));
                }
            }
            xs.sort_by(f64::total_cmp);
            for pair in xs.chunks(2) {
                if let [x0, x1] = pair {
                    let start = (x0 - 0.5).ceil().max(0.0) as i64;
                    let end = (x1 - 0.5).floor().min(self.width as f64 - 1.0) as i64;
                    for x in start..=end {
                        self.blend(x, y, color, alpha);
                    }
                }
            }
        }
    }

    /// A line `thickness` pixels wide (at least one pixel).
    pub fn line(&mut self, a: Point2<f64>, b: Point2<f64>, thickness: f64, color: Rgb) {
        let d = b - a;
        let len = d.norm();
        let half = 0.5 * thickness.max(1.0) / self.pixels_per_metre;
        let (u, n) = if len > 0.0 {
            (d / len * half, Vector2::new(-d.y, d.x) / len * half)
        } else {
            (Vector2::new(half, 0.0), Vector2::new(0.0, half))
        };
        self.fill_polygon(&[a - u - n, b + u - n, b + u + n, a - u + n], color, 1.0);
    }

    /// A polyline; `closed` joins the last point to the first.
    pub fn polyline(&mut self, points: &[Point2<f64>], closed: bool, thickness: f64, color: Rgb) {
        for w in points.windows(2) {
            self.line(w[0], w[1], thickness, color);
        }
        if closed && points.len() > 2 {
            self.line(points[points.len() - 1], points[0], thickness, color);
        }
    }

    /// A dashed polyline: `dash` m drawn, `dash` m skipped.
    pub fn dashed(&mut self, points: &[Point2<f64>], dash: f64, thickness: f64, color: Rgb) {
        let mut s = 0.0;
        for w in points.windows(2) {
            let d = w[1] - w[0];
            let len = d.norm();
            let mut t = 0.0;
            while t < len {
                let on = (s / dash).floor() as i64 % 2 == 0;
                let step = (dash - s % dash).min(len - t).max(1e-9);
                if on {
                    let a = w[0] + d * (t / len);
                    let b = w[0] + d * ((t + step) / len);
                    self.line(a, b, thickness, color);
                }
                t += step;
                s += step;
            }
        }
    }

    /// A filled circle of world radius `radius` (at least one pixel).
    pub fn circle(&mut self, center: Point2<f64>, radius: f64, color: Rgb) {
        let (cx, cy) = self.to_pixel(center);
        let r = (radius * self.pixels_per_metre).max(0.7);
        if !(cx.is_finite() && cy.is_finite()) {
            return;
        }
        // Only the pixels on the canvas: a huge (or infinite) radius would otherwise visit every
        // pixel of the `i64` plane.
        let (w, h) = (self.width as i64 - 1, self.height as i64 - 1);
        let (x0, x1) = (
            ((cx - r).floor() as i64).max(0),
            ((cx + r).ceil() as i64).min(w),
        );
        let (y0, y1) = (
            ((cy - r).floor() as i64).max(0),
            ((cy + r).ceil() as i64).min(h),
        );
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (dx, dy) = (x as f64 + 0.5 - cx, y as f64 + 0.5 - cy);
                if dx * dx + dy * dy <= r * r {
                    self.blend(x, y, color, 1.0);
                }
            }
        }
    }

    /// Text in 3×5-pixel capitals and digits, `scale` pixels per font pixel, its top-left corner
    /// at a world point. Other characters are skipped as spaces.
    pub fn text(&mut self, at: Point2<f64>, text: &str, scale: usize, color: Rgb) {
        let (x0, y0) = self.to_pixel(at);
        let s = scale.max(1) as i64;
        for (k, ch) in text.chars().enumerate() {
            let Some((_, rows)) = FONT.iter().find(|(c, _)| *c == ch.to_ascii_uppercase()) else {
                continue;
            };
            for (r, row) in rows.iter().enumerate() {
                for (c, b) in row.bytes().enumerate() {
                    if b != b'#' {
                        continue;
                    }
                    for dy in 0..s {
                        for dx in 0..s {
                            let x = x0 as i64 + (k as i64 * 4 + c as i64) * s + dx;
                            let y = y0 as i64 + r as i64 * s + dy;
                            self.blend(x, y, color, 1.0);
                        }
                    }
                }
            }
        }
    }

    /// A car: its footprint filled, an outline and a heading arrow from the reference point.
    pub fn car(&mut self, pose: &Pose2, footprint: &Footprint, color: Rgb) {
        let c = footprint.corners(pose);
        self.fill_polygon(&c, color, 0.85);
        self.polyline(&c, true, 1.0, Rgb::BLACK);
        let nose = pose.transform_point(Point2::new(
            footprint.length() - footprint.rear_overhang(),
            0.0,
        ));
        self.line(pose.position(), nose, 2.0, Rgb::WHITE);
        let tip = pose.transform_point(Point2::new(
            footprint.length() - footprint.rear_overhang() + 0.25 * footprint.length(),
            0.0,
        ));
        self.line(nose, tip, 2.0, color);
    }

    /// A LIDAR beam from `origin` along `direction`: to the hit (with a dot) or, faded, to
    /// `max_range` on a miss.
    pub fn ray(
        &mut self,
        origin: Point2<f64>,
        direction: Vector2<f64>,
        range: Option<f64>,
        max_range: f64,
        color: Rgb,
    ) {
        match range {
            Some(r) => {
                let hit = origin + direction * r;
                self.line(origin, hit, 1.0, color);
                self.circle(hit, 1.5 / self.pixels_per_metre, color);
            }
            None => {
                let faded = Rgb(color.0.map(|v| ((u16::from(v) + 2 * 220) / 3) as u8));
                self.line(origin, origin + direction * max_range, 1.0, faded);
            }
        }
    }

    /// A trail of past positions.
    pub fn trail(&mut self, points: &[Point2<f64>], color: Rgb) {
        self.polyline(points, false, 2.0, color);
    }

    /// Several cars in motion: `history` holds every car's pose at successive instants (the cars
    /// in the same order each time); each car's trail over it and the car at the last instant are
    /// drawn in its palette colour ([`Rgb::car`]). Nothing is drawn for an empty history.
    pub fn cars_with_trails(&mut self, history: &[Vec<Pose2>], footprint: &Footprint) {
        let Some(now) = history.last() else {
            return;
        };
        for (car, pose) in now.iter().enumerate() {
            let trail: Vec<Point2<f64>> = history
                .iter()
                .filter_map(|poses| poses.get(car).map(Pose2::position))
                .collect();
            self.trail(&trail, Rgb::car(car));
            self.car(pose, footprint, Rgb::car(car));
        }
    }

    /// Wall loops.
    pub fn walls(&mut self, walls: &Walls, color: Rgb) {
        for l in walls.polylines() {
            self.polyline(l.vertices(), true, 2.0, color);
        }
    }

    /// Checkpoint gates with their names, written beyond the gate's outer end (the one farther
    /// from the gates' centroid, usually outside the track); the start/finish gate is thicker.
    pub fn checkpoints(&mut self, checkpoints: &Checkpoints, color: Rgb) {
        let scale = ((self.pixels_per_metre * 0.12).round() as usize).clamp(1, 6);
        let n = checkpoints.len().max(1) as f64;
        let centroid = Point2::from(
            checkpoints
                .gates()
                .iter()
                .fold(Vector2::zeros(), |acc, g| acc + g.center.coords)
                / n,
        );
        let glyph = Vector2::new(3.0, 5.0) * scale as f64 / self.pixels_per_metre;
        for (i, g) in checkpoints.gates().iter().enumerate() {
            self.line(g.right, g.left, if i == 0 { 4.0 } else { 2.0 }, color);
            let outer = if (g.left - centroid).norm() > (g.right - centroid).norm() {
                g.left
            } else {
                g.right
            };
            let dir = (outer - g.center)
                .try_normalize(1e-12)
                .unwrap_or_else(Vector2::x);
            // The label's centre one glyph beyond the end; `text` takes the top-left corner.
            let c = outer + dir.component_mul(&glyph).norm() * dir;
            let width = glyph.x * g.name.len() as f64 + (g.name.len() as f64 - 1.0) * glyph.x / 3.0;
            self.text(
                Point2::new(c.x - 0.5 * width, c.y + 0.5 * glyph.y),
                &g.name,
                scale,
                color,
            );
        }
    }

    /// A canvas framing a track's drivable region (plus `margin` m) with the map drawn on it:
    /// drivable cells white, other free cells pale gray, unknown gray, occupied black; then walls
    /// (red), centerline (blue, dashed), raceline (orange) and checkpoints (green).
    pub fn for_track(track: &Track, pixels_per_metre: f64, margin: f64) -> Self {
        let frame = track.grid().frame();
        let mask = track.region().mask();
        let (mut lo, mut hi) = (
            Point2::new(f64::INFINITY, f64::INFINITY),
            Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY),
        );
        for (k, &m) in mask.iter().enumerate() {
            if m {
                let p = frame.cell_center(k % frame.width(), k / frame.width());
                lo = lo.inf(&p);
                hi = hi.sup(&p);
            }
        }
        if !lo.x.is_finite() {
            (lo, hi) = frame.world_bounds();
        }
        let m = Vector2::new(margin, margin);
        Self::for_track_window(track, lo - m, hi + m, pixels_per_metre)
    }

    /// [`Canvas::for_track`] on the world window `[min, max]` (e.g. following a car).
    pub fn for_track_window(
        track: &Track,
        min: Point2<f64>,
        max: Point2<f64>,
        pixels_per_metre: f64,
    ) -> Self {
        let frame = track.grid().frame();
        let mask = track.region().mask();
        let mut canvas = Canvas::new(min, max, pixels_per_metre, Rgb([235, 235, 235]));
        for y in 0..canvas.height {
            for x in 0..canvas.width {
                let p = canvas.to_world(x, y);
                let Some((c, r)) = frame.cell_of(p) else {
                    continue;
                };
                let color = if mask[r * frame.width() + c] {
                    Rgb::WHITE
                } else {
                    match track.grid().state(c, r) {
                        Some(CellState::Free) => Rgb([220, 224, 228]),
                        Some(CellState::Occupied) => Rgb::BLACK,
                        _ => Rgb([160, 160, 160]),
                    }
                };
                canvas.blend(x as i64, y as i64, color, 1.0);
            }
        }
        canvas.walls(track.walls(), Rgb::RED);
        if let Some(r) = track.raceline() {
            canvas.polyline(r.points(), true, 1.5, Rgb::ORANGE);
        }
        canvas.dashed(track.centerline().points(), 0.5, 1.5, Rgb::BLUE);
        canvas.checkpoints(track.checkpoints(), Rgb::GREEN);
        canvas
    }

    /// A canvas framing an intersection, drawn: road dark gray, curbs white, centre lines yellow,
    /// lane dividers dashed white, conflict zone tinted red, goal regions tinted green.
    pub fn for_intersection(x: &Intersection, pixels_per_metre: f64) -> Self {
        let c = x.config();
        let e = 2.0 * c.lane_width + c.approach_length + 0.2;
        let mut canvas = Canvas::new(
            Point2::new(-e, -e),
            Point2::new(e, e),
            pixels_per_metre,
            Rgb([120, 170, 100]),
        );
        canvas.fill_polygon(x.outline(), Rgb([70, 70, 75]), 1.0);
        let h = x.conflict_zone().half_size;
        canvas.fill_polygon(
            &[
                Point2::new(-h, -h),
                Point2::new(h, -h),
                Point2::new(h, h),
                Point2::new(-h, h),
            ],
            Rgb::RED,
            0.15,
        );
        for r in x.routes() {
            canvas.fill_polygon(&r.goal.corners(), Rgb::GREEN, 0.25);
        }
        for b in x.boundaries() {
            match b.kind {
                BoundaryKind::RoadEdge => canvas.polyline(&b.points, false, 2.0, Rgb::WHITE),
                BoundaryKind::CenterLine => canvas.polyline(&b.points, false, 2.0, Rgb::YELLOW),
                BoundaryKind::LaneDivider => canvas.dashed(&b.points, 0.15, 1.5, Rgb::WHITE),
            }
        }
        canvas
    }

    /// The image as PNG bytes.
    pub fn encode_png(&self) -> Vec<u8> {
        crate::image::encode_png(self.width as u32, self.height as u32, 3, &self.rgb)
            .unwrap_or_default()
    }

    /// Writes the image as a PNG file.
    pub fn save_png(&self, path: impl AsRef<Path>) -> std::io::Result<()> {
        std::fs::write(path, self.encode_png())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn primitives_land_where_expected() {
        let mut c = Canvas::new(
            Point2::new(0.0, 0.0),
            Point2::new(10.0, 5.0),
            10.0,
            Rgb::WHITE,
        );
        assert_eq!((c.width(), c.height()), (100, 50));
        c.circle(Point2::new(1.0, 4.0), 0.3, Rgb::RED);
        // (1, 4) m is column 10, row 10 from the top.
        assert_eq!(c.pixel(10, 10), Some(Rgb::RED));
        c.line(
            Point2::new(0.0, 0.5),
            Point2::new(10.0, 0.5),
            2.0,
            Rgb::BLUE,
        );
        assert_eq!(c.pixel(50, 45), Some(Rgb::BLUE));
        assert_eq!(c.pixel(50, 40), Some(Rgb::WHITE));
        c.text(Point2::new(5.0, 3.0), "A", 2, Rgb::BLACK);
        assert_eq!(c.pixel(52, 20), Some(Rgb::BLACK));
        let png = c.encode_png();
        assert!(png.starts_with(&[0x89, b'P', b'N', b'G']));
    }

    #[test]
    fn a_circle_larger_than_the_canvas_paints_the_canvas_and_returns() {
        // Visiting every pixel of the circle's square used to take for ever (infinite) or
        // around 10^30 steps (1e15 m).
        for radius in [f64::INFINITY, 1e15] {
            let (min, max) = (Point2::new(0.0, 0.0), Point2::new(2.0, 1.0));
            let mut c = Canvas::new(min, max, 10.0, Rgb::WHITE);
            c.circle(Point2::new(1.0, 0.5), radius, Rgb::RED);
            assert_eq!(
                (c.pixel(0, 0), c.pixel(19, 9)),
                (Some(Rgb::RED), Some(Rgb::RED))
            );
        }
    }
}
