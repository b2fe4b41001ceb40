//! The evaluation of a run's episodes as one library call: the metrics `scope eval` writes to
//! `metrics.json` and `scope compare` tabulates.
//!
//! - GOAT: SR, SPL and success-by-snapshot ([`crate::metrics::goat_metrics`]), and the ECE of
//!   the final choices when there are GOAT subtasks ([`crate::metrics::goat_calibration`]).
//! - A-EQA: the judge's mark of every answer ([`crate::judge`]), a blind answer for every
//!   question the agent left unanswered ([`crate::blind`]) marked by the same judge, and
//!   LLM-Match / LLM-SPL over both ([`crate::metrics::llm_match`]), and the ECE of the answers
//!   (confidence against the judge's mark, [`crate::metrics::eqa_calibration`]).
//!
//! [`evaluate`] is `async` and takes the gateway and prompts from its caller: it never builds a
//! runtime, so a daemon calls it from inside its own tokio runtime and the CLI wraps it in a
//! current-thread one. Records without A-EQA questions need no VLM at all
//! ([`evaluate_offline`], [`needs_vlm`]). A failed judge or blind call is counted in the result,
//! never an error; only a malformed record (a confidence or mark outside its range) is.

use crate::blind::blind_answers;
use crate::judge::{judge_answers, judge_blind_answers};
use crate::metrics::{
    Calibration, GoatMetrics, JudgedQuestion, LlmMatch, MetricsError, eqa_calibration,
    goat_calibration, goat_metrics, llm_match,
};
use scope_core::ScopeConfig;
use scope_runtime::record::{EpisodeRecord, SubtaskRecord};
use scope_runtime::spec::GoalKindTag;
use scope_vlm::prompt::PromptSet;
use scope_vlm::{Gateway, Sampling};
use serde::{Deserialize, Serialize};

/// Why an evaluation could not be computed.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The ECE of the final choices or answers failed (a recorded confidence outside [0, 100],
    /// a judge mark outside 1..=5, or zero bins).
    #[error("ECE of the final choices: {0}")]
    Calibration(MetricsError),
    /// LLM-Match failed (a judge mark outside 1..=5).
    #[error("LLM-Match: {0}")]
    LlmMatch(MetricsError),
    /// [`evaluate_offline`] was given A-EQA questions, which only [`evaluate`] can score.
    #[error("{questions} A-EQA question(s) need the judge; evaluate them with a VLM gateway")]
    NeedsVlm {
        /// Questions among the records.
        questions: usize,
    },
}

/// The evaluation metrics of a set of episodes (the JSON of `metrics.json`).
///
/// The per-question vectors (`marks`, `blind_answers`, `blind_marks`) follow the A-EQA
/// questions in record order (episodes in the given order, subtasks in theirs).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    /// SR, SPL and success-by-snapshot over the GOAT subtasks.
    pub goat: GoatMetrics,
    /// ECE of the final choices; `None` without GOAT subtasks.
    pub calibration: Option<Calibration>,
    /// LLM-Match and LLM-SPL (with the blind fallbacks counted); `None` without questions.
    pub llm_match: Option<LlmMatch>,
    /// ECE of the A-EQA final answers (confidence against the judge's mark as (s − 1)/4;
    /// unanswered and unmarked questions skipped); `None` without questions.
    #[serde(default)]
    pub eqa_calibration: Option<Calibration>,
    /// The judge's mark of each question's answer; `None` when unanswered or the judge failed.
    pub marks: Vec<Option<u8>>,
    /// Answered questions the judge could not mark (scored 0).
    pub unmarked: usize,
    /// The blind answer of each unanswered question; `None` for answered questions and failed
    /// blind calls.
    #[serde(default)]
    pub blind_answers: Vec<Option<String>>,
    /// The judge's mark of each blind answer (the score of an unanswered question).
    #[serde(default)]
    pub blind_marks: Vec<Option<u8>>,
    /// Unanswered questions whose blind call failed (scored 0).
    #[serde(default)]
    pub blind_failed: usize,
    /// Unanswered questions with a blind answer the judge could not mark (scored 0).
    #[serde(default)]
    pub blind_unmarked: usize,
}

