//! The metrics of METHOD.md §10 over recorded subtasks and episodes.
//!
//! - GOAT: SR and SPL (percent) overall and per goal type, unreachable goals excluded and
//!   counted ([`goat_metrics`]); success-by-snapshot, the share of successes that ended on a
//!   chosen memory object.
//! - A-EQA: LLM-Match, the judge's 1–5 mark mapped to 100·(s−1)/4 ([`llm_match_score`]) and
//!   averaged, and LLM-SPL, each score times d_gt / max(d_gt, path) ([`llm_match`]).
//! - Calibration: expected calibration error over final choices with its reliability table
//!   ([`ece`], [`goat_calibration`]).
//! - VLM calls, tokens and cost per episode ([`vlm_per_episode`], [`vlm_summary`]).
//!
//! Nothing here returns NaN: an empty group scores 0 and says how many rows it held.

use scope_runtime::record::{EpisodeRecord, SubtaskRecord, VlmUsage};
use scope_runtime::spec::GoalKindTag;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Errors of the metrics: inputs outside their documented domain.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MetricsError {
    /// A judge mark outside 1..=5.
    #[error("LLM-Match mark {0} is outside 1..=5")]
    BadMark(u8),
    /// A graded correctness that is not a finite number in [0, 1].
    #[error("correctness {value} at index {index} is not in [0, 1]")]
    BadCorrectness {
        /// Index of the value.
        index: usize,
        /// The value.
        value: f64,
    },
    /// A confidence that is not a finite number in [0, 100].
    #[error("confidence {value} at index {index} is not in [0, 100]")]
    BadConfidence {
        /// Index of the value.
        index: usize,
        /// The value (percent).
        value: f64,
    },
    /// Confidences and correctness flags of different lengths.
    #[error("{confidences} confidences but {correct} correctness flags")]
    LengthMismatch {
        /// Confidences given.
        confidences: usize,
        /// Flags given.
        correct: usize,
    },
    /// Zero calibration bins.
    #[error("the number of calibration bins must be at least 1")]
    NoBins,
}

/// SR and SPL over a group of subtasks.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Rates {
    /// Subtasks in the group.
    pub subtasks: u32,
    /// Subtasks scored (goal reachable from the start).
    pub scored: u32,
    /// Subtasks excluded because the goal was unreachable (`success` is `None`).
    pub unreachable: u32,
    /// Successes among the scored.
    pub successes: u32,
    /// Success rate (percent of scored; 0 when nothing was scored).
    pub sr: f64,
    /// Mean SPL (percent of scored; 0 when nothing was scored).
    pub spl: f64,
}

impl Rates {
    fn add(&mut self, r: &SubtaskRecord) {
        self.subtasks += 1;
        match r.success {
            None => self.unreachable += 1,
            Some(ok) => {
                self.scored += 1;
                if ok {
                    self.successes += 1;
                }
                // A success without an SPL value cannot happen in a well-formed record; count
                // it as 0 rather than inventing an efficiency.
                let spl = if ok { r.spl.unwrap_or(0.0) } else { 0.0 };
                // SR/SPL are means of per-subtask values; keep the running sum in `spl`.
                self.spl += spl.clamp(0.0, 1.0);
            }
        }
    }

    fn finish(&mut self) {
        if self.scored == 0 {
            self.sr = 0.0;
            self.spl = 0.0;
        } else {
            let n = f64::from(self.scored);
            self.sr = 100.0 * f64::from(self.successes) / n;
            self.spl = 100.0 * self.spl / n;
        }
    }
}

/// Success-by-snapshot: how many successes ended on a chosen memory object.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SnapshotShare {
    /// Successes.
    pub successes: u32,
    /// Successes whose subtask ended with a chosen memory object.
    pub by_snapshot: u32,
    /// `by_snapshot / successes` in percent (0 without successes).
    pub percent: f64,
}

/// The GOAT metrics of a set of subtasks.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GoatMetrics {
    /// Over every GOAT subtask.
    pub overall: Rates,
    /// Per goal type (only types that occur).
    pub by_goal: BTreeMap<GoalKindTag, Rates>,
    /// Success-by-snapshot.
    pub success_by_snapshot: SnapshotShare,
}

