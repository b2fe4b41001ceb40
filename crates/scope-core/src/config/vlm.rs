//! The VLM boundary (`[vlm]`): the backend and image settings, the `openai` backend, the
//! grounded surrogate with its noise profiles and fault injection, the gateway, and the model
//! prices.

use super::{ConfigError, check, seconds, unit};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Which backend answers VLM calls.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum VlmBackendKind {
    /// The grounded surrogate VLM, in process (the embedded default).
    Surrogate,
    /// Any OpenAI-compatible chat-completions server (`[vlm.openai]`).
    Openai,
}

/// How images are encoded for the VLM.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum VlmImageFormat {
    /// JPEG at `vlm.jpeg_quality` (~0.6 ms and ~20 kB for a 360² frame).
    Jpeg,
    /// PNG at the fast compression level (~0.7 ms, ~240 kB for a 360² frame).
    Png,
}

/// The surrogate's noise profile.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NoiseProfileKind {
    /// No misses, no hallucinations, no noise: answers from the grounding exactly.
    Oracle,
    /// A GPT-4o-like model.
    Strong,
    /// A small open model.
    Weak,
}

/// What the gateway's cassette does.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CassetteMode {
    /// No cassette.
    Off,
    /// Every answered exchange is appended to the cassette file.
    Record,
    /// Answers come only from the cassette; a miss is an error naming the request.
    Replay,
    /// Answer from the cassette when the request is there, otherwise call and record.
    RecordOrReplay,
}

/// The VLM boundary (crate `scope-vlm`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VlmConfig {
    /// Which backend answers calls.
    pub backend: VlmBackendKind,
    /// Directory with one template per call kind (`potential.j2` ...); empty = the templates
    /// embedded in the binary (copies of `prompts/`).
    pub prompts_dir: String,
    /// Encoding of images sent to the VLM.
    pub image_format: VlmImageFormat,
    /// Images are resized to this square size before encoding (pixels; METHOD.md §2: 360).
    pub image_size: u32,
    /// JPEG quality (1–100).
    pub jpeg_quality: u8,
    /// Most encoded images kept in the per-image-id cache.
    pub image_cache_entries: u32,
    /// Sampling temperature of navigation calls (METHOD.md §6: 0.7).
    pub temperature: f32,
    /// Nucleus sampling mass of navigation calls (0.95).
    pub top_p: f32,
    /// Most completion tokens per navigation call (4096).
    pub max_tokens: u32,
    /// Sampling temperature of the answer judge (METHOD.md §10: 0.2).
    pub judge_temperature: f32,
    /// Seed sent with answer-judge calls (1234).
    pub judge_seed: u64,
    /// The `openai` backend.
    pub openai: OpenAiConfig,
    /// The grounded surrogate VLM.
    pub surrogate: SurrogateConfig,
    /// The gateway every call goes through.
    pub gateway: GatewayConfig,
    /// Price per model name (USD per million tokens), for cost accounting; a model missing here
    /// costs 0 and is warned about once.
    pub prices: BTreeMap<String, ModelPrice>,
}

impl Default for VlmConfig {
    fn default() -> Self {
        let mut prices = BTreeMap::new();
        prices.insert(
            "gpt-4o-2024-11-20".to_owned(),
            ModelPrice {
                input_usd_per_mtok: 2.5,
                output_usd_per_mtok: 10.0,
            },
        );
        prices.insert(
            "gpt-4-1106-preview".to_owned(),
            ModelPrice {
                input_usd_per_mtok: 10.0,
                output_usd_per_mtok: 30.0,
            },
        );
        prices.insert(
            "scope-surrogate".to_owned(),
            ModelPrice {
                input_usd_per_mtok: 0.0,
                output_usd_per_mtok: 0.0,
            },
        );
        Self {
            backend: VlmBackendKind::Surrogate,
            prompts_dir: String::new(),
            image_format: VlmImageFormat::Jpeg,
            image_size: 360,
            jpeg_quality: 85,
            image_cache_entries: 4096,
            temperature: 0.7,
            top_p: 0.95,
            max_tokens: 4096,
            judge_temperature: 0.2,
            judge_seed: 1234,
            openai: OpenAiConfig::default(),
            surrogate: SurrogateConfig::default(),
            gateway: GatewayConfig::default(),
            prices,
        }
    }
}

/// Price of one model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct ModelPrice {
    /// USD per million prompt tokens.
    pub input_usd_per_mtok: f64,
    /// USD per million completion tokens.
    pub output_usd_per_mtok: f64,
}

