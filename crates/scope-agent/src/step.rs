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
//!    the class prefilter runs alongside when there are more classes than `prefilter_top_k`.
//!    All of these are in flight at once; each estimate is cached as it arrives and applied to
//!    the graph before the decision in ascending frontier-id order (graph updates do not
//!    commute, and the arrival order depends on the schedule: this keeps runs deterministic).
//! 2. **Decide**: the decision prompt (prefiltered snapshots, frontiers with their values). A
//!    malformed or out-of-range answer costs one attempt and is re-asked with the parser's note.
//! 3. **Validate** (snapshot-object choices only): CONFIRM acts; REJECT re-consults the policy
//!    with an escalating note, costing one attempt. A choice rejected 3 times is accepted when
//!    picked again. When the attempts (5 SCOPE, 3 3D-Mem) run out after a rejection, the rejected
//!    choice is executed (`forced`); when they run out on malformed answers, the subtask ends
//!    where the agent stands.
//!
//! The nearest-frontier baseline skips 1, offers only the nearest frontier (as "keep exploring")
//! and calls the VLM only when there are snapshots to recognise the goal in.

use crate::graph::PotentialGraph;
use crate::policy::{
    FrontierInput, MemorySnapshot, ShownSnapshot, filter_snapshots, frontier_view,
    prefilter_request, seen_classes, snapshot_views,
};
use crate::potential::{GoalKey, PotentialCache, fallback, parse_estimate, potential_request};
use crate::validator::{Reconsideration, validate_request};
use scope_core::InstanceId;
use scope_core::config::{ExplorationKind, MethodConfig};
use scope_map::FrontierId;
use scope_vlm::parse::{
    EqaChoice, GoatChoice, Verdict, parse_decision_eqa, parse_decision_goat, parse_prefilter,
};
use scope_vlm::prompt::{
    DecisionEqaPrompt, DecisionGoatPrompt, EqaClaim, Goal, PromptError, PromptSet,
};
use scope_vlm::{CallKind, Image, Sampling, VlmRequest};
use std::collections::BTreeMap;
use std::sync::Arc;

/// Errors of the agent layer.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// A prompt template failed to render (templates are checked at start-up, so this is a
    /// prompt shape the checks did not cover).
    #[error("cannot build a VLM request: {0}")]
    Prompt(#[from] PromptError),
}

/// What a subtask is about.
#[derive(Clone, Debug)]
pub enum Task {
    /// A GOAT subtask.
    Goat(Goal),
    /// An A-EQA question.
    Eqa(EqaTask),
}

/// An A-EQA question.
#[derive(Clone, Debug)]
pub struct EqaTask {
    /// The question.
    pub question: String,
    /// The reference answer (surrogate grounding only).
    pub grounding_answer: Option<String>,
    /// Instances whose sight answers it (surrogate grounding only).
    pub grounding_instances: Vec<InstanceId>,
}

/// The id of one call or render a step asked for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct CallId(pub u64);

/// What a step needs from the driver.
#[derive(Debug)]
pub enum Need {
    /// Render the snapshot of a frontier that has none (facing it from the agent's position)
    /// and pass it to [`Agent::handle_render`].
    Render {
        /// The id to answer with.
        id: CallId,
        /// The frontier.
        frontier: FrontierId,
    },
    /// Make a VLM call and pass the answer text (or the failure) to [`Agent::handle_vlm`].
    Vlm {
        /// The id to answer with.
        id: CallId,
        /// The request.
        request: Box<VlmRequest>,
    },
}

/// The inputs of one step.
#[derive(Clone, Debug)]
pub struct StepInput {
    /// The agent's floor position `(x, z)` (metres, habitat frame).
    pub agent_xz: [f32; 2],
    /// The agent's heading (radians; 0 looks along −z).
    pub agent_yaw_rad: f32,
    /// The current forward view.
    pub forward: Option<Arc<Image>>,
    /// Memory snapshots.
    pub snapshots: Vec<MemorySnapshot>,
    /// Current frontiers (stable ids).
    pub frontiers: Vec<FrontierInput>,
}

/// What a decision call chose, as recorded.
#[derive(Clone, Debug, PartialEq)]
pub enum RecordedChoice {
    /// A frontier.
    Frontier(FrontierId),
    /// A snapshot object (GOAT) or a snapshot with an answer (A-EQA: `instance` is None).
    Snapshot {
        /// Index into the step's input snapshots.
        snapshot: usize,
        /// The chosen object (GOAT).
        instance: Option<InstanceId>,
        /// The answer (A-EQA).
        answer: Option<String>,
    },
    /// The answer could not be used.
    Malformed(String),
}

