//! The HTTP side of the daemon (actix-web): the JSON API under `/api`, the SSE event stream,
//! `/metrics`, `/openapi.json`, `/healthz`, the dashboard at `/` and the episode pages at
//! `/runs/{id}/episodes/{index}`. Handlers are thin: they check ids, read the store or the hub,
//! and hand submissions, cancels and resumes to the engine. Errors are JSON
//! `{"error": "..."}` with a 4xx/5xx status.
//!
//! Parts: `runs` (runs and their recorded episodes), `live` (events, live maps, the
//! dashboard and the service routes) and `episode` (the episode page, sights and images).

mod episode;
mod live;
mod runs;

use crate::ServeError;
use crate::engine::{ControlError, EngineHandle, SharedStore};
use crate::hub::Hub;
use actix_web::body::MessageBody;
use actix_web::dev::{ServiceRequest, ServiceResponse};
use actix_web::middleware::Next;
use actix_web::web::{self, Data};
use actix_web::{App, HttpResponse, HttpServer, http::StatusCode};
use scope_core::config::ScopeConfig;
use scope_eval::store::Store;
use scope_runtime::record::EpisodeRecord;
use scope_runtime::summary::RunSummary;
use scope_vlm::Gateway;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// Renders the Prometheus text of the process's metrics recorder.
pub type MetricsRender = Arc<dyn Fn() -> String + Send + Sync>;

/// How `scope serve` starts the daemon.
pub struct ServeOptions {
    /// The config file runs are resolved over (as given to `scope serve --config`).
    pub base_file: Option<PathBuf>,
    /// The `--set` overrides runs are resolved over.
    pub base_sets: Vec<String>,
    /// The bearer token (read from `daemon.token_env` by the caller), if any.
    pub token: Option<String>,
    /// The `/metrics` renderer (`None`: the route answers 503).
    pub metrics: Option<MetricsRender>,
    /// Called once with the bound address (the CLI prints it).
    pub on_bound: Option<Box<dyn FnOnce(std::net::SocketAddr) + Send>>,
    /// Coordinate a cluster instead of running episodes here (`scope serve --cluster`).
    pub cluster: Option<crate::engine::ClusterPlan>,
}

impl std::fmt::Debug for ServeOptions {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ServeOptions")
            .field("base_file", &self.base_file)
            .field("base_sets", &self.base_sets)
            .field("token", &self.token.as_ref().map(|_| "<set>"))
            .field("cluster", &self.cluster.as_ref().map(|c| &c.url))
            .finish_non_exhaustive()
    }
}

struct AppState {
    store: SharedStore,
    hub: Arc<Hub>,
    engine: EngineHandle,
    cfg: Arc<ScopeConfig>,
    base_file: Option<PathBuf>,
    base_sets: Vec<String>,
    token: Option<String>,
    metrics: Option<MetricsRender>,
    counter: std::sync::atomic::AtomicU64,
}

/// A JSON error response.
fn error(status: StatusCode, message: impl std::fmt::Display) -> HttpResponse {
    HttpResponse::build(status).json(serde_json::json!({ "error": message.to_string() }))
}

fn control_error(e: ControlError) -> HttpResponse {
    let status = match &e {
        ControlError::Unknown(_) => StatusCode::NOT_FOUND,
        ControlError::Conflict { .. } => StatusCode::CONFLICT,
        ControlError::Stopping => StatusCode::SERVICE_UNAVAILABLE,
        ControlError::Store(_) => StatusCode::INTERNAL_SERVER_ERROR,
    };
    error(status, e)
}

/// The 400 response for a malformed run id, or `None` when it is well formed.
fn bad_id(id: &str) -> Option<HttpResponse> {
    (!crate::auth::valid_run_id(id)).then(|| {
        error(
            StatusCode::BAD_REQUEST,
            "run id must be 1-128 characters of [A-Za-z0-9_-]",
        )
    })
}

fn store_error(e: scope_eval::store::StoreError) -> HttpResponse {
    match e {
        scope_eval::store::StoreError::UnknownRun { run_id, .. } => {
            error(StatusCode::NOT_FOUND, format!("no run {run_id}"))
        }
        other => error(StatusCode::INTERNAL_SERVER_ERROR, other),
    }
}

