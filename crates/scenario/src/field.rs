//! The Euclidean distance field of a drivable region: clearance queries and ray marching.
//!
//! The exact Euclidean distance transform of Felzenszwalb and Huttenlocher ("Distance Transforms
//! of Sampled Functions", Theory of Computing 8, 2012), computed separably in O(cells): for each
//! cell `p`, `D(p) = min_q (|p - q|² + f(q))` with `f(q) = 0` on source cells and `∞` elsewhere.
//!
//! The stored field is signed and measured to the region's boundary rather than to cell centres:
//! `sdf = +(√D_out - ½)·res` on drivable cells (`D_out` to the nearest non-drivable centre) and
//! `-(√D_in - ½)·res` on the others, so a drivable cell next to a wall has clearance half a cell,
//! exactly the distance from its centre to the shared cell edge. Queries interpolate bilinearly
//! between cell centres, so the field's zero level set on grid edges is the contour the wall
//! polylines are traced on ([`crate::walls`]). The grid is padded by one non-drivable cell, so the
//! outside of the map is a wall.
//!
//! Ray casts march along the ray by the field's value (f1tenth_gym's `scan_simulator` method),
//! then refine the sign change (regula falsi) to sub-micrometre precision.

use av_sensors::RayCast2d;
use nalgebra::{Point2, Vector2};

use crate::map::GridFrame;
use crate::region::DrivableRegion;

const FAR: f64 = 1e20;

/// 1D squared distance transform of samples `f` into `d` (Felzenszwalb–Huttenlocher, Alg. 1).
/// `v` and `z` are scratch buffers of at least `f.len()` and `f.len() + 1` entries.
fn dt_1d(f: &[f64], d: &mut [f64], v: &mut [usize], z: &mut [f64]) {
    let n = f.len();
    if n == 0 {
        return;
    }
    let mut k = 0usize;
    v[0] = 0;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    for q in 1..n {
        let qf = q as f64;
        loop {
            let vk = v[k] as f64;
            let s = ((f[q] + qf * qf) - (f[v[k]] + vk * vk)) / (2.0 * qf - 2.0 * vk);
            if s <= z[k] {
                // k > 0 here because z[0] = -inf.
                k -= 1;
                continue;
            }
            k += 1;
            v[k] = q;
            z[k] = s;
            z[k + 1] = f64::INFINITY;
            break;
        }
    }
    k = 0;
    for (q, out) in d.iter_mut().enumerate().take(n) {
        let qf = q as f64;
        while z[k + 1] < qf {
            k += 1;
        }
        let dv = qf - v[k] as f64;
        *out = dv * dv + f[v[k]];
    }
}

/// The source mask given to [`squared_edt`] does not cover its grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("{len} source cells for a {width} x {height} grid")]
pub struct GridSizeError {
    /// Cells in the mask.
    pub len: usize,
    /// The grid's width, cells.
    pub width: usize,
    /// The grid's height, cells.
    pub height: usize,
}

/// Exact squared Euclidean distances, in cells², from every cell to the nearest source cell of a
/// `width × height` grid (row-major), in O(cells) (Felzenszwalb and Huttenlocher's lower
/// envelope of parabolas along rows after a column pass). Cells are at integer positions; with no
/// source at all every value is about 1e20.
///
/// # Errors
/// [`GridSizeError`] if `sources` does not hold `width × height` cells.
pub fn squared_edt(
    sources: &[bool],
    width: usize,
    height: usize,
) -> Result<Vec<f64>, GridSizeError> {
    if width.checked_mul(height) != Some(sources.len()) {
        return Err(GridSizeError {
            len: sources.len(),
            width,
            height,
        });
    }
    Ok(squared_edt_of_grid(sources, width, height))
}

