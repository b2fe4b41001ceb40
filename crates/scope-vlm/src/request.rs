//! What a VLM call is: the call kind, an ordered list of text and image parts, the sampling
//! parameters and the grounding (what the renderer knows each image shows, for surrogate backends
//! only), and what comes back. Requests hash to a [`RequestHash`] that keys the cassette.

use scope_core::InstanceId;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::fmt;
use std::sync::{Arc, OnceLock};

/// The seven kinds of VLM call (METHOD.md §6–§10).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CallKind {
    /// Frontier potential estimation (§6).
    Potential,
    /// Class prefilter (§8).
    Prefilter,
    /// GOAT decision: `Snapshot i, Object j` or `Frontier i` (§8).
    DecisionGoat,
    /// A-EQA decision: `Snapshot i` + answer or `Frontier i` (§8).
    DecisionEqa,
    /// Self-reconsideration: CONFIRM or REJECT (§9).
    Validate,
    /// LLM-Match judge: a mark 1–5 (§10).
    AnswerJudge,
    /// Blind answer: the question alone, no images; the fallback of an A-EQA question the agent
    /// left unanswered (§10).
    BlindAnswer,
}

impl CallKind {
    /// Every kind, in a fixed order.
    pub const ALL: [CallKind; 7] = [
        CallKind::Potential,
        CallKind::Prefilter,
        CallKind::DecisionGoat,
        CallKind::DecisionEqa,
        CallKind::Validate,
        CallKind::AnswerJudge,
        CallKind::BlindAnswer,
    ];

    /// The kind's name (`decision-goat`), also its template's file stem.
    pub fn as_str(self) -> &'static str {
        match self {
            CallKind::Potential => "potential",
            CallKind::Prefilter => "prefilter",
            CallKind::DecisionGoat => "decision-goat",
            CallKind::DecisionEqa => "decision-eqa",
            CallKind::Validate => "validate",
            CallKind::AnswerJudge => "answer-judge",
            CallKind::BlindAnswer => "blind-answer",
        }
    }
}

impl fmt::Display for CallKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The id of one image, unique within a process run (the agent layer assigns them; the
/// encoding cache and the grounding are keyed by it).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(transparent)]
pub struct ImageId(pub u64);

impl fmt::Display for ImageId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// One object instance visible in an image, from the renderer's instance channel.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VisibleInstance {
    /// The instance id (the instance channel value).
    pub id: InstanceId,
    /// Its category name (`kitchen_counter`; `wall`, `floor`, `door` for structure).
    pub category: String,
    /// Fraction of the image's pixels it covers, in [0, 1].
    pub pixel_share: f32,
}

/// An RGB image sent to the VLM, with what it shows.
///
/// The pixels may be empty for an image known only by id (on the `vlm-sim` server side, where
/// only the grounding matters); such an image cannot be encoded.
pub struct Image {
    /// The image id.
    pub id: ImageId,
    /// Width (pixels).
    pub width: u32,
    /// Height (pixels).
    pub height: u32,
    /// Row-major RGB8 pixels, `width · height · 3` bytes (or empty).
    pub rgb: Arc<[u8]>,
    /// Instances visible in it, largest first preferred (grounding for surrogates).
    pub visible: Vec<VisibleInstance>,
    /// Room type the camera stands in, when the world knows it (`living_room`).
    pub room_type: Option<String>,
    digest: OnceLock<[u8; 32]>,
}

impl fmt::Debug for Image {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Image")
            .field("id", &self.id)
            .field("width", &self.width)
            .field("height", &self.height)
            .field("rgb_len", &self.rgb.len())
            .field("visible", &self.visible.len())
            .field("room_type", &self.room_type)
            .finish()
    }
}

/// An image whose pixel buffer does not match its size.
#[derive(Debug, thiserror::Error)]
#[error("image {id}: {len} bytes for {width}x{height} RGB (expected {expected})")]
pub struct ImageSizeError {
    /// The image id.
    pub id: ImageId,
    /// Bytes given.
    pub len: usize,
    /// Width given.
    pub width: u32,
    /// Height given.
    pub height: u32,
    /// Bytes expected.
    pub expected: usize,
}

