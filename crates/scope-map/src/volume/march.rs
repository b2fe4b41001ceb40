//! The ray march of depth integration: per-frame constants in voxel-grid units and the march
//! of one ray through the voxel columns.

use super::*;

/// Highest ray level of the integration lattice (see [`FreeSpaceMap::integrate`]).
pub(super) const MAX_LEVEL: u32 = 4;

/// Per-frame constants of the ray march, in voxel-grid units.
pub(super) struct MarchCtx<'a> {
    /// Camera origin in grid units (voxel (i, j, k) spans [i, i+1) × ...).
    g0: Vec3,
    /// `camera_from_world` rotation applied to one voxel step along world x, y, z (metres).
    step_cam: [Vec3; 3],
    /// Camera-frame position of the world point at grid coordinate (0, 0, 0) (metres).
    grid0_cam: Vec3,
    k: PinholeIntrinsics,
    depth: &'a [f32],
    voxel_m: f32,
    pub(super) range_m: f32,
    pub(super) margin_m: f32,
    /// Voxel centres at a planar depth below this are carved without reading their pixel:
    /// `min(frame's smallest depth − margin, range)`.
    sure_m: f32,
    explored_r2: f32,
    width: i32,
    depth_cells: i32,
    layers: i32,
    /// Half the voxel diagonal (metres).
    pub(super) half_diag_m: f32,
}

impl<'a> MarchCtx<'a> {
    pub(super) fn new(
        map: &FreeSpaceMap,
        o: &Vec3,
        rot: &nalgebra::Rotation3<f32>,
        k: &PinholeIntrinsics,
        depth: &'a [f32],
        frame_min: f32,
    ) -> Self {
        let v = map.cfg.voxel_m;
        let x0 = map.window.min.x as f32 * v;
        let z0 = map.window.min.z as f32 * v;
        let y0 = map.floor_y + map.cfg.min_height_m;
        let inv = rot.inverse();
        let margin_m = map.cfg.carve_margin_voxels * v;
        Self {
            g0: Vec3::new((o.x - x0) / v, (o.y - y0) / v, (o.z - z0) / v),
            step_cam: [
                inv * Vec3::new(v, 0.0, 0.0),
                inv * Vec3::new(0.0, v, 0.0),
                inv * Vec3::new(0.0, 0.0, v),
            ],
            grid0_cam: inv * (Vec3::new(x0, y0, z0) - o),
            k: *k,
            depth,
            voxel_m: v,
            range_m: map.cfg.max_range_m,
            margin_m,
            sure_m: (frame_min - margin_m).min(map.cfg.max_range_m),
            explored_r2: (map.cfg.explored_radius_m / v).powi(2),
            width: map.window.width as i32,
            depth_cells: map.window.depth as i32,
            layers: map.layers as i32,
            half_diag_m: 0.5 * 3f32.sqrt() * v,
        }
    }

    /// Marches one ray `o + t·dir` (dir has planar depth 1 per unit t) from t = 0 to `t_end` and
    /// applies the voxel rule to every voxel it crosses: the centre projects into the image, its
    /// planar depth is below `max_range` and more than the margin in front of its pixel's depth.
    /// Returns the voxels visited.
    pub(super) fn march(
        &self,
        columns: &[AtomicU64],
        dir: &Vec3,
        t_start: f32,
        t_end: f32,
    ) -> usize {
        let gd = dir / self.voxel_m; // grid units per unit t
        let g0 = self.g0;
        let gs = g0 + gd * t_start;
        let mut idx = [
            gs.x.floor() as i32,
            gs.y.floor() as i32,
            gs.z.floor() as i32,
        ];
        let mut step = [0i32; 3];
        let mut t_max = [f32::INFINITY; 3];
        let mut t_delta = [f32::INFINITY; 3];
        for a in 0..3 {
            if gd[a] > 0.0 {
                step[a] = 1;
                t_max[a] = t_start + (idx[a] as f32 + 1.0 - gs[a]) / gd[a];
                t_delta[a] = 1.0 / gd[a];
            } else if gd[a] < 0.0 {
                step[a] = -1;
                t_max[a] = t_start + (idx[a] as f32 - gs[a]) / gd[a];
                t_delta[a] = -1.0 / gd[a];
            }
        }
        // Camera-frame centre of the current voxel, updated incrementally.
        let mut pc = self.grid0_cam
            + self.step_cam[0] * (idx[0] as f32 + 0.5)
            + self.step_cam[1] * (idx[1] as f32 + 0.5)
            + self.step_cam[2] * (idx[2] as f32 + 0.5);
        let (w, h) = (self.k.width as f32, self.k.height as f32);
        let wi = self.k.width as usize;
        let mut t = t_start;
        let mut visits = 0usize;
        while t < t_end {
            let [ix, iy, iz] = idx;
            if ix < 0
                || iz < 0
                || ix >= self.width
                || iz >= self.depth_cells
                || iy < 0
                || iy >= self.layers
            {
                break;
            }
            visits += 1;
            let cell = iz as usize * self.width as usize + ix as usize;
            let col = &columns[cell];
            let word = col.load(Relaxed);
            let bit = 1u64 << iy;
            let cx = ix as f32 + 0.5 - g0.x;
            let cz = iz as f32 + 0.5 - g0.z;
            let near = cx * cx + cz * cz <= self.explored_r2;
            let free = word & bit != 0;
            // Carving only ever frees voxels: a free voxel needs the test again only when it
            // could still mark its cell explored.
            if !free || (near && word & EXPLORED == 0) {
                let z = -pc.z;
                if z > 1e-4 && z < self.range_m {
                    let pu = self.k.cx + self.k.fx * pc.x / z;
                    let pv = self.k.cy - self.k.fy * pc.y / z;
                    if pu >= 0.0 && pv >= 0.0 && pu < w && pv < h {
                        let carve = z < self.sure_m || {
                            let d = self.depth[pv as usize * wi + pu as usize];
                            d > 0.0 && z < d - self.margin_m
                        };
                        if carve {
                            let set = if near { bit | EXPLORED } else { bit };
                            if word & set != set {
                                col.fetch_or(set, Relaxed);
                            }
                        }
                    }
                }
            }
            // Step along the axis whose boundary comes first.
            let a = if t_max[0] < t_max[1] {
                if t_max[0] < t_max[2] { 0 } else { 2 }
            } else if t_max[1] < t_max[2] {
                1
            } else {
                2
            };
            t = t_max[a];
            t_max[a] += t_delta[a];
            idx[a] += step[a];
            if step[a] > 0 {
                pc += self.step_cam[a];
            } else {
                pc -= self.step_cam[a];
            }
        }
        visits
    }
}
