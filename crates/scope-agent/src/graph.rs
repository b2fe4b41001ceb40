//! The spatio-temporal potential graph (METHOD.md §7).
//!
//! A sparse 2D grid of nodes over the floor (habitat x and z, `method.graph.cell_m` cells; a
//! node sits at its cell's centre). Each node keeps P, p_sem, p_explore, p_goal on the 1–5 scale,
//! a visit count, an update count and the update event that last touched it.
//!
//! - [`PotentialGraph::apply`]: an estimate at frontier position f updates every node whose
//!   centre lies within R of f with α = max(0, 1 − ‖x − f‖/R): X ← (1−α)·X + α·X_new for the four
//!   values; f is the frontier's navigation point (the reference keys the graph there, METHOD.md
//!   §14). Nodes no estimate has reached start at `prior_value` (0, as in the reference). With
//!   `decay` on, a node is first pulled towards `prior_value` by `decay_factor`^k, k the number of
//!   update events since the one that last touched it, this one included (the reference's
//!   exponent: a node touched at event 1 and again at event 4 decays by 0.95³). With the
//!   reference's prior 0 this is the reference's decay of the values themselves; values stay in
//!   [min(prior, 1), 5] for inputs in [1, 5]. With `damping` on, α is
//!   multiplied by `damping_after_first` once the node has had one update and by
//!   `damping_after_third` once it has had three. Nodes at distance ≥ R are not touched at all.
//! - [`PotentialGraph::visit`]: each step, nodes within `visit_radius_m` of the agent get one
//!   visit (in the true position: the reference mirrors one axis here, a bug not copied).
//! - [`PotentialGraph::exploration_value`]: E = (w_pot·P + w_sem·p_sem + w_explore·p_explore +
//!   w_goal·p_goal) / Σw · max(visit_floor, 1/(1 + γ·visits)). With the reference weights
//!   (0.5/0/0.3/0.2, Σw = 1) the normalisation changes nothing.
//! - [`PotentialGraph::policy_value`]: what the policy sees next to a frontier — E (the paper) or
//!   P (the reference code), clamped to [score_min, score_max] and printed with two decimals.
//! - [`PotentialGraph::scalar_layer`]: the node values as a dense grid for the top-down map.
//!
//! Pure data: no clock, no I/O; update events are counted, not timed.

use scope_core::config::{GraphConfig, PolicyValue};
use std::collections::BTreeMap;

/// One estimate's four values on the 1–5 scale (METHOD.md §6).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Potentials {
    /// The frontier potential P.
    pub p: f32,
    /// Semantic richness.
    pub sem: f32,
    /// Explorability.
    pub explore: f32,
    /// Goal relevance.
    pub goal: f32,
}

impl Potentials {
    /// All four values equal to `v`.
    pub fn splat(v: f32) -> Self {
        Self {
            p: v,
            sem: v,
            explore: v,
            goal: v,
        }
    }

    fn lerp(self, to: Potentials, a: f32) -> Self {
        let f = |x: f32, y: f32| (1.0 - a) * x + a * y;
        Self {
            p: f(self.p, to.p),
            sem: f(self.sem, to.sem),
            explore: f(self.explore, to.explore),
            goal: f(self.goal, to.goal),
        }
    }
}

/// The integer cell of a node (x and z indices of `cell_m` cells).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct NodeCell {
    /// Index along habitat x.
    pub x: i32,
    /// Index along habitat z.
    pub z: i32,
}

/// One node of the graph.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Node {
    /// The four values.
    pub values: Potentials,
    /// Steps on which the agent was within `visit_radius_m`.
    pub visits: u32,
    /// Estimates that reached it (α > 0).
    pub updates: u32,
    /// The update event that last touched it (0 = never).
    pub last_event: u64,
}

/// The potential graph. See the module doc for the formulas.
#[derive(Clone, Debug)]
pub struct PotentialGraph {
    cfg: GraphConfig,
    score_range: (f32, f32),
    nodes: BTreeMap<NodeCell, Node>,
    events: u64,
}

