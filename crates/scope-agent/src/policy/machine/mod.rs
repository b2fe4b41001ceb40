//! The policy as a sans-IO state machine: the class prefilter, the decision prompt and its
//! attempts, and the reconsideration loop with the validator (METHOD.md §8–§9).
//!
//! Per step: [`Policy::start_step`] takes the step's inputs and asks for the prefilter whenever
//! the snapshots show any class; [`Policy::handle_render`] takes frontier snapshots rendered
//! during the estimate phase; [`Policy::handle_values`] takes graph memory's values once the
//! estimate phase is closed. Once both the prefilter answer and the values are in, the decision
//! call goes out ([`Policy::poll_need`]). A malformed or out-of-range answer costs one attempt
//! and is re-asked with the parser's note. A snapshot choice goes to the validator
//! ([`PolicyNeed::Validate`]); its reply ([`Policy::handle_verdict`]) confirms the choice, or
//! re-consults the policy with the step's notes (one more attempt), or at the attempt limit
//! executes the rejected choice (`forced`, the paper) or ends the subtask (`on_exhausted =
//! "stop"`, the reference code). [`Policy::poll_outcome`] yields the step's report.
//!
//! The nearest-frontier baseline offers only the nearest frontier (as "keep exploring") and calls
//! the VLM only when there are snapshots to recognise the goal in.

use super::{
    DetectedClass, FrontierInput, ShownSnapshot, filter_snapshots, frontier_view,
    prefilter_request, seen_classes, snapshot_views,
};
use crate::step::{
    AgentError, CallId, DecisionRecord, EndReason, RecordedChoice, StepInput, StepOutcome,
    StepReport, Task,
};
use crate::validator::{ValidationCase, ValidatorReply};
use scope_core::config::{ExplorationKind, MethodConfig, OnExhausted, PrefilterFallback};
use scope_map::FrontierId;
use scope_vlm::parse::{
    EqaChoice, GoatChoice, Verdict, parse_decision_eqa, parse_decision_goat, parse_prefilter,
};
use scope_vlm::prompt::{DecisionEqaPrompt, DecisionGoatPrompt, PromptSet};
use scope_vlm::{CallKind, Image, Sampling, VlmRequest};
use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;

/// What the policy needs next.
#[derive(Debug)]
pub enum PolicyNeed {
    /// Make a VLM call (prefilter or decision) and pass the answer to [`Policy::handle_vlm`].
    Vlm {
        /// The id to answer with.
        id: CallId,
        /// The request.
        request: Box<VlmRequest>,
    },
    /// Hand this choice to the validator and its reply to [`Policy::handle_verdict`].
    Validate(Box<ValidationCase>),
}

/// A choice waiting for the validator's reply.
#[derive(Debug)]
struct Proposed {
    choice: RecordedChoice,
    confidence: Option<f32>,
    reason: String,
}

/// What the policy knows of the step in progress.
#[derive(Debug)]
struct PolicyStep {
    input: StepInput,
    queue: VecDeque<PolicyNeed>,
    /// The prefilter call's classes while it is out.
    prefilter: Option<(CallId, Vec<String>)>,
    kept_classes: Option<Vec<String>>,
    /// Graph memory's values, once the estimate phase is closed.
    values: Option<BTreeMap<FrontierId, Option<f32>>>,
    /// The decision call out (its id and request, to re-ask).
    decision: Option<(CallId, VlmRequest)>,
    /// The choice the validator is looking at.
    proposed: Option<Proposed>,
    shown: Vec<ShownSnapshot>,
    shown_frontiers: Vec<FrontierId>,
    attempts: u32,
    note: Option<String>,
    decisions: Vec<DecisionRecord>,
    vlm_calls: u32,
    /// The next place in the decision chain.
    chain: u32,
    deciding: bool,
    outcome: Option<StepOutcome>,
}

/// The policy of an episode (see the module doc).
#[derive(Debug)]
pub struct Policy {
    cfg: MethodConfig,
    prompts: Arc<PromptSet>,
    sampling: Sampling,
    task: Task,
    step: Option<PolicyStep>,
}

