//! The OpenAI chat-completions wire format, shared by the client ([`crate::openai`]) and the
//! surrogate server ([`crate::server`]): one `user` message whose content is the request's parts
//! in order (`text` parts and `image_url` parts with base64 data URLs), sampling fields, and the
//! extension field `scope` (call kind, image ids in order, grounding) that only `scope vlm-sim
//! serve` reads.

use crate::request::{CallKind, Grounding, ImageId};
use serde::{Deserialize, Serialize};

/// A chat-completions request body.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChatRequest {
    /// Model name.
    pub model: String,
    /// Messages (we send one `user` message).
    pub messages: Vec<ChatMessage>,
    /// Temperature.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub temperature: Option<f32>,
    /// Nucleus sampling mass.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub top_p: Option<f32>,
    /// Most completion tokens.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_tokens: Option<u32>,
    /// Sampling seed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// The surrogate extension (only sent when `vlm.openai.send_grounding`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scope: Option<ScopeExtension>,
}

/// The extension field the surrogate server reads.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScopeExtension {
    /// The call kind.
    pub kind: CallKind,
    /// Ids of the `image_url` parts, in order.
    pub image_ids: Vec<ImageId>,
    /// The grounding.
    pub grounding: Grounding,
}

/// One message.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChatMessage {
    /// `system`, `user` or `assistant`.
    pub role: String,
    /// Plain text or a list of parts.
    pub content: MessageContent,
}

/// Message content: a string or typed parts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(
    untagged,
    expecting = "message content must be a string or an array of parts, each \
                 {\"type\": \"text\", \"text\": <string>} or \
                 {\"type\": \"image_url\", \"image_url\": {\"url\": <string>}}"
)]
pub enum MessageContent {
    /// Plain text.
    Text(String),
    /// Typed parts.
    Parts(Vec<ContentPart>),
}

/// One content part.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ContentPart {
    /// Text.
    Text {
        /// The text.
        text: String,
    },
    /// An image.
    ImageUrl {
        /// URL (a `data:` URL) and detail.
        image_url: ImageUrl,
    },
}

/// The `image_url` object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImageUrl {
    /// `data:image/jpeg;base64,...`.
    pub url: String,
    /// `auto`, `low` or `high`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
}

/// A chat-completions response body.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChatResponse {
    /// Response id.
    #[serde(default)]
    pub id: String,
    /// `chat.completion`.
    #[serde(default)]
    pub object: String,
    /// Creation time (Unix seconds).
    #[serde(default)]
    pub created: u64,
    /// The model that answered.
    #[serde(default)]
    pub model: String,
    /// Choices (we read the first).
    pub choices: Vec<ChatChoice>,
    /// Token usage.
    #[serde(default)]
    pub usage: Option<ChatUsage>,
}

/// One choice.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChatChoice {
    /// Index.
    #[serde(default)]
    pub index: u32,
    /// The answer.
    pub message: ChoiceMessage,
    /// `stop`, `length`...
    #[serde(default)]
    pub finish_reason: Option<String>,
}

/// The message of a choice.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChoiceMessage {
    /// `assistant`.
    #[serde(default)]
    pub role: String,
    /// The text (null when the model refused or called a tool).
    #[serde(default)]
    pub content: Option<String>,
}

/// Token usage.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct ChatUsage {
    /// Prompt tokens.
    #[serde(default)]
    pub prompt_tokens: u32,
    /// Completion tokens.
    #[serde(default)]
    pub completion_tokens: u32,
    /// Total.
    #[serde(default)]
    pub total_tokens: u32,
}

/// `GET /v1/models` body.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelList {
    /// `list`.
    pub object: String,
    /// Models.
    pub data: Vec<ModelEntry>,
}

/// One model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelEntry {
    /// Model name.
    pub id: String,
    /// `model`.
    pub object: String,
    /// Owner.
    pub owned_by: String,
}

/// An OpenAI-style error body.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ErrorBody {
    /// The error.
    pub error: ErrorDetail,
}

/// The error object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ErrorDetail {
    /// Message.
    pub message: String,
    /// Type (`rate_limit_exceeded`, `server_error`).
    #[serde(rename = "type")]
    pub kind: String,
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn chat_requests_round_trip_through_json(
            texts in proptest::collection::vec("\\PC{0,40}", 0..5),
            ids in proptest::collection::vec(any::<u64>(), 0..4),
            temperature in 0.0f32..2.0,
            seed in proptest::option::of(any::<u64>()),
        ) {
            let mut parts: Vec<ContentPart> = texts.iter().map(|t| ContentPart::Text { text: t.clone() }).collect();
            for id in &ids {
                parts.push(ContentPart::ImageUrl { image_url: ImageUrl { url: format!("data:image/png;base64,{id}"), detail: None } });
            }
            let r = ChatRequest {
                model: "m".into(),
                messages: vec![ChatMessage { role: "user".into(), content: MessageContent::Parts(parts) }],
                temperature: Some(temperature),
                top_p: None,
                max_tokens: Some(7),
                seed,
                scope: Some(ScopeExtension {
                    kind: CallKind::Validate,
                    image_ids: ids.iter().map(|i| ImageId(*i)).collect(),
                    grounding: Grounding::default(),
                }),
            };
            let text = serde_json::to_string(&r).unwrap();
            let back: ChatRequest = serde_json::from_str(&text).unwrap();
            prop_assert_eq!(back, r);
        }
    }

    #[test]
    fn content_parts_serialise_in_the_openai_shape() {
        let m = ChatMessage {
            role: "user".into(),
            content: MessageContent::Parts(vec![
                ContentPart::Text { text: "hi".into() },
                ContentPart::ImageUrl {
                    image_url: ImageUrl {
                        url: "data:image/jpeg;base64,AA==".into(),
                        detail: Some("high".into()),
                    },
                },
            ]),
        };
        let v = serde_json::to_value(&m).unwrap();
        assert_eq!(
            v,
            serde_json::json!({"role": "user", "content": [
                {"type": "text", "text": "hi"},
                {"type": "image_url", "image_url": {"url": "data:image/jpeg;base64,AA==", "detail": "high"}}
            ]})
        );
        let back: ChatMessage = serde_json::from_value(v).unwrap();
        assert_eq!(back, m);
        let s: ChatMessage =
            serde_json::from_str(r#"{"role":"system","content":"be brief"}"#).unwrap();
        assert_eq!(s.content, MessageContent::Text("be brief".into()));
    }
}
