//! The surrogate VLM as an OpenAI-compatible HTTP server (`scope vlm-sim serve`), so the
//! `openai` client path is exercised end to end.
//!
//! `POST /v1/chat/completions` rebuilds the [`VlmRequest`] from the body — text parts as sent,
//! image parts named by the extension field `scope.image_ids`, the call kind and grounding from
//! `scope` — and answers through [`Surrogate::respond`]: the same answer the in-process
//! surrogate gives for the same request, with the configured latency and faults turned into
//! real HTTP: 429 with `Retry-After`, 500, a hang, a truncated body. `GET /v1/models` lists the
//! surrogate's model. A request without the `scope` field is a 400 that says so.
//!
//! Bad input is a 400 whose JSON error message says what is wrong: a body that is not JSON (with
//! line and column), the wrong `Content-Type` (naming the one sent), a body over the size limit,
//! or a value of the wrong type or a missing key (naming its JSON path, `messages[0].content`).
//! No input makes it answer 5xx or drop the connection (fuzzed in `tests/fuzz_bytes.rs`).
//!
//! The server runs on its own thread with its own actix `System`, so it can live inside a test
//! or beside a tokio runtime without blocking either.
//!
//! With [`ServerOptions::log_requests`] it appends one JSON line per chat request it received,
//! before answering (also when the answer is an injected fault or a 400 for a missing `scope`
//! field): `{"kind": <call kind from the scope extension, or null>, "prompt": <text with image
//! placeholders>, "image_hashes": [<SHA-256 of each image's bytes>], "in_flight": <chat
//! requests being handled at its arrival, itself included>, "t_ms": <milliseconds since the
//! server started>}` (the last two show what the clients' limits let through), as
//! [`WirePrompt::of`] renders the body — what a transcript can be checked against. A body that
//! is not a chat request at all (the 400s above) has no prompt and is not logged. Headers are
//! never logged; a line that cannot be written is a warning, never a failed request.

use crate::request::{Image, Part, Sampling, VlmRequest};
use crate::surrogate::{Fault, Surrogate};
use crate::transcript::WirePrompt;
use crate::wire::{
    ChatChoice, ChatRequest, ChatResponse, ChatUsage, ChoiceMessage, ContentPart, ErrorBody,
    ErrorDetail, MessageContent, ModelEntry, ModelList,
};
use actix_web::{App, HttpResponse, HttpServer, web};
use scope_core::config::SurrogateConfig;
use std::io::Write as _;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// Errors starting the server.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// The address could not be bound.
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The server thread ended before reporting its address, or while serving.
    #[error("the vlm-sim server stopped: {0}")]
    Stopped(String),
    /// The request log could not be opened.
    #[error("cannot open the request log {path}: {source}")]
    RequestLog {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// How a server runs, beyond the surrogate's settings.
#[derive(Clone, Debug)]
pub struct ServerOptions {
    /// HTTP worker threads (at least one is used).
    pub workers: usize,
    /// Append one JSON line per chat request received to this file (created if needed; see the
    /// module documentation).
    pub log_requests: Option<PathBuf>,
}

impl Default for ServerOptions {
    /// Two workers, no request log (the CLI's defaults).
    fn default() -> Self {
        Self {
            workers: 2,
            log_requests: None,
        }
    }
}

impl ServerOptions {
    /// `workers` HTTP worker threads, no request log.
    pub fn with_workers(workers: usize) -> Self {
        Self {
            workers,
            log_requests: None,
        }
    }
}

/// The request log: one JSON line per chat request, appended under a lock so lines from
/// concurrent workers never interleave.
#[derive(Debug)]
struct RequestLog {
    path: PathBuf,
    file: Mutex<std::fs::File>,
    in_flight: std::sync::atomic::AtomicUsize,
    t0: std::time::Instant,
}

/// A chat request being handled (counted in [`RequestLog::in_flight`] until dropped).
struct Handling<'a>(&'a RequestLog, usize);

impl Drop for Handling<'_> {
    fn drop(&mut self) {
        self.0
            .in_flight
            .fetch_sub(1, std::sync::atomic::Ordering::SeqCst);
    }
}