impl Image {
    /// An image from RGB8 pixels.
    ///
    /// # Errors
    /// [`ImageSizeError`] when `rgb.len() != width · height · 3` or the image is empty.
    pub fn from_rgb(
        id: ImageId,
        width: u32,
        height: u32,
        rgb: impl Into<Arc<[u8]>>,
    ) -> Result<Self, ImageSizeError> {
        let rgb = rgb.into();
        let expected = width as usize * height as usize * 3;
        if rgb.len() != expected || expected == 0 {
            return Err(ImageSizeError {
                id,
                len: rgb.len(),
                width,
                height,
                expected,
            });
        }
        Ok(Self {
            id,
            width,
            height,
            rgb,
            visible: Vec::new(),
            room_type: None,
            digest: OnceLock::new(),
        })
    }

    /// An image known only by id and grounding, without pixels.
    pub fn reference(id: ImageId) -> Self {
        Self {
            id,
            width: 0,
            height: 0,
            rgb: Arc::from(Vec::new()),
            visible: Vec::new(),
            room_type: None,
            digest: OnceLock::new(),
        }
    }

    /// Attaches the grounding: visible instances and the room type.
    pub fn with_grounding(
        mut self,
        visible: Vec<VisibleInstance>,
        room_type: Option<String>,
    ) -> Self {
        self.visible = visible;
        self.room_type = room_type;
        self
    }

    /// Whether pixels are present.
    pub fn has_pixels(&self) -> bool {
        !self.rgb.is_empty()
    }

    /// SHA-256 of the size and pixels, computed once (keys the cassette across runs).
    pub fn content_digest(&self) -> &[u8; 32] {
        self.digest.get_or_init(|| {
            let mut h = Sha256::new();
            h.update(self.width.to_le_bytes());
            h.update(self.height.to_le_bytes());
            h.update(&self.rgb);
            h.finalize().into()
        })
    }

    /// This image's grounding record.
    pub fn grounding(&self) -> ImageGrounding {
        ImageGrounding {
            image: self.id,
            visible: self.visible.clone(),
            room_type: self.room_type.clone(),
        }
    }
}

/// One part of a request, in prompt order.
#[derive(Clone, Debug)]
pub enum Part {
    /// Text.
    Text(String),
    /// An image.
    Image(Arc<Image>),
}

/// Sampling parameters sent with a request.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sampling {
    /// Temperature.
    pub temperature: f32,
    /// Nucleus sampling mass.
    pub top_p: f32,
    /// Most completion tokens.
    pub max_tokens: u32,
    /// Sampling seed, when the server supports one.
    pub seed: Option<u64>,
    /// The model to ask instead of the backend's (the answer judge has its own); `None`: the
    /// backend's model.
    #[serde(default)]
    pub model: Option<String>,
}

impl Sampling {
    /// This sampling sent to `model` instead of the backend's model (an empty name keeps the
    /// backend's).
    pub fn with_model(mut self, model: &str) -> Self {
        self.model = (!model.is_empty()).then(|| model.to_owned());
        self
    }

    /// Navigation-call sampling from `[vlm]`.
    pub fn navigation(cfg: &scope_core::config::VlmConfig) -> Self {
        Self {
            temperature: cfg.temperature,
            top_p: cfg.top_p,
            max_tokens: cfg.max_tokens,
            seed: None,
            model: None,
        }
    }

    /// Blind-answer sampling from `[vlm]`: the navigation sampling, since a blind answer stands
    /// in for the answer the agent did not give.
    pub fn blind(cfg: &scope_core::config::VlmConfig) -> Self {
        Self::navigation(cfg)
    }