/// SR, SPL and success-by-snapshot over the GOAT subtasks of `records` (A-EQA questions are
/// ignored).
pub fn goat_metrics(records: &[SubtaskRecord]) -> GoatMetrics {
    let mut m = GoatMetrics::default();
    for r in records
        .iter()
        .filter(|r| r.goal_type != GoalKindTag::Question)
    {
        m.overall.add(r);
        m.by_goal.entry(r.goal_type).or_default().add(r);
        if r.success == Some(true) {
            m.success_by_snapshot.successes += 1;
            if r.chosen_instance.is_some() {
                m.success_by_snapshot.by_snapshot += 1;
            }
        }
    }
    m.overall.finish();
    for rates in m.by_goal.values_mut() {
        rates.finish();
    }
    let s = &mut m.success_by_snapshot;
    s.percent = if s.successes == 0 {
        0.0
    } else {
        100.0 * f64::from(s.by_snapshot) / f64::from(s.successes)
    };
    m
}

/// The LLM-Match score of a judge mark: 100·(s−1)/4 (1 → 0, 5 → 100).
///
/// # Errors
/// [`MetricsError::BadMark`] for a mark outside 1..=5.
pub fn llm_match_score(mark: u8) -> Result<f64, MetricsError> {
    if (1..=5).contains(&mark) {
        Ok(100.0 * f64::from(mark - 1) / 4.0)
    } else {
        Err(MetricsError::BadMark(mark))
    }
}

/// One A-EQA question as the LLM-Match metrics see it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JudgedQuestion {
    /// The judge's mark (1–5) for the agent's answer; `None` when the agent gave no answer.
    pub mark: Option<u8>,
    /// The judge's mark for a blind answer to the same question (the fallback of an unanswered
    /// question); `None` when there is none.
    pub blind_mark: Option<u8>,
    /// Geodesic from the start to the answer's view point (metres); `None` when unknown.
    pub d_gt_m: Option<f32>,
    /// Path length the agent took (metres).
    pub path_m: f32,
}

impl JudgedQuestion {
    /// A question from its record and the judge's marks: `mark` is dropped when the record has
    /// no answer; d_gt and path come from the record.
    pub fn from_record(r: &SubtaskRecord, mark: Option<u8>, blind_mark: Option<u8>) -> Self {
        Self {
            mark: if r.answer.is_some() { mark } else { None },
            blind_mark,
            d_gt_m: r.d_gt_m,
            path_m: r.path_m,
        }
    }
}

/// LLM-Match and LLM-SPL over questions.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LlmMatch {
    /// Questions.
    pub questions: u32,
    /// Questions the agent answered (scored by their own mark).
    pub answered: u32,
    /// Unanswered questions scored by their blind answer's mark.
    pub blind_fallbacks: u32,
    /// Unanswered questions without a blind mark (scored 0).
    pub unscored: u32,
    /// Questions without d_gt whose LLM-SPL term is the score alone.
    pub without_d_gt: u32,
    /// Mean LLM-Match score (percent; 0 with no questions).
    pub llm_match: f64,
    /// Mean LLM-SPL (percent; 0 with no questions).
    pub llm_spl: f64,
}

/// d / max(d, path), with 0/0 (start on the answer, no motion) taken as 1.
fn efficiency(d_gt_m: f32, path_m: f32) -> f64 {
    let d = f64::from(d_gt_m.max(0.0));
    let denom = d.max(f64::from(path_m.max(0.0)));
    if denom <= 0.0 { 1.0 } else { d / denom }
}

/// LLM-Match (mean of [`llm_match_score`]) and LLM-SPL (mean of score · d_gt / max(d_gt, path))
/// over `questions`. An unanswered question takes its blind mark (or 0 without one); a question
/// without d_gt contributes its score alone to LLM-SPL and is counted in `without_d_gt`.
///
/// # Errors
/// [`MetricsError::BadMark`] when a mark is outside 1..=5.
pub fn llm_match(questions: &[JudgedQuestion]) -> Result<LlmMatch, MetricsError> {
    let mut m = LlmMatch::default();
    let (mut sum, mut spl_sum) = (0.0, 0.0);
    for q in questions {
        m.questions += 1;
        let score = match (q.mark, q.blind_mark) {
            (Some(mark), _) => {
                m.answered += 1;
                llm_match_score(mark)?
            }
            (None, Some(blind)) => {
                m.blind_fallbacks += 1;
                llm_match_score(blind)?
            }
            (None, None) => {
                m.unscored += 1;
                0.0
            }
        };
        sum += score;
        spl_sum += match q.d_gt_m {
            Some(d) => score * efficiency(d, q.path_m),
            None => {
                m.without_d_gt += 1;
                score
            }
        };
    }
    if m.questions > 0 {
        let n = f64::from(m.questions);
        m.llm_match = sum / n;
        m.llm_spl = spl_sum / n;
    }
    Ok(m)
}

