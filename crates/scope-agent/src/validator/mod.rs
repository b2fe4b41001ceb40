//! Self-reconsideration (METHOD.md §9): the bookkeeping of the CONFIRM / REJECT loop.
//!
//! Triggered only when the policy picks a snapshot-object pair (or, in A-EQA, a snapshot with an
//! answer). As in the reference, [`Reconsideration`] counts rejections per step, keyed by the
//! choice (snapshot, object): a choice rejected `accept_after_rejections` (3) times in a step is
//! accepted without validation when it is picked again. Each rejection appends a note for the
//! policy's next decision call, escalating with that choice's own rejections (`reject_notes`:
//! reconsider → that class was not suitable → make your best choice); the notes of a step
//! accumulate. An unclear verdict (no CONFIRM/REJECT in the answer) or a failed call counts as
//! `unclear_verdict` (CONFIRM in the reference). The decision attempts of the policy bound the
//! loop; what happens when they run out after a rejection is `on_exhausted` (see
//! [`crate::step`]).
//!
//! [`Validator`] is the sans-IO state machine that owns this bookkeeping for an episode: the
//! policy hands it each snapshot choice ([`Validator::handle_case`]); it answers at once that no
//! validation is needed, or asks for the validate call ([`Validator::poll_need`]), reads the
//! answer ([`Validator::handle_vlm`]) and replies with the verdict and the step's notes
//! ([`Validator::poll_reply`]).

use crate::policy::MemorySnapshot;
use crate::step::{AgentError, CallId, Need, RecordedChoice, Task};
use scope_core::InstanceId;
use scope_core::config::{MethodConfig, UnclearVerdict, ValidatorConfig};
use scope_vlm::parse::{Verdict, parse_validate};
use scope_vlm::prompt::{EqaClaim, Goal, PromptError, PromptSet, ValidatePrompt};
use scope_vlm::{Image, Sampling, VlmRequest};
use std::collections::HashMap;
use std::sync::Arc;

/// A verdict as applied, with how it was reached.
#[derive(Clone, Debug, PartialEq)]
pub struct AppliedVerdict {
    /// CONFIRM or REJECT.
    pub verdict: Verdict,
    /// True when the answer had no verdict or the call failed (the `unclear_verdict` setting
    /// decided).
    pub unclear: bool,
    /// The model's reason (or the failure).
    pub reason: String,
}

/// What a rejection is counted against: a snapshot (index into the step's input snapshots)
/// and the chosen object in it (`None` for an A-EQA answer from the snapshot).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ChoiceKey {
    /// The snapshot's index in the step's input.
    pub snapshot: usize,
    /// The chosen object (GOAT).
    pub object: Option<InstanceId>,
}

/// Rejection counts and notes of one step.
#[derive(Clone, Debug)]
pub struct Reconsideration {
    cfg: ValidatorConfig,
    rejections: HashMap<ChoiceKey, u32>,
    notes: Vec<String>,
}

impl Reconsideration {
    /// Fresh counts.
    pub fn new(cfg: &ValidatorConfig) -> Self {
        Self {
            cfg: cfg.clone(),
            rejections: HashMap::new(),
            notes: Vec::new(),
        }
    }

    /// Starts a step: rejection counts and notes are per step, as in the reference.
    pub fn begin_step(&mut self) {
        self.rejections.clear();
        self.notes.clear();
    }

    /// Whether a choice must be validated: the validator is on and the choice has been rejected
    /// fewer than `accept_after_rejections` times in this step.
    pub fn needs_validation(&self, key: ChoiceKey) -> bool {
        self.cfg.enabled && self.rejections(key) < self.cfg.accept_after_rejections
    }

    /// Times a choice was rejected in this step.
    pub fn rejections(&self, key: ChoiceKey) -> u32 {
        self.rejections.get(&key).copied().unwrap_or(0)
    }

    /// Reads a validate answer (`Err` = the call failed, with its message).
    pub fn interpret(&self, answer: Result<&str, &str>) -> AppliedVerdict {
        let unclear = |reason: String| AppliedVerdict {
            verdict: match self.cfg.unclear_verdict {
                UnclearVerdict::Confirm => Verdict::Confirm,
                UnclearVerdict::Reject => Verdict::Reject,
            },
            unclear: true,
            reason,
        };
        match answer {
            Ok(text) => match parse_validate(text) {
                Ok(v) => AppliedVerdict {
                    verdict: v.verdict,
                    unclear: false,
                    reason: v.reason,
                },
                Err(e) => unclear(e.message),
            },
            Err(msg) => unclear(msg.to_owned()),
        }
    }

    /// Records a rejection of the choice `key` (object class `class`) and appends its note: the
    /// n-th rejection of this choice gets the n-th note (the last one repeats).
    pub fn record_rejection(&mut self, key: ChoiceKey, class: &str) {
        let n = self.rejections.entry(key).or_insert(0);
        *n += 1;
        let i = (*n as usize - 1).min(self.cfg.reject_notes.len().saturating_sub(1));
        if let Some(note) = self.cfg.reject_notes.get(i) {
            self.notes
                .push(note.replace("{class}", &class.replace('_', " ")));
        }
    }

    /// The step's notes so far, one line per rejection, for the next decision prompt (`None`
    /// before any rejection).
    pub fn note(&self) -> Option<String> {
        (!self.notes.is_empty()).then(|| self.notes.join("\n"))
    }
}

