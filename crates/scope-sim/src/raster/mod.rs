//! The rasterizer: the same views as the ray caster (RGB, planar depth, instance ids) by
//! projecting the scene's triangles instead of casting a ray per pixel.
//!
//! [`Rasterizer::from_parts`] triangulates the scene's parts once (boxes: 12 triangles; upright
//! cylinders: prisms over a regular polygon of `render.raster_cylinder_segments` sides, whose
//! side facets remember the axis so they shade with the true radial normal). A view then runs in
//! three passes, all on the caller's buffers (no frame-sized allocation):
//!
//! 1. **Set-up**, in parallel over triangles: each triangle goes to the camera frame (looking
//!    along −z, x right, y up), is clipped against the near plane ([`NEAR_M`]) and projected to
//!    pixel coordinates (`u = cx + fx·x/d`, `v = cy − fy·y/d`, `d = −z` the planar depth; pixel
//!    `(i, j)` has its centre at `(i + 0.5, j + 0.5)`, as [`PinholeIntrinsics::ray_dir`]). Its
//!    inverse depth is the affine function `1/d = A·u + B·v + C` of the pixel coordinates,
//!    worked out from the plane of the triangle, so a pixel's depth is exactly the distance to
//!    the plane along the pixel's centre ray — what the ray caster reports.
//! 2. **Binning** into bands of [`BAND_ROWS`] rows.
//! 3. **Scan conversion**, in parallel over bands: per row, the span between the two edges a
//!    triangle crosses at the row's pixel centres, half-open on the right and at the bottom (a
//!    crossing is computed from the edge's upper end point whichever triangle asks, so two
//!    triangles sharing an edge cover every pixel centre on it exactly once); a depth test on
//!    `1/d` (nearest wins; a tie keeps the triangle drawn first). The depth plane holds `1/d` and
//!    the instance plane the triangle's number until the band is shaded: then the world point
//!    (camera origin + `d`·`R·(x, y, −1)`) and the normal (turned to face the camera) go through
//!    the ray caster's own shading (`render::Shading`), so a surface has the same colour both
//!    ways. A flat triangle's shading depends only on which side the camera sees, so each
//!    side keeps the palette of its 256 colours (one per texel value) from the first view that
//!    draws it on: a pixel of a flat triangle costs its depth, two texture coordinates, a
//!    texel and a palette entry.
//!
//! Before set-up, whole parts are culled by their bounding spheres against the near plane, the
//! range and the image's four side planes. The triangle list and band bins live in a per-thread
//! scratch reused from view to view.
//!
//! Back faces are culled per part: from outside a convex part its back faces lie behind its
//! front faces, so they are skipped; from inside one (or within the near plane's distance of
//! it), as with the ray caster (whose shapes report where a ray leaves them when it starts
//! inside), the nearest surface along the pixel's ray is seen, whichever way it faces. Surfaces
//! farther than `max_range_m` are misses, as are pixels nothing covers: the miss depth,
//! instance 0, black.

use crate::gltf_io::mesh::TriMesh;
use crate::render::{Palette, Shading, texel};
use crate::scene::Material;
use crate::shapes::{Part, Primitive};
use rayon::prelude::*;
use scope_core::camera::PinholeIntrinsics;
use scope_core::config::RenderConfig;
use scope_core::ids::InstanceId;
use scope_core::isa::Isa;
use scope_core::runs::run_length;
use scope_core::world::FrameBuffers;
use std::sync::OnceLock;

/// The near clipping plane (metres of planar depth): nothing nearer is drawn.
pub const NEAR_M: f32 = 0.005;

/// Rows per band of the scan conversion (the unit of parallel work).
pub const BAND_ROWS: usize = 16;

/// How a triangle's shading normal is found.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Normal {
    /// A flat face: this unit normal.
    Flat([f32; 3]),
    /// The side of an upright cylinder with its axis at `(x, z)`: the radial direction of the
    /// hit point, as the ray caster's exact cylinder gives it.
    Radial([f32; 2]),
}

/// One triangle of the scene (metres, habitat frame) with what it renders as.
#[derive(Clone, Copy, Debug)]
struct Tri {
    p: [[f32; 3]; 3],
    /// The plane's unit normal (either side).
    plane_n: [f32; 3],
    /// The plane's normal pointing out of the (convex) part.
    outward: [f32; 3],
    normal: Normal,
    instance: InstanceId,
    rgb: [u8; 3],
    material: Material,
}

