//! The layered configuration.
//!
//! A configuration is resolved in three layers, each overriding the one before:
//!
//! 1. the built-in defaults ([`ScopeConfig::default`], mirrored in `config/default.toml`),
//! 2. an optional TOML file (`--config FILE`),
//! 3. `--set section.key=value` overrides, in order (the value is read as a TOML value —
//!    `--set agent.hfov_deg=90`, `--set scene.min_rooms=5` — and as a plain string when it is not
//!    valid TOML).
//!
//! Every section rejects unknown keys, and the error names the key, the section and the layer it
//! came from. After the layers are merged, [`ScopeConfig::validate`] checks the values (ranges,
//! orderings) and names the offending key. Sections are added by the crates that own the
//! behaviour; every field carries a doc comment with its unit.

use serde::{Deserialize, Serialize, de::DeserializeOwned};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Errors resolving a configuration. Every variant names where the bad value came from.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The config file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The config file is not valid TOML.
    #[error("config file {path} is not valid TOML: {message}")]
    Syntax {
        /// The file.
        path: PathBuf,
        /// The parser's message (with line and column).
        message: String,
    },
    /// A layer set a key that does not exist or a value of the wrong type.
    #[error("{origin}: key `{key}`: {message}")]
    Field {
        /// Where the value came from: the file path or `--set <arg>`.
        origin: String,
        /// The dotted key path (`agent.hfov_deg`).
        key: String,
        /// What is wrong with it.
        message: String,
    },
    /// A `--set` argument that is not of the form `section.key=value`.
    #[error("--set {arg}: expected `section.key=value`")]
    BadOverride {
        /// The argument as given.
        arg: String,
    },
    /// A value with the right type but outside its allowed range.
    #[error("config key `{key}` = {value}: {message}")]
    Invalid {
        /// The dotted key path.
        key: String,
        /// The offending value, printed.
        value: String,
        /// The rule it breaks.
        message: String,
    },
}

/// The whole configuration of SCOPE-rs, one section per concern.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct ScopeConfig {
    /// The agent's body and camera (METHOD.md §1–§2).
    pub agent: AgentConfig,
    /// The navigable grid and geodesics of the embedded simulator.
    pub navigation: NavigationConfig,
    /// The procedural house generator.
    pub scene: SceneConfig,
    /// The renderer's shading.
    pub render: RenderConfig,
    /// The GOAT-style and A-EQA-style episode generators and the dataset loaders.
    pub episodes: EpisodesConfig,
    /// The VLM boundary: backend, prompts, images, surrogate, gateway, prices (DESIGN.md "The
    /// VLM boundary", METHOD.md §6–§10).
    pub vlm: VlmConfig,
    /// Mapping and memory: voxel volume, frontiers, objects, snapshots, planning (METHOD.md
    /// §3–§5).
    pub map: MapConfig,
    /// The navigation method: potentials, graph, policy, validator, variants (METHOD.md §6–§9,
    /// §11; crate `scope-agent`).
    pub method: MethodConfig,
    /// The actor runtime: scheduling, episode rules, observation pattern, transport, fault
    /// injection (crate `scope-runtime`, METHOD.md §1–§2, DESIGN.md "Actors").
    pub runtime: RuntimeConfig,
    /// Evaluation metrics (crate `scope-eval`, METHOD.md §10).
    pub eval: EvalConfig,
    /// The evaluation daemon `scope serve` (crate `scope-serve`; config/daemon.toml).
    pub daemon: DaemonConfig,
    /// Tracing and metrics exporters: OTLP, histogram buckets (DESIGN.md "Observability").
    pub telemetry: TelemetryConfig,
}

/// The agent's body and camera.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AgentConfig {
    /// Radius of the agent's cylinder (metres); obstacles are inflated by it for navigation.
    pub radius_m: f32,
    /// Height of the camera above the floor (metres).
    pub camera_height_m: f32,
    /// Camera pitch (degrees; negative looks down).
    pub camera_tilt_deg: f32,
    /// Horizontal field of view of the observation camera (degrees).
    pub hfov_deg: f32,
    /// Observation image width (pixels). The paper renders 1280².
    pub image_width: u32,
    /// Observation image height (pixels).
    pub image_height: u32,
    /// Longest hop of one navigation step along the planned path (metres).
    pub max_hop_m: f32,
}

impl Default for AgentConfig {
    fn default() -> Self {
        Self {
            radius_m: 0.18,
            camera_height_m: 1.5,
            camera_tilt_deg: -30.0,
            hfov_deg: 120.0,
            image_width: 1280,
            image_height: 1280,
            max_hop_m: 1.0,
        }
    }
}

/// The navigable grid of the embedded simulator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NavigationConfig {
    /// Side of one grid cell (metres).
    pub cell_m: f32,
    /// Obstacles are solids whose vertical extent overlaps [floor + `obstacle_min_height_m`,
    /// floor + `obstacle_max_height_m`] (metres): lower things (rugs) are walked over, higher
    /// things (wall cabinets, lamps hanging) are walked under.
    pub obstacle_min_height_m: f32,
    /// Upper end of the obstacle band above the floor (metres).
    pub obstacle_max_height_m: f32,
    /// Farthest a point may be from the navigable area and still snap onto it (metres).
    pub snap_radius_m: f32,
    /// Navigable islands smaller than this (m², area of cell centres) are dropped: pockets
    /// between furniture where the agent's centre fits but which it cannot leave. The largest
    /// island is always kept. 0 keeps every island.
    pub min_island_m2: f32,
}

impl Default for NavigationConfig {
    fn default() -> Self {
        Self {
            cell_m: 0.05,
            obstacle_min_height_m: 0.05,
            obstacle_max_height_m: 1.6,
            snap_radius_m: 2.0,
            min_island_m2: 0.1,
        }
    }
}

/// The procedural house generator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SceneConfig {
    /// Smallest floor area of a generated house (m²).
    pub min_area_m2: f32,
    /// Largest floor area of a generated house (m²).
    pub max_area_m2: f32,
    /// Fewest rooms of a generated house.
    pub min_rooms: u32,
    /// Most rooms of a generated house.
    pub max_rooms: u32,
    /// Smallest side of a room (metres).
    pub min_room_side_m: f32,
    /// Wall height (metres).
    pub wall_height_m: f32,
    /// Wall thickness (metres).
    pub wall_thickness_m: f32,
    /// Width of a door gap (metres).
    pub door_width_m: f32,
    /// A category is placed in a room with its prior P(present | room) times this factor
    /// (clamped to 1); larger values furnish rooms more densely.
    pub presence_scale: f32,
    /// Most instances of one category in one room.
    pub max_instances_per_room: u32,
    /// Most small objects placed on one receptacle.
    pub max_items_per_receptacle: u32,
    /// Height of the top of a door gap above the floor (metres); the door-frame lintel fills the
    /// wall from here to the ceiling.
    pub door_height_m: f32,
    /// Depth of the keep-clear zone in front of each door, on both sides (metres); no furniture
    /// stands in it.
    pub door_clearance_m: f32,
    /// A house with at least this many rooms gets a hallway that the other rooms open onto.
    pub hallway_min_rooms: u32,
    /// Narrowest hallway (metres); a generated hallway is up to 0.4 m wider.
    pub hallway_width_m: f32,
    /// Smallest typical room area (m²): a house of n rooms gets an area in
    /// [n × `room_area_min_m2`, n × `room_area_max_m2`] (clamped to the area range).
    pub room_area_min_m2: f32,
    /// Largest typical room area (m²), see `room_area_min_m2`.
    pub room_area_max_m2: f32,
    /// Largest ratio of the long to the short side of the house footprint.
    pub max_aspect_ratio: f32,
    /// Free floor kept between a `floor_middle` piece and the walls, on top of the agent's
    /// diameter (metres).
    pub middle_wall_gap_m: f32,
    /// Relative random scale of the priors' sizes: each object is scaled by a factor in
    /// [1 − `size_jitter`, 1 + `size_jitter`] (dimensionless).
    pub size_jitter: f32,
    /// Probability of each extra door (beyond the spanning tree that connects every room) that
    /// makes a loop; bathrooms never get extra doors.
    pub extra_door_prob: f32,
    /// Most chairs around one table (desks get one chair).
    pub max_seats_per_table: u32,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            min_area_m2: 60.0,
            max_area_m2: 200.0,
            min_rooms: 4,
            max_rooms: 10,
            min_room_side_m: 2.4,
            wall_height_m: 2.6,
            wall_thickness_m: 0.1,
            door_width_m: 0.9,
            presence_scale: 1.3,
            max_instances_per_room: 3,
            max_items_per_receptacle: 3,
            door_height_m: 2.1,
            door_clearance_m: 1.0,
            hallway_min_rooms: 6,
            hallway_width_m: 1.6,
            room_area_min_m2: 14.0,
            room_area_max_m2: 22.0,
            max_aspect_ratio: 1.8,
            middle_wall_gap_m: 0.6,
            size_jitter: 0.15,
            extra_door_prob: 0.3,
            max_seats_per_table: 6,
        }
    }
}

