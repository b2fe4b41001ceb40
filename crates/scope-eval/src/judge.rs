//! The A-EQA answer judge (METHOD.md §10): each answer is marked 1–5 against the reference
//! answer (and the extra answers) by a VLM call through the gateway — the surrogate judge by
//! default, a real model when `[vlm]` points at one — with the judge's sampling (temperature
//! 0.2, seed 1234). A mark that cannot be parsed is re-asked; a call that fails for good leaves
//! the question unmarked (counted, never a crash).
//!
//! The agent's answers ([`judge_answers`]) and the blind answers of unanswered questions
//! ([`judge_blind_answers`]) go through the same [`judge_answer`], so both are marked alike.

use scope_runtime::record::SubtaskRecord;
use scope_runtime::spec::GoalKindTag;
use scope_vlm::Gateway;
use scope_vlm::Sampling;
use scope_vlm::parse::parse_judge;
use scope_vlm::prompt::{JudgePrompt, PromptSet};

/// Marks one answer to `question` against `reference`; `None` when the judge's prompt cannot
/// be rendered or its call fails for good (logged as a warning).
pub async fn judge_answer(
    gateway: &Gateway,
    prompts: &PromptSet,
    sampling: &Sampling,
    question: &str,
    reference: &str,
    candidate: &str,
    max_asks: u32,
) -> Option<u8> {
    let p = JudgePrompt {
        question: question.to_owned(),
        reference: reference.to_owned(),
        extra_answers: Vec::new(),
        candidate: candidate.to_owned(),
    };
    match prompts.request(&p, sampling.clone()) {
        Ok(req) => match gateway.call_parsed(req, max_asks, parse_judge).await {
            Ok(parsed) => Some(parsed.value),
            Err(e) => {
                tracing::warn!(question, error = %e, "judge call failed; answer left unmarked");
                None
            }
        },
        Err(e) => {
            tracing::warn!(error = %e, "judge prompt cannot be rendered");
            None
        }
    }
}

/// Marks every answered A-EQA question of `subtasks` (index into `subtasks`, mark); questions
/// without an answer, and those whose judge call failed, get `None`.
pub async fn judge_answers(
    gateway: &Gateway,
    prompts: &PromptSet,
    sampling: &Sampling,
    subtasks: &[SubtaskRecord],
    max_asks: u32,
) -> Vec<Option<u8>> {
    let answers: Vec<Option<&str>> = subtasks.iter().map(|s| s.answer.as_deref()).collect();
    judge_each(gateway, prompts, sampling, subtasks, &answers, max_asks).await
}

/// Marks the blind answers of `subtasks` (`blind[i]` answers `subtasks[i]`, as
/// [`crate::blind::blind_answers`] returns them) exactly as [`judge_answers`] marks the agent's;
/// rows without a blind answer or a reference, and failed judge calls, get `None`.
pub async fn judge_blind_answers(
    gateway: &Gateway,
    prompts: &PromptSet,
    sampling: &Sampling,
    subtasks: &[SubtaskRecord],
    blind: &[Option<String>],
    max_asks: u32,
) -> Vec<Option<u8>> {
    let answers: Vec<Option<&str>> = (0..subtasks.len())
        .map(|i| blind.get(i).and_then(|b| b.as_deref()))
        .collect();
    judge_each(gateway, prompts, sampling, subtasks, &answers, max_asks).await
}

/// Marks `answers[i]` for `subtasks[i]` when it is an A-EQA question with a reference.
async fn judge_each(
    gateway: &Gateway,
    prompts: &PromptSet,
    sampling: &Sampling,
    subtasks: &[SubtaskRecord],
    answers: &[Option<&str>],
    max_asks: u32,
) -> Vec<Option<u8>> {
    let mut out = Vec::with_capacity(subtasks.len());
    for (s, answer) in subtasks.iter().zip(answers) {
        let mark = match (&s.goal_type, answer, &s.reference_answer) {
            (GoalKindTag::Question, Some(answer), Some(reference)) => {
                judge_answer(
                    gateway, prompts, sampling, &s.goal, reference, answer, max_asks,
                )
                .await
            }
            _ => None,
        };
        out.push(mark);
    }
    out
}
