//! The drivable region of a map: free cells 4-connected to a seed.
//!
//! On the f1tenth_racetracks maps the outside of the track is free space too (thin black walls on
//! white), so "free" is not "drivable": the drivable region is grown by flood fill from the start
//! pose or the centerline. Unknown and occupied cells are never drivable. Filling is 4-connected so
//! that a wall drawn as an 8-connected 1-pixel diagonal line still separates its two sides.

use nalgebra::Point2;

use crate::map::{CellState, GridFrame, OccupancyGrid, state_of};

/// Why a drivable region could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum RegionError {
    /// No seed point lies on a free cell of the grid.
    #[error("none of the {seeds} seed points lies on a free cell of the map")]
    NoFreeSeed {
        /// Number of seed points given.
        seeds: usize,
    },
    /// The map has no free cell at all.
    #[error("the map has no free cell")]
    NoFreeCell,
    /// The region reaches the map's border: no walls close it in, so it is not a track (on maps
    /// whose outside is free too, a seed point off the track or a wrong origin floods it).
    #[error(
        "the drivable region ({cells} cells) reaches the map's border: is a seed point off the \
         track, or the map's origin wrong?"
    )]
    OpenToTheBorder {
        /// Cells in the region.
        cells: usize,
    },
}

/// A boolean mask over a grid: which cells a car may occupy.
#[derive(Debug, Clone, PartialEq)]
pub struct DrivableRegion {
    frame: GridFrame,
    mask: Vec<bool>,
    cells: usize,
}

impl DrivableRegion {
    /// Flood fill (4-connected) of the free cells from every seed point that lies on a free cell.
    /// Errors if none does.
    pub fn flood_fill(grid: &OccupancyGrid, seeds: &[Point2<f64>]) -> Result<Self, RegionError> {
        let frame = grid.frame();
        let (w, h) = (grid.width(), grid.height());
        let values = grid.values();
        let mut mask = vec![false; w * h];
        let mut stack: Vec<usize> = Vec::new();
        let mut used = 0;
        for s in seeds {
            if let Some((c, r)) = frame.cell_of(*s) {
                let i = r * w + c;
                if state_of(values[i]) == CellState::Free && !mask[i] {
                    mask[i] = true;
                    stack.push(i);
                    used += 1;
                } else if mask[i] {
                    used += 1;
                }
            }
        }
        if used == 0 {
            return Err(RegionError::NoFreeSeed { seeds: seeds.len() });
        }
        let mut cells = stack.len();
        while let Some(i) = stack.pop() {
            let (c, r) = (i % w, i / w);
            let mut visit = |j: usize, mask: &mut Vec<bool>, stack: &mut Vec<usize>| {
                if !mask[j] && state_of(values[j]) == CellState::Free {
                    mask[j] = true;
                    stack.push(j);
                    cells += 1;
                }
            };
            if c > 0 {
                visit(i - 1, &mut mask, &mut stack);
            }
            if c + 1 < w {
                visit(i + 1, &mut mask, &mut stack);
            }
            if r > 0 {
                visit(i - w, &mut mask, &mut stack);
            }
            if r + 1 < h {
                visit(i + w, &mut mask, &mut stack);
            }
        }
        Ok(Self { frame, mask, cells })
    }

    /// The largest 4-connected component of free cells (e.g. Porto, whose outside is unknown).
    pub fn largest_free_component(grid: &OccupancyGrid) -> Result<Self, RegionError> {
        let (w, h) = (grid.width(), grid.height());
        let values = grid.values();
        let mut label = vec![u32::MAX; w * h];
        let mut best = (0usize, usize::MAX);
        let mut stack = Vec::new();
        let mut next = 0u32;
        for start in 0..w * h {
            if label[start] != u32::MAX || state_of(values[start]) != CellState::Free {
                continue;
            }
            label[start] = next;
            stack.push(start);
            let mut size = 0;
            while let Some(i) = stack.pop() {
                size += 1;
                let (c, r) = (i % w, i / w);
                let neighbours = [
                    (c > 0).then(|| i - 1),
                    (c + 1 < w).then(|| i + 1),
                    (r > 0).then(|| i - w),
                    (r + 1 < h).then(|| i + w),
                ];
                for j in neighbours.into_iter().flatten() {
                    if label[j] == u32::MAX && state_of(values[j]) == CellState::Free {
                        label[j] = next;
                        stack.push(j);
                    }
                }
            }
            if size > best.0 {
                best = (size, start);
            }
            next += 1;
        }
        if best.1 == usize::MAX {
            return Err(RegionError::NoFreeCell);
        }
        let frame = grid.frame();
        let (c, r) = (best.1 % w, best.1 / w);
        Self::flood_fill(grid, &[frame.cell_center(c, r)])
    }