    /// Answer-judge sampling from `[vlm]`.
    pub fn judge(cfg: &scope_core::config::VlmConfig) -> Self {
        Self {
            temperature: cfg.judge_temperature,
            top_p: 1.0,
            max_tokens: cfg.max_tokens,
            seed: Some(cfg.judge_seed),
            model: None,
        }
    }
}

impl Default for Sampling {
    fn default() -> Self {
        Self {
            temperature: 0.7,
            top_p: 0.95,
            max_tokens: 4096,
            seed: None,
            model: None,
        }
    }
}

/// The goal types of GOAT-Bench.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GoalKind {
    /// Any instance of a category.
    Object,
    /// One instance, described in words.
    Description,
    /// One instance, shown as a picture.
    Image,
}

/// What the goal really is (surrogate only; a real model sees only the prompt).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GoalGrounding {
    /// Goal type.
    pub kind: GoalKind,
    /// Goal category.
    pub category: String,
    /// The goal instance for description and image goals.
    pub instance: Option<InstanceId>,
}

/// What one image shows.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImageGrounding {
    /// The image.
    pub image: ImageId,
    /// Instances visible in it.
    pub visible: Vec<VisibleInstance>,
    /// Room type the camera stands in, when known.
    pub room_type: Option<String>,
}

/// One object of a memory snapshot, in prompt order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectGrounding {
    /// Class name shown in the prompt.
    pub category: String,
    /// The instance it is (None for a false detection).
    pub instance: Option<InstanceId>,
    /// Its crop, when the prompt shows one: a surrogate judges the object by what the crop
    /// shows (its largest visible object), as a model would, so a crop showing the wrong thing
    /// misleads it.
    #[serde(default)]
    pub crop: Option<ImageId>,
}

/// One memory snapshot of a decision prompt.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SnapshotGrounding {
    /// Its image.
    pub image: ImageId,
    /// Its objects, in prompt order (`Object j`).
    pub objects: Vec<ObjectGrounding>,
}

/// One frontier of a decision prompt.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrontierGrounding {
    /// Its image (None in the text-only ablation).
    pub image: Option<ImageId>,
    /// The value shown next to it (1–5 scale), if any.
    pub score: Option<f32>,
}

/// The object a validate call is about.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChosenGrounding {
    /// The chosen snapshot's image.
    pub snapshot_image: ImageId,
    /// The chosen object's class.
    pub category: String,
    /// The chosen object's instance.
    pub instance: Option<InstanceId>,
}

/// An A-EQA question as the surrogate knows it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QuestionGrounding {
    /// The question text.
    pub question: String,
    /// The reference answer (surrogate only).
    pub answer: Option<String>,
    /// Instances whose sight answers the question.
    pub instances: Vec<InstanceId>,
}

/// Everything a surrogate backend needs beyond the prompt text. Real backends ignore it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(default)]
pub struct Grounding {
    /// The goal (GOAT calls).
    pub goal: Option<GoalGrounding>,
    /// What every image of the request shows.
    pub images: Vec<ImageGrounding>,
    /// Decision prompts: the snapshots in prompt order.
    pub snapshots: Vec<SnapshotGrounding>,
    /// Decision prompts: the frontiers in prompt order.
    pub frontiers: Vec<FrontierGrounding>,
    /// Prefilter: the candidate classes in prompt order.
    pub classes: Vec<String>,
    /// Prefilter: how many classes to keep.
    pub top_k: u32,
    /// Validate: the chosen object.
    pub chosen: Option<ChosenGrounding>,
    /// A-EQA decision, judge and blind answer: the question (a blind answer's carries neither the
    /// reference answer nor instances).
    pub question: Option<QuestionGrounding>,
    /// Judge: the reference answer and extra answers.
    pub references: Vec<String>,
    /// Judge: the answer being marked.
    pub candidate: Option<String>,
}

impl Grounding {
    /// The grounding of one image, if the request has it.
    pub fn image(&self, id: ImageId) -> Option<&ImageGrounding> {
        self.images.iter().find(|g| g.image == id)
    }
}

