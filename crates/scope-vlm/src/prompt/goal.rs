//! The goal of a GOAT subtask ([`Goal`]): its template context and its grounding.

use super::ImageTable;
use crate::request::{GoalGrounding, GoalKind, Image};
use scope_core::InstanceId;
use serde_json::{Value, json};
use std::sync::Arc;

/// The goal of a GOAT subtask.
#[derive(Clone, Debug)]
pub struct Goal {
    /// Goal type.
    pub kind: GoalKind,
    /// Goal category (shown for object goals; grounding for all).
    pub category: String,
    /// The language description (description goals).
    pub description: Option<String>,
    /// The goal picture (image goals).
    pub image: Option<Arc<Image>>,
    /// The goal instance (description and image goals; grounding only).
    pub instance: Option<InstanceId>,
    /// A-EQA: the question whose answer is sought; templates word the goal as this question
    /// when it is set (potential calls of the A-EQA form of SCOPE).
    pub question: Option<String>,
}

impl Goal {
    /// An object goal: any instance of `category`.
    pub fn object(category: impl Into<String>) -> Self {
        Self {
            kind: GoalKind::Object,
            category: category.into(),
            description: None,
            image: None,
            instance: None,
            question: None,
        }
    }

    /// An A-EQA goal: whatever answers `question`.
    pub fn question(question: impl Into<String>) -> Self {
        Self {
            question: Some(question.into()),
            ..Self::object("answer")
        }
    }

    pub(super) fn context(&self, images: &mut ImageTable) -> Value {
        json!({
            "kind": match self.kind {
                GoalKind::Object => "object",
                GoalKind::Description => "description",
                GoalKind::Image => "image",
            },
            "category": self.category.replace('_', " "),
            "description": self.description.clone().unwrap_or_default(),
            "image": self.image.as_ref().map(|i| images.add(i)),
            "question": self.question.clone(),
        })
    }

    pub(super) fn grounding(&self) -> GoalGrounding {
        GoalGrounding {
            kind: self.kind,
            category: self.category.clone(),
            instance: self.instance,
        }
    }
}
