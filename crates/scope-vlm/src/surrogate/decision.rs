//! The decision answerers: GOAT (snapshot object or frontier) and A-EQA (snapshot answer or
//! frontier), with the frontier choice and confidence they share.

use super::Answerer;
use super::latency::normal;
use crate::request::GoalGrounding;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

impl Answerer<'_> {
    /// The frontier with the best (noisy) value: shown score plus what its image suggests.
    pub(super) fn best_frontier(
        &self,
        rng: &mut ChaCha8Rng,
        goal: Option<&GoalGrounding>,
    ) -> Option<(usize, f32, f32)> {
        let mut vals: Vec<(usize, f32)> = self
            .g
            .frontiers
            .iter()
            .enumerate()
            .map(|(i, f)| {
                let mut v = f.score.unwrap_or(3.0);
                if let Some(goal) = goal {
                    let seen = self.seen(self.image(f.image), rng);
                    v += 1.5 * self.relevance(goal, &seen);
                }
                v += self.p.score_noise * normal(rng) as f32;
                (i, v)
            })
            .collect();
        vals.sort_by(|a, b| b.1.total_cmp(&a.1));
        let best = vals.first()?;
        let margin = vals.get(1).map_or(2.0, |s| best.1 - s.1);
        Some((best.0, best.1, margin))
    }

    pub(super) fn confidence(&self, base: f32) -> f32 {
        (base + self.p.overconfidence).clamp(1.0, 99.0)
    }

    pub(super) fn decision_goat(&self, rng: &mut ChaCha8Rng) -> Vec<String> {
        let goal = self.goal();
        // A remembered object that is the goal, if the model notices it.
        let mut hit = None;
        'outer: for (i, s) in self.g.snapshots.iter().enumerate() {
            for (j, o) in s.objects.iter().enumerate() {
                let (category, instance) = self.seen_object(o);
                if self.object_matches(&goal, &category, instance)
                    && rng.random::<f32>() >= self.p.miss_rate
                {
                    hit = Some((i, j, o.category.clone()));
                    break 'outer;
                }
            }
        }
        if hit.is_none() && rng.random::<f32>() < self.p.hallucination_rate {
            // Claims a related object is the goal.
            let mut best: Option<(f64, usize, usize, String)> = None;
            for (i, s) in self.g.snapshots.iter().enumerate() {
                for (j, o) in s.objects.iter().enumerate() {
                    let c = self.cooccurrence(&o.category, &goal.category);
                    if best.as_ref().is_none_or(|b| c > b.0) {
                        best = Some((c, i, j, o.category.clone()));
                    }
                }
            }
            if let Some((_, i, j, cat)) = best {
                return vec![
                    format!("Snapshot {i}, Object {j}"),
                    format!("Confidence: {:.0}", self.confidence(70.0)),
                    format!(
                        "Reason: The {} in Snapshot {i} looks like the goal.",
                        cat.replace('_', " ")
                    ),
                ];
            }
        }
        if let Some((i, j, cat)) = hit {
            return vec![
                format!("Snapshot {i}, Object {j}"),
                format!("Confidence: {:.0}", self.confidence(90.0)),
                format!(
                    "Reason: Snapshot {i} shows a {}, which matches the goal.",
                    cat.replace('_', " ")
                ),
            ];
        }
        match self.best_frontier(rng, Some(&goal)) {
            Some((f, _, margin)) => vec![
                format!("Frontier {f}"),
                format!(
                    "Confidence: {:.0}",
                    self.confidence(35.0 + 15.0 * margin.clamp(0.0, 3.0))
                ),
                format!(
                    "Reason: Frontier {f} is the most promising direction to find a {}.",
                    goal.category.replace('_', " ")
                ),
            ],
            None => {
                // Nothing to explore and nothing found: commit to the first object there is.
                let first = self
                    .g
                    .snapshots
                    .iter()
                    .enumerate()
                    .find(|(_, s)| !s.objects.is_empty());
                match first {
                    Some((i, _)) => vec![
                        format!("Snapshot {i}, Object 0"),
                        format!("Confidence: {:.0}", self.confidence(10.0)),
                        "Reason: No frontier is left, so this is my best guess.".into(),
                    ],
                    None => vec![
                        "Frontier 0".into(),
                        "Confidence: 1".into(),
                        "Reason: There is nothing to choose from.".into(),
                    ],
                }
            }
        }
    }

    pub(super) fn decision_eqa(&self, rng: &mut ChaCha8Rng) -> Vec<String> {
        let q = self
            .g
            .question
            .clone()
            .unwrap_or(crate::request::QuestionGrounding {
                question: String::new(),
                answer: None,
                instances: Vec::new(),
            });
        let relevant = self.g.snapshots.iter().position(|s| {
            let in_image = self
                .g
                .image(s.image)
                .is_some_and(|im| im.visible.iter().any(|v| q.instances.contains(&v.id)));
            let in_objects = s
                .objects
                .iter()
                .any(|o| o.instance.is_some_and(|i| q.instances.contains(&i)));
            (in_image || in_objects) && rng.random::<f32>() >= self.p.miss_rate
        });
        let answer = q.answer.clone().unwrap_or_else(|| "I am not sure".into());
        if let Some(i) = relevant {
            let wrong = rng.random::<f32>() < self.p.hallucination_rate;
            let ans = if wrong {
                "I think it is the one next to the wall".to_owned()
            } else {
                answer
            };
            return vec![
                format!("Snapshot {i}"),
                format!("Answer: {ans}"),
                format!(
                    "Confidence: {:.0}",
                    self.confidence(if wrong { 60.0 } else { 88.0 })
                ),
            ];
        }
        if let Some((f, _, margin)) = self.best_frontier(rng, None) {
            return vec![
                format!("Frontier {f}"),
                format!(
                    "Confidence: {:.0}",
                    self.confidence(35.0 + 15.0 * margin.clamp(0.0, 3.0))
                ),
                "Reason: The answer is not visible yet; this direction is the most promising."
                    .into(),
            ];
        }
        if !self.g.snapshots.is_empty() {
            return vec![
                "Snapshot 0".into(),
                "Answer: I am not sure".into(),
                format!("Confidence: {:.0}", self.confidence(5.0)),
            ];
        }
        vec![
            "Frontier 0".into(),
            "Reason: There is nothing to choose from.".into(),
        ]
    }
}
