//! A centerline from the map alone, for tracks that publish none (Porto).
//!
//! Method (a Voronoi split rather than a skeleton, so there are no spurs to prune):
//! 1. the non-drivable cells are split into 8-connected components (the dual of the region's
//!    4-connectivity); the **outer** one holds the map border, the **infield** is the largest other;
//!    smaller ones (obstacles on the track) are ignored;
//! 2. two exact EDTs give each cell's distance to the outer wall `d_o` and to the infield `d_i`;
//! 3. the centerline is the zero level set of `d_o − d_i` (points equidistant from both walls),
//!    traced by marching squares; the longest loop is kept;
//! 4. it is resampled evenly (`spacing`), smoothed (Taubin λ|μ, no shrinkage) and resampled again;
//! 5. it is oriented in the racing direction: it starts at the point nearest the start pose and
//!    runs the way the start pose faces. Without a start pose it runs counter-clockwise from the
//!    point nearest the map frame's origin (f1tenth_simulator starts cars at (0, 0, 0)).

use crate::field::{DistanceField, squared_edt_of_grid};
use crate::path::{ClosedPath, PathError};
use crate::pose::Pose2;
use crate::walls::trace_level_set;

/// Why no centerline could be derived.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CenterlineError {
    /// The drivable region does not surround an infield: it is not a loop.
    #[error("the drivable region has no infield: it is not a closed loop")]
    NoInfield,
    /// Tracing found no loop.
    #[error("no centerline loop found")]
    NoLoop,
    /// An option is invalid or the loop is degenerate.
    #[error(transparent)]
    Path(#[from] PathError),
}

/// Options of [`derive_centerline`].
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct CenterlineOptions {
    /// Vertex spacing of the result, m.
    pub spacing: f64,
    /// Laplacian smoothing passes at that spacing.
    pub smoothing_passes: usize,
    /// Start pose: the centerline starts at the point nearest it and runs the way it faces.
    pub start: Option<Pose2>,
}

impl Default for CenterlineOptions {
    /// 0.1 m spacing, 10 Taubin smoothing passes (they remove the cell staircase without
    /// shrinking bends), no start pose.
    fn default() -> Self {
        Self {
            spacing: 0.1,
            smoothing_passes: 10,
            start: None,
        }
    }
}

/// Labels 8-connected components of `cells` (true = member) on a `w × h` grid.
fn label_components(cells: &[bool], w: usize, h: usize) -> (Vec<u32>, Vec<usize>) {
    let mut label = vec![u32::MAX; w * h];
    let mut sizes = Vec::new();
    let mut stack = Vec::new();
    for start in 0..w * h {
        if !cells[start] || label[start] != u32::MAX {
            continue;
        }
        let id = sizes.len() as u32;
        label[start] = id;
        stack.push(start);
        let mut size = 0;
        while let Some(i) = stack.pop() {
            size += 1;
            let (c, r) = ((i % w) as isize, (i / w) as isize);
            for dr in -1..=1 {
                for dc in -1..=1 {
                    let (nc, nr) = (c + dc, r + dr);
                    if nc < 0 || nr < 0 || nc >= w as isize || nr >= h as isize {
                        continue;
                    }
                    let j = nr as usize * w + nc as usize;
                    if cells[j] && label[j] == u32::MAX {
                        label[j] = id;
                        stack.push(j);
                    }
                }
            }
        }
        sizes.push(size);
    }
    (label, sizes)
}