/// One edge of a screen triangle, from its upper end point (smaller `v`, then smaller `u`) to
/// its lower one: where it crosses row `py` is `u_top + (py − v_top) · slope` for `py` in
/// `[v_top, v_bottom)`. Every triangle sharing the edge works out the same numbers.
#[derive(Clone, Copy, Debug)]
struct Edge {
    u_top: f32,
    v_top: f32,
    v_bottom: f32,
    /// `Δu / Δv` (not finite for a horizontal edge, which crosses no row).
    slope: f32,
}

impl Edge {
    fn new(u0: f32, v0: f32, u1: f32, v1: f32) -> Self {
        let ((ua, va), (ub, vb)) = if (v0, u0) <= (v1, u1) {
            ((u0, v0), (u1, v1))
        } else {
            ((u1, v1), (u0, v0))
        };
        Self {
            u_top: ua,
            v_top: va,
            v_bottom: vb,
            slope: (ub - ua) / (vb - va),
        }
    }

    /// Where the edge crosses the row through `py`, `None` unless `py` lies in
    /// `[v_top, v_bottom)`.
    #[inline]
    fn crossing(&self, py: f32) -> Option<f32> {
        (self.v_top <= py && py < self.v_bottom)
            .then_some(self.u_top + (py - self.v_top) * self.slope)
    }
}

/// A triangle of the current view, projected (pixel coordinates) and ready to scan.
#[derive(Clone, Copy, Debug)]
struct ScreenTri {
    /// The three edges, in pixel coordinates `(u, v)`.
    edges: [Edge; 3],
    /// Inverse planar depth `1/d = a·u + b·v + c`.
    a: f32,
    b: f32,
    c: f32,
    /// Index of the scene triangle.
    tri: u32,
    /// First and one-past-last pixel row it may cover.
    rows: (u32, u32),
}

/// The per-view working lists, kept per thread so that a view allocates nothing once the lists
/// have grown to the scene's size.
#[derive(Default)]
struct Scratch {
    /// The view's screen triangles.
    screen: Vec<ScreenTri>,
    /// Per band, the screen triangles that may cover it.
    bins: Vec<Vec<u32>>,
}

thread_local! {
    static SCRATCH: std::cell::Cell<Scratch> = std::cell::Cell::new(Scratch::default());
}

/// A camera, as the set-up pass needs it.
#[derive(Clone, Copy, Debug)]
pub(crate) struct View<'a> {
    /// Camera position (metres, habitat frame).
    pub origin: [f32; 3],
    /// `world_from_camera` rotation, row-major.
    pub rot: &'a [[f32; 3]; 3],
    /// The pinhole.
    pub k: &'a PinholeIntrinsics,
    /// Farthest planar depth drawn (metres).
    pub max_range_m: f32,
    /// Depth written where nothing is seen (metres).
    pub miss_depth_m: f32,
}

/// The scene's triangles (see the module docs), with the shading they are drawn with. Shared
/// between threads.
#[derive(Clone, Debug)]
pub struct Rasterizer {
    tris: Vec<Tri>,
    /// Per part: its solid, bounding sphere and triangles.
    parts: Vec<PartBounds>,
    shading: Shading,
    palettes: Palettes,
}

/// Per triangle and side, the palette of the flat surface it shows from that side (a flat
/// triangle's shading depends on its normal turned towards the camera, not on the view), made
/// the first time a view draws it and kept for every later view. Side 0 is the plane normal's
/// own side, side 1 the other.
#[derive(Clone, Default)]
struct Palettes(Vec<[OnceLock<Box<Palette>>; 2]>);

impl std::fmt::Debug for Palettes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let made = self
            .0
            .iter()
            .flatten()
            .filter(|p| p.get().is_some())
            .count();
        write!(f, "Palettes({made} made for {} triangles)", self.0.len())
    }
}

/// A part as the per-view culling sees it.
#[derive(Clone, Debug)]
struct PartBounds {
    solid: Primitive,
    /// Bounding sphere: centre (metres, habitat frame) and radius (metres).
    centre: [f32; 3],
    radius: f32,
    /// Its triangles (indices into the triangle list).
    tris: std::ops::Range<u32>,
}