    /// A region from a mask over a frame (row 0 = bottom); `None` if the sizes disagree or the
    /// frame has no cell.
    pub fn from_mask(frame: GridFrame, mask: Vec<bool>) -> Option<Self> {
        let cells = frame.width().checked_mul(frame.height());
        (cells.is_some_and(|n| n > 0) && cells == Some(mask.len())).then(|| {
            let cells = mask.iter().filter(|&&m| m).count();
            Self { frame, mask, cells }
        })
    }

    /// The grid geometry.
    pub fn frame(&self) -> &GridFrame {
        &self.frame
    }

    /// One flag per cell, row 0 = bottom.
    pub fn mask(&self) -> &[bool] {
        &self.mask
    }

    /// Number of drivable cells.
    pub fn cell_count(&self) -> usize {
        self.cells
    }

    /// Drivable area, m².
    pub fn area(&self) -> f64 {
        self.cells as f64 * self.frame.resolution() * self.frame.resolution()
    }

    /// True if the cell containing `p` is drivable.
    pub fn contains(&self, p: Point2<f64>) -> bool {
        self.frame
            .cell_of(p)
            .is_some_and(|(c, r)| self.mask[r * self.frame.width() + c])
    }

    /// The region, if no drivable cell lies on the grid's border; else
    /// [`RegionError::OpenToTheBorder`].
    pub fn enclosed(self) -> Result<Self, RegionError> {
        if self.touches_border() {
            Err(RegionError::OpenToTheBorder { cells: self.cells })
        } else {
            Ok(self)
        }
    }

    /// True if a drivable cell lies on the grid's border: the walls do not close the region in.
    pub fn touches_border(&self) -> bool {
        let (w, h) = (self.frame.width(), self.frame.height());
        (0..w).any(|c| self.mask[c] || self.mask[(h - 1) * w + c])
            || (0..h).any(|r| self.mask[r * w] || self.mask[r * w + w - 1])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 7x7 map: a ring of free cells between walls, free outside too.
    fn ring() -> OccupancyGrid {
        let rows = [
            "0000000", "0#####0", "0#...#0", "0#.#.#0", "0#...#0", "0#####0", "0000000",
        ];
        let mut data = Vec::new();
        for row in rows.iter().rev() {
            for ch in row.chars() {
                data.push(match ch {
                    '#' => 100,
                    _ => 0,
                });
            }
        }
        OccupancyGrid::from_values(7, 7, 1.0, [0.0, 0.0, 0.0], data).unwrap()
    }

    #[test]
    fn a_mask_over_a_frame_without_cells_is_refused() {
        for (w, h) in [(0, 3), (3, 0), (0, 0)] {
            let frame = GridFrame::new(w, h, 0.1, [0.0, 0.0, 0.0]);
            assert!(
                DrivableRegion::from_mask(frame, vec![]).is_none(),
                "{w} x {h}"
            );
        }
        let frame = GridFrame::new(2, 2, 0.1, [0.0, 0.0, 0.0]);
        assert!(DrivableRegion::from_mask(frame, vec![true; 3]).is_none());
        let region = DrivableRegion::from_mask(frame, vec![true, false, false, false]).unwrap();
        assert!(region.touches_border());
    }

    #[test]
    fn flood_fill_stays_inside_the_walls() {
        let g = ring();
        let r = DrivableRegion::flood_fill(&g, &[Point2::new(2.5, 2.5)]).unwrap();
        assert_eq!(r.cell_count(), 8);
        assert!(!r.touches_border());
        assert!(!r.contains(Point2::new(0.5, 0.5)));
        let outside = DrivableRegion::flood_fill(&g, &[Point2::new(0.5, 0.5)]).unwrap();
        assert!(outside.touches_border());
        assert_eq!(r.clone().enclosed(), Ok(r.clone()));
        let open = outside.clone().enclosed();
        assert_eq!(open, Err(RegionError::OpenToTheBorder { cells: 24 }));
        assert_eq!(
            open.unwrap_err().to_string(),
            "the drivable region (24 cells) reaches the map's border: is a seed point off the \
             track, or the map's origin wrong?"
        );
        assert_eq!(
            DrivableRegion::largest_free_component(&g)
                .unwrap()
                .cell_count(),
            24
        );
        assert!(matches!(
            DrivableRegion::flood_fill(&g, &[Point2::new(3.5, 3.5), Point2::new(-5.0, 0.0)]),
            Err(RegionError::NoFreeSeed { seeds: 2 })
        ));
    }
}
