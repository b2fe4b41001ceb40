//! The `openai` backend: any OpenAI-compatible chat-completions server (OpenAI, vLLM, Ollama,
//! llama.cpp, `scope vlm-sim serve`).
//!
//! One `user` message carries the request's parts in order; images go as base64 data URLs with
//! the configured `detail`. The API key is read once from the environment variable named in
//! `vlm.openai.api_key_env`, kept in an [`ApiKey`] whose `Debug` prints `***`, sent only as the
//! `Authorization: Bearer` header, and scrubbed from every body snippet quoted in an error.
//!
//! TLS: reqwest with `rustls-no-provider` and rustls' `ring` provider installed here — https works
//! for real endpoints without pulling aws-lc-sys (a C build) or OpenSSL; localhost uses http.

use crate::backend::{BackendError, BoxFuture, VlmBackend};
use crate::encode::ImageEncoder;
use crate::request::{Part, Usage, VlmRequest, VlmResponse};
use crate::wire::{
    ChatMessage, ChatRequest, ChatResponse, ContentPart, ImageUrl, MessageContent, ModelList,
    ScopeExtension,
};
use scope_core::config::VlmConfig;
use std::fmt;
use std::sync::Arc;
use std::time::Duration;

/// An API key. Never printed: `Debug` and `Display` show `***`.
#[derive(Clone)]
pub struct ApiKey(String);

impl ApiKey {
    /// Wraps a key (empty keys are treated as none by the backend).
    pub fn new(key: impl Into<String>) -> Self {
        Self(key.into())
    }
}

impl fmt::Debug for ApiKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("ApiKey(***)")
    }
}

/// The client for OpenAI-compatible servers.
#[derive(Debug)]
pub struct OpenAiBackend {
    client: reqwest::Client,
    chat_url: String,
    models_url: String,
    model: String,
    key: Option<ApiKey>,
    detail: String,
    send_grounding: bool,
    timeout: Duration,
    encoder: Arc<ImageEncoder>,
}

/// Removes every occurrence of the key from a text and shortens it to 300 characters.
fn scrub(text: &str, key: Option<&ApiKey>) -> String {
    let mut t = text.to_owned();
    if let Some(k) = key.filter(|k| k.0.len() >= 4) {
        t = t.replace(&k.0, "***");
        // Servers quote a masked key ("sk-ab***yz"); drop any quoted fragment of ours too.
        if k.0.len() >= 12 {
            t = t.replace(&k.0[..8], "***");
            t = t.replace(&k.0[k.0.len() - 4..], "***");
        }
    }
    t.chars().take(300).collect()
}

impl OpenAiBackend {
    /// A client with the `[vlm]` settings, reading the key from `vlm.openai.api_key_env` (an
    /// unset or empty variable sends no `Authorization` header).
    ///
    /// # Errors
    /// [`BackendError::Encode`] if the HTTP client cannot be built.
    pub fn new(cfg: &VlmConfig, encoder: Arc<ImageEncoder>) -> Result<Self, BackendError> {
        let key = std::env::var(&cfg.openai.api_key_env)
            .ok()
            .filter(|k| !k.trim().is_empty())
            .map(ApiKey::new);
        Self::with_key(cfg, key, encoder)
    }

    /// A client with an explicit key (tests; the key is never logged).
    ///
    /// # Errors
    /// [`BackendError::Encode`] if the HTTP client cannot be built.
    pub fn with_key(
        cfg: &VlmConfig,
        key: Option<ApiKey>,
        encoder: Arc<ImageEncoder>,
    ) -> Result<Self, BackendError> {
        // Installing twice is refused and harmless: someone (maybe us) installed ring already.
        // `ring` has no post-quantum key exchange (hence the deprecation); it is the provider
        // that needs no C toolchain, which keeps the clean build small.
        #[allow(deprecated)]
        let provider = rustls::crypto::ring::default_provider();
        let _ = provider.install_default();
        let o = &cfg.openai;
        let timeout = Duration::from_secs_f32(o.request_timeout_s);
        let client = reqwest::Client::builder()
            .connect_timeout(Duration::from_secs_f32(o.connect_timeout_s))
            .timeout(timeout)
            .pool_idle_timeout(Duration::from_secs(30))
            .build()
            .map_err(|e| BackendError::Encode {
                message: format!("cannot build the HTTP client: {e}"),
            })?;
        let base = o.base_url.trim_end_matches('/');
        Ok(Self {
            client,
            chat_url: format!("{base}/chat/completions"),
            models_url: format!("{base}/models"),
            model: o.model.clone(),
            key,
            detail: o.detail.clone(),
            send_grounding: o.send_grounding,
            timeout,
            encoder,
        })
    }