/// One band of rows of a frame being drawn: its first row, the row width (pixels) and its
/// slices of the three planes.
struct Band<'a> {
    row0: usize,
    w: usize,
    rgb: &'a mut [u8],
    depth: &'a mut [f32],
    inst: &'a mut [u32],
}

impl Rasterizer {
    /// Triangulates `parts`, to be drawn with the light and textures of `cfg`; cylinders become
    /// prisms over `cfg.raster_cylinder_segments` sides (at least 3).
    pub fn from_parts(parts: &[Part], cfg: &RenderConfig) -> Self {
        let cylinder_segments = cfg.raster_cylinder_segments;
        let mut tris = Vec::new();
        let mut bounds = Vec::with_capacity(parts.len());
        for part in parts {
            let first = tris.len() as u32;
            // The part's box: its centre is the solid's, its half diagonal a bounding radius.
            let (lo, hi) = part.primitive.aabb();
            let centre = [0, 1, 2].map(|i| (lo[i] + hi[i]) / 2.0);
            let radius = (0..3)
                .map(|i| (hi[i] - lo[i]) * (hi[i] - lo[i]) / 4.0)
                .sum::<f32>()
                .sqrt();
            let mut mesh = TriMesh::default();
            let axis = match part.primitive {
                Primitive::Box {
                    center,
                    half_extents,
                } => {
                    mesh.push_box(center, half_extents);
                    None
                }
                Primitive::Cylinder {
                    center,
                    half_height,
                    radius,
                } => {
                    mesh.push_cylinder(center, half_height, radius, cylinder_segments);
                    Some([center[0], center[2]])
                }
            };
            for corner in mesh.indices.chunks_exact(3) {
                let p = [0, 1, 2].map(|c| mesh.positions[corner[c] as usize]);
                let n = mesh.normals[corner[0] as usize];
                let Some(plane_n) = plane_normal(&p) else {
                    continue; // a degenerate triangle covers nothing
                };
                let normal = match axis {
                    Some(xz) if n[1] == 0.0 => Normal::Radial(xz),
                    _ => Normal::Flat(n),
                };
                // Convex parts: the plane faces out when it faces away from the centre.
                let centroid = [0, 1, 2].map(|i| (p[0][i] + p[1][i] + p[2][i]) / 3.0);
                let out = (0..3)
                    .map(|i| plane_n[i] * (centroid[i] - centre[i]))
                    .sum::<f32>();
                let outward = if out >= 0.0 {
                    plane_n
                } else {
                    plane_n.map(|c| -c)
                };
                tris.push(Tri {
                    p,
                    plane_n,
                    outward,
                    normal,
                    instance: part.instance,
                    rgb: part.rgb,
                    material: part.material,
                });
            }
            bounds.push(PartBounds {
                solid: part.primitive,
                centre,
                radius,
                tris: first..tris.len() as u32,
            });
        }
        Self {
            palettes: Palettes(vec![Default::default(); tris.len()]),
            tris,
            parts: bounds,
            shading: Shading::new(cfg),
        }
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.tris.len()
    }

    /// Renders `view` into `out` (sizes already checked against `view.k`).
    pub(crate) fn render(&self, view: &View<'_>, out: FrameBuffers<'_>) {
        let k = view.k;
        let (w, h) = (k.width as usize, k.height as usize);
        // This thread's scratch, taken out for the view (a render nested in this one, run by
        // rayon on the same thread while it waits, finds an empty one and allocates its own).
        let mut scratch = SCRATCH.take();
        let Scratch { screen, bins } = &mut scratch;
        screen.clear();
        let planes = frustum_planes(k);
        for part in &self.parts {
            if !part_in_view(part, &planes, view) {
                continue;
            }
            let inside = part.solid.contains(view.origin, NEAR_M);
            for i in part.tris.clone() {
                let t = &self.tris[i as usize];
                if inside || !faces_away(t, &view.origin) {
                    screen.extend(project(t, i, view));
                }
            }
        }
        let bands = h.div_ceil(BAND_ROWS);
        bins.resize_with(bands, Vec::new);
        bins.iter_mut().for_each(Vec::clear);
        for (i, s) in screen.iter().enumerate() {
            let (r0, r1) = s.rows;
            if r0 >= r1 {
                continue;
            }
            let (b0, b1) = (r0 as usize / BAND_ROWS, (r1 as usize - 1) / BAND_ROWS);
            for bin in &mut bins[b0..=b1.min(bands - 1)] {
                bin.push(i as u32);
            }
        }
        let FrameBuffers {
            rgb,
            depth_m,
            instance,
        } = out;
        let isa = Isa::detect();
        rgb.par_chunks_mut(3 * w * BAND_ROWS)
            .zip(depth_m.par_chunks_mut(w * BAND_ROWS))
            .zip(instance.par_chunks_mut(w * BAND_ROWS))
            .zip(bins.par_iter())
            .enumerate()
            .for_each(|(band, (((rgb, depth), inst), bin))| {
                let b = Band {
                    row0: band * BAND_ROWS,
                    w,
                    rgb,
                    depth,
                    inst,
                };
                let tris = bin.iter().map(|&s| &screen[s as usize]);
                match isa {
                    #[cfg(target_arch = "x86_64")]
                    // SAFETY: `Isa::detect` found AVX2, the only feature the function enables.
                    Isa::Avx2 => unsafe { self.draw_band_avx2(view, b, tris) },
                    Isa::Portable => self.draw_band(view, b, tris),
                }
            });
        SCRATCH.set(scratch);
    }

