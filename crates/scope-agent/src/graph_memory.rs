//! Graph memory: the owner of the potential graph across the steps of a subtask (METHOD.md §7),
//! as a sans-IO state machine.
//!
//! Per step: [`GraphMemory::begin_step`] counts a visit at the agent's position and notes where
//! the step's frontiers are; [`GraphMemory::handle_estimate`] takes each estimate the potential
//! estimator produces, in any order; [`GraphMemory::handle_close`] ends the step's estimate
//! phase and applies the estimates that arrived in ascending frontier-id order (graph updates do
//! not commute, and the arrival order depends on the schedule: this keeps runs deterministic);
//! [`GraphMemory::values`] then answers the policy with the value it shows next to each frontier.
//! A frontier's estimate reaches the graph once; later estimates of it (a cache hit for another
//! goal) only change its latest P.

use crate::graph::{PotentialGraph, Potentials};
use scope_core::config::MethodConfig;
use scope_map::FrontierId;
use std::collections::{BTreeMap, BTreeSet};

/// One frontier's estimate, as the potential estimator hands it to graph memory.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Estimate {
    /// The frontier.
    pub frontier: FrontierId,
    /// Its four values on the 1–5 scale.
    pub potentials: Potentials,
}

/// What graph memory knows of the step in progress.
#[derive(Debug, Default)]
struct GraphStep {
    /// Floor positions `(x, z)` of the step's frontiers (metres, habitat frame).
    positions: BTreeMap<FrontierId, [f32; 2]>,
    /// Estimates that arrived, applied at [`GraphMemory::handle_close`].
    arrived: BTreeMap<FrontierId, Potentials>,
    /// Whether the estimate phase is closed.
    closed: bool,
}

/// The potential graph of a subtask (or, with `reference_cache`, of the whole episode) and the
/// frontiers' latest estimates (see the module doc).
#[derive(Debug)]
pub struct GraphMemory {
    graph_on: bool,
    potentials_on: bool,
    reference_cache: bool,
    graph: PotentialGraph,
    latest: BTreeMap<FrontierId, f32>,
    in_graph: BTreeSet<FrontierId>,
    step: GraphStep,
}

impl GraphMemory {
    /// Empty memory for the method `cfg` (its graph settings, and whether potentials exist).
    pub fn new(cfg: &MethodConfig) -> Self {
        Self {
            graph_on: cfg.graph.enabled,
            potentials_on: cfg.potential.enabled,
            reference_cache: cfg.potential.reference_cache,
            graph: PotentialGraph::new(
                &cfg.graph,
                (cfg.potential.score_min, cfg.potential.score_max),
            ),
            latest: BTreeMap::new(),
            in_graph: BTreeSet::new(),
            step: GraphStep::default(),
        }
    }

    /// Switches to the next subtask: by default the graph is rebuilt for the new goal (its
    /// estimates were the old goal's); with `reference_cache` the estimates answer for every
    /// goal, and one graph (values, visits, update events) lives for the whole episode, as in
    /// the reference.
    pub fn new_subtask(&mut self) {
        if !self.reference_cache {
            self.graph = self.graph.cleared();
            self.latest.clear();
            self.in_graph.clear();
        }
        self.step = GraphStep::default();
    }

    /// Starts a step: one visit at the agent's floor position `agent_xz` (metres, habitat
    /// frame), and the step's `frontiers` with their floor positions; latest estimates of
    /// frontiers that are gone are forgotten.
    pub fn begin_step(&mut self, agent_xz: [f32; 2], frontiers: &[(FrontierId, [f32; 2])]) {
        if self.graph_on {
            self.graph.visit(agent_xz[0], agent_xz[1]);
        }
        self.latest
            .retain(|k, _| frontiers.iter().any(|(id, _)| id == k));
        self.step = GraphStep {
            positions: frontiers.iter().copied().collect(),
            ..GraphStep::default()
        };
    }

    /// Takes one estimate of the step (in any order). An estimate of a frontier the step does
    /// not have, or one arriving after [`GraphMemory::handle_close`], only updates the latest P.
    pub fn handle_estimate(&mut self, e: Estimate) {
        self.latest.insert(e.frontier, e.potentials.p);
        if self.in_graph.contains(&e.frontier) || !self.graph_on || self.step.closed {
            return;
        }
        if self.step.positions.contains_key(&e.frontier) {
            self.step.arrived.insert(e.frontier, e.potentials);
        }
    }

    /// Closes the step's estimate phase: the estimates that arrived are applied to the graph
    /// in ascending frontier-id order. A second call in the same step does nothing.
    pub fn handle_close(&mut self) {
        if self.step.closed {
            return;
        }
        self.step.closed = true;
        for (fid, est) in std::mem::take(&mut self.step.arrived) {
            if let Some([x, z]) = self.step.positions.get(&fid) {
                self.graph.apply(*x, *z, est);
                self.in_graph.insert(fid);
            }
        }
    }