    /// The request body for a request (images encoded through the shared cache).
    ///
    /// # Errors
    /// [`BackendError::Encode`] when an image cannot be encoded.
    pub fn body(&self, req: &VlmRequest) -> Result<ChatRequest, BackendError> {
        let mut parts = Vec::with_capacity(req.parts.len());
        let mut image_ids = Vec::new();
        for p in &req.parts {
            match p {
                Part::Text(t) => parts.push(ContentPart::Text { text: t.clone() }),
                Part::Image(img) => {
                    let enc = self.encoder.encode(img).map_err(|e| BackendError::Encode {
                        message: e.to_string(),
                    })?;
                    image_ids.push(img.id);
                    parts.push(ContentPart::ImageUrl {
                        image_url: ImageUrl {
                            url: enc.data_url(),
                            detail: Some(self.detail.clone()),
                        },
                    });
                }
            }
        }
        Ok(ChatRequest {
            model: req
                .sampling
                .model
                .clone()
                .unwrap_or_else(|| self.model.clone()),
            messages: vec![ChatMessage {
                role: "user".into(),
                content: MessageContent::Parts(parts),
            }],
            temperature: Some(req.sampling.temperature),
            top_p: Some(req.sampling.top_p),
            max_tokens: Some(req.sampling.max_tokens),
            seed: req.sampling.seed,
            scope: self.send_grounding.then(|| ScopeExtension {
                kind: req.kind,
                image_ids,
                grounding: req.grounding.clone(),
            }),
        })
    }

    fn transport_error(&self, e: &reqwest::Error, url: &str) -> BackendError {
        if e.is_timeout() {
            BackendError::Timeout {
                after: self.timeout,
                url: url.to_owned(),
            }
        } else if e.is_decode() || e.is_body() {
            BackendError::Malformed {
                message: scrub(&e.to_string(), self.key.as_ref()),
                url: url.to_owned(),
            }
        } else {
            BackendError::Connect {
                message: scrub(&e.to_string(), self.key.as_ref()),
                url: url.to_owned(),
            }
        }
    }

    async fn send(&self, rb: reqwest::RequestBuilder, url: &str) -> Result<Vec<u8>, BackendError> {
        let rb = match &self.key {
            Some(k) => rb.bearer_auth(&k.0),
            None => rb,
        };
        let resp = rb.send().await.map_err(|e| self.transport_error(&e, url))?;
        let status = resp.status().as_u16();
        let retry_after = retry_after(resp.headers());
        let body = resp
            .bytes()
            .await
            .map_err(|e| self.transport_error(&e, url))?;
        let url = url.to_owned();
        let snippet = || scrub(&String::from_utf8_lossy(&body), self.key.as_ref());
        match status {
            200..=299 => Ok(body.to_vec()),
            401 => Err(BackendError::Unauthorized { url }),
            403 => Err(BackendError::Forbidden { url }),
            404 => Err(BackendError::NotFound { url }),
            429 => Err(BackendError::RateLimited { retry_after, url }),
            500..=599 => Err(BackendError::Server {
                status,
                snippet: snippet(),
                url,
            }),
            _ => Err(BackendError::BadRequest {
                status,
                snippet: snippet(),
                url,
            }),
        }
    }

    /// One chat-completions exchange.
    ///
    /// # Errors
    /// Every failure as a typed [`BackendError`].
    pub async fn chat(&self, req: &VlmRequest) -> Result<VlmResponse, BackendError> {
        let body = self.body(req)?;
        let url = self.chat_url.as_str();
        let bytes = self.send(self.client.post(url).json(&body), url).await?;
        let parsed: ChatResponse =
            serde_json::from_slice(&bytes).map_err(|e| BackendError::Malformed {
                message: format!("not a chat-completions body ({e})"),
                url: url.to_owned(),
            })?;
        let choice = parsed
            .choices
            .into_iter()
            .next()
            .ok_or_else(|| BackendError::Malformed {
                message: "no choices".into(),
                url: url.to_owned(),
            })?;
        let text = choice
            .message
            .content
            .ok_or_else(|| BackendError::Malformed {
                message: "the choice has no text content".into(),
                url: url.to_owned(),
            })?;
        let usage = parsed.usage.unwrap_or_default();
        Ok(VlmResponse {
            text,
            model: if parsed.model.is_empty() {
                self.model.clone()
            } else {
                parsed.model
            },
            usage: Usage {
                prompt_tokens: usage.prompt_tokens,
                completion_tokens: usage.completion_tokens,
            },
            finish_reason: choice.finish_reason,
        })
    }