    /// [`Self::draw_band`] compiled for AVX2 (8 lanes of `f32`, where the portable build has
    /// SSE2's 4): the same arithmetic, lane for lane, so the same bytes.
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn draw_band_avx2<'s>(
        &self,
        view: &View<'_>,
        b: Band<'_>,
        tris: impl Iterator<Item = &'s ScreenTri>,
    ) {
        self.draw_band(view, b, tris);
    }

    /// Draws one band: scans its triangles into `1/d` and triangle numbers, then shades it.
    #[inline(always)]
    fn draw_band<'s>(
        &self,
        view: &View<'_>,
        b: Band<'_>,
        tris: impl Iterator<Item = &'s ScreenTri>,
    ) {
        let Band {
            row0,
            w,
            rgb,
            depth,
            inst,
        } = b;
        let rows = depth.len() / w;
        depth.fill(0.0);
        inst.fill(0);
        for s in tris {
            scan(s, row0, rows, w, depth, inst);
        }
        self.shade_band(view, row0, w, rgb, depth, inst);
    }

    /// Turns a scanned band (`1/d` and triangle number + 1 per pixel) into depth, instance ids
    /// and colour, row by row: first the depth of every pixel (one pass the compiler
    /// vectorises), then run by run of pixels of one triangle, which share one palette when
    /// the triangle is flat: per pixel only the two texture coordinates, a texel and its colour
    /// in the palette are looked up.
    #[inline(always)] // into each of `draw_band`'s builds
    fn shade_band(
        &self,
        view: &View<'_>,
        row0: usize,
        w: usize,
        rgb: &mut [u8],
        depth: &mut [f32],
        inst: &mut [u32],
    ) {
        let shading = &self.shading;
        let (k, rot, o) = (view.k, view.rot, view.origin);
        let col = [rot[0][0], rot[1][0], rot[2][0]];
        let (inv_fx, cx) = (1.0 / k.fx, k.cx);
        let (range, miss) = (view.max_range_m, view.miss_depth_m);
        for (r, ((rgb_row, depth_row), inst_row)) in rgb
            .chunks_exact_mut(3 * w)
            .zip(depth.chunks_exact_mut(w))
            .zip(inst.chunks_exact_mut(w))
            .enumerate()
        {
            // Depth; pixels nothing covers within the range become misses (number 0).
            for (d, id) in depth_row.iter_mut().zip(inst_row.iter_mut()) {
                let inv = *d;
                let hit = (*id != 0) & (inv * range >= 1.0);
                *d = if hit { 1.0 / inv } else { miss };
                *id = if hit { *id } else { 0 };
            }
            let y = k.ray_dir(0, (row0 + r) as u32).y;
            let row = [0, 1, 2].map(|i| rot[i][1] * y - rot[i][2]);
            let dir_at = |u: usize| {
                let x = (u as f32 + 0.5 - cx) * inv_fx;
                [0, 1, 2].map(|i| col[i] * x + row[i])
            };
            let mut start = 0;
            while start < w {
                let number = inst_row[start];
                let end = start + run_length(&inst_row[start..]);
                let px = &mut rgb_row[3 * start..3 * end];
                let (ds, ids) = (&depth_row[start..end], &mut inst_row[start..end]);
                if number == 0 {
                    px.fill(0);
                    start = end;
                    continue;
                }
                let t = &self.tris[number as usize - 1];
                ids.fill(t.instance.0);
                match t.normal {
                    Normal::Flat(n) => {
                        let side = usize::from(turns(n, &dir_at(start)));
                        let n = if side == 1 { n.map(|c| -c) } else { n };
                        let s = shading.surface(t.rgb, t.material, n);
                        let palette =
                            self.palettes.0[number as usize - 1][side].get_or_init(|| s.palette());
                        let table = s.table();
                        let (ia, ib) = s.axes();
                        let (ca, cb) = (col[ia] * inv_fx, col[ib] * inv_fx);
                        let (ra, rb) = (
                            row[ia] + col[ia] * (0.5 - cx) * inv_fx,
                            row[ib] + col[ib] * (0.5 - cx) * inv_fx,
                        );
                        // In batches: the texel of every pixel first (a loop that
                        // vectorises), then the colours.
                        const BATCH: usize = 64;
                        let mut texels = [0usize; BATCH];
                        for (b, (pxs, tois)) in
                            px.chunks_mut(3 * BATCH).zip(ds.chunks(BATCH)).enumerate()
                        {
                            let u0 = (start + b * BATCH) as f32;
                            for (j, (t, &toi)) in (0i32..).zip(texels.iter_mut().zip(tois)) {
                                let u = u0 + j as f32;
                                let (da, db) = (ca * u + ra, cb * u + rb);
                                *t = texel(o[ia] + toi * da, o[ib] + toi * db);
                            }
                            for (c, &t) in pxs.chunks_exact_mut(3).zip(&texels) {
                                let q = table[t & (table.len() - 1)];
                                c.copy_from_slice(&palette[q as usize].to_le_bytes()[..3]);
                            }
                        }
                    }
                    Normal::Radial([ax, az]) => {
                        for (i, (c, &toi)) in px.chunks_exact_mut(3).zip(ds).enumerate() {
                            let dir = dir_at(start + i);
                            let p = [0, 1, 2].map(|j| o[j] + toi * dir[j]);
                            let (dx, dz) = (p[0] - ax, p[2] - az);
                            let len = (dx * dx + dz * dz).sqrt();
                            let n = if len > 1e-9 {
                                [dx / len, 0.0, dz / len]
                            } else {
                                t.plane_n
                            };
                            let colour = shading
                                .surface(t.rgb, t.material, facing(n, &dir))
                                .color(p[0], p[1], p[2]);
                            c.copy_from_slice(&colour);
                        }
                    }
                }
                start = end;
            }
        }
    }
}

