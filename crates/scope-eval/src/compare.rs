//! Comparing variants episode by episode, as `scope compare` does.
//!
//! Runs of different seeds share houses (seed k runs generated houses k, k+1, …), so a run's
//! numbers are not an independent sample; what two variants can be compared on is the episodes
//! they both ran. An episode is identified by what it is — its scene (`gen-<seed>` for a
//! generated house) and its episode id ([`EpisodeKey`]) — never by its index in a run.
//!
//! - [`episode_scores`]: each episode's own scores, through the run's metrics: SR and SPL over
//!   its scored GOAT subtasks ([`crate::metrics::goat_metrics`], unreachable goals excluded),
//!   LLM-Match and LLM-SPL over its questions with the judge's marks of the run's
//!   [`Evaluation`] ([`crate::metrics::llm_match`]).
//! - [`VariantEpisodes`]: a variant's episodes over its runs; an episode that appears in
//!   several runs (seeds sharing a house) is averaged over them.
//! - [`paired_diff`]: one metric of a variant against a base on their shared episodes: the mean
//!   difference, its paired bootstrap CI, the paired t-test and Wilcoxon's signed-rank test.

use crate::evaluation::Evaluation;
use crate::metrics::{JudgedQuestion, MetricsError, goat_metrics, llm_match};
use crate::stats::{
    BootstrapCi, StatsError, TTest, Wilcoxon, bootstrap_mean_diff_ci, paired_t_test,
    wilcoxon_signed_rank,
};
use scope_runtime::record::{EpisodeRecord, SubtaskRecord};
use scope_runtime::spec::GoalKindTag;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Why per-episode scores could not be computed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CompareError {
    /// The evaluation's per-question marks do not match the episodes' questions (it was made
    /// from other episodes).
    #[error(
        "the evaluation has {marks} judge marks and {blind_marks} blind marks for {questions} A-EQA question(s)"
    )]
    MarksMismatch {
        /// A-EQA questions among the episodes.
        questions: usize,
        /// Judge marks in the evaluation.
        marks: usize,
        /// Blind-answer marks in the evaluation.
        blind_marks: usize,
    },
    /// A mark outside 1..=5.
    #[error("LLM-Match of an episode: {0}")]
    LlmMatch(MetricsError),
}

/// What identifies an episode across runs and variants.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct EpisodeKey {
    /// Scene id (`gen-<seed>` for a generated house, so it names the house seed).
    pub scene: String,
    /// Episode id within the benchmark (`gen-3/ep-0`, a question id).
    pub episode: String,
}

/// One episode's scores on its own (percent); `None` where the episode has nothing to score.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeScore {
    /// The episode.
    pub key: EpisodeKey,
    /// SR over the episode's scored GOAT subtasks; `None` without any (no GOAT subtask, or
    /// only unreachable goals).
    pub sr: Option<f64>,
    /// SPL over the same subtasks.
    pub spl: Option<f64>,
    /// LLM-Match over the episode's A-EQA questions; `None` without questions.
    pub llm_match: Option<f64>,
    /// LLM-SPL over the same questions.
    pub llm_spl: Option<f64>,
}

/// A per-episode metric that can be paired.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Metric {
    /// Success rate (percent).
    Sr,
    /// Success weighted by path length (percent).
    Spl,
    /// LLM-Match (percent).
    LlmMatch,
    /// LLM-SPL (percent).
    LlmSpl,
}

impl Metric {
    /// Every pairable metric, in the order `scope compare` prints them.
    pub const ALL: [Metric; 4] = [Metric::Sr, Metric::Spl, Metric::LlmMatch, Metric::LlmSpl];

    /// The column label (`SR %`, `SPL %`, `LLM-Match`, `LLM-SPL`).
    pub fn label(self) -> &'static str {
        match self {
            Metric::Sr => "SR %",
            Metric::Spl => "SPL %",
            Metric::LlmMatch => "LLM-Match",
            Metric::LlmSpl => "LLM-SPL",
        }
    }

    /// This metric of an episode (`None` when the episode has nothing to score for it).
    pub fn of(self, s: &EpisodeScore) -> Option<f64> {
        match self {
            Metric::Sr => s.sr,
            Metric::Spl => s.spl,
            Metric::LlmMatch => s.llm_match,
            Metric::LlmSpl => s.llm_spl,
        }
    }

    fn slot(self) -> usize {
        match self {
            Metric::Sr => 0,
            Metric::Spl => 1,
            Metric::LlmMatch => 2,
            Metric::LlmSpl => 3,
        }
    }
}

