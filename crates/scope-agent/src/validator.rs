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
mod tests {
    use super::*;
    use crate::policy::MemoryObjectView;
    use crate::step::EqaTask;
    use scope_vlm::{CallKind, ImageId, Part};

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

    const REJECT: &str = "REJECT\nReason: not a bed.";
    const CONFIRM: &str = "CONFIRM\nReason: a bed.";

    fn img(id: u64) -> Arc<Image> {
        Arc::new(Image::reference(ImageId(id)))
    }

    /// A snapshot with a bed (7) and a dining table (9).
    fn snapshot() -> MemorySnapshot {
        MemorySnapshot {
            view_point_xz: [0.0, 0.0],
            image: img(10),
            objects: vec![
                MemoryObjectView {
                    instance: InstanceId(7),
                    class: "bed".into(),
                    crop: Some(img(11)),
                },
                MemoryObjectView {
                    instance: InstanceId(9),
                    class: "dining_table".into(),
                    crop: None,
                },
            ],
        }
    }

    fn case(chain: u32, object: u32) -> ValidationCase {
        ValidationCase {
            id: CallId::Chain(chain),
            choice: RecordedChoice::Snapshot {
                snapshot: 0,
                instance: Some(InstanceId(object)),
                answer: None,
            },
            snapshot: snapshot(),
        }
    }

    fn validator_for(cfg: &MethodConfig, task: Task) -> Validator {
        Validator::new(
            cfg,
            Arc::new(PromptSet::embedded().unwrap()),
            Sampling::default(),
            task,
        )
    }

    fn validator(cfg: &MethodConfig) -> Validator {
        validator_for(cfg, Task::Goat(Goal::object("bed")))
    }

    fn text_of(r: &VlmRequest) -> String {
        r.parts
            .iter()
            .filter_map(|p| match p {
                Part::Text(t) => Some(t.as_str()),
                Part::Image(_) => None,
            })
            .collect::<Vec<_>>()
            .join("\n")
    }

    /// Hands `c` over and returns the validate call it asks for (none: panics).
    fn ask(v: &mut Validator, c: ValidationCase) -> VlmRequest {
        let id = c.id;
        v.handle_case(c).unwrap();
        assert_eq!(v.poll_reply(), None, "a validate call is out");
        let Some(Need::Vlm { id: got, request }) = v.poll_need() else {
            panic!("expected the validate call");
        };
        assert_eq!(got, id);
        assert_eq!(request.kind, CallKind::Validate);
        assert!(v.owns(id));
        assert!(v.poll_need().is_none());
        *request
    }

    /// Hands `c` over, answers its call with `answer` and returns the reply.
    fn validate(
        v: &mut Validator,
        c: ValidationCase,
        answer: Result<&str, &str>,
    ) -> ValidatorReply {
        let id = c.id;
        ask(v, c);
        v.handle_vlm(id, answer);
        assert!(!v.owns(id));
        let reply = v.poll_reply().expect("a reply once the answer is in");
        assert_eq!(v.poll_reply(), None, "the reply is taken");
        reply
    }

    fn not_needed(v: &mut Validator, c: ValidationCase) {
        let id = c.id;
        v.handle_case(c).unwrap();
        assert!(v.poll_need().is_none());
        assert!(!v.owns(id));
        assert_eq!(v.poll_reply(), Some(ValidatorReply::NotNeeded));
    }

    fn is_reject(r: &ValidatorReply) -> bool {
        matches!(
            r,
            ValidatorReply::Verdict {
                verdict: Verdict::Reject,
                note: Some(_),
            }
        )
    }

    #[test]
    fn a_choice_rejected_enough_times_is_not_validated_again_until_a_new_step() {
        let mut cfg = MethodConfig::default();
        cfg.validator.accept_after_rejections = 2;
        let mut v = validator(&cfg);
        let r = validate(&mut v, case(1, 7), Ok(REJECT));
        assert!(is_reject(&r), "{r:?}");
        let r = validate(&mut v, case(3, 7), Ok(REJECT));
        assert!(is_reject(&r), "{r:?}");
        // Rejected twice: the bed is accepted when picked again.
        not_needed(&mut v, case(5, 7));
        not_needed(&mut v, case(6, 7));
        // Another object of the same snapshot is still validated.
        let r = validate(&mut v, case(7, 9), Ok(CONFIRM));
        assert_eq!(
            r,
            ValidatorReply::Verdict {
                verdict: Verdict::Confirm,
                note: None
            }
        );
        // A new step forgets the rejections, and so does a new subtask.
        v.begin_step();
        let r = validate(&mut v, case(1, 7), Ok(REJECT));
        assert!(is_reject(&r), "{r:?}");
        let r = validate(&mut v, case(3, 7), Ok(REJECT));
        assert!(is_reject(&r), "{r:?}");
        not_needed(&mut v, case(5, 7));
        v.new_subtask(Task::Goat(Goal::object("bed")));
        let r = validate(&mut v, case(1, 7), Ok(REJECT));
        assert!(is_reject(&r), "{r:?}");
        // With the default of 3, two rejections are not enough.
        let mut v = validator(&MethodConfig::default());
        validate(&mut v, case(1, 7), Ok(REJECT));
        validate(&mut v, case(3, 7), Ok(REJECT));
        ask(&mut v, case(5, 7));
    }