/// The `openai` backend: any OpenAI-compatible chat-completions server.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OpenAiConfig {
    /// Base URL up to and including the API version (`https://api.openai.com/v1`); requests go
    /// to `{base_url}/chat/completions`.
    pub base_url: String,
    /// Model name sent with every request.
    pub model: String,
    /// Name of the environment variable holding the API key (the key itself is never in config,
    /// logs or files). An unset variable sends no `Authorization` header (local servers).
    pub api_key_env: String,
    /// TCP/TLS connect timeout (seconds).
    pub connect_timeout_s: f32,
    /// Whole-request timeout (seconds).
    pub request_timeout_s: f32,
    /// Image `detail` sent with every image part: `auto`, `low` or `high`.
    pub detail: String,
    /// Send the surrogate grounding as the extension field `scope` (only for `scope vlm-sim
    /// serve`; real servers may reject unknown fields).
    pub send_grounding: bool,
}

impl Default for OpenAiConfig {
    fn default() -> Self {
        Self {
            base_url: "https://api.openai.com/v1".to_owned(),
            model: "gpt-4o-2024-11-20".to_owned(),
            api_key_env: "OPENAI_API_KEY".to_owned(),
            connect_timeout_s: 10.0,
            request_timeout_s: 120.0,
            detail: "auto".to_owned(),
            send_grounding: false,
        }
    }
}

/// One noise profile of the surrogate VLM. Rates are probabilities in [0, 1].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct NoiseProfile {
    /// Probability that a visible instance is not seen (scaled up for small pixel shares).
    pub miss_rate: f32,
    /// Probability of seeing the goal where it is not (a false positive per image/choice).
    pub hallucination_rate: f32,
    /// Standard deviation of the noise added to potential scores (points on the 1–5 scale).
    pub score_noise: f32,
    /// Points (0–100 scale) added to stated confidences beyond the true odds.
    pub overconfidence: f32,
    /// Probability that an answer is malformed (missing field, out-of-range index, no choice).
    pub malformed_rate: f32,
    /// Probability that a well-formed answer comes with markdown, a preamble or odd case.
    pub style_variation: f32,
}

/// Fault injection of the surrogate (in process and over HTTP). Rates are per attempt.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FaultConfig {
    /// Probability of a 429 with `Retry-After`.
    pub rate_429: f32,
    /// The `Retry-After` sent with an injected 429 (seconds).
    pub retry_after_s: f32,
    /// Probability of a 500.
    pub rate_500: f32,
    /// Probability that the call hangs for `hang_s` (a timeout for the client).
    pub rate_timeout: f32,
    /// Probability of a truncated response body.
    pub rate_truncated: f32,
    /// How long an injected timeout hangs (seconds, not scaled by the time scale).
    pub hang_s: f32,
}

impl Default for FaultConfig {
    fn default() -> Self {
        Self {
            rate_429: 0.0,
            retry_after_s: 2.0,
            rate_500: 0.0,
            rate_timeout: 0.0,
            rate_truncated: 0.0,
            hang_s: 600.0,
        }
    }
}

/// The grounded surrogate VLM.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SurrogateConfig {
    /// Model name it reports (and the price-table key).
    pub model: String,
    /// Seed; with the request it fixes every answer, latency and fault.
    pub seed: u64,
    /// Which noise profile answers.
    pub profile: NoiseProfileKind,
    /// Multiplies every latency (1.0 = the measured latencies of the reference, 0 = instant).
    pub time_scale: f32,
    /// Log-normal shape of the latency distributions (sigma of the log).
    pub latency_sigma: f32,
    /// Mean latency of a decision call, GOAT or A-EQA (seconds; measured 11.5).
    pub latency_decision_s: f32,
    /// Mean latency of a potential call (seconds; measured 4.7).
    pub latency_potential_s: f32,
    /// Mean latency of a prefilter call (seconds; measured 1.7).
    pub latency_prefilter_s: f32,
    /// Mean latency of a validate call (seconds; measured 3.4).
    pub latency_validate_s: f32,
    /// Mean latency of an answer-judge call (seconds; not measured, assumed 2.0).
    pub latency_judge_s: f32,
    /// Mean latency of a blind-answer call, the question alone with no images (seconds; not
    /// measured, assumed 2.0 like the judge's, another short text-only call).
    pub latency_blind_s: f32,
    /// The `oracle` profile.
    pub oracle: NoiseProfile,
    /// The `strong` profile.
    pub strong: NoiseProfile,
    /// The `weak` profile.
    pub weak: NoiseProfile,
    /// Fault injection.
    pub faults: FaultConfig,
}

