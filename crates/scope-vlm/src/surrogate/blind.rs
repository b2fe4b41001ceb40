//! The blind answerer: a guess from the question's wording and the priors alone.

use super::Answerer;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Colours a blind guess picks from (the commonest furniture colours).
const BLIND_COLOURS: &[&str] = &["White", "Brown", "Black", "Grey"];

/// Materials a blind guess picks from.
const BLIND_MATERIALS: &[&str] = &["Wood", "Metal", "Fabric"];

impl Answerer<'_> {
    /// A blind answer: a guess from the question's wording and the priors only. The grounding's
    /// reference answer and answer instances are never read, so the guess is right only when
    /// commonsense is (a bed is in the bedroom), never because the surrogate knows the house.
    pub(super) fn blind(&self, rng: &mut ChaCha8Rng) -> Vec<String> {
        let question = self.g.question.as_ref().map_or("", |q| q.question.as_str());
        let w: Vec<String> = question
            .split(|c: char| !c.is_alphanumeric())
            .filter(|x| !x.is_empty())
            .map(str::to_lowercase)
            .collect();
        let has = |x: &str| w.iter().any(|y| y == x);
        let first = w.first().map_or("", String::as_str);
        let category = self.mentioned_category(&w);
        let room = self.mentioned_room(&w);
        let unknown = || "I cannot tell without seeing the house".to_owned();
        let guess = if first == "where" {
            category
                .and_then(|c| self.likeliest_room(c))
                .map_or_else(unknown, |r| format!("In the {}", r.replace('_', " ")))
        } else if first == "how" && w.get(1).is_some_and(|x| x == "many") {
            let u: f32 = rng.random();
            if u < 0.6 {
                "One"
            } else if u < 0.9 {
                "Two"
            } else {
                "Three"
            }
            .to_owned()
        } else if matches!(first, "is" | "are" | "does" | "do" | "can" | "was") {
            if rng.random::<bool>() { "Yes" } else { "No" }.to_owned()
        } else if has("colour") || has("color") {
            BLIND_COLOURS[rng.random_range(0..BLIND_COLOURS.len())].to_owned()
        } else if has("made") {
            BLIND_MATERIALS[rng.random_range(0..BLIND_MATERIALS.len())].to_owned()
        } else if has("standing") {
            let on = category.and_then(|c| {
                c.placement.iter().find_map(|p| match p {
                    scope_core::priors::Placement::On(list) => list.first().cloned(),
                    _ => None,
                })
            });
            format!(
                "On the {}",
                on.unwrap_or_else(|| "floor".into()).replace('_', " ")
            )
        } else if first == "what"
            && category.is_none()
            && let Some(room) = room
        {
            self.commonest_in(room)
                .map_or_else(unknown, |c| format!("The {}", c.replace('_', " ")))
        } else {
            unknown()
        };
        vec![format!("Answer: {guess}")]
    }
}
