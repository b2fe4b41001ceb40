//! The free-space voxel volume, the explored layer and the occupancy island (METHOD.md §3).
//!
//! Voxels of `map.voxel_m` (0.1 m) span floor + `min_height_m` (−0.2 m) to floor +
//! `max_height_m` (3.5 m). Every voxel starts unknown, which counts as occupied (the reference's
//! −1); integration only ever turns voxels free (+1): a voxel whose centre lies in the camera
//! frustum, at a planar depth below `max_range_m` (3.0 m) and more than `carve_margin_voxels`
//! (one voxel) in front of the observed depth is carved. That is all the reference's "TSDF" does.
//!
//! **How integration stays O(range³), whatever the house or the resolution.** Instead of
//! projecting every voxel of the house into the image, only the voxels whose centres can lie in
//! the frustum truncated at `max_range_m` are visited: its floor footprint is the convex hull of
//! the camera and the four corners of its far face, and each map row's cells whose centres lie
//! in it are taken column by column (`volume/carve.rs`). Each voxel of such a column is tested
//! exactly as the reference tests it: its centre is projected (its camera-frame position
//! updated incrementally up the column), must land in the image at a planar depth below
//! `max_range_m`, and is compared with the depth of the pixel it lands on; a pixel without a
//! surface (depth 0 or NaN) carves nothing. The result is the rule itself, voxel for voxel
//! up to rounding at exact ties (tested against a brute-force projection of the whole map at
//! 64², 160², 320² and 1280²), at a cost
//! that does not grow with the image: a 120° camera's footprint at 3 m is about 16 m², some
//! 60 k voxels, of which the ones already free are skipped without projecting them. Rows run
//! in parallel with rayon. A column of
//! voxels is one atomic 64-bit word (bit `l` = layer `l` free, bit 63 = the cell explored), set
//! with relaxed `fetch_or` once per column and frame: carving is idempotent and monotone, so the
//! result does not depend on the order or the thread count, and a whole map of 24 × 24 m is
//! 0.46 MB (it stays in cache).
//!
//! Explored: a carved voxel within `explored_radius_m` (1.7 m) horizontally of the camera marks
//! its cell explored; after each move [`FreeSpaceMap::mark_explored_near`] marks navigable cells
//! within 0.7 m; the start disc (0.6 m) is free and explored.
//!
//! Occupancy ([`FreeSpaceMap::occupancy`]): a cell is navigable when its voxel at
//! `occupancy_height_m` (~0.2 m) above the floor is free and its floor voxel (just below the
//! floor surface) is not; the island is the 4-connected set of navigable cells containing the
//! agent. The navigable and explored layers are kept between calls and re-read only over the
//! cells integration and moves touched since (`volume/layers.rs`); the island is grown afresh,
//! over the island only, because a change anywhere can join or cut it.
//!
//! The map grows by itself (in x and z) when a frame could reach beyond it, so its cost follows
//! what the agent has seen, not the house.

use crate::error::MapError;
use crate::grid::{Cell, GridWindow};
use rayon::prelude::*;
use scope_core::config::{AgentConfig, MapConfig};
use scope_core::{PinholeIntrinsics, Point3, Pose, Vec3};
use std::collections::VecDeque;
use std::fmt;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::sync::{Mutex, PoisonError};

/// Bit of a column word that marks the cell explored (layers use bits 0..63).
const EXPLORED: u64 = 1 << 63;

/// What one call of [`FreeSpaceMap::integrate`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct IntegrateStats {
    /// Columns (map cells) whose centres lie in the frustum's floor footprint.
    pub columns: usize,
    /// Voxels of those columns tested against their pixel (the cost of the call; voxels
    /// already free are skipped).
    pub voxel_tests: usize,
}

/// The derived 2D layers of the map at one moment: what frontiers and planning read.
#[derive(Clone, Debug, PartialEq)]
pub struct OccupancyGrid {
    /// The cells the layers cover.
    pub window: GridWindow,
    /// Navigable cells: occupancy slice free, floor slice not free.
    pub navigable: Vec<bool>,
    /// The 4-connected island of navigable cells containing the agent.
    pub island: Vec<bool>,
    /// Explored cells.
    pub explored: Vec<bool>,
    /// The cell the island was grown from (the agent's cell, or the nearest navigable cell).
    pub agent_cell: Cell,
    /// Floor height (metres, habitat y).
    pub floor_y: f32,
}

