//! Sample prompts of every kind ([`samples`]), for the start-up check and tests.

use super::{
    BlindAnswerPrompt, DecisionEqaPrompt, DecisionGoatPrompt, EqaClaim, FrontierView, Goal,
    JudgePrompt, PotentialPrompt, PrefilterPrompt, Prompt, SnapshotObject, SnapshotView,
    ValidatePrompt,
};
use crate::request::{GoalKind, Image, ImageId};
use scope_core::InstanceId;
use std::sync::Arc;

/// Sample prompts of every kind (with and without the optional parts), for the start-up check
/// and tests.
pub fn samples() -> Vec<Box<dyn Prompt>> {
    let img = |id| Arc::new(Image::reference(ImageId(id)));
    let object = Goal::object("bed");
    let image_goal = Goal {
        kind: GoalKind::Image,
        category: "sofa".into(),
        description: None,
        image: Some(img(90)),
        instance: Some(InstanceId(7)),
        question: None,
    };
    let desc_goal = Goal {
        kind: GoalKind::Description,
        category: "chair".into(),
        description: Some("the red chair by the window".into()),
        image: None,
        instance: Some(InstanceId(8)),
        question: None,
    };
    let snaps = vec![SnapshotView {
        image: img(1),
        objects: vec![
            SnapshotObject {
                category: "bed".into(),
                crop: Some(img(11)),
                instance: Some(InstanceId(3)),
            },
            SnapshotObject {
                category: "lamp".into(),
                crop: None,
                instance: None,
            },
        ],
    }];
    let fronts = vec![
        FrontierView {
            image: Some(img(2)),
            description: None,
            score: Some(3.25),
        },
        FrontierView {
            image: None,
            description: Some("a corridor to the left".into()),
            score: None,
        },
    ];
    let mut out: Vec<Box<dyn Prompt>> = vec![Box::new(PotentialPrompt {
        goal: Goal::question("What colour is the sofa?"),
        frontier: img(2),
    })];
    for goal in [object, image_goal, desc_goal] {
        out.push(Box::new(PotentialPrompt {
            goal: goal.clone(),
            frontier: img(2),
        }));
        out.push(Box::new(PrefilterPrompt {
            goal: goal.clone(),
            classes: vec!["bed".into(), "lamp".into()],
            top_k: 10,
        }));
        out.push(Box::new(DecisionGoatPrompt {
            goal: goal.clone(),
            forward: Some(img(5)),
            snapshots: snaps.clone(),
            frontiers: fronts.clone(),
            note: Some("reconsider".into()),
        }));
        out.push(Box::new(DecisionGoatPrompt {
            goal: goal.clone(),
            forward: None,
            snapshots: Vec::new(),
            frontiers: Vec::new(),
            note: None,
        }));
        out.push(Box::new(ValidatePrompt {
            goal: goal.clone(),
            snapshot: img(1),
            category: "bed".into(),
            instance: Some(InstanceId(3)),
            eqa: None,
        }));
        out.push(Box::new(ValidatePrompt {
            goal,
            snapshot: img(1),
            category: "view".into(),
            instance: None,
            eqa: Some(EqaClaim {
                question: "What colour is the sofa?".into(),
                answer: "blue".into(),
                reference: Some("blue".into()),
                answer_instances: vec![InstanceId(3)],
            }),
        }));
    }
    for (s, f) in [(snaps.clone(), fronts.clone()), (Vec::new(), Vec::new())] {
        out.push(Box::new(DecisionEqaPrompt {
            question: "What colour is the sofa?".into(),
            answer: Some("blue".into()),
            answer_instances: vec![InstanceId(3)],
            forward: Some(img(5)),
            snapshots: s,
            frontiers: f,
            note: None,
        }));
    }
    out.push(Box::new(JudgePrompt {
        question: "What colour is the sofa?".into(),
        reference: "blue".into(),
        extra_answers: vec!["navy".into()],
        candidate: "dark blue".into(),
    }));
    out.push(Box::new(BlindAnswerPrompt {
        question: "What colour is the sofa?".into(),
    }));
    out
}