    /// `GET /models`: the model names the server offers.
    ///
    /// # Errors
    /// Every failure as a typed [`BackendError`].
    pub async fn list_models(&self) -> Result<Vec<String>, BackendError> {
        let url = self.models_url.as_str();
        let bytes = self.send(self.client.get(url), url).await?;
        let list: ModelList =
            serde_json::from_slice(&bytes).map_err(|e| BackendError::Malformed {
                message: format!("not a model list ({e})"),
                url: url.to_owned(),
            })?;
        Ok(list.data.into_iter().map(|m| m.id).collect())
    }
}

/// `Retry-After` (seconds, possibly fractional) or `retry-after-ms`.
fn retry_after(h: &reqwest::header::HeaderMap) -> Option<Duration> {
    let get = |name: &str| h.get(name).and_then(|v| v.to_str().ok()).map(str::trim);
    // Bounded like `retry-after`: a huge value from a server must not panic the conversion.
    if let Some(ms) = get("retry-after-ms").and_then(|v| v.parse::<f64>().ok())
        && (0.0..1e10).contains(&ms)
    {
        return Some(Duration::from_secs_f64(ms / 1000.0));
    }
    get("retry-after")
        .and_then(|v| v.parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s >= 0.0 && *s < 1e7)
        .map(Duration::from_secs_f64)
}

impl VlmBackend for OpenAiBackend {
    fn encodes_images(&self) -> bool {
        true
    }

    fn model(&self) -> &str {
        &self.model
    }