impl OccupancyGrid {
    /// Number of island cells.
    pub fn island_cells(&self) -> usize {
        self.island.iter().filter(|b| **b).count()
    }

    /// Number of explored island cells.
    pub fn explored_island_cells(&self) -> usize {
        self.island
            .iter()
            .zip(&self.explored)
            .filter(|(i, e)| **i && **e)
            .count()
    }

    /// Whether cell `c` is on the island (false outside the window).
    pub fn on_island(&self, c: Cell) -> bool {
        crate::grid::get(&self.window, &self.island, c)
    }

    /// Whether cell `c` is explored (false outside the window).
    pub fn is_explored(&self, c: Cell) -> bool {
        crate::grid::get(&self.window, &self.explored, c)
    }

    /// The habitat point at the centre of cell `c`, on the floor.
    pub fn cell_center(&self, c: Cell) -> Point3 {
        c.center(self.window.cell_m, self.floor_y)
    }

    /// The cell containing the habitat point `p`.
    pub fn cell_of(&self, p: &Point3) -> Cell {
        self.window.cell_of(p)
    }
}

/// The free-space voxel volume and the explored layer of one episode (see the module doc).
pub struct FreeSpaceMap {
    cfg: MapConfig,
    camera_height_m: f32,
    floor_y: f32,
    window: GridWindow,
    layers: usize,
    floor_layer: usize,
    nav_layer: usize,
    /// One word per cell: bit `l` set = voxel `l` of the column free (unset = unknown/occupied),
    /// bit 63 = the cell is explored. A column fits one cache-friendly word (≤ 63 layers).
    columns: Vec<AtomicU64>,
    /// The navigable and explored layers as of the last [`FreeSpaceMap::occupancy`], with the
    /// cells changed since (behind a mutex so that `occupancy` can take `&self`; uncontended).
    derived: Mutex<DerivedLayers>,
}

impl Clone for FreeSpaceMap {
    fn clone(&self) -> Self {
        Self {
            cfg: self.cfg.clone(),
            camera_height_m: self.camera_height_m,
            floor_y: self.floor_y,
            window: self.window,
            layers: self.layers,
            floor_layer: self.floor_layer,
            nav_layer: self.nav_layer,
            columns: self
                .columns
                .iter()
                .map(|a| AtomicU64::new(a.load(Relaxed)))
                .collect(),
            // A clone computes its layers afresh.
            derived: Mutex::default(),
        }
    }
}

impl fmt::Debug for FreeSpaceMap {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FreeSpaceMap")
            .field("window", &self.window)
            .field("layers", &self.layers)
            .field("floor_y", &self.floor_y)
            .field("cells", &self.columns.len())
            .finish()
    }
}

fn layer_of(height_m: f32, cfg: &MapConfig) -> usize {
    (((height_m - cfg.min_height_m) / cfg.voxel_m) + 1e-3)
        .floor()
        .max(0.0) as usize
}

impl FreeSpaceMap {
    /// A new map for an agent starting at `start` (habitat frame, y = the floor height): a square
    /// of `initial_extent_m` around it, all unknown, except the start disc, which is free (from
    /// the floor to the camera height) and explored.
    ///
    /// # Errors
    /// [`MapError::NotFinite`] for a start with a non-finite coordinate, [`MapError::Layers`]
    /// when the height range holds fewer than 2 or more than 63 voxels.
    pub fn new(cfg: &MapConfig, agent: &AgentConfig, start: &Point3) -> Result<Self, MapError> {
        if !(start.x.is_finite() && start.y.is_finite() && start.z.is_finite()) {
            return Err(MapError::NotFinite {
                what: "start position",
            });
        }
        let layers = ((cfg.max_height_m - cfg.min_height_m) / cfg.voxel_m).round() as usize;
        if !(2..=63).contains(&layers) {
            return Err(MapError::Layers { layers });
        }
        let half = (cfg.initial_extent_m / cfg.voxel_m / 2.0).ceil() as i32;
        let c = Cell::of_xz(start.x, start.z, cfg.voxel_m);
        let side = (2 * half) as usize;
        let window = GridWindow {
            min: Cell::new(c.x - half, c.z - half),
            width: side,
            depth: side,
            cell_m: cfg.voxel_m,
        };
        let mut map = Self {
            cfg: cfg.clone(),
            camera_height_m: agent.camera_height_m,
            floor_y: start.y,
            window,
            layers,
            floor_layer: layer_of(cfg.floor_slice_height_m, cfg).min(layers - 1),
            nav_layer: layer_of(cfg.occupancy_height_m, cfg).min(layers - 1),
            columns: (0..window.len()).map(|_| AtomicU64::new(0)).collect(),
            derived: Mutex::default(),
        };
        map.carve_start_disc(start);
        Ok(map)
    }