/// The metrics of a finished run: the summary (SR/SPL overall and per goal type, VLM usage,
/// wall time) and the evaluation (GOAT metrics, ECE of the final choices, and for A-EQA the
/// judge's marks with blind-answer fallbacks, LLM-Match and LLM-SPL — judged through `gateway`,
/// the run's shared gateway).
///
/// # Errors
/// A message when the prompts cannot be loaded or a metric cannot be computed.
pub async fn run_metrics(
    cfg: &ScopeConfig,
    gateway: &Gateway,
    episodes: &[EpisodeRecord],
    wall_s: f64,
) -> Result<serde_json::Value, String> {
    let summary = RunSummary::of(episodes, wall_s);
    let prompts = scope_vlm::prompt::PromptSet::from_config(&cfg.vlm).map_err(|e| e.to_string())?;
    let evaluation = scope_eval::evaluation::evaluate(cfg, gateway, &prompts, episodes)
        .await
        .map_err(|e| e.to_string())?;
    Ok(serde_json::json!({
        "summary": summary,
        "evaluation": evaluation,
    }))
}

async fn require_token(
    req: ServiceRequest,
    next: Next<impl MessageBody + 'static>,
) -> Result<ServiceResponse<actix_web::body::BoxBody>, actix_web::Error> {
    let token = req
        .app_data::<Data<AppState>>()
        .and_then(|s| s.token.clone());
    if let Some(t) = token
        && req.path() != "/healthz"
        && !crate::auth::authorized(req.headers(), req.query_string(), &t)
    {
        let resp = HttpResponse::Unauthorized()
            .insert_header(("WWW-Authenticate", "Bearer"))
            .json(serde_json::json!({ "error": "a bearer token is required" }));
        return Ok(req.into_response(resp));
    }
    Ok(next.call(req).await?.map_into_boxed_body())
}

fn configure(cfg: &mut web::ServiceConfig, max_body: usize) {
    cfg.app_data(
        web::JsonConfig::default()
            .limit(max_body)
            .error_handler(|err, _| {
                let status = match &err {
                    actix_web::error::JsonPayloadError::Overflow { .. }
                    | actix_web::error::JsonPayloadError::OverflowKnownLength { .. } => {
                        StatusCode::PAYLOAD_TOO_LARGE
                    }
                    _ => StatusCode::BAD_REQUEST,
                };
                let msg = format!("request body: {err}");
                actix_web::error::InternalError::from_response(err, error(status, msg)).into()
            }),
    )
    .app_data(web::PayloadConfig::new(max_body))
    .app_data(web::PathConfig::default().error_handler(|err, _| {
        let msg = format!("path: {err}");
        actix_web::error::InternalError::from_response(err, error(StatusCode::BAD_REQUEST, msg))
            .into()
    }))
    .route("/", web::get().to(live::dashboard))
    .route("/healthz", web::get().to(live::healthz))
    .route("/metrics", web::get().to(live::metrics))
    .route("/openapi.json", web::get().to(live::openapi))
    .route("/api/live", web::get().to(live::live))
    .route("/api/events", web::get().to(live::events))
    .route("/api/workers", web::get().to(live::workers))
    .route("/api/runs", web::get().to(runs::list_runs))
    .route("/api/runs", web::post().to(runs::submit))
    .route("/api/runs/{id}", web::get().to(runs::get_run))
    .route("/api/runs/{id}/cancel", web::post().to(runs::cancel))
    .route("/api/runs/{id}/resume", web::post().to(runs::resume))
    .route(
        "/api/runs/{id}/episodes",
        web::get().to(runs::list_episodes),
    )
    .route(
        "/api/runs/{id}/episodes/{index}",
        web::get().to(runs::get_episode),
    )
    .route(
        "/api/runs/{id}/episodes/{index}/map.png",
        web::get().to(live::live_map),
    )
    .route(
        "/api/runs/{id}/episodes/{index}/sight",
        web::get().to(episode::sight),
    )
    .route(
        "/api/runs/{id}/episodes/{index}/sight/view.jpg",
        web::get().to(episode::view_jpg),
    )
    .route(
        "/api/runs/{id}/episodes/{index}/sight/frontier/{fid}.jpg",
        web::get().to(episode::frontier_jpg),
    )
    .route(
        "/api/runs/{id}/episodes/{index}/sight/decision/{n}.jpg",
        web::get().to(episode::decision_jpg),
    )
    .route(
        "/api/runs/{id}/images/{hash}",
        web::get().to(episode::stored_image),
    )
    .route("/runs/{id}/episodes/{index}", web::get().to(episode::page))
    .default_service(web::to(|| async {
        error(StatusCode::NOT_FOUND, "no such route (see /openapi.json)")
    }));
}