/// The renderer's shading model: Lambert with one directional light and an ambient term.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderConfig {
    /// Direction *towards* the light in the habitat frame (normalised when used).
    pub light_dir: [f32; 3],
    /// Ambient light fraction in [0, 1].
    pub ambient: f32,
    /// Strength of the procedural texture modulation in [0, 1] (0 = flat albedo).
    pub texture_strength: f32,
    /// Depth written for pixels that see no surface (metres; 0 is the habitat convention).
    pub miss_depth_m: f32,
    /// Farthest planar depth a camera ray is traced to (metres); surfaces beyond are misses.
    pub max_range_m: f32,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            light_dir: [0.35, 0.85, 0.4],
            ambient: 0.35,
            texture_strength: 0.25,
            miss_depth_m: 0.0,
            max_range_m: 100.0,
        }
    }
}

/// The episode generators and dataset loaders.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EpisodesConfig {
    /// GOAT episodes generated per house.
    pub goat_episodes_per_house: u32,
    /// Fewest subtasks of a GOAT episode.
    pub goat_min_subtasks: u32,
    /// Most subtasks of a GOAT episode.
    pub goat_max_subtasks: u32,
    /// Descriptions longer than this many words are dropped by the loader and never generated.
    pub description_max_words: u32,
    /// View points lie within this distance of the goal object's surface footprint (metres).
    pub view_point_radius_m: f32,
    /// Most view points written per goal instance.
    pub max_view_points: u32,
    /// A view point must see at least this fraction of the image covered by the goal object.
    pub min_view_coverage: f32,
    /// Image goals written per goal instance.
    pub image_goals_per_instance: u32,
    /// Image-goal image size (pixels, square), as in GOAT-Bench.
    pub image_goal_size: u32,
    /// A-EQA questions generated per house (the question kinds are cycled: object, attribute,
    /// state, spatial, counting, localisation, functional, world knowledge).
    pub aeqa_questions_per_house: u32,
    /// Two objects whose footprints are at most this far apart on the floor count as "next to"
    /// each other in descriptions and questions (metres).
    pub near_relation_m: f32,
    /// An object is called "large" (or "small") in a description when its linear size is at
    /// least this factor above (or below) its category's typical size (dimensionless, > 1).
    pub size_word_ratio: f32,
    /// Resolution of the low-resolution renders used to find view points and to measure image
    /// goals (pixels, square).
    pub visibility_render_size: u32,
    /// Candidate view points tried per goal instance (navigable cells sampled within
    /// `view_point_radius_m`; each one is rendered).
    pub view_point_candidates: u32,
    /// An image-goal picture is kept only when at least this fraction of the object is neither
    /// cropped nor hidden (GOAT-Bench's own pictures all show ≥ 0.7), in [0, 1].
    pub image_goal_min_object_coverage: f32,
}

impl Default for EpisodesConfig {
    fn default() -> Self {
        Self {
            goat_episodes_per_house: 4,
            goat_min_subtasks: 5,
            goat_max_subtasks: 10,
            description_max_words: 55,
            view_point_radius_m: 1.0,
            max_view_points: 12,
            min_view_coverage: 0.002,
            image_goals_per_instance: 3,
            image_goal_size: 512,
            aeqa_questions_per_house: 8,
            near_relation_m: 1.0,
            size_word_ratio: 1.08,
            visibility_render_size: 96,
            view_point_candidates: 24,
            image_goal_min_object_coverage: 0.7,
        }
    }
}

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
    /// JPEG at `vlm.jpeg_quality` (~3 ms and ~20 kB for a 360² frame).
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
        positive("vlm.openai.connect_timeout_s", o.connect_timeout_s)?;
        positive("vlm.openai.request_timeout_s", o.request_timeout_s)?;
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
        check(
            "vlm.surrogate.faults.retry_after_s",
            f.retry_after_s,
            f.retry_after_s.is_finite() && f.retry_after_s >= 0.0,
            "must be >= 0",
        )?;
        positive("vlm.surrogate.faults.hang_s", f.hang_s)?;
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
        positive("vlm.gateway.backoff_base_s", g.backoff_base_s)?;
        check(
            "vlm.gateway.backoff_max_s",
            g.backoff_max_s,
            g.backoff_max_s >= g.backoff_base_s,
            "must be >= vlm.gateway.backoff_base_s",
        )?;
        unit("vlm.gateway.backoff_jitter", g.backoff_jitter)?;
        check(
            "vlm.gateway.retry_after_max_s",
            g.retry_after_max_s,
            g.retry_after_max_s.is_finite() && g.retry_after_max_s >= 0.0,
            "must be >= 0",
        )?;
        positive("vlm.gateway.breaker_open_s", g.breaker_open_s)?;
        positive("vlm.gateway.attempt_timeout_s", g.attempt_timeout_s)?;
        positive("vlm.gateway.call_deadline_s", g.call_deadline_s)?;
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

/// Mapping and memory (crate `scope-map`, METHOD.md §3–§5): the free-space voxel volume, the
/// explored map, occupancy, and the sub-sections for frontiers, detection, snapshots and planning.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MapConfig {
    /// Side of one voxel and of one cell of the top-down maps (metres; METHOD.md §3: 0.1).
    pub voxel_m: f32,
    /// Bottom of the voxel volume relative to the floor (metres; −0.2).
    pub min_height_m: f32,
    /// Top of the voxel volume relative to the floor (metres; 3.5).
    pub max_height_m: f32,
    /// A voxel is carved free only when its centre is closer than this to the camera (planar
    /// depth along the camera's −z axis, metres; 3.0).
    pub max_range_m: f32,
    /// A voxel is carved free only when its centre lies more than this many voxels in front of the
    /// observed depth (voxels; 1.0).
    pub carve_margin_voxels: f32,
    /// Largest spacing between two marched rays at `max_range_m`, in voxels; sets the pixel stride
    /// of integration (`stride = ⌊spacing·voxel_m·fx / max_range_m⌋`, at least 1). Below 1/√2 ≈
    /// 0.707 every voxel whose cross-section lies fully in range is crossed by a ray (0.7).
    pub max_ray_spacing_voxels: f32,
    /// Free voxels carved within this horizontal distance of the camera mark their cell explored
    /// (metres; 1.7).
    pub explored_radius_m: f32,
    /// After each move, navigable cells within this distance of the agent are marked explored
    /// (metres; 0.7).
    pub move_explored_radius_m: f32,
    /// Radius of the start disc that is free and explored before the first frame (metres; 0.6).
    pub start_disc_radius_m: f32,
    /// Height above the floor of the slice that must be free for a cell to be navigable
    /// (metres; ~0.2).
    pub occupancy_height_m: f32,
    /// Height above the floor of the floor slice, which must NOT be free for a cell to be
    /// navigable (metres; −0.1, the voxel just below the floor surface).
    pub floor_slice_height_m: f32,
    /// Side of the square map allocated around the start (metres); the map grows by itself when a
    /// frame reaches beyond it.
    pub initial_extent_m: f32,
    /// Extra room added on each side when the map grows (metres).
    pub grow_margin_m: f32,
    /// Largest side the map may grow to (metres); a frame that would need more is an error.
    pub max_extent_m: f32,
    /// Frontiers (METHOD.md §4).
    pub frontier: FrontierConfig,
    /// Object detection from the instance channel (METHOD.md §5).
    pub detection: DetectionConfig,
    /// Memory snapshots (METHOD.md §5).
    pub snapshot: SnapshotConfig,
    /// Path planning on the agent's own map (issue 3 §5).
    pub planning: PlanningConfig,
}

impl Default for MapConfig {
    fn default() -> Self {
        Self {
            voxel_m: 0.1,
            min_height_m: -0.2,
            max_height_m: 3.5,
            max_range_m: 3.0,
            carve_margin_voxels: 1.0,
            max_ray_spacing_voxels: 0.7,
            explored_radius_m: 1.7,
            move_explored_radius_m: 0.7,
            start_disc_radius_m: 0.6,
            occupancy_height_m: 0.2,
            floor_slice_height_m: -0.1,
            initial_extent_m: 24.0,
            grow_margin_m: 6.0,
            max_extent_m: 200.0,
            frontier: FrontierConfig::default(),
            detection: DetectionConfig::default(),
            snapshot: SnapshotConfig::default(),
            planning: PlanningConfig::default(),
        }
    }
}

