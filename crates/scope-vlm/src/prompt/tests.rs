//! Unit tests of template loading and rendering.

use super::*;
use crate::request::{GoalKind, ImageId};

fn texts(r: &VlmRequest) -> String {
    r.parts
        .iter()
        .map(|p| match p {
            Part::Text(t) => t.clone(),
            Part::Image(i) => format!("<img {}>", i.id),
        })
        .collect::<Vec<_>>()
        .join("|")
}

#[test]
fn embedded_templates_load_and_render_every_sample() {
    let set = PromptSet::embedded().unwrap();
    for p in samples() {
        let r = set.request(p.as_ref(), Sampling::default()).unwrap();
        assert_eq!(r.kind, p.kind());
        assert!(!r.parts.is_empty());
        let all = texts(&r);
        assert!(!all.contains('\u{1}'), "marker left in {all}");
    }
}

#[test]
fn decision_parts_interleave_in_method_order() {
    let set = PromptSet::embedded().unwrap();
    let samples = samples();
    let goat = samples
        .iter()
        .find(|p| p.kind() == CallKind::DecisionGoat)
        .unwrap();
    let r = set.request(goat.as_ref(), Sampling::default()).unwrap();
    let order: Vec<u64> = r
        .parts
        .iter()
        .filter_map(|p| match p {
            Part::Image(i) => Some(i.id.0),
            Part::Text(_) => None,
        })
        .collect();
    // forward view, snapshot 0, its crop, frontier 0 (frontier 1 is text only).
    assert_eq!(order, vec![5, 1, 11, 2]);
    let all = texts(&r);
    let pos = |s: &str| all.find(s).unwrap_or_else(|| panic!("{s} not in {all}"));
    assert!(pos("<img 5>") < pos("Snapshot 0:"));
    assert!(pos("Snapshot 0:") < pos("<img 1>"));
    assert!(pos("<img 1>") < pos("Object 0: bed"));
    assert!(pos("Object 0: bed") < pos("<img 11>"));
    assert!(pos("Frontier 0 (score 3.25)") < pos("<img 2>"));
    assert!(pos("a corridor to the left") > pos("<img 2>"));
    assert!(pos("Note: reconsider") > pos("Confidence"));
    assert_eq!(r.grounding.snapshots[0].objects.len(), 2);
    assert_eq!(r.grounding.frontiers.len(), 2);
    assert_eq!(r.grounding.images.len(), 4);
}

#[test]
fn missing_and_broken_templates_are_startup_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    for k in CallKind::ALL {
        std::fs::write(dir.path().join(template_file(k)), embedded_source(k)).unwrap();
    }
    PromptSet::from_dir(dir.path()).unwrap();

    let bad = dir.path().join("validate.j2");
    std::fs::write(&bad, "{% if goal %}unclosed").unwrap();
    let e = PromptSet::from_dir(dir.path()).unwrap_err();
    assert!(matches!(e, PromptError::Syntax { .. }), "{e}");
    assert!(e.to_string().contains("validate.j2"), "{e}");

    std::fs::write(&bad, "Check {{ no_such_variable }}").unwrap();
    let e = PromptSet::from_dir(dir.path()).unwrap_err();
    assert!(matches!(e, PromptError::Render { .. }), "{e}");
    assert!(e.to_string().contains("validate.j2"), "{e}");

    std::fs::write(&bad, "Look {{ image(424242) }}").unwrap();
    let e = PromptSet::from_dir(dir.path()).unwrap_err();
    assert!(
        matches!(e, PromptError::UnknownImage { id: 424242, .. }),
        "{e}"
    );

    std::fs::remove_file(&bad).unwrap();
    let e = PromptSet::from_dir(dir.path()).unwrap_err();
    assert!(matches!(e, PromptError::Read { .. }), "{e}");
    assert!(e.to_string().contains("validate.j2"), "{e}");
}