    fn carve_start_disc(&mut self, start: &Point3) {
        let r = self.cfg.start_disc_radius_m;
        let top = layer_of(self.camera_height_m, &self.cfg).min(self.layers - 1);
        for c in self.cells_within(start, r) {
            if let Some(i) = self.window.index(c) {
                let mut bits = EXPLORED;
                for l in (self.floor_layer + 1)..=top {
                    bits |= 1 << l;
                }
                self.columns[i].fetch_or(bits, Relaxed);
            }
        }
    }

    /// The derived layers, for a caller that holds the map mutably (no locking).
    fn derived_mut(&mut self) -> &mut DerivedLayers {
        self.derived
            .get_mut()
            .unwrap_or_else(PoisonError::into_inner)
    }

    /// Records that the cells over the floor rectangle `[min_x, max_x] × [min_z, max_z]`
    /// (metres) may have changed.
    fn touch_xz(&mut self, min_x: f32, min_z: f32, max_x: f32, max_z: f32) {
        let v = self.cfg.voxel_m;
        let (lo, hi) = (Cell::of_xz(min_x, min_z, v), Cell::of_xz(max_x, max_z, v));
        self.derived_mut().touch(lo, hi);
    }

    /// Cells whose centre lies within `r` metres (horizontally) of `p`.
    fn cells_within(&self, p: &Point3, r: f32) -> Vec<Cell> {
        let v = self.cfg.voxel_m;
        let c = Cell::of_xz(p.x, p.z, v);
        let n = (r / v).ceil() as i32 + 1;
        let mut out = Vec::new();
        for dz in -n..=n {
            for dx in -n..=n {
                let cell = Cell::new(c.x + dx, c.z + dz);
                let [cx, cz] = cell.center_xz(v);
                if (cx - p.x).powi(2) + (cz - p.z).powi(2) <= r * r {
                    out.push(cell);
                }
            }
        }
        out
    }

    /// The cells the map stores.
    pub fn window(&self) -> &GridWindow {
        &self.window
    }

    /// Floor height (metres, habitat y).
    pub fn floor_y(&self) -> f32 {
        self.floor_y
    }

    /// Number of voxel layers (37 for the defaults).
    pub fn layers(&self) -> usize {
        self.layers
    }

    /// The configuration the map was built with.
    pub fn config(&self) -> &MapConfig {
        &self.cfg
    }

    /// Bytes held by the voxel columns (8 per cell: free bits and the explored bit).
    pub fn heap_bytes(&self) -> usize {
        self.columns.len() * std::mem::size_of::<AtomicU64>()
    }

    /// Whether voxel `layer` of cell `c` is free (false outside the map).
    pub fn is_free(&self, c: Cell, layer: usize) -> bool {
        layer < self.layers
            && self
                .window
                .index(c)
                .is_some_and(|i| self.columns[i].load(Relaxed) & (1 << layer) != 0)
    }

    /// Whether cell `c` is explored (false outside the map).
    pub fn is_explored(&self, c: Cell) -> bool {
        self.window
            .index(c)
            .is_some_and(|i| self.columns[i].load(Relaxed) & EXPLORED != 0)
    }