/// One decision attempt of a step.
#[derive(Clone, Debug, PartialEq)]
pub struct DecisionRecord {
    /// Attempt number, from 1.
    pub attempt: u32,
    /// Virtual time the answer was handled (seconds).
    pub at_s: f64,
    /// The choice.
    pub choice: RecordedChoice,
    /// Stated confidence in [0, 100], if any.
    pub confidence: Option<f32>,
    /// The model's reason.
    pub reason: String,
    /// The validator's verdict on it, if it was validated.
    pub verdict: Option<Verdict>,
}

/// Why a subtask ends without a target.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EndReason {
    /// Every decision attempt was malformed.
    AttemptsExhausted,
    /// No snapshot and no frontier to choose from.
    NoOptions,
}

/// The decision of a step.
#[derive(Clone, Debug, PartialEq)]
pub enum StepOutcome {
    /// Explore this frontier.
    Frontier {
        /// The frontier.
        id: FrontierId,
        /// Stated confidence.
        confidence: Option<f32>,
    },
    /// Go to this object; reaching it ends the subtask (GOAT).
    Object {
        /// The object.
        instance: InstanceId,
        /// Index into the step's input snapshots.
        snapshot: usize,
        /// Stated confidence.
        confidence: Option<f32>,
        /// Executed at the attempt limit after a rejection.
        forced: bool,
    },
    /// Answer the question from this snapshot (A-EQA).
    Answer {
        /// Index into the step's input snapshots.
        snapshot: usize,
        /// The answer.
        answer: String,
        /// Stated confidence.
        confidence: Option<f32>,
        /// Executed at the attempt limit after a rejection.
        forced: bool,
    },
    /// End the subtask where the agent stands (success is still judged by distance).
    End(EndReason),
}

/// A step's result with its decision records.
#[derive(Clone, Debug, PartialEq)]
pub struct StepReport {
    /// The decision.
    pub outcome: StepOutcome,
    /// Every decision attempt, in order.
    pub decisions: Vec<DecisionRecord>,
    /// VLM calls made in the step.
    pub vlm_calls: u32,
}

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
    recon: Reconsideration,
    next_id: u64,
    step: Option<StepState>,
}