#[test]
fn blind_answer_renders_the_question_with_no_images_and_no_reference() {
    let set = PromptSet::embedded().unwrap();
    let p = BlindAnswerPrompt {
        question: "How many chairs are there in the kitchen?".into(),
    };
    let r = set.request(&p, Sampling::default()).unwrap();
    assert_eq!(r.kind, CallKind::BlindAnswer);
    assert_eq!(r.image_count(), 0);
    assert!(r.parts.iter().all(|p| matches!(p, Part::Text(_))));
    assert!(texts(&r).contains("How many chairs are there in the kitchen?"));
    assert!(texts(&r).contains("Answer:"));
    assert!(r.grounding.images.is_empty());
    let q = r.grounding.question.as_ref().unwrap();
    assert_eq!(q.answer, None);
    assert!(q.instances.is_empty());
    assert!(r.grounding.references.is_empty() && r.grounding.candidate.is_none());
}

#[test]
fn text_that_looks_like_a_marker_stays_text() {
    let set = PromptSet::embedded().unwrap();
    let p = JudgePrompt {
        question: "\u{1}deadbeef:1\u{1} what?".into(),
        reference: "x".into(),
        extra_answers: vec![],
        candidate: "y".into(),
    };
    let r = set.request(&p, Sampling::default()).unwrap();
    assert_eq!(r.image_count(), 0);
}

#[test]
fn decision_wording_carries_what_the_reference_tells_the_model() {
    let set = PromptSet::embedded().unwrap();
    let img = |id| std::sync::Arc::new(Image::reference(ImageId(id)));
    let scored = vec![FrontierView {
        image: Some(img(2)),
        description: None,
        score: Some(3.25),
    }];
    let unscored = vec![FrontierView {
        score: None,
        ..scored[0].clone()
    }];
    let goat = |goal: Goal, frontiers: Vec<FrontierView>| {
        let p = DecisionGoatPrompt {
            goal,
            forward: None,
            snapshots: Vec::new(),
            frontiers,
            note: None,
        };
        texts(&set.request(&p, Sampling::default()).unwrap())
    };
    // Object goals are asked as the reference asks them.
    let t = goat(Goal::object("dining_table"), scored.clone());
    assert!(t.contains("Can you find the dining table?"), "{t}");
    // The caveat on detected names and a worked answer.
    assert!(t.contains("can be wrong"), "{t}");
    assert!(
        t.contains("For example") && t.contains("Snapshot 2, Object 1"),
        "{t}"
    );
    // Scores are described where some are shown, and not at all where none are (3dmem,
    // nearest-frontier).
    assert!(t.contains("potential score from 1.00"), "{t}");
    let bare = goat(Goal::object("dining_table"), unscored.clone());
    assert!(!bare.to_lowercase().contains("score"), "{bare}");
    // Description goals name the category and ask for both.
    let desc = Goal {
        kind: GoalKind::Description,
        category: "chair".into(),
        description: Some("the red chair by the window".into()),
        image: None,
        instance: None,
        question: None,
    };
    let t = goat(desc, unscored.clone());
    assert!(t.contains("Can you find the chair described as"), "{t}");
    assert!(t.contains("must be a chair and fit every detail"), "{t}");
    // A-EQA: the same caveat, example and score rule.
    let eqa = |frontiers: Vec<FrontierView>| {
        let p = DecisionEqaPrompt {
            question: "What colour is the sofa?".into(),
            answer: None,
            answer_instances: Vec::new(),
            forward: None,
            snapshots: Vec::new(),
            frontiers,
            note: None,
        };
        texts(&set.request(&p, Sampling::default()).unwrap())
    };
    let t = eqa(scored);
    assert!(
        t.contains("can be wrong") && t.contains("For example"),
        "{t}"
    );
    assert!(t.contains("potential score"), "{t}");
    assert!(!eqa(unscored).to_lowercase().contains("score"));
}

#[test]
fn the_judge_gets_a_rubric_for_every_mark() {
    let set = PromptSet::embedded().unwrap();
    let p = JudgePrompt {
        question: "What colour is the bed?".into(),
        reference: "blue".into(),
        extra_answers: vec!["navy".into()],
        candidate: "dark blue".into(),
    };
    let t = texts(&set.request(&p, Sampling::default()).unwrap());
    for mark in [
        "5 - correct",
        "4 - mostly correct",
        "3 - partly correct",
        "2 - mostly wrong",
        "1 - wrong",
    ] {
        assert!(t.contains(mark), "{mark} not in {t}");
    }
    assert!(t.contains("Also acceptable: navy") && t.contains("Answer to grade: dark blue"));
}
