//! Unit tests of the validator.

use super::*;
use crate::fixtures::img;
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
fn validate(v: &mut Validator, c: ValidationCase, answer: Result<&str, &str>) -> ValidatorReply {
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
