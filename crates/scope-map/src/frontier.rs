//! Frontiers (METHOD.md §4): extraction, clustering, angular splits, tracking with stable ids,
//! navigation points and snapshot requests.
//!
//! - Frontier cells ([`frontier_cells`]): island cells with at least `unexplored_neighbours` (8,
//!   i.e. all) unexplored neighbours; cells outside the map count as unexplored.
//! - Regions ([`frontier_regions`]): 4-connected clusters of frontier cells, clusters under
//!   `min_cells` (20) dropped, and a cluster spanning more than `max_span_deg` (150°) around the
//!   agent split into ⌊span/150°⌋+1 equal angular parts.
//! - Tracking ([`FrontierTracker::update`]): a new region with IoU > 0.95 to an old frontier, or
//!   differing from it by at most 3 cells, *is* that frontier — it keeps its id, region, image and
//!   navigation point. A new region overlapping several old frontiers whose IoUs with it sum above
//!   0.95 (a merge), or an old frontier whose IoUs with several new regions sum above 0.95 (a
//!   split), keeps the old frontiers. Everything else is removed (old) or added with a fresh id
//!   (new), and each added frontier comes with a [`FrontierViewRequest`]: the world should render
//!   a `snapshot_size_px`² view from the agent's position facing the frontier and hand it back
//!   with [`FrontierTracker::attach_image`].
//! - Navigation point ([`navigation_point`]): among edge cells (island cells with 4–6 unexplored
//!   neighbours) within `nav_point_search_m` of the region, the best aligned with the direction
//!   from the agent to the region (within a tolerance), nearest to the agent; then pushed to a
//!   cell at least `nav_point_clearance_m` from obstacles.

use crate::grid::Cell;
use crate::planning::{chamfer, clearance_m};
use crate::volume::OccupancyGrid;
use image::RgbImage;
use scope_core::Point3;
use scope_core::config::FrontierConfig;
use scope_core::frame::yaw_towards;
use serde::{Deserialize, Serialize};
use std::collections::{HashSet, VecDeque};
use std::f32::consts::TAU;
use std::sync::Arc;

mod counts;
use counts::UnexploredCounts;
pub use counts::unexplored_counts;

/// The stable id of a tracked frontier, unique within an episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(transparent)]
pub struct FrontierId(pub u32);

impl std::fmt::Display for FrontierId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// One tracked frontier.
#[derive(Clone, Debug)]
pub struct Frontier {
    /// Stable id.
    pub id: FrontierId,
    /// The region's cells, sorted.
    pub cells: Vec<Cell>,
    /// Centroid of the region (habitat frame, on the floor).
    pub centroid: Point3,
    /// Where the agent should go to explore it (habitat frame, on the floor).
    pub nav_point: Point3,
    /// The heading (radians) from the agent towards the centroid when the frontier appeared.
    pub yaw_rad: f32,
    /// The step at which it appeared.
    pub created_step: u32,
    /// The snapshot image (the VLM resolution), once the world rendered it.
    pub image: Option<Arc<RgbImage>>,
}

/// A request to render a frontier's snapshot: a view from `position` facing `yaw_rad`.
#[derive(Clone, Debug, PartialEq)]
pub struct FrontierViewRequest {
    /// The frontier the image belongs to.
    pub frontier: FrontierId,
    /// The agent's position (habitat frame, floor).
    pub position: Point3,
    /// Heading of the view (radians; 0 looks along −z).
    pub yaw_rad: f32,
    /// Square image size (pixels).
    pub size_px: u32,
}

/// What one [`FrontierTracker::update`] changed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrontierUpdate {
    /// New frontiers (fresh ids).
    pub added: Vec<FrontierId>,
    /// Frontiers that survived the update with their id.
    pub kept: Vec<FrontierId>,
    /// Frontiers that disappeared.
    pub removed: Vec<FrontierId>,
    /// One snapshot request per added frontier.
    pub snapshot_requests: Vec<FrontierViewRequest>,
}

fn unexplored_neighbours(occ: &OccupancyGrid, c: Cell) -> u32 {
    c.neighbours8()
        .iter()
        .filter(|n| !occ.is_explored(**n))
        .count() as u32
}

