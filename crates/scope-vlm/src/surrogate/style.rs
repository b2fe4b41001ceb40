//! Answer styling: malformed answers and the style variation (markdown, preambles, case) that
//! exercises the parsers.

use super::Answerer;
use crate::request::CallKind;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

impl Answerer<'_> {
    pub(super) fn malformed(&self, kind: CallKind, rng: &mut ChaCha8Rng) -> String {
        let alt = rng.random::<bool>();
        match kind {
            CallKind::Potential => {
                "Semantic richness: Medium\nExplorability: High\nThe goal could be there.".into()
            }
            CallKind::Prefilter => "All of these objects could matter for the search.".into(),
            CallKind::DecisionGoat => {
                if alt {
                    format!(
                        "Snapshot {}, Object 0\nReason: it looks right.",
                        self.g.snapshots.len() + 2
                    )
                } else {
                    "I would keep exploring the house to find it.".into()
                }
            }
            CallKind::DecisionEqa => {
                if alt && !self.g.snapshots.is_empty() {
                    "Snapshot 0".into()
                } else {
                    "More exploration is needed.".into()
                }
            }
            CallKind::Validate => "It is hard to say from this picture.".into(),
            CallKind::AnswerJudge => "Mark: 9".into(),
            CallKind::BlindAnswer => "Answer:".into(),
        }
    }

    /// Markdown, a preamble or upper case, sometimes, as real models do.
    pub(super) fn style(&self, lines: Vec<String>, rng: &mut ChaCha8Rng) -> String {
        if rng.random::<f32>() >= self.p.style_variation {
            return lines.join("\n");
        }
        let mut lines = lines;
        match rng.random_range(0..4u32) {
            0 => {
                for l in &mut lines {
                    if let Some((a, b)) = l.split_once(": ") {
                        *l = format!("**{a}:** {b}");
                    } else {
                        *l = format!("**{l}**");
                    }
                }
            }
            1 => lines.insert(0, "Sure! Here is my answer based on the images.\n".into()),
            2 => {
                if let Some(first) = lines.first_mut() {
                    *first = first.to_uppercase();
                }
            }
            _ => {
                if let Some(first) = lines.first_mut() {
                    first.push('.');
                }
            }
        }
        lines.join("\n")
    }
}
