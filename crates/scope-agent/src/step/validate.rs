//! The validation loop of a step: the validator call on a snapshot-object choice (or an A-EQA
//! answer), and its verdict: CONFIRM acts, REJECT re-consults the policy with the step's notes
//! or, at the attempt limit, executes the rejected choice (`forced`) or stops, per
//! `method.validator.on_exhausted`.

use super::{Agent, AgentError, DecisionRecord, EndReason, RecordedChoice, StepOutcome, Task};
use crate::validator::{ChoiceKey, validate_request};
use scope_core::config::OnExhausted;
use scope_vlm::VlmRequest;
use scope_vlm::parse::Verdict;
use scope_vlm::prompt::{EqaClaim, Goal};

impl Agent {
    pub(super) fn validation_request(
        &self,
        choice: &RecordedChoice,
    ) -> Result<VlmRequest, AgentError> {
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

    pub(super) fn handle_verdict(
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
                instance, snapshot, ..
            } => {
                let st = self.step_ref();
                let class = match instance {
                    Some(i) => st.input.snapshots[*snapshot]
                        .objects
                        .iter()
                        .find(|o| o.instance == *i)
                        .map_or_else(|| "object".to_owned(), |o| o.class.clone()),
                    None => "answer".to_owned(),
                };
                (
                    ChoiceKey {
                        snapshot: *snapshot,
                        object: *instance,
                    },
                    class,
                )
            }
            _ => unreachable!("only snapshot choices are validated"),
        };
        self.recon.record_rejection(key, &class);
        let note = self.recon.note();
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
}