impl Policy {
    /// The policy of `task` for the method `cfg`.
    pub fn new(
        cfg: &MethodConfig,
        prompts: Arc<PromptSet>,
        sampling: Sampling,
        task: Task,
    ) -> Self {
        Self {
            cfg: cfg.clone(),
            prompts,
            sampling,
            task,
            step: None,
        }
    }

    /// Switches to the next subtask's goal.
    pub fn new_subtask(&mut self, task: Task) {
        self.task = task;
        self.step = None;
    }

    /// Starts a step: asks for the class prefilter whenever the snapshots show any class (the
    /// reference filters however few there are). A step still running is abandoned.
    ///
    /// # Errors
    /// [`AgentError::Prompt`] when a request cannot be rendered.
    pub fn start_step(&mut self, input: StepInput) -> Result<(), AgentError> {
        let classes = seen_classes(&input.snapshots);
        let mut st = PolicyStep {
            input,
            queue: VecDeque::new(),
            prefilter: None,
            kept_classes: None,
            values: None,
            decision: None,
            proposed: None,
            shown: Vec::new(),
            shown_frontiers: Vec::new(),
            attempts: 0,
            note: None,
            decisions: Vec::new(),
            vlm_calls: 0,
            chain: 0,
            deciding: false,
            outcome: None,
        };
        if self.cfg.exploration == ExplorationKind::Vlm
            && self.cfg.policy.prefilter
            && !classes.is_empty()
        {
            let req = prefilter_request(
                &self.prompts,
                &self.task.goal(),
                &classes,
                self.cfg.policy.prefilter_top_k,
                self.sampling.clone(),
            )?;
            st.vlm_calls += 1;
            st.prefilter = Some((CallId::Prefilter, classes));
            st.queue.push_back(PolicyNeed::Vlm {
                id: CallId::Prefilter,
                request: Box::new(req),
            });
        }
        self.step = Some(st);
        Ok(())
    }

    /// Takes a frontier snapshot rendered during the estimate phase (`None`: the render failed)
    /// and what the agent's detector found in it.
    pub fn handle_render(
        &mut self,
        frontier: FrontierId,
        image: Option<Arc<Image>>,
        detected: Vec<DetectedClass>,
    ) {
        let Some(st) = self.step.as_mut() else {
            return;
        };
        if let Some(f) = st.input.frontiers.iter_mut().find(|f| f.id == frontier) {
            f.image = image;
            f.detected = detected;
        }
    }

    /// Takes graph memory's values for the step's frontiers (the estimate phase is closed) and
    /// decides once the prefilter is in too.
    ///
    /// # Errors
    /// [`AgentError::Prompt`] when the decision request cannot be rendered.
    pub fn handle_values(
        &mut self,
        values: BTreeMap<FrontierId, Option<f32>>,
    ) -> Result<(), AgentError> {
        let Some(st) = self.step.as_mut() else {
            return Ok(());
        };
        st.values = Some(values);
        self.maybe_decide()
    }

    /// The next thing the policy needs, if any (drain until `None`).
    pub fn poll_need(&mut self) -> Option<PolicyNeed> {
        self.step.as_mut()?.queue.pop_front()
    }

    /// The kind of this policy's decision calls.
    pub fn decision_kind(&self) -> CallKind {
        match self.task {
            Task::Goat(_) => CallKind::DecisionGoat,
            Task::Eqa(_) => CallKind::DecisionEqa,
        }
    }

    /// Whether `id` is a call of this policy's step in progress.
    pub fn owns(&self, id: CallId) -> bool {
        self.step.as_ref().is_some_and(|st| {
            st.prefilter.as_ref().is_some_and(|(p, _)| *p == id)
                || st.decision.as_ref().is_some_and(|(d, _)| *d == id)
        })
    }

    /// The step's report, once decided (taken: a second call returns `None`).
    pub fn poll_outcome(&mut self) -> Option<StepReport> {
        let outcome = self.step.as_mut()?.outcome.take()?;
        let st = self.step.take()?;
        Some(StepReport {
            outcome,
            decisions: st.decisions,
            vlm_calls: st.vlm_calls,
        })
    }