/// The scores of each of `episodes` (in order), with the judge's marks of `evaluation`, which
/// must be the evaluation of these same episodes (its `marks` and `blind_marks` follow their
/// A-EQA questions in record order). The numbers are what the run's metrics would give over
/// that one episode.
///
/// # Errors
/// [`CompareError::MarksMismatch`] when the marks do not match the questions,
/// [`CompareError::LlmMatch`] for a mark outside 1..=5.
pub fn episode_scores(
    episodes: &[EpisodeRecord],
    evaluation: &Evaluation,
) -> Result<Vec<EpisodeScore>, CompareError> {
    let is_question = |s: &&SubtaskRecord| s.goal_type == GoalKindTag::Question;
    let questions = episodes
        .iter()
        .flat_map(|e| &e.subtasks)
        .filter(is_question)
        .count();
    if evaluation.marks.len() != questions || evaluation.blind_marks.len() != questions {
        return Err(CompareError::MarksMismatch {
            questions,
            marks: evaluation.marks.len(),
            blind_marks: evaluation.blind_marks.len(),
        });
    }
    let mut marks = evaluation.marks.iter().zip(&evaluation.blind_marks);
    let mut out = Vec::with_capacity(episodes.len());
    for e in episodes {
        let goat = goat_metrics(&e.subtasks).overall;
        let scored = goat.scored > 0;
        let judged: Vec<JudgedQuestion> = e
            .subtasks
            .iter()
            .filter(is_question)
            .zip(marks.by_ref())
            .map(|(q, (m, b))| JudgedQuestion::from_record(q, *m, *b))
            .collect();
        let llm = if judged.is_empty() {
            None
        } else {
            Some(llm_match(&judged).map_err(CompareError::LlmMatch)?)
        };
        out.push(EpisodeScore {
            key: EpisodeKey {
                scene: e.scene.clone(),
                episode: e.id.clone(),
            },
            sr: scored.then_some(goat.sr),
            spl: scored.then_some(goat.spl),
            llm_match: llm.as_ref().map(|l| l.llm_match),
            llm_spl: llm.as_ref().map(|l| l.llm_spl),
        });
    }
    Ok(out)
}

/// Sum and count of one metric of one episode over the runs that scored it.
#[derive(Clone, Copy, Debug, Default)]
struct Sum {
    total: f64,
    runs: u32,
}

/// One variant's episodes over its runs, each metric averaged over the runs that scored the
/// episode.
#[derive(Clone, Debug, Default)]
pub struct VariantEpisodes {
    sums: BTreeMap<EpisodeKey, [Sum; 4]>,
    seen: BTreeMap<EpisodeKey, u32>,
}

impl VariantEpisodes {
    /// Adds the episode scores of one run.
    pub fn add_run(&mut self, scores: &[EpisodeScore]) {
        for s in scores {
            *self.seen.entry(s.key.clone()).or_default() += 1;
            let slots = self.sums.entry(s.key.clone()).or_default();
            for m in Metric::ALL {
                if let Some(v) = m.of(s) {
                    slots[m.slot()].total += v;
                    slots[m.slot()].runs += 1;
                }
            }
        }
    }

    /// Distinct episodes over the runs.
    pub fn episodes(&self) -> usize {
        self.seen.len()
    }

    /// Episodes that appear more than once (in several runs), which are averaged.
    pub fn repeated(&self) -> usize {
        self.seen.values().filter(|n| **n > 1).count()
    }

    /// The mean of `metric` for `key` over the runs that scored it; `None` when none did.
    pub fn mean(&self, key: &EpisodeKey, metric: Metric) -> Option<f64> {
        let s = self.sums.get(key)?[metric.slot()];
        (s.runs > 0).then(|| s.total / f64::from(s.runs))
    }

    /// The (variant, base) values of `metric` on the episodes both scored, by episode key.
    pub fn pairs(&self, base: &VariantEpisodes, metric: Metric) -> (Vec<f64>, Vec<f64>) {
        self.sums
            .keys()
            .filter_map(|k| Some((self.mean(k, metric)?, base.mean(k, metric)?)))
            .unzip()
    }
}

/// The paired tests of one metric.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairedTests {
    /// The paired percentile bootstrap CI of the mean difference.
    pub ci: BootstrapCi,
    /// The paired two-tailed t-test.
    pub t: TTest,
    /// Wilcoxon's two-tailed signed-rank test.
    pub wilcoxon: Wilcoxon,
}

