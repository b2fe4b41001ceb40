//! Validate, answer-judge and blind-answer prompts ([`ValidatePrompt`] with its [`EqaClaim`],
//! [`JudgePrompt`], [`BlindAnswerPrompt`]).

use super::{Goal, ImageTable, Prompt};
use crate::request::{CallKind, ChosenGrounding, Grounding, Image, QuestionGrounding};
use scope_core::InstanceId;
use serde_json::{Value, json};
use std::sync::Arc;

/// A validate call (METHOD.md §9).
#[derive(Clone, Debug)]
pub struct ValidatePrompt {
    /// The goal.
    pub goal: Goal,
    /// The chosen snapshot.
    pub snapshot: Arc<Image>,
    /// The chosen object's class.
    pub category: String,
    /// The chosen object's instance (grounding only).
    pub instance: Option<InstanceId>,
    /// A-EQA: the question and the proposed answer the snapshot must support; `None` for GOAT.
    pub eqa: Option<EqaClaim>,
}

/// The claim an A-EQA validate call checks: that the chosen snapshot supports `answer` to
/// `question`.
#[derive(Clone, Debug)]
pub struct EqaClaim {
    /// The question.
    pub question: String,
    /// The answer the policy proposed.
    pub answer: String,
    /// The reference answer (surrogate grounding only).
    pub reference: Option<String>,
    /// Instances whose sight answers the question (surrogate grounding only).
    pub answer_instances: Vec<InstanceId>,
}

/// An answer-judge call (METHOD.md §10).
#[derive(Clone, Debug)]
pub struct JudgePrompt {
    /// The question.
    pub question: String,
    /// The reference answer.
    pub reference: String,
    /// Extra acceptable answers.
    pub extra_answers: Vec<String>,
    /// The answer to mark.
    pub candidate: String,
}

/// A blind-answer call (METHOD.md §10): the question alone, with no images, for an A-EQA
/// question the agent left unanswered. It carries no reference answer, so not even a surrogate
/// can ground its answer.
#[derive(Clone, Debug)]
pub struct BlindAnswerPrompt {
    /// The question.
    pub question: String,
}

impl Prompt for ValidatePrompt {
    fn kind(&self) -> CallKind {
        CallKind::Validate
    }
    fn build(&self, images: &mut ImageTable) -> (Value, Grounding) {
        let ctx = json!({
            "goal": self.goal.context(images),
            "snapshot": images.add(&self.snapshot),
            "category": self.category.replace('_', " "),
            "eqa": self.eqa.as_ref().map(|c| json!({"question": c.question, "answer": c.answer})),
        });
        let g = Grounding {
            goal: Some(self.goal.grounding()),
            chosen: Some(ChosenGrounding {
                snapshot_image: self.snapshot.id,
                category: self.category.clone(),
                instance: self.instance,
            }),
            question: self.eqa.as_ref().map(|c| QuestionGrounding {
                question: c.question.clone(),
                answer: c.reference.clone(),
                instances: c.answer_instances.clone(),
            }),
            candidate: self.eqa.as_ref().map(|c| c.answer.clone()),
            ..Grounding::default()
        };
        (ctx, g)
    }
}

impl Prompt for JudgePrompt {
    fn kind(&self) -> CallKind {
        CallKind::AnswerJudge
    }
    fn build(&self, _images: &mut ImageTable) -> (Value, Grounding) {
        let ctx = json!({
            "question": self.question, "reference": self.reference,
            "extra_answers": self.extra_answers, "candidate": self.candidate,
        });
        let mut refs = vec![self.reference.clone()];
        refs.extend(self.extra_answers.iter().cloned());
        let g = Grounding {
            question: Some(QuestionGrounding {
                question: self.question.clone(),
                answer: Some(self.reference.clone()),
                instances: Vec::new(),
            }),
            references: refs,
            candidate: Some(self.candidate.clone()),
            ..Grounding::default()
        };
        (ctx, g)
    }
}

impl Prompt for BlindAnswerPrompt {
    fn kind(&self) -> CallKind {
        CallKind::BlindAnswer
    }
    fn build(&self, _images: &mut ImageTable) -> (Value, Grounding) {
        let ctx = json!({ "question": self.question });
        let g = Grounding {
            question: Some(QuestionGrounding {
                question: self.question.clone(),
                answer: None,
                instances: Vec::new(),
            }),
            ..Grounding::default()
        };
        (ctx, g)
    }
}
