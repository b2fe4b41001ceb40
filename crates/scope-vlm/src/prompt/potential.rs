//! Potential and class-prefilter prompts ([`PotentialPrompt`], [`PrefilterPrompt`]).

use super::{Goal, ImageTable, Prompt};
use crate::request::{CallKind, FrontierGrounding, Grounding, Image, QuestionGrounding};
use serde_json::{Value, json};
use std::sync::Arc;

/// A potential call: the goal and one frontier's snapshot (METHOD.md §6).
#[derive(Clone, Debug)]
pub struct PotentialPrompt {
    /// The goal.
    pub goal: Goal,
    /// The frontier snapshot.
    pub frontier: Arc<Image>,
}

/// A class-prefilter call (METHOD.md §8).
#[derive(Clone, Debug)]
pub struct PrefilterPrompt {
    /// The goal.
    pub goal: Goal,
    /// Seen classes.
    pub classes: Vec<String>,
    /// How many to keep (10).
    pub top_k: u32,
}

impl Prompt for PotentialPrompt {
    fn kind(&self) -> CallKind {
        CallKind::Potential
    }
    fn build(&self, images: &mut ImageTable) -> (Value, Grounding) {
        let ctx =
            json!({ "goal": self.goal.context(images), "frontier": images.add(&self.frontier) });
        let g = Grounding {
            goal: Some(self.goal.grounding()),
            frontiers: vec![FrontierGrounding {
                image: Some(self.frontier.id),
                score: None,
            }],
            ..Grounding::default()
        };
        (ctx, g)
    }
}

impl Prompt for PrefilterPrompt {
    fn kind(&self) -> CallKind {
        CallKind::Prefilter
    }
    fn build(&self, images: &mut ImageTable) -> (Value, Grounding) {
        let ctx = json!({
            "goal": self.goal.context(images),
            "classes": self.classes,
            "top_k": self.top_k,
        });
        let g = Grounding {
            goal: Some(self.goal.grounding()),
            classes: self.classes.clone(),
            top_k: self.top_k,
            // A-EQA: what the question asks about is what the classes are ranked for.
            question: self.goal.question.as_ref().map(|q| QuestionGrounding {
                question: q.clone(),
                answer: None,
                instances: Vec::new(),
            }),
            ..Grounding::default()
        };
        (ctx, g)
    }
}