/// [`squared_edt`] for a mask that covers its grid by construction.
pub(crate) fn squared_edt_of_grid(sources: &[bool], width: usize, height: usize) -> Vec<f64> {
    // Pass 1, along columns: on a binary input the 1D transform is the squared distance to the
    // nearest source in the column, found by two sweeps over whole rows (cache-friendly).
    const NONE: u32 = u32::MAX / 2;
    let mut g = vec![NONE; width * height];
    for r in 0..height {
        for c in 0..width {
            let i = r * width + c;
            g[i] = if sources[i] {
                0
            } else if r > 0 {
                (g[i - width] + 1).min(NONE)
            } else {
                NONE
            };
        }
    }
    for r in (0..height.saturating_sub(1)).rev() {
        for c in 0..width {
            let i = r * width + c;
            g[i] = g[i].min(g[i + width] + 1);
        }
    }
    let mut grid: Vec<f64> = g
        .iter()
        .map(|&d| {
            if d >= NONE {
                FAR
            } else {
                f64::from(d) * f64::from(d)
            }
        })
        .collect();
    // Pass 2, along rows: the Felzenszwalb-Huttenlocher lower envelope of parabolas.
    let mut f = vec![0.0; width];
    let mut d = vec![0.0; width];
    let mut v = vec![0usize; width];
    let mut z = vec![0.0; width + 1];
    for r in 0..height {
        let row = &mut grid[r * width..(r + 1) * width];
        f.copy_from_slice(row);
        dt_1d(&f, &mut d, &mut v, &mut z);
        row.copy_from_slice(&d);
    }
    grid
}

/// A signed distance field of a drivable region, m: positive inside (clearance), negative outside.
#[derive(Debug, Clone, PartialEq)]
pub struct DistanceField {
    frame: GridFrame,
    /// Padded (width + 2) × (height + 2), row 0 = bottom, metres.
    sdf: Vec<f32>,
    padded_width: usize,
    padded_height: usize,
    min_step: f64,
}

impl DistanceField {
    /// The field of a drivable region (two exact EDTs, O(cells)).
    pub fn new(region: &DrivableRegion) -> Self {
        let frame = *region.frame();
        let (w, h) = (frame.width(), frame.height());
        let (pw, ph) = (w + 2, h + 2);
        let mut inside = vec![false; pw * ph];
        for r in 0..h {
            for c in 0..w {
                inside[(r + 1) * pw + c + 1] = region.mask()[r * w + c];
            }
        }
        let outside: Vec<bool> = inside.iter().map(|&m| !m).collect();
        let to_outside = squared_edt_of_grid(&outside, pw, ph);
        let to_inside = squared_edt_of_grid(&inside, pw, ph);
        let res = frame.resolution();
        let sdf = inside
            .iter()
            .zip(to_outside.iter().zip(&to_inside))
            .map(|(&m, (&dout, &din))| {
                if m {
                    ((dout.sqrt() - 0.5) * res) as f32
                } else {
                    // No drivable cell at all: a large negative number rather than -1e10 m.
                    (-(din.min(1e12).sqrt() - 0.5) * res) as f32
                }
            })
            .collect();
        Self {
            frame,
            sdf,
            padded_width: pw,
            padded_height: ph,
            min_step: 0.2 * res,
        }
    }

    /// The grid geometry.
    pub fn frame(&self) -> &GridFrame {
        &self.frame
    }

    /// Signed distance, m, from `p` to the region's boundary (bilinear between cell centres):
    /// positive inside the drivable region, negative outside.
    #[inline]
    pub fn signed_distance(&self, p: Point2<f64>) -> f64 {
        let (gx, gy) = self.frame.world_to_grid(p);
        self.sample_grid(gx, gy)
    }

    /// Clearance, m: the distance to the nearest wall if `p` is drivable, 0 otherwise.
    #[inline]
    pub fn clearance(&self, p: Point2<f64>) -> f64 {
        self.signed_distance(p).max(0.0)
    }