    /// Whether the step's estimate phase is closed.
    pub fn is_closed(&self) -> bool {
        self.step.closed
    }

    /// The value the policy shows next to each of the step's frontiers: none without
    /// potentials; the graph's policy value at the frontier's position (E or P by
    /// `method.graph.policy_value`) with the graph; the latest raw P without it
    /// (`scope-no-pg`). Frontiers the step does not have get none.
    pub fn values(&self) -> BTreeMap<FrontierId, Option<f32>> {
        self.step
            .positions
            .iter()
            .map(|(id, [x, z])| {
                let v = if !self.potentials_on {
                    None
                } else if self.graph_on {
                    Some(self.graph.policy_value(*x, *z))
                } else {
                    self.latest.get(id).copied()
                };
                (*id, v)
            })
            .collect()
    }

    /// The potential graph.
    pub fn graph(&self) -> &PotentialGraph {
        &self.graph
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn est(id: u32, p: f32) -> Estimate {
        Estimate {
            frontier: FrontierId(id),
            potentials: Potentials::splat(p),
        }
    }

    proptest! {
        /// The graph after a step does not depend on the order its estimates arrived in.
        #[test]
        fn arrival_order_does_not_change_the_graph(
            scores in proptest::collection::vec(1.0f32..5.0, 1..8),
            seed in any::<u64>(),
        ) {
            let cfg = MethodConfig::default();
            let fronts: Vec<(FrontierId, [f32; 2])> = (0..scores.len())
                .map(|i| (FrontierId(i as u32), [i as f32 * 1.2, -1.0]))
                .collect();
            let run = |order: &[usize]| {
                let mut m = GraphMemory::new(&cfg);
                m.begin_step([0.0, 0.0], &fronts);
                for &i in order {
                    m.handle_estimate(est(i as u32, scores[i]));
                }
                m.handle_close();
                m.values()
            };
            let forward: Vec<usize> = (0..scores.len()).collect();
            let mut shuffled = forward.clone();
            let mut s = seed;
            for i in (1..shuffled.len()).rev() {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                shuffled.swap(i, (s >> 33) as usize % (i + 1));
            }
            prop_assert_eq!(run(&forward), run(&shuffled));
        }
    }

    #[test]
    fn an_estimate_reaches_the_graph_once_and_a_late_one_waits_for_the_next_step() {
        let cfg = MethodConfig::default();
        let mut m = GraphMemory::new(&cfg);
        let f = [(FrontierId(1), [1.0, 1.0])];
        m.begin_step([0.0, 0.0], &f);
        m.handle_estimate(est(1, 4.0));
        assert_eq!(m.graph().events(), 0, "nothing is applied before the close");
        m.handle_close();
        assert_eq!(m.graph().events(), 1);
        m.handle_close();
        assert_eq!(m.graph().events(), 1, "a second close does nothing");
        // The next step: the same frontier's estimate again (a cache hit) is not re-applied.
        m.begin_step([0.0, 0.0], &f);
        m.handle_estimate(est(1, 2.0));
        m.handle_close();
        assert_eq!(m.graph().events(), 1);
    }

    #[test]
    fn without_the_graph_the_policy_sees_the_latest_p_and_without_potentials_nothing() {
        let mut cfg = MethodConfig::default();
        cfg.graph.enabled = false;
        let mut m = GraphMemory::new(&cfg);
        m.begin_step(
            [0.0, 0.0],
            &[(FrontierId(3), [2.0, 0.0]), (FrontierId(4), [4.0, 0.0])],
        );
        m.handle_estimate(est(3, 3.5));
        m.handle_close();
        let v = m.values();
        assert_eq!(v[&FrontierId(3)], Some(3.5));
        assert_eq!(v[&FrontierId(4)], None);
        cfg.potential.enabled = false;
        let mut m = GraphMemory::new(&cfg);
        m.begin_step([0.0, 0.0], &[(FrontierId(3), [2.0, 0.0])]);
        m.handle_close();
        assert_eq!(m.values()[&FrontierId(3)], None);
    }

    #[test]
    fn a_new_subtask_rebuilds_the_graph_unless_the_reference_cache_keeps_it() {
        for keep in [false, true] {
            let mut cfg = MethodConfig::default();
            cfg.potential.reference_cache = keep;
            let mut m = GraphMemory::new(&cfg);
            m.begin_step([0.0, 0.0], &[(FrontierId(1), [1.0, 1.0])]);
            m.handle_estimate(est(1, 4.0));
            m.handle_close();
            m.new_subtask();
            assert_eq!(m.graph().events(), u64::from(keep));
        }
    }
}