/// A dense grid of values for the top-down map (the shape of `scope_map::topdown::ScalarLayer`).
#[derive(Clone, Debug, PartialEq)]
pub struct GraphLayer {
    /// World `(x, z)` of the grid's smallest corner (metres).
    pub origin_xz: [f32; 2],
    /// Cell side (metres).
    pub cell_m: f32,
    /// Columns (along x).
    pub width: usize,
    /// Rows (along z).
    pub depth: usize,
    /// Values row-major along z; NaN where there is no node.
    pub values: Vec<f32>,
}

impl PotentialGraph {
    /// An empty graph. `score_range` is `(score_min, score_max)` of `[method.potential]`, the
    /// scale [`PotentialGraph::policy_value`] is clamped to.
    pub fn new(cfg: &GraphConfig, score_range: (f32, f32)) -> Self {
        Self {
            cfg: cfg.clone(),
            score_range,
            nodes: BTreeMap::new(),
            events: 0,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &GraphConfig {
        &self.cfg
    }

    /// An empty graph with the same settings.
    pub fn cleared(&self) -> Self {
        Self::new(&self.cfg, self.score_range)
    }

    /// The cell containing the floor point `(x, z)` (metres, habitat frame).
    pub fn cell_of(&self, x: f32, z: f32) -> NodeCell {
        NodeCell {
            x: (x / self.cfg.cell_m).floor() as i32,
            z: (z / self.cfg.cell_m).floor() as i32,
        }
    }

    /// The centre `(x, z)` of a cell (metres).
    pub fn center_of(&self, c: NodeCell) -> [f32; 2] {
        [
            (c.x as f32 + 0.5) * self.cfg.cell_m,
            (c.z as f32 + 0.5) * self.cfg.cell_m,
        ]
    }

    /// The node of a cell, if any estimate or visit created it.
    pub fn node(&self, c: NodeCell) -> Option<&Node> {
        self.nodes.get(&c)
    }

    /// Every node, by cell.
    pub fn nodes(&self) -> impl Iterator<Item = (&NodeCell, &Node)> {
        self.nodes.iter()
    }

    /// Update events applied so far.
    pub fn events(&self) -> u64 {
        self.events
    }

    fn fresh(&self) -> Node {
        Node {
            values: Potentials::splat(self.cfg.prior_value),
            visits: 0,
            updates: 0,
            last_event: 0,
        }
    }

    /// Cells whose centres lie within `radius_m` of `(x, z)`, with their distances (metres).
    fn cells_within(&self, x: f32, z: f32, radius_m: f32) -> Vec<(NodeCell, f32)> {
        let c = self.cfg.cell_m;
        let (x0, x1) = (
            ((x - radius_m) / c).floor() as i32 - 1,
            ((x + radius_m) / c).ceil() as i32,
        );
        let (z0, z1) = (
            ((z - radius_m) / c).floor() as i32 - 1,
            ((z + radius_m) / c).ceil() as i32,
        );
        let mut out = Vec::new();
        for iz in z0..=z1 {
            for ix in x0..=x1 {
                let cell = NodeCell { x: ix, z: iz };
                let [cx, cz] = self.center_of(cell);
                let d = ((cx - x).powi(2) + (cz - z).powi(2)).sqrt();
                if d <= radius_m {
                    out.push((cell, d));
                }
            }
        }
        out
    }

    /// Applies one estimate at the frontier position `(x, z)` (metres) as one update event.
    /// Returns the number of nodes it changed (those at distance < R).
    pub fn apply(&mut self, x: f32, z: f32, estimate: Potentials) -> usize {
        if !(x.is_finite() && z.is_finite()) {
            tracing::warn!(x, z, "potential estimate at a non-finite position ignored");
            return 0;
        }
        self.events += 1;
        let event = self.events;
        let r = self.cfg.radius_m;
        let mut touched = 0;
        for (cell, d) in self.cells_within(x, z, r) {
            let alpha = (1.0 - d / r).max(0.0);
            if alpha <= 0.0 {
                continue;
            }
            let fresh = self.fresh();
            let cfg = &self.cfg;
            let node = self.nodes.entry(cell).or_insert(fresh);
            if cfg.decay && node.updates > 0 {
                let k = event.saturating_sub(node.last_event);
                let f = cfg.decay_factor.powi(k.min(i32::MAX as u64) as i32);
                node.values = Potentials::splat(cfg.prior_value).lerp(node.values, f);
            }
            let mut a = alpha;
            if cfg.damping {
                if node.updates >= 3 {
                    a *= cfg.damping_after_third;
                } else if node.updates >= 1 {
                    a *= cfg.damping_after_first;
                }
            }
            node.values = node.values.lerp(estimate, a);
            node.updates += 1;
            node.last_event = event;
            touched += 1;
        }
        touched
    }

    /// Counts one visit for every node within `visit_radius_m` of the agent at `(x, z)`
    /// (metres), creating nodes at the prior where none exist. Returns how many were visited.
    pub fn visit(&mut self, x: f32, z: f32) -> usize {
        if !(x.is_finite() && z.is_finite()) {
            return 0;
        }
        let cells = self.cells_within(x, z, self.cfg.visit_radius_m);
        let n = cells.len();
        for (cell, _) in cells {
            let fresh = self.fresh();
            self.nodes.entry(cell).or_insert(fresh).visits += 1;
        }
        n
    }

    /// The visit factor max(visit_floor, 1/(1 + γ·visits)).
    pub fn visit_factor(&self, visits: u32) -> f32 {
        (1.0 / (1.0 + self.cfg.visit_gamma * visits as f32)).max(self.cfg.visit_floor)
    }

    /// E of a node (see the module doc).
    pub fn node_exploration_value(&self, node: &Node) -> f32 {
        let g = &self.cfg;
        let v = node.values;
        let wsum = g.weight_potential + g.weight_semantic + g.weight_explore + g.weight_goal;
        let weighted = (g.weight_potential * v.p
            + g.weight_semantic * v.sem
            + g.weight_explore * v.explore
            + g.weight_goal * v.goal)
            / wsum.max(f32::MIN_POSITIVE);
        weighted * self.visit_factor(node.visits)
    }

    /// E at the floor point `(x, z)` (the node containing it; a missing node is at the prior
    /// with no visits).
    pub fn exploration_value(&self, x: f32, z: f32) -> f32 {
        let node = self
            .node(self.cell_of(x, z))
            .copied()
            .unwrap_or_else(|| self.fresh());
        self.node_exploration_value(&node)
    }

    /// P at the floor point `(x, z)` (the prior where there is no node).
    pub fn potential(&self, x: f32, z: f32) -> f32 {
        self.node(self.cell_of(x, z))
            .map_or(self.cfg.prior_value, |n| n.values.p)
    }

    /// What the policy is shown for a frontier at `(x, z)`: E or P per `policy_value`, clamped
    /// to the score range (the 1–5 scale).
    pub fn policy_value(&self, x: f32, z: f32) -> f32 {
        let v = match self.cfg.policy_value {
            PolicyValue::Exploration => self.exploration_value(x, z),
            PolicyValue::Potential => self.potential(x, z),
        };
        v.clamp(self.score_range.0, self.score_range.1)
    }

    /// The exploration values of every node as a dense grid over their bounding box (for the
    /// top-down map's scalar layer); `None` when the graph is empty.
    pub fn scalar_layer(&self) -> Option<GraphLayer> {
        let (first, _) = self.nodes.first_key_value()?;
        let (mut x0, mut x1, mut z0, mut z1) = (first.x, first.x, first.z, first.z);
        for c in self.nodes.keys() {
            x0 = x0.min(c.x);
            x1 = x1.max(c.x);
            z0 = z0.min(c.z);
            z1 = z1.max(c.z);
        }
        let width = (x1 - x0 + 1) as usize;
        let depth = (z1 - z0 + 1) as usize;
        let mut values = vec![f32::NAN; width * depth];
        for (c, n) in &self.nodes {
            let i = (c.z - z0) as usize * width + (c.x - x0) as usize;
            values[i] = self.node_exploration_value(n);
        }
        Some(GraphLayer {
            origin_xz: [x0 as f32 * self.cfg.cell_m, z0 as f32 * self.cfg.cell_m],
            cell_m: self.cfg.cell_m,
            width,
            depth,
            values,
        })
    }
}

/// Formats a value shown to the policy: two decimals (`3.25`).
pub fn format_value(v: f32) -> String {
    format!("{v:.2}")
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn plain() -> GraphConfig {
        // A non-zero prior makes the blend visible in the numbers below.
        GraphConfig {
            decay: false,
            damping: false,
            prior_value: 3.0,
            ..GraphConfig::default()
        }
    }

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() < 1e-4
    }

    #[test]
    fn one_frontier_updates_nodes_by_distance() {
        let mut g = PotentialGraph::new(&plain(), (1.0, 5.0));
        // The frontier at the centre of cell (2, 2): (2.5, 2.5).
        let est = Potentials {
            p: 5.0,
            sem: 4.5,
            explore: 1.5,
            goal: 3.0,
        };
        let touched = g.apply(2.5, 2.5, est);
        // Node at the frontier: α = 1, takes the estimate.
        let n = g.node(NodeCell { x: 2, z: 2 }).unwrap();
        assert_eq!(n.values, est);
        assert_eq!(n.updates, 1);
        // Node (3, 2) at 1 m: α = 2/3, P = 1/3·3 + 2/3·5 = 4.3333.
        let n = g.node(NodeCell { x: 3, z: 2 }).unwrap();
        assert!(close(n.values.p, 13.0 / 3.0), "{:?}", n.values);
        assert!(
            close(n.values.explore, 3.0 - 2.0 / 3.0 * 1.5),
            "{:?}",
            n.values
        );
        // Node (4, 4) at 2√2 ≈ 2.828 m: α = 1 − 2.828/3 = 0.0572, P = 3 + 0.0572·2 = 3.1144.
        let n = g.node(NodeCell { x: 4, z: 4 }).unwrap();
        let a = 1.0 - 8f32.sqrt() / 3.0;
        assert!(close(n.values.p, 3.0 + 2.0 * a), "{:?}", n.values);
        // Node (5, 2) at exactly 3 m: α = 0, untouched (not created).
        assert!(g.node(NodeCell { x: 5, z: 2 }).is_none());
        // Cells with centres strictly within 3 m of a cell centre: 1 + 4·(1+2) + 4·(count)...
        // counted directly: |dx|,|dz| integer with dx² + dz² < 9.
        let expect = (-3i32..=3)
            .flat_map(|dx| (-3i32..=3).map(move |dz| (dx, dz)))
            .filter(|(dx, dz)| dx * dx + dz * dz < 9)
            .count();
        assert_eq!(touched, expect);
        assert_eq!(expect, 25);
    }

    #[test]
    fn two_overlapping_frontiers_blend_in_order() {
        let mut g = PotentialGraph::new(&plain(), (1.0, 5.0));
        g.apply(0.5, 0.5, Potentials::splat(5.0));
        g.apply(2.5, 0.5, Potentials::splat(1.0));
        // Node (1, 0) is 1 m from both. First: 3 + 2/3·2 = 4.3333; then with α = 2/3 towards 1:
        // 1/3·4.3333 + 2/3·1 = 2.1111.
        let n = g.node(NodeCell { x: 1, z: 0 }).unwrap();
        assert!(
            close(n.values.p, 1.0 / 3.0 * 13.0 / 3.0 + 2.0 / 3.0),
            "{:?}",
            n.values
        );
        assert_eq!(n.updates, 2);
        // Node (0, 0) at 0 and 2 m: 5, then α = 1/3 towards 1: 2/3·5 + 1/3 = 3.6667.
        let n = g.node(NodeCell { x: 0, z: 0 }).unwrap();
        assert!(close(n.values.p, 11.0 / 3.0), "{:?}", n.values);
    }

    #[test]
    fn decay_and_damping_follow_the_reference() {
        let cfg = GraphConfig::default(); // prior 0, decay 0.95, damping 0.7 / 0.5
        let mut g = PotentialGraph::new(&cfg, (1.0, 5.0));
        let at = NodeCell { x: 0, z: 0 };
        g.apply(0.5, 0.5, Potentials::splat(5.0)); // event 1: α = 1 from the prior 0 -> 5
        assert!(close(g.node(at).unwrap().values.p, 5.0));
        // Two events far away (no touch), then one at the node (event 4): the reference decays
        // by 0.95^(4 − 1) = 0.95³ towards 0, then blends with the damped α = 0.7.
        g.apply(100.5, 0.5, Potentials::splat(1.0));
        g.apply(100.5, 0.5, Potentials::splat(1.0));
        g.apply(0.5, 0.5, Potentials::splat(1.0));
        let decayed = 5.0 * 0.95f32.powi(3);
        let v = g.node(at).unwrap().values.p;
        assert!(close(v, 0.3 * decayed + 0.7), "{v}");
        // Third update (updates = 2 before, one event since: ×0.95): still 0.7; fourth
        // (updates = 3 before): 0.5.
        g.apply(0.5, 0.5, Potentials::splat(5.0));
        let v3 = 0.3 * 0.95 * (0.3 * decayed + 0.7) + 0.7 * 5.0;
        assert!(close(g.node(at).unwrap().values.p, v3), "{v3}");
        g.apply(0.5, 0.5, Potentials::splat(1.0));
        let v4 = 0.5 * 0.95 * v3 + 0.5 * 1.0;
        assert!(close(g.node(at).unwrap().values.p, v4));
        assert_eq!(g.node(at).unwrap().updates, 4);
    }

    #[test]
    fn untouched_nodes_start_at_zero_as_in_the_reference() {
        let g = PotentialGraph::new(&GraphConfig::default(), (1.0, 5.0));
        assert_eq!(g.potential(7.5, 7.5), 0.0);
        assert_eq!(g.exploration_value(7.5, 7.5), 0.0);
        // What the policy is shown stays on the 1–5 scale.
        assert_eq!(g.policy_value(7.5, 7.5), 1.0);
        // One estimate 1 m away: α = 2/3 of the way from 0.
        let mut g = g;
        g.apply(0.5, 0.5, Potentials::splat(4.5));
        let n = g.node(NodeCell { x: 1, z: 0 }).unwrap();
        assert!(close(n.values.p, 3.0), "{:?}", n.values);
    }

    #[test]
    fn visits_penalise_exploration_value() {
        let mut g = PotentialGraph::new(&plain(), (1.0, 5.0));
        g.apply(
            0.5,
            0.5,
            Potentials {
                p: 4.0,
                sem: 5.0,
                explore: 2.0,
                goal: 3.0,
            },
        );
        // E with the reference weights: 0.5·4 + 0·5 + 0.3·2 + 0.2·3 = 3.2.
        assert!(close(g.exploration_value(0.5, 0.5), 3.2));
        // The agent at (0.5, 1.5): nodes within 1.5 m of it, (0, 0) at 1 m among them.
        let n = g.visit(0.5, 1.5);
        assert!(n >= 5, "{n}");
        assert_eq!(g.node(NodeCell { x: 0, z: 0 }).unwrap().visits, 1);
        // 1/(1 + 0.5) = 2/3.
        assert!(close(g.exploration_value(0.5, 0.5), 3.2 * 2.0 / 3.0));
        // The node (0, 3) is 2 m away: not visited.
        assert!(g.node(NodeCell { x: 0, z: 3 }).is_none());
        for _ in 0..99 {
            g.visit(0.5, 1.5);
        }
        // 100 visits: 1/51 < 0.1, the floor holds.
        assert!(close(g.exploration_value(0.5, 0.5), 0.32));
        assert!(close(g.visit_factor(100), 0.1));
    }

    #[test]
    fn policy_value_both_ways() {
        let est = Potentials {
            p: 4.0,
            sem: 5.0,
            explore: 2.0,
            goal: 3.0,
        };
        let mut g = PotentialGraph::new(&plain(), (1.0, 5.0));
        g.apply(0.5, 0.5, est);
        g.visit(0.5, 0.5);
        // Paper: E = 3.2 · 2/3 = 2.1333 -> "2.13".
        assert_eq!(format_value(g.policy_value(0.5, 0.5)), "2.13");
        let mut g = PotentialGraph::new(
            &GraphConfig {
                policy_value: PolicyValue::Potential,
                ..plain()
            },
            (1.0, 5.0),
        );
        g.apply(0.5, 0.5, est);
        g.visit(0.5, 0.5);
        // Reference code: P of the node, visits ignored.
        assert_eq!(format_value(g.policy_value(0.5, 0.5)), "4.00");
        // Far from any estimate: the prior.
        assert_eq!(format_value(g.policy_value(50.0, 50.0)), "3.00");
        // Clamped to the 1–5 scale even when E falls below 1.
        let mut g = PotentialGraph::new(&plain(), (1.0, 5.0));
        g.apply(0.5, 0.5, Potentials::splat(1.0));
        for _ in 0..50 {
            g.visit(0.5, 0.5);
        }
        assert_eq!(g.policy_value(0.5, 0.5), 1.0);
    }

    #[test]
    fn scalar_layer_covers_the_nodes() {
        let mut g = PotentialGraph::new(&plain(), (1.0, 5.0));
        assert!(g.scalar_layer().is_none());
        g.apply(0.5, 0.5, Potentials::splat(5.0));
        let l = g.scalar_layer().unwrap();
        assert_eq!((l.width, l.depth), (5, 5));
        assert_eq!(l.origin_xz, [-2.0, -2.0]);
        // Centre of the layer = node (0, 0).
        assert!(close(l.values[2 * 5 + 2], 5.0));
        // Every cell centre with dx² + dz² < 9 (all 25 of the 5 × 5 box) is a node.
        assert!(l.values.iter().all(|v| !v.is_nan()));
        // A second estimate 10 m away leaves the cells in between without nodes.
        g.apply(10.5, 0.5, Potentials::splat(1.0));
        let l = g.scalar_layer().unwrap();
        assert_eq!((l.width, l.depth), (15, 5));
        assert!(l.values[2 * 15 + 5].is_nan());
        assert!(close(l.values[2 * 15 + 12], 1.0));
    }

    fn arb_pot() -> impl Strategy<Value = Potentials> {
        (1.0f32..=5.0, 1.0f32..=5.0, 1.0f32..=5.0, 1.0f32..=5.0).prop_map(
            |(p, sem, explore, goal)| Potentials {
                p,
                sem,
                explore,
                goal,
            },
        )
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn values_stay_in_range(
            ups in prop::collection::vec((-10.0f32..10.0, -10.0f32..10.0, arb_pot()), 1..30),
            decay in any::<bool>(),
            damping in any::<bool>(),
            prior_value in prop_oneof![Just(0.0f32), Just(3.0f32)],
        ) {
            let cfg = GraphConfig { decay, damping, prior_value, ..GraphConfig::default() };
            // Values lie between the prior (where nodes start and decay to) and the inputs.
            let lo = prior_value.min(1.0);
            let mut g = PotentialGraph::new(&cfg, (1.0, 5.0));
            for (x, z, e) in ups {
                g.apply(x, z, e);
                g.visit(z, x);
            }
            for (_, n) in g.nodes() {
                for v in [n.values.p, n.values.sem, n.values.explore, n.values.goal] {
                    prop_assert!((lo - 1e-4..=5.0 + 1e-4).contains(&v), "{v}");
                }
                let e = g.node_exploration_value(n);
                prop_assert!((0.1 * lo - 1e-4..=5.0 + 1e-4).contains(&e), "{e}");
            }
        }

        #[test]
        fn updates_beyond_r_change_nothing(
            ups in prop::collection::vec((-5.0f32..5.0, -5.0f32..5.0, arb_pot()), 1..10),
            probe in (-5.0f32..5.0, -5.0f32..5.0),
            angle in 0.0f32..std::f32::consts::TAU,
            extra in 0.0f32..20.0,
            e in arb_pot(),
        ) {
            let mut g = PotentialGraph::new(&GraphConfig::default(), (1.0, 5.0));
            for (x, z, e) in ups {
                g.apply(x, z, e);
            }
            let cell = g.cell_of(probe.0, probe.1);
            let before = g.node(cell).copied();
            let [cx, cz] = g.center_of(cell);
            // An estimate at distance ≥ R from the node's centre.
            let d = 3.0 + 1e-3 + extra;
            g.apply(cx + d * angle.cos(), cz + d * angle.sin(), e);
            prop_assert_eq!(g.node(cell).copied(), before);
        }
    }
}