impl Default for SurrogateConfig {
    fn default() -> Self {
        Self {
            model: "scope-surrogate".to_owned(),
            seed: 0,
            profile: NoiseProfileKind::Strong,
            time_scale: 0.01,
            latency_sigma: 0.4,
            latency_decision_s: 11.5,
            latency_potential_s: 4.7,
            latency_prefilter_s: 1.7,
            latency_validate_s: 3.4,
            latency_judge_s: 2.0,
            latency_blind_s: 2.0,
            oracle: NoiseProfile::default(),
            strong: NoiseProfile {
                miss_rate: 0.1,
                hallucination_rate: 0.05,
                score_noise: 0.4,
                overconfidence: 5.0,
                malformed_rate: 0.02,
                style_variation: 0.3,
            },
            weak: NoiseProfile {
                miss_rate: 0.3,
                hallucination_rate: 0.15,
                score_noise: 1.0,
                overconfidence: 20.0,
                malformed_rate: 0.1,
                style_variation: 0.5,
            },
            faults: FaultConfig::default(),
        }
    }
}

/// The gateway shared by all episodes of a process.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GatewayConfig {
    /// Most calls in flight at once, over all episodes.
    pub max_concurrent: u32,
    /// Requests-per-minute bucket (0 = unlimited).
    pub requests_per_minute: u32,
    /// Tokens-per-minute bucket, prompt + completion (0 = unlimited).
    pub tokens_per_minute: u32,
    /// Most attempts per call (first try included).
    pub max_attempts: u32,
    /// First retry backoff (seconds); doubles per attempt.
    pub backoff_base_s: f32,
    /// Longest backoff (seconds).
    pub backoff_max_s: f32,
    /// Jitter fraction in [0, 1]: a backoff b becomes uniform in [b·(1−j), b].
    pub backoff_jitter: f32,
    /// Longest `Retry-After` honoured (seconds); longer ones are clamped.
    pub retry_after_max_s: f32,
    /// Consecutive failures that open the circuit breaker (0 = no breaker).
    pub breaker_failures: u32,
    /// How long the breaker stays open before one probe call may pass (seconds).
    pub breaker_open_s: f32,
    /// Timeout of one attempt (seconds).
    pub attempt_timeout_s: f32,
    /// Deadline of one call, retries and waits included (seconds).
    pub call_deadline_s: f32,
    /// What the cassette does.
    pub cassette: CassetteMode,
    /// Cassette file (JSON lines); required unless `cassette = "off"`.
    pub cassette_path: String,
}

impl Default for GatewayConfig {
    fn default() -> Self {
        Self {
            max_concurrent: 64,
            requests_per_minute: 0,
            tokens_per_minute: 0,
            max_attempts: 6,
            backoff_base_s: 0.5,
            backoff_max_s: 30.0,
            backoff_jitter: 0.5,
            retry_after_max_s: 60.0,
            breaker_failures: 10,
            breaker_open_s: 20.0,
            attempt_timeout_s: 120.0,
            call_deadline_s: 900.0,
            cassette: CassetteMode::Off,
            cassette_path: String::new(),
        }
    }
}

impl VlmConfig {
    /// The active noise profile.
    pub fn noise_profile(&self) -> &NoiseProfile {
        match self.surrogate.profile {
            NoiseProfileKind::Oracle => &self.surrogate.oracle,
            NoiseProfileKind::Strong => &self.surrogate.strong,
            NoiseProfileKind::Weak => &self.surrogate.weak,
        }
    }

