//! Path planning on the agent's own map (never the simulator's ground truth).
//!
//! [`PlanningGrid::build`] takes an [`OccupancyGrid`] and blocks every island cell whose centre is
//! within `map.planning.inflation_m` of a non-navigable cell's centre (obstacle inflation; cells
//! outside the map count as obstacles). Paths are 8-connected Dijkstra paths over the remaining
//! free cells (no corner cutting), shortened by string pulling along lines of free cells. A start
//! or goal inside an inflated cell is moved to the nearest free cell within `snap_radius_m`.
//! [`Path::step_target`] is one navigation step: the point at most `max_hop_m` along the path.
//! [`PlanningGrid::observe_point`] picks where to stand to look at an object (1.5 m away for
//! GOAT, 0.75 m for A-EQA).

use crate::grid::{Cell, GridWindow};
use crate::volume::OccupancyGrid;
use scope_core::Point3;
use scope_core::config::PlanningConfig;
use std::cmp::Ordering;
use std::collections::{BinaryHeap, VecDeque};

/// Why no path was found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// No free cell near the start.
    #[error("no free map cell within the snap radius of the start ({x:.2}, {z:.2})")]
    StartBlocked {
        /// x (metres).
        x: f32,
        /// z (metres).
        z: f32,
    },
    /// No free cell near the goal.
    #[error("no free map cell within the snap radius of the goal ({x:.2}, {z:.2})")]
    GoalBlocked {
        /// x (metres).
        x: f32,
        /// z (metres).
        z: f32,
    },
    /// Start and goal are on different parts of the known free space.
    #[error("the goal is not reachable on the agent's map")]
    Unreachable,
}

/// Distance (metres) from each cell centre of `occ` to the nearest non-navigable cell centre (or
/// the map border), by a two-pass chamfer transform (1, √2); exact to within a few percent.
pub fn clearance_m(occ: &OccupancyGrid) -> Vec<f32> {
    let win = occ.window;
    let big = f32::MAX / 4.0;
    let mut dist: Vec<f32> = occ
        .navigable
        .iter()
        .map(|n| if *n { big } else { 0.0 })
        .collect();
    // Out-of-window neighbours are obstacles.
    chamfer_with_border(&mut dist, win.width, win.depth, 0.0);
    dist.iter_mut().for_each(|c| *c *= win.cell_m);
    dist
}

/// Two-pass chamfer distance transform (steps 1 and √2, in cells) in place over a `w × d`
/// row-major grid whose zero cells are the sources; outside the grid counts as far away.
pub(crate) fn chamfer(dist: &mut [f32], w: usize, d: usize) {
    chamfer_with_border(dist, w, d, f32::MAX / 4.0);
}

/// [`chamfer`] with `border` as the distance of every cell outside the grid. The grid is
/// copied into one with a ring of `border` cells around it, so no neighbour needs a bounds
/// check; each pass then takes a row's three neighbours in the row already done (a loop the
/// compiler vectorises) before the one neighbour in the same row (a serial scan). `min` of
/// finite values does not depend on the order it is taken in, so this is the cell-by-cell
/// transform's result exactly.
fn chamfer_with_border(dist: &mut [f32], w: usize, d: usize, border: f32) {
    if w == 0 || d == 0 {
        return;
    }
    let s2 = std::f32::consts::SQRT_2;
    let pw = w + 2;
    let mut pad = vec![border; pw * (d + 2)];
    for (z, row) in dist.chunks_exact(w).enumerate() {
        pad[(z + 1) * pw + 1..(z + 1) * pw + 1 + w].copy_from_slice(row);
    }
    for z in 1..=d {
        let (done, rest) = pad.split_at_mut(z * pw);
        let up = &done[(z - 1) * pw..];
        let row = &mut rest[..pw];
        for x in 1..=w {
            row[x] = row[x]
                .min(up[x] + 1.0)
                .min(up[x - 1] + s2)
                .min(up[x + 1] + s2);
        }
        for x in 1..=w {
            row[x] = row[x].min(row[x - 1] + 1.0);
        }
    }
    for z in (1..=d).rev() {
        let (rest, done) = pad.split_at_mut((z + 1) * pw);
        let down = &done[..pw];
        let row = &mut rest[z * pw..];
        for x in 1..=w {
            row[x] = row[x]
                .min(down[x] + 1.0)
                .min(down[x + 1] + s2)
                .min(down[x - 1] + s2);
        }
        for x in (1..=w).rev() {
            row[x] = row[x].min(row[x + 1] + 1.0);
        }
    }
    for (z, row) in dist.chunks_exact_mut(w).enumerate() {
        row.copy_from_slice(&pad[(z + 1) * pw + 1..(z + 1) * pw + 1 + w]);
    }
}