impl RequestLog {
    fn open(path: &Path) -> Result<Self, ServerError> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|source| ServerError::RequestLog {
                path: path.to_owned(),
                source,
            })?;
        Ok(Self {
            path: path.to_owned(),
            file: Mutex::new(file),
            in_flight: std::sync::atomic::AtomicUsize::new(0),
            t0: std::time::Instant::now(),
        })
    }

    /// Counts a chat request in until the returned guard is dropped.
    fn enter(&self) -> Handling<'_> {
        let n = self
            .in_flight
            .fetch_add(1, std::sync::atomic::Ordering::SeqCst)
            + 1;
        Handling(self, n)
    }

    /// Appends the line of `body`, which arrived with `in_flight` requests being handled
    /// (itself included); a failure is logged, not returned.
    fn append(&self, body: &ChatRequest, in_flight: usize) {
        let wire = WirePrompt::of(body);
        let mut line = serde_json::json!({
            "kind": body.scope.as_ref().map(|s| s.kind.as_str()),
            "prompt": wire.prompt,
            "image_hashes": wire.image_hashes,
            "in_flight": in_flight,
            "t_ms": self.t0.elapsed().as_millis() as u64,
        })
        .to_string();
        line.push('\n');
        // A poisoned lock still holds a usable file (every line is written whole).
        let mut f = self.file.lock().unwrap_or_else(|e| e.into_inner());
        if let Err(e) = f.write_all(line.as_bytes()) {
            tracing::warn!(path = %self.path.display(), error = %e, "cannot append to the request log");
        }
    }
}

/// The optional request log, as the handlers see it.
type LogData = web::Data<Option<RequestLog>>;

fn open_log(opts: &ServerOptions) -> Result<LogData, ServerError> {
    Ok(web::Data::new(
        opts.log_requests
            .as_deref()
            .map(RequestLog::open)
            .transpose()?,
    ))
}

/// A running server on a background thread; stops when dropped or on [`RunningServer::stop`].
#[derive(Debug)]
pub struct RunningServer {
    /// The bound address (with the real port when 0 was asked for).
    pub addr: SocketAddr,
    handle: actix_web::dev::ServerHandle,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl RunningServer {
    /// The base URL clients use (`http://127.0.0.1:PORT/v1`).
    pub fn base_url(&self) -> String {
        format!("http://{}/v1", self.addr)
    }

    /// Stops accepting, finishes in-flight requests and joins the thread.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        let h = self.handle.clone();
        // `stop` returns a future; the server's own System drives it.
        drop(
            std::thread::spawn(move || {
                actix_web::rt::System::new().block_on(h.stop(false));
            })
            .join(),
        );
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for RunningServer {
    fn drop(&mut self) {
        if self.thread.is_some() {
            self.shutdown();
        }
    }
}

fn error(status: actix_web::http::StatusCode, kind: &str, message: &str) -> HttpResponse {
    HttpResponse::build(status).json(ErrorBody {
        error: ErrorDetail {
            message: message.to_owned(),
            kind: kind.to_owned(),
        },
    })
}

/// Rebuilds the request the client sent.
///
/// # Errors
/// A message for the 400 answer.
pub fn request_from_wire(body: &ChatRequest) -> Result<VlmRequest, String> {
    let Some(ext) = &body.scope else {
        return Err(
            "the surrogate needs the `scope` extension field with the call kind and \
                    grounding (set vlm.openai.send_grounding = true)"
                .into(),
        );
    };
    let mut parts = Vec::new();
    let mut ids = ext.image_ids.iter();
    for m in body.messages.iter().filter(|m| m.role == "user") {
        match &m.content {
            MessageContent::Text(t) => parts.push(Part::Text(t.clone())),
            MessageContent::Parts(ps) => {
                for p in ps {
                    match p {
                        ContentPart::Text { text } => parts.push(Part::Text(text.clone())),
                        ContentPart::ImageUrl { .. } => {
                            let id = ids.next().ok_or("more image parts than scope.image_ids")?;
                            let g = ext.grounding.image(*id);
                            let img = Image::reference(*id).with_grounding(
                                g.map(|g| g.visible.clone()).unwrap_or_default(),
                                g.and_then(|g| g.room_type.clone()),
                            );
                            parts.push(Part::Image(Arc::new(img)));
                        }
                    }
                }
            }
        }
    }
    let d = Sampling::default();
    Ok(VlmRequest {
        kind: ext.kind,
        parts,
        sampling: Sampling {
            temperature: body.temperature.unwrap_or(d.temperature),
            top_p: body.top_p.unwrap_or(d.top_p),
            max_tokens: body.max_tokens.unwrap_or(d.max_tokens),
            seed: body.seed,
            // The surrogate answers whatever model is asked for (its key names no model).
            model: None,
        },
        grounding: ext.grounding.clone(),
    })
}

/// The longest error message the server sends (serde quotes offending values, which may be huge).
const MAX_MESSAGE_CHARS: usize = 400;

/// `message`, cut to [`MAX_MESSAGE_CHARS`] characters.
fn clip(message: &str) -> String {
    if message.chars().count() <= MAX_MESSAGE_CHARS {
        return message.to_owned();
    }
    let mut out: String = message.chars().take(MAX_MESSAGE_CHARS).collect();
    out.push_str("… (cut)");
    out
}

/// Reads a chat-completions body from parsed JSON, naming the JSON path of a value of the wrong
/// type or a missing key ("request body at `messages[0].content`: ...").
///
/// # Errors
/// The message for the 400 answer.
pub fn chat_request_from_json(body: serde_json::Value) -> Result<ChatRequest, String> {
    serde_path_to_error::deserialize::<_, ChatRequest>(body).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        if path == "." || path.is_empty() {
            format!("request body: {inner}")
        } else {
            format!("request body at `{path}`: {inner}")
        }
    })
}

