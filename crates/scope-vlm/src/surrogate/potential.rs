//! The potential (frontier scoring) and prefilter (object class ranking) answerers.

use super::Answerer;
use super::latency::normal;
use super::validate::words;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

impl Answerer<'_> {
    pub(super) fn potential(&self, rng: &mut ChaCha8Rng) -> Vec<String> {
        let goal = self.goal();
        let img = self.image(self.g.frontiers.first().and_then(|f| f.image));
        let seen = self.seen(img, rng);
        let mut rel = self.relevance(&goal, &seen);
        if rng.random::<f32>() < self.p.hallucination_rate {
            rel = 1.0;
        }
        let n = seen.categories.len();
        let sem = if n >= 4 {
            1.0
        } else if n >= 2 {
            0.5
        } else {
            0.0
        };
        let exp = if img.is_none() {
            0.5
        } else if seen.door || seen.floor_share > 0.25 {
            1.0
        } else if seen.floor_share > 0.08 {
            0.5
        } else {
            0.0
        };
        let rate = |v: f32| {
            if v >= 0.75 {
                "High"
            } else if v >= 0.3 {
                "Medium"
            } else {
                "Low"
            }
        };
        let raw = 1.0 + 4.0 * (0.6 * rel + 0.25 * exp + 0.15 * sem);
        let score = (raw + self.p.score_noise * normal(rng) as f32).clamp(1.0, 5.0);
        let cats: Vec<&str> = seen
            .categories
            .iter()
            .take(3)
            .map(|(c, _)| c.as_str())
            .collect();
        let what = if cats.is_empty() {
            "little of note".to_owned()
        } else {
            cats.join(", ").replace('_', " ")
        };
        vec![
            format!("Semantic richness: {}", rate(sem)),
            format!("Explorability: {}", rate(exp)),
            format!("Goal relevance: {}", rate(rel)),
            format!("Score: {score:.1}"),
            format!(
                "Reason: The view shows {what}{}, which {} a {} nearby.",
                if seen.door { " and a doorway" } else { "" },
                if rel >= 0.75 {
                    "strongly suggests"
                } else if rel >= 0.3 {
                    "may suggest"
                } else {
                    "does not suggest"
                },
                goal.category.replace('_', " ")
            ),
        ]
    }

    /// The classes most relevant to the goal: the goal's class first, then its room mates.
    /// For an A-EQA question the target is what the question names — classes it mentions
    /// first, then the room mates of the first category it names — never the placeholder
    /// category of its goal.
    pub(super) fn prefilter(&self, rng: &mut ChaCha8Rng) -> Vec<String> {
        let goal = self.goal();
        let (target, mentioned) = match &self.g.question {
            Some(q) => {
                let w = words(&q.question);
                let target = self
                    .mentioned_category(&w)
                    .map(|c| c.category.clone())
                    .unwrap_or_default();
                (target, w)
            }
            None => (goal.category.clone(), Vec::new()),
        };
        let named = |class: &str| {
            let parts: Vec<String> = words(&class.replace('_', " "));
            // Plurals count (`lamps` names `lamp`).
            !parts.is_empty()
                && mentioned.windows(parts.len()).any(|win| {
                    win.iter()
                        .zip(&parts)
                        .all(|(w, p)| w == p || w.strip_suffix('s') == Some(p.as_str()))
                })
        };
        let mut scored: Vec<(f64, &String)> = self
            .g
            .classes
            .iter()
            .map(|c| {
                let noise = self.p.score_noise as f64 * 0.05 * normal(rng);
                let base = if target.is_empty() {
                    0.0
                } else {
                    self.cooccurrence(c, &target)
                };
                let bonus = if named(c) { 20.0 } else { 0.0 };
                (base + bonus + noise, c)
            })
            .collect();
        scored.sort_by(|a, b| b.0.total_cmp(&a.0));
        let k = (self.g.top_k.max(1) as usize).min(scored.len());
        scored
            .iter()
            .take(k)
            .enumerate()
            .map(|(i, (_, c))| format!("{}. {}", i + 1, c))
            .collect()
    }
}
