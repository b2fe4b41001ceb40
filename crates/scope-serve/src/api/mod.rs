//! The HTTP side of the daemon (actix-web): the JSON API under `/api`, the SSE event stream,
//! `/metrics`, `/openapi.json`, `/healthz` and the dashboard at `/`. Handlers are thin: they
//! check ids, read the store or the hub, and hand submissions, cancels and resumes to the
//! engine. Errors are JSON `{"error": "..."}` with a 4xx/5xx status.

use crate::ServeError;
use crate::engine::{ControlError, EngineHandle, SharedStore, lock_store};
use crate::hub::{Event, Hub};
use crate::request::{DaemonPlan, Limits, RunRequest, resolve};
use actix_web::body::MessageBody;
use actix_web::dev::{ServiceRequest, ServiceResponse};
use actix_web::middleware::Next;
use actix_web::web::{self, Bytes, Data, Json, Path as UrlPath, Query};
use actix_web::{App, HttpResponse, HttpServer, Responder, http::StatusCode};
use scope_core::config::ScopeConfig;
use scope_eval::store::{RunRow, RunStatus, Store};
use scope_runtime::record::{EpisodeRecord, EpisodeStatus};
use scope_runtime::summary::RunSummary;
use scope_vlm::Gateway;
use serde::{Deserialize, Serialize};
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
}

impl std::fmt::Debug for ServeOptions {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ServeOptions")
            .field("base_file", &self.base_file)
            .field("base_sets", &self.base_sets)
            .field("token", &self.token.as_ref().map(|_| "<set>"))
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

#[derive(Serialize)]
struct RunView {
    run_id: String,
    created_at_unix_s: i64,
    variant: String,
    benchmark: String,
    seed: u64,
    status: String,
    config_hash: String,
    project_version: String,
    episodes_total: Option<u32>,
    episodes_recorded: usize,
    progress: Option<crate::hub::RunProgress>,
    metrics: Option<serde_json::Value>,
    /// Why a failed run failed (its metrics, if any, are not a result).
    failure: Option<String>,
}

fn run_view(s: &Store, hub: &Hub, r: &RunRow) -> RunView {
    let plan = serde_json::from_str::<DaemonPlan>(&r.plan).ok();
    let progress = hub.run_progress(&r.run_id);
    let recorded = s.finished_episodes(&r.run_id).map_or(0, |d| d.len());
    let metrics = s
        .run_metrics(&r.run_id)
        .ok()
        .flatten()
        .and_then(|m| serde_json::from_str(&m).ok());
    let total = progress
        .as_ref()
        .map(|p| p.episodes_total)
        .or_else(|| plan.filter(|p| p.dataset.is_none()).map(|p| p.episodes));
    RunView {
        run_id: r.run_id.clone(),
        created_at_unix_s: r.created_at_unix_s,
        variant: r.variant.clone(),
        benchmark: r.benchmark.as_str().to_owned(),
        seed: r.seed,
        status: r.status.as_str().to_owned(),
        config_hash: r.config_hash.clone(),
        project_version: r.project_version.clone(),
        episodes_total: total,
        episodes_recorded: recorded,
        progress,
        metrics,
        failure: s.run_failure(&r.run_id).ok().flatten(),
    }
}

async fn list_runs(st: Data<AppState>) -> HttpResponse {
    let s = lock_store(&st.store);
    match s.list_runs() {
        Ok(runs) => {
            let v: Vec<RunView> = runs.iter().map(|r| run_view(&s, &st.hub, r)).collect();
            HttpResponse::Ok().json(v)
        }
        Err(e) => store_error(e),
    }
}

async fn submit(st: Data<AppState>, body: Json<RunRequest>) -> HttpResponse {
    let d = &st.cfg.daemon;
    let limits = Limits {
        max_episodes: d.max_episodes_per_run,
        max_seeds: d.max_seeds,
        datasets_dir: (!d.datasets_dir.as_os_str().is_empty()).then_some(d.datasets_dir.as_path()),
    };
    let planned = match resolve(&body, st.base_file.as_deref(), &st.base_sets, limits) {
        Ok(p) => p,
        Err(e) => return error(StatusCode::BAD_REQUEST, e),
    };
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |t| t.as_millis());
    let mut ids = Vec::new();
    for p in planned {
        let n = st
            .counter
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let id = format!(
            "{}-{}-s{}-{stamp}-{n}",
            body.variant,
            p.benchmark.as_str(),
            p.seed
        );
        let toml = match p.cfg.to_toml() {
            Ok(t) => t,
            Err(e) => return error(StatusCode::INTERNAL_SERVER_ERROR, e),
        };
        let mut row = RunRow::new(&id, toml, p.seed, &body.variant, p.benchmark);
        row.status = RunStatus::Queued;
        row.plan = match serde_json::to_string(&p.plan) {
            Ok(j) => j,
            Err(e) => return error(StatusCode::INTERNAL_SERVER_ERROR, e),
        };
        if let Err(e) = lock_store(&st.store).create_run(&row) {
            return error(StatusCode::INTERNAL_SERVER_ERROR, e);
        }
        st.hub.run_status(&id, "queued", None);
        if let Err(e) = st.engine.enqueue(&id) {
            return control_error(e);
        }
        ids.push(id);
    }
    HttpResponse::Created().json(serde_json::json!({ "runs": ids }))
}

