//! Live routes: the SSE event stream, what the dashboard polls (`/api/live`, and the cluster's
//! workers at `/api/workers`), live map images, `/metrics`, `/openapi.json`, `/healthz` and the
//! dashboard page itself.

use super::runs::run_view;
use super::{AppState, bad_id, error};
use crate::engine::lock_store;
use crate::hub::Event;
use actix_web::web::{Bytes, Data, Path as UrlPath, Query};
use actix_web::{HttpResponse, Responder, http::StatusCode};
use serde::Deserialize;
use std::time::Duration;

pub(super) async fn live_map(st: Data<AppState>, path: UrlPath<(String, u32)>) -> HttpResponse {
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

#[derive(Deserialize)]
pub(super) struct EventsQuery {
    run: Option<String>,
}

pub(super) async fn events(st: Data<AppState>, q: Query<EventsQuery>) -> HttpResponse {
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
        Event::Sight { .. } => "sight",
        Event::Step { .. } => "step",
        Event::SubtaskFinished { .. } => "subtask_finished",
        Event::EpisodeFinished { .. } => "episode_finished",
    }
}

/// What the dashboard polls.
pub(super) async fn live(st: Data<AppState>) -> HttpResponse {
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

/// The cluster's workers (`cluster: false` and an empty list when the daemon coordinates none).
pub(super) async fn workers(st: Data<AppState>) -> HttpResponse {
    HttpResponse::Ok()
        .insert_header(("Cache-Control", "no-store"))
        .json(st.hub.workers())
}

pub(super) async fn metrics(st: Data<AppState>) -> HttpResponse {
    // The workers' heartbeat ages move between beats.
    st.hub.refresh_workers();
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

pub(super) async fn openapi() -> impl Responder {
    HttpResponse::Ok()
        .content_type("application/json")
        .body(include_str!("../../assets/openapi.json"))
}

pub(super) async fn healthz() -> impl Responder {
    HttpResponse::Ok().json(serde_json::json!({ "ok": true }))
}

/// `s` escaped for HTML text and attribute values.
pub(super) fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The content security policy of the daemon's pages: everything from the daemon itself.
pub(super) const PAGE_CSP: &str = "default-src 'self'; img-src 'self'; style-src 'self' 'unsafe-inline'; script-src 'self' 'unsafe-inline'; connect-src 'self'";

/// The dashboard page, with the live maps of the moment already in it (so the page shows them
/// without waiting for its script), refreshed by the script every second.
pub(super) async fn dashboard(st: Data<AppState>, req: actix_web::HttpRequest) -> HttpResponse {
    let suffix = crate::auth::query_token(req.query_string())
        .map(|t| format!("&access_token={}", escape(t)))
        .unwrap_or_default();
    let query = crate::auth::query_token(req.query_string())
        .map(|t| format!("?access_token={}", escape(t)))
        .unwrap_or_default();
    let maps: String = st
        .hub
        .live_views()
        .iter()
        .map(|v| {
            format!(
                "<figure class=\"map\" data-key=\"{run}/{ep}\"><img class=\"live-map\" alt=\"live map\" src=\"{url}{suffix}\"><figcaption><a class=\"episode-link\" href=\"/runs/{run}/episodes/{ep}{query}\">{run} · episode {ep}</a> · step {step} · {goal}</figcaption></figure>",
                run = escape(&v.run),
                ep = v.episode,
                url = escape(&v.map_url),
                step = v.step,
                goal = escape(&v.goal),
            )
        })
        .collect();
    let page = include_str!("../../assets/dashboard.html").replace("<!--LIVE-MAPS-->", &maps);
    HttpResponse::Ok()
        .content_type("text/html; charset=utf-8")
        .insert_header(("Cache-Control", "no-store"))
        .insert_header(("Content-Security-Policy", PAGE_CSP))
        .body(page)
}
