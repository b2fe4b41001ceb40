//! The validation (GOAT and A-EQA) and answer-judge answerers, and the token F1 they use.

use super::Answerer;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

impl Answerer<'_> {
    pub(super) fn validate(&self, rng: &mut ChaCha8Rng) -> Vec<String> {
        if let Some(q) = &self.g.question {
            return self.validate_eqa(q, rng);
        }
        let goal = self.goal();
        let Some(ch) = &self.g.chosen else {
            return vec![
                "REJECT".into(),
                "Reason: I cannot tell which object was chosen.".into(),
            ];
        };
        let visible = self.g.image(ch.snapshot_image).is_none_or(|im| {
            im.visible.is_empty()
                || ch
                    .instance
                    .is_none_or(|i| im.visible.iter().any(|v| v.id == i))
        });
        let right = visible && self.object_matches(&goal, &ch.category, ch.instance);
        let confirm = if right {
            rng.random::<f32>() >= self.p.miss_rate * 0.5
        } else {
            rng.random::<f32>() < self.p.hallucination_rate
        };
        let cat = ch.category.replace('_', " ");
        if confirm {
            vec![
                "CONFIRM".into(),
                format!("Reason: The {cat} in the picture matches the goal."),
            ]
        } else {
            vec![
                "REJECT".into(),
                format!("Reason: The {cat} in the picture does not match the goal."),
            ]
        }
    }

    /// A-EQA validation: the snapshot supports the proposed answer when it shows one of the
    /// instances that answer the question and the answer agrees with the reference (token F1 ≥
    /// 0.5; without a reference, sight of the instances is enough).
    pub(super) fn validate_eqa(
        &self,
        q: &crate::request::QuestionGrounding,
        rng: &mut ChaCha8Rng,
    ) -> Vec<String> {
        let shows = self.g.chosen.as_ref().is_some_and(|ch| {
            self.g
                .image(ch.snapshot_image)
                .is_some_and(|im| im.visible.iter().any(|v| q.instances.contains(&v.id)))
        });
        let proposed = self.g.candidate.clone().unwrap_or_default();
        let agrees = q
            .answer
            .as_ref()
            .is_none_or(|r| token_f1(&proposed, r) >= 0.5);
        let right = shows && agrees;
        let confirm = if right {
            rng.random::<f32>() >= self.p.miss_rate * 0.5
        } else {
            rng.random::<f32>() < self.p.hallucination_rate
        };
        if confirm {
            vec![
                "CONFIRM".into(),
                "Reason: The picture shows what the answer says.".into(),
            ]
        } else if !shows {
            vec![
                "REJECT".into(),
                "Reason: The picture does not show what the question asks about.".into(),
            ]
        } else {
            vec![
                "REJECT".into(),
                "Reason: What the picture shows does not support that answer.".into(),
            ]
        }
    }

    pub(super) fn judge(&self, rng: &mut ChaCha8Rng) -> Vec<String> {
        let cand = self.g.candidate.clone().unwrap_or_default();
        let f1 = self
            .g
            .references
            .iter()
            .map(|r| token_f1(&cand, r))
            .fold(0.0f32, f32::max);
        let mut mark = (1.0 + 4.0 * f1).round() as i32;
        if rng.random::<f32>() < self.p.score_noise * 0.2 {
            mark += if rng.random::<bool>() { 1 } else { -1 };
        }
        let mark = mark.clamp(1, 5);
        vec![
            format!("Mark: {mark}"),
            format!(
                "Reason: The answer {} the reference.",
                match mark {
                    5 => "means the same as",
                    3 | 4 => "partly matches",
                    _ => "does not match",
                }
            ),
        ]
    }
}

pub(super) fn words(s: &str) -> Vec<String> {
    s.split(|c: char| !c.is_alphanumeric())
        .filter(|w| !w.is_empty())
        .map(|w| w.to_lowercase())
        .filter(|w| !matches!(w.as_str(), "the" | "a" | "an" | "is" | "it" | "of"))
        .collect()
}

/// Token F1 between two answers (articles ignored), in [0, 1].
pub(super) fn token_f1(a: &str, b: &str) -> f32 {
    let (wa, wb) = (words(a), words(b));
    if wa.is_empty() || wb.is_empty() {
        return if wa == wb { 1.0 } else { 0.0 };
    }
    let common = wa.iter().filter(|w| wb.contains(w)).count() as f32;
    if common == 0.0 {
        return 0.0;
    }
    let p = common / wa.len() as f32;
    let r = common / wb.len() as f32;
    2.0 * p * r / (p + r)
}