/// Frontier extraction, clustering, tracking and navigation points (METHOD.md §4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FrontierConfig {
    /// A navigable island cell is a frontier cell when at least this many of its 8 neighbours are
    /// unexplored (cells; 8 = all of them).
    pub unexplored_neighbours: u32,
    /// Clusters (4-connected) with fewer cells are dropped (cells; 20).
    pub min_cells: u32,
    /// A cluster spanning more than this angle around the agent is split into
    /// ⌊span / max_span⌋ + 1 angular parts (degrees; 150).
    pub max_span_deg: f32,
    /// A new region with IoU above this to an old frontier is the same frontier (0.95).
    pub same_iou: f32,
    /// ... or when the two differ by at most this many cells (cells; 3).
    pub same_max_diff_cells: u32,
    /// Splits and merges keep the old frontiers when the IoUs sum above this (0.95).
    pub split_merge_iou_sum: f32,
    /// Edge cells (navigation point candidates) have at least this many unexplored neighbours (4).
    pub edge_min_unexplored: u32,
    /// ... and at most this many (6).
    pub edge_max_unexplored: u32,
    /// Edge cells farther than this from the frontier region are not candidates (metres).
    pub nav_point_search_m: f32,
    /// Candidates whose alignment (cosine to the frontier direction) is within this of the best
    /// are equally aligned; the nearest to the agent among them wins (dimensionless).
    pub nav_point_alignment_tolerance: f32,
    /// The navigation point is pushed to a cell at least this far from any obstacle cell (metres).
    pub nav_point_clearance_m: f32,
    /// Size of the frontier snapshot image requested from the world (pixels, square; 360).
    pub snapshot_size_px: u32,
}

impl Default for FrontierConfig {
    fn default() -> Self {
        Self {
            unexplored_neighbours: 8,
            min_cells: 20,
            max_span_deg: 150.0,
            same_iou: 0.95,
            same_max_diff_cells: 3,
            split_merge_iou_sum: 0.95,
            edge_min_unexplored: 4,
            edge_max_unexplored: 6,
            nav_point_search_m: 1.0,
            nav_point_alignment_tolerance: 0.05,
            nav_point_clearance_m: 0.3,
            snapshot_size_px: 360,
        }
    }
}

/// Object detection from the renderer's instance channel through a noise model (METHOD.md §5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectionConfig {
    /// Seed of the detection noise (the episode seed is mixed in by the caller).
    pub seed: u64,
    /// Masks covering less than this fraction of the image are never detected (fraction of the
    /// pixels; resolution independent).
    pub min_mask_fraction: f32,
    /// Miss probability of a mask at the minimum size (probability).
    pub miss_prob_at_min: f32,
    /// The miss probability falls as exp(−(a − a_min) / scale) with the mask's image fraction a
    /// (fraction of the pixels).
    pub miss_area_scale: f32,
    /// Probability that a detection is labelled with another category of its similarity group.
    pub confusion_prob: f32,
    /// Groups of categories that are confused with one another (priors' vocabulary).
    pub similar_categories: Vec<Vec<String>>,
    /// Categories never detected (structure and floor coverings).
    pub background_classes: Vec<String>,
    /// Detections whose back-projected centre is farther than this from the camera are dropped
    /// (metres; 3.5).
    pub max_distance_m: f32,
    /// Most mask pixels back-projected per detection (pixels; an even pixel stride is used).
    pub max_points_per_detection: u32,
    /// Merged object points are kept on a grid of this side (metres).
    pub point_grid_m: f32,
}

impl Default for DetectionConfig {
    fn default() -> Self {
        let groups: &[&[&str]] = &[
            &["chair", "armchair", "office_chair"],
            &["table", "dining_table", "coffee_table", "desk"],
            &["cabinet", "dresser", "nightstand", "wardrobe"],
            &["tv", "monitor"],
            &["oven", "microwave", "dishwasher"],
            &["washing_machine", "clothes_dryer"],
            &["kitchen_counter", "kitchen_island"],
            &["plant", "vase"],
            &["picture", "mirror"],
            &["bathtub", "shower"],
        ];
        Self {
            seed: 0,
            min_mask_fraction: 0.0005,
            miss_prob_at_min: 0.5,
            miss_area_scale: 0.005,
            confusion_prob: 0.05,
            similar_categories: groups
                .iter()
                .map(|g| g.iter().map(|s| (*s).to_owned()).collect())
                .collect(),
            background_classes: ["wall", "floor", "ceiling", "door", "rug", "carpet"]
                .iter()
                .map(|s| (*s).to_owned())
                .collect(),
            max_distance_m: 3.5,
            max_points_per_detection: 512,
            point_grid_m: 0.05,
        }
    }
}

/// Memory snapshots: bisecting 2-means over object centres (METHOD.md §5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SnapshotConfig {
    /// Snapshot images are kept at this square size (pixels; the VLM resolution, 360).
    pub image_size: u32,
    /// Lloyd iterations of each 2-means split.
    pub kmeans_iterations: u32,
}

impl Default for SnapshotConfig {
    fn default() -> Self {
        Self {
            image_size: 360,
            kmeans_iterations: 10,
        }
    }
}

/// Path planning on the agent's own map.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlanningConfig {
    /// Cells whose centre is within this distance of an obstacle cell's centre are blocked
    /// (metres; about the agent radius plus half a cell).
    pub inflation_m: f32,
    /// Observe points for a chosen object lie at this distance from it (metres; GOAT 1.5).
    pub observe_distance_m: f32,
    /// The same for A-EQA (metres; 0.75).
    pub observe_distance_aeqa_m: f32,
    /// A start or goal inside an inflated cell is moved to the nearest free cell within this
    /// distance (metres).
    pub snap_radius_m: f32,
}

impl Default for PlanningConfig {
    fn default() -> Self {
        Self {
            inflation_m: 0.2,
            observe_distance_m: 1.5,
            observe_distance_aeqa_m: 0.75,
            snap_radius_m: 1.0,
        }
    }
}

impl MapConfig {
    /// Checks the ranges of every `map.*` key.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the first offending key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        positive("map.voxel_m", self.voxel_m)?;
        check(
            "map.max_height_m",
            self.max_height_m,
            self.max_height_m > self.min_height_m + self.voxel_m,
            "must exceed map.min_height_m by more than one voxel",
        )?;
        let layers = ((self.max_height_m - self.min_height_m) / self.voxel_m).round();
        check(
            "map.max_height_m",
            self.max_height_m,
            layers <= 63.0,
            "the volume may hold at most 63 voxels per column (scope-map stores a column in one word)",
        )?;
        check(
            "map.occupancy_height_m",
            self.occupancy_height_m,
            self.occupancy_height_m >= self.min_height_m
                && self.occupancy_height_m < self.max_height_m,
            "must lie in [map.min_height_m, map.max_height_m)",
        )?;
        check(
            "map.floor_slice_height_m",
            self.floor_slice_height_m,
            self.floor_slice_height_m >= self.min_height_m
                && self.floor_slice_height_m < self.occupancy_height_m,
            "must lie in [map.min_height_m, map.occupancy_height_m)",
        )?;
        positive("map.max_range_m", self.max_range_m)?;
        check(
            "map.carve_margin_voxels",
            self.carve_margin_voxels,
            self.carve_margin_voxels >= 0.0,
            "must be >= 0",
        )?;
        positive("map.max_ray_spacing_voxels", self.max_ray_spacing_voxels)?;
        positive("map.explored_radius_m", self.explored_radius_m)?;
        check(
            "map.move_explored_radius_m",
            self.move_explored_radius_m,
            self.move_explored_radius_m >= 0.0,
            "must be >= 0",
        )?;
        check(
            "map.start_disc_radius_m",
            self.start_disc_radius_m,
            self.start_disc_radius_m >= 0.0,
            "must be >= 0",
        )?;
        positive("map.initial_extent_m", self.initial_extent_m)?;
        check(
            "map.max_extent_m",
            self.max_extent_m,
            self.max_extent_m >= self.initial_extent_m,
            "must be >= map.initial_extent_m",
        )?;
        check(
            "map.grow_margin_m",
            self.grow_margin_m,
            self.grow_margin_m >= self.max_range_m,
            "must be >= map.max_range_m",
        )?;
        let f = &self.frontier;
        check(
            "map.frontier.unexplored_neighbours",
            f.unexplored_neighbours,
            (1..=8).contains(&f.unexplored_neighbours),
            "must be in [1, 8]",
        )?;
        check(
            "map.frontier.max_span_deg",
            f.max_span_deg,
            f.max_span_deg > 0.0 && f.max_span_deg <= 360.0,
            "must be in (0, 360]",
        )?;
        unit("map.frontier.same_iou", f.same_iou)?;
        check(
            "map.frontier.split_merge_iou_sum",
            f.split_merge_iou_sum,
            f.split_merge_iou_sum > 0.0,
            "must be > 0",
        )?;
        check(
            "map.frontier.edge_max_unexplored",
            f.edge_max_unexplored,
            f.edge_max_unexplored >= f.edge_min_unexplored && f.edge_max_unexplored <= 8,
            "must be in [map.frontier.edge_min_unexplored, 8]",
        )?;
        check(
            "map.frontier.nav_point_search_m",
            f.nav_point_search_m,
            f.nav_point_search_m >= 0.0,
            "must be >= 0",
        )?;
        check(
            "map.frontier.nav_point_clearance_m",
            f.nav_point_clearance_m,
            f.nav_point_clearance_m >= 0.0,
            "must be >= 0",
        )?;
        check(
            "map.frontier.snapshot_size_px",
            f.snapshot_size_px,
            f.snapshot_size_px >= 16,
            "must be at least 16",
        )?;
        let d = &self.detection;
        unit("map.detection.min_mask_fraction", d.min_mask_fraction)?;
        unit("map.detection.miss_prob_at_min", d.miss_prob_at_min)?;
        positive("map.detection.miss_area_scale", d.miss_area_scale)?;
        unit("map.detection.confusion_prob", d.confusion_prob)?;
        positive("map.detection.max_distance_m", d.max_distance_m)?;
        check(
            "map.detection.max_points_per_detection",
            d.max_points_per_detection,
            d.max_points_per_detection >= 1,
            "must be at least 1",
        )?;
        positive("map.detection.point_grid_m", d.point_grid_m)?;
        let s = &self.snapshot;
        check(
            "map.snapshot.image_size",
            s.image_size,
            s.image_size >= 16,
            "must be at least 16",
        )?;
        check(
            "map.snapshot.kmeans_iterations",
            s.kmeans_iterations,
            s.kmeans_iterations >= 1,
            "must be at least 1",
        )?;
        let p = &self.planning;
        check(
            "map.planning.inflation_m",
            p.inflation_m,
            p.inflation_m >= 0.0,
            "must be >= 0",
        )?;
        positive("map.planning.observe_distance_m", p.observe_distance_m)?;
        positive(
            "map.planning.observe_distance_aeqa_m",
            p.observe_distance_aeqa_m,
        )?;
        check(
            "map.planning.snap_radius_m",
            p.snap_radius_m,
            p.snap_radius_m >= 0.0,
            "must be >= 0",
        )?;
        Ok(())
    }
}