#[derive(Serialize)]
struct EpisodeRow {
    index: u32,
    id: String,
    scene: String,
    status: String,
    reason: Option<String>,
    steps: u32,
    wall_s: f64,
    subtasks: usize,
    successes: usize,
}

async fn get_run(st: Data<AppState>, id: UrlPath<String>) -> HttpResponse {
    if let Some(r) = bad_id(&id) {
        return r;
    }
    let s = lock_store(&st.store);
    let row = match s.run(&id) {
        Ok(r) => r,
        Err(e) => return store_error(e),
    };
    let episodes = match s.episodes(&id) {
        Ok(e) => e,
        Err(e) => return store_error(e),
    };
    let rows: Vec<EpisodeRow> = episodes
        .iter()
        .map(|e| EpisodeRow {
            index: e.index,
            id: e.id.clone(),
            scene: e.scene.clone(),
            status: match &e.status {
                EpisodeStatus::Finished => "finished".into(),
                EpisodeStatus::Failed(_) => "failed".into(),
            },
            reason: match &e.status {
                EpisodeStatus::Failed(r) => Some(r.clone()),
                EpisodeStatus::Finished => None,
            },
            steps: e.steps,
            wall_s: e.wall_s,
            subtasks: e.subtasks.len(),
            successes: e
                .subtasks
                .iter()
                .filter(|t| t.success == Some(true))
                .count(),
        })
        .collect();
    let view = run_view(&s, &st.hub, &row);
    HttpResponse::Ok().json(serde_json::json!({
        "run": view,
        "config_toml": row.config_toml,
        "plan": serde_json::from_str::<serde_json::Value>(&row.plan).unwrap_or_default(),
        "episodes": rows,
        "live": st.hub.live_views().into_iter().filter(|v| v.run == *id).collect::<Vec<_>>(),
    }))
}

async fn list_episodes(st: Data<AppState>, id: UrlPath<String>) -> HttpResponse {
    if let Some(r) = bad_id(&id) {
        return r;
    }
    match lock_store(&st.store).episodes(&id) {
        Ok(eps) => {
            let slim: Vec<_> = eps
                .into_iter()
                .map(|mut e| {
                    e.exchanges.clear();
                    e.views.clear();
                    for s in &mut e.subtasks {
                        s.trajectory.clear();
                        s.decisions.clear();
                    }
                    e
                })
                .collect();
            HttpResponse::Ok().json(slim)
        }
        Err(e) => store_error(e),
    }
}

