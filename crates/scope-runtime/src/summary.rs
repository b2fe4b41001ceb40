//! The run summary `scope eval` prints and writes: SR and SPL overall and per goal type
//! (unreachable goals excluded and counted, never NaN), episodes finished and failed, VLM calls
//! by kind, tokens, cost and wall time. (Full metrics — LLM-Match, ECE, statistics over seeds —
//! live in the evaluation layer.)

use crate::record::{EpisodeRecord, EpisodeStatus, VlmUsage};
use crate::spec::GoalKindTag;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// SR and SPL over a group of subtasks.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Rates {
    /// Subtasks scored (reachable goals).
    pub scored: u32,
    /// Subtasks whose goal was unreachable from the start (excluded).
    pub unreachable: u32,
    /// Successes.
    pub successes: u32,
    /// Success rate in percent (0 when nothing was scored).
    pub sr: f64,
    /// Mean SPL in percent (0 when nothing was scored).
    pub spl: f64,
}

/// A run's summary.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// Episodes in the run.
    pub episodes: u32,
    /// Episodes that finished.
    pub finished: u32,
    /// Episodes that failed, with their reasons.
    pub failed: Vec<(u32, String)>,
    /// Subtasks recorded.
    pub subtasks: u32,
    /// Steps over all subtasks.
    pub steps: u32,
    /// SR/SPL over every GOAT subtask.
    pub overall: Rates,
    /// SR/SPL per goal type.
    pub by_goal: BTreeMap<String, Rates>,
    /// A-EQA questions answered (an answer was given before the budget ran out).
    pub answered: u32,
    /// A-EQA questions.
    pub questions: u32,
    /// VLM accounting.
    pub vlm: VlmUsage,
    /// Wall time (seconds).
    pub wall_s: f64,
}

fn rates<'a>(rows: impl Iterator<Item = (Option<bool>, Option<f64>)> + 'a) -> Rates {
    let mut r = Rates::default();
    let mut spl_sum = 0.0;
    for (s, spl) in rows {
        match s {
            None => r.unreachable += 1,
            Some(ok) => {
                r.scored += 1;
                if ok {
                    r.successes += 1;
                }
                spl_sum += spl.unwrap_or(0.0);
            }
        }
    }
    if r.scored > 0 {
        r.sr = 100.0 * f64::from(r.successes) / f64::from(r.scored);
        r.spl = 100.0 * spl_sum / f64::from(r.scored);
    }
    r
}

impl RunSummary {
    /// The summary of `episodes` run in `wall_s` seconds.
    pub fn of(episodes: &[EpisodeRecord], wall_s: f64) -> Self {
        let subs: Vec<_> = episodes.iter().flat_map(|e| &e.subtasks).collect();
        let goat: Vec<_> = subs
            .iter()
            .filter(|s| s.goal_type != GoalKindTag::Question)
            .collect();
        let mut by_goal = BTreeMap::new();
        for kind in [
            GoalKindTag::Object,
            GoalKindTag::Description,
            GoalKindTag::Image,
        ] {
            let rows: Vec<_> = goat.iter().filter(|s| s.goal_type == kind).collect();
            if !rows.is_empty() {
                by_goal.insert(
                    kind.as_str().to_owned(),
                    rates(rows.iter().map(|s| (s.success, s.spl))),
                );
            }
        }
        let mut vlm = VlmUsage::default();
        for s in &subs {
            vlm.merge(&s.vlm);
        }
        let questions: Vec<_> = subs
            .iter()
            .filter(|s| s.goal_type == GoalKindTag::Question)
            .collect();
        RunSummary {
            episodes: episodes.len() as u32,
            finished: episodes
                .iter()
                .filter(|e| e.status == EpisodeStatus::Finished)
                .count() as u32,
            failed: episodes
                .iter()
                .filter_map(|e| match &e.status {
                    EpisodeStatus::Failed(r) => Some((e.index, r.clone())),
                    EpisodeStatus::Finished => None,
                })
                .collect(),
            subtasks: subs.len() as u32,
            steps: subs.iter().map(|s| s.steps).sum(),
            overall: rates(goat.iter().map(|s| (s.success, s.spl))),
            by_goal,
            answered: questions.iter().filter(|s| s.answer.is_some()).count() as u32,
            questions: questions.len() as u32,
            vlm,
            wall_s,
        }
    }

    /// The summary as a plain-text table.
    pub fn table(&self) -> String {
        use std::fmt::Write as _;
        let mut t = String::new();
        let _ = writeln!(
            t,
            "episodes {} (finished {}, failed {}), subtasks {}, steps {}, wall {:.1} s",
            self.episodes,
            self.finished,
            self.failed.len(),
            self.subtasks,
            self.steps,
            self.wall_s
        );
        let row = |t: &mut String, name: &str, r: &Rates| {
            let _ = writeln!(
                t,
                "{:<12} {:>7} {:>7.1} {:>7.1} {:>11}",
                name, r.scored, r.sr, r.spl, r.unreachable
            );
        };
        if self.overall.scored + self.overall.unreachable > 0 {
            let _ = writeln!(
                t,
                "{:<12} {:>7} {:>7} {:>7} {:>11}",
                "goal", "scored", "SR %", "SPL %", "unreachable"
            );
            row(&mut t, "overall", &self.overall);
            for (k, r) in &self.by_goal {
                row(&mut t, k, r);
            }
        }
        if self.questions > 0 {
            let _ = writeln!(
                t,
                "questions answered: {} of {}",
                self.answered, self.questions
            );
        }
        let calls: Vec<String> = self
            .vlm
            .calls
            .iter()
            .map(|(k, v)| {
                let f = self.vlm.failed.get(k).copied().unwrap_or(0);
                if f > 0 {
                    format!("{k} {v} ({f} failed)")
                } else {
                    format!("{k} {v}")
                }
            })
            .collect();
        let _ = writeln!(
            t,
            "VLM calls {}: {}",
            self.vlm.total_calls(),
            if calls.is_empty() {
                "none".to_owned()
            } else {
                calls.join(", ")
            }
        );
        let _ = writeln!(
            t,
            "tokens {} prompt + {} completion, cost ${:.4}",
            self.vlm.prompt_tokens, self.vlm.completion_tokens, self.vlm.cost_usd
        );
        for (i, r) in &self.failed {
            let _ = writeln!(t, "failed episode {i}: {r}");
        }
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_exclude_unreachable_and_never_nan() {
        let r = rates(
            [
                (Some(true), Some(0.5)),
                (Some(false), Some(0.0)),
                (None, None),
            ]
            .into_iter(),
        );
        assert_eq!((r.scored, r.unreachable, r.successes), (2, 1, 1));
        assert!((r.sr - 50.0).abs() < 1e-9);
        assert!((r.spl - 25.0).abs() < 1e-9);
        let empty = rates([(None, None)].into_iter());
        assert_eq!(empty.sr, 0.0);
        assert_eq!(empty.spl, 0.0);
    }

    #[test]
    fn the_table_prints_its_header_once_and_no_table_without_scores() {
        let mut s = RunSummary {
            episodes: 1,
            finished: 1,
            ..RunSummary::default()
        };
        s.overall = rates([(Some(true), Some(1.0))].into_iter());
        s.by_goal.insert("object".into(), s.overall.clone());
        let t = s.table();
        assert_eq!(t.matches("SR %").count(), 1, "{t}");
        assert!(t.contains("overall") && t.contains("object"), "{t}");
        let t = RunSummary::default().table();
        assert!(!t.contains("SR %"), "{t}");
    }
}