    #[test]
    fn confirm_gives_no_note_even_after_a_rejection() {
        let mut v = validator(&MethodConfig::default());
        let confirm = ValidatorReply::Verdict {
            verdict: Verdict::Confirm,
            note: None,
        };
        assert_eq!(validate(&mut v, case(1, 7), Ok(CONFIRM)), confirm);
        let r = validate(&mut v, case(3, 9), Ok(REJECT));
        assert!(is_reject(&r), "{r:?}");
        assert_eq!(validate(&mut v, case(5, 7), Ok(CONFIRM)), confirm);
        // A confirmation is not counted: the bed is still validated.
        assert_eq!(validate(&mut v, case(7, 7), Ok(CONFIRM)), confirm);
        assert_eq!(validate(&mut v, case(9, 7), Ok(CONFIRM)), confirm);
        ask(&mut v, case(11, 7));
    }

    #[test]
    fn rejection_notes_escalate_and_name_the_class_with_spaces() {
        let cfg = MethodConfig::default();
        let mut v = validator(&cfg);
        let req = ask(&mut v, case(1, 9));
        let text = text_of(&req);
        assert!(
            text.contains("looking for an object of the category \"bed\""),
            "{text}"
        );
        v.handle_vlm(CallId::Chain(1), Ok(REJECT));
        let first = "Your previous choice (dining table) was checked and rejected: it does not \
                     seem to be the goal. Reconsider all options.";
        assert_eq!(
            v.poll_reply(),
            Some(ValidatorReply::Verdict {
                verdict: Verdict::Reject,
                note: Some(first.into()),
            })
        );
        let second = "The dining table you chose was rejected again: that class was not \
                      suitable. Choose a different object or a frontier.";
        assert_eq!(
            validate(&mut v, case(3, 9), Ok(REJECT)),
            ValidatorReply::Verdict {
                verdict: Verdict::Reject,
                note: Some(format!("{first}\n{second}")),
            }
        );
        // The bed's first rejection gets the first note, after the table's.
        let bed = first.replace("dining table", "bed");
        assert_eq!(
            validate(&mut v, case(5, 7), Ok(REJECT)),
            ValidatorReply::Verdict {
                verdict: Verdict::Reject,
                note: Some(format!("{first}\n{second}\n{bed}")),
            }
        );
        let third = "Your choices were rejected several times. Make your best choice.";
        assert_eq!(
            validate(&mut v, case(7, 9), Ok(REJECT)),
            ValidatorReply::Verdict {
                verdict: Verdict::Reject,
                note: Some(format!("{first}\n{second}\n{bed}\n{third}")),
            }
        );
        // Custom notes: `{class}` is filled in with spaces.
        let mut cfg = MethodConfig::default();
        cfg.validator.reject_notes = vec!["not the {class}".into()];
        let mut v = validator(&cfg);
        let r = validate(&mut v, case(1, 9), Ok(REJECT));
        assert_eq!(
            r,
            ValidatorReply::Verdict {
                verdict: Verdict::Reject,
                note: Some("not the dining table".into()),
            }
        );
    }