    /// Checks the `[vlm]` section.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the first offending key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check(
            "vlm.image_size",
            self.image_size,
            (16..=4096).contains(&self.image_size),
            "must be in [16, 4096]",
        )?;
        check(
            "vlm.jpeg_quality",
            self.jpeg_quality,
            (1..=100).contains(&self.jpeg_quality),
            "must be in [1, 100]",
        )?;
        check(
            "vlm.temperature",
            self.temperature,
            (0.0..=2.0).contains(&self.temperature),
            "must be in [0, 2]",
        )?;
        check(
            "vlm.judge_temperature",
            self.judge_temperature,
            (0.0..=2.0).contains(&self.judge_temperature),
            "must be in [0, 2]",
        )?;
        check(
            "vlm.top_p",
            self.top_p,
            self.top_p > 0.0 && self.top_p <= 1.0,
            "must be in (0, 1]",
        )?;
        check(
            "vlm.max_tokens",
            self.max_tokens,
            self.max_tokens >= 1,
            "must be at least 1",
        )?;
        let o = &self.openai;
        check(
            "vlm.openai.base_url",
            &o.base_url,
            o.base_url.starts_with("http://") || o.base_url.starts_with("https://"),
            "must start with http:// or https://",
        )?;
        check(
            "vlm.openai.detail",
            &o.detail,
            matches!(o.detail.as_str(), "auto" | "low" | "high"),
            "must be auto, low or high",
        )?;
        seconds(
            "vlm.openai.connect_timeout_s",
            f64::from(o.connect_timeout_s),
            false,
        )?;
        seconds(
            "vlm.openai.request_timeout_s",
            f64::from(o.request_timeout_s),
            false,
        )?;
        let s = &self.surrogate;
        check(
            "vlm.surrogate.time_scale",
            s.time_scale,
            s.time_scale.is_finite() && s.time_scale >= 0.0,
            "must be >= 0",
        )?;
        check(
            "vlm.surrogate.latency_sigma",
            s.latency_sigma,
            (0.0..=3.0).contains(&s.latency_sigma),
            "must be in [0, 3]",
        )?;
        for (key, v) in [
            ("vlm.surrogate.latency_decision_s", s.latency_decision_s),
            ("vlm.surrogate.latency_potential_s", s.latency_potential_s),
            ("vlm.surrogate.latency_prefilter_s", s.latency_prefilter_s),
            ("vlm.surrogate.latency_validate_s", s.latency_validate_s),
            ("vlm.surrogate.latency_judge_s", s.latency_judge_s),
            ("vlm.surrogate.latency_blind_s", s.latency_blind_s),
        ] {
            check(key, v, v.is_finite() && v >= 0.0, "must be >= 0")?;
        }
        for (name, p) in [
            ("oracle", &s.oracle),
            ("strong", &s.strong),
            ("weak", &s.weak),
        ] {
            unit(&format!("vlm.surrogate.{name}.miss_rate"), p.miss_rate)?;
            unit(
                &format!("vlm.surrogate.{name}.hallucination_rate"),
                p.hallucination_rate,
            )?;
            unit(
                &format!("vlm.surrogate.{name}.malformed_rate"),
                p.malformed_rate,
            )?;
            unit(
                &format!("vlm.surrogate.{name}.style_variation"),
                p.style_variation,
            )?;
            check(
                &format!("vlm.surrogate.{name}.score_noise"),
                p.score_noise,
                p.score_noise.is_finite() && p.score_noise >= 0.0,
                "must be >= 0",
            )?;
            check(
                &format!("vlm.surrogate.{name}.overconfidence"),
                p.overconfidence,
                (-100.0..=100.0).contains(&p.overconfidence),
                "must be in [-100, 100]",
            )?;
        }
        let f = &s.faults;
        unit("vlm.surrogate.faults.rate_429", f.rate_429)?;
        unit("vlm.surrogate.faults.rate_500", f.rate_500)?;
        unit("vlm.surrogate.faults.rate_timeout", f.rate_timeout)?;
        unit("vlm.surrogate.faults.rate_truncated", f.rate_truncated)?;
        check(
            "vlm.surrogate.faults.rate_truncated",
            f.rate_429 + f.rate_500 + f.rate_timeout + f.rate_truncated,
            f.rate_429 + f.rate_500 + f.rate_timeout + f.rate_truncated <= 1.0,
            "the four fault rates must sum to at most 1",
        )?;
        seconds(
            "vlm.surrogate.faults.retry_after_s",
            f64::from(f.retry_after_s),
            true,
        )?;
        seconds("vlm.surrogate.faults.hang_s", f64::from(f.hang_s), false)?;
        let g = &self.gateway;
        check(
            "vlm.gateway.max_concurrent",
            g.max_concurrent,
            g.max_concurrent >= 1,
            "must be at least 1",
        )?;
        check(
            "vlm.gateway.max_attempts",
            g.max_attempts,
            g.max_attempts >= 1,
            "must be at least 1",
        )?;
        seconds(
            "vlm.gateway.backoff_base_s",
            f64::from(g.backoff_base_s),
            false,
        )?;
        seconds(
            "vlm.gateway.backoff_max_s",
            f64::from(g.backoff_max_s),
            false,
        )?;
        check(
            "vlm.gateway.backoff_max_s",
            g.backoff_max_s,
            g.backoff_max_s >= g.backoff_base_s,
            "must be >= vlm.gateway.backoff_base_s",
        )?;
        unit("vlm.gateway.backoff_jitter", g.backoff_jitter)?;
        seconds(
            "vlm.gateway.retry_after_max_s",
            f64::from(g.retry_after_max_s),
            true,
        )?;
        seconds(
            "vlm.gateway.breaker_open_s",
            f64::from(g.breaker_open_s),
            false,
        )?;
        seconds(
            "vlm.gateway.attempt_timeout_s",
            f64::from(g.attempt_timeout_s),
            false,
        )?;
        seconds(
            "vlm.gateway.call_deadline_s",
            f64::from(g.call_deadline_s),
            false,
        )?;
        check(
            "vlm.gateway.cassette_path",
            &g.cassette_path,
            g.cassette == CassetteMode::Off || !g.cassette_path.trim().is_empty(),
            "must be set when vlm.gateway.cassette is not \"off\"",
        )?;
        for (model, p) in &self.prices {
            check(
                &format!("vlm.prices.\"{model}\""),
                format!("{p:?}"),
                p.input_usd_per_mtok >= 0.0 && p.output_usd_per_mtok >= 0.0,
                "prices must be >= 0",
            )?;
        }
        Ok(())
    }
}