    /// The field value at the centre of cell (col, row), m; outside the grid, the padding's value.
    pub fn cell_value(&self, col: usize, row: usize) -> f64 {
        let c = (col + 1).min(self.padded_width - 1);
        let r = (row + 1).min(self.padded_height - 1);
        f64::from(self.sdf[r * self.padded_width + c])
    }

    pub(crate) fn padded_size(&self) -> (usize, usize) {
        (self.padded_width, self.padded_height)
    }

    /// Value at padded lattice index (i, j): cell (i - 1, j - 1).
    #[inline]
    pub(crate) fn padded_value(&self, i: usize, j: usize) -> f64 {
        f64::from(self.sdf[j * self.padded_width + i])
    }

    #[inline]
    fn sample_grid(&self, gx: f64, gy: f64) -> f64 {
        if !(gx.is_finite() && gy.is_finite()) {
            return f64::NEG_INFINITY;
        }
        // Padded cell k has its centre at grid coordinate k - 0.5.
        let max_u = (self.padded_width - 1) as f64;
        let max_v = (self.padded_height - 1) as f64;
        let u = (gx + 0.5).clamp(0.0, max_u);
        let v = (gy + 0.5).clamp(0.0, max_v);
        let i = (u as usize).min(self.padded_width - 2);
        let j = (v as usize).min(self.padded_height - 2);
        let (tu, tv) = (u - i as f64, v - j as f64);
        let pw = self.padded_width;
        let a = f64::from(self.sdf[j * pw + i]);
        let b = f64::from(self.sdf[j * pw + i + 1]);
        let c = f64::from(self.sdf[(j + 1) * pw + i]);
        let d = f64::from(self.sdf[(j + 1) * pw + i + 1]);
        let bottom = a + (b - a) * tu;
        let top = c + (d - c) * tu;
        bottom + (top - bottom) * tv
    }
}