impl Agent {
    /// An agent for one subtask. The graph persists only within the subtask; start a new agent
    /// (or call [`Agent::new_subtask`]) for the next goal.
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
            recon: Reconsideration::new(&cfg.validator),
            next_id: 0,
            step: None,
        }
    }

    /// Switches to the next subtask's goal: a fresh graph and rejection counts; the estimate
    /// cache persists (and with `reference_cache` answers for the new goal too).
    pub fn new_subtask(&mut self, task: Task) {
        let cache = std::mem::take(&mut self.cache);
        let prompts = self.prompts.clone();
        *self = Self::new(&self.cfg, prompts, self.sampling.clone(), task);
        self.cache = cache;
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
            let goal = self.goal();
            let frontiers = self.step_ref().input.frontiers.clone();
            for f in frontiers {
                if self.cache.get(f.id, &self.goal_key).is_some() {
                    continue;
                }
                match &f.image {
                    Some(img) => {
                        let req =
                            potential_request(&self.prompts, &goal, img, self.sampling.clone())?;
                        self.push_vlm(
                            Pending::Potential {
                                frontier: f.id,
                                attempt: 1,
                                request: req.clone(),
                            },
                            req,
                        );
                    }
                    None => {
                        let id = self.id();
                        let st = self.step_mut();
                        st.pending.insert(id, Pending::Render(f.id));
                        st.queue.push(Need::Render { id, frontier: f.id });
                    }
                }
            }
        }
        if vlm_exploration && self.cfg.policy.prefilter {
            let classes = seen_classes(&self.step_ref().input.snapshots);
            if classes.len() > self.cfg.policy.prefilter_top_k as usize {
                let req = prefilter_request(
                    &self.prompts,
                    &self.goal(),
                    &classes,
                    self.cfg.policy.prefilter_top_k,
                    self.sampling.clone(),
                )?;
                self.push_vlm(Pending::Prefilter { classes }, req);
            }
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

    /// Hands over a rendered frontier snapshot (`None`: the render failed; the frontier then
    /// gets the fallback estimate).
    ///
    /// # Errors
    /// [`AgentError::Prompt`] when a request cannot be rendered.
    pub fn handle_render(
        &mut self,
        id: CallId,
        image: Option<Arc<Image>>,
    ) -> Result<(), AgentError> {
        let Some(st) = self.step.as_mut() else {
            return Ok(());
        };
        let Some(Pending::Render(fid)) = st.pending.remove(&id) else {
            return Ok(());
        };
        if let Some(f) = st.input.frontiers.iter_mut().find(|f| f.id == fid) {
            f.image = image.clone();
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

    fn apply_estimate(&mut self, fid: FrontierId, est: crate::graph::Potentials) {
        self.cache.insert(fid, &self.goal_key, est);
        self.latest.insert(fid, est.p);
        let pos = self
            .step
            .as_ref()
            .and_then(|s| s.input.frontiers.iter().find(|f| f.id == fid))
            .map(|f| f.position_xz);
        if self.cfg.graph.enabled
            && let Some(xz) = pos
            && let Some(st) = self.step.as_mut()
        {
            st.arrived.insert(fid, (xz, est));
        }
    }

    /// Applies the step's estimates to the graph in a canonical order (ascending frontier id),
    /// so the graph a decision sees does not depend on which call returned first.
    fn apply_arrived(&mut self) {
        let Some(st) = self.step.as_mut() else {
            return;
        };
        for (_, ([x, z], est)) in std::mem::take(&mut st.arrived) {
            self.graph.apply(x, z, est);
        }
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
            } => match answer
                .as_deref()
                .map(|t| (t, parse_estimate(t, &self.cfg.potential)))
            {
                Ok((_, Ok(est))) => self.apply_estimate(frontier, est),
                Ok((text, Err(e))) if attempt < self.cfg.potential.max_attempts => {
                    tracing::debug!(frontier = frontier.0, error = %e, "potential answer malformed; re-asking");
                    let req = request.clone().with_correction(text, &e.note);
                    self.push_vlm(
                        Pending::Potential {
                            frontier,
                            attempt: attempt + 1,
                            request,
                        },
                        req,
                    );
                }
                _ => self.apply_estimate(frontier, fallback(&self.cfg.potential)),
            },
            Pending::Prefilter { classes } => {
                let kept = answer.ok().and_then(|t| {
                    parse_prefilter(&t, &classes, self.cfg.policy.prefilter_top_k as usize).ok()
                });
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

    /// Sends the decision call once nothing else is pending.
    fn maybe_decide(&mut self) -> Result<(), AgentError> {
        let st = self.step_ref();
        if st.deciding || st.outcome.is_some() || !st.pending.is_empty() {
            return Ok(());
        }
        self.step_mut().deciding = true;
        self.apply_arrived();
        let st = self.step_ref();
        let shown = filter_snapshots(&st.input.snapshots, st.kept_classes.as_deref());
        let mut fronts: Vec<&FrontierInput> = st.input.frontiers.iter().collect();
        let [ax, az] = st.input.agent_xz;
        if self.cfg.exploration == ExplorationKind::NearestFrontier {
            let d = |f: &FrontierInput| {
                (f.position_xz[0] - ax).powi(2) + (f.position_xz[1] - az).powi(2)
            };
            fronts.sort_by(|a, b| d(a).total_cmp(&d(b)));
            fronts.truncate(1);
            if shown.is_empty() {
                let outcome = match fronts.first() {
                    Some(f) => StepOutcome::Frontier {
                        id: f.id,
                        confidence: None,
                    },
                    None => StepOutcome::End(EndReason::NoOptions),
                };
                self.step_mut().outcome = Some(outcome);
                return Ok(());
            }
        }
        if shown.is_empty() && fronts.is_empty() {
            self.step_mut().outcome = Some(StepOutcome::End(EndReason::NoOptions));
            return Ok(());
        }
        let views: Vec<_> = fronts
            .iter()
            .map(|f| {
                let value = if !self.cfg.potential.enabled {
                    None
                } else if self.cfg.graph.enabled {
                    Some(self.graph.policy_value(f.position_xz[0], f.position_xz[1]))
                } else {
                    self.latest.get(&f.id).copied()
                };
                frontier_view(
                    f,
                    value,
                    st.input.agent_xz,
                    st.input.agent_yaw_rad,
                    &self.cfg.policy,
                )
            })
            .collect();
        let snaps = snapshot_views(&st.input.snapshots, &shown);
        let ids: Vec<FrontierId> = fronts.iter().map(|f| f.id).collect();
        let req = match &self.task {
            Task::Goat(goal) => self.prompts.request(
                &DecisionGoatPrompt {
                    goal: goal.clone(),
                    forward: st.input.forward.clone(),
                    snapshots: snaps,
                    frontiers: views,
                    note: st.note.clone(),
                },
                self.sampling.clone(),
            )?,
            Task::Eqa(q) => self.prompts.request(
                &DecisionEqaPrompt {
                    question: q.question.clone(),
                    answer: q.grounding_answer.clone(),
                    answer_instances: q.grounding_instances.clone(),
                    forward: st.input.forward.clone(),
                    snapshots: snaps,
                    frontiers: views,
                    note: st.note.clone(),
                },
                self.sampling.clone(),
            )?,
        };
        let st = self.step_mut();
        st.shown = shown;
        st.shown_frontiers = ids;
        st.attempts += 1;
        self.push_vlm(
            Pending::Decision {
                request: req.clone(),
            },
            req,
        );
        Ok(())
    }

    fn handle_decision(
        &mut self,
        now_s: f64,
        request: VlmRequest,
        answer: Result<String, String>,
    ) -> Result<(), AgentError> {
        let max = self.cfg.policy.max_attempts;
        let is_goat = matches!(self.task, Task::Goat(_));
        let st = self.step_ref();
        let sizes: Vec<usize> = st.shown.iter().map(|s| s.objects.len()).collect();
        let nf = st.shown_frontiers.len();
        let parsed = answer
            .as_deref()
            .map_err(|e| (e.to_owned(), None))
            .and_then(|text| {
                let r = if is_goat {
                    parse_decision_goat(text, &sizes, nf).map(|d| {
                        let c = match d.choice {
                            GoatChoice::Frontier(i) => {
                                RecordedChoice::Frontier(st.shown_frontiers[i])
                            }
                            GoatChoice::Object { snapshot, object } => RecordedChoice::Snapshot {
                                snapshot: st.shown[snapshot].input_index,
                                instance: Some(st.shown[snapshot].objects[object].0),
                                answer: None,
                            },
                        };
                        (c, d.confidence, d.reason)
                    })
                } else {
                    parse_decision_eqa(text, sizes.len(), nf).map(|d| {
                        let c = match d.choice {
                            EqaChoice::Frontier(i) => {
                                RecordedChoice::Frontier(st.shown_frontiers[i])
                            }
                            EqaChoice::Snapshot { snapshot, answer } => RecordedChoice::Snapshot {
                                snapshot: st.shown[snapshot].input_index,
                                instance: None,
                                answer: Some(answer),
                            },
                        };
                        (c, d.confidence, d.reason)
                    })
                };
                r.map_err(|e| (e.message, Some((text.to_owned(), e.note))))
            });
        let attempt = st.attempts;
        match parsed {
            Err((message, correction)) => {
                self.step_mut().decisions.push(DecisionRecord {
                    attempt,
                    at_s: now_s,
                    choice: RecordedChoice::Malformed(message),
                    confidence: None,
                    reason: String::new(),
                    verdict: None,
                });
                if attempt >= max {
                    self.step_mut().outcome = Some(StepOutcome::End(EndReason::AttemptsExhausted));
                    return Ok(());
                }
                let req = match correction {
                    Some((text, note)) => request.clone().with_correction(&text, &note),
                    None => request.clone(),
                };
                self.step_mut().attempts += 1;
                self.push_vlm(
                    Pending::Decision {
                        request: req.clone(),
                    },
                    req,
                );
                Ok(())
            }
            Ok((choice, confidence, reason)) => {
                let needs = match &choice {
                    RecordedChoice::Snapshot {
                        instance: Some(i), ..
                    } => self.recon.needs_validation(*i),
                    RecordedChoice::Snapshot {
                        instance: None,
                        snapshot,
                        ..
                    } => {
                        // A-EQA answers are keyed by their snapshot's index.
                        self.recon
                            .needs_validation(InstanceId(u32::MAX - *snapshot as u32))
                    }
                    _ => false,
                };
                if needs {
                    let req = self.validation_request(&choice)?;
                    self.push_vlm(
                        Pending::Validate {
                            choice,
                            confidence,
                            reason,
                        },
                        req,
                    );
                    return Ok(());
                }
                self.finish(now_s, choice, confidence, reason, None, false);
                Ok(())
            }
        }
    }

    fn validation_request(&self, choice: &RecordedChoice) -> Result<VlmRequest, AgentError> {
        let st = self.step_ref();
        let RecordedChoice::Snapshot {
            snapshot,
            instance,
            answer,
        } = choice
        else {
            unreachable!("only snapshot choices are validated")
        };
        let snap = &st.input.snapshots[*snapshot];
        let req = match &self.task {
            Task::Goat(goal) => {
                let class = instance
                    .and_then(|inst| snap.objects.iter().find(|o| o.instance == inst))
                    .map_or("object", |o| o.class.as_str());
                validate_request(
                    &self.prompts,
                    goal,
                    &snap.image,
                    class,
                    *instance,
                    None,
                    self.sampling.clone(),
                )?
            }
            // A-EQA: the validator checks that the chosen snapshot supports the proposed answer
            // (the question branch of prompts/validate.j2); the goal is unused there.
            Task::Eqa(q) => validate_request(
                &self.prompts,
                &Goal::object("answer"),
                &snap.image,
                "view",
                None,
                Some(EqaClaim {
                    question: q.question.clone(),
                    answer: answer.clone().unwrap_or_default(),
                    reference: q.grounding_answer.clone(),
                    answer_instances: q.grounding_instances.clone(),
                }),
                self.sampling.clone(),
            )?,
        };
        Ok(req)
    }

    fn handle_verdict(
        &mut self,
        now_s: f64,
        choice: RecordedChoice,
        confidence: Option<f32>,
        reason: String,
        answer: Result<String, String>,
    ) -> Result<(), AgentError> {
        let v = self
            .recon
            .interpret(answer.as_deref().map_err(|e| e.as_str()));
        if v.verdict == Verdict::Confirm {
            self.finish(
                now_s,
                choice,
                confidence,
                reason,
                Some(Verdict::Confirm),
                false,
            );
            return Ok(());
        }
        let (key, class) = match &choice {
            RecordedChoice::Snapshot {
                instance: Some(i),
                snapshot,
                ..
            } => {
                let st = self.step_ref();
                let class = st.input.snapshots[*snapshot]
                    .objects
                    .iter()
                    .find(|o| o.instance == *i)
                    .map_or_else(|| "object".to_owned(), |o| o.class.clone());
                (*i, class)
            }
            RecordedChoice::Snapshot { snapshot, .. } => {
                (InstanceId(u32::MAX - *snapshot as u32), "answer".to_owned())
            }
            _ => unreachable!("only snapshot choices are validated"),
        };
        let note = self.recon.record_rejection(key, &class);
        let max = self.cfg.policy.max_attempts;
        let st = self.step_mut();
        if st.attempts >= max {
            self.finish(
                now_s,
                choice,
                confidence,
                reason,
                Some(Verdict::Reject),
                true,
            );
            return Ok(());
        }
        st.decisions.push(DecisionRecord {
            attempt: st.attempts,
            at_s: now_s,
            choice,
            confidence,
            reason,
            verdict: Some(Verdict::Reject),
        });
        st.note = Some(note);
        st.deciding = false;
        self.maybe_decide()
    }

    fn finish(
        &mut self,
        now_s: f64,
        choice: RecordedChoice,
        confidence: Option<f32>,
        reason: String,
        verdict: Option<Verdict>,
        forced: bool,
    ) {
        let st = self.step_mut();
        let outcome = match &choice {
            RecordedChoice::Frontier(id) => StepOutcome::Frontier {
                id: *id,
                confidence,
            },
            RecordedChoice::Snapshot {
                snapshot,
                instance: Some(i),
                ..
            } => StepOutcome::Object {
                instance: *i,
                snapshot: *snapshot,
                confidence,
                forced,
            },
            RecordedChoice::Snapshot {
                snapshot, answer, ..
            } => StepOutcome::Answer {
                snapshot: *snapshot,
                answer: answer.clone().unwrap_or_default(),
                confidence,
                forced,
            },
            RecordedChoice::Malformed(_) => StepOutcome::End(EndReason::AttemptsExhausted),
        };
        st.decisions.push(DecisionRecord {
            attempt: st.attempts,
            at_s: now_s,
            choice,
            confidence,
            reason,
            verdict,
        });
        st.outcome = Some(outcome);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::MemoryObjectView;
    use scope_vlm::ImageId;

    fn img(id: u64) -> Arc<Image> {
        Arc::new(Image::reference(ImageId(id)))
    }

    fn input(n_frontiers: u32, images: bool) -> StepInput {
        StepInput {
            agent_xz: [0.0, 0.0],
            agent_yaw_rad: 0.0,
            forward: Some(img(1)),
            snapshots: vec![MemorySnapshot {
                image: img(10),
                objects: vec![
                    MemoryObjectView {
                        instance: InstanceId(7),
                        class: "bed".into(),
                        crop: Some(img(11)),
                    },
                    MemoryObjectView {
                        instance: InstanceId(8),
                        class: "lamp".into(),
                        crop: None,
                    },
                ],
            }],
            frontiers: (0..n_frontiers)
                .map(|i| FrontierInput {
                    id: FrontierId(i),
                    position_xz: [i as f32 * 4.0 + 2.0, -2.0],
                    image: images.then(|| img(100 + u64::from(i))),
                })
                .collect(),
        }
    }

    /// Runs a step, answering each call from `script(kind, n-th call of that kind)`.
    fn run(
        cfg: &MethodConfig,
        agent: &mut Agent,
        inp: StepInput,
        mut script: impl FnMut(CallKind, usize, &VlmRequest) -> Result<String, String>,
    ) -> (StepReport, Vec<(CallKind, VlmRequest)>) {
        let _ = cfg;
        agent.start_step(inp).unwrap();
        let mut log: Vec<(CallKind, VlmRequest)> = Vec::new();
        let mut t = 0.0;
        loop {
            if let Some(r) = agent.poll_outcome() {
                return (r, log);
            }
            let need = agent
                .poll_need()
                .expect("a step without outcome needs something");
            match need {
                Need::Render { id, frontier } => {
                    agent
                        .handle_render(id, Some(img(500 + u64::from(frontier.0))))
                        .unwrap();
                }
                Need::Vlm { id, request } => {
                    let kind = request.kind;
                    let n = log.iter().filter(|(k, _)| *k == kind).count();
                    let ans = script(kind, n, &request);
                    log.push((kind, *request));
                    t += 1.0;
                    agent.handle_vlm(t, id, ans).unwrap();
                }
            }
        }
    }

    fn agent(cfg: &MethodConfig) -> Agent {
        Agent::new(
            cfg,
            Arc::new(PromptSet::embedded().unwrap()),
            Sampling::default(),
            Task::Goat(Goal::object("bed")),
        )
    }

    fn text_of(r: &VlmRequest) -> String {
        r.parts
            .iter()
            .filter_map(|p| match p {
                scope_vlm::Part::Text(t) => Some(t.as_str()),
                _ => None,
            })
            .collect::<Vec<_>>()
            .join("\n")
    }

    const POT: &str = "Semantic richness: High\nExplorability: Medium\nGoal relevance: High\nScore: 4.5\nReason: bedroom.";

    #[test]
    fn reject_three_times_then_accept() {
        let cfg = MethodConfig::default();
        let mut a = agent(&cfg);
        let (rep, log) = run(&cfg, &mut a, input(2, true), |k, _, _| {
            Ok(match k {
                CallKind::Potential => POT.into(),
                CallKind::DecisionGoat => {
                    "Snapshot 0, Object 0\nConfidence: 80\nReason: a bed.".into()
                }
                CallKind::Validate => "REJECT\nReason: not a bed.".into(),
                _ => String::new(),
            })
        });
        assert_eq!(
            rep.outcome,
            StepOutcome::Object {
                instance: InstanceId(7),
                snapshot: 0,
                confidence: Some(80.0),
                forced: false
            }
        );
        let kinds: Vec<CallKind> = log.iter().map(|(k, _)| *k).collect();
        assert_eq!(
            kinds.iter().filter(|k| **k == CallKind::Validate).count(),
            3
        );
        assert_eq!(
            kinds
                .iter()
                .filter(|k| **k == CallKind::DecisionGoat)
                .count(),
            4
        );
        // Notes escalate in the re-consulted decisions.
        let decisions: Vec<String> = log
            .iter()
            .filter(|(k, _)| *k == CallKind::DecisionGoat)
            .map(|(_, r)| text_of(r))
            .collect();
        assert!(decisions[1].contains("Reconsider"));
        assert!(decisions[2].contains("not suitable"));
        assert!(decisions[3].contains("best choice"));
        assert_eq!(rep.decisions.len(), 4);
        assert_eq!(rep.decisions[0].verdict, Some(Verdict::Reject));
        assert_eq!(rep.decisions[3].verdict, None);
        // Frontier scores were shown (E from the graph).
        assert!(decisions[0].contains("(score "), "{}", decisions[0]);
    }

    #[test]
    fn attempts_exhausted_ends_the_subtask_and_malformed_is_reasked_with_the_note() {
        let cfg = MethodConfig::default();
        let mut a = agent(&cfg);
        let (rep, log) = run(&cfg, &mut a, input(1, true), |k, _, _| {
            Ok(match k {
                CallKind::Potential => POT.into(),
                _ => "I would go to Frontier 9.".into(),
            })
        });
        assert_eq!(rep.outcome, StepOutcome::End(EndReason::AttemptsExhausted));
        let dec: Vec<&VlmRequest> = log
            .iter()
            .filter(|(k, _)| *k == CallKind::DecisionGoat)
            .map(|(_, r)| r)
            .collect();
        assert_eq!(dec.len(), 5);
        assert!(
            text_of(dec[1]).contains("There is no Frontier 9"),
            "{}",
            text_of(dec[1])
        );
        assert!(
            rep.decisions
                .iter()
                .all(|d| matches!(d.choice, RecordedChoice::Malformed(_)))
        );
    }

    #[test]
    fn rejected_at_the_limit_is_forced_and_confidence_recorded() {
        let cfg = MethodConfig {
            policy: scope_core::config::PolicyConfig {
                max_attempts: 2,
                ..Default::default()
            },
            ..MethodConfig::default()
        };
        let mut a = agent(&cfg);
        let (rep, _) = run(&cfg, &mut a, input(1, true), |k, n, _| {
            Ok(match k {
                CallKind::Potential => POT.into(),
                CallKind::DecisionGoat if n == 0 => {
                    "Snapshot 0, Object 1\nConfidence: 40\nReason: lamp".into()
                }
                CallKind::DecisionGoat => "**Snapshot 0, Object 0**\nConfidence: 65".into(),
                CallKind::Validate => "REJECT".into(),
                _ => String::new(),
            })
        });
        assert_eq!(
            rep.outcome,
            StepOutcome::Object {
                instance: InstanceId(7),
                snapshot: 0,
                confidence: Some(65.0),
                forced: true
            }
        );
        assert_eq!(rep.decisions[0].confidence, Some(40.0));
    }

    /// Drains every need of a step, answering potentials with scores that differ per frontier
    /// in the given order (forward or reversed), and returns the decision request's text.
    fn decision_text_after_answering(reverse: bool) -> (String, f32) {
        let cfg = MethodConfig::default();
        let mut a = agent(&cfg);
        // Frontiers 1.5 m apart: their 3 m update discs overlap, so order would matter.
        let mut inp = input(4, true);
        for (i, f) in inp.frontiers.iter_mut().enumerate() {
            f.position_xz = [i as f32 * 1.5, -2.0];
        }
        a.start_step(inp).unwrap();
        let mut needs = Vec::new();
        while let Some(n) = a.poll_need() {
            needs.push(n);
        }
        let mut pots: Vec<(CallId, usize)> = needs
            .iter()
            .enumerate()
            .filter_map(|(i, n)| match n {
                Need::Vlm { id, request } if request.kind == CallKind::Potential => Some((*id, i)),
                _ => None,
            })
            .collect();
        assert_eq!(pots.len(), 4);
        if reverse {
            pots.reverse();
        }
        for (id, i) in pots {
            let score = 1.5 + i as f32;
            let ans = format!(
                "Semantic richness: High\nExplorability: Low\nGoal relevance: Medium\nScore: {score}\nReason: x."
            );
            a.handle_vlm(1.0, id, Ok(ans)).unwrap();
        }
        let decision = a
            .poll_need()
            .expect("the decision call once every estimate is in");
        let Need::Vlm { request, .. } = decision else {
            panic!("expected the decision call");
        };
        (text_of(&request), a.graph().potential(2.0, -2.0))
    }

    #[test]
    fn graph_and_decision_do_not_depend_on_the_order_estimates_arrive_in() {
        let (fwd, p_fwd) = decision_text_after_answering(false);
        let (rev, p_rev) = decision_text_after_answering(true);
        assert_eq!(fwd, rev);
        assert_eq!(p_fwd.to_bits(), p_rev.to_bits());
    }

    #[test]
    fn frontier_choice_passes_and_estimates_feed_graph_and_cache() {
        let cfg = MethodConfig::default();
        let mut a = agent(&cfg);
        let (rep, log) = run(&cfg, &mut a, input(3, false), |k, _, _| {
            Ok(match k {
                CallKind::Potential => POT.into(),
                _ => "Frontier 2\nConfidence: 55\nReason: unexplored".into(),
            })
        });
        assert_eq!(
            rep.outcome,
            StepOutcome::Frontier {
                id: FrontierId(2),
                confidence: Some(55.0)
            }
        );
        assert_eq!(
            log.iter()
                .filter(|(k, _)| *k == CallKind::Potential)
                .count(),
            3
        );
        assert_eq!(a.cache().len(), 3);
        assert!(a.graph().potential(2.0, -2.0) > 3.0);
        // The next step does not re-estimate cached frontiers.
        let (_, log2) = run(&cfg, &mut a, input(3, true), |_, _, _| {
            Ok("Frontier 0".into())
        });
        assert_eq!(
            log2.iter()
                .filter(|(k, _)| *k == CallKind::Potential)
                .count(),
            0
        );
    }

    #[test]
    fn variants_change_what_runs() {
        // 3D-Mem: no potentials, no scores, no validator.
        let cfg = MethodConfig {
            potential: scope_core::config::PotentialConfig {
                enabled: false,
                ..Default::default()
            },
            graph: scope_core::config::GraphConfig {
                enabled: false,
                ..Default::default()
            },
            validator: scope_core::config::ValidatorConfig {
                enabled: false,
                ..Default::default()
            },
            ..MethodConfig::default()
        };
        let mut a = agent(&cfg);
        let (rep, log) = run(&cfg, &mut a, input(2, true), |_, _, _| {
            Ok("Snapshot 0, Object 0".into())
        });
        assert!(matches!(
            rep.outcome,
            StepOutcome::Object { forced: false, .. }
        ));
        assert_eq!(log.len(), 1);
        assert!(!text_of(&log[0].1).contains("(score "));
        // Text-only frontiers.
        let cfg = MethodConfig {
            policy: scope_core::config::PolicyConfig {
                frontier_images: false,
                ..Default::default()
            },
            ..MethodConfig::default()
        };
        let mut a = agent(&cfg);
        let (_, log) = run(&cfg, &mut a, input(1, true), |k, _, _| {
            Ok(if k == CallKind::Potential {
                POT.into()
            } else {
                "Frontier 0".into()
            })
        });
        let dec = &log
            .iter()
            .find(|(k, _)| *k == CallKind::DecisionGoat)
            .unwrap()
            .1;
        assert!(text_of(dec).contains("unexplored area"));
        // Nearest frontier: no VLM without snapshots.
        let cfg = MethodConfig {
            exploration: ExplorationKind::NearestFrontier,
            ..MethodConfig::default()
        };
        let mut a = agent(&cfg);
        let mut inp = input(3, true);
        inp.snapshots.clear();
        let (rep, log) = run(&cfg, &mut a, inp, |_, _, _| Err("no call expected".into()));
        assert_eq!(
            rep.outcome,
            StepOutcome::Frontier {
                id: FrontierId(0),
                confidence: None
            }
        );
        assert!(log.is_empty());
    }

    #[test]
    fn eqa_answer_is_validated_against_the_snapshot() {
        let cfg = MethodConfig::default();
        let mut a = Agent::new(
            &cfg,
            Arc::new(PromptSet::embedded().unwrap()),
            Sampling::default(),
            Task::Eqa(EqaTask {
                question: "What colour is the bed?".into(),
                grounding_answer: None,
                grounding_instances: vec![],
            }),
        );
        let (rep, log) = run(&cfg, &mut a, input(1, true), |k, _, _| {
            Ok(match k {
                CallKind::Potential => POT.into(),
                CallKind::DecisionEqa => "Snapshot 0\nAnswer: white\nConfidence: 70".into(),
                CallKind::Validate => "CONFIRM\nReason: the bed is white".into(),
                _ => String::new(),
            })
        });
        assert_eq!(
            rep.outcome,
            StepOutcome::Answer {
                snapshot: 0,
                answer: "white".into(),
                confidence: Some(70.0),
                forced: false
            }
        );
        let v = &log
            .iter()
            .find(|(k, _)| *k == CallKind::Validate)
            .unwrap()
            .1;
        let text = text_of(v);
        assert!(text.contains("\"white\""), "{text}");
        assert!(text.contains("What colour is the bed?"), "{text}");
        assert!(text.contains("supports the answer"), "{text}");
        let p = &log
            .iter()
            .find(|(k, _)| *k == CallKind::Potential)
            .unwrap()
            .1;
        let text = text_of(p);
        assert!(
            text.contains("to answer this question: \"What colour is the bed?\""),
            "{text}"
        );
    }
}