/// One VLM call.
#[derive(Clone, Debug)]
pub struct VlmRequest {
    /// The call kind.
    pub kind: CallKind,
    /// Text and images in prompt order.
    pub parts: Vec<Part>,
    /// Sampling parameters.
    pub sampling: Sampling,
    /// Grounding (surrogate backends only).
    pub grounding: Grounding,
}

/// `bytes` as lower-case hex digits, two per byte.
pub fn hex(bytes: &[u8]) -> String {
    const DIGITS: &[u8; 16] = b"0123456789abcdef";
    let mut out = String::with_capacity(bytes.len() * 2);
    for b in bytes {
        out.push(char::from(DIGITS[usize::from(b >> 4)]));
        out.push(char::from(DIGITS[usize::from(b & 0xf)]));
    }
    out
}

/// SHA-256 identifying a request: kind, sampling, texts, image contents and grounding.
#[derive(Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct RequestHash(pub [u8; 32]);

impl fmt::Display for RequestHash {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&hex(&self.0))
    }
}

impl fmt::Debug for RequestHash {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "RequestHash({self})")
    }
}

impl RequestHash {
    /// Parses 64 hex digits.
    pub fn from_hex(s: &str) -> Option<Self> {
        if s.len() != 64 || !s.is_ascii() {
            return None;
        }
        let mut out = [0u8; 32];
        for (i, b) in out.iter_mut().enumerate() {
            *b = u8::from_str_radix(&s[2 * i..2 * i + 2], 16).ok()?;
        }
        Some(Self(out))
    }

    /// The first 8 bytes as a number (seeds).
    pub fn low_u64(&self) -> u64 {
        let mut b = [0u8; 8];
        b.copy_from_slice(&self.0[..8]);
        u64::from_le_bytes(b)
    }
}

impl VlmRequest {
    /// A text-only request of `kind` with default sampling and no grounding (tests, probes).
    pub fn text(kind: CallKind, text: &str) -> Self {
        Self {
            kind,
            parts: vec![Part::Text(text.into())],
            sampling: Sampling::default(),
            grounding: Grounding::default(),
        }
    }

    /// The cassette key: kind, sampling, every text, every image's content digest, grounding.
    pub fn hash(&self) -> RequestHash {
        let base = self.hash_with(|h, img| h.update(img.content_digest()));
        // A model override names who answers: a cassette must not replay one model's answers
        // for another. Without one the hash is what it always was.
        match &self.sampling.model {
            None => base,
            Some(m) => {
                let mut h = Sha256::new();
                h.update(base.0);
                h.update(b"model");
                h.update(m.as_bytes());
                RequestHash(h.finalize().into())
            }
        }
    }

    /// A key that names images by id instead of content: the same on both sides of the HTTP
    /// surrogate (the server never sees the raw pixels). Seeds the surrogate.
    pub fn surrogate_key(&self) -> RequestHash {
        self.hash_with(|h, img| h.update(img.id.0.to_le_bytes()))
    }

    fn hash_with(&self, image: impl Fn(&mut Sha256, &Image)) -> RequestHash {
        let mut h = Sha256::new();
        h.update(self.kind.as_str().as_bytes());
        h.update(self.sampling.temperature.to_le_bytes());
        h.update(self.sampling.top_p.to_le_bytes());
        h.update(self.sampling.max_tokens.to_le_bytes());
        h.update(self.sampling.seed.unwrap_or(u64::MAX).to_le_bytes());
        for p in &self.parts {
            match p {
                Part::Text(t) => {
                    h.update([0u8]);
                    h.update((t.len() as u64).to_le_bytes());
                    h.update(t.as_bytes());
                }
                Part::Image(img) => {
                    h.update([1u8]);
                    image(&mut h, img);
                }
            }
        }
        // Grounding serialises infallibly (plain data); an empty string keeps the hash defined.
        let g = serde_json::to_vec(&self.grounding).unwrap_or_default();
        h.update([2u8]);
        h.update(&g);
        RequestHash(h.finalize().into())
    }