    #[test]
    fn a_failed_or_unclear_call_counts_per_the_setting() {
        // Default: CONFIRM, no note, nothing counted.
        let mut cfg = MethodConfig::default();
        cfg.validator.accept_after_rejections = 1;
        let mut v = validator(&cfg);
        let confirm = ValidatorReply::Verdict {
            verdict: Verdict::Confirm,
            note: None,
        };
        assert_eq!(validate(&mut v, case(1, 7), Err("HTTP 500")), confirm);
        assert_eq!(
            validate(&mut v, case(3, 7), Ok("hmm, hard to say")),
            confirm
        );
        ask(&mut v, case(5, 7));
        // `reject`: a rejection with its note, and it counts.
        cfg.validator.unclear_verdict = UnclearVerdict::Reject;
        let mut v = validator(&cfg);
        let r = validate(&mut v, case(1, 7), Err("timeout"));
        assert_eq!(
            r,
            ValidatorReply::Verdict {
                verdict: Verdict::Reject,
                note: Some(
                    "Your previous choice (bed) was checked and rejected: it does not seem to \
                     be the goal. Reconsider all options."
                        .into()
                ),
            }
        );
        not_needed(&mut v, case(3, 7));
        let r = validate(&mut v, case(5, 9), Ok("hmm, hard to say"));
        assert!(is_reject(&r), "{r:?}");
        not_needed(&mut v, case(7, 9));
    }

    #[test]
    fn an_answer_with_a_foreign_id_is_ignored() {
        let mut v = validator(&MethodConfig::default());
        // Nothing open: ignored.
        v.handle_vlm(CallId::Chain(1), Ok(REJECT));
        assert_eq!(v.poll_reply(), None);
        ask(&mut v, case(3, 7));
        for foreign in [CallId::Chain(2), CallId::Chain(4), CallId::Prefilter] {
            v.handle_vlm(foreign, Ok(REJECT));
            assert_eq!(v.poll_reply(), None, "{foreign:?}");
            assert!(v.owns(CallId::Chain(3)));
        }
        v.handle_vlm(CallId::Chain(3), Ok(CONFIRM));
        assert_eq!(
            v.poll_reply(),
            Some(ValidatorReply::Verdict {
                verdict: Verdict::Confirm,
                note: None,
            })
        );
        // A second answer to the call already answered is ignored, and the foreign rejections
        // were not counted.
        v.handle_vlm(CallId::Chain(3), Ok(REJECT));
        assert_eq!(v.poll_reply(), None);
        assert_eq!(
            v.recon.rejections(ChoiceKey {
                snapshot: 0,
                object: Some(InstanceId(7)),
            }),
            0
        );
        // A new case abandons the one open: its answer no longer counts.
        ask(&mut v, case(5, 7));
        ask(&mut v, case(7, 9));
        assert!(!v.owns(CallId::Chain(5)));
        v.handle_vlm(CallId::Chain(5), Ok(REJECT));
        assert_eq!(v.poll_reply(), None);
    }

    #[test]
    fn a_disabled_validator_needs_no_validation() {
        let mut cfg = MethodConfig::default();
        cfg.validator.enabled = false;
        let mut v = validator(&cfg);
        not_needed(&mut v, case(1, 7));
        not_needed(&mut v, case(2, 9));
        // A frontier choice is never validated.
        let mut v = validator(&MethodConfig::default());
        not_needed(
            &mut v,
            ValidationCase {
                id: CallId::Chain(1),
                choice: RecordedChoice::Frontier(scope_map::FrontierId(0)),
                snapshot: snapshot(),
            },
        );
    }

    #[test]
    fn an_eqa_validate_request_has_the_question_and_the_proposed_answer() {
        let task = Task::Eqa(EqaTask {
            question: "What colour is the bed?".into(),
            grounding_answer: None,
            grounding_instances: vec![],
        });
        let mut v = validator_for(&MethodConfig::default(), task);
        let c = ValidationCase {
            id: CallId::Chain(1),
            choice: RecordedChoice::Snapshot {
                snapshot: 0,
                instance: None,
                answer: Some("white".into()),
            },
            snapshot: snapshot(),
        };
        let req = ask(&mut v, c.clone());
        let text = text_of(&req);
        assert!(
            text.contains("must answer this question: \"What colour is the bed?\""),
            "{text}"
        );
        assert!(text.contains("It proposes the answer \"white\""), "{text}");
        assert!(!text.contains("looking for"), "{text}");
        // The snapshot's image is what the validator is shown.
        assert!(
            req.parts
                .iter()
                .any(|p| matches!(p, Part::Image(i) if i.id == ImageId(10)))
        );
        // Rejections count against the snapshot.
        v.handle_vlm(CallId::Chain(1), Ok("REJECT\nReason: the bed is grey."));
        let r = v.poll_reply().unwrap();
        assert!(is_reject(&r), "{r:?}");
        assert_eq!(
            v.recon.rejections(ChoiceKey {
                snapshot: 0,
                object: None,
            }),
            1
        );
    }
}