/// The validate request for a chosen snapshot object (GOAT, `eqa = None`) or for a chosen
/// snapshot and proposed answer (A-EQA, `eqa = Some`).
///
/// # Errors
/// [`PromptError`] when the template fails to render.
pub fn validate_request(
    prompts: &PromptSet,
    goal: &Goal,
    snapshot: &Arc<Image>,
    class: &str,
    instance: Option<InstanceId>,
    eqa: Option<EqaClaim>,
    sampling: Sampling,
) -> Result<VlmRequest, PromptError> {
    prompts.request(
        &ValidatePrompt {
            goal: goal.clone(),
            snapshot: snapshot.clone(),
            category: class.to_owned(),
            instance,
            eqa,
        },
        sampling,
    )
}

/// A snapshot choice the policy asks the validator about.
#[derive(Clone, Debug)]
pub struct ValidationCase {
    /// The id the validate call takes (the next place in the step's decision chain).
    pub id: CallId,
    /// The choice: a snapshot object (GOAT) or a snapshot with an answer (A-EQA).
    pub choice: RecordedChoice,
    /// The chosen snapshot (its image is what the validator is shown).
    pub snapshot: MemorySnapshot,
}

/// The validator's reply to a [`ValidationCase`].
#[derive(Clone, Debug, PartialEq)]
pub enum ValidatorReply {
    /// No validation needed: the validator is off, or the choice was rejected
    /// `accept_after_rejections` times this step and is accepted when picked again.
    NotNeeded,
    /// The verdict as applied.
    Verdict {
        /// CONFIRM or REJECT (an unclear answer or a failed call counts as `unclear_verdict`).
        verdict: Verdict,
        /// After a rejection: the step's notes for the next decision prompt.
        note: Option<String>,
    },
}

/// The case being validated: its call, what a rejection is counted against and the chosen
/// object's class (for the note).
#[derive(Debug)]
struct Validating {
    id: CallId,
    key: ChoiceKey,
    class: String,
}

/// The validator of an episode (see the module doc).
#[derive(Debug)]
pub struct Validator {
    recon: Reconsideration,
    prompts: Arc<PromptSet>,
    sampling: Sampling,
    task: Task,
    validating: Option<Validating>,
    queue: Option<Need>,
    reply: Option<ValidatorReply>,
}

impl Validator {
    /// The validator of `task` for the method `cfg`.
    pub fn new(
        cfg: &MethodConfig,
        prompts: Arc<PromptSet>,
        sampling: Sampling,
        task: Task,
    ) -> Self {
        Self {
            recon: Reconsideration::new(&cfg.validator),
            prompts,
            sampling,
            task,
            validating: None,
            queue: None,
            reply: None,
        }
    }

    /// Switches to the next subtask's goal.
    pub fn new_subtask(&mut self, task: Task) {
        self.task = task;
        self.begin_step();
    }

    /// Starts a step: rejection counts and notes are per step, as in the reference.
    pub fn begin_step(&mut self) {
        self.recon.begin_step();
        self.validating = None;
        self.queue = None;
        self.reply = None;
    }

    /// Takes a choice to validate: replies at once when no validation is needed, or asks for
    /// the validate call. A case still open is abandoned.
    ///
    /// # Errors
    /// [`AgentError::Prompt`] when the request cannot be rendered.
    pub fn handle_case(&mut self, case: ValidationCase) -> Result<(), AgentError> {
        self.validating = None;
        self.queue = None;
        self.reply = None;
        let RecordedChoice::Snapshot {
            snapshot,
            instance,
            answer,
        } = &case.choice
        else {
            self.reply = Some(ValidatorReply::NotNeeded);
            return Ok(());
        };
        let key = ChoiceKey {
            snapshot: *snapshot,
            object: *instance,
        };
        if !self.recon.needs_validation(key) {
            self.reply = Some(ValidatorReply::NotNeeded);
            return Ok(());
        }
        let snap = &case.snapshot;
        let (request, class) = match &self.task {
            Task::Goat(goal) => {
                let class = instance
                    .and_then(|inst| snap.objects.iter().find(|o| o.instance == inst))
                    .map_or("object", |o| o.class.as_str());
                let req = validate_request(
                    &self.prompts,
                    goal,
                    &snap.image,
                    class,
                    *instance,
                    None,
                    self.sampling.clone(),
                )?;
                (req, class.to_owned())
            }
            // A-EQA: the validator checks that the chosen snapshot supports the proposed answer
            // (the question branch of prompts/validate.j2); the goal is unused there.
            Task::Eqa(q) => {
                let req = validate_request(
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
                )?;
                (req, "answer".to_owned())
            }
        };
        self.validating = Some(Validating {
            id: case.id,
            key,
            class,
        });
        self.queue = Some(Need::Vlm {
            id: case.id,
            request: Box::new(request),
        });
        Ok(())
    }

    /// The validate call to make, if any.
    pub fn poll_need(&mut self) -> Option<Need> {
        self.queue.take()
    }

    /// Whether `id` is the validate call in progress.
    pub fn owns(&self, id: CallId) -> bool {
        self.validating.as_ref().is_some_and(|v| v.id == id)
    }

    /// Takes the validate answer (`Err`: the call failed for good, with its message); a
    /// rejection is counted and its note appended. Unknown ids are ignored.
    pub fn handle_vlm(&mut self, id: CallId, answer: Result<&str, &str>) {
        if !self.owns(id) {
            return;
        }
        let Some(v) = self.validating.take() else {
            return;
        };
        let applied = self.recon.interpret(answer);
        let note = if applied.verdict == Verdict::Confirm {
            None
        } else {
            self.recon.record_rejection(v.key, &v.class);
            self.recon.note()
        };
        self.reply = Some(ValidatorReply::Verdict {
            verdict: applied.verdict,
            note,
        });
    }

    /// The reply to the last case, once known (taken).
    pub fn poll_reply(&mut self) -> Option<ValidatorReply> {
        self.reply.take()
    }
}

#[cfg(test)]
mod tests;