    /// Whether cell `c` is navigable: occupancy slice free and floor slice not free.
    pub fn is_navigable(&self, c: Cell) -> bool {
        self.is_free(c, self.nav_layer) && !self.is_free(c, self.floor_layer)
    }

    /// Number of free voxels (O(volume); for tests and reports).
    pub fn free_voxels(&self) -> usize {
        self.columns
            .iter()
            .map(|v| (v.load(Relaxed) & !EXPLORED).count_ones() as usize)
            .sum()
    }

    /// Grows the map so that it covers the floor rectangle `[min_x, max_x] × [min_z, max_z]`
    /// (metres), adding `grow_margin_m` on each side that grows.
    ///
    /// # Errors
    /// [`MapError::TooLarge`] when the map would exceed `max_extent_m`.
    pub fn ensure_covers(
        &mut self,
        min_x: f32,
        min_z: f32,
        max_x: f32,
        max_z: f32,
    ) -> Result<(), MapError> {
        let v = self.cfg.voxel_m;
        let lo = Cell::of_xz(min_x, min_z, v);
        let hi = Cell::of_xz(max_x, max_z, v);
        if self.window.contains(lo) && self.window.contains(hi) {
            return Ok(());
        }
        let m = (self.cfg.grow_margin_m / v).ceil() as i32;
        let old = self.window;
        let omax = old.max();
        let nmin = Cell::new(
            if lo.x < old.min.x {
                lo.x - m
            } else {
                old.min.x
            },
            if lo.z < old.min.z {
                lo.z - m
            } else {
                old.min.z
            },
        );
        let nmax = Cell::new(
            if hi.x > omax.x { hi.x + m } else { omax.x },
            if hi.z > omax.z { hi.z + m } else { omax.z },
        );
        let width = (nmax.x - nmin.x + 1) as usize;
        let depth = (nmax.z - nmin.z + 1) as usize;
        let side_m = width.max(depth) as f32 * v;
        if side_m > self.cfg.max_extent_m {
            return Err(MapError::TooLarge {
                side_m,
                limit_m: self.cfg.max_extent_m,
            });
        }
        let window = GridWindow {
            min: nmin,
            width,
            depth,
            cell_m: v,
        };
        let columns: Vec<AtomicU64> = (0..window.len()).map(|_| AtomicU64::new(0)).collect();
        for i in 0..old.len() {
            let Some(j) = window.index(old.cell(i)) else {
                continue;
            };
            columns[j].store(self.columns[i].load(Relaxed), Relaxed);
        }
        tracing::debug!(
            from = ?(old.width, old.depth),
            to = ?(width, depth),
            "map grew"
        );
        self.window = window;
        self.columns = columns;
        self.derived_mut().invalidate();
        Ok(())
    }

    /// Integrates one depth frame (planar depth in metres, row-major, top row first) seen by a
    /// camera at `world_from_camera` (habitat frame, looking along its −z) with intrinsics `k`.
    /// The frame is only read; nothing of it is kept.
    ///
    /// # Errors
    /// [`MapError::BufferSize`] for a depth buffer that does not match `k`,
    /// [`MapError::NotFinite`] for a non-finite pose, [`MapError::CameraOutside`] for a camera
    /// outside the volume's height range, [`MapError::TooLarge`] when the map cannot grow to
    /// cover the frame.
    pub fn integrate(
        &mut self,
        depth_m: &[f32],
        k: &PinholeIntrinsics,
        world_from_camera: &Pose,
    ) -> Result<IntegrateStats, MapError> {
        let (w, h) = (k.width as usize, k.height as usize);
        if depth_m.len() != w * h {
            return Err(MapError::BufferSize {
                channel: "depth",
                width: k.width,
                height: k.height,
                expected: w * h,
                got: depth_m.len(),
            });
        }
        let o = world_from_camera.translation.vector;
        let q = world_from_camera.rotation;
        if !(o.iter().all(|x| x.is_finite()) && q.coords.iter().all(|x| x.is_finite())) {
            return Err(MapError::NotFinite {
                what: "camera pose",
            });
        }
        let cam_h = o.y - self.floor_y;
        if cam_h <= self.cfg.min_height_m || cam_h >= self.cfg.max_height_m {
            return Err(MapError::CameraOutside {
                height_m: cam_h,
                min_m: self.cfg.min_height_m,
                max_m: self.cfg.max_height_m,
            });
        }
        // Farthest horizontal reach of a carved voxel: the longest ray (an image corner) at
        // planar depth max_range.
        let corner = Vec3::new(
            (k.cx.max(k.width as f32 - k.cx)) / k.fx,
            (k.cy.max(k.height as f32 - k.cy)) / k.fy,
            1.0,
        )
        .norm();
        let reach = self.cfg.max_range_m * corner + self.cfg.voxel_m;
        let reached = (o.x - reach, o.z - reach, o.x + reach, o.z + reach);
        self.ensure_covers(reached.0, reached.1, reached.2, reached.3)?;
        self.touch_xz(reached.0, reached.1, reached.2, reached.3);

        let rot = q.to_rotation_matrix();
        let ctx = CarveCtx::new(self, &o, &rot, k, depth_m);
        let isa = scope_core::isa::Isa::detect();
        // Rows of the footprint in parallel; each row's columns one after another.
        let (columns, voxel_tests) = ctx
            .rows()
            .into_par_iter()
            .map(|iz| {
                let span = ctx.span(iz);
                let tests = ctx.carve_row(isa, &self.columns, iz, span.clone());
                (span.len(), tests)
            })
            .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
        Ok(IntegrateStats {
            columns,
            voxel_tests,
        })
    }

