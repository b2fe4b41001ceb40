//! One step of an episode as a sans-IO state machine (quinn-style, STYLE.md).
//!
//! [`Agent`] composes the four machines that own SCOPE's state — [`GraphMemory`] (the potential
//! graph), [`Estimator`] (potential calls and the estimate cache), [`Policy`] (prefilter,
//! decision, attempts) and [`Validator`] (verdicts, rejection counts, notes) — in one object,
//! with the step barrier between them done by plain calls: the in-driver path, used by tests
//! and as the baseline of `cargo bench --bench agent`. The runtime runs the same four machines
//! in actors of their own (`scope_runtime::actors`), with the same barrier done by messages.
//! [`Agent::start_step`] takes the step's inputs; then the driver loops: [`Agent::poll_need`] says what the step needs next (a frontier render or a VLM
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
//!    The phase closes when the estimator has nothing left to wait for; graph memory then
//!    applies the step's estimates and hands the policy its values.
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

mod types;

#[cfg(test)]
mod tests;

pub use types::{
    AgentError, CallId, DecisionRecord, EndReason, EqaTask, Need, RecordedChoice, StepInput,
    StepOutcome, StepReport, Task,
};

use crate::estimator::Estimator;
use crate::graph::PotentialGraph;
use crate::graph_memory::GraphMemory;
use crate::policy::{Policy, PolicyNeed};
use crate::potential::PotentialCache;
use crate::validator::Validator;
use scope_core::config::MethodConfig;
use scope_map::FrontierId;
use scope_vlm::prompt::PromptSet;
use scope_vlm::{CallKind, Image, Sampling};
use std::collections::VecDeque;
use std::sync::Arc;

/// The agent of one episode's subtasks: the four machines and the barrier between them (see
/// the module doc).
#[derive(Debug)]
pub struct Agent {
    graph: GraphMemory,
    estimator: Estimator,
    policy: Policy,
    validator: Validator,
    /// Needs of the step not handed out yet, in the order the machines raised them.
    queue: VecDeque<Need>,
    /// Calls of the step made by the estimator and the validator (the policy counts its own).
    other_calls: u32,
}

impl Agent {
    /// An agent for one subtask; call [`Agent::new_subtask`] for the episode's next goal.
    pub fn new(
        cfg: &MethodConfig,
        prompts: Arc<PromptSet>,
        sampling: Sampling,
        task: Task,
    ) -> Self {
        Self {
            graph: GraphMemory::new(cfg),
            estimator: Estimator::new(cfg, prompts.clone(), sampling.clone(), &task),
            validator: Validator::new(cfg, prompts.clone(), sampling.clone(), task.clone()),
            policy: Policy::new(cfg, prompts, sampling, task),
            queue: VecDeque::new(),
            other_calls: 0,
        }
    }

    /// Switches to the next subtask's goal: fresh rejection counts; the estimate cache persists;
    /// graph memory starts over unless `reference_cache` keeps it (see
    /// [`GraphMemory::new_subtask`]).
    pub fn new_subtask(&mut self, task: Task) {
        self.graph.new_subtask();
        self.estimator.new_subtask(&task);
        self.validator.new_subtask(task.clone());
        self.policy.new_subtask(task);
        self.queue.clear();
    }

    /// The potential graph.
    pub fn graph(&self) -> &PotentialGraph {
        self.graph.graph()
    }

    /// Graph memory.
    pub fn graph_memory(&self) -> &GraphMemory {
        &self.graph
    }

    /// The estimate cache.
    pub fn cache(&self) -> &PotentialCache {
        self.estimator.cache()
    }

