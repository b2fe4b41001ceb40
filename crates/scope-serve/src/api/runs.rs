//! Run routes: list, submit, show, cancel and resume runs, and read their recorded episodes
//! (with their transcripts) or the live view of a running one.

use super::{AppState, bad_id, control_error, error, store_error};
use crate::engine::lock_store;
use crate::hub::Hub;
use crate::request::{DaemonPlan, Limits, RunRequest, resolve};
use actix_web::web::{Data, Json, Path as UrlPath};
use actix_web::{HttpResponse, http::StatusCode};
use scope_eval::store::{RunRow, RunStatus, Store};
use scope_runtime::record::EpisodeStatus;
use serde::Serialize;

#[derive(Serialize)]
pub(super) struct RunView {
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

pub(super) fn run_view(s: &Store, hub: &Hub, r: &RunRow) -> RunView {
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

pub(super) async fn list_runs(st: Data<AppState>) -> HttpResponse {
    let s = lock_store(&st.store);
    match s.list_runs() {
        Ok(runs) => {
            let v: Vec<RunView> = runs.iter().map(|r| run_view(&s, &st.hub, r)).collect();
            HttpResponse::Ok().json(v)
        }
        Err(e) => store_error(e),
    }
}

pub(super) async fn submit(st: Data<AppState>, body: Json<RunRequest>) -> HttpResponse {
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

pub(super) async fn get_run(st: Data<AppState>, id: UrlPath<String>) -> HttpResponse {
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

pub(super) async fn list_episodes(st: Data<AppState>, id: UrlPath<String>) -> HttpResponse {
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

pub(super) async fn get_episode(st: Data<AppState>, path: UrlPath<(String, u32)>) -> HttpResponse {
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

pub(super) async fn cancel(st: Data<AppState>, id: UrlPath<String>) -> HttpResponse {
    if let Some(r) = bad_id(&id) {
        return r;
    }
    match st.engine.cancel(&id).await {
        Ok(()) => HttpResponse::Accepted().json(serde_json::json!({ "run": *id, "cancel": true })),
        Err(e) => control_error(e),
    }
}

pub(super) async fn resume(st: Data<AppState>, id: UrlPath<String>) -> HttpResponse {
    if let Some(r) = bad_id(&id) {
        return r;
    }
    match st.engine.resume(&id).await {
        Ok(()) => HttpResponse::Accepted().json(serde_json::json!({ "run": *id, "resume": true })),
        Err(e) => control_error(e),
    }
}