/// Derives a closed centerline from a drivable region's distance field (see the module docs).
pub fn derive_centerline(
    field: &DistanceField,
    options: &CenterlineOptions,
) -> Result<ClosedPath, CenterlineError> {
    if !(options.spacing.is_finite() && options.spacing > 0.0) {
        return Err(PathError::BadParameter {
            name: "spacing",
            value: options.spacing,
        }
        .into());
    }
    let (pw, ph) = field.padded_size();
    let solid: Vec<bool> = (0..pw * ph)
        .map(|k| field.padded_value(k % pw, k / pw) <= 0.0)
        .collect();
    let (label, sizes) = label_components(&solid, pw, ph);
    let outer = label[0];
    let infield = (0..sizes.len() as u32)
        .filter(|&id| id != outer)
        .max_by_key(|&id| sizes[id as usize])
        .ok_or(CenterlineError::NoInfield)?;
    let is_outer: Vec<bool> = label.iter().map(|&l| l == outer).collect();
    let is_infield: Vec<bool> = label.iter().map(|&l| l == infield).collect();
    let d_outer = squared_edt_of_grid(&is_outer, pw, ph);
    let d_infield = squared_edt_of_grid(&is_infield, pw, ph);
    let frame = *field.frame();
    let loops = trace_level_set(
        pw,
        ph,
        |i, j| {
            let k = j * pw + i;
            d_outer[k].sqrt() - d_infield[k].sqrt()
        },
        |u, v| frame.grid_to_world(u - 0.5, v - 0.5),
    );
    let longest = loops
        .into_iter()
        .max_by_key(|l| l.len())
        .ok_or(CenterlineError::NoLoop)?;
    let path = ClosedPath::new(longest)?
        .resampled(options.spacing)?
        .smoothed(options.smoothing_passes)
        .resampled(options.spacing)?;
    Ok(orient(path, options.start))
}

/// Starts `path` at the point nearest the start pose and orients it the way the pose faces; with
/// no pose, counter-clockwise from the point nearest the origin.
pub fn orient(path: ClosedPath, start: Option<Pose2>) -> ClosedPath {
    match start {
        Some(pose) => {
            let s = path.project(pose.position()).s;
            let p = path.starting_at(s);
            if p.tangent_at(0.0).dot(&pose.heading()) < 0.0 {
                p.reversed()
            } else {
                p
            }
        }
        None => {
            let p = if path.signed_area() < 0.0 {
                path.reversed()
            } else {
                path
            };
            let s = p.project(nalgebra::Point2::origin()).s;
            p.starting_at(s)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::GridFrame;
    use crate::region::DrivableRegion;
    use nalgebra::Point2;

    #[test]
    fn annulus_centerline_is_the_mid_circle() {
        // Annulus between radii 1 and 2 m at 0.02 m cells, centred at the origin.
        let n = 240;
        let res = 0.02;
        let half = n as f64 * res / 2.0;
        let frame = GridFrame::new(n, n, res, [-half, -half, 0.0]);
        let mask = (0..n * n)
            .map(|k| {
                let p = frame.cell_center(k % n, k / n);
                let r = p.coords.norm();
                (1.0..2.0).contains(&r)
            })
            .collect();
        let region = DrivableRegion::from_mask(frame, mask).unwrap();
        let field = DistanceField::new(&region);
        let start = Pose2::new(1.5, 0.0, -std::f64::consts::FRAC_PI_2);
        let c = derive_centerline(
            &field,
            &CenterlineOptions {
                start: Some(start),
                ..CenterlineOptions::default()
            },
        )
        .unwrap();
        let expected = std::f64::consts::TAU * 1.5;
        assert!(
            (c.length() - expected).abs() / expected < 0.01,
            "{}",
            c.length()
        );
        for p in c.points() {
            assert!((p.coords.norm() - 1.5).abs() < 0.03, "{p}");
        }
        // Clockwise, as the start pose faces -y at (1.5, 0).
        assert!(c.signed_area() < 0.0);
        assert!((c.points()[0] - Point2::new(1.5, 0.0)).norm() < 0.05);
        let ccw = orient(c, None);
        assert!(ccw.signed_area() > 0.0);
    }

    #[test]
    fn a_disc_has_no_infield() {
        let frame = GridFrame::new(20, 20, 0.1, [0.0, 0.0, 0.0]);
        let mask = (0..400)
            .map(|k| (3..17).contains(&(k % 20)) && (3..17).contains(&(k / 20)))
            .collect();
        let field = DistanceField::new(&DrivableRegion::from_mask(frame, mask).unwrap());
        assert!(matches!(
            derive_centerline(&field, &CenterlineOptions::default()),
            Err(CenterlineError::NoInfield)
        ));
    }
}
