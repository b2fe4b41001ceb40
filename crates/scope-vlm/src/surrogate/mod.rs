//! The grounded surrogate VLM: answers every call kind in the same text format a real model
//! would, computed from the request's [`Grounding`] (what each image shows, from the renderer's
//! instance channel) plus commonsense priors (`P(category | room)` from HM3D).
//!
//! - **Noise** ([`NoiseProfile`]): misses (instances not seen, more often when small),
//!   hallucinations (the goal seen where it is not), score noise, overconfidence, malformed answers,
//!   and style variation (markdown, preambles, case) that exercises the parsers.
//! - **Latency**: log-normal per call kind with the reference's measured means times
//!   `time_scale`, slept with `tokio::time::sleep` (so paused-time tests run instantly).
//! - **Faults**: 429 with `Retry-After`, 500, hangs (timeouts), truncated bodies, drawn per
//!   attempt.
//! - **Blind answers** ([`CallKind::BlindAnswer`]): a guess from the question's wording and the
//!   priors alone (the request carries no reference answer, and the surrogate ignores one if it
//!   is there), so an unanswered question's fallback scores what a model that cannot see scores.
//! - **Determinism**: the answer and latency are functions of `(seed, request)` only
//!   ([`VlmRequest::surrogate_key`], which names images by id so the HTTP server gives the same
//!   answers); faults are functions of `(seed, request, attempt number)`.

mod blind;
mod commonsense;
mod decision;
mod latency;
mod potential;
mod style;
#[cfg(test)]
mod tests;
mod validate;

use crate::request::{
    CallKind, GoalGrounding, GoalKind, Grounding, ImageGrounding, ImageId, RequestHash, Usage,
    VlmRequest, VlmResponse,
};
use commonsense::norm_cat;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use scope_core::config::{NoiseProfile, SurrogateConfig};
use scope_core::priors::Priors;
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::sync::Mutex;
use std::time::Duration;

/// A fault the surrogate injects into one attempt.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Fault {
    /// 429 with this `Retry-After`.
    RateLimited(Duration),
    /// 500.
    Server,
    /// Hang for this long (the client times out).
    Hang(Duration),
    /// A body cut short.
    Truncated,
}

const STRUCTURE: &[&str] = &[
    "wall", "floor", "ceiling", "door", "doorway", "window", "rug", "carpet",
];

/// The grounded surrogate VLM.
#[derive(Debug)]
pub struct Surrogate {
    cfg: SurrogateConfig,
    profile: NoiseProfile,
    attempts: Mutex<HashMap<RequestHash, u32>>,
}

impl Surrogate {
    /// A surrogate with the `[vlm.surrogate]` settings (the active profile is chosen there).
    pub fn new(cfg: &SurrogateConfig) -> Self {
        let profile = match cfg.profile {
            scope_core::config::NoiseProfileKind::Oracle => cfg.oracle.clone(),
            scope_core::config::NoiseProfileKind::Strong => cfg.strong.clone(),
            scope_core::config::NoiseProfileKind::Weak => cfg.weak.clone(),
        };
        Self {
            cfg: cfg.clone(),
            profile,
            attempts: Mutex::new(HashMap::new()),
        }
    }

    /// The configuration it runs with.
    pub fn config(&self) -> &SurrogateConfig {
        &self.cfg
    }

    fn rng(&self, key: &RequestHash, stream: &str, n: u32) -> ChaCha8Rng {
        let mut h = Sha256::new();
        h.update(self.cfg.seed.to_le_bytes());
        h.update(key.0);
        h.update(stream.as_bytes());
        h.update(n.to_le_bytes());
        ChaCha8Rng::from_seed(h.finalize().into())
    }

    /// The answer to a request, without latency or faults (deterministic).
    pub fn answer(&self, req: &VlmRequest) -> VlmResponse {
        let key = req.surrogate_key();
        let mut rng = self.rng(&key, "answer", 0);
        let text = Answerer {
            p: &self.profile,
            g: &req.grounding,
            priors: Priors::embedded(),
        }
        .answer(req.kind, &mut rng);
        VlmResponse {
            usage: Usage {
                prompt_tokens: req.estimated_prompt_tokens(),
                completion_tokens: (text.len() / 4 + 1) as u32,
            },
            text,
            model: self.cfg.model.clone(),
            finish_reason: Some("stop".into()),
        }
    }
}

struct Answerer<'a> {
    p: &'a NoiseProfile,
    g: &'a Grounding,
    priors: &'a Priors,
}

struct Seen {
    categories: Vec<(String, f32)>,
    floor_share: f32,
    door: bool,
    room: Option<String>,
}

impl Answerer<'_> {
    fn answer(&self, kind: CallKind, rng: &mut ChaCha8Rng) -> String {
        if rng.random::<f32>() < self.p.malformed_rate {
            return self.malformed(kind, rng);
        }
        let lines = match kind {
            CallKind::Potential => self.potential(rng),
            CallKind::Prefilter => self.prefilter(rng),
            CallKind::DecisionGoat => self.decision_goat(rng),
            CallKind::DecisionEqa => self.decision_eqa(rng),
            CallKind::Validate => self.validate(rng),
            CallKind::AnswerJudge => self.judge(rng),
            CallKind::BlindAnswer => self.blind(rng),
        };
        self.style(lines, rng)
    }

    /// What the model "sees" in an image: visible instances minus misses.
    fn seen(&self, img: Option<&ImageGrounding>, rng: &mut ChaCha8Rng) -> Seen {
        let mut s = Seen {
            categories: Vec::new(),
            floor_share: 0.0,
            door: false,
            room: None,
        };
        let Some(img) = img else {
            return s;
        };
        s.room = img.room_type.clone();
        for v in &img.visible {
            let c = norm_cat(&v.category);
            if c == "floor" {
                s.floor_share += v.pixel_share;
                continue;
            }
            if c == "door" || c == "doorway" {
                s.door = true;
                continue;
            }
            if STRUCTURE.contains(&c.as_str()) {
                continue;
            }
            // Small things are missed more: miss probability rises as the share falls below 1%.
            let small = (0.01 / v.pixel_share.max(1e-5)).clamp(1.0, 3.0);
            if rng.random::<f32>() < (self.p.miss_rate * small).min(1.0) {
                continue;
            }
            s.categories.push((c, v.pixel_share));
        }
        s
    }

    fn goal(&self) -> GoalGrounding {
        self.g.goal.clone().unwrap_or(GoalGrounding {
            kind: GoalKind::Object,
            category: "object".into(),
            instance: None,
        })
    }

    fn image(&self, id: Option<ImageId>) -> Option<&ImageGrounding> {
        id.and_then(|i| self.g.image(i))
    }
}