/// Runs the daemon until SIGTERM or SIGINT, then drains: no new episodes start, running ones
/// get `daemon.drain_timeout_s` to finish and be recorded, and the process returns.
///
/// # Errors
/// [`ServeError`] when the bind policy refuses the address, the address cannot be bound, the
/// store cannot be opened or the engine cannot start.
pub fn serve(cfg: ScopeConfig, opts: ServeOptions) -> Result<(), ServeError> {
    let d = cfg.daemon.clone();
    let addr: std::net::SocketAddr =
        d.bind
            .parse()
            .map_err(|e: std::net::AddrParseError| ServeError::Bind {
                bind: d.bind.clone(),
                source: std::io::Error::new(std::io::ErrorKind::InvalidInput, e),
            })?;
    crate::auth::check_bind(&addr, opts.token.as_deref(), &d.token_env)?;
    let token = opts.token.filter(|t| !t.is_empty());
    if let Some(parent) = d.db.parent()
        && !parent.as_os_str().is_empty()
    {
        std::fs::create_dir_all(parent).map_err(|source| {
            ServeError::Store(scope_eval::store::StoreError::Io {
                path: d.db.clone(),
                source,
            })
        })?;
    }
    let store = Arc::new(std::sync::Mutex::new(Store::open(&d.db)?));
    let listener = std::net::TcpListener::bind(addr).map_err(|source| ServeError::Bind {
        bind: d.bind.clone(),
        source,
    })?;
    let bound = listener.local_addr().map_err(|source| ServeError::Bind {
        bind: d.bind.clone(),
        source,
    })?;
    let hub = Hub::new(d.event_buffer, d.recent_errors, d.map_px_per_cell);
    let (engine, join) = crate::engine::start(
        store.clone(),
        hub.clone(),
        d.max_running_runs as usize,
        Duration::from_secs_f64(d.drain_timeout_s),
        opts.cluster,
    )
    .map_err(ServeError::Engine)?;
    let state = Data::new(AppState {
        store,
        hub,
        engine: engine.clone(),
        cfg: Arc::new(cfg),
        base_file: opts.base_file,
        base_sets: opts.base_sets,
        token,
        metrics: opts.metrics,
        counter: std::sync::atomic::AtomicU64::new(0),
    });
    let max_body = d.max_body_bytes;
    let drain = Duration::from_secs_f64(d.drain_timeout_s);
    let result = actix_web::rt::System::new().block_on(async move {
        let server = HttpServer::new(move || {
            App::new()
                .app_data(state.clone())
                .wrap(actix_web::middleware::from_fn(require_token))
                .configure(|c| configure(c, max_body))
        })
        .workers(2)
        .disable_signals()
        .shutdown_timeout(5)
        .listen(listener)
        .map_err(|source| ServeError::Bind {
            bind: bound.to_string(),
            source,
        })?
        .run();
        if let Some(f) = opts.on_bound {
            f(bound);
        }
        tracing::info!(%bound, "scope serve listening");
        let handle = server.handle();
        actix_web::rt::spawn(async move {
            wait_for_signal().await;
            tracing::info!("signal received: draining in-flight episodes");
            engine.drain(drain).await;
            handle.stop(true).await;
        });
        server.await.map_err(ServeError::Server)
    });
    let _ = join.join();
    result
}

async fn wait_for_signal() {
    use tokio::signal::unix::{SignalKind, signal};
    match (
        signal(SignalKind::terminate()),
        signal(SignalKind::interrupt()),
    ) {
        (Ok(mut term), Ok(mut int)) => {
            tokio::select! {
                _ = term.recv() => {}
                _ = int.recv() => {}
            }
        }
        _ => {
            tracing::warn!("cannot install signal handlers; stop the daemon with SIGKILL");
            std::future::pending::<()>().await;
        }
    }
}