async fn get_episode(st: Data<AppState>, path: UrlPath<(String, u32)>) -> HttpResponse {
    let (id, index) = path.into_inner();
    if let Some(r) = bad_id(&id) {
        return r;
    }
    let s = lock_store(&st.store);
    let eps = match s.episodes(&id) {
        Ok(e) => e,
        Err(e) => return store_error(e),
    };
    if let Some(mut ep) = eps.into_iter().find(|e| e.index == index) {
        // The store reads the exchanges with the episode: hand them out as the transcript.
        let transcript = std::mem::take(&mut ep.exchanges);
        return HttpResponse::Ok().json(serde_json::json!({
            "state": "recorded",
            "episode": ep,
            "transcript": transcript,
        }));
    }
    drop(s);
    match st.hub.live_view(&id, index) {
        Some(v) => HttpResponse::Ok().json(serde_json::json!({ "state": "running", "live": v })),
        None => error(
            StatusCode::NOT_FOUND,
            format!("run {id} has no episode {index} recorded or running"),
        ),
    }
}

async fn live_map(st: Data<AppState>, path: UrlPath<(String, u32)>) -> HttpResponse {
    let (id, index) = path.into_inner();
    if let Some(r) = bad_id(&id) {
        return r;
    }
    match st.hub.live_png(&id, index) {
        Ok(Some(png)) => HttpResponse::Ok()
            .content_type("image/png")
            .insert_header(("Cache-Control", "no-store"))
            .body(png.as_ref().clone()),
        Ok(None) => error(
            StatusCode::NOT_FOUND,
            format!("episode {index} of run {id} is not running"),
        ),
        Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, e),
    }
}

async fn cancel(st: Data<AppState>, id: UrlPath<String>) -> HttpResponse {
    if let Some(r) = bad_id(&id) {
        return r;
    }
    match st.engine.cancel(&id).await {
        Ok(()) => HttpResponse::Accepted().json(serde_json::json!({ "run": *id, "cancel": true })),
        Err(e) => control_error(e),
    }
}

async fn resume(st: Data<AppState>, id: UrlPath<String>) -> HttpResponse {
    if let Some(r) = bad_id(&id) {
        return r;
    }
    match st.engine.resume(&id).await {
        Ok(()) => HttpResponse::Accepted().json(serde_json::json!({ "run": *id, "resume": true })),
        Err(e) => control_error(e),
    }
}

#[derive(Deserialize)]
struct EventsQuery {
    run: Option<String>,
}

async fn events(st: Data<AppState>, q: Query<EventsQuery>) -> HttpResponse {
    if let Some(r) = &q.run
        && let Some(resp) = bad_id(r)
    {
        return resp;
    }
    let rx = st.hub.subscribe();
    let filter = q.run.clone();
    let keepalive = tokio::time::interval(Duration::from_secs(15));
    let stream = futures_util::stream::unfold(
        (rx, filter, keepalive, true),
        |(mut rx, filter, mut ka, first)| async move {
            if first {
                let hello = Bytes::from_static(b": scope-rs live events\nretry: 2000\n\n");
                return Some((Ok::<_, actix_web::Error>(hello), (rx, filter, ka, false)));
            }
            loop {
                tokio::select! {
                    ev = rx.recv() => match ev {
                        Ok(ev) => {
                            if filter.as_deref().is_some_and(|f| f != ev.run()) {
                                continue;
                            }
                            let json = serde_json::to_string(&*ev).unwrap_or_default();
                            let kind = event_name(&ev);
                            let chunk = Bytes::from(format!("event: {kind}\ndata: {json}\n\n"));
                            return Some((Ok(chunk), (rx, filter, ka, false)));
                        }
                        Err(tokio::sync::broadcast::error::RecvError::Lagged(n)) => {
                            let chunk = Bytes::from(format!(
                                "event: lagged\ndata: {{\"type\":\"lagged\",\"missed\":{n}}}\n\n"
                            ));
                            return Some((Ok(chunk), (rx, filter, ka, false)));
                        }
                        Err(tokio::sync::broadcast::error::RecvError::Closed) => return None,
                    },
                    _ = ka.tick() => {
                        return Some((Ok(Bytes::from_static(b": keep-alive\n\n")), (rx, filter, ka, false)));
                    }
                }
            }
        },
    );
    HttpResponse::Ok()
        .content_type("text/event-stream")
        .insert_header(("Cache-Control", "no-cache"))
        .insert_header(("X-Accel-Buffering", "no"))
        .streaming(stream)
}

