//! The validation loop of a step: the validator call on a snapshot-object choice (or an A-EQA
//! answer), and its verdict: CONFIRM acts, REJECT re-consults the policy with an escalating
//! note or, at the attempt limit, forces the rejected choice.

use super::{Agent, AgentError, DecisionRecord, RecordedChoice, Task};
use crate::validator::validate_request;
use scope_core::InstanceId;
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
}