/// One metric of a variant against the base on their shared episodes (differences variant −
/// base).
#[derive(Debug, PartialEq)]
pub struct PairedDiff {
    /// The metric.
    pub metric: Metric,
    /// Episodes both scored: the pairs.
    pub pairs: usize,
    /// The mean difference over the pairs; `None` without pairs.
    pub mean_diff: Option<f64>,
    /// The tests, or why there are none (fewer than 2 pairs).
    pub tests: Result<PairedTests, StatsError>,
}

/// `metric` of `variant` against `base` on the episodes both scored: the mean of the
/// per-episode differences variant − base, and with at least 2 pairs the bootstrap CI
/// (`resamples`, `level`, `seed`; see [`bootstrap_mean_diff_ci`]), [`paired_t_test`] and
/// [`wilcoxon_signed_rank`]. With fewer pairs, `tests` holds the error that says so
/// ([`StatsError::TooFewPairs`]); a zero `resamples` or a level outside (0, 1) is reported there
/// too ([`StatsError::BadParameter`]).
pub fn paired_diff(
    variant: &VariantEpisodes,
    base: &VariantEpisodes,
    metric: Metric,
    resamples: usize,
    level: f64,
    seed: u64,
) -> PairedDiff {
    let (a, b) = variant.pairs(base, metric);
    let pairs = a.len();
    let mean_diff =
        (pairs > 0).then(|| a.iter().zip(&b).map(|(x, y)| x - y).sum::<f64>() / pairs as f64);
    let tests = paired_t_test(&a, &b).and_then(|t| {
        Ok(PairedTests {
            ci: bootstrap_mean_diff_ci(&a, &b, resamples, level, seed)?,
            t,
            wilcoxon: wilcoxon_signed_rank(&a, &b)?,
        })
    });
    PairedDiff {
        metric,
        pairs,
        mean_diff,
        tests,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::tests::rec;
    use crate::metrics::{LlmMatch, goat_metrics};
    use scope_runtime::record::EpisodeStatus;
    use scope_runtime::spec::Benchmark;

    fn episode(scene: &str, id: &str, subtasks: Vec<SubtaskRecord>) -> EpisodeRecord {
        EpisodeRecord {
            index: 0,
            id: id.into(),
            scene: scene.into(),
            benchmark: Benchmark::Goat,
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

    fn question(answered: bool, d_gt: f32, path: f32) -> SubtaskRecord {
        let mut q = rec(GoalKindTag::Question, None, None, None);
        q.answer = answered.then(|| "blue".to_owned());
        q.d_gt_m = Some(d_gt);
        q.path_m = path;
        q
    }

    fn score(scene: &str, episode: &str, sr: Option<f64>) -> EpisodeScore {
        EpisodeScore {
            key: EpisodeKey {
                scene: scene.into(),
                episode: episode.into(),
            },
            sr,
            spl: sr.map(|x| x / 2.0),
            llm_match: None,
            llm_spl: None,
        }
    }

    #[test]
    fn goat_episodes_score_their_own_subtasks() {
        use GoalKindTag::*;
        let first = vec![
            rec(Object, Some(true), Some(0.5), Some(1)),
            rec(Image, Some(false), Some(0.0), None),
            rec(Object, None, None, None), // unreachable: excluded
        ];
        let eps = vec![
            episode("gen-0", "gen-0/ep-0", first.clone()),
            episode(
                "gen-1",
                "gen-1/ep-0",
                vec![rec(Description, None, None, None)],
            ),
        ];
        let s = episode_scores(&eps, &Evaluation::default()).unwrap();
        let own = goat_metrics(&first).overall;
        assert_eq!(s[0].key.scene, "gen-0");
        assert_eq!(s[0].key.episode, "gen-0/ep-0");
        assert_eq!((s[0].sr, s[0].spl), (Some(own.sr), Some(own.spl)));
        assert_eq!((s[0].sr, s[0].spl), (Some(50.0), Some(25.0)));
        assert_eq!(s[0].llm_match, None);
        // Only an unreachable goal: nothing to score, not a zero.
        assert_eq!((s[1].sr, s[1].spl), (None, None));
    }

    #[test]
    fn questions_take_their_marks_in_record_order() {
        let eps = vec![
            episode("gen-0", "q-0", vec![question(true, 4.0, 8.0)]),
            episode("gen-1", "q-1", vec![question(false, 4.0, 4.0)]),
            episode("gen-2", "q-2", vec![question(false, 4.0, 4.0)]),
        ];
        let ev = Evaluation {
            llm_match: Some(LlmMatch::default()),
            marks: vec![Some(5), None, None],
            blind_marks: vec![None, Some(3), None],
            ..Evaluation::default()
        };
        let s = episode_scores(&eps, &ev).unwrap();
        // Answered, mark 5 → 100, half efficient; blind mark 3 → 50; nothing → 0.
        let got: Vec<_> = s.iter().map(|e| (e.llm_match, e.llm_spl)).collect();
        assert_eq!(
            got,
            vec![
                (Some(100.0), Some(50.0)),
                (Some(50.0), Some(50.0)),
                (Some(0.0), Some(0.0)),
            ]
        );
        assert_eq!((s[0].sr, s[0].spl), (None, None));
        // One question per episode: the run's LLM-Match is the mean of the episodes'.
        let judged: Vec<JudgedQuestion> = eps
            .iter()
            .flat_map(|e| &e.subtasks)
            .zip(ev.marks.iter().zip(&ev.blind_marks))
            .map(|(q, (m, b))| JudgedQuestion::from_record(q, *m, *b))
            .collect();
        let run = llm_match(&judged).unwrap();
        let mean = s.iter().filter_map(|e| e.llm_match).sum::<f64>() / 3.0;
        assert!((run.llm_match - mean).abs() < 1e-12);
        // Marks of other episodes are refused.
        let short = Evaluation {
            marks: vec![Some(5)],
            blind_marks: vec![None],
            ..Evaluation::default()
        };
        assert_eq!(
            episode_scores(&eps, &short),
            Err(CompareError::MarksMismatch {
                questions: 3,
                marks: 1,
                blind_marks: 1
            })
        );
        let bad = Evaluation {
            marks: vec![Some(9), None, None],
            blind_marks: vec![None; 3],
            ..Evaluation::default()
        };
        assert!(matches!(
            episode_scores(&eps, &bad),
            Err(CompareError::LlmMatch(MetricsError::BadMark(9)))
        ));
    }

    #[test]
    fn episodes_pair_by_scene_and_id_averaged_over_runs() {
        // Variant: seed 0 ran houses 0, 1; seed 1 ran houses 1, 2 (house 1 twice).
        let mut variant = VariantEpisodes::default();
        variant.add_run(&[
            score("gen-0", "gen-0/ep-0", Some(100.0)),
            score("gen-1", "gen-1/ep-0", Some(0.0)),
        ]);
        variant.add_run(&[
            score("gen-1", "gen-1/ep-0", Some(100.0)),
            score("gen-2", "gen-2/ep-0", Some(50.0)),
        ]);
        assert_eq!((variant.episodes(), variant.repeated()), (3, 1));
        let key = |s: &str| EpisodeKey {
            scene: format!("gen-{s}"),
            episode: format!("gen-{s}/ep-0"),
        };
        assert_eq!(variant.mean(&key("1"), Metric::Sr), Some(50.0));
        assert_eq!(variant.mean(&key("1"), Metric::LlmMatch), None);
        // Base: houses 1, 2, 3, listed in another order; house 2 has nothing scored.
        let mut base = VariantEpisodes::default();
        base.add_run(&[
            score("gen-3", "gen-3/ep-0", Some(0.0)),
            score("gen-2", "gen-2/ep-0", None),
            score("gen-1", "gen-1/ep-0", Some(0.0)),
        ]);
        assert_eq!(variant.pairs(&base, Metric::Sr), (vec![50.0], vec![0.0]));
        let d = paired_diff(&variant, &base, Metric::Sr, 100, 0.95, 1);
        assert_eq!((d.pairs, d.mean_diff), (1, Some(50.0)));
        assert_eq!(
            d.tests,
            Err(StatsError::TooFewPairs {
                what: "paired t-test",
                needed: 2,
                got: 1
            })
        );
        base.add_run(&[score("gen-0", "gen-0/ep-0", Some(0.0))]);
        let d = paired_diff(&variant, &base, Metric::Spl, 100, 0.95, 1);
        assert_eq!((d.pairs, d.mean_diff), (2, Some(37.5)));
        let t = d.tests.unwrap();
        assert_eq!((t.ci.n, t.wilcoxon.n, t.t.df), (2, 2, 1.0));
        assert!((t.ci.mean_diff - 37.5).abs() < 1e-12);
        // Nothing shared: no mean.
        let none = paired_diff(
            &variant,
            &VariantEpisodes::default(),
            Metric::Sr,
            100,
            0.95,
            1,
        );
        assert_eq!((none.pairs, none.mean_diff), (0, None));
        assert!(none.tests.is_err());
    }
}