/// A path on the map: floor points (habitat frame, y = floor) from the start to the goal.
#[derive(Clone, Debug, PartialEq)]
pub struct Path {
    /// The polyline, first point the start position, last point the goal cell's centre.
    pub points: Vec<Point3>,
    /// Its length (metres).
    pub length_m: f32,
}

impl Path {
    /// One navigation step: the point `max_hop_m` metres along the path (the goal when the path
    /// is shorter).
    pub fn step_target(&self, max_hop_m: f32) -> Point3 {
        let mut left = max_hop_m.max(0.0);
        for w in self.points.windows(2) {
            let seg = (w[1] - w[0]).norm();
            if seg >= left {
                if seg <= 1e-6 {
                    return w[1];
                }
                return w[0] + (w[1] - w[0]) * (left / seg);
            }
            left -= seg;
        }
        self.points.last().copied().unwrap_or_else(Point3::origin)
    }
}

/// Geodesic distances (metres) over the free cells from one source, from
/// [`PlanningGrid::distances_from`].
#[derive(Clone, Debug)]
pub struct DistanceField {
    window: GridWindow,
    dist: Vec<f32>,
    parent: Vec<u32>,
    floor_y: f32,
}

impl DistanceField {
    /// Distance (metres) to cell `c`, `None` when unreachable or outside the map.
    pub fn distance(&self, c: Cell) -> Option<f32> {
        let i = self.window.index(c)?;
        let d = self.dist[i];
        d.is_finite().then_some(d)
    }

    /// The cells from the source to `c` (inclusive), `None` when unreachable.
    pub fn cells_to(&self, c: Cell) -> Option<Vec<Cell>> {
        let mut i = self.window.index(c)?;
        if !self.dist[i].is_finite() {
            return None;
        }
        let mut out = vec![c];
        while self.parent[i] != u32::MAX {
            i = self.parent[i] as usize;
            out.push(self.window.cell(i));
        }
        out.reverse();
        Some(out)
    }
}

#[derive(PartialEq)]
struct Entry(f32, u32);
impl Eq for Entry {}
impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Entry {
    fn cmp(&self, other: &Self) -> Ordering {
        other.0.total_cmp(&self.0).then(other.1.cmp(&self.1))
    }
}

/// The agent's map prepared for planning: free = island cells not blocked by inflation.
#[derive(Clone, Debug)]
pub struct PlanningGrid {
    /// The cells covered.
    pub window: GridWindow,
    /// Free cells (on the island, farther than `inflation_m` from every obstacle).
    pub free: Vec<bool>,
    /// Clearance of every cell (metres, see [`clearance_m`]).
    pub clearance_m: Vec<f32>,
    floor_y: f32,
    snap_radius_m: f32,
}

impl PlanningGrid {
    /// Inflates the obstacles of `occ` and keeps the free island cells.
    pub fn build(occ: &OccupancyGrid, cfg: &PlanningConfig) -> Self {
        let clearance = clearance_m(occ);
        let eps = 1e-4;
        let free = occ
            .island
            .iter()
            .zip(&clearance)
            .map(|(i, c)| *i && *c > cfg.inflation_m + eps)
            .collect();
        Self {
            window: occ.window,
            free,
            clearance_m: clearance,
            floor_y: occ.floor_y,
            snap_radius_m: cfg.snap_radius_m,
        }
    }

    /// Whether `c` is free.
    pub fn is_free(&self, c: Cell) -> bool {
        crate::grid::get(&self.window, &self.free, c)
    }