    /// Starts a step. A step still running is abandoned.
    ///
    /// # Errors
    /// [`AgentError::Prompt`] when a request cannot be rendered.
    pub fn start_step(&mut self, input: StepInput) -> Result<(), AgentError> {
        self.queue.clear();
        self.other_calls = 0;
        self.validator.begin_step();
        let positions: Vec<(FrontierId, [f32; 2])> = input
            .frontiers
            .iter()
            .map(|f| (f.id, f.position_xz))
            .collect();
        self.graph.begin_step(input.agent_xz, &positions);
        let images: Vec<(FrontierId, Option<Arc<Image>>)> = input
            .frontiers
            .iter()
            .map(|f| (f.id, f.image.clone()))
            .collect();
        self.estimator.start_step(&images)?;
        self.policy.start_step(input)?;
        self.pump(0.0)
    }

    /// Moves what each machine produced to the one that takes it, until nothing moves: needs to
    /// the queue, estimates to graph memory, the closed phase's values to the policy, choices to
    /// the validator and its replies back.
    fn pump(&mut self, now_s: f64) -> Result<(), AgentError> {
        loop {
            while let Some(n) = self.estimator.poll_need() {
                self.other_calls += u32::from(matches!(n, Need::Vlm { .. }));
                self.queue.push_back(n);
            }
            while let Some(e) = self.estimator.poll_estimate() {
                self.graph.handle_estimate(e);
            }
            if self.estimator.is_settled() && !self.graph.is_closed() {
                self.graph.handle_close();
                self.policy.handle_values(self.graph.values())?;
            }
            while let Some(n) = self.policy.poll_need() {
                match n {
                    PolicyNeed::Vlm { id, request } => {
                        self.queue.push_back(Need::Vlm { id, request })
                    }
                    PolicyNeed::Validate(case) => self.validator.handle_case(*case)?,
                }
            }
            while let Some(n) = self.validator.poll_need() {
                self.other_calls += 1;
                self.queue.push_back(n);
            }
            match self.validator.poll_reply() {
                Some(r) => self.policy.handle_verdict(now_s, r)?,
                None => return Ok(()),
            }
        }
    }

    /// The next thing the step needs, if any (drain until `None`).
    pub fn poll_need(&mut self) -> Option<Need> {
        self.queue.pop_front()
    }

    /// The step's report, once decided (taken: a second call returns `None`).
    pub fn poll_outcome(&mut self) -> Option<StepReport> {
        let mut rep = self.policy.poll_outcome()?;
        rep.vlm_calls += self.other_calls;
        self.queue.clear();
        Some(rep)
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
        let CallId::Render(frontier) = id else {
            return Ok(());
        };
        if !self.estimator.owns(id) {
            return Ok(());
        }
        self.estimator.handle_render(id, image.as_ref())?;
        self.policy.handle_render(frontier, image, detected);
        self.pump(0.0)
    }

    /// Hands over a VLM answer (`Err`: the call failed for good, with its message); `now_s`
    /// (virtual seconds) stamps the decision records.
    ///
    /// # Errors
    /// [`AgentError::Prompt`] when a follow-up request cannot be rendered.
    pub fn handle_vlm(
        &mut self,
        now_s: f64,
        id: CallId,
        answer: Result<String, String>,
    ) -> Result<(), AgentError> {
        match id {
            CallId::Render(_) => return Ok(()),
            CallId::Potential { .. } => self.estimator.handle_vlm(id, answer),
            CallId::Chain(_) if self.validator.owns(id) => self
                .validator
                .handle_vlm(id, answer.as_deref().map_err(String::as_str)),
            CallId::Prefilter | CallId::Chain(_) => self.policy.handle_vlm(now_s, id, answer)?,
        }
        self.pump(now_s)
    }

    /// The call kind of a pending VLM call (`None` for renders and unknown ids).
    pub fn pending_kind(&self, id: CallId) -> Option<CallKind> {
        match id {
            CallId::Render(_) => None,
            CallId::Potential { .. } => self.estimator.owns(id).then_some(CallKind::Potential),
            CallId::Chain(_) if self.validator.owns(id) => Some(CallKind::Validate),
            CallId::Prefilter => self.policy.owns(id).then_some(CallKind::Prefilter),
            CallId::Chain(_) => self.policy.owns(id).then(|| self.policy.decision_kind()),
        }
    }
}