fn is_question(s: &SubtaskRecord) -> bool {
    s.goal_type == GoalKindTag::Question
}

/// Whether scoring `episodes` needs the VLM (they hold A-EQA questions).
pub fn needs_vlm(episodes: &[EpisodeRecord]) -> bool {
    episodes.iter().flat_map(|e| &e.subtasks).any(is_question)
}

/// The metrics that need no VLM: GOAT rates and, with GOAT subtasks, the ECE.
fn navigation(cfg: &ScopeConfig, subs: &[SubtaskRecord]) -> Result<Evaluation, EvalError> {
    let calibration = if subs.iter().any(|s| !is_question(s)) {
        Some(goat_calibration(subs, cfg.eval.success_bins).map_err(EvalError::Calibration)?)
    } else {
        None
    };
    Ok(Evaluation {
        goat: goat_metrics(subs),
        calibration,
        ..Evaluation::default()
    })
}

/// Every subtask of `episodes`, in episode order.
fn subtasks_of(episodes: &[EpisodeRecord]) -> Vec<SubtaskRecord> {
    episodes
        .iter()
        .flat_map(|e| e.subtasks.iter().cloned())
        .collect()
}

/// The evaluation of records without A-EQA questions (no VLM call is made).
///
/// # Errors
/// [`EvalError::NeedsVlm`] when the records hold questions; [`EvalError::Calibration`] for a
/// malformed confidence.
pub fn evaluate_offline(
    cfg: &ScopeConfig,
    episodes: &[EpisodeRecord],
) -> Result<Evaluation, EvalError> {
    let subs = subtasks_of(episodes);
    let questions = subs.iter().filter(|s| is_question(s)).count();
    if questions > 0 {
        return Err(EvalError::NeedsVlm { questions });
    }
    navigation(cfg, &subs)
}