    /// After a move: navigable cells within `move_explored_radius_m` of the agent's position
    /// (habitat frame, on the floor) become explored.
    pub fn mark_explored_near(&mut self, agent: &Point3) {
        let r = self.cfg.move_explored_radius_m + self.cfg.voxel_m;
        self.touch_xz(agent.x - r, agent.z - r, agent.x + r, agent.z + r);
        for c in self.cells_within(agent, self.cfg.move_explored_radius_m) {
            if self.is_navigable(c)
                && let Some(i) = self.window.index(c)
            {
                self.columns[i].fetch_or(EXPLORED, Relaxed);
            }
        }
    }

    /// The occupancy layers now, with the island grown from the agent's cell (or, when that cell
    /// is not navigable, from the nearest navigable cell within `start_disc_radius_m`; the island
    /// is empty when there is none).
    pub fn occupancy(&self, agent: &Point3) -> OccupancyGrid {
        let n = self.window.len();
        let (nav_bit, floor_bit) = (1u64 << self.nav_layer, 1u64 << self.floor_layer);
        let mut derived = self.derived.lock().unwrap_or_else(PoisonError::into_inner);
        let recomputed = derived.refresh(&self.window, &self.columns, nav_bit, floor_bit, EXPLORED);
        tracing::trace!(recomputed, cells = n, "occupancy layers refreshed");
        let navigable = derived.navigable.clone();
        let explored = derived.explored.clone();
        drop(derived);
        let mut island = vec![false; n];
        let here = self.window.cell_of(agent);
        let seed = if crate::grid::get(&self.window, &navigable, here) {
            Some(here)
        } else {
            self.cells_within(agent, self.cfg.start_disc_radius_m.max(self.cfg.voxel_m))
                .into_iter()
                .filter(|c| crate::grid::get(&self.window, &navigable, *c))
                .min_by(|a, b| a.dist_cells(here).total_cmp(&b.dist_cells(here)))
        };
        if let Some(s) = seed
            && let Some(si) = self.window.index(s)
        {
            let mut queue = VecDeque::from([s]);
            island[si] = true;
            while let Some(c) = queue.pop_front() {
                for nb in c.neighbours4() {
                    if let Some(j) = self.window.index(nb)
                        && navigable[j]
                        && !island[j]
                    {
                        island[j] = true;
                        queue.push_back(nb);
                    }
                }
            }
        }
        OccupancyGrid {
            window: self.window,
            navigable,
            island,
            explored,
            agent_cell: seed.unwrap_or(here),
            floor_y: self.floor_y,
        }
    }
}

mod carve;
mod layers;
use carve::CarveCtx;
use layers::DerivedLayers;

#[cfg(test)]
pub(crate) mod tests;