/// The unit normals, in camera coordinates (x right, y up, looking along −z), of the four
/// planes through the camera that bound what lands in the image: a point `q` projects inside
/// the image (`0 ≤ u ≤ width`, `0 ≤ v ≤ height`) exactly when `n·q ≥ 0` for all four.
fn frustum_planes(k: &PinholeIntrinsics) -> [[f32; 3]; 4] {
    let (w, h) = (k.width as f32, k.height as f32);
    [
        [k.fx, 0.0, -k.cx],
        [-k.fx, 0.0, -(w - k.cx)],
        [0.0, -k.fy, -k.cy],
        [0.0, k.fy, k.cy - h],
    ]
    .map(|n| {
        let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        n.map(|c| c / len)
    })
}

/// Whether any of `part` may be drawn in `view`: its bounding sphere is not wholly behind the
/// near plane, beyond the range, or outside one of the image's side planes. Conservative: a
/// part it keeps may still cover no pixel.
#[inline]
fn part_in_view(part: &PartBounds, planes: &[[f32; 3]; 4], view: &View<'_>) -> bool {
    let c = to_camera(&part.centre, view);
    let (d, r) = (-c[2], part.radius);
    d + r >= NEAR_M
        && d - r <= view.max_range_m
        && planes
            .iter()
            .all(|n| n[0] * c[0] + n[1] * c[1] + n[2] * c[2] >= -r)
}