/// How the agent explores (METHOD.md §11).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ExplorationKind {
    /// The VLM chooses among memory snapshots and frontiers (SCOPE, 3D-Mem and the ablations).
    Vlm,
    /// The nearest frontier is explored; the VLM is asked only whether a remembered object is
    /// the goal.
    NearestFrontier,
}

/// How a frontier's potential P is aggregated from a potential answer (METHOD.md §6).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PotentialAggregate {
    /// The model's own overall score (the reference; default).
    Model,
    /// The weighted mean of the three ratings (`weight_semantic`, `weight_explore`,
    /// `weight_goal`).
    WeightedMean,
}

/// What the policy is shown next to each frontier (METHOD.md §7).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PolicyValue {
    /// The exploration value E of the frontier's node (the paper; default).
    Exploration,
    /// Only P of the frontier's node (the reference code).
    Potential,
}

/// What an unclear validator verdict or a failed validate call counts as (METHOD.md §9).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum UnclearVerdict {
    /// CONFIRM (the reference; default).
    Confirm,
    /// REJECT.
    Reject,
}

/// How a run's episodes are scheduled.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Schedule {
    /// Up to `parallel_episodes` episodes at once, every call of a step in flight together.
    Concurrent,
    /// One episode at a time, one VLM call (or render) at a time, in the reference harness's
    /// order: the baseline every speed-up is measured against.
    Serial,
}

/// The actor runtime (crate `scope-runtime`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RuntimeConfig {
    /// Most episodes running at once (`concurrent` schedule).
    pub parallel_episodes: u32,
    /// `"concurrent"` or `"serial"`.
    pub schedule: Schedule,
    /// actix arbiters (threads) the episodes' actors are spread over (0 = one per core, at
    /// least 2).
    pub arbiters: u32,
    /// A subtask succeeds when the geodesic distance from the final position to the nearest goal
    /// view point is below this (metres; METHOD.md §1 uses 1.0, GOAT-Bench's own harness 0.25).
    pub success_distance_m: f32,
    /// Step budget per GOAT subtask: max(`step_budget_min`, `step_budget_area_factor`·√area).
    pub step_budget_min: u32,
    /// Factor on √(navigable area in m²) in the GOAT step budget.
    pub step_budget_area_factor: f32,
    /// Step budget of an A-EQA question.
    pub aeqa_step_budget: u32,
    /// Views observed at step 0 (centred on the heading).
    pub first_views: u32,
    /// Spacing of the step-0 views (degrees).
    pub first_view_spacing_deg: f32,
    /// Views observed at later steps (the forward view is integrated last).
    pub views: u32,
    /// Spacing of the later views (degrees).
    pub view_spacing_deg: f32,
    /// A frontier is given up after this many steps without getting 0.25 m closer to it.
    pub stall_steps: u32,
    /// A memory target counts as reached within this distance of its observe point (metres).
    pub arrive_distance_m: f32,
    /// The driver gives up on an episode when an awaited frame, grid or snapshot has not arrived
    /// after this long (seconds; a hung actor, never a slow VLM — calls have their own deadline).
    pub event_timeout_s: f64,
    /// Keep the agent's top-down map (occupancy, frontiers, potential layer, trajectory, goal)
    /// after every step: published for dashboards and, at each subtask's end, stored as a PNG
    /// with the subtask for reports (a grid copy a step and one PNG per subtask).
    pub live_map: bool,
    /// Pixels per map cell of the stored agent maps.
    pub map_px_per_cell: u32,
    /// iceoryx2 transport sizing.
    pub transport: TransportConfig,
    /// Fault injection for supervision tests (off by default).
    pub fault: RuntimeFaultConfig,
}

impl Default for RuntimeConfig {
    fn default() -> Self {
        Self {
            parallel_episodes: 4,
            schedule: Schedule::Concurrent,
            arbiters: 0,
            success_distance_m: 1.0,
            step_budget_min: 50,
            step_budget_area_factor: 2.0,
            aeqa_step_budget: 50,
            first_views: 7,
            first_view_spacing_deg: 40.0,
            views: 3,
            view_spacing_deg: 60.0,
            stall_steps: 3,
            arrive_distance_m: 0.3,
            event_timeout_s: 600.0,
            live_map: true,
            map_px_per_cell: 2,
            transport: TransportConfig::default(),
            fault: RuntimeFaultConfig::default(),
        }
    }
}

/// Sizing of the iceoryx2 services of one episode (DESIGN.md: size every service explicitly).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TransportConfig {
    /// Samples a frame subscriber buffers; when full, the publisher (the renderer) waits until
    /// one is taken — nothing is dropped. Every sample of a 1280² frame channel costs 18 MB of
    /// shared memory once touched, so keep this small.
    pub frame_buffer: u32,
    /// Samples a publisher may hold on loan (and a subscriber hold received) at once.
    pub max_loaned: u32,
    /// Samples a grid or image subscriber buffers.
    pub small_buffer: u32,
    /// RLIMIT_NOFILE is raised to at least this at start-up (each iceoryx2 port costs ~4 fds).
    pub fd_limit: u64,
    /// Largest occupancy grid a grid sample holds (cells; 640 000 = 80 m × 80 m at 0.1 m).
    pub max_grid_cells: u32,
}

impl Default for TransportConfig {
    fn default() -> Self {
        Self {
            frame_buffer: 1,
            max_loaned: 1,
            small_buffer: 4,
            fd_limit: 65536,
            max_grid_cells: 640_000,
        }
    }
}

/// Injected failures, to test that an actor failure fails its episode only.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RuntimeFaultConfig {
    /// Index (in the run's queue, from 0) of the episode whose actor panics; -1 = none.
    pub panic_episode: i64,
    /// The actor that panics: `env`, `perception`, `frontiers`, `potential`, `policy`,
    /// `validator` or `driver`.
    pub panic_actor: String,
    /// The step at which it panics.
    pub panic_step: u32,
}

impl Default for RuntimeFaultConfig {
    fn default() -> Self {
        Self {
            panic_episode: -1,
            panic_actor: "perception".to_owned(),
            panic_step: 1,
        }
    }
}