/// The evaluation of `episodes`: GOAT metrics and ECE, and for A-EQA questions the judge's
/// marks, blind answers (asked with `Sampling::blind`) and their marks for the unanswered ones,
/// and LLM-Match / LLM-SPL. Judge and blind calls go through `gateway` (`cfg.eval.judge_max_asks`
/// asks each, judge sampling from `cfg.vlm`); one that fails for good is counted
/// (`unmarked`, `blind_failed`, `blind_unmarked`) and its question scores 0.
///
/// Runs on the caller's runtime (it builds none).
///
/// # Errors
/// [`EvalError::Calibration`] or [`EvalError::LlmMatch`] for a malformed record.
pub async fn evaluate(
    cfg: &ScopeConfig,
    gateway: &Gateway,
    prompts: &PromptSet,
    episodes: &[EpisodeRecord],
) -> Result<Evaluation, EvalError> {
    let subs = subtasks_of(episodes);
    let mut out = navigation(cfg, &subs)?;
    let questions: Vec<SubtaskRecord> = subs.into_iter().filter(is_question).collect();
    if questions.is_empty() {
        return Ok(out);
    }
    let judge = Sampling::judge(&cfg.vlm).with_model(&cfg.eval.judge.model);
    let asks = cfg.eval.judge_max_asks;
    let marks = judge_answers(gateway, prompts, &judge, &questions, asks).await;
    let blind = Sampling::blind(&cfg.vlm);
    let blind = blind_answers(gateway, prompts, &blind, &questions, asks).await;
    let blind_marks = judge_blind_answers(gateway, prompts, &judge, &questions, &blind, asks).await;
    let judged: Vec<JudgedQuestion> = questions
        .iter()
        .zip(marks.iter().zip(&blind_marks))
        .map(|(q, (m, b))| JudgedQuestion::from_record(q, *m, *b))
        .collect();
    out.llm_match = Some(llm_match(&judged).map_err(EvalError::LlmMatch)?);
    out.eqa_calibration = Some(
        eqa_calibration(&questions, &marks, cfg.eval.success_bins)
            .map_err(EvalError::Calibration)?,
    );
    out.unmarked = questions
        .iter()
        .zip(&marks)
        .filter(|(q, m)| q.answer.is_some() && m.is_none())
        .count();
    out.blind_failed = questions
        .iter()
        .zip(&blind)
        .filter(|(q, b)| q.answer.is_none() && b.is_none())
        .count();
    out.blind_unmarked = blind
        .iter()
        .zip(&blind_marks)
        .filter(|(b, m)| b.is_some() && m.is_none())
        .count();
    out.marks = marks;
    out.blind_answers = blind;
    out.blind_marks = blind_marks;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::tests::rec;
    use scope_core::config::NoiseProfileKind;
    use scope_runtime::record::{EpisodeStatus, SubtaskEnd};
    use scope_runtime::spec::Benchmark;
    use scope_vlm::backend::{BackendError, BoxFuture, VlmBackend};
    use scope_vlm::surrogate::Surrogate;
    use scope_vlm::{CallKind, VlmRequest, VlmResponse};
    use std::sync::Arc;

    fn cfg() -> ScopeConfig {
        let mut cfg = ScopeConfig::default();
        cfg.vlm.surrogate.profile = NoiseProfileKind::Oracle;
        cfg.vlm.surrogate.time_scale = 0.0;
        cfg
    }

    fn question(q: &str, answer: Option<&str>, reference: &str) -> SubtaskRecord {
        let mut r = rec(GoalKindTag::Question, None, None, None);
        r.goal = q.into();
        r.answer = answer.map(str::to_owned);
        r.reference_answer = Some(reference.into());
        r.end = if answer.is_some() {
            SubtaskEnd::Answered
        } else {
            SubtaskEnd::Budget
        };
        r.chosen_correct = None;
        r.final_confidence = answer.map(|_| 70.0);
        r
    }

    fn episode(subtasks: Vec<SubtaskRecord>) -> EpisodeRecord {
        EpisodeRecord {
            index: 0,
            id: "ep-0".into(),
            scene: "house-0".into(),
            benchmark: Benchmark::Aeqa,
            status: EpisodeStatus::Finished,
            subtasks,
            steps: 10,
            wall_s: 1.0,
            map_bytes: 0,
            exchanges: Vec::new(),
            views: Vec::new(),
            images: Vec::new(),
        }
    }

    /// Answered, unanswered with a blind answer commonsense gets right, unanswered with one it
    /// cannot get right.
    fn aeqa() -> Vec<EpisodeRecord> {
        vec![episode(vec![
            question("What colour is the bed?", Some("Blue"), "Blue"),
            question("Where is the bed?", None, "In the bedroom"),
            question(
                "What colour is the sofa in the living room?",
                None,
                "Turquoise",
            ),
        ])]
    }

    #[tokio::test]
    async fn unanswered_questions_are_scored_by_their_blind_mark() {
        let cfg = cfg();
        let gateway = Gateway::from_config(&cfg.vlm).unwrap();
        let prompts = PromptSet::from_config(&cfg.vlm).unwrap();
        let eps = aeqa();
        assert!(needs_vlm(&eps));
        let fut = evaluate(&cfg, &gateway, &prompts, &eps);
        fn is_send<T: Send>(_: &T) {}
        is_send(&fut); // a daemon may spawn it on its runtime
        let ev = fut.await.unwrap();
        assert_eq!(ev.marks, vec![Some(5), None, None]);
        assert_eq!(ev.blind_answers[0], None);
        assert_eq!(ev.blind_answers[1].as_deref(), Some("In the bedroom"));
        let colour = ev.blind_answers[2].clone().unwrap();
        assert!(!colour.to_lowercase().contains("turquoise"), "{colour}");
        assert_eq!(ev.blind_marks, vec![None, Some(5), Some(1)]);
        let m = ev.llm_match.clone().unwrap();
        assert_eq!(
            (m.questions, m.answered, m.blind_fallbacks, m.unscored),
            (3, 1, 2, 0)
        );
        assert!((m.llm_match - 200.0 / 3.0).abs() < 1e-9, "{}", m.llm_match);
        assert_eq!((ev.unmarked, ev.blind_failed, ev.blind_unmarked), (0, 0, 0));
        assert_eq!(ev.calibration, None);
        // The answered question (confidence 70, mark 5: correctness 1) is the one binned.
        let cal = ev.eqa_calibration.clone().unwrap();
        assert_eq!((cal.n, cal.skipped), (1, 2));
        assert!((cal.ece - 30.0).abs() < 1e-9, "{}", cal.ece);
        // Blind calls went through the gateway and were accounted under their own kind.
        let stats = gateway.stats();
        assert_eq!(stats.per_kind[&CallKind::BlindAnswer].calls, 2);
        assert_eq!(stats.per_kind[&CallKind::AnswerJudge].calls, 3);
        // The same records evaluate the same way again (deterministic surrogate).
        let again = evaluate(
            &cfg,
            &Gateway::from_config(&cfg.vlm).unwrap(),
            &prompts,
            &eps,
        )
        .await
        .unwrap();
        assert_eq!(again, ev);
        // metrics.json keeps today's fields and adds the blind ones.
        let json = serde_json::to_value(&ev).unwrap();
        for key in [
            "goat",
            "calibration",
            "llm_match",
            "marks",
            "unmarked",
            "blind_answers",
            "blind_marks",
            "blind_failed",
            "blind_unmarked",
        ] {
            assert!(json.get(key).is_some(), "{key} missing in {json}");
        }
        let back: Evaluation = serde_json::from_value(json).unwrap();
        assert_eq!(back, ev);
    }

    /// The surrogate, except that every blind-answer call is refused.
    #[derive(Debug)]
    struct NoBlind(Surrogate);

    impl VlmBackend for NoBlind {
        fn model(&self) -> &str {
            self.0.model()
        }
        fn call<'a>(
            &'a self,
            req: &'a VlmRequest,
        ) -> BoxFuture<'a, Result<VlmResponse, BackendError>> {
            if req.kind == CallKind::BlindAnswer {
                Box::pin(async {
                    Err(BackendError::BadRequest {
                        status: 400,
                        snippet: "no blind answers here".into(),
                        url: "test://no-blind".into(),
                    })
                })
            } else {
                self.0.call(req)
            }
        }
    }

    #[tokio::test]
    async fn a_failed_blind_call_scores_zero_and_is_counted_not_an_error() {
        let cfg = cfg();
        let backend = Arc::new(NoBlind(Surrogate::new(&cfg.vlm.surrogate)));
        let gateway = Gateway::new(backend, &cfg.vlm).unwrap();
        let prompts = PromptSet::embedded().unwrap();
        let ev = evaluate(&cfg, &gateway, &prompts, &aeqa()).await.unwrap();
        assert_eq!(ev.marks, vec![Some(5), None, None]);
        assert_eq!(ev.blind_answers, vec![None, None, None]);
        assert_eq!(ev.blind_marks, vec![None, None, None]);
        assert_eq!((ev.blind_failed, ev.blind_unmarked), (2, 0));
        let m = ev.llm_match.unwrap();
        assert_eq!((m.answered, m.blind_fallbacks, m.unscored), (1, 0, 2));
        assert!((m.llm_match - 100.0 / 3.0).abs() < 1e-9);
        assert_eq!(gateway.stats().per_kind[&CallKind::BlindAnswer].failed, 2);
    }

    #[tokio::test]
    async fn goat_records_need_no_vlm_and_evaluate_alike_offline() {
        let cfg = cfg();
        let mut ep = episode(vec![
            rec(GoalKindTag::Object, Some(true), Some(0.5), Some(3)),
            rec(GoalKindTag::Image, Some(false), Some(0.0), Some(4)),
        ]);
        ep.benchmark = Benchmark::Goat;
        let eps = vec![ep];
        assert!(!needs_vlm(&eps));
        let off = evaluate_offline(&cfg, &eps).unwrap();
        let gateway = Gateway::from_config(&cfg.vlm).unwrap();
        let prompts = PromptSet::embedded().unwrap();
        let on = evaluate(&cfg, &gateway, &prompts, &eps).await.unwrap();
        assert_eq!(off, on);
        assert_eq!(off.calibration.as_ref().map(|c| c.n), Some(2));
        assert_eq!(off.llm_match, None);
        assert_eq!(gateway.stats().calls, 0);
        assert!(matches!(
            evaluate_offline(&cfg, &aeqa()),
            Err(EvalError::NeedsVlm { questions: 3 })
        ));
    }
}