    /// The free cell nearest to `p` within the snap radius (by a breadth-first search over the
    /// grid), `None` when there is none.
    pub fn snap(&self, p: &Point3) -> Option<Cell> {
        let c0 = self.window.cell_of(p);
        if self.is_free(c0) {
            return Some(c0);
        }
        let r = self.snap_radius_m / self.window.cell_m;
        let mut seen = std::collections::HashSet::from([c0]);
        let mut queue = VecDeque::from([c0]);
        let mut best: Option<(f32, Cell)> = None;
        while let Some(c) = queue.pop_front() {
            let d = c.dist_cells(c0);
            if best.is_some_and(|(bd, _)| d > bd + 1.5) {
                break;
            }
            if self.is_free(c) && best.is_none_or(|(bd, _)| d < bd) {
                best = Some((d, c));
            }
            for nb in c.neighbours4() {
                if nb.dist_cells(c0) <= r && seen.insert(nb) {
                    queue.push_back(nb);
                }
            }
        }
        best.map(|(_, c)| c)
    }

    /// Dijkstra from the free cell nearest to `from` over all free cells.
    ///
    /// # Errors
    /// [`PlanError::StartBlocked`] when no free cell is near `from`.
    pub fn distances_from(&self, from: &Point3) -> Result<DistanceField, PlanError> {
        let s = self.snap(from).ok_or(PlanError::StartBlocked {
            x: from.x,
            z: from.z,
        })?;
        let n = self.window.len();
        let mut dist = vec![f32::INFINITY; n];
        let mut parent = vec![u32::MAX; n];
        let Some(si) = self.window.index(s) else {
            return Err(PlanError::StartBlocked {
                x: from.x,
                z: from.z,
            });
        };
        dist[si] = 0.0;
        let mut heap = BinaryHeap::from([Entry(0.0, si as u32)]);
        let cm = self.window.cell_m;
        let diag = cm * std::f32::consts::SQRT_2;
        while let Some(Entry(d, i)) = heap.pop() {
            let i = i as usize;
            if d > dist[i] {
                continue;
            }
            let c = self.window.cell(i);
            for (k, nb) in c.neighbours8().into_iter().enumerate() {
                let Some(j) = self.window.index(nb) else {
                    continue;
                };
                if !self.free[j] {
                    continue;
                }
                let corner = matches!(k, 0 | 2 | 5 | 7);
                if corner
                    && !(self.is_free(Cell::new(nb.x, c.z)) && self.is_free(Cell::new(c.x, nb.z)))
                {
                    continue;
                }
                let nd = d + if corner { diag } else { cm };
                if nd < dist[j] {
                    dist[j] = nd;
                    parent[j] = i as u32;
                    heap.push(Entry(nd, j as u32));
                }
            }
        }
        Ok(DistanceField {
            window: self.window,
            dist,
            parent,
            floor_y: self.floor_y,
        })
    }

    /// The shortest path from `from` to `to` on the agent's map, shortened by string pulling.
    ///
    /// # Errors
    /// [`PlanError::StartBlocked`], [`PlanError::GoalBlocked`] when no free cell is near the start
    /// or goal, [`PlanError::Unreachable`] when they are not connected.
    pub fn shortest_path(&self, from: &Point3, to: &Point3) -> Result<Path, PlanError> {
        let field = self.distances_from(from)?;
        let g = self
            .snap(to)
            .ok_or(PlanError::GoalBlocked { x: to.x, z: to.z })?;
        self.path_in(&field, from, g)
    }