impl RuntimeConfig {
    /// Checks the ranges of every `runtime.*` key.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the first offending key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check(
            "runtime.parallel_episodes",
            self.parallel_episodes,
            (1..=1024).contains(&self.parallel_episodes),
            "must be in 1..=1024",
        )?;
        positive("runtime.success_distance_m", self.success_distance_m)?;
        positive("runtime.arrive_distance_m", self.arrive_distance_m)?;
        check(
            "runtime.map_px_per_cell",
            self.map_px_per_cell,
            (1..=16).contains(&self.map_px_per_cell),
            "must be in 1..=16",
        )?;
        check(
            "runtime.step_budget_min",
            self.step_budget_min,
            self.step_budget_min >= 1,
            "must be at least 1",
        )?;
        check(
            "runtime.aeqa_step_budget",
            self.aeqa_step_budget,
            self.aeqa_step_budget >= 1,
            "must be at least 1",
        )?;
        check(
            "runtime.first_views",
            self.first_views,
            (1..=36).contains(&self.first_views),
            "must be in 1..=36",
        )?;
        check(
            "runtime.views",
            self.views,
            (1..=36).contains(&self.views),
            "must be in 1..=36",
        )?;
        check(
            "runtime.transport.frame_buffer",
            self.transport.frame_buffer,
            self.transport.frame_buffer >= 1,
            "must be at least 1",
        )?;
        check(
            "runtime.event_timeout_s",
            self.event_timeout_s,
            self.event_timeout_s.is_finite() && self.event_timeout_s > 0.0,
            "must be a positive number of seconds",
        )?;
        check(
            "runtime.transport.max_grid_cells",
            self.transport.max_grid_cells,
            self.transport.max_grid_cells >= 1024,
            "must be at least 1024",
        )?;
        check(
            "runtime.transport.max_loaned",
            self.transport.max_loaned,
            self.transport.max_loaned >= 1,
            "must be at least 1",
        )?;
        check(
            "runtime.transport.small_buffer",
            self.transport.small_buffer,
            self.transport.small_buffer >= 1,
            "must be at least 1",
        )?;
        const ACTORS: [&str; 7] = [
            "env",
            "perception",
            "frontiers",
            "potential",
            "policy",
            "validator",
            "driver",
        ];
        check(
            "runtime.fault.panic_actor",
            &self.fault.panic_actor,
            ACTORS.contains(&self.fault.panic_actor.as_str()),
            "must be one of env, perception, frontiers, potential, policy, validator, driver",
        )?;
        Ok(())
    }
}

/// The navigation method (crate `scope-agent`, METHOD.md §6–§9, §11): which components run and
/// every constant they use. The variants in `config/variants/` switch parts of it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MethodConfig {
    /// How the agent explores: `"vlm"` or `"nearest-frontier"`.
    pub exploration: ExplorationKind,
    /// Frontier potential estimation (§6).
    pub potential: PotentialConfig,
    /// The potential graph (§7).
    pub graph: GraphConfig,
    /// The decision policy (§8).
    pub policy: PolicyConfig,
    /// Self-reconsideration (§9).
    pub validator: ValidatorConfig,
}

impl Default for MethodConfig {
    fn default() -> Self {
        Self {
            exploration: ExplorationKind::Vlm,
            potential: PotentialConfig::default(),
            graph: GraphConfig::default(),
            policy: PolicyConfig::default(),
            validator: ValidatorConfig::default(),
        }
    }
}

/// Frontier potential estimation (METHOD.md §6). Ratings and scores are on the 1–5 scale.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PotentialConfig {
    /// Whether frontiers get a potential call at all (false: 3D-Mem, nearest-frontier).
    pub enabled: bool,
    /// Value of a `High` rating.
    pub rating_high: f32,
    /// Value of a `Medium` rating.
    pub rating_medium: f32,
    /// Value of a `Low` rating.
    pub rating_low: f32,
    /// Value of a missing rating, and of every field when the call fails for good.
    pub rating_missing: f32,
    /// Lowest score (scores and P are clamped to [`score_min`, `score_max`]).
    pub score_min: f32,
    /// Highest score.
    pub score_max: f32,
    /// How P is formed: `"model"` (the model's overall score) or `"weighted-mean"`.
    pub aggregate: PotentialAggregate,
    /// Weight of semantic richness in the weighted mean (normalised by the sum of weights).
    pub weight_semantic: f32,
    /// Weight of explorability in the weighted mean.
    pub weight_explore: f32,
    /// Weight of goal relevance in the weighted mean.
    pub weight_goal: f32,
    /// Cache per frontier only, never rescoring for a new goal (the reference's behaviour);
    /// false caches per (frontier, goal).
    pub reference_cache: bool,
    /// Potential calls per frontier, counting re-asks after a malformed answer (≥ 1).
    pub max_attempts: u32,
}

impl Default for PotentialConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            rating_high: 4.5,
            rating_medium: 3.0,
            rating_low: 1.5,
            rating_missing: 3.0,
            score_min: 1.0,
            score_max: 5.0,
            aggregate: PotentialAggregate::Model,
            weight_semantic: 1.0,
            weight_explore: 1.0,
            weight_goal: 1.0,
            reference_cache: false,
            max_attempts: 2,
        }
    }
}

/// The potential graph (METHOD.md §7): a 2D grid of nodes over the floor (habitat x, z).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GraphConfig {
    /// Whether estimates go through the graph (false: the policy sees the raw P of the latest
    /// estimate, or nothing when potentials are off).
    pub enabled: bool,
    /// Node cell side (metres).
    pub cell_m: f32,
    /// Radius R of an estimate's influence (metres): α = max(0, 1 − d/R).
    pub radius_m: f32,
    /// Value of a node no estimate has reached yet (1–5 scale).
    pub prior_value: f32,
    /// Decay a node towards `prior_value` by `decay_factor` per update event since it was last
    /// touched (the reference).
    pub decay: bool,
    /// Decay per update event (dimensionless, in (0, 1]).
    pub decay_factor: f32,
    /// Damp α after a node's first and third update (the reference).
    pub damping: bool,
    /// α factor once a node has had one update.
    pub damping_after_first: f32,
    /// α factor once a node has had three updates.
    pub damping_after_third: f32,
    /// Nodes within this distance of the agent get a visit each step (metres).
    pub visit_radius_m: f32,
    /// Weight of P in the exploration value E.
    pub weight_potential: f32,
    /// Weight of p_sem in E.
    pub weight_semantic: f32,
    /// Weight of p_explore in E.
    pub weight_explore: f32,
    /// Weight of p_goal in E.
    pub weight_goal: f32,
    /// Visit penalty γ: E is multiplied by max(`visit_floor`, 1/(1 + γ·visits)).
    pub visit_gamma: f32,
    /// Floor of the visit factor, in [0, 1].
    pub visit_floor: f32,
    /// What the policy sees next to a frontier: `"exploration"` (E) or `"potential"` (P).
    pub policy_value: PolicyValue,
}

impl Default for GraphConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            cell_m: 1.0,
            radius_m: 3.0,
            prior_value: 3.0,
            decay: true,
            decay_factor: 0.95,
            damping: true,
            damping_after_first: 0.7,
            damping_after_third: 0.5,
            visit_radius_m: 1.5,
            weight_potential: 0.5,
            weight_semantic: 0.0,
            weight_explore: 0.3,
            weight_goal: 0.2,
            visit_gamma: 0.5,
            visit_floor: 0.1,
            policy_value: PolicyValue::Exploration,
        }
    }
}

/// The decision policy (METHOD.md §8).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PolicyConfig {
    /// Decision calls per step, counting re-asks and reconsiderations (5 SCOPE, 3 3D-Mem).
    pub max_attempts: u32,
    /// Run the class prefilter call each step.
    pub prefilter: bool,
    /// Classes the prefilter keeps.
    pub prefilter_top_k: u32,
    /// Show frontiers as images (false: a text description — visible classes, distance,
    /// direction).
    pub frontier_images: bool,
    /// In a text description, classes covering less of the frontier image than this fraction
    /// are left out (in [0, 1]).
    pub frontier_text_min_share: f32,
    /// Most classes named in a frontier's text description.
    pub frontier_text_max_classes: u32,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            max_attempts: 5,
            prefilter: true,
            prefilter_top_k: 10,
            frontier_images: true,
            frontier_text_min_share: 0.01,
            frontier_text_max_classes: 6,
        }
    }
}

/// Self-reconsideration (METHOD.md §9).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ValidatorConfig {
    /// Validate snapshot-object choices.
    pub enabled: bool,
    /// A choice rejected this many times is accepted without validation when picked again.
    pub accept_after_rejections: u32,
    /// What an unclear verdict or a failed call counts as: `"confirm"` or `"reject"`.
    pub unclear_verdict: UnclearVerdict,
    /// Notes for the policy after the 1st, 2nd, 3rd... rejection in a step (the last one repeats);
    /// `{class}` is replaced by the rejected object's class.
    pub reject_notes: Vec<String>,
}

impl Default for ValidatorConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            accept_after_rejections: 3,
            unclear_verdict: UnclearVerdict::Confirm,
            reject_notes: vec![
                "Your previous choice ({class}) was checked and rejected: it does not seem to be the goal. Reconsider all options.".into(),
                "The {class} you chose was rejected again: that class was not suitable. Choose a different object or a frontier.".into(),
                "Your choices were rejected several times. Make your best choice.".into(),
            ],
        }
    }
}

