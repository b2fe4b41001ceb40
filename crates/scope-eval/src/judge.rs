//! The A-EQA answer judge (METHOD.md §10): each answer is marked 1–5 against the reference
//! answer (and the extra answers) by a VLM call through the gateway — the surrogate judge by
//! default, a real model when `[vlm]` points at one — with the judge's sampling (temperature
//! 0.2, seed 1234). A mark that cannot be parsed is re-asked; a call that fails for good leaves
//! the question unmarked (counted, never a crash).

use scope_runtime::record::SubtaskRecord;
use scope_runtime::spec::GoalKindTag;
use scope_vlm::Gateway;
use scope_vlm::Sampling;
use scope_vlm::parse::parse_judge;
use scope_vlm::prompt::{JudgePrompt, PromptSet};

/// Marks every answered A-EQA question of `subtasks` (index into `subtasks`, mark); questions
/// without an answer, and those whose judge call failed, get `None`.
pub async fn judge_answers(
    gateway: &Gateway,
    prompts: &PromptSet,
    sampling: &Sampling,
    subtasks: &[SubtaskRecord],
    max_asks: u32,
) -> Vec<Option<u8>> {
    let mut out = Vec::with_capacity(subtasks.len());
    for s in subtasks {
        let mark = match (&s.goal_type, &s.answer, &s.reference_answer) {
            (GoalKindTag::Question, Some(answer), Some(reference)) => {
                let p = JudgePrompt {
                    question: s.goal.clone(),
                    reference: reference.clone(),
                    extra_answers: Vec::new(),
                    candidate: answer.clone(),
                };
                match prompts.request(&p, sampling.clone()) {
                    Ok(req) => match gateway.call_parsed(req, max_asks, parse_judge).await {
                        Ok(parsed) => Some(parsed.value),
                        Err(e) => {
                            tracing::warn!(question = %s.goal, error = %e, "judge call failed; question left unmarked");
                            None
                        }
                    },
                    Err(e) => {
                        tracing::warn!(error = %e, "judge prompt cannot be rendered");
                        None
                    }
                }
            }
            _ => None,
        };
        out.push(mark);
    }
    out
}