/// The frontier-cell mask of `occ` (row-major over its window).
pub fn frontier_cells(occ: &OccupancyGrid, cfg: &FrontierConfig) -> Vec<bool> {
    let counts = unexplored_counts(occ);
    occ.island
        .iter()
        .zip(&counts)
        .map(|(i, n)| *i && u32::from(*n) >= cfg.unexplored_neighbours)
        .collect()
}

/// The angle (radians, in (−π, π]) of cell `c` seen from `agent` on the floor plane.
fn angle_of(c: Cell, cell_m: f32, agent: &Point3) -> f32 {
    let [x, z] = c.center_xz(cell_m);
    (z - agent.z).atan2(x - agent.x)
}

/// The angular span (radians) of `cells` around `agent` and the angle where it starts (the end
/// of the largest empty gap), so every cell lies in `[start, start + span]` modulo 2π.
pub fn angular_span(cells: &[Cell], cell_m: f32, agent: &Point3) -> (f32, f32) {
    let mut a: Vec<f32> = cells.iter().map(|c| angle_of(*c, cell_m, agent)).collect();
    if a.is_empty() {
        return (0.0, 0.0);
    }
    a.sort_by(f32::total_cmp);
    let mut gap = a[0] + TAU - a[a.len() - 1];
    let mut start = a[0];
    for w in a.windows(2) {
        if w[1] - w[0] > gap {
            gap = w[1] - w[0];
            start = w[1];
        }
    }
    (TAU - gap, start)
}

/// Splits a region spanning more than `max_span_rad` around the agent into ⌊span/max⌋+1 equal
/// angular parts (empty parts dropped); a narrower region comes back whole.
pub fn split_by_angle(
    cells: Vec<Cell>,
    cell_m: f32,
    agent: &Point3,
    max_span_rad: f32,
) -> Vec<Vec<Cell>> {
    let (span, start) = angular_span(&cells, cell_m, agent);
    if span <= max_span_rad {
        return vec![cells];
    }
    let k = (span / max_span_rad).floor() as usize + 1;
    let width = span / k as f32;
    let mut parts = vec![Vec::new(); k];
    for c in cells {
        let rel = (angle_of(c, cell_m, agent) - start).rem_euclid(TAU);
        let p = ((rel / width).floor() as usize).min(k - 1);
        parts[p].push(c);
    }
    parts.retain(|p| !p.is_empty());
    parts
}

/// Frontier regions of `occ` seen from `agent`: clusters, size filter, angular split. Each region
/// is sorted; regions come in a deterministic order (by their smallest cell).
pub fn frontier_regions(
    occ: &OccupancyGrid,
    agent: &Point3,
    cfg: &FrontierConfig,
) -> Vec<Vec<Cell>> {
    regions_from_counts(occ, &unexplored_counts(occ), agent, cfg)
}

fn regions_from_counts(
    occ: &OccupancyGrid,
    counts: &[u8],
    agent: &Point3,
    cfg: &FrontierConfig,
) -> Vec<Vec<Cell>> {
    let mask: Vec<bool> = occ
        .island
        .iter()
        .zip(counts)
        .map(|(i, n)| *i && u32::from(*n) >= cfg.unexplored_neighbours)
        .collect();
    let win = occ.window;
    let mut seen = vec![false; mask.len()];
    let mut out = Vec::new();
    for i in 0..mask.len() {
        if !mask[i] || seen[i] {
            continue;
        }
        seen[i] = true;
        let mut cluster = vec![win.cell(i)];
        let mut queue = VecDeque::from([win.cell(i)]);
        while let Some(c) = queue.pop_front() {
            for nb in c.neighbours4() {
                if let Some(j) = win.index(nb)
                    && mask[j]
                    && !seen[j]
                {
                    seen[j] = true;
                    cluster.push(nb);
                    queue.push_back(nb);
                }
            }
        }
        if cluster.len() < cfg.min_cells as usize {
            continue;
        }
        for mut part in split_by_angle(cluster, win.cell_m, agent, cfg.max_span_deg.to_radians()) {
            part.sort();
            out.push(part);
        }
    }
    out.sort_by_key(|r| r[0]);
    out
}

/// |a ∩ b| of two sorted cell lists.
fn intersection(a: &[Cell], b: &[Cell]) -> usize {
    let (mut i, mut j, mut n) = (0, 0, 0);
    while i < a.len() && j < b.len() {
        match a[i].cmp(&b[j]) {
            std::cmp::Ordering::Less => i += 1,
            std::cmp::Ordering::Greater => j += 1,
            std::cmp::Ordering::Equal => {
                n += 1;
                i += 1;
                j += 1;
            }
        }
    }
    n
}