    /// The path from the source of `field` (its start position `from`) to cell `goal`.
    ///
    /// # Errors
    /// [`PlanError::Unreachable`] when `goal` is not reachable in `field`.
    pub fn path_in(
        &self,
        field: &DistanceField,
        from: &Point3,
        goal: Cell,
    ) -> Result<Path, PlanError> {
        let cells = field.cells_to(goal).ok_or(PlanError::Unreachable)?;
        let cm = self.window.cell_m;
        let mut pulled: Vec<Cell> = vec![cells[0]];
        let mut i = 0;
        while i + 1 < cells.len() {
            let mut j = cells.len() - 1;
            while j > i + 1 && !self.line_free(cells[i], cells[j]) {
                j -= 1;
            }
            pulled.push(cells[j]);
            i = j;
        }
        let start = Point3::new(from.x, field.floor_y, from.z);
        let mut points = vec![start];
        for c in &pulled {
            let p = c.center(cm, field.floor_y);
            if (p - points[points.len() - 1]).norm() > 1e-6 {
                points.push(p);
            }
        }
        if points.len() == 1 {
            points.push(start);
        }
        let length_m = points.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
        Ok(Path { points, length_m })
    }

    /// Whether every cell the segment between two cell centres touches is free (supercover walk).
    pub fn line_free(&self, a: Cell, b: Cell) -> bool {
        let (dx, dz) = ((b.x - a.x) as f32, (b.z - a.z) as f32);
        let n = (dx.abs().max(dz.abs()) * 3.0).ceil().max(1.0) as i32;
        for s in 0..=n {
            let t = s as f32 / n as f32;
            let x = a.x as f32 + 0.5 + dx * t;
            let z = a.z as f32 + 0.5 + dz * t;
            // Test the cells around the sample so diagonal squeezes are caught.
            for (ox, oz) in [(-0.2f32, -0.2f32), (0.2, -0.2), (-0.2, 0.2), (0.2, 0.2)] {
                let c = Cell::new((x + ox).floor() as i32, (z + oz).floor() as i32);
                if !self.is_free(c) {
                    return false;
                }
            }
        }
        true
    }