impl MethodConfig {
    /// Checks the ranges of every `method.*` key.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the first offending key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let p = &self.potential;
        for (k, v) in [
            ("method.potential.rating_high", p.rating_high),
            ("method.potential.rating_medium", p.rating_medium),
            ("method.potential.rating_low", p.rating_low),
            ("method.potential.rating_missing", p.rating_missing),
        ] {
            check(
                k,
                v,
                v >= p.score_min && v <= p.score_max,
                "must lie in [score_min, score_max]",
            )?;
        }
        check(
            "method.potential.score_max",
            p.score_max,
            p.score_min.is_finite() && p.score_max.is_finite() && p.score_max > p.score_min,
            "must exceed method.potential.score_min",
        )?;
        for (k, v) in [
            ("method.potential.weight_semantic", p.weight_semantic),
            ("method.potential.weight_explore", p.weight_explore),
            ("method.potential.weight_goal", p.weight_goal),
        ] {
            check(k, v, v.is_finite() && v >= 0.0, "must be >= 0")?;
        }
        check(
            "method.potential.weight_goal",
            p.weight_goal,
            p.weight_semantic + p.weight_explore + p.weight_goal > 0.0,
            "the three rating weights must not all be 0",
        )?;
        check(
            "method.potential.max_attempts",
            p.max_attempts,
            p.max_attempts >= 1,
            "must be at least 1",
        )?;
        let g = &self.graph;
        positive("method.graph.cell_m", g.cell_m)?;
        positive("method.graph.radius_m", g.radius_m)?;
        check(
            "method.graph.visit_radius_m",
            g.visit_radius_m,
            g.visit_radius_m.is_finite() && g.visit_radius_m >= 0.0,
            "must be >= 0",
        )?;
        check(
            "method.graph.prior_value",
            g.prior_value,
            g.prior_value >= p.score_min && g.prior_value <= p.score_max,
            "must lie in [method.potential.score_min, method.potential.score_max]",
        )?;
        check(
            "method.graph.decay_factor",
            g.decay_factor,
            g.decay_factor > 0.0 && g.decay_factor <= 1.0,
            "must be in (0, 1]",
        )?;
        unit("method.graph.damping_after_first", g.damping_after_first)?;
        unit("method.graph.damping_after_third", g.damping_after_third)?;
        for (k, v) in [
            ("method.graph.weight_potential", g.weight_potential),
            ("method.graph.weight_semantic", g.weight_semantic),
            ("method.graph.weight_explore", g.weight_explore),
            ("method.graph.weight_goal", g.weight_goal),
            ("method.graph.visit_gamma", g.visit_gamma),
        ] {
            check(k, v, v.is_finite() && v >= 0.0, "must be >= 0")?;
        }
        check(
            "method.graph.weight_goal",
            g.weight_goal,
            g.weight_potential + g.weight_semantic + g.weight_explore + g.weight_goal > 0.0,
            "the four exploration weights must not all be 0",
        )?;
        unit("method.graph.visit_floor", g.visit_floor)?;
        let q = &self.policy;
        check(
            "method.policy.max_attempts",
            q.max_attempts,
            q.max_attempts >= 1,
            "must be at least 1",
        )?;
        check(
            "method.policy.prefilter_top_k",
            q.prefilter_top_k,
            q.prefilter_top_k >= 1,
            "must be at least 1",
        )?;
        unit(
            "method.policy.frontier_text_min_share",
            q.frontier_text_min_share,
        )?;
        let v = &self.validator;
        check(
            "method.validator.reject_notes",
            v.reject_notes.len(),
            !v.reject_notes.is_empty(),
            "needs at least one note",
        )?;
        Ok(())
    }
}

/// Evaluation metrics (crate `scope-eval`, METHOD.md §10).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalConfig {
    /// Equal-width confidence bins over [0, 100] % for the expected calibration error and the
    /// reliability diagram (METHOD.md §10: 10).
    pub success_bins: usize,
    /// Asks per answer-judge or blind-answer call of A-EQA scoring, counting re-asks after an
    /// unusable answer (at least 1).
    pub judge_max_asks: u32,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            success_bins: 10,
            judge_max_asks: 3,
        }
    }
}

impl EvalConfig {
    /// Checks the evaluation settings.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the offending key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check(
            "eval.success_bins",
            self.success_bins,
            (1..=1000).contains(&self.success_bins),
            "must be in 1..=1000",
        )?;
        check(
            "eval.judge_max_asks",
            self.judge_max_asks,
            (1..=20).contains(&self.judge_max_asks),
            "must be in 1..=20",
        )
    }
}

/// The evaluation daemon (`scope serve`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DaemonConfig {
    /// Address the HTTP API and dashboard listen on (`host:port`; port 0 picks a free one).
    /// Anything but a loopback address requires a bearer token (see `token_env`).
    pub bind: String,
    /// The SQLite result store the daemon's runs live in.
    pub db: PathBuf,
    /// Name of the environment variable holding the bearer token. Required (non-empty) when
    /// `bind` is not loopback; when set it is checked on every request except `/healthz`.
    pub token_env: String,
    /// Largest accepted request body (bytes).
    pub max_body_bytes: usize,
    /// Runs executing at once; further submitted runs wait in the queue.
    pub max_running_runs: u32,
    /// Largest number of episodes one submitted run may ask for.
    pub max_episodes_per_run: u32,
    /// Largest number of seeds one submission may ask for.
    pub max_seeds: u32,
    /// On SIGTERM/SIGINT: how long in-flight episodes may take to finish and be recorded before
    /// the daemon exits anyway (seconds; episodes cut off are redone on restart).
    pub drain_timeout_s: f64,
    /// Events buffered per live-event (SSE) subscriber before a slow one misses some.
    pub event_buffer: usize,
    /// Pixels per map cell of the live map images.
    pub map_px_per_cell: u32,
    /// Recent errors kept for the dashboard.
    pub recent_errors: usize,
}

impl Default for DaemonConfig {
    fn default() -> Self {
        Self {
            bind: "127.0.0.1:8642".to_owned(),
            db: PathBuf::from("results/daemon.db"),
            token_env: "SCOPE_DAEMON_TOKEN".to_owned(),
            max_body_bytes: 64 * 1024,
            max_running_runs: 2,
            max_episodes_per_run: 10_000,
            max_seeds: 50,
            drain_timeout_s: 120.0,
            event_buffer: 1024,
            map_px_per_cell: 2,
            recent_errors: 50,
        }
    }
}

impl DaemonConfig {
    /// Checks the daemon settings.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the offending key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check(
            "daemon.bind",
            &self.bind,
            self.bind.parse::<std::net::SocketAddr>().is_ok(),
            "must be an `ip:port` socket address",
        )?;
        check(
            "daemon.max_body_bytes",
            self.max_body_bytes,
            (1024..=64 << 20).contains(&self.max_body_bytes),
            "must be in 1024..=67108864",
        )?;
        check(
            "daemon.max_running_runs",
            self.max_running_runs,
            self.max_running_runs >= 1,
            "must be at least 1",
        )?;
        check(
            "daemon.max_episodes_per_run",
            self.max_episodes_per_run,
            self.max_episodes_per_run >= 1,
            "must be at least 1",
        )?;
        check(
            "daemon.max_seeds",
            self.max_seeds,
            self.max_seeds >= 1,
            "must be at least 1",
        )?;
        check(
            "daemon.drain_timeout_s",
            self.drain_timeout_s,
            self.drain_timeout_s.is_finite() && self.drain_timeout_s >= 0.0,
            "must be a finite number of seconds >= 0",
        )?;
        check(
            "daemon.event_buffer",
            self.event_buffer,
            (16..=1 << 20).contains(&self.event_buffer),
            "must be in 16..=1048576",
        )?;
        check(
            "daemon.map_px_per_cell",
            self.map_px_per_cell,
            (1..=16).contains(&self.map_px_per_cell),
            "must be in 1..=16",
        )
    }
}