/// IoU and symmetric-difference size of two sorted cell lists.
pub fn iou(a: &[Cell], b: &[Cell]) -> (f32, usize) {
    let inter = intersection(a, b);
    let union = a.len() + b.len() - inter;
    let iou = if union == 0 {
        1.0
    } else {
        inter as f32 / union as f32
    };
    (iou, union - inter)
}

fn centroid(cells: &[Cell], cell_m: f32, floor_y: f32) -> Point3 {
    let n = cells.len().max(1) as f32;
    let (sx, sz) = cells.iter().fold((0.0, 0.0), |(sx, sz), c| {
        let [x, z] = c.center_xz(cell_m);
        (sx + x, sz + z)
    });
    Point3::new(sx / n, floor_y, sz / n)
}

/// The navigation point of a region (see the module doc); `clearance` is [`clearance_m`] of
/// `occ` and `counts` its [`unexplored_counts`]. Falls back to the region cell nearest to the agent when no edge cell is near.
pub fn navigation_point(
    occ: &OccupancyGrid,
    clearance: &[f32],
    counts: &[u8],
    region: &[Cell],
    agent: &Point3,
    cfg: &FrontierConfig,
) -> Point3 {
    let win = occ.window;
    let cm = win.cell_m;
    let centre = centroid(region, cm, occ.floor_y);
    let dir = {
        let d = nalgebra::Vector2::new(centre.x - agent.x, centre.z - agent.z);
        if d.norm() > 1e-6 {
            d.normalize()
        } else {
            nalgebra::Vector2::new(1.0, 0.0)
        }
    };
    let r = (cfg.nav_point_search_m / cm).ceil() as i32;
    let (mut lo, mut hi) = (region[0], region[0]);
    for c in region {
        lo = Cell::new(lo.x.min(c.x), lo.z.min(c.z));
        hi = Cell::new(hi.x.max(c.x), hi.z.max(c.z));
    }
    // Cells within the search radius of the region: a local chamfer distance over its bounding
    // box grown by the radius.
    let (bx, bz) = (lo.x - r, lo.z - r);
    let (bw, bd) = (
        (hi.x - lo.x + 2 * r + 1) as usize,
        (hi.z - lo.z + 2 * r + 1) as usize,
    );
    let mut dist = vec![f32::MAX / 4.0; bw * bd];
    for c in region {
        dist[(c.z - bz) as usize * bw + (c.x - bx) as usize] = 0.0;
    }
    chamfer(&mut dist, bw, bd);
    let near_region = |c: Cell| -> bool {
        let (lx, lz) = (c.x - bx, c.z - bz);
        lx >= 0
            && lz >= 0
            && (lx as usize) < bw
            && (lz as usize) < bd
            && dist[lz as usize * bw + lx as usize] <= r as f32
    };
    let mut cands: Vec<(f32, f32, Cell)> = Vec::new();
    for z in (lo.z - r)..=(hi.z + r) {
        for x in (lo.x - r)..=(hi.x + r) {
            let c = Cell::new(x, z);
            if !occ.on_island(c) {
                continue;
            }
            let n = match occ.window.index(c) {
                Some(i) => u32::from(counts[i]),
                None => unexplored_neighbours(occ, c),
            };
            if n < cfg.edge_min_unexplored || n > cfg.edge_max_unexplored || !near_region(c) {
                continue;
            }
            let [px, pz] = c.center_xz(cm);
            let v = nalgebra::Vector2::new(px - agent.x, pz - agent.z);
            let dist = v.norm();
            let align = if dist > 1e-6 {
                v.dot(&dir) / dist
            } else {
                -1.0
            };
            cands.push((align, dist, c));
        }
    }
    let chosen = if cands.is_empty() {
        region
            .iter()
            .copied()
            .min_by(|a, b| {
                let pa = a.center(cm, 0.0);
                let pb = b.center(cm, 0.0);
                let da = (pa.x - agent.x).powi(2) + (pa.z - agent.z).powi(2);
                let db = (pb.x - agent.x).powi(2) + (pb.z - agent.z).powi(2);
                da.total_cmp(&db).then(a.cmp(b))
            })
            .unwrap_or(region[0])
    } else {
        let best = cands.iter().map(|c| c.0).fold(f32::MIN, f32::max);
        cands
            .iter()
            .filter(|c| c.0 >= best - cfg.nav_point_alignment_tolerance)
            .min_by(|a, b| a.1.total_cmp(&b.1).then(a.2.cmp(&b.2)))
            .map(|c| c.2)
            .unwrap_or(cands[0].2)
    };
    push_off_obstacles(
        occ,
        clearance,
        chosen,
        cfg.nav_point_clearance_m,
        cfg.nav_point_search_m,
    )
    .center(cm, occ.floor_y)
}