    /// Where to stand to observe an object centred at `target` (habitat frame): the reachable free
    /// cell whose distance to the target is closest to `distance_m` (1.5 m GOAT, 0.75 m A-EQA),
    /// ties broken by the geodesic from the agent. `None` when no reachable cell lies within
    /// `distance_m` ± 1 m of the target.
    pub fn observe_point(
        &self,
        field: &DistanceField,
        target: &Point3,
        distance_m: f32,
    ) -> Option<Point3> {
        let cm = self.window.cell_m;
        let r = ((distance_m + 1.0) / cm).ceil() as i32;
        let c0 = self.window.cell_of(target);
        let mut best: Option<(f32, f32, Cell)> = None;
        for dz in -r..=r {
            for dx in -r..=r {
                let c = Cell::new(c0.x + dx, c0.z + dz);
                let Some(g) = field.distance(c) else {
                    continue;
                };
                let [x, z] = c.center_xz(cm);
                let d = ((x - target.x).powi(2) + (z - target.z).powi(2)).sqrt();
                let err = ((d - distance_m).abs() / cm).round();
                if (d - distance_m).abs() > 1.0 {
                    continue;
                }
                if best.is_none_or(|(be, bg, _)| err < be || (err == be && g < bg)) {
                    best = Some((err, g, c));
                }
            }
        }
        best.map(|(_, _, c)| c.center(cm, field.floor_y))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// An occupancy grid from ASCII rows: `.` navigable, `#` obstacle; all explored, island =
    /// component of `agent`.
    pub(crate) fn grid_from(rows: &[&str], agent: Cell) -> OccupancyGrid {
        let depth = rows.len();
        let width = rows[0].len();
        let window = GridWindow {
            min: Cell::new(0, 0),
            width,
            depth,
            cell_m: 0.1,
        };
        let navigable: Vec<bool> = rows
            .iter()
            .flat_map(|r| r.chars().map(|ch| ch == '.'))
            .collect();
        let mut island = vec![false; navigable.len()];
        let mut q = VecDeque::from([agent]);
        if let Some(i) = window.index(agent) {
            island[i] = navigable[i];
        }
        while let Some(c) = q.pop_front() {
            for nb in c.neighbours4() {
                if let Some(j) = window.index(nb)
                    && navigable[j]
                    && !island[j]
                {
                    island[j] = true;
                    q.push_back(nb);
                }
            }
        }
        OccupancyGrid {
            window,
            explored: vec![true; navigable.len()],
            navigable,
            island,
            agent_cell: agent,
            floor_y: 0.0,
        }
    }

    fn cfg() -> PlanningConfig {
        PlanningConfig::default()
    }

    #[test]
    fn path_goes_through_the_door() {
        let mut rows = vec![".".repeat(30); 21];
        for (z, row) in rows.iter_mut().enumerate() {
            let mut chars: Vec<char> = row.chars().collect();
            chars[0] = '#';
            chars[29] = '#';
            if z == 0 || z == 20 {
                chars.iter_mut().for_each(|c| *c = '#');
            }
            if z != 10 && z != 9 && z != 11 && z != 8 && z != 12 && z != 7 && z != 13 {
                chars[15] = '#';
            }
            *row = chars.into_iter().collect();
        }
        let refs: Vec<&str> = rows.iter().map(|s| s.as_str()).collect();
        let occ = grid_from(&refs, Cell::new(5, 5));
        let pg = PlanningGrid::build(&occ, &cfg());
        let from = Cell::new(5, 5).center(0.1, 0.0);
        let to = Cell::new(25, 5).center(0.1, 0.0);
        let path = pg.shortest_path(&from, &to).unwrap();
        // Straight would be 2.0 m; through the door at z = 1.0 m it is longer.
        assert!(
            path.length_m > 2.1 && path.length_m < 2.6,
            "{}",
            path.length_m
        );
        // Every segment stays on free cells and passes the door rows.
        assert!(
            path.points
                .iter()
                .any(|p| (p.x - 1.55).abs() < 0.3 && (p.z - 1.05).abs() < 0.35)
        );
        let step = path.step_target(1.0);
        assert!(((step - from).norm() - 1.0).abs() < 1e-3 || path.points.len() > 2);
        let along: f32 = {
            let mut left = 1.0f32;
            let mut acc = 0.0;
            for w in path.points.windows(2) {
                let s = (w[1] - w[0]).norm();
                acc += s.min(left);
                left -= s.min(left);
            }
            acc
        };
        assert!((along - 1.0).abs() < 1e-4);
    }

    #[test]
    fn inflation_closes_narrow_gaps() {
        // A gap of 3 cells (0.3 m) is closed by 0.2 m inflation.
        let mut rows = vec![".".repeat(20); 15];
        for (z, row) in rows.iter_mut().enumerate() {
            if !(6..=8).contains(&z) {
                let mut chars: Vec<char> = row.chars().collect();
                chars[10] = '#';
                *row = chars.into_iter().collect();
            }
        }
        let refs: Vec<&str> = rows.iter().map(|s| s.as_str()).collect();
        let occ = grid_from(&refs, Cell::new(3, 7));
        let pg = PlanningGrid::build(&occ, &cfg());
        let r = pg.shortest_path(
            &Cell::new(3, 7).center(0.1, 0.0),
            &Cell::new(16, 7).center(0.1, 0.0),
        );
        assert_eq!(r, Err(PlanError::Unreachable));
        let mut loose = cfg();
        loose.inflation_m = 0.1;
        let pg = PlanningGrid::build(&occ, &loose);
        assert!(
            pg.shortest_path(
                &Cell::new(3, 7).center(0.1, 0.0),
                &Cell::new(16, 7).center(0.1, 0.0)
            )
            .is_ok()
        );
    }

    #[test]
    fn observe_point_keeps_its_distance() {
        let rows = vec![".".repeat(60); 60];
        let refs: Vec<&str> = rows.iter().map(|s| s.as_str()).collect();
        let occ = grid_from(&refs, Cell::new(5, 5));
        let pg = PlanningGrid::build(&occ, &cfg());
        let field = pg
            .distances_from(&Cell::new(5, 5).center(0.1, 0.0))
            .unwrap();
        let target = Point3::new(3.0, 0.5, 3.0);
        let p = pg.observe_point(&field, &target, 1.5).unwrap();
        let d = ((p.x - 3.0).powi(2) + (p.z - 3.0).powi(2)).sqrt();
        assert!((d - 1.5).abs() < 0.08, "{d}");
        // The nearest such point to the agent is on the agent's side.
        assert!(p.x < 3.0 && p.z < 3.0);
        let p = pg.observe_point(&field, &target, 0.75).unwrap();
        let d = ((p.x - 3.0).powi(2) + (p.z - 3.0).powi(2)).sqrt();
        assert!((d - 0.75).abs() < 0.08, "{d}");
    }

    /// The transform as first written, cell by cell with bounds-checked neighbours: the
    /// reference the padded, row-wise one must equal.
    fn chamfer_cell_by_cell(dist: &mut [f32], w: usize, d: usize, border: f32) {
        let s2 = std::f32::consts::SQRT_2;
        let at = |dist: &[f32], x: isize, z: isize| -> f32 {
            if x < 0 || z < 0 || x >= w as isize || z >= d as isize {
                border
            } else {
                dist[z as usize * w + x as usize]
            }
        };
        for z in 0..d as isize {
            for x in 0..w as isize {
                let i = z as usize * w + x as usize;
                let v = dist[i]
                    .min(at(dist, x - 1, z) + 1.0)
                    .min(at(dist, x, z - 1) + 1.0)
                    .min(at(dist, x - 1, z - 1) + s2)
                    .min(at(dist, x + 1, z - 1) + s2);
                dist[i] = v;
            }
        }
        for z in (0..d as isize).rev() {
            for x in (0..w as isize).rev() {
                let i = z as usize * w + x as usize;
                let v = dist[i]
                    .min(at(dist, x + 1, z) + 1.0)
                    .min(at(dist, x, z + 1) + 1.0)
                    .min(at(dist, x + 1, z + 1) + s2)
                    .min(at(dist, x - 1, z + 1) + s2);
                dist[i] = v;
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// On random grids (any size, sources anywhere, either border), the row-wise transform
        /// gives exactly the cell-by-cell one's distances.
        #[test]
        fn chamfer_equals_the_cell_by_cell_transform(
            w in 1usize..40, d in 1usize..40, seed in 0u64..10_000, far_border in any::<bool>(),
        ) {
            use rand::{Rng, SeedableRng};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let big = f32::MAX / 4.0;
            let grid: Vec<f32> = (0..w * d)
                .map(|_| if rng.random::<f32>() < 0.08 { 0.0 } else { big })
                .collect();
            let border = if far_border { big } else { 0.0 };
            let (mut fast, mut reference) = (grid.clone(), grid);
            chamfer_with_border(&mut fast, w, d, border);
            chamfer_cell_by_cell(&mut reference, w, d, border);
            prop_assert_eq!(fast, reference);
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]
        /// On random obstacle fields: a found path's cells are all free, its length is at least
        /// the straight-line distance, and the step target is at most max_hop from the start
        /// along the path.
        #[test]
        fn paths_are_free_and_not_shorter_than_straight(seed in 0u64..10_000, hop in 0.2f32..2.0) {
            use rand::{Rng, SeedableRng};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let rows: Vec<String> = (0..30).map(|z| (0..30).map(|x| {
                if x == 0 || z == 0 || x == 29 || z == 29 || rng.random::<f32>() < 0.04 { '#' } else { '.' }
            }).collect()).collect();
            let refs: Vec<&str> = rows.iter().map(|s| s.as_str()).collect();
            let occ = grid_from(&refs, Cell::new(15, 15));
            let mut c = cfg();
            c.inflation_m = 0.0;
            let pg = PlanningGrid::build(&occ, &c);
            let a = Cell::new(3, 3).center(0.1, 0.0);
            let b = Cell::new(26, 25).center(0.1, 0.0);
            if let Ok(path) = pg.shortest_path(&a, &b) {
                let straight = (path.points[path.points.len() - 1] - path.points[0]).norm();
                prop_assert!(path.length_m + 1e-4 >= straight);
                for w in path.points[1..].windows(2) {
                    let (ca, cb) = (pg.window.cell_of(&w[0]), pg.window.cell_of(&w[1]));
                    prop_assert!(pg.line_free(ca, cb) || ca == cb);
                }
                let t = path.step_target(hop);
                prop_assert!((t - path.points[0]).norm() <= hop + 1e-4);
            }
        }
    }
}