    fn call<'a>(&'a self, req: &'a VlmRequest) -> BoxFuture<'a, Result<VlmResponse, BackendError>> {
        Box::pin(self.chat(req))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::request::{CallKind, Grounding, Image, ImageId, Sampling};
    use std::io::{Read, Write};
    use std::net::TcpListener;
    use std::sync::Mutex;

    const KEY: &str = "sk-test-SECRET-0123456789abcdef";

    /// A one-shot HTTP server on a thread: answers each connection with the next canned
    /// response and records the raw requests.
    struct Canned {
        url: String,
        seen: Arc<Mutex<Vec<String>>>,
    }

    fn canned(responses: Vec<(Duration, String)>) -> Canned {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let seen = Arc::new(Mutex::new(Vec::new()));
        let seen2 = seen.clone();
        std::thread::spawn(move || {
            for (delay, resp) in responses {
                let Ok((mut s, _)) = listener.accept() else {
                    return;
                };
                let mut buf = Vec::new();
                let mut chunk = [0u8; 65536];
                // Read headers, then the body by Content-Length.
                loop {
                    let n = s.read(&mut chunk).unwrap_or(0);
                    if n == 0 {
                        break;
                    }
                    buf.extend_from_slice(&chunk[..n]);
                    let text = String::from_utf8_lossy(&buf);
                    if let Some(h) = text.find("\r\n\r\n") {
                        let len = text[..h]
                            .lines()
                            .find_map(|l| {
                                let l = l.to_ascii_lowercase();
                                l.strip_prefix("content-length:")
                                    .map(|v| v.trim().parse::<usize>().unwrap_or(0))
                            })
                            .unwrap_or(0);
                        if buf.len() >= h + 4 + len {
                            break;
                        }
                    }
                }
                seen2
                    .lock()
                    .unwrap()
                    .push(String::from_utf8_lossy(&buf).into_owned());
                std::thread::sleep(delay);
                let _ = s.write_all(resp.as_bytes());
            }
        });
        Canned {
            url: format!("http://{addr}/v1"),
            seen,
        }
    }

    fn http(status: &str, headers: &str, body: &str) -> String {
        format!(
            "HTTP/1.1 {status}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n{headers}\r\n{body}",
            body.len()
        )
    }

    fn ok_body() -> String {
        r#"{"id":"c1","object":"chat.completion","created":1,"model":"m-1","choices":[{"index":0,"message":{"role":"assistant","content":"Frontier 0"},"finish_reason":"stop"}],"usage":{"prompt_tokens":12,"completion_tokens":3,"total_tokens":15}}"#.into()
    }

    fn backend(url: &str, timeout_s: f32, grounding: bool) -> OpenAiBackend {
        let mut cfg = VlmConfig::default();
        cfg.openai.base_url = url.into();
        cfg.openai.model = "m-1".into();
        cfg.openai.request_timeout_s = timeout_s;
        cfg.openai.detail = "high".into();
        cfg.openai.send_grounding = grounding;
        OpenAiBackend::with_key(
            &cfg,
            Some(ApiKey::new(KEY)),
            Arc::new(ImageEncoder::new(&cfg)),
        )
        .unwrap()
    }

    fn request() -> VlmRequest {
        let img = Arc::new(Image::from_rgb(ImageId(42), 8, 8, vec![200u8; 8 * 8 * 3]).unwrap());
        VlmRequest {
            kind: CallKind::Potential,
            parts: vec![
                Part::Text("look:".into()),
                Part::Image(img),
                Part::Text("rate it".into()),
            ],
            sampling: Sampling {
                temperature: 0.7,
                top_p: 0.95,
                max_tokens: 64,
                seed: Some(5),
                model: None,
            },
            grounding: Grounding::default(),
        }
    }

    #[tokio::test]
    async fn wire_format_roles_parts_data_urls_and_auth_header() {
        let srv = canned(vec![(Duration::ZERO, http("200 OK", "", &ok_body()))]);
        let b = backend(&srv.url, 5.0, true);
        let r = b.chat(&request()).await.unwrap();
        assert_eq!(r.text, "Frontier 0");
        assert_eq!(
            r.usage,
            Usage {
                prompt_tokens: 12,
                completion_tokens: 3
            }
        );
        assert_eq!(r.finish_reason.as_deref(), Some("stop"));
        let raw = srv.seen.lock().unwrap()[0].clone();
        assert!(
            raw.starts_with("POST /v1/chat/completions HTTP/1.1"),
            "{raw}"
        );
        assert!(raw.to_ascii_lowercase().contains(&format!(
            "authorization: bearer {}",
            KEY.to_ascii_lowercase()
        )));
        let body = &raw[raw.find("\r\n\r\n").unwrap() + 4..];
        let v: serde_json::Value = serde_json::from_str(body).unwrap();
        assert_eq!(v["model"], "m-1");
        assert_eq!(v["messages"].as_array().unwrap().len(), 1);
        assert_eq!(v["messages"][0]["role"], "user");
        let content = v["messages"][0]["content"].as_array().unwrap();
        assert_eq!(content.len(), 3);
        assert_eq!(
            content[0],
            serde_json::json!({"type": "text", "text": "look:"})
        );
        assert_eq!(content[1]["type"], "image_url");
        assert!(
            content[1]["image_url"]["url"]
                .as_str()
                .unwrap()
                .starts_with("data:image/jpeg;base64,/9j/")
        );
        assert_eq!(content[1]["image_url"]["detail"], "high");
        assert_eq!(content[2]["text"], "rate it");
        assert!((v["temperature"].as_f64().unwrap() - 0.7).abs() < 1e-6);
        assert!((v["top_p"].as_f64().unwrap() - 0.95).abs() < 1e-6);
        assert_eq!(v["max_tokens"], 64);
        assert_eq!(v["seed"], 5);
        assert_eq!(v["scope"]["kind"], "potential");
        assert_eq!(v["scope"]["image_ids"], serde_json::json!([42]));
        // Without send_grounding no extension field is sent.
        let b2 = backend(&srv.url, 5.0, false);
        assert!(b2.body(&request()).unwrap().scope.is_none());
        // A request with its own model (the answer judge's) names it; an empty name does not.
        let mut judged = request();
        judged.sampling = judged.sampling.with_model("gpt-4-1106-preview");
        assert_eq!(b2.body(&judged).unwrap().model, "gpt-4-1106-preview");
        assert_ne!(judged.hash(), request().hash());
        judged.sampling = judged.sampling.with_model("");
        assert_eq!(b2.body(&judged).unwrap().model, "m-1");
        assert_eq!(judged.hash(), request().hash());
    }

    #[tokio::test]
    async fn status_codes_map_to_typed_errors_without_the_key() {
        let leak = format!(
            r#"{{"error":{{"message":"Incorrect API key provided: {KEY}","type":"invalid_request_error"}}}}"#
        );
        type Check = fn(&BackendError) -> bool;
        let cases: Vec<(String, Check)> = vec![
            (http("401 Unauthorized", "", &leak), |e| matches!(e, BackendError::Unauthorized { .. })),
            (http("403 Forbidden", "", &leak), |e| matches!(e, BackendError::Forbidden { .. })),
            (http("404 Not Found", "", "{}"), |e| matches!(e, BackendError::NotFound { .. })),
            (http("429 Too Many Requests", "Retry-After: 7\r\n", "{}"), |e| {
                matches!(e, BackendError::RateLimited { retry_after: Some(d), .. } if *d == Duration::from_secs(7))
            }),
            (http("500 Internal Server Error", "", &leak), |e| matches!(e, BackendError::Server { status: 500, .. })),
            (http("503 Service Unavailable", "", "busy"), |e| matches!(e, BackendError::Server { status: 503, .. })),
            (http("400 Bad Request", "", &leak), |e| matches!(e, BackendError::BadRequest { status: 400, .. })),
            (http("200 OK", "", "{\"choices\": [ {\"mess"), |e| matches!(e, BackendError::Malformed { .. })),
            (http("200 OK", "", "<html>hello</html>"), |e| matches!(e, BackendError::Malformed { .. })),
            (http("200 OK", "", r#"{"choices":[]}"#), |e| matches!(e, BackendError::Malformed { .. })),
            // Content-Length promises more than arrives: a truncated body.
            ("HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: 500\r\nConnection: close\r\n\r\n{\"choices\":".into(),
             |e| matches!(e, BackendError::Malformed { .. } | BackendError::Connect { .. })),
        ];
        let n = cases.len();
        let srv = canned(
            cases
                .iter()
                .map(|(r, _)| (Duration::ZERO, r.clone()))
                .collect(),
        );
        let b = backend(&srv.url, 5.0, false);
        for (i, (_, check)) in cases.iter().enumerate() {
            let e = b.chat(&request()).await.unwrap_err();
            assert!(check(&e), "case {i}: {e:?}");
            let shown = format!("{e} {e:?}");
            assert!(
                !shown.contains(KEY) && !shown.contains(&KEY[..8]),
                "key leaked in case {i}: {shown}"
            );
            assert!(
                shown.contains("/v1/chat/completions"),
                "case {i} does not name the URL: {shown}"
            );
        }
        assert_eq!(srv.seen.lock().unwrap().len(), n);
        assert!(!format!("{b:?}").contains(KEY));
    }

    #[tokio::test]
    async fn timeouts_and_refused_connections_are_typed() {
        let srv = canned(vec![(
            Duration::from_millis(1500),
            http("200 OK", "", &ok_body()),
        )]);
        let b = backend(&srv.url, 0.3, false);
        let e = b.chat(&request()).await.unwrap_err();
        assert!(matches!(e, BackendError::Timeout { .. }), "{e:?}");
        assert!(e.is_retryable());
        // Nobody listens on this port.
        let port = TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let b = backend(&format!("http://127.0.0.1:{port}/v1"), 2.0, false);
        let e = b.chat(&request()).await.unwrap_err();
        assert!(matches!(e, BackendError::Connect { .. }), "{e:?}");
        assert!(!e.to_string().contains(KEY));
    }

    #[test]
    fn retry_after_headers_and_scrubbing() {
        let mut h = reqwest::header::HeaderMap::new();
        h.insert("retry-after", "2.5".parse().unwrap());
        assert_eq!(retry_after(&h), Some(Duration::from_millis(2500)));
        h.insert("retry-after-ms", "120".parse().unwrap());
        assert_eq!(retry_after(&h), Some(Duration::from_millis(120)));
        // A server's absurd value is ignored, not a panic (regression: `1e300` ms panicked).
        h.insert("retry-after-ms", "1e300".parse().unwrap());
        assert_eq!(retry_after(&h), Some(Duration::from_millis(2500)));
        h.insert("retry-after", "1e300".parse().unwrap());
        assert_eq!(retry_after(&h), None);
        let k = ApiKey::new(KEY);
        assert_eq!(format!("{k:?}"), "ApiKey(***)");
        let s = scrub(
            &format!("bad key {KEY} / {}...{}", &KEY[..8], &KEY[KEY.len() - 4..]),
            Some(&k),
        );
        assert!(!s.contains("SECRET") && !s.contains("cdef"), "{s}");
    }
}