/// One bin of a reliability diagram.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReliabilityBin {
    /// Lower edge (percent confidence, inclusive).
    pub lo_pct: f64,
    /// Upper edge (percent confidence; exclusive except for the last bin, which holds 100).
    pub hi_pct: f64,
    /// Choices in the bin.
    pub count: u32,
    /// Mean stated confidence of the bin (percent); `None` when empty.
    pub mean_confidence_pct: Option<f64>,
    /// Share of correct choices in the bin (percent); `None` when empty.
    pub accuracy_pct: Option<f64>,
}

/// Expected calibration error and its reliability table.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// Choices binned.
    pub n: u32,
    /// Rows skipped because confidence or correctness was missing (see [`goat_calibration`]).
    pub skipped: u32,
    /// ECE ×100: Σ |B|/N · |acc(B) − conf(B)| in percent points (0 with no choices).
    pub ece: f64,
    /// The bins, lowest confidence first.
    pub bins: Vec<ReliabilityBin>,
}

/// ECE over final choices: `bins` equal-width bins over [0, 100] percent confidence,
/// Σ |B|/N · |acc(B) − conf(B)| × 100, with the reliability table.
///
/// # Errors
/// [`MetricsError::NoBins`], [`MetricsError::LengthMismatch`], or
/// [`MetricsError::BadConfidence`] for a value that is not a finite number in [0, 100].
pub fn ece(
    confidences_pct: &[f64],
    correct: &[bool],
    bins: usize,
) -> Result<Calibration, MetricsError> {
    let graded: Vec<f64> = correct.iter().map(|&ok| f64::from(u8::from(ok))).collect();
    ece_graded(confidences_pct, &graded, bins)
}

/// As [`ece`], with graded correctness: each choice is right by `correctness` in [0, 1] (an
/// A-EQA answer by its LLM-Match score (s − 1)/4, METHOD.md §10), acc(B) the bin's mean of it.
/// With 0/1 values this is [`ece`].
///
/// # Errors
/// As [`ece`]; [`MetricsError::BadCorrectness`] for a correctness outside [0, 1].
pub fn ece_graded(
    confidences_pct: &[f64],
    correctness: &[f64],
    bins: usize,
) -> Result<Calibration, MetricsError> {
    let correct = correctness;
    if bins == 0 {
        return Err(MetricsError::NoBins);
    }
    if confidences_pct.len() != correct.len() {
        return Err(MetricsError::LengthMismatch {
            confidences: confidences_pct.len(),
            correct: correct.len(),
        });
    }
    let mut count = vec![0u32; bins];
    let mut conf_sum = vec![0.0f64; bins];
    let mut right = vec![0.0f64; bins];
    for (index, (&c, &ok)) in confidences_pct.iter().zip(correct).enumerate() {
        if !c.is_finite() || !(0.0..=100.0).contains(&c) {
            return Err(MetricsError::BadConfidence { index, value: c });
        }
        if !ok.is_finite() || !(0.0..=1.0).contains(&ok) {
            return Err(MetricsError::BadCorrectness { index, value: ok });
        }
        // Truncation is the binning; 100 % goes into the last bin.
        let b = ((c / 100.0 * bins as f64) as usize).min(bins - 1);
        count[b] += 1;
        conf_sum[b] += c;
        right[b] += ok;
    }
    let n = confidences_pct.len();
    let width = 100.0 / bins as f64;
    let mut cal = Calibration {
        n: count.iter().sum(),
        ..Calibration::default()
    };
    for b in 0..bins {
        let (mean_conf, acc) = if count[b] == 0 {
            (None, None)
        } else {
            let k = f64::from(count[b]);
            let mean_conf = conf_sum[b] / k;
            let acc = 100.0 * right[b] / k;
            cal.ece += f64::from(count[b]) / n as f64 * (acc - mean_conf).abs();
            (Some(mean_conf), Some(acc))
        };
        cal.bins.push(ReliabilityBin {
            lo_pct: b as f64 * width,
            hi_pct: (b + 1) as f64 * width,
            count: count[b],
            mean_confidence_pct: mean_conf,
            accuracy_pct: acc,
        });
    }
    Ok(cal)
}