    /// All text parts joined (for token estimates and logs).
    pub fn text_len(&self) -> usize {
        self.parts
            .iter()
            .map(|p| match p {
                Part::Text(t) => t.len(),
                Part::Image(_) => 0,
            })
            .sum()
    }

    /// Number of image parts.
    pub fn image_count(&self) -> usize {
        self.parts
            .iter()
            .filter(|p| matches!(p, Part::Image(_)))
            .count()
    }

    /// Rough prompt-token estimate: 4 characters a token, 255 tokens per image (a 360² image at
    /// `detail: high` is one 512-px tile: 85 + 170).
    pub fn estimated_prompt_tokens(&self) -> u32 {
        (self.text_len() / 4 + 255 * self.image_count()) as u32
    }

    /// Appends the previous answer and a corrective note, for a re-ask after a parse error.
    pub fn with_correction(mut self, previous_answer: &str, note: &str) -> Self {
        let prev: String = previous_answer.chars().take(600).collect();
        self.parts.push(Part::Text(format!(
            "\n\nYour previous answer was:\n{prev}\n\nThat answer could not be used: {note} \
             Answer again in the required format."
        )));
        self
    }
}

/// Token usage of one exchange.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Usage {
    /// Prompt tokens.
    pub prompt_tokens: u32,
    /// Completion tokens.
    pub completion_tokens: u32,
}

/// A backend's answer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VlmResponse {
    /// The answer text.
    pub text: String,
    /// The model that answered.
    pub model: String,
    /// Token usage.
    pub usage: Usage,
    /// Why generation stopped (`stop`, `length`), when the backend says.
    pub finish_reason: Option<String>,
}

#[cfg(test)]
mod tests {
    use super::*;

    proptest::proptest! {
        /// The hex encoder writes what `{:02x}` writes.
        #[test]
        fn hex_matches_the_format_macro(bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..64)) {
            let want: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
            proptest::prop_assert_eq!(hex(&bytes), want);
        }
    }

    fn req(text: &str) -> VlmRequest {
        VlmRequest::text(CallKind::Potential, text)
    }

    #[test]
    fn hash_depends_on_every_field() {
        let a = req("hello");
        assert_eq!(a.hash(), req("hello").hash());
        assert_ne!(a.hash(), req("hello!").hash());
        let mut b = req("hello");
        b.kind = CallKind::Validate;
        assert_ne!(a.hash(), b.hash());
        let mut c = req("hello");
        c.sampling.temperature = 0.2;
        assert_ne!(a.hash(), c.hash());
        let mut d = req("hello");
        d.grounding.top_k = 3;
        assert_ne!(a.hash(), d.hash());
        // Text boundaries matter.
        let mut e = req("hel");
        e.parts.push(Part::Text("lo".into()));
        assert_ne!(a.hash(), e.hash());
    }

    #[test]
    fn image_content_keys_hash_and_id_keys_surrogate() {
        let img = |id, v| Arc::new(Image::from_rgb(ImageId(id), 2, 1, vec![v; 6]).unwrap());
        let with = |i: Arc<Image>| VlmRequest {
            parts: vec![Part::Image(i)],
            ..req("")
        };
        let a = with(img(1, 0));
        let b = with(img(2, 0));
        let c = with(img(1, 9));
        assert_eq!(a.hash(), b.hash());
        assert_ne!(a.hash(), c.hash());
        assert_ne!(a.surrogate_key(), b.surrogate_key());
        assert_eq!(a.surrogate_key(), c.surrogate_key());
    }

    #[test]
    fn hash_hex_round_trips_and_bad_sizes_are_errors() {
        let h = req("x").hash();
        assert_eq!(RequestHash::from_hex(&h.to_string()), Some(h));
        assert_eq!(RequestHash::from_hex("zz"), None);
        assert!(Image::from_rgb(ImageId(1), 2, 2, vec![0; 5]).is_err());
        assert!(Image::from_rgb(ImageId(1), 0, 0, vec![]).is_err());
    }
}
