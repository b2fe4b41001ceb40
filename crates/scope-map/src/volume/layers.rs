//! The map's derived 2-D layers (navigable, explored), kept between calls of
//! [`FreeSpaceMap::occupancy`](super::FreeSpaceMap::occupancy) and brought up to date only over
//! the cells the map changed since: integration and moves record the rectangle of cells they may
//! have touched, and a refresh re-reads only the columns inside it (all of them after the map
//! grew, or the first time).

use crate::grid::{Cell, GridWindow};
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};

/// The cached layers and the cells that changed since they were last brought up to date.
#[derive(Debug, Default)]
pub(super) struct DerivedLayers {
    /// The window the layers cover (`None`: not computed yet, or the map grew).
    window: Option<GridWindow>,
    /// Per cell of `window`: the occupancy slice free and the floor slice not.
    pub(super) navigable: Vec<bool>,
    /// Per cell of `window`: explored.
    pub(super) explored: Vec<bool>,
    /// The smallest and largest cell (inclusive) touched since the last refresh.
    dirty: Option<(Cell, Cell)>,
}

impl DerivedLayers {
    /// Records that the cells from `lo` to `hi` (inclusive corners) may have changed.
    pub(super) fn touch(&mut self, lo: Cell, hi: Cell) {
        self.dirty = Some(match self.dirty {
            None => (lo, hi),
            Some((a, b)) => (
                Cell::new(a.x.min(lo.x), a.z.min(lo.z)),
                Cell::new(b.x.max(hi.x), b.z.max(hi.z)),
            ),
        });
    }

    /// Forgets the layers: the next refresh recomputes every cell.
    pub(super) fn invalidate(&mut self) {
        self.window = None;
    }

    /// Brings the layers up to date with `columns` (one word per cell of `window`; layer bits
    /// `nav_bit` and `floor_bit`, and `explored_bit`). Returns how many cells were recomputed.
    pub(super) fn refresh(
        &mut self,
        window: &GridWindow,
        columns: &[AtomicU64],
        nav_bit: u64,
        floor_bit: u64,
        explored_bit: u64,
    ) -> usize {
        let read = |i: usize| {
            let w = columns[i].load(Relaxed);
            (
                w & nav_bit != 0 && w & floor_bit == 0,
                w & explored_bit != 0,
            )
        };
        if self.window != Some(*window) {
            (self.navigable, self.explored) = (0..window.len()).map(read).unzip();
            self.window = Some(*window);
            self.dirty = None;
            return window.len();
        }
        let Some((lo, hi)) = self.dirty.take() else {
            return 0;
        };
        let max = window.max();
        let (x0, x1) = (lo.x.max(window.min.x), hi.x.min(max.x));
        let (z0, z1) = (lo.z.max(window.min.z), hi.z.min(max.z));
        if x0 > x1 || z0 > z1 {
            return 0;
        }
        for z in z0..=z1 {
            let row = (z - window.min.z) as usize * window.width;
            for x in x0..=x1 {
                let i = row + (x - window.min.x) as usize;
                (self.navigable[i], self.explored[i]) = read(i);
            }
        }
        ((x1 - x0 + 1) * (z1 - z0 + 1)) as usize
    }
}
