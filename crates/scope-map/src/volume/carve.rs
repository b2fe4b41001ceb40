//! The carve of depth integration: per-frame constants in voxel-grid units, the floor
//! footprint of the camera's frustum truncated at `max_range_m`, and the voxel rule applied to
//! every voxel of one column inside it.

use super::*;

/// Per-frame constants of the carve, in voxel-grid units (voxel (i, j, k) spans
/// [i, i+1) × [j, j+1) × [k, k+1); x and z from the map window's corner, y from the lowest
/// layer).
pub(super) struct CarveCtx<'a> {
    /// Camera origin in grid units.
    g0: Vec3,
    /// `camera_from_world` rotation applied to one voxel step along world x, y, z (metres).
    step_cam: [Vec3; 3],
    /// Camera-frame position of the world point at grid coordinate (0, 0, 0) (metres).
    grid0_cam: Vec3,
    k: PinholeIntrinsics,
    depth: &'a [f32],
    range_m: f32,
    margin_m: f32,
    explored_r2: f32,
    width: i32,
    depth_cells: i32,
    layers: usize,
    /// The frustum's apex and the four corners of its far face (planar depth `range_m`),
    /// projected onto the floor: (x, z) in grid units. The frustum's floor footprint is their
    /// convex hull.
    hull: [(f32, f32); 5],
}

/// Slack on a footprint row's span (grid units): the span only selects columns to test, so it
/// may be generous, never short.
const SPAN_SLACK: f32 = 1e-3;

impl<'a> CarveCtx<'a> {
    /// The constants for one frame seen from camera origin `o` (habitat frame, metres) with
    /// world-from-camera rotation `rot`, intrinsics `k` and planar depth `depth` (metres).
    pub(super) fn new(
        map: &FreeSpaceMap,
        o: &Vec3,
        rot: &nalgebra::Rotation3<f32>,
        k: &PinholeIntrinsics,
        depth: &'a [f32],
    ) -> Self {
        let v = map.cfg.voxel_m;
        let x0 = map.window.min.x as f32 * v;
        let z0 = map.window.min.z as f32 * v;
        let y0 = map.floor_y + map.cfg.min_height_m;
        let inv = rot.inverse();
        let range_m = map.cfg.max_range_m;
        let g0 = Vec3::new((o.x - x0) / v, (o.y - y0) / v, (o.z - z0) / v);
        let mut hull = [(g0.x, g0.z); 5];
        let (w, h) = (k.width as f32, k.height as f32);
        for (i, (u, vv)) in [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)]
            .into_iter()
            .enumerate()
        {
            let corner_cam = Vec3::new((u - k.cx) / k.fx, -(vv - k.cy) / k.fy, -1.0) * range_m;
            let p = o + rot * corner_cam;
            hull[i + 1] = ((p.x - x0) / v, (p.z - z0) / v);
        }
        Self {
            g0,
            step_cam: [
                inv * Vec3::new(v, 0.0, 0.0),
                inv * Vec3::new(0.0, v, 0.0),
                inv * Vec3::new(0.0, 0.0, v),
            ],
            grid0_cam: inv * (Vec3::new(x0, y0, z0) - o),
            k: *k,
            depth,
            range_m,
            margin_m: map.cfg.carve_margin_voxels * v,
            explored_r2: (map.cfg.explored_radius_m / v).powi(2),
            width: map.window.width as i32,
            depth_cells: map.window.depth as i32,
            layers: map.layers,
            hull,
        }
    }

    /// The window rows (z indices) whose cell centres the footprint can reach, as a range
    /// clamped to the window (empty when the footprint misses it).
    pub(super) fn rows(&self) -> std::ops::Range<i32> {
        let (lo, hi) = self
            .hull
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p.1), hi.max(p.1))
            });
        let first = ((lo - SPAN_SLACK - 0.5).ceil() as i32).max(0);
        let last = ((hi + SPAN_SLACK - 0.5).floor() as i32).min(self.depth_cells - 1);
        first..(last + 1).max(first)
    }

    /// The columns (x indices) of row `iz` whose cell centres lie in the footprint, clamped to
    /// the window (empty when none do). The footprint is convex and every segment between two
    /// of its five points lies inside it, so the row's centre line crosses it between the
    /// smallest and the largest crossing of those ten segments.
    pub(super) fn span(&self, iz: i32) -> std::ops::Range<i32> {
        let zc = iz as f32 + 0.5;
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for (a, pa) in self.hull.iter().enumerate() {
            for pb in &self.hull[a + 1..] {
                let (da, db) = (pa.1 - zc, pb.1 - zc);
                if da == 0.0 {
                    lo = lo.min(pa.0);
                    hi = hi.max(pa.0);
                }
                if db == 0.0 {
                    lo = lo.min(pb.0);
                    hi = hi.max(pb.0);
                }
                if (da < 0.0) != (db < 0.0) && da != 0.0 && db != 0.0 {
                    let x = pa.0 + (pb.0 - pa.0) * (da / (da - db));
                    lo = lo.min(x);
                    hi = hi.max(x);
                }
            }
        }
        if lo > hi {
            return 0..0;
        }
        let first = ((lo - SPAN_SLACK - 0.5).ceil() as i32).max(0);
        let last = ((hi + SPAN_SLACK - 0.5).floor() as i32).min(self.width - 1);
        first..(last + 1).max(first)
    }

    /// Applies the voxel rule to the voxels of column (`ix`, `iz`): a voxel is carved when its
    /// centre projects into the image at a planar depth below `max_range` and more than the
    /// margin in front of its pixel's depth (a pixel without a surface carves nothing). A
    /// voxel already free is tested again only while it could still mark its cell explored
    /// (carved within `explored_radius_m` horizontally of the camera). Returns the voxels
    /// tested.
    pub(super) fn carve_column(&self, columns: &[AtomicU64], ix: i32, iz: i32) -> usize {
        let col = &columns[iz as usize * self.width as usize + ix as usize];
        let word = col.load(Relaxed);
        let cx = ix as f32 + 0.5 - self.g0.x;
        let cz = iz as f32 + 0.5 - self.g0.z;
        let near = cx * cx + cz * cz <= self.explored_r2;
        let retest = near && word & EXPLORED == 0;
        let (w, h) = (self.k.width as f32, self.k.height as f32);
        let wi = self.k.width as usize;
        // Camera-frame centre of the column's voxel in layer 0, then one layer up per step.
        let mut pc = self.grid0_cam
            + self.step_cam[0] * (ix as f32 + 0.5)
            + self.step_cam[1] * 0.5
            + self.step_cam[2] * (iz as f32 + 0.5);
        let mut carved = 0u64;
        let mut tested = 0usize;
        for layer in 0..self.layers {
            let bit = 1u64 << layer;
            if word & bit == 0 || retest {
                tested += 1;
                let z = -pc.z;
                if z > 1e-4 && z < self.range_m {
                    let pu = self.k.cx + self.k.fx * pc.x / z;
                    let pv = self.k.cy - self.k.fy * pc.y / z;
                    if pu >= 0.0 && pv >= 0.0 && pu < w && pv < h {
                        let d = self.depth[pv as usize * wi + pu as usize];
                        if d > 0.0 && z < d - self.margin_m {
                            carved |= bit;
                        }
                    }
                }
            }
            pc += self.step_cam[1];
        }
        if carved != 0 {
            let set = if near { carved | EXPLORED } else { carved };
            if word & set != set {
                col.fetch_or(set, Relaxed);
            }
        }
        tested
    }
}
