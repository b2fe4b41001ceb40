//! Decision prompts ([`DecisionGoatPrompt`], [`DecisionEqaPrompt`]) and the snapshot and
//! frontier views they show.

use super::{Goal, ImageTable, Prompt};
use crate::request::{
    CallKind, FrontierGrounding, Grounding, Image, ObjectGrounding, QuestionGrounding,
    SnapshotGrounding,
};
use scope_core::InstanceId;
use serde_json::{Value, json};
use std::sync::Arc;

/// One object of a memory snapshot.
#[derive(Clone, Debug)]
pub struct SnapshotObject {
    /// Class name shown.
    pub category: String,
    /// Crop image, if shown.
    pub crop: Option<Arc<Image>>,
    /// The instance it is (grounding only).
    pub instance: Option<InstanceId>,
}

/// One memory snapshot of a decision prompt.
#[derive(Clone, Debug)]
pub struct SnapshotView {
    /// The snapshot image.
    pub image: Arc<Image>,
    /// Its objects (`Object j`).
    pub objects: Vec<SnapshotObject>,
}

/// One frontier of a decision prompt.
#[derive(Clone, Debug)]
pub struct FrontierView {
    /// The frontier image (None in the text-only ablation).
    pub image: Option<Arc<Image>>,
    /// A text description (the text-only ablation).
    pub description: Option<String>,
    /// The value shown next to it (1–5), if any.
    pub score: Option<f32>,
}

/// A GOAT decision call (METHOD.md §8).
#[derive(Clone, Debug)]
pub struct DecisionGoatPrompt {
    /// The goal.
    pub goal: Goal,
    /// The current forward view.
    pub forward: Option<Arc<Image>>,
    /// Memory snapshots (`Snapshot i`).
    pub snapshots: Vec<SnapshotView>,
    /// Frontiers (`Frontier i`).
    pub frontiers: Vec<FrontierView>,
    /// A note from the validator loop ("that class was not suitable"), if any.
    pub note: Option<String>,
}

/// An A-EQA decision call (METHOD.md §8).
#[derive(Clone, Debug)]
pub struct DecisionEqaPrompt {
    /// The question.
    pub question: String,
    /// The reference answer (grounding only).
    pub answer: Option<String>,
    /// Instances whose sight answers the question (grounding only).
    pub answer_instances: Vec<InstanceId>,
    /// The current forward view.
    pub forward: Option<Arc<Image>>,
    /// Memory snapshots.
    pub snapshots: Vec<SnapshotView>,
    /// Frontiers.
    pub frontiers: Vec<FrontierView>,
    /// A note for a re-ask, if any.
    pub note: Option<String>,
}

fn snapshots_ctx(
    snaps: &[SnapshotView],
    images: &mut ImageTable,
) -> (Value, Vec<SnapshotGrounding>) {
    let mut ctx = Vec::new();
    let mut g = Vec::new();
    for s in snaps {
        let objects: Vec<Value> = s
            .objects
            .iter()
            .map(|o| {
                json!({
                    "category": o.category.replace('_', " "),
                    "crop": o.crop.as_ref().map(|c| images.add(c)),
                })
            })
            .collect();
        ctx.push(json!({ "image": images.add(&s.image), "objects": objects }));
        g.push(SnapshotGrounding {
            image: s.image.id,
            objects: s
                .objects
                .iter()
                .map(|o| ObjectGrounding {
                    category: o.category.clone(),
                    instance: o.instance,
                    crop: o.crop.as_ref().map(|c| c.id),
                })
                .collect(),
        });
    }
    (Value::Array(ctx), g)
}

fn frontiers_ctx(fs: &[FrontierView], images: &mut ImageTable) -> (Value, Vec<FrontierGrounding>) {
    let ctx: Vec<Value> = fs
        .iter()
        .map(|f| {
            json!({
                "image": f.image.as_ref().map(|i| images.add(i)),
                "description": f.description,
                "score": f.score,
            })
        })
        .collect();
    let g = fs
        .iter()
        .map(|f| FrontierGrounding {
            image: f.image.as_ref().map(|i| i.id),
            score: f.score,
        })
        .collect();
    (Value::Array(ctx), g)
}

impl Prompt for DecisionGoatPrompt {
    fn kind(&self) -> CallKind {
        CallKind::DecisionGoat
    }
    fn build(&self, images: &mut ImageTable) -> (Value, Grounding) {
        let goal = self.goal.context(images);
        let forward = self.forward.as_ref().map(|i| images.add(i));
        let (snaps, sg) = snapshots_ctx(&self.snapshots, images);
        let (fronts, fg) = frontiers_ctx(&self.frontiers, images);
        let ctx = json!({
            "goal": goal, "forward": forward, "snapshots": snaps, "frontiers": fronts,
            "scored": self.frontiers.iter().any(|f| f.score.is_some()),
            "note": self.note.clone().unwrap_or_default(),
        });
        let g = Grounding {
            goal: Some(self.goal.grounding()),
            snapshots: sg,
            frontiers: fg,
            ..Grounding::default()
        };
        (ctx, g)
    }
}

impl Prompt for DecisionEqaPrompt {
    fn kind(&self) -> CallKind {
        CallKind::DecisionEqa
    }
    fn build(&self, images: &mut ImageTable) -> (Value, Grounding) {
        let forward = self.forward.as_ref().map(|i| images.add(i));
        let (snaps, sg) = snapshots_ctx(&self.snapshots, images);
        let (fronts, fg) = frontiers_ctx(&self.frontiers, images);
        let ctx = json!({
            "question": self.question, "forward": forward, "snapshots": snaps,
            "frontiers": fronts, "note": self.note.clone().unwrap_or_default(),
            "scored": self.frontiers.iter().any(|f| f.score.is_some()),
        });
        let g = Grounding {
            snapshots: sg,
            frontiers: fg,
            question: Some(QuestionGrounding {
                question: self.question.clone(),
                answer: self.answer.clone(),
                instances: self.answer_instances.clone(),
            }),
            ..Grounding::default()
        };
        (ctx, g)
    }
}