/// The 400 message for a body the JSON extractor refused.
fn payload_message(e: &actix_web::error::JsonPayloadError, req: &actix_web::HttpRequest) -> String {
    use actix_web::error::JsonPayloadError as E;
    match e {
        E::ContentType => match req.headers().get(actix_web::http::header::CONTENT_TYPE) {
            Some(ct) => format!(
                "Content type error: the body must be sent as `application/json`, not `{}`",
                String::from_utf8_lossy(ct.as_bytes())
            ),
            None => "Content type error: the body must be sent as `application/json` (no \
                     Content-Type header)"
                .into(),
        },
        E::Deserialize(j) => format!("request body is not valid JSON: {j}"),
        other => other.to_string(),
    }
}

async fn chat(
    state: web::Data<Surrogate>,
    log: LogData,
    body: web::Json<serde_json::Value>,
) -> HttpResponse {
    use actix_web::http::StatusCode;
    let body = match chat_request_from_json(body.into_inner()) {
        Ok(b) => b,
        Err(m) => return error(StatusCode::BAD_REQUEST, "invalid_request_error", &clip(&m)),
    };
    let handling = log.as_ref().as_ref().map(RequestLog::enter);
    if let Some(h) = &handling {
        h.0.append(&body, h.1);
    }
    let req = match request_from_wire(&body) {
        Ok(r) => r,
        Err(m) => return error(StatusCode::BAD_REQUEST, "invalid_request_error", &m),
    };
    match state.respond(&req).await {
        Ok(ans) => {
            let resp = ChatResponse {
                id: format!("chatcmpl-{}", &req.surrogate_key().to_string()[..16]),
                object: "chat.completion".into(),
                created: 0,
                model: ans.model,
                choices: vec![ChatChoice {
                    index: 0,
                    message: ChoiceMessage {
                        role: "assistant".into(),
                        content: Some(ans.text),
                    },
                    finish_reason: ans.finish_reason,
                }],
                usage: Some(ChatUsage {
                    prompt_tokens: ans.usage.prompt_tokens,
                    completion_tokens: ans.usage.completion_tokens,
                    total_tokens: ans.usage.prompt_tokens + ans.usage.completion_tokens,
                }),
            };
            HttpResponse::Ok().json(resp)
        }
        Err(Fault::RateLimited(d)) => {
            let secs = d.as_secs_f64();
            let mut r = error(
                StatusCode::TOO_MANY_REQUESTS,
                "rate_limit_exceeded",
                "injected rate limit",
            );
            let h = r.headers_mut();
            if let Ok(v) = format!("{}", secs.ceil() as u64).parse() {
                h.insert(actix_web::http::header::RETRY_AFTER, v);
            }
            if let Ok(v) = format!("{}", (secs * 1000.0).round() as u64).parse() {
                h.insert(
                    actix_web::http::header::HeaderName::from_static("retry-after-ms"),
                    v,
                );
            }
            r
        }
        Err(Fault::Server) => error(
            StatusCode::INTERNAL_SERVER_ERROR,
            "server_error",
            "injected server error",
        ),
        Err(Fault::Hang(_)) => error(StatusCode::GATEWAY_TIMEOUT, "timeout", "injected hang"),
        Err(Fault::Truncated) => {
            let ans = state.answer(&req);
            let full =
                serde_json::json!({"choices": [{"message": {"content": ans.text}}]}).to_string();
            let cut = full.len() / 2;
            HttpResponse::Ok()
                .content_type("application/json")
                .body(full.as_bytes()[..cut].to_vec())
        }
    }
}

async fn models(state: web::Data<Surrogate>) -> HttpResponse {
    HttpResponse::Ok().json(ModelList {
        object: "list".into(),
        data: vec![ModelEntry {
            id: state.config().model.clone(),
            object: "model".into(),
            owned_by: "scope-vlm-sim".into(),
        }],
    })
}