/// Whether a camera at `origin` sees the back of triangle `t` (is on the inner side of its
/// plane). From outside a convex part, its back faces lie behind its front faces, so they are
/// not drawn; from inside, they are what is seen.
#[inline]
fn faces_away(t: &Tri, origin: &[f32; 3]) -> bool {
    (0..3)
        .map(|i| t.outward[i] * (origin[i] - t.p[0][i]))
        .sum::<f32>()
        <= 0.0
}

/// `n`, or its opposite when it faces away from a ray along `dir`: the normal the ray caster
/// reports (turned towards the ray's origin).
#[inline]
fn facing(n: [f32; 3], dir: &[f32; 3]) -> [f32; 3] {
    if turns(n, dir) { n.map(|c| -c) } else { n }
}

/// Whether [`facing`] turns `n` round for a ray along `dir` (`n` faces away from the ray).
#[inline]
fn turns(n: [f32; 3], dir: &[f32; 3]) -> bool {
    n[0] * dir[0] + n[1] * dir[1] + n[2] * dir[2] > 0.0
}

/// The unit normal of a triangle's plane, `None` when it has no area.
fn plane_normal(p: &[[f32; 3]; 3]) -> Option<[f32; 3]> {
    let e1 = [0, 1, 2].map(|i| p[1][i] - p[0][i]);
    let e2 = [0, 1, 2].map(|i| p[2][i] - p[0][i]);
    let n = [
        e1[1] * e2[2] - e1[2] * e2[1],
        e1[2] * e2[0] - e1[0] * e2[2],
        e1[0] * e2[1] - e1[1] * e2[0],
    ];
    let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    (len > 1e-12 && len.is_finite()).then(|| n.map(|c| c / len))
}

/// The camera-frame coordinates of world point `p`: `R^T (p − o)`.
#[inline]
fn to_camera(p: &[f32; 3], view: &View<'_>) -> [f32; 3] {
    let d = [0, 1, 2].map(|i| p[i] - view.origin[i]);
    let r = view.rot;
    [0, 1, 2].map(|c| r[0][c] * d[0] + r[1][c] * d[1] + r[2][c] * d[2])
}

/// Projects one scene triangle: clipped against the near plane, it yields 0, 1 or 2 screen
/// triangles (none when it lies behind the camera, off screen, beyond the range, or edge-on).
fn project(t: &Tri, index: u32, view: &View<'_>) -> impl Iterator<Item = ScreenTri> {
    let k = view.k;
    let q = t.p.map(|p| to_camera(&p, view));
    let depth = |c: &[f32; 3]| -c[2];
    let mut out: [Option<ScreenTri>; 2] = [None, None];
    let all_near = q.iter().all(|c| depth(c) < NEAR_M);
    let all_far = q.iter().all(|c| depth(c) > view.max_range_m);
    if all_near || all_far {
        return out.into_iter().flatten();
    }
    // The plane in camera coordinates, n·q = h; 1/d = (n_x·x' + n_y·y' − n_z)/h along the
    // pixel's ray (x', y', −1), with x' = (u − cx)/fx and y' = −(v − cy)/fy.
    let n = to_camera_dir(&t.plane_n, view);
    let h = n[0] * q[0][0] + n[1] * q[0][1] + n[2] * q[0][2];
    if h.abs() < 1e-7 {
        return out.into_iter().flatten(); // the plane passes through the camera: edge-on
    }
    let a = n[0] / (k.fx * h);
    let b = -n[1] / (k.fy * h);
    let c = (-n[0] * k.cx / k.fx + n[1] * k.cy / k.fy - n[2]) / h;
    // Sutherland–Hodgman against d ≥ NEAR_M: at most 4 vertices.
    let mut poly = [[0f32; 3]; 4];
    let mut m = 0;
    for i in 0..3 {
        let (p0, p1) = (q[i], q[(i + 1) % 3]);
        let (d0, d1) = (depth(&p0), depth(&p1));
        if d0 >= NEAR_M {
            poly[m] = p0;
            m += 1;
        }
        if (d0 >= NEAR_M) != (d1 >= NEAR_M) {
            // From the end in front to the end behind, whichever way this triangle runs along
            // the edge: the triangle on the edge's other side, which runs along it the other
            // way, then clips it at the same point to the bit, and no pixel falls between.
            let ((pa, da), (pb, db)) = if d0 >= NEAR_M {
                ((p0, d0), (p1, d1))
            } else {
                ((p1, d1), (p0, d0))
            };
            let s = (NEAR_M - da) / (db - da);
            poly[m] = [0, 1, 2].map(|j| pa[j] + s * (pb[j] - pa[j]));
            m += 1;
        }
    }
    let uv: [[f32; 2]; 4] = poly.map(|p| {
        let d = depth(&p).max(NEAR_M);
        [k.cx + k.fx * p[0] / d, k.cy - k.fy * p[1] / d]
    });
    let (wf, hf) = (k.width as f32, k.height as f32);
    for (slot, fan) in out.iter_mut().zip([[0, 1, 2], [0, 2, 3]]) {
        if fan[2] >= m {
            break;
        }
        let us = fan.map(|i| uv[i][0]);
        let vs = fan.map(|i| uv[i][1]);
        let (umin, umax) = (us[0].min(us[1]).min(us[2]), us[0].max(us[1]).max(us[2]));
        let (vmin, vmax) = (vs[0].min(vs[1]).min(vs[2]), vs[0].max(vs[1]).max(vs[2]));
        if !(umin.is_finite() && umax.is_finite() && vmin.is_finite() && vmax.is_finite())
            || umax <= 0.0
            || umin >= wf
            || vmax <= 0.0
            || vmin >= hf
        {
            continue;
        }
        // Rows whose pixel centre v + 0.5 lies in [vmin, vmax).
        let r0 = (vmin - 0.5).ceil().max(0.0) as u32;
        let r1 = ((vmax - 0.5).ceil().max(0.0) as u32).min(k.height);
        *slot = Some(ScreenTri {
            edges: [(0, 1), (1, 2), (2, 0)].map(|(i, j)| Edge::new(us[i], vs[i], us[j], vs[j])),
            a,
            b,
            c,
            tri: index,
            rows: (r0, r1),
        });
    }
    out.into_iter().flatten()
}

