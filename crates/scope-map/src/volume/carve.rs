//! The carve of depth integration: per-frame constants in voxel-grid units, the floor
//! footprint of the camera's frustum truncated at `max_range_m`, and the voxel rule applied to
//! every voxel of one column inside it.
//!
//! The rule has two builds, picked per frame by [`Isa`]: the portable one walks a column layer
//! by layer ([`CarveCtx::carve_column`]); the AVX2 one tests eight layers at once, gathering
//! their pixels' depths. Both accumulate the voxel centres up the column in the same order and
//! do the same arithmetic per voxel, so they carve the same voxels (a test compares them).

use super::*;
use scope_core::isa::Isa;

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

/// One column of the map as the carve sees it: its word of free bits (and the explored bit)
/// when the frame began with it, whether its cell lies within the explored radius of the
/// camera, and whether its free voxels are tested again (they could still mark it explored).
struct Column<'c> {
    cell: &'c AtomicU64,
    word: u64,
    near: bool,
    retest: bool,
}

impl Column<'_> {
    /// Sets the `carved` voxels free (and the cell explored when it is near), writing only
    /// when that changes the word.
    fn commit(&self, carved: u64) {
        if carved != 0 {
            let set = if self.near { carved | EXPLORED } else { carved };
            if self.word & set != set {
                self.cell.fetch_or(set, Relaxed);
            }
        }
    }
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

    /// Column (`ix`, `iz`) as both builds of the rule start it.
    fn column<'c>(&self, columns: &'c [AtomicU64], ix: i32, iz: i32) -> Column<'c> {
        let cell = &columns[iz as usize * self.width as usize + ix as usize];
        let word = cell.load(Relaxed);
        let cx = ix as f32 + 0.5 - self.g0.x;
        let cz = iz as f32 + 0.5 - self.g0.z;
        let near = cx * cx + cz * cz <= self.explored_r2;
        Column {
            cell,
            word,
            near,
            retest: near && word & EXPLORED == 0,
        }
    }

    /// The camera-frame centre of column (`ix`, `iz`)'s voxel in layer 0 (metres); a layer up
    /// is `step_cam[1]` more, added one layer at a time by both builds.
    fn layer0_centre(&self, ix: i32, iz: i32) -> Vec3 {
        self.grid0_cam
            + self.step_cam[0] * (ix as f32 + 0.5)
            + self.step_cam[1] * 0.5
            + self.step_cam[2] * (iz as f32 + 0.5)
    }

    /// Applies the voxel rule to the columns `span` of row `iz` with build `isa` (decided by
    /// the caller, once per frame); returns the voxels tested.
    pub(super) fn carve_row(
        &self,
        isa: Isa,
        columns: &[AtomicU64],
        iz: i32,
        span: std::ops::Range<i32>,
    ) -> usize {
        match isa {
            // The gather's offsets are `i32`, and a column's layers fit one 64-lane buffer.
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `Isa::detect` found AVX2, the only feature the function enables.
            Isa::Avx2 if self.depth.len() <= i32::MAX as usize && self.layers <= 64 => unsafe {
                span.map(|ix| self.carve_column_avx2(columns, ix, iz)).sum()
            },
            _ => span.map(|ix| self.carve_column(columns, ix, iz)).sum(),
        }
    }

    /// [`Self::carve_column`] eight layers at a time: the same voxel centres (accumulated up
    /// the column in the same order), the same projection and comparisons per lane, the
    /// pixel's depth gathered for the lanes that land in the image.
    ///
    /// # Safety
    /// The CPU must support AVX2; `self.depth.len() ≤ i32::MAX` and `self.layers ≤ 64`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn carve_column_avx2(&self, columns: &[AtomicU64], ix: i32, iz: i32) -> usize {
        use std::arch::x86_64::*;
        let column = self.column(columns, ix, iz);
        let (word, retest) = (column.word, column.retest);
        let all = if self.layers == 64 {
            u64::MAX
        } else {
            (1u64 << self.layers) - 1
        };
        let wanted = if retest { all } else { !word & all };
        if wanted == 0 {
            return 0;
        }
        // The column's voxel centres in the camera frame, layer by layer (lanes past the top
        // layer stay at z = 0, which no test passes).
        let (mut xs, mut ys, mut zs) = ([0f32; 64], [0f32; 64], [0f32; 64]);
        let mut pc = self.layer0_centre(ix, iz);
        for layer in 0..self.layers {
            (xs[layer], ys[layer], zs[layer]) = (pc.x, pc.y, pc.z);
            pc += self.step_cam[1];
        }
        let k = &self.k;
        let splat = _mm256_set1_ps;
        let (fx, fy, kcx, kcy) = (splat(k.fx), splat(k.fy), splat(k.cx), splat(k.cy));
        let (w, h) = (splat(k.width as f32), splat(k.height as f32));
        let (near_z, range, margin) = (splat(1e-4), splat(self.range_m), splat(self.margin_m));
        let (zero, sign) = (_mm256_setzero_ps(), splat(-0.0));
        let wi = _mm256_set1_epi32(k.width as i32);
        let mut carved = 0u64;
        for block in (0..self.layers).step_by(8) {
            // SAFETY: `block + 8 ≤ 64`, inside the three buffers.
            let (x, y, z) = unsafe {
                (
                    _mm256_loadu_ps(xs.as_ptr().add(block)),
                    _mm256_loadu_ps(ys.as_ptr().add(block)),
                    _mm256_xor_ps(_mm256_loadu_ps(zs.as_ptr().add(block)), sign),
                )
            };
            let in_range = _mm256_and_ps(
                _mm256_cmp_ps::<_CMP_GT_OQ>(z, near_z),
                _mm256_cmp_ps::<_CMP_LT_OQ>(z, range),
            );
            let pu = _mm256_add_ps(kcx, _mm256_div_ps(_mm256_mul_ps(fx, x), z));
            let pv = _mm256_sub_ps(kcy, _mm256_div_ps(_mm256_mul_ps(fy, y), z));
            let inside = _mm256_and_ps(
                _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_GE_OQ>(pu, zero),
                    _mm256_cmp_ps::<_CMP_GE_OQ>(pv, zero),
                ),
                _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_LT_OQ>(pu, w),
                    _mm256_cmp_ps::<_CMP_LT_OQ>(pv, h),
                ),
            );
            let seen = _mm256_and_ps(in_range, inside);
            // Truncation, as `as usize` of the portable build for pixels inside the image.
            let pixel = _mm256_add_epi32(
                _mm256_mullo_epi32(_mm256_cvttps_epi32(pv), wi),
                _mm256_cvttps_epi32(pu),
            );
            // SAFETY: only lanes that land inside the image (so below `depth.len()`) are read.
            let d =
                unsafe { _mm256_mask_i32gather_ps::<4>(zero, self.depth.as_ptr(), pixel, seen) };
            let hit = _mm256_and_ps(
                seen,
                _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_GT_OQ>(d, zero),
                    _mm256_cmp_ps::<_CMP_LT_OQ>(z, _mm256_sub_ps(d, margin)),
                ),
            );
            carved |= u64::from(_mm256_movemask_ps(hit) as u8) << block;
        }
        column.commit(carved & wanted);
        wanted.count_ones() as usize
    }

    /// Applies the voxel rule to the voxels of column (`ix`, `iz`): a voxel is carved when its
    /// centre projects into the image at a planar depth below `max_range` and more than the
    /// margin in front of its pixel's depth (a pixel without a surface carves nothing). A
    /// voxel already free is tested again only while it could still mark its cell explored
    /// (carved within `explored_radius_m` horizontally of the camera). Returns the voxels
    /// tested.
    pub(super) fn carve_column(&self, columns: &[AtomicU64], ix: i32, iz: i32) -> usize {
        let column = self.column(columns, ix, iz);
        let (word, retest) = (column.word, column.retest);
        let (w, h) = (self.k.width as f32, self.k.height as f32);
        let wi = self.k.width as usize;
        // Camera-frame centre of the column's voxel in layer 0, then one layer up per step.
        let mut pc = self.layer0_centre(ix, iz);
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
        column.commit(carved);
        tested
    }
}
