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

use scope_core::InstanceId;
use scope_core::config::{UnclearVerdict, ValidatorConfig};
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn notes_escalate_per_choice_accumulate_and_counts_are_per_step() {
        let mut r = Reconsideration::new(&ValidatorConfig::default());
        let a = ChoiceKey {
            snapshot: 0,
            object: Some(InstanceId(5)),
        };
        let b = ChoiceKey {
            snapshot: 1,
            object: Some(InstanceId(6)),
        };
        assert!(r.needs_validation(a));
        assert_eq!(r.note(), None);
        r.record_rejection(a, "dining_table");
        let n1 = r.note().unwrap();
        assert!(
            n1.contains("dining table") && n1.contains("Reconsider"),
            "{n1}"
        );
        // Another choice starts at the first note, and the notes accumulate.
        r.record_rejection(b, "sofa");
        let lines: Vec<String> = r.note().unwrap().lines().map(str::to_owned).collect();
        assert_eq!(lines.len(), 2);
        assert!(
            lines[1].contains("sofa") && lines[1].contains("Reconsider"),
            "{lines:?}"
        );
        // The same choice escalates on its own count.
        r.record_rejection(a, "dining_table");
        assert!(
            r.note()
                .unwrap()
                .lines()
                .last()
                .unwrap()
                .contains("not suitable")
        );
        assert!(r.needs_validation(a));
        r.record_rejection(a, "dining_table");
        assert!(
            r.note()
                .unwrap()
                .lines()
                .last()
                .unwrap()
                .contains("best choice")
        );
        assert!(!r.needs_validation(a));
        assert!(r.needs_validation(b));
        // The last note repeats.
        r.record_rejection(a, "dining_table");
        assert!(
            r.note()
                .unwrap()
                .lines()
                .last()
                .unwrap()
                .contains("best choice")
        );
        // A new step forgets counts and notes.
        r.begin_step();
        assert!(r.needs_validation(a));
        assert_eq!(r.note(), None);
    }

    #[test]
    fn unclear_verdict_is_a_setting() {
        let r = Reconsideration::new(&ValidatorConfig::default());
        assert_eq!(
            r.interpret(Ok("REJECT\nReason: no bed")).verdict,
            Verdict::Reject
        );
        let v = r.interpret(Ok("hmm, hard to say"));
        assert!(v.unclear);
        assert_eq!(v.verdict, Verdict::Confirm);
        let r = Reconsideration::new(&ValidatorConfig {
            unclear_verdict: UnclearVerdict::Reject,
            ..ValidatorConfig::default()
        });
        let v = r.interpret(Err("timeout"));
        assert_eq!((v.verdict, v.unclear), (Verdict::Reject, true));
        let off = Reconsideration::new(&ValidatorConfig {
            enabled: false,
            ..ValidatorConfig::default()
        });
        assert!(!off.needs_validation(ChoiceKey {
            snapshot: 0,
            object: Some(InstanceId(1)),
        }));
    }
}
