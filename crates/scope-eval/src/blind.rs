//! Blind answers (METHOD.md §10: "unanswered questions fall back to a blind answer's score"):
//! each A-EQA question the agent left unanswered (`SubtaskRecord::answer` is `None`) is asked of
//! the VLM with the question alone — no images, no reference answer ([`BlindAnswerPrompt`],
//! `prompts/blind-answer.j2`) — through the gateway, so retries, the breaker, the cassette and
//! the accounting treat it like every other call. The answer is then marked by the judge like
//! an agent's ([`crate::judge::judge_blind_answers`]).
//!
//! A blind call that fails for good, or whose answer cannot be parsed after the re-asks, leaves
//! the question without a blind answer: it scores 0 and is counted in
//! [`crate::metrics::LlmMatch::unscored`], never an error of the evaluation.

use scope_runtime::record::SubtaskRecord;
use scope_runtime::spec::GoalKindTag;
use scope_vlm::Gateway;
use scope_vlm::Sampling;
use scope_vlm::parse::parse_blind_answer;
use scope_vlm::prompt::{BlindAnswerPrompt, PromptSet};

/// Whether a subtask is an A-EQA question the agent left unanswered (the rows that need a
/// blind answer).
pub fn is_unanswered_question(s: &SubtaskRecord) -> bool {
    s.goal_type == GoalKindTag::Question && s.answer.is_none()
}

/// Asks one blind question; `None` when the prompt cannot be rendered or the call fails for
/// good (logged as a warning).
pub async fn blind_answer(
    gateway: &Gateway,
    prompts: &PromptSet,
    sampling: &Sampling,
    question: &str,
    max_asks: u32,
) -> Option<String> {
    let p = BlindAnswerPrompt {
        question: question.to_owned(),
    };
    match prompts.request(&p, sampling.clone()) {
        Ok(req) => match gateway.call_parsed(req, max_asks, parse_blind_answer).await {
            Ok(parsed) => Some(parsed.value),
            Err(e) => {
                tracing::warn!(question, error = %e, "blind-answer call failed; question left without a fallback");
                None
            }
        },
        Err(e) => {
            tracing::warn!(error = %e, "blind-answer prompt cannot be rendered");
            None
        }
    }
}

/// The blind answer of every unanswered A-EQA question of `subtasks`, aligned with `subtasks`:
/// answered questions, GOAT subtasks and failed blind calls get `None`.
pub async fn blind_answers(
    gateway: &Gateway,
    prompts: &PromptSet,
    sampling: &Sampling,
    subtasks: &[SubtaskRecord],
    max_asks: u32,
) -> Vec<Option<String>> {
    let mut out = Vec::with_capacity(subtasks.len());
    for s in subtasks {
        out.push(if is_unanswered_question(s) {
            blind_answer(gateway, prompts, sampling, &s.goal, max_asks).await
        } else {
            None
        });
    }
    out
}
