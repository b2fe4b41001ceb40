//! Unit tests of the policy machine.

use super::*;
use crate::fixtures::step_input;
use crate::step::EqaTask;
use scope_core::InstanceId;
use scope_vlm::ImageId;
use scope_vlm::prompt::Goal;

const BED: &str = "Snapshot 0, Object 0\nConfidence: 80\nReason: a bed.";
const LAMP: &str = "Snapshot 0, Object 1\nConfidence: 40\nReason: lamp";
const BAD: &str = "I would go to Frontier 9.";

/// One snapshot (bed 7, lamp 8) and `n` frontiers with images.
fn input(n: u32) -> StepInput {
    step_input(n, true)
}

fn policy_for(cfg: &MethodConfig, task: Task) -> Policy {
    Policy::new(
        cfg,
        Arc::new(PromptSet::embedded().unwrap()),
        Sampling::default(),
        task,
    )
}

fn policy(cfg: &MethodConfig) -> Policy {
    policy_for(cfg, Task::Goat(Goal::object("bed")))
}

fn values(v: &[(u32, Option<f32>)]) -> BTreeMap<FrontierId, Option<f32>> {
    v.iter().map(|(i, x)| (FrontierId(*i), *x)).collect()
}

fn text_of(r: &VlmRequest) -> String {
    r.parts
        .iter()
        .filter_map(|p| match p {
            scope_vlm::Part::Text(t) => Some(t.as_str()),
            scope_vlm::Part::Image(_) => None,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

fn drain(p: &mut Policy) -> Vec<PolicyNeed> {
    std::iter::from_fn(|| p.poll_need()).collect()
}

/// The single need queued: a VLM call, as (id, request).
fn one_call(p: &mut Policy) -> (CallId, VlmRequest) {
    let mut needs = drain(p);
    assert_eq!(needs.len(), 1, "{needs:?}");
    match needs.remove(0) {
        PolicyNeed::Vlm { id, request } => (id, *request),
        n @ PolicyNeed::Validate(_) => panic!("expected a VLM call, got {n:?}"),
    }
}

/// The single need queued: a validation case.
fn one_case(p: &mut Policy) -> ValidationCase {
    let mut needs = drain(p);
    assert_eq!(needs.len(), 1, "{needs:?}");
    match needs.remove(0) {
        PolicyNeed::Validate(c) => *c,
        n @ PolicyNeed::Vlm { .. } => panic!("expected a validation case, got {n:?}"),
    }
}

/// Starts a step with two frontiers, answers the prefilter (keeping both classes), hands
/// over `vals` and returns the first decision call.
fn decide(p: &mut Policy, vals: &[(u32, Option<f32>)]) -> (CallId, VlmRequest) {
    p.start_step(input(2)).unwrap();
    let (id, req) = one_call(p);
    assert_eq!((id, req.kind), (CallId::Prefilter, CallKind::Prefilter));
    p.handle_vlm(0.5, id, Ok("bed, lamp".into())).unwrap();
    p.handle_values(values(vals)).unwrap();
    one_call(p)
}

const VALS: [(u32, Option<f32>); 2] = [(0, Some(3.25)), (1, Some(1.5))];

#[test]
fn the_decision_waits_for_both_the_prefilter_and_the_values_in_either_order() {
    let cfg = MethodConfig::default();
    for prefilter_first in [true, false] {
        let mut p = policy(&cfg);
        p.start_step(input(2)).unwrap();
        let (pre, req) = one_call(&mut p);
        assert_eq!((pre, req.kind), (CallId::Prefilter, CallKind::Prefilter));
        assert!(p.owns(CallId::Prefilter));
        assert!(!p.owns(CallId::Chain(0)));
        if prefilter_first {
            p.handle_vlm(1.0, pre, Ok("bed, lamp".into())).unwrap();
        } else {
            p.handle_values(values(&VALS)).unwrap();
        }
        assert!(
            drain(&mut p).is_empty(),
            "prefilter_first = {prefilter_first}"
        );
        assert!(!p.owns(CallId::Chain(0)));
        assert_eq!(p.poll_outcome(), None);
        if prefilter_first {
            p.handle_values(values(&VALS)).unwrap();
        } else {
            p.handle_vlm(1.0, pre, Ok("bed, lamp".into())).unwrap();
        }
        let (id, req) = one_call(&mut p);
        assert_eq!(id, CallId::Chain(0), "prefilter_first = {prefilter_first}");
        assert_eq!(req.kind, CallKind::DecisionGoat);
        assert!(p.owns(CallId::Chain(0)));
        assert!(!p.owns(CallId::Prefilter));
        // Values handed over again do not send a second decision.
        p.handle_values(values(&VALS)).unwrap();
        assert!(drain(&mut p).is_empty());
    }
    // Without snapshots there is no prefilter: the values alone let the decision go out.
    let mut p = policy(&cfg);
    let mut inp = input(2);
    inp.snapshots.clear();
    p.start_step(inp).unwrap();
    assert!(drain(&mut p).is_empty());
    p.handle_values(values(&VALS)).unwrap();
    let (id, req) = one_call(&mut p);
    assert_eq!((id, req.kind), (CallId::Chain(0), CallKind::DecisionGoat));
}

#[test]
fn the_decision_prompt_shows_the_given_values_with_two_decimals() {
    let cfg = MethodConfig::default();
    let mut p = policy(&cfg);
    p.start_step(input(3)).unwrap();
    let (pre, _) = one_call(&mut p);
    p.handle_vlm(1.0, pre, Ok("bed, lamp".into())).unwrap();
    p.handle_values(values(&[(0, Some(3.25)), (1, Some(1.5)), (2, None)]))
        .unwrap();
    let (_, req) = one_call(&mut p);
    let text = text_of(&req);
    assert!(text.contains("Frontier 0 (score 3.25):"), "{text}");
    assert!(text.contains("Frontier 1 (score 1.50):"), "{text}");
    assert!(text.contains("Frontier 2:"), "{text}");
    assert!(!text.contains("Frontier 2 (score"), "{text}");
    assert_eq!(text.matches("(score ").count(), 2, "{text}");
    // Other values, other text.
    let mut p = policy(&cfg);
    let (_, req) = decide(&mut p, &[(0, Some(4.75)), (1, Some(2.0))]);
    let text = text_of(&req);
    assert!(text.contains("Frontier 0 (score 4.75):"), "{text}");
    assert!(text.contains("Frontier 1 (score 2.00):"), "{text}");
    assert!(!text.contains("3.25"), "{text}");
}

#[test]
fn malformed_answers_are_reasked_on_the_next_chain_id_and_run_out() {
    let mut cfg = MethodConfig::default();
    cfg.policy.max_attempts = 3;
    let mut p = policy(&cfg);
    let (id0, req0) = decide(&mut p, &VALS);
    assert_eq!(id0, CallId::Chain(0));
    assert!(!text_of(&req0).contains("Your previous answer was"));
    p.handle_vlm(1.0, id0, Ok(BAD.into())).unwrap();
    let (id1, req1) = one_call(&mut p);
    assert_eq!(id1, CallId::Chain(1));
    assert_eq!(req1.kind, CallKind::DecisionGoat);
    let t1 = text_of(&req1);
    assert!(
        t1.contains("Your previous answer was:\nI would go to Frontier 9."),
        "{t1}"
    );
    assert!(t1.contains("There is no Frontier 9"), "{t1}");
    assert!(!p.owns(id0) && p.owns(id1));
    // A late answer to the call already re-asked is ignored.
    p.handle_vlm(1.5, id0, Ok(BED.into())).unwrap();
    assert!(drain(&mut p).is_empty());
    assert_eq!(p.poll_outcome(), None);
    // A failed call costs an attempt too and is re-asked as it was.
    p.handle_vlm(2.0, id1, Err("HTTP 500".into())).unwrap();
    let (id2, req2) = one_call(&mut p);
    assert_eq!(id2, CallId::Chain(2));
    assert_eq!(text_of(&req2), t1);
    assert_eq!(p.poll_outcome(), None);
    // The third malformed answer is the last attempt.
    p.handle_vlm(3.0, id2, Ok("Snapshot 4, Object 0".into()))
        .unwrap();
    assert!(drain(&mut p).is_empty());
    let rep = p.poll_outcome().expect("an outcome after the last attempt");
    assert_eq!(rep.outcome, StepOutcome::End(EndReason::AttemptsExhausted));
    assert_eq!(rep.vlm_calls, 4, "the prefilter and three decisions");
    let attempts: Vec<(u32, f64)> = rep.decisions.iter().map(|d| (d.attempt, d.at_s)).collect();
    assert_eq!(attempts, [(1, 1.0), (2, 2.0), (3, 3.0)]);
    assert!(
        rep.decisions
            .iter()
            .all(|d| matches!(d.choice, RecordedChoice::Malformed(_)) && d.verdict.is_none())
    );
    assert_eq!(
        rep.decisions[1].choice,
        RecordedChoice::Malformed("HTTP 500".into())
    );
    assert_eq!(p.poll_outcome(), None);
}

#[test]
fn a_snapshot_choice_is_validated_on_the_next_chain_number() {
    let cfg = MethodConfig::default();
    let mut p = policy(&cfg);
    let (id0, _) = decide(&mut p, &VALS);
    p.handle_vlm(1.0, id0, Ok(BED.into())).unwrap();
    let case = one_case(&mut p);
    assert_eq!(case.id, CallId::Chain(1));
    assert_eq!(
        case.choice,
        RecordedChoice::Snapshot {
            snapshot: 0,
            instance: Some(InstanceId(7)),
            answer: None,
        }
    );
    assert_eq!(case.snapshot.image.id, ImageId(10));
    assert_eq!(case.snapshot.objects.len(), 2);
    // The validate call is the validator's, and nothing is decided yet.
    assert!(!p.owns(CallId::Chain(1)));
    assert!(!p.owns(id0));
    assert_eq!(p.poll_outcome(), None);
    // After a malformed answer, the validation takes the number after the re-ask.
    let mut p = policy(&cfg);
    let (id0, _) = decide(&mut p, &VALS);
    p.handle_vlm(1.0, id0, Ok(BAD.into())).unwrap();
    let (id1, _) = one_call(&mut p);
    p.handle_vlm(2.0, id1, Ok(LAMP.into())).unwrap();
    let case = one_case(&mut p);
    assert_eq!(case.id, CallId::Chain(2));
    assert_eq!(
        case.choice,
        RecordedChoice::Snapshot {
            snapshot: 0,
            instance: Some(InstanceId(8)),
            answer: None,
        }
    );
}

#[test]
fn not_needed_and_confirm_finish_with_the_object() {
    let cfg = MethodConfig::default();
    for (reply, verdict) in [
        (ValidatorReply::NotNeeded, None),
        (
            ValidatorReply::Verdict {
                verdict: Verdict::Confirm,
                note: None,
            },
            Some(Verdict::Confirm),
        ),
    ] {
        let mut p = policy(&cfg);
        let (id0, _) = decide(&mut p, &VALS);
        p.handle_vlm(1.0, id0, Ok(BED.into())).unwrap();
        let _ = one_case(&mut p);
        p.handle_verdict(2.0, reply.clone()).unwrap();
        assert!(drain(&mut p).is_empty());
        let rep = p.poll_outcome().expect("an outcome");
        assert_eq!(
            rep.outcome,
            StepOutcome::Object {
                instance: InstanceId(7),
                snapshot: 0,
                confidence: Some(80.0),
                forced: false,
            },
            "{reply:?}"
        );
        assert_eq!(rep.decisions.len(), 1);
        let d = &rep.decisions[0];
        assert_eq!((d.attempt, d.at_s, d.verdict), (1, 2.0, verdict));
        assert_eq!(d.reason, "a bed.");
        assert_eq!(rep.vlm_calls, 2);
        // A second verdict has nothing to act on.
        p.handle_verdict(3.0, ValidatorReply::NotNeeded).unwrap();
        assert_eq!(p.poll_outcome(), None);
    }
}

#[test]
fn a_rejection_re_decides_with_its_note_in_the_next_prompt() {
    let cfg = MethodConfig::default();
    let mut p = policy(&cfg);
    let (id0, req0) = decide(&mut p, &VALS);
    assert!(!text_of(&req0).contains("Note:"));
    p.handle_vlm(1.0, id0, Ok(BED.into())).unwrap();
    let case = one_case(&mut p);
    let note = "Your previous choice (bed) was checked and rejected: test note 42.";
    p.handle_verdict(
        2.0,
        ValidatorReply::Verdict {
            verdict: Verdict::Reject,
            note: Some(note.into()),
        },
    )
    .unwrap();
    assert_eq!(p.poll_outcome(), None);
    let (id2, req2) = one_call(&mut p);
    assert_eq!(id2, CallId::Chain(2));
    assert!(case.id < id2);
    assert_eq!(req2.kind, CallKind::DecisionGoat);
    let t2 = text_of(&req2);
    assert!(t2.contains(&format!("Note: {note}")), "{t2}");
    // The values are still shown.
    assert!(t2.contains("Frontier 0 (score 3.25):"), "{t2}");
    p.handle_vlm(
        3.0,
        id2,
        Ok("Frontier 1\nConfidence: 30\nReason: explore.".into()),
    )
    .unwrap();
    let rep = p.poll_outcome().expect("an outcome");
    assert_eq!(
        rep.outcome,
        StepOutcome::Frontier {
            id: FrontierId(1),
            confidence: Some(30.0),
        }
    );
    let got: Vec<(u32, f64, Option<Verdict>)> = rep
        .decisions
        .iter()
        .map(|d| (d.attempt, d.at_s, d.verdict))
        .collect();
    assert_eq!(got, [(1, 2.0, Some(Verdict::Reject)), (2, 3.0, None)]);
    assert_eq!(rep.decisions[0].choice, case.choice);
    assert_eq!(rep.vlm_calls, 3);
}

#[test]
fn at_the_limit_after_a_rejection_execute_forces_and_stop_ends() {
    for on_exhausted in [OnExhausted::Execute, OnExhausted::Stop] {
        let mut cfg = MethodConfig::default();
        cfg.policy.max_attempts = 2;
        cfg.validator.on_exhausted = on_exhausted;
        let mut p = policy(&cfg);
        let reject = || ValidatorReply::Verdict {
            verdict: Verdict::Reject,
            note: Some("rejected.".into()),
        };
        let (id0, _) = decide(&mut p, &VALS);
        p.handle_vlm(1.0, id0, Ok(BED.into())).unwrap();
        assert_eq!(one_case(&mut p).id, CallId::Chain(1));
        // Attempt 1 of 2: a rejection re-decides.
        p.handle_verdict(2.0, reject()).unwrap();
        let (id2, _) = one_call(&mut p);
        assert_eq!(id2, CallId::Chain(2));
        p.handle_vlm(3.0, id2, Ok(LAMP.into())).unwrap();
        assert_eq!(one_case(&mut p).id, CallId::Chain(3));
        // Attempt 2 of 2: the limit.
        p.handle_verdict(4.0, reject()).unwrap();
        assert!(drain(&mut p).is_empty(), "{on_exhausted:?}");
        let rep = p.poll_outcome().expect("an outcome at the limit");
        let want = match on_exhausted {
            OnExhausted::Execute => StepOutcome::Object {
                instance: InstanceId(8),
                snapshot: 0,
                confidence: Some(40.0),
                forced: true,
            },
            OnExhausted::Stop => StepOutcome::End(EndReason::RejectedAtLimit),
        };
        assert_eq!(rep.outcome, want);
        assert_eq!(rep.decisions.len(), 2);
        assert!(
            rep.decisions
                .iter()
                .all(|d| d.verdict == Some(Verdict::Reject))
        );
        assert_eq!(
            rep.decisions[1].choice,
            RecordedChoice::Snapshot {
                snapshot: 0,
                instance: Some(InstanceId(8)),
                answer: None,
            }
        );
        assert_eq!((rep.decisions[1].attempt, rep.decisions[1].at_s), (2, 4.0));
    }
}

#[test]
fn chain_ids_strictly_increase_across_decisions_and_validations() {
    let cfg = MethodConfig::default();
    let mut p = policy(&cfg);
    let mut ids = Vec::new();
    let (id, _) = decide(&mut p, &VALS);
    ids.push(id);
    p.handle_vlm(1.0, id, Ok(BAD.into())).unwrap();
    let (id, _) = one_call(&mut p);
    ids.push(id);
    for (t, answer) in [(2.0, BED), (4.0, LAMP)] {
        p.handle_vlm(t, *ids.last().unwrap(), Ok(answer.into()))
            .unwrap();
        let case = one_case(&mut p);
        ids.push(case.id);
        p.handle_verdict(
            t + 1.0,
            ValidatorReply::Verdict {
                verdict: Verdict::Reject,
                note: Some("no.".into()),
            },
        )
        .unwrap();
        let (id, _) = one_call(&mut p);
        ids.push(id);
    }
    p.handle_vlm(6.0, *ids.last().unwrap(), Ok("Frontier 0".into()))
        .unwrap();
    let rep = p.poll_outcome().expect("an outcome");
    assert_eq!(
        rep.outcome,
        StepOutcome::Frontier {
            id: FrontierId(0),
            confidence: None,
        }
    );
    assert_eq!(ids, (0..6).map(CallId::Chain).collect::<Vec<_>>());
    assert!(ids.windows(2).all(|w| w[0] < w[1]));
    // Attempts: the malformed one, two rejected choices and the frontier.
    let attempts: Vec<u32> = rep.decisions.iter().map(|d| d.attempt).collect();
    assert_eq!(attempts, [1, 2, 3, 4]);
    // The next step's chain starts over.
    let (id, _) = decide(&mut p, &VALS);
    assert_eq!(id, CallId::Chain(0));
}

#[test]
fn an_eqa_snapshot_answer_is_validated_and_answers() {
    let cfg = MethodConfig::default();
    let task = Task::Eqa(EqaTask {
        question: "What colour is the bed?".into(),
        grounding_answer: None,
        grounding_instances: vec![],
    });
    let mut p = policy_for(&cfg, task);
    assert_eq!(p.decision_kind(), CallKind::DecisionEqa);
    let (id0, req0) = decide(&mut p, &VALS);
    assert_eq!(req0.kind, CallKind::DecisionEqa);
    assert!(text_of(&req0).contains("What colour is the bed?"));
    p.handle_vlm(
        1.0,
        id0,
        Ok("Snapshot 0\nAnswer: white\nConfidence: 70".into()),
    )
    .unwrap();
    let case = one_case(&mut p);
    assert_eq!(case.id, CallId::Chain(1));
    assert_eq!(
        case.choice,
        RecordedChoice::Snapshot {
            snapshot: 0,
            instance: None,
            answer: Some("white".into()),
        }
    );
    p.handle_verdict(
        2.0,
        ValidatorReply::Verdict {
            verdict: Verdict::Confirm,
            note: None,
        },
    )
    .unwrap();
    assert_eq!(
        p.poll_outcome().expect("an outcome").outcome,
        StepOutcome::Answer {
            snapshot: 0,
            answer: "white".into(),
            confidence: Some(70.0),
            forced: false,
        }
    );
    assert_eq!(policy(&cfg).decision_kind(), CallKind::DecisionGoat);
}

#[test]
fn a_new_subtask_drops_the_step() {
    let cfg = MethodConfig::default();
    let mut p = policy(&cfg);
    let (id0, _) = decide(&mut p, &VALS);
    p.new_subtask(Task::Goat(Goal::object("sofa")));
    assert!(!p.owns(id0));
    p.handle_vlm(1.0, id0, Ok(BED.into())).unwrap();
    p.handle_values(values(&VALS)).unwrap();
    assert!(drain(&mut p).is_empty());
    assert_eq!(p.poll_outcome(), None);
    // The next step asks about the new goal.
    let (_, req) = decide(&mut p, &VALS);
    assert!(text_of(&req).contains("Can you find the sofa?"));
}