/// The island cell nearest to `c` (breadth-first over the island, up to `max_m`) with clearance
/// at least `clearance_min_m`; the cell of largest clearance seen when none qualifies.
fn push_off_obstacles(
    occ: &OccupancyGrid,
    clearance: &[f32],
    c: Cell,
    clearance_min_m: f32,
    max_m: f32,
) -> Cell {
    let win = occ.window;
    let ok = |c: Cell| win.index(c).map(|i| clearance[i]).unwrap_or(0.0);
    if ok(c) >= clearance_min_m {
        return c;
    }
    let max_cells = max_m / win.cell_m;
    let mut best = (ok(c), c);
    let mut seen = HashSet::from([c]);
    let mut queue = VecDeque::from([c]);
    while let Some(cur) = queue.pop_front() {
        let cl = ok(cur);
        if cl >= clearance_min_m && occ.on_island(cur) {
            return cur;
        }
        if cl > best.0 && occ.on_island(cur) {
            best = (cl, cur);
        }
        for nb in cur.neighbours4() {
            if occ.on_island(nb) && nb.dist_cells(c) <= max_cells && seen.insert(nb) {
                queue.push_back(nb);
            }
        }
    }
    best.1
}

/// Tracks frontiers across steps (see the module doc). Plain data: feed it occupancy grids.
#[derive(Debug, Clone)]
pub struct FrontierTracker {
    cfg: FrontierConfig,
    next_id: u32,
    frontiers: Vec<Frontier>,
    /// Unexplored-neighbour counts, kept from grid to grid.
    counts: UnexploredCounts,
}

impl FrontierTracker {
    /// An empty tracker.
    pub fn new(cfg: &FrontierConfig) -> Self {
        Self {
            cfg: cfg.clone(),
            next_id: 0,
            frontiers: Vec::new(),
            counts: UnexploredCounts::default(),
        }
    }

    /// The current frontiers, by id.
    pub fn frontiers(&self) -> &[Frontier] {
        &self.frontiers
    }

    /// The frontier with this id.
    pub fn get(&self, id: FrontierId) -> Option<&Frontier> {
        self.frontiers.iter().find(|f| f.id == id)
    }

    /// Attaches the rendered snapshot of a frontier; false when the frontier is gone.
    pub fn attach_image(&mut self, id: FrontierId, image: Arc<RgbImage>) -> bool {
        match self.frontiers.iter_mut().find(|f| f.id == id) {
            Some(f) => {
                f.image = Some(image);
                true
            }
            None => false,
        }
    }