impl RayCast2d for DistanceField {
    /// Sphere tracing on the field: steps of `max(sdf/√2, res/5)` (√2 bounds the slope of the
    /// bilinear interpolant, so no crossing is stepped over unless a wall is thinner than a fifth
    /// of a cell), then regula falsi (Illinois) on the sign change.
    fn cast_ray(
        &self,
        origin: Point2<f64>,
        direction: Vector2<f64>,
        max_range: f64,
    ) -> Option<f64> {
        let finite = direction.x.is_finite() && direction.y.is_finite();
        // A zero direction would march in place to an infinite range.
        if !finite || direction == Vector2::zeros() || max_range.is_nan() {
            return None;
        }
        let (gx, gy) = self.frame.world_to_grid(origin);
        let dir = self.frame.world_dir_to_grid(direction) / self.frame.resolution();
        let at = |t: f64| self.sample_grid(gx + dir.x * t, gy + dir.y * t);
        let d0 = at(0.0);
        if d0 <= 0.0 || d0.is_nan() {
            return Some(0.0);
        }
        if max_range <= 0.0 {
            return None;
        }
        let mut prev;
        let mut t = 0.0;
        let mut d = d0;
        loop {
            let next =
                (t + (d * std::f64::consts::FRAC_1_SQRT_2).max(self.min_step)).min(max_range);
            if next <= t {
                return None;
            }
            prev = (t, d);
            t = next;
            d = at(t);
            if d <= 0.0 {
                // Illinois regula falsi on the bracket [prev, t]: the field is nearly linear there.
                let (mut lo, mut flo) = prev;
                let (mut hi, mut fhi) = (t, d);
                let mut side = 0i8;
                for _ in 0..40 {
                    if hi - lo < 1e-7 {
                        break;
                    }
                    let mut m = (lo * fhi - hi * flo) / (fhi - flo);
                    if !(m > lo && m < hi) {
                        m = 0.5 * (lo + hi);
                    }
                    let fm = at(m);
                    if fm.abs() < 1e-9 {
                        return Some(m);
                    }
                    if fm > 0.0 {
                        (lo, flo) = (m, fm);
                        if side == 1 {
                            fhi *= 0.5;
                        }
                        side = 1;
                    } else {
                        (hi, fhi) = (m, fm);
                        if side == -1 {
                            flo *= 0.5;
                        }
                        side = -1;
                    }
                }
                return Some(hi);
            }
            if t >= max_range {
                return None;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn brute(sources: &[bool], w: usize, h: usize) -> Vec<f64> {
        (0..w * h)
            .map(|i| {
                let (c, r) = ((i % w) as f64, (i / w) as f64);
                (0..w * h)
                    .filter(|&j| sources[j])
                    .map(|j| {
                        let (c2, r2) = ((j % w) as f64, (j / w) as f64);
                        (c - c2).powi(2) + (r - r2).powi(2)
                    })
                    .fold(FAR, f64::min)
            })
            .collect()
    }

    #[test]
    fn a_mask_of_the_wrong_size_is_an_error() {
        let e = squared_edt(&[true; 5], 2, 3).unwrap_err();
        assert_eq!(e.to_string(), "5 source cells for a 2 x 3 grid");
        assert!(squared_edt(&[], usize::MAX, 2).is_err());
    }

    proptest! {
        #[test]
        fn edt_is_exact(w in 1usize..12, h in 1usize..12, bits in proptest::collection::vec(any::<u8>(), 144)) {
            let sources: Vec<bool> = (0..w * h).map(|i| bits[i] < 40).collect();
            if sources.iter().any(|&s| s) {
                let fast = squared_edt(&sources, w, h).unwrap();
                let slow = brute(&sources, w, h);
                for (a, b) in fast.iter().zip(&slow) {
                    prop_assert!((a - b).abs() < 1e-9, "{a} vs {b}");
                }
            }
        }
    }

    #[test]
    fn corridor_clearance_and_ray() {
        // 20 x 9 cells of 0.1 m; rows 2..=6 drivable: a corridor 0.5 m wide, from y = 0.2 to 0.7.
        let frame = GridFrame::new(20, 9, 0.1, [0.0, 0.0, 0.0]);
        let mask = (0..180).map(|i| (2..=6).contains(&(i / 20))).collect();
        let region = DrivableRegion::from_mask(frame, mask).unwrap();
        let f = DistanceField::new(&region);
        assert!((f.signed_distance(Point2::new(1.0, 0.45)) - 0.25).abs() < 1e-6);
        assert!((f.signed_distance(Point2::new(1.0, 0.25)) - 0.05).abs() < 1e-6);
        assert!(f.signed_distance(Point2::new(1.0, 0.1)) < 0.0);
        let up = f
            .cast_ray(Point2::new(1.0, 0.45), Vector2::new(0.0, 1.0), 5.0)
            .unwrap();
        assert!((up - 0.25).abs() < 1e-4, "{up}");
        let down = f
            .cast_ray(Point2::new(1.0, 0.45), Vector2::new(0.0, -1.0), 5.0)
            .unwrap();
        assert!((down - 0.25).abs() < 1e-4, "{down}");
        // The map edge is a wall: x = 2.0 m.
        let right = f
            .cast_ray(Point2::new(1.0, 0.45), Vector2::new(1.0, 0.0), 5.0)
            .unwrap();
        assert!((right - 1.0).abs() < 1e-4, "{right}");
        // A zero direction is no ray (it used to march in place towards the infinite range).
        assert_eq!(
            f.cast_ray(Point2::new(1.0, 0.45), Vector2::zeros(), f64::INFINITY),
            None
        );
        assert_eq!(
            f.cast_ray(Point2::new(1.0, 0.45), Vector2::new(1.0, 0.0), 0.5),
            None
        );
        assert_eq!(
            f.cast_ray(Point2::new(1.0, 0.05), Vector2::new(1.0, 0.0), 0.5),
            Some(0.0)
        );
    }
}