fn event_name(ev: &Event) -> &'static str {
    match ev {
        Event::RunStatus { .. } => "run_status",
        Event::EpisodeStarted { .. } => "episode_started",
        Event::Step { .. } => "step",
        Event::SubtaskFinished { .. } => "subtask_finished",
        Event::EpisodeFinished { .. } => "episode_finished",
    }
}

/// What the dashboard polls.
async fn live(st: Data<AppState>) -> HttpResponse {
    let progress = st.hub.progress();
    let (in_flight, tokens, cost) = progress.values().fold((0, 0, 0.0), |(a, b, c), p| {
        (a + p.calls_in_flight, b + p.tokens, c + p.cost_usd)
    });
    let runs = {
        let s = lock_store(&st.store);
        s.list_runs()
            .map(|rs| {
                rs.iter()
                    .rev()
                    .take(50)
                    .map(|r| run_view(&s, &st.hub, r))
                    .collect::<Vec<_>>()
            })
            .unwrap_or_default()
    };
    HttpResponse::Ok().json(serde_json::json!({
        "runs": runs,
        "live": st.hub.live_views(),
        "vlm": {
            "in_flight": in_flight,
            "tokens": tokens,
            "cost_usd": cost,
            "latency_by_kind": st.hub.latency(),
        },
        "queue_depth": st.hub.queue_depth(),
        "errors": st.hub.errors(),
    }))
}

async fn metrics(st: Data<AppState>) -> HttpResponse {
    match &st.metrics {
        Some(render) => HttpResponse::Ok()
            .content_type("text/plain; version=0.0.4; charset=utf-8")
            .body(render()),
        None => error(
            StatusCode::SERVICE_UNAVAILABLE,
            "no metrics recorder installed",
        ),
    }
}

async fn openapi() -> impl Responder {
    HttpResponse::Ok()
        .content_type("application/json")
        .body(include_str!("../assets/openapi.json"))
}

async fn healthz() -> impl Responder {
    HttpResponse::Ok().json(serde_json::json!({ "ok": true }))
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The dashboard page, with the live maps of the moment already in it (so the page shows them
/// without waiting for its script), refreshed by the script every second.
async fn dashboard(st: Data<AppState>, req: actix_web::HttpRequest) -> HttpResponse {
    let suffix = crate::auth::query_token(req.query_string())
        .map(|t| format!("&access_token={}", escape(t)))
        .unwrap_or_default();
    let maps: String = st
        .hub
        .live_views()
        .iter()
        .map(|v| {
            format!(
                "<figure class=\"map\" data-key=\"{run}/{ep}\"><img class=\"live-map\" alt=\"live map\" src=\"{url}{suffix}\"><figcaption>{run} · episode {ep} · step {step} · {goal}</figcaption></figure>",
                run = escape(&v.run),
                ep = v.episode,
                url = escape(&v.map_url),
                step = v.step,
                goal = escape(&v.goal),
            )
        })
        .collect();
    let page = include_str!("../assets/dashboard.html").replace("<!--LIVE-MAPS-->", &maps);
    HttpResponse::Ok()
        .content_type("text/html; charset=utf-8")
        .insert_header(("Cache-Control", "no-store"))
        .insert_header((
            "Content-Security-Policy",
            "default-src 'self'; img-src 'self'; style-src 'self' 'unsafe-inline'; script-src 'self' 'unsafe-inline'; connect-src 'self'",
        ))
        .body(page)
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
    .route("/", web::get().to(dashboard))
    .route("/healthz", web::get().to(healthz))
    .route("/metrics", web::get().to(metrics))
    .route("/openapi.json", web::get().to(openapi))
    .route("/api/live", web::get().to(live))
    .route("/api/events", web::get().to(events))
    .route("/api/runs", web::get().to(list_runs))
    .route("/api/runs", web::post().to(submit))
    .route("/api/runs/{id}", web::get().to(get_run))
    .route("/api/runs/{id}/cancel", web::post().to(cancel))
    .route("/api/runs/{id}/resume", web::post().to(resume))
    .route("/api/runs/{id}/episodes", web::get().to(list_episodes))
    .route(
        "/api/runs/{id}/episodes/{index}",
        web::get().to(get_episode),
    )
    .route(
        "/api/runs/{id}/episodes/{index}/map.png",
        web::get().to(live_map),
    )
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