impl ScopeConfig {
    /// Resolves defaults ← `file` ← `overrides` (each `section.key=value`) and validates the
    /// result.
    ///
    /// # Errors
    /// [`ConfigError`] naming the file, the `--set` argument or the key that is wrong.
    pub fn load(file: Option<&Path>, overrides: &[String]) -> Result<Self, ConfigError> {
        let cfg: Self = load_layers(file, overrides)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks ranges and orderings that types cannot express.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the first offending key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let a = &self.agent;
        positive("agent.radius_m", a.radius_m)?;
        positive("agent.camera_height_m", a.camera_height_m)?;
        positive("agent.max_hop_m", a.max_hop_m)?;
        check(
            "agent.hfov_deg",
            a.hfov_deg,
            a.hfov_deg > 0.0 && a.hfov_deg < 180.0,
            "must be in (0, 180)",
        )?;
        check(
            "agent.camera_tilt_deg",
            a.camera_tilt_deg,
            a.camera_tilt_deg.abs() < 90.0,
            "must be in (-90, 90)",
        )?;
        check(
            "agent.image_width",
            a.image_width,
            a.image_width > 0,
            "must be at least 1",
        )?;
        check(
            "agent.image_height",
            a.image_height,
            a.image_height > 0,
            "must be at least 1",
        )?;
        let n = &self.navigation;
        positive("navigation.cell_m", n.cell_m)?;
        positive("navigation.snap_radius_m", n.snap_radius_m)?;
        check(
            "navigation.min_island_m2",
            n.min_island_m2,
            n.min_island_m2 >= 0.0,
            "must be >= 0",
        )?;
        check(
            "navigation.obstacle_max_height_m",
            n.obstacle_max_height_m,
            n.obstacle_max_height_m > n.obstacle_min_height_m,
            "must exceed navigation.obstacle_min_height_m",
        )?;
        let s = &self.scene;
        positive("scene.min_area_m2", s.min_area_m2)?;
        check(
            "scene.max_area_m2",
            s.max_area_m2,
            s.max_area_m2 >= s.min_area_m2,
            "must be >= scene.min_area_m2",
        )?;
        check(
            "scene.min_rooms",
            s.min_rooms,
            s.min_rooms >= 1,
            "must be at least 1",
        )?;
        check(
            "scene.max_rooms",
            s.max_rooms,
            s.max_rooms >= s.min_rooms,
            "must be >= scene.min_rooms",
        )?;
        positive("scene.min_room_side_m", s.min_room_side_m)?;
        positive("scene.wall_thickness_m", s.wall_thickness_m)?;
        check(
            "scene.wall_height_m",
            s.wall_height_m,
            s.wall_height_m > a.camera_height_m,
            "must exceed agent.camera_height_m",
        )?;
        check(
            "scene.door_width_m",
            s.door_width_m,
            s.door_width_m > 2.0 * a.radius_m && s.door_width_m < s.min_room_side_m,
            "must exceed the agent's diameter and be smaller than scene.min_room_side_m",
        )?;
        check(
            "scene.presence_scale",
            s.presence_scale,
            s.presence_scale >= 0.0,
            "must be >= 0",
        )?;
        check(
            "scene.door_height_m",
            s.door_height_m,
            s.door_height_m > 2.0 * a.radius_m && s.door_height_m < s.wall_height_m,
            "must be above the agent's diameter and below scene.wall_height_m",
        )?;
        positive("scene.door_clearance_m", s.door_clearance_m)?;
        check(
            "scene.hallway_width_m",
            s.hallway_width_m,
            s.hallway_width_m >= s.door_width_m + 0.5,
            "must be at least scene.door_width_m + 0.5",
        )?;
        positive("scene.room_area_min_m2", s.room_area_min_m2)?;
        check(
            "scene.room_area_max_m2",
            s.room_area_max_m2,
            s.room_area_max_m2 >= s.room_area_min_m2,
            "must be >= scene.room_area_min_m2",
        )?;
        check(
            "scene.max_aspect_ratio",
            s.max_aspect_ratio,
            s.max_aspect_ratio >= 1.0,
            "must be at least 1",
        )?;
        check(
            "scene.middle_wall_gap_m",
            s.middle_wall_gap_m,
            s.middle_wall_gap_m >= 0.0,
            "must be >= 0",
        )?;
        check(
            "scene.size_jitter",
            s.size_jitter,
            (0.0..0.5).contains(&s.size_jitter),
            "must be in [0, 0.5)",
        )?;
        unit("scene.extra_door_prob", s.extra_door_prob)?;
        let r = &self.render;
        unit("render.ambient", r.ambient)?;
        unit("render.texture_strength", r.texture_strength)?;
        positive("render.max_range_m", r.max_range_m)?;
        let l = r.light_dir;
        check(
            "render.light_dir",
            format!("{l:?}"),
            (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]) > 1e-6,
            "must not be the zero vector",
        )?;
        let e = &self.episodes;
        check(
            "episodes.goat_min_subtasks",
            e.goat_min_subtasks,
            e.goat_min_subtasks >= 1,
            "must be at least 1",
        )?;
        check(
            "episodes.goat_max_subtasks",
            e.goat_max_subtasks,
            e.goat_max_subtasks >= e.goat_min_subtasks,
            "must be >= episodes.goat_min_subtasks",
        )?;
        check(
            "episodes.description_max_words",
            e.description_max_words,
            e.description_max_words >= 5,
            "must be at least 5",
        )?;
        positive("episodes.view_point_radius_m", e.view_point_radius_m)?;
        check(
            "episodes.max_view_points",
            e.max_view_points,
            e.max_view_points >= 1,
            "must be at least 1",
        )?;
        unit("episodes.min_view_coverage", e.min_view_coverage)?;
        positive("episodes.near_relation_m", e.near_relation_m)?;
        unit(
            "episodes.image_goal_min_object_coverage",
            e.image_goal_min_object_coverage,
        )?;
        check(
            "episodes.size_word_ratio",
            e.size_word_ratio,
            e.size_word_ratio > 1.0 && e.size_word_ratio.is_finite(),
            "must be a finite number above 1",
        )?;
        check(
            "episodes.visibility_render_size",
            e.visibility_render_size,
            e.visibility_render_size >= 16,
            "must be at least 16",
        )?;
        check(
            "episodes.view_point_candidates",
            e.view_point_candidates,
            e.view_point_candidates >= 1,
            "must be at least 1",
        )?;
        check(
            "episodes.image_goal_size",
            e.image_goal_size,
            e.image_goal_size >= 16,
            "must be at least 16",
        )?;
        self.vlm.validate()?;
        self.map.validate()?;
        self.method.validate()?;
        self.runtime.validate()?;
        self.eval.validate()?;
        self.daemon.validate()?;
        self.telemetry.validate()?;
        Ok(())
    }

    /// The resolved configuration as TOML text (what `scope config show` prints and what a run
    /// stores as its config snapshot).
    ///
    /// # Errors
    /// Only if a value cannot be represented in TOML (never for the built-in sections).
    pub fn to_toml(&self) -> Result<String, ConfigError> {
        toml::to_string_pretty(self).map_err(|e| ConfigError::Invalid {
            key: "<root>".into(),
            value: String::new(),
            message: e.to_string(),
        })
    }
}

fn check(
    key: &str,
    value: impl std::fmt::Display,
    ok: bool,
    message: &str,
) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            key: key.into(),
            value: value.to_string(),
            message: message.into(),
        })
    }
}

fn positive(key: &str, v: f32) -> Result<(), ConfigError> {
    check(
        key,
        v,
        v.is_finite() && v > 0.0,
        "must be a positive number",
    )
}

fn unit(key: &str, v: f32) -> Result<(), ConfigError> {
    check(key, v, (0.0..=1.0).contains(&v), "must be in [0, 1]")
}

/// Resolves any serde config type through the three layers (defaults ← file ← overrides).
/// Used by [`ScopeConfig::load`] and by crates that keep a config type of their own
/// (the daemon's config, a variant file).
///
/// # Errors
/// See [`ConfigError`].
pub fn load_layers<T>(file: Option<&Path>, overrides: &[String]) -> Result<T, ConfigError>
where
    T: Serialize + DeserializeOwned + Default,
{
    let mut tree = toml::Table::try_from(T::default()).map_err(|e| ConfigError::Invalid {
        key: "<defaults>".into(),
        value: String::new(),
        message: e.to_string(),
    })?;
    if let Some(path) = file {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        let layer: toml::Table = toml::from_str(&text).map_err(|e| ConfigError::Syntax {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
        merge(&mut tree, layer);
        typed::<T>(&tree, &path.display().to_string())?;
    }
    for arg in overrides {
        let (key, raw) = arg
            .split_once('=')
            .filter(|(k, _)| !k.trim().is_empty())
            .ok_or_else(|| ConfigError::BadOverride { arg: arg.clone() })?;
        let key = key.trim();
        let value = parse_override_value(raw.trim());
        let parts: Vec<&str> = key.split('.').collect();
        if parts.iter().any(|p| p.is_empty()) {
            return Err(ConfigError::BadOverride { arg: arg.clone() });
        }
        set_path(&mut tree, &parts, value).map_err(|message| ConfigError::Field {
            origin: format!("--set {arg}"),
            key: key.to_owned(),
            message,
        })?;
        typed::<T>(&tree, &format!("--set {arg}"))?;
    }
    typed::<T>(&tree, "<merged config>")
}

fn typed<T: DeserializeOwned>(tree: &toml::Table, origin: &str) -> Result<T, ConfigError> {
    let value = toml::Value::Table(tree.clone());
    serde_path_to_error::deserialize::<_, T>(value).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        let message = inner.to_string();
        let key = match unknown_field_name(&message) {
            Some(name) if path == "." || path.is_empty() => name,
            Some(name) => format!("{path}.{name}"),
            None => path,
        };
        ConfigError::Field {
            origin: origin.to_owned(),
            key,
            message: message.trim().to_owned(),
        }
    })
}

