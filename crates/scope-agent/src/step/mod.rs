//! One step of an episode as a sans-IO state machine (quinn-style, STYLE.md).
//!
//! [`Agent`] holds what persists across the steps of a subtask (the potential graph, the
//! estimate cache, the rejection counts). [`Agent::start_step`] takes the step's inputs; then the
//! driver loops: [`Agent::poll_need`] says what the step needs next (a frontier render or a VLM
//! call, each with an id), [`Agent::handle_render`] / [`Agent::handle_vlm`] feed the answers back
//! in any order, and [`Agent::poll_outcome`] yields the decision once there is one. Nothing here
//! reads a clock, spawns or touches the network; `now_s` (virtual seconds) only stamps records.
//!
//! Phases of a step:
//! 1. **Estimate**: a visit is counted at the agent's position; every frontier without an
//!    estimate for the current goal gets a potential call (a render first if it has no image);
//!    the class prefilter runs alongside whenever the snapshots show any class.
//!    All of these are in flight at once; each estimate is cached as it arrives and applied to
//!    the graph before the decision in ascending frontier-id order (graph updates do not
//!    commute, and the arrival order depends on the schedule: this keeps runs deterministic).
//! 2. **Decide**: the decision prompt (prefiltered snapshots, frontiers with their values). A
//!    malformed or out-of-range answer costs one attempt and is re-asked with the parser's note.
//! 3. **Validate** (snapshot-object choices only): CONFIRM acts; REJECT re-consults the policy
//!    with an escalating note, costing one attempt. A choice rejected 3 times is accepted when
//!    picked again; counts and notes are per step, keyed by (snapshot, object). When the
//!    attempts (5 SCOPE, 3 3D-Mem) run out after a rejection, the rejected choice is executed
//!    (`forced`, the paper) or the subtask ends where the agent stands (`on_exhausted = "stop"`,
//!    the reference code); when they run out on malformed answers, the subtask ends there.
//!
//! The nearest-frontier baseline skips 1, offers only the nearest frontier (as "keep exploring")
//! and calls the VLM only when there are snapshots to recognise the goal in.

mod decide;
mod estimate;
mod types;
mod validate;

#[cfg(test)]
mod tests;

pub use types::{
    AgentError, CallId, DecisionRecord, EndReason, EqaTask, Need, RecordedChoice, StepInput,
    StepOutcome, StepReport, Task,
};

use crate::graph::PotentialGraph;
use crate::policy::ShownSnapshot;
use crate::potential::{GoalKey, PotentialCache, fallback, potential_request};
use crate::validator::Reconsideration;
use scope_core::config::PrefilterFallback;
use scope_core::config::{ExplorationKind, MethodConfig};
use scope_map::FrontierId;
use scope_vlm::parse::parse_prefilter;
use scope_vlm::prompt::{Goal, PromptSet};
use scope_vlm::{CallKind, Image, Sampling, VlmRequest};
use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;

#[derive(Debug)]
enum Pending {
    Render(FrontierId),
    Potential {
        frontier: FrontierId,
        attempt: u32,
        request: VlmRequest,
    },
    Prefilter {
        classes: Vec<String>,
    },
    Decision {
        request: VlmRequest,
    },
    Validate {
        choice: RecordedChoice,
        confidence: Option<f32>,
        reason: String,
    },
}

#[derive(Debug)]
struct StepState {
    input: StepInput,
    queue: Vec<Need>,
    pending: BTreeMap<CallId, Pending>,
    kept_classes: Option<Vec<String>>,
    shown: Vec<ShownSnapshot>,
    shown_frontiers: Vec<FrontierId>,
    attempts: u32,
    note: Option<String>,
    decisions: Vec<DecisionRecord>,
    vlm_calls: u32,
    deciding: bool,
    outcome: Option<StepOutcome>,
    /// Estimates that arrived this step, applied to the graph in frontier-id order before the
    /// decision (graph updates do not commute; arrival order depends on the schedule).
    arrived: BTreeMap<FrontierId, ([f32; 2], crate::graph::Potentials)>,
}

/// The agent of one subtask (see the module doc).
#[derive(Debug)]
pub struct Agent {
    cfg: MethodConfig,
    prompts: Arc<PromptSet>,
    sampling: Sampling,
    task: Task,
    goal_key: GoalKey,
    graph: PotentialGraph,
    cache: PotentialCache,
    latest: BTreeMap<FrontierId, f32>,
    /// Frontiers whose estimate the graph already holds (each reaches a graph once).
    in_graph: BTreeSet<FrontierId>,
    recon: Reconsideration,
    next_id: u64,
    step: Option<StepState>,
}