    /// Takes a prefilter or decision answer (`Err`: the call failed for good, with its
    /// message); `now_s` (virtual seconds) stamps the decision records. Unknown ids are ignored.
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
        if st.prefilter.as_ref().is_some_and(|(p, _)| *p == id) {
            let Some((_, classes)) = st.prefilter.take() else {
                return Ok(());
            };
            let top_k = self.cfg.policy.prefilter_top_k as usize;
            st.kept_classes = match answer {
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
            return self.maybe_decide();
        }
        if st.decision.as_ref().is_some_and(|(d, _)| *d == id) {
            let Some((_, request)) = st.decision.take() else {
                return Ok(());
            };
            return self.handle_decision(now_s, request, answer);
        }
        Ok(())
    }

    fn step_ref(&self) -> &PolicyStep {
        match &self.step {
            Some(s) => s,
            None => unreachable!("step_ref is only called while a step runs"),
        }
    }

    fn step_mut(&mut self) -> &mut PolicyStep {
        match &mut self.step {
            Some(s) => s,
            None => unreachable!("step_mut is only called while a step runs"),
        }
    }

    /// Queues decision call `request` at the next place in the chain.
    fn ask(&mut self, request: VlmRequest) {
        let st = self.step_mut();
        let id = CallId::Chain(st.chain);
        st.chain += 1;
        st.vlm_calls += 1;
        st.decision = Some((id, request.clone()));
        st.queue.push_back(PolicyNeed::Vlm {
            id,
            request: Box::new(request),
        });
    }

    /// Sends the decision call once the prefilter is in and graph memory's values are known.
    fn maybe_decide(&mut self) -> Result<(), AgentError> {
        let st = self.step_ref();
        if st.deciding || st.outcome.is_some() || st.prefilter.is_some() || st.values.is_none() {
            return Ok(());
        }
        self.step_mut().deciding = true;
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
        let values = st.values.as_ref();
        let views: Vec<_> = fronts
            .iter()
            .map(|f| {
                let value = values.and_then(|v| v.get(&f.id).copied().flatten());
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
        self.ask(req);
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
                    None => request,
                };
                self.step_mut().attempts += 1;
                self.ask(req);
                Ok(())
            }
            Ok((choice, confidence, reason)) => {
                if let RecordedChoice::Snapshot { snapshot, .. } = &choice
                    && let Some(snap) = st.input.snapshots.get(*snapshot)
                {
                    let snapshot = snap.clone();
                    let st = self.step_mut();
                    let id = CallId::Chain(st.chain);
                    st.chain += 1;
                    st.queue
                        .push_back(PolicyNeed::Validate(Box::new(ValidationCase {
                            id,
                            choice: choice.clone(),
                            snapshot,
                        })));
                    st.proposed = Some(Proposed {
                        choice,
                        confidence,
                        reason,
                    });
                    return Ok(());
                }
                self.finish(now_s, choice, confidence, reason, None, false);
                Ok(())
            }
        }
    }

    /// Takes the validator's reply on the proposed choice: CONFIRM (or no validation needed)
    /// acts; REJECT re-consults the policy with the step's notes, or at the attempt limit
    /// executes the choice (`forced`) or stops, per `method.validator.on_exhausted`.
    ///
    /// # Errors
    /// [`AgentError::Prompt`] when the next decision request cannot be rendered.
    pub fn handle_verdict(&mut self, now_s: f64, reply: ValidatorReply) -> Result<(), AgentError> {
        let Some(Proposed {
            choice,
            confidence,
            reason,
        }) = self.step.as_mut().and_then(|st| st.proposed.take())
        else {
            return Ok(());
        };
        let note = match reply {
            ValidatorReply::NotNeeded => {
                self.finish(now_s, choice, confidence, reason, None, false);
                return Ok(());
            }
            ValidatorReply::Verdict {
                verdict: Verdict::Confirm,
                ..
            } => {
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
            ValidatorReply::Verdict { note, .. } => note,
        };
        let max = self.cfg.policy.max_attempts;
        let on_exhausted = self.cfg.validator.on_exhausted;
        let st = self.step_mut();
        if st.attempts >= max && on_exhausted == OnExhausted::Execute {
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
        if st.attempts >= max {
            // `stop`: the reference returns no choice; the subtask ends where the agent stands.
            st.outcome = Some(StepOutcome::End(EndReason::RejectedAtLimit));
            return Ok(());
        }
        st.note = note;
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
}

#[cfg(test)]
mod tests;