fn configure(data: web::Data<Surrogate>, log: LogData) -> impl Fn(&mut web::ServiceConfig) + Clone {
    move |c: &mut web::ServiceConfig| {
        c.app_data(data.clone())
            .app_data(log.clone())
            .app_data(
                web::JsonConfig::default()
                    .limit(256 * 1024 * 1024)
                    .error_handler(|e, req| {
                        let msg = clip(&payload_message(&e, req));
                        actix_web::error::InternalError::from_response(
                            e,
                            error(
                                actix_web::http::StatusCode::BAD_REQUEST,
                                "invalid_request_error",
                                &msg,
                            ),
                        )
                        .into()
                    }),
            )
            .route("/v1/chat/completions", web::post().to(chat))
            .route("/v1/models", web::get().to(models));
    }
}

/// Starts the server on a background thread (signals are not caught: the owner stops it).
///
/// # Errors
/// [`ServerError::Bind`] when the address is taken.
pub fn spawn(
    cfg: &SurrogateConfig,
    addr: SocketAddr,
    workers: usize,
) -> Result<RunningServer, ServerError> {
    spawn_with(cfg, addr, &ServerOptions::with_workers(workers))
}

/// [`spawn`] with [`ServerOptions`] (workers, request log).
///
/// # Errors
/// [`ServerError::Bind`] when the address is taken, [`ServerError::RequestLog`] when the
/// request log cannot be opened.
pub fn spawn_with(
    cfg: &SurrogateConfig,
    addr: SocketAddr,
    opts: &ServerOptions,
) -> Result<RunningServer, ServerError> {
    let data = web::Data::new(Surrogate::new(cfg));
    let log = open_log(opts)?;
    let workers = opts.workers;
    let (tx, rx) = std::sync::mpsc::channel();
    let thread = std::thread::spawn(move || {
        let sys = actix_web::rt::System::new();
        sys.block_on(async move {
            let conf = configure(data, log);
            let srv = match HttpServer::new(move || App::new().configure(conf.clone()))
                .workers(workers.max(1))
                .disable_signals()
                .backlog(4096)
                .bind(addr)
            {
                Ok(s) => s,
                Err(source) => {
                    let _ = tx.send(Err(ServerError::Bind { addr, source }));
                    return;
                }
            };
            let bound = srv.addrs().first().copied().unwrap_or(addr);
            let server = srv.run();
            let _ = tx.send(Ok((bound, server.handle())));
            if let Err(e) = server.await {
                tracing::error!(error = %e, "vlm-sim server failed");
            }
        });
    });
    match rx.recv() {
        Ok(Ok((addr, handle))) => {
            tracing::info!(%addr, "vlm-sim serving");
            Ok(RunningServer {
                addr,
                handle,
                thread: Some(thread),
            })
        }
        Ok(Err(e)) => {
            let _ = thread.join();
            Err(e)
        }
        Err(_) => Err(ServerError::Stopped("the server thread ended".into())),
    }
}

/// Serves in the foreground until Ctrl-C / SIGTERM (the CLI).
///
/// # Errors
/// [`ServerError`] when the address cannot be bound or the server fails.
pub fn serve_blocking(
    cfg: &SurrogateConfig,
    addr: SocketAddr,
    workers: usize,
) -> Result<(), ServerError> {
    serve_blocking_with(cfg, addr, &ServerOptions::with_workers(workers))
}

/// [`serve_blocking`] with [`ServerOptions`] (workers, request log).
///
/// # Errors
/// [`ServerError`] when the address cannot be bound, the request log cannot be opened or the
/// server fails.
pub fn serve_blocking_with(
    cfg: &SurrogateConfig,
    addr: SocketAddr,
    opts: &ServerOptions,
) -> Result<(), ServerError> {
    let data = web::Data::new(Surrogate::new(cfg));
    let log = open_log(opts)?;
    if let Some(p) = &opts.log_requests {
        tracing::info!(path = %p.display(), "vlm-sim appends every chat request it receives to the request log");
    }
    let workers = opts.workers;
    actix_web::rt::System::new().block_on(async move {
        let conf = configure(data, log);
        let srv = HttpServer::new(move || App::new().configure(conf.clone()))
            .workers(workers.max(1))
            .backlog(4096)
            .bind(addr)
            .map_err(|source| ServerError::Bind { addr, source })?;
        for a in srv.addrs() {
            tracing::info!(addr = %a, "vlm-sim serving OpenAI-compatible /v1/chat/completions and /v1/models");
        }
        srv.run().await.map_err(|e| ServerError::Stopped(e.to_string()))
    })
}

#[cfg(test)]
mod tests;
