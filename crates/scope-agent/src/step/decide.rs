//! The decision phase of a step: the class prefilter, the decision call once nothing else is
//! pending, the parsing of its answer (re-asking malformed ones with the parser's note) and
//! the step's outcome.

use super::{
    Agent, AgentError, DecisionRecord, EndReason, Pending, RecordedChoice, StepOutcome, Task,
};
use crate::policy::{
    FrontierInput, filter_snapshots, frontier_view, prefilter_request, seen_classes, snapshot_views,
};
use crate::validator::ChoiceKey;
use scope_core::config::ExplorationKind;
use scope_map::FrontierId;
use scope_vlm::VlmRequest;
use scope_vlm::parse::{EqaChoice, GoatChoice, Verdict, parse_decision_eqa, parse_decision_goat};
use scope_vlm::prompt::{DecisionEqaPrompt, DecisionGoatPrompt};

impl Agent {
    /// Asks the prefilter to keep the classes most relevant to the goal whenever the snapshots
    /// show any (the reference filters however few there are).
    pub(super) fn request_prefilter(&mut self) -> Result<(), AgentError> {
        let classes = seen_classes(&self.step_ref().input.snapshots);
        if !classes.is_empty() {
            let req = prefilter_request(
                &self.prompts,
                &self.goal(),
                &classes,
                self.cfg.policy.prefilter_top_k,
                self.sampling.clone(),
            )?;
            self.push_vlm(Pending::Prefilter { classes }, req);
        }
        Ok(())
    }

    /// Sends the decision call once nothing else is pending.
    pub(super) fn maybe_decide(&mut self) -> Result<(), AgentError> {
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

    pub(super) fn handle_decision(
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
                        instance, snapshot, ..
                    } => self.recon.needs_validation(ChoiceKey {
                        snapshot: *snapshot,
                        object: *instance,
                    }),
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

    pub(super) fn finish(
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