/// serde reports an unknown field at the path of its parent; pull the field's name out of the
/// message so the error names the full key.
fn unknown_field_name(message: &str) -> Option<String> {
    let rest = message.split("unknown field `").nth(1)?;
    Some(rest.split('`').next()?.to_owned())
}

fn parse_override_value(raw: &str) -> toml::Value {
    let doc = format!("v = {raw}");
    match toml::from_str::<toml::Table>(&doc) {
        Ok(mut t) => t
            .remove("v")
            .unwrap_or_else(|| toml::Value::String(raw.to_owned())),
        Err(_) => toml::Value::String(raw.to_owned()),
    }
}

fn set_path(tree: &mut toml::Table, parts: &[&str], value: toml::Value) -> Result<(), String> {
    let (last, parents) = parts.split_last().ok_or_else(|| "empty key".to_owned())?;
    let mut node = tree;
    for (i, p) in parents.iter().enumerate() {
        let entry = node
            .entry((*p).to_owned())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        node = match entry {
            toml::Value::Table(t) => t,
            _ => {
                return Err(format!(
                    "`{}` is a value, not a section",
                    parts[..=i].join(".")
                ));
            }
        };
    }
    node.insert((*last).to_owned(), value);
    Ok(())
}

fn merge(base: &mut toml::Table, layer: toml::Table) {
    for (k, v) in layer {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(l)) => merge(b, l),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// Tracing and metrics exporters (DESIGN.md "Observability"). The stderr log and the Chrome
/// trace are chosen on the command line (`-v`, `--trace-chrome FILE`); this section configures
/// what outlives a run: the OTLP trace export and the Prometheus histograms.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TelemetryConfig {
    /// OTLP/HTTP (protobuf) traces endpoint, e.g. `http://127.0.0.1:4318/v1/traces`; empty
    /// turns OTLP export off. An unreachable collector never fails or slows a run.
    pub otlp_endpoint: String,
    /// The `service.name` resource attribute of exported traces.
    pub service_name: String,
    /// Longest wait at exit for the OTLP exporter to flush and shut down (milliseconds); what a
    /// dead collector costs.
    pub otlp_shutdown_timeout_ms: u64,
    /// Bucket upper bounds of every `*_seconds` Prometheus histogram (seconds, strictly
    /// increasing).
    pub latency_buckets_s: Vec<f64>,
}

impl Default for TelemetryConfig {
    fn default() -> Self {
        Self {
            otlp_endpoint: String::new(),
            service_name: "scope".into(),
            otlp_shutdown_timeout_ms: 500,
            latency_buckets_s: vec![0.05, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0],
        }
    }
}

impl TelemetryConfig {
    /// Checks the exporter settings.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the offending key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let e = &self.otlp_endpoint;
        check(
            "telemetry.otlp_endpoint",
            format!("{e:?}"),
            e.is_empty() || e.starts_with("http://") || e.starts_with("https://"),
            "must be empty (off) or an http:// or https:// URL",
        )?;
        check(
            "telemetry.service_name",
            format!("{:?}", self.service_name),
            !self.service_name.trim().is_empty(),
            "must not be empty",
        )?;
        check(
            "telemetry.otlp_shutdown_timeout_ms",
            self.otlp_shutdown_timeout_ms,
            (1..=60_000).contains(&self.otlp_shutdown_timeout_ms),
            "must be in 1..=60000",
        )?;
        let b = &self.latency_buckets_s;
        check(
            "telemetry.latency_buckets_s",
            format!("{b:?}"),
            !b.is_empty()
                && b.iter().all(|v| v.is_finite() && *v > 0.0)
                && b.windows(2).all(|w| w[0] < w[1]),
            "must be a non-empty list of positive, finite, strictly increasing numbers",
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn tmp_toml(text: &str) -> tempfile_lite::TempFile {
        let f = tempfile_lite::TempFile::new("cfg.toml");
        std::fs::File::create(&f.path)
            .unwrap()
            .write_all(text.as_bytes())
            .unwrap();
        f
    }

    /// A tiny temp-file helper so scope-core needs no extra dev-dependency.
    mod tempfile_lite {
        use std::path::PathBuf;
        pub struct TempFile {
            pub path: PathBuf,
        }
        impl TempFile {
            pub fn new(name: &str) -> Self {
                static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
                let id = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let path = std::env::temp_dir().join(format!(
                    "scope-core-{}-{}-{id}-{name}",
                    std::process::id(),
                    std::thread::current()
                        .name()
                        .unwrap_or("t")
                        .replace("::", "-"),
                ));
                Self { path }
            }
        }
        impl Drop for TempFile {
            fn drop(&mut self) {
                let _ = std::fs::remove_file(&self.path);
            }
        }
    }

    #[test]
    fn defaults_validate() {
        ScopeConfig::default().validate().unwrap();
        assert_eq!(
            ScopeConfig::load(None, &[]).unwrap(),
            ScopeConfig::default()
        );
    }

    #[test]
    fn layers_override_in_order() {
        let f = tmp_toml("[agent]\nhfov_deg = 90.0\nimage_width = 640\n");
        let cfg = ScopeConfig::load(
            Some(&f.path),
            &["agent.hfov_deg=100".into(), "scene.min_rooms=5".into()],
        )
        .unwrap();
        assert_eq!(cfg.agent.hfov_deg, 100.0);
        assert_eq!(cfg.agent.image_width, 640);
        assert_eq!(cfg.agent.image_height, 1280);
        assert_eq!(cfg.scene.min_rooms, 5);
    }

    #[test]
    fn unknown_key_in_file_is_named() {
        let f = tmp_toml("[agent]\nhfov = 90.0\n");
        let err = ScopeConfig::load(Some(&f.path), &[])
            .unwrap_err()
            .to_string();
        assert!(err.contains("agent.hfov"), "{err}");
        assert!(err.contains(&f.path.display().to_string()), "{err}");
    }

    #[test]
    fn unknown_section_and_override_key_are_named() {
        let err = ScopeConfig::load(None, &["agnet.radius_m=0.2".into()])
            .unwrap_err()
            .to_string();
        assert!(err.contains("agnet"), "{err}");
        assert!(err.contains("--set agnet.radius_m=0.2"), "{err}");
        let err = ScopeConfig::load(None, &["agent.radius=0.2".into()])
            .unwrap_err()
            .to_string();
        assert!(err.contains("agent.radius"), "{err}");
    }

    #[test]
    fn wrong_type_and_bad_value_are_named() {
        let err = ScopeConfig::load(None, &["agent.image_width=wide".into()])
            .unwrap_err()
            .to_string();
        assert!(err.contains("agent.image_width"), "{err}");
        let err = ScopeConfig::load(None, &["agent.hfov_deg=200".into()])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("agent.hfov_deg") && err.contains("200"),
            "{err}"
        );
        let err = ScopeConfig::load(None, &["scene.max_rooms=2".into()])
            .unwrap_err()
            .to_string();
        assert!(err.contains("scene.max_rooms"), "{err}");
        assert!(matches!(
            ScopeConfig::load(None, &["noequals".into()]),
            Err(ConfigError::BadOverride { .. })
        ));
    }

    #[test]
    fn syntax_error_names_the_file() {
        let f = tmp_toml("[agent\n");
        let err = ScopeConfig::load(Some(&f.path), &[]).unwrap_err();
        assert!(matches!(err, ConfigError::Syntax { .. }));
        assert!(err.to_string().contains(&f.path.display().to_string()));
    }

    #[test]
    fn shipped_default_toml_matches_builtin_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
        let cfg = ScopeConfig::load(Some(&path), &[]).unwrap();
        assert_eq!(
            cfg,
            ScopeConfig::default(),
            "config/default.toml drifted from the defaults"
        );
    }

    #[test]
    fn bad_telemetry_values_are_named() {
        for set in [
            "telemetry.otlp_shutdown_timeout_ms=-3",
            "telemetry.otlp_shutdown_timeout_ms=0",
            "telemetry.latency_buckets_s=[1.0, 0.5]",
            "telemetry.otlp_endpoint=\"127.0.0.1:4318\"",
        ] {
            let err = ScopeConfig::load(None, &[set.into()])
                .unwrap_err()
                .to_string();
            let key = set.split('=').next().unwrap();
            assert!(err.contains(key), "{set}: {err}");
        }
    }

    #[test]
    fn to_toml_round_trips() {
        let cfg = ScopeConfig::default();
        let text = cfg.to_toml().unwrap();
        let back: ScopeConfig = toml::from_str(&text).unwrap();
        assert_eq!(back, cfg);
    }
}