    /// Re-extracts the frontiers of `occ` seen from `agent` at step `step` and matches them with
    /// the tracked ones.
    pub fn update(&mut self, occ: &OccupancyGrid, agent: &Point3, step: u32) -> FrontierUpdate {
        let counts = self.counts.update(occ);
        let regions = regions_from_counts(occ, counts, agent, &self.cfg);
        let old = std::mem::take(&mut self.frontiers);
        let mut old_used = vec![false; old.len()];
        let mut new_used = vec![false; regions.len()];
        // IoUs of every overlapping (new, old) pair.
        let mut pairs: Vec<(usize, usize, f32, usize)> = Vec::new();
        for (ni, r) in regions.iter().enumerate() {
            for (oi, f) in old.iter().enumerate() {
                let (lo, hi) = (f.cells[0], f.cells[f.cells.len() - 1]);
                if r[r.len() - 1] < lo || r[0] > hi {
                    continue; // sorted lists: disjoint ranges
                }
                let (iou, diff) = iou(r, &f.cells);
                if iou > 0.0 {
                    pairs.push((ni, oi, iou, diff));
                }
            }
        }
        // 1. Same frontier: best IoU first, one to one.
        pairs.sort_by(|a, b| b.2.total_cmp(&a.2).then((a.0, a.1).cmp(&(b.0, b.1))));
        for &(ni, oi, iou, diff) in &pairs {
            if new_used[ni] || old_used[oi] {
                continue;
            }
            if iou > self.cfg.same_iou || diff <= self.cfg.same_max_diff_cells as usize {
                new_used[ni] = true;
                old_used[oi] = true;
            }
        }
        // 2. Merges: a new region whose free old overlaps sum above the threshold keeps them.
        // (Index loops: each body reads `pairs` by the index and updates both flag vectors.)
        #[allow(clippy::needless_range_loop)]
        for ni in 0..regions.len() {
            if new_used[ni] {
                continue;
            }
            let olds: Vec<(usize, f32)> = pairs
                .iter()
                .filter(|p| p.0 == ni && !old_used[p.1])
                .map(|p| (p.1, p.2))
                .collect();
            if olds.len() >= 2
                && olds.iter().map(|o| o.1).sum::<f32>() > self.cfg.split_merge_iou_sum
            {
                new_used[ni] = true;
                for (oi, _) in olds {
                    old_used[oi] = true;
                }
            }
        }
        // 3. Splits: an old frontier whose free new parts sum above the threshold is kept.
        #[allow(clippy::needless_range_loop)] // see the merge loop above
        for oi in 0..old.len() {
            if old_used[oi] {
                continue;
            }
            let news: Vec<(usize, f32)> = pairs
                .iter()
                .filter(|p| p.1 == oi && !new_used[p.0])
                .map(|p| (p.0, p.2))
                .collect();
            if news.len() >= 2
                && news.iter().map(|n| n.1).sum::<f32>() > self.cfg.split_merge_iou_sum
            {
                old_used[oi] = true;
                for (ni, _) in news {
                    new_used[ni] = true;
                }
            }
        }
        let mut update = FrontierUpdate::default();
        for (f, used) in old.into_iter().zip(&old_used) {
            if *used {
                update.kept.push(f.id);
                self.frontiers.push(f);
            } else {
                update.removed.push(f.id);
            }
        }
        let needs_new = regions.iter().zip(&new_used).any(|(_, u)| !*u);
        let clearance = if needs_new {
            clearance_m(occ)
        } else {
            Vec::new()
        };
        for (r, used) in regions.into_iter().zip(new_used) {
            if used {
                continue;
            }
            let id = FrontierId(self.next_id);
            self.next_id += 1;
            let centroid = centroid(&r, occ.window.cell_m, occ.floor_y);
            let nav_point = navigation_point(occ, &clearance, counts, &r, agent, &self.cfg);
            let yaw_rad = yaw_towards(agent, &centroid);
            update.added.push(id);
            update.snapshot_requests.push(FrontierViewRequest {
                frontier: id,
                position: Point3::new(agent.x, occ.floor_y, agent.z),
                yaw_rad,
                size_px: self.cfg.snapshot_size_px,
            });
            self.frontiers.push(Frontier {
                id,
                cells: r,
                centroid,
                nav_point,
                yaw_rad,
                created_step: step,
                image: None,
            });
        }
        self.frontiers.sort_by_key(|f| f.id);
        tracing::debug!(
            added = update.added.len(),
            kept = update.kept.len(),
            removed = update.removed.len(),
            "frontiers updated"
        );
        update
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::GridWindow;
    use proptest::prelude::*;

    /// A grid: island = every cell; explored where `explored(x, z)`.
    fn synthetic(w: usize, d: usize, explored: impl Fn(i32, i32) -> bool) -> OccupancyGrid {
        let window = GridWindow {
            min: Cell::new(0, 0),
            width: w,
            depth: d,
            cell_m: 0.1,
        };
        let n = w * d;
        OccupancyGrid {
            window,
            navigable: vec![true; n],
            island: vec![true; n],
            explored: (0..n)
                .map(|i| {
                    let c = window.cell(i);
                    explored(c.x, c.z)
                })
                .collect(),
            agent_cell: Cell::new(0, 0),
            floor_y: 0.0,
        }
    }

    fn cfg() -> FrontierConfig {
        FrontierConfig::default()
    }

    #[test]
    fn half_explored_grid_gives_one_cluster_of_expected_size() {
        // 40 × 30 cells, explored for x < 20. Frontier cells: x ≥ 21 (all 8 neighbours unexplored;
        // cells outside the window count as unexplored) → 19 × 30 = 570 cells.
        let occ = synthetic(40, 30, |x, _| x < 20);
        let mask = frontier_cells(&occ, &cfg());
        assert_eq!(mask.iter().filter(|m| **m).count(), 19 * 30);
        let agent = Point3::new(1.0, 0.0, 1.5);
        let regions = frontier_regions(&occ, &agent, &cfg());
        assert_eq!(regions.len(), 1);
        assert_eq!(regions[0].len(), 570);
    }

    #[test]
    fn small_clusters_are_dropped_and_separate_ones_kept() {
        // Explored everywhere except two pockets: 6×6 (16 frontier cells → dropped) and 10×10
        // (64 frontier cells → kept).
        let occ = synthetic(60, 30, |x, z| {
            let a = (5..11).contains(&x) && (5..11).contains(&z);
            let b = (30..40).contains(&x) && (10..20).contains(&z);
            !(a || b)
        });
        let agent = Point3::new(2.5, 0.0, 2.5);
        let regions = frontier_regions(&occ, &agent, &cfg());
        assert_eq!(regions.len(), 1);
        assert_eq!(regions[0].len(), 64);
        assert!(
            regions[0]
                .iter()
                .all(|c| (31..39).contains(&c.x) && (11..19).contains(&c.z))
        );
    }

    #[test]
    fn a_ring_around_the_agent_is_split_into_three() {
        // Unexplored ring between radii 1.0 and 1.6 m around the agent: span 360° → ⌊360/150⌋+1 = 3.
        let agent = Point3::new(3.0, 0.0, 3.0);
        let occ = synthetic(60, 60, |x, z| {
            let r = (((x as f32 + 0.5) * 0.1 - 3.0).powi(2)
                + ((z as f32 + 0.5) * 0.1 - 3.0).powi(2))
            .sqrt();
            !(1.0..1.6).contains(&r)
        });
        let regions = frontier_regions(&occ, &agent, &cfg());
        assert_eq!(regions.len(), 3);
        for r in &regions {
            let (span, _) = angular_span(r, 0.1, &agent);
            assert!(span <= 150f32.to_radians(), "{}", span.to_degrees());
            assert!(span > 100f32.to_radians(), "{}", span.to_degrees());
        }
        // A half ring (180°) gives 2 parts.
        let occ = synthetic(60, 60, |x, z| {
            let (px, pz) = ((x as f32 + 0.5) * 0.1 - 3.0, (z as f32 + 0.5) * 0.1 - 3.0);
            let r = (px * px + pz * pz).sqrt();
            !((1.0..1.6).contains(&r) && pz > 0.0)
        });
        let regions = frontier_regions(&occ, &agent, &cfg());
        assert_eq!(regions.len(), 2);
        let (span, _) = angular_span(&regions.concat(), 0.1, &agent);
        assert!((span - std::f32::consts::PI).abs() < 0.35, "{}", span);
    }

    #[test]
    fn small_changes_keep_ids_and_big_changes_make_new_ones() {
        let agent = Point3::new(0.5, 0.0, 1.5);
        let mut tracker = FrontierTracker::new(&cfg());
        let occ = synthetic(40, 30, |x, _| x < 20);
        let u = tracker.update(&occ, &agent, 0);
        assert_eq!(u.added.len(), 1);
        assert_eq!(u.snapshot_requests.len(), 1);
        let id = u.added[0];
        // Explore one more cell: 6 frontier cells go, IoU 564/570 ≈ 0.99 > 0.95 → same id.
        let occ2 = synthetic(40, 30, |x, z| x < 20 || (x == 22 && z == 0));
        let u = tracker.update(&occ2, &agent, 1);
        assert!(u.added.is_empty() && u.removed.is_empty(), "{u:?}");
        assert_eq!(u.kept, vec![id]);
        // Explore one more column: 570 → 540 cells, IoU 0.947 → a new frontier.
        let occ3 = synthetic(40, 30, |x, _| x < 21);
        let u = tracker.update(&occ3, &agent, 2);
        assert_eq!(u.removed, vec![id]);
        assert_eq!(u.added.len(), 1);
        assert_ne!(u.added[0], id);
    }

    #[test]
    fn a_split_with_high_iou_sum_keeps_the_old_frontier() {
        let agent = Point3::new(0.5, 0.0, 4.0);
        let mut tracker = FrontierTracker::new(&cfg());
        // 80 × 80, explored for x < 20: 59 × 80 = 4720 frontier cells.
        let occ = synthetic(80, 80, |x, _| x < 20);
        let id = tracker.update(&occ, &agent, 0).added[0];
        // Explore a thin line across at z = 40: the frontier loses 3 rows (z = 39..41) and falls
        // into two regions; IoUs sum to 4543/4720 ≈ 0.96 > 0.95 → the old one stays.
        let occ2 = synthetic(80, 80, |x, z| x < 20 || z == 40);
        let regions = frontier_regions(&occ2, &agent, &cfg());
        assert_eq!(regions.len(), 2);
        let u = tracker.update(&occ2, &agent, 1);
        assert_eq!(u.kept, vec![id]);
        assert!(u.added.is_empty());
        // A merge: start from the two parts, then remove the line.
        let mut tracker = FrontierTracker::new(&cfg());
        assert_eq!(tracker.update(&occ2, &agent, 0).added.len(), 2);
        let u = tracker.update(&occ, &agent, 1);
        assert_eq!(u.kept.len(), 2);
        assert!(u.added.is_empty());
    }

    #[test]
    fn navigation_point_is_an_edge_cell_towards_the_frontier() {
        let occ = synthetic(40, 30, |x, _| x < 20);
        let agent = Point3::new(0.5, 0.0, 1.5);
        let regions = frontier_regions(&occ, &agent, &cfg());
        let clearance = clearance_m(&occ);
        let counts = unexplored_counts(&occ);
        let p = navigation_point(&occ, &clearance, &counts, &regions[0], &agent, &cfg());
        let c = occ.cell_of(&p);
        // Edge cells are at x = 19 or 20 (4–6 unexplored neighbours); towards the frontier
        // centroid (z ≈ 1.5 m) and pushed ≥ 0.3 m from the map border.
        assert!((19..=20).contains(&c.x), "{c:?}");
        assert!((c.z - 15).abs() <= 2, "{c:?}");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]
        #[test]
        fn fast_counts_match_neighbour_lookups(seed in 0u64..1000) {
            use rand::{Rng, SeedableRng};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let pattern: Vec<bool> = (0..17 * 11).map(|_| rng.random::<bool>()).collect();
            let occ = synthetic(17, 11, |x, z| pattern[(z * 17 + x) as usize]);
            let counts = unexplored_counts(&occ);
            for (i, n) in counts.iter().enumerate() {
                prop_assert_eq!(u32::from(*n), unexplored_neighbours(&occ, occ.window.cell(i)));
            }
        }

        /// On random explored patterns: every region cell is a frontier cell, regions are disjoint,
        /// each spans at most max_span, and re-running on the same grid keeps every id.
        #[test]
        fn regions_are_valid_and_ids_are_stable(seed in 0u64..1000, ax in 0.5f32..3.5, az in 0.5f32..3.5) {
            use rand::{Rng, SeedableRng};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let blobs: Vec<(f32, f32, f32)> = (0..4).map(|_| (rng.random_range(0.0..4.0), rng.random_range(0.0..4.0), rng.random_range(0.3..1.5))).collect();
            let occ = synthetic(40, 40, |x, z| {
                let (px, pz) = ((x as f32 + 0.5) * 0.1, (z as f32 + 0.5) * 0.1);
                blobs.iter().any(|(bx, bz, r)| (px - bx).powi(2) + (pz - bz).powi(2) < r * r)
            });
            let agent = Point3::new(ax, 0.0, az);
            let c = cfg();
            let mask = frontier_cells(&occ, &c);
            let regions = frontier_regions(&occ, &agent, &c);
            let mut all = HashSet::new();
            for r in &regions {
                let (span, _) = angular_span(r, 0.1, &agent);
                prop_assert!(span <= c.max_span_deg.to_radians() + 1e-3);
                for cell in r {
                    prop_assert!(mask[occ.window.index(*cell).unwrap()]);
                    prop_assert!(all.insert(*cell));
                }
            }
            let mut tracker = FrontierTracker::new(&c);
            let first = tracker.update(&occ, &agent, 0);
            let second = tracker.update(&occ, &agent, 1);
            prop_assert!(second.added.is_empty() && second.removed.is_empty());
            prop_assert_eq!(second.kept.len(), first.added.len());
        }
    }
}
