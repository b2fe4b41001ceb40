//! Unexplored-neighbour counts, the per-cell quantity frontier cells are picked by: computed in
//! one pass over a grid ([`unexplored_counts`]), or kept from grid to grid and updated only
//! around the cells whose explored flag changed ([`UnexploredCounts`]).

use crate::grid::GridWindow;
use crate::volume::OccupancyGrid;

/// Unexplored-neighbour count (0–8) of every cell of `occ`, row-major; cells outside the window
/// count as unexplored. One pass over the window.
pub fn unexplored_counts(occ: &OccupancyGrid) -> Vec<u8> {
    let (w, d) = (occ.window.width, occ.window.depth);
    // Padded unexplored mask: one cell of border, all unexplored.
    let pw = w + 2;
    let mut pad = vec![1u8; pw * (d + 2)];
    for z in 0..d {
        for x in 0..w {
            pad[(z + 1) * pw + x + 1] = u8::from(!occ.explored[z * w + x]);
        }
    }
    let mut out = vec![0u8; w * d];
    for z in 0..d {
        let (r0, r1, r2) = (z * pw, (z + 1) * pw, (z + 2) * pw);
        for x in 0..w {
            out[z * w + x] = pad[r0 + x]
                + pad[r0 + x + 1]
                + pad[r0 + x + 2]
                + pad[r1 + x]
                + pad[r1 + x + 2]
                + pad[r2 + x]
                + pad[r2 + x + 1]
                + pad[r2 + x + 2];
        }
    }
    out
}

/// Unexplored-neighbour counts kept from one occupancy grid to the next of the same map: when
/// the window is unchanged, only the neighbours of cells whose explored flag flipped are
/// updated (finding them is a comparison of the two explored layers, which runs at memory
/// speed); otherwise the counts are computed afresh.
#[derive(Clone, Debug, Default)]
pub(crate) struct UnexploredCounts {
    /// The window the counts cover (`None` before the first grid).
    window: Option<GridWindow>,
    /// The explored layer the counts were computed from.
    explored: Vec<bool>,
    /// Per cell, how many of its 8 neighbours are unexplored (outside the window: unexplored).
    counts: Vec<u8>,
}

impl UnexploredCounts {
    /// Brings the counts up to date with `occ` and returns them (row-major over its window).
    pub(crate) fn update(&mut self, occ: &OccupancyGrid) -> &[u8] {
        if self.window != Some(occ.window) || self.explored.len() != occ.explored.len() {
            self.counts = unexplored_counts(occ);
            self.explored.clone_from(&occ.explored);
            self.window = Some(occ.window);
            return &self.counts;
        }
        let (w, d) = (occ.window.width, occ.window.depth);
        const CHUNK: usize = 64;
        for (c, (old, new)) in self
            .explored
            .chunks_mut(CHUNK)
            .zip(occ.explored.chunks(CHUNK))
            .enumerate()
        {
            if old == new {
                continue;
            }
            for (k, (o, n)) in old.iter_mut().zip(new).enumerate() {
                if o == n {
                    continue;
                }
                *o = *n;
                let i = c * CHUNK + k;
                let (x, z) = ((i % w) as isize, (i / w) as isize);
                for dz in -1..=1isize {
                    for dx in -1..=1isize {
                        let (nx, nz) = (x + dx, z + dz);
                        if (dx, dz) == (0, 0)
                            || nx < 0
                            || nz < 0
                            || nx >= w as isize
                            || nz >= d as isize
                        {
                            continue;
                        }
                        let j = nz as usize * w + nx as usize;
                        // Explored now: one unexplored neighbour fewer; unexplored again: one more.
                        if *n {
                            self.counts[j] -= 1;
                        } else {
                            self.counts[j] += 1;
                        }
                    }
                }
            }
        }
        &self.counts
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Cell;
    use proptest::prelude::*;

    fn grid(w: usize, d: usize, explored: Vec<bool>) -> OccupancyGrid {
        OccupancyGrid {
            window: GridWindow {
                min: Cell::new(-3, 5),
                width: w,
                depth: d,
                cell_m: 0.1,
            },
            navigable: vec![true; w * d],
            island: vec![true; w * d],
            explored,
            agent_cell: Cell::new(0, 0),
            floor_y: 0.0,
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// Grids of one window whose explored cells grow and (for the sake of it) shrink, then
        /// a grid of another window: the kept counts always equal the counts computed afresh.
        #[test]
        fn kept_counts_equal_counts_computed_afresh(
            w in 1usize..24, d in 1usize..24,
            flips in proptest::collection::vec(proptest::collection::vec(any::<u16>(), 0..40), 1..6),
        ) {
            let mut kept = UnexploredCounts::default();
            let mut explored = vec![false; w * d];
            for step in &flips {
                for f in step {
                    let i = *f as usize % (w * d);
                    explored[i] = !explored[i];
                }
                let occ = grid(w, d, explored.clone());
                prop_assert_eq!(kept.update(&occ), &unexplored_counts(&occ)[..]);
            }
            let bigger = grid(w + 1, d, vec![true; (w + 1) * d]);
            prop_assert_eq!(kept.update(&bigger), &unexplored_counts(&bigger)[..]);
        }
    }
}