/// ECE of the GOAT final choices: each subtask's `final_confidence` against `chosen_correct`;
/// rows where either is missing (and A-EQA questions) are skipped and counted in `skipped`.
///
/// # Errors
/// As [`ece`] (a recorded confidence outside [0, 100], zero bins).
pub fn goat_calibration(
    records: &[SubtaskRecord],
    bins: usize,
) -> Result<Calibration, MetricsError> {
    let mut conf = Vec::new();
    let mut correct = Vec::new();
    let mut skipped = 0;
    for r in records
        .iter()
        .filter(|r| r.goal_type != GoalKindTag::Question)
    {
        match (r.final_confidence, r.chosen_correct) {
            (Some(c), Some(ok)) => {
                conf.push(f64::from(c));
                correct.push(ok);
            }
            _ => skipped += 1,
        }
    }
    let mut cal = ece(&conf, &correct, bins)?;
    cal.skipped = skipped;
    Ok(cal)
}

/// ECE of the A-EQA final answers: each answered question's `final_confidence` against its
/// judge mark as correctness (s − 1)/4 (METHOD.md §10; `marks` in record order of the
/// questions). Questions without an answer, a confidence or a mark are skipped and counted.
///
/// # Errors
/// As [`ece_graded`]; [`MetricsError::BadMark`] for a mark outside 1..=5.
pub fn eqa_calibration(
    questions: &[SubtaskRecord],
    marks: &[Option<u8>],
    bins: usize,
) -> Result<Calibration, MetricsError> {
    let mut conf = Vec::new();
    let mut correct = Vec::new();
    let mut skipped = 0;
    for (q, m) in questions
        .iter()
        .filter(|r| r.goal_type == GoalKindTag::Question)
        .zip(marks)
    {
        match (q.answer.as_ref(), q.final_confidence, m) {
            (Some(_), Some(c), Some(mark)) => {
                conf.push(f64::from(c));
                correct.push(llm_match_score(*mark)? / 100.0);
            }
            _ => skipped += 1,
        }
    }
    let mut cal = ece_graded(&conf, &correct, bins)?;
    cal.skipped = skipped;
    Ok(cal)
}

/// The VLM accounting of one episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeVlm {
    /// Episode queue index.
    pub index: u32,
    /// Episode id.
    pub id: String,
    /// Calls made.
    pub calls: u32,
    /// Calls that failed for good.
    pub failed: u32,
    /// Prompt plus completion tokens.
    pub tokens: u64,
    /// Cost (USD).
    pub cost_usd: f64,
    /// The full account (calls by kind, latency).
    pub usage: VlmUsage,
}

/// VLM calls, tokens and cost of each episode (from [`EpisodeRecord::vlm`]), in input order.
pub fn vlm_per_episode(episodes: &[EpisodeRecord]) -> Vec<EpisodeVlm> {
    episodes
        .iter()
        .map(|e| {
            let usage = e.vlm();
            EpisodeVlm {
                index: e.index,
                id: e.id.clone(),
                calls: usage.total_calls(),
                failed: usage.failed.values().sum(),
                tokens: usage.prompt_tokens + usage.completion_tokens,
                cost_usd: usage.cost_usd,
                usage,
            }
        })
        .collect()
}

/// Per-episode means and the total of the VLM accounting.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct VlmSummary {
    /// Episodes.
    pub episodes: u32,
    /// Mean calls per episode (0 with no episodes).
    pub mean_calls: f64,
    /// Mean tokens per episode.
    pub mean_tokens: f64,
    /// Mean cost per episode (USD).
    pub mean_cost_usd: f64,
    /// The sum over episodes.
    pub total: VlmUsage,
}

/// Means per episode and the total of [`vlm_per_episode`].
pub fn vlm_summary(per_episode: &[EpisodeVlm]) -> VlmSummary {
    let mut s = VlmSummary::default();
    for e in per_episode {
        s.episodes += 1;
        s.total.merge(&e.usage);
    }
    if s.episodes > 0 {
        let n = f64::from(s.episodes);
        s.mean_calls = f64::from(s.total.total_calls()) / n;
        s.mean_tokens = (s.total.prompt_tokens + s.total.completion_tokens) as f64 / n;
        s.mean_cost_usd = s.total.cost_usd / n;
    }
    s
}

#[cfg(test)]
pub(crate) mod tests;

#[cfg(test)]
mod config_tests {
    use scope_core::config::ScopeConfig;

    #[test]
    fn ece_bins_come_from_config() {
        let mut cfg = ScopeConfig::default();
        assert_eq!(cfg.eval.success_bins, 10);
        let cal = super::ece(&[5.0, 95.0], &[false, true], cfg.eval.success_bins).unwrap();
        assert_eq!(cal.bins.len(), 10);
        cfg.eval.success_bins = 0;
        assert!(cfg.validate().is_err());
    }
}