/// A world direction in camera coordinates: `R^T n`.
#[inline]
fn to_camera_dir(n: &[f32; 3], view: &View<'_>) -> [f32; 3] {
    let r = view.rot;
    [0, 1, 2].map(|c| r[0][c] * n[0] + r[1][c] * n[1] + r[2][c] * n[2])
}

/// `⌈x⌉` as an integer, without a libm call (saturating far outside the `i32` range, which
/// the callers clamp to the image anyway).
#[inline]
fn ceil_i(x: f32) -> i32 {
    let t = x as i32;
    if (t as f32) < x {
        t.saturating_add(1)
    } else {
        t
    }
}

/// Scans one screen triangle into a band (`rows` rows from image row `row0`; planes `1/d` and
/// triangle number + 1).
#[inline(always)] // into each of `draw_band`'s builds
fn scan(s: &ScreenTri, row0: usize, rows: usize, w: usize, inv_d: &mut [f32], tri: &mut [u32]) {
    let first = (s.rows.0 as usize).max(row0);
    let last = (s.rows.1 as usize).min(row0 + rows);
    let id = s.tri + 1;
    for row in first..last {
        let py = row as f32 + 0.5;
        let mut lo = f32::INFINITY;
        let mut hi = f32::NEG_INFINITY;
        for e in &s.edges {
            if let Some(x) = e.crossing(py) {
                lo = lo.min(x);
                hi = hi.max(x);
            }
        }
        if lo >= hi {
            continue;
        }
        // Pixel centres u + 0.5 in [lo, hi).
        let u0 = ceil_i(lo - 0.5).max(0) as usize;
        let u1 = (ceil_i(hi - 0.5).max(0) as usize).min(w);
        if u0 >= u1 {
            continue;
        }
        let base = (row - row0) * w;
        let row_c = s.b * py + s.c;
        let zs = &mut inv_d[base + u0..base + u1];
        let ts = &mut tri[base + u0..base + u1];
        // Branch-free, with the column counted in `i32` (whose conversion to `f32` has a vector
        // instruction), so that the compiler vectorises the depth test.
        let u_c = u0 as f32 + 0.5;
        for (n, (z, t)) in (0i32..).zip(zs.iter_mut().zip(ts.iter_mut())) {
            let inv = s.a * (u_c + n as f32) + row_c;
            let nearer = inv > *z;
            *z = if nearer { inv } else { *z };
            *t = if nearer { id } else { *t };
        }
    }
}

#[cfg(test)]
mod tests;