impl Agent {
    /// An agent for one subtask; call [`Agent::new_subtask`] for the episode's next goal.
    pub fn new(
        cfg: &MethodConfig,
        prompts: Arc<PromptSet>,
        sampling: Sampling,
        task: Task,
    ) -> Self {
        let goal_key = match &task {
            Task::Goat(g) => GoalKey::of(g),
            Task::Eqa(q) => GoalKey::question(&q.question),
        };
        Self {
            cfg: cfg.clone(),
            prompts,
            sampling,
            task,
            goal_key,
            graph: PotentialGraph::new(
                &cfg.graph,
                (cfg.potential.score_min, cfg.potential.score_max),
            ),
            cache: PotentialCache::new(cfg.potential.reference_cache),
            latest: BTreeMap::new(),
            in_graph: BTreeSet::new(),
            recon: Reconsideration::new(&cfg.validator),
            next_id: 0,
            step: None,
        }
    }

    /// Switches to the next subtask's goal: fresh rejection counts; the estimate cache persists.
    /// By default the graph is rebuilt for the new goal (its estimates are the goal's own); with
    /// `reference_cache` the estimates answer for every goal, and one graph (values, visits,
    /// update events) lives for the whole episode, as in the reference.
    pub fn new_subtask(&mut self, task: Task) {
        let cache = std::mem::take(&mut self.cache);
        let prompts = self.prompts.clone();
        let kept = self.cfg.potential.reference_cache.then(|| {
            (
                self.graph.clone(),
                std::mem::take(&mut self.in_graph),
                std::mem::take(&mut self.latest),
            )
        });
        *self = Self::new(&self.cfg, prompts, self.sampling.clone(), task);
        self.cache = cache;
        if let Some((graph, in_graph, latest)) = kept {
            self.graph = graph;
            self.in_graph = in_graph;
            self.latest = latest;
        }
    }

    /// The potential graph.
    pub fn graph(&self) -> &PotentialGraph {
        &self.graph
    }

    /// The estimate cache.
    pub fn cache(&self) -> &PotentialCache {
        &self.cache
    }

    fn id(&mut self) -> CallId {
        self.next_id += 1;
        CallId(self.next_id)
    }

    /// The goal used for potentials (A-EQA: the question itself, which `prompts/potential.j2`
    /// words as the goal).
    fn goal(&self) -> Goal {
        match &self.task {
            Task::Goat(g) => g.clone(),
            Task::Eqa(q) => Goal::question(&q.question),
        }
    }

    /// Starts a step. A step still running is abandoned.
    ///
    /// # Errors
    /// [`AgentError::Prompt`] when a request cannot be rendered.
    pub fn start_step(&mut self, input: StepInput) -> Result<(), AgentError> {
        self.recon.begin_step();
        if self.cfg.graph.enabled {
            self.graph.visit(input.agent_xz[0], input.agent_xz[1]);
        }
        let ids: Vec<FrontierId> = input.frontiers.iter().map(|f| f.id).collect();
        self.latest.retain(|k, _| ids.contains(k));
        self.step = Some(StepState {
            input,
            queue: Vec::new(),
            pending: BTreeMap::new(),
            kept_classes: None,
            shown: Vec::new(),
            shown_frontiers: Vec::new(),
            attempts: 0,
            note: None,
            decisions: Vec::new(),
            vlm_calls: 0,
            deciding: false,
            outcome: None,
            arrived: BTreeMap::new(),
        });
        let vlm_exploration = self.cfg.exploration == ExplorationKind::Vlm;
        if vlm_exploration && self.cfg.potential.enabled {
            self.request_estimates()?;
        }
        if vlm_exploration && self.cfg.policy.prefilter {
            self.request_prefilter()?;
        }
        self.maybe_decide()
    }

    fn step_ref(&self) -> &StepState {
        match &self.step {
            Some(s) => s,
            None => unreachable!("step_ref is only called while a step runs"),
        }
    }

    fn step_mut(&mut self) -> &mut StepState {
        match &mut self.step {
            Some(s) => s,
            None => unreachable!("step_mut is only called while a step runs"),
        }
    }

    fn push_vlm(&mut self, pending: Pending, request: VlmRequest) {
        let id = self.id();
        let st = self.step_mut();
        st.vlm_calls += 1;
        st.pending.insert(id, pending);
        st.queue.push(Need::Vlm {
            id,
            request: Box::new(request),
        });
    }

    /// The next thing the step needs, if any (drain until `None`).
    pub fn poll_need(&mut self) -> Option<Need> {
        let st = self.step.as_mut()?;
        if st.queue.is_empty() {
            None
        } else {
            Some(st.queue.remove(0))
        }
    }

    /// The step's report, once decided (taken: a second call returns `None`).
    pub fn poll_outcome(&mut self) -> Option<StepReport> {
        let st = self.step.as_mut()?;
        let outcome = st.outcome.take()?;
        let st = self.step.take()?;
        Some(StepReport {
            outcome,
            decisions: st.decisions,
            vlm_calls: st.vlm_calls,
        })
    }

    /// Hands over a rendered frontier snapshot and what the agent's detector found in it
    /// (`None`: the render failed; the frontier then gets the fallback estimate).
    ///
    /// # Errors
    /// [`AgentError::Prompt`] when a request cannot be rendered.
    pub fn handle_render(
        &mut self,
        id: CallId,
        image: Option<Arc<Image>>,
        detected: Vec<crate::policy::DetectedClass>,
    ) -> Result<(), AgentError> {
        let Some(st) = self.step.as_mut() else {
            return Ok(());
        };
        let Some(Pending::Render(fid)) = st.pending.remove(&id) else {
            return Ok(());
        };
        if let Some(f) = st.input.frontiers.iter_mut().find(|f| f.id == fid) {
            f.image = image.clone();
            f.detected = detected;
        }
        match image {
            Some(img) => {
                let req =
                    potential_request(&self.prompts, &self.goal(), &img, self.sampling.clone())?;
                self.push_vlm(
                    Pending::Potential {
                        frontier: fid,
                        attempt: 1,
                        request: req.clone(),
                    },
                    req,
                );
            }
            None => self.apply_estimate(fid, fallback(&self.cfg.potential)),
        }
        self.maybe_decide()
    }

    /// Hands over a VLM answer (`Err`: the call failed for good, with its message).
    ///
    /// # Errors
    /// [`AgentError::Prompt`] when a follow-up request cannot be rendered.
    pub fn handle_vlm(
        &mut self,
        now_s: f64,
        id: CallId,
        answer: Result<String, String>,
    ) -> Result<(), AgentError> {
        let Some(st) = self.step.as_mut() else {
            return Ok(());
        };
        let Some(p) = st.pending.remove(&id) else {
            return Ok(());
        };
        match p {
            Pending::Render(_) => {}
            Pending::Potential {
                frontier,
                attempt,
                request,
            } => self.handle_potential(frontier, attempt, request, answer),
            Pending::Prefilter { classes } => {
                let top_k = self.cfg.policy.prefilter_top_k as usize;
                let kept = match answer {
                    // An unusable answer keeps everything, as before.
                    Ok(t) => parse_prefilter(&t, &classes, top_k).ok(),
                    Err(_) => match self.cfg.policy.prefilter_on_failure {
                        PrefilterFallback::All => None,
                        // `classes` is sorted: the reference's first k alphabetically.
                        PrefilterFallback::FirstK => {
                            Some(classes.iter().take(top_k).cloned().collect())
                        }
                    },
                };
                self.step_mut().kept_classes = kept;
            }
            Pending::Decision { request } => return self.handle_decision(now_s, request, answer),
            Pending::Validate {
                choice,
                confidence,
                reason,
            } => return self.handle_verdict(now_s, choice, confidence, reason, answer),
        }
        self.maybe_decide()
    }

    /// The call kind of a pending VLM call (`None` for renders and unknown ids).
    pub fn pending_kind(&self, id: CallId) -> Option<CallKind> {
        self.step.as_ref()?.pending.get(&id).and_then(|p| match p {
            Pending::Render(_) => None,
            Pending::Potential { .. } => Some(CallKind::Potential),
            Pending::Prefilter { .. } => Some(CallKind::Prefilter),
            Pending::Decision { .. } => Some(match self.task {
                Task::Goat(_) => CallKind::DecisionGoat,
                Task::Eqa(_) => CallKind::DecisionEqa,
            }),
            Pending::Validate { .. } => Some(CallKind::Validate),
        })
    }
}
