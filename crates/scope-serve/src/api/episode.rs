//! The episode view: the page at `/runs/{id}/episodes/{index}` and what it reads — the sight
//! of an episode as JSON (the running episode's latest from the hub, or the last recorded step
//! of a finished one from the store), the live pictures of a running episode (forward view,
//! frontier pictures, decision images) and the images a run stored, by hash.

use super::{AppState, bad_id, error, store_error};
use crate::engine::lock_store;
use crate::hub::SightPicture;
use actix_web::web::{self, Data, Path as UrlPath};
use actix_web::{HttpResponse, http::StatusCode};
use scope_runtime::record::{EpisodeRecord, EpisodeStatus};
use serde_json::{Value, json};

/// Whether `hash` names an image the way the store does: 64 lowercase hex digits.
fn valid_hash(hash: &str) -> bool {
    hash.len() == 64 && hash.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f'))
}

/// The path of a stored image of `run`.
fn image_url(run: &str, hash: &str) -> String {
    format!("/api/runs/{run}/images/{hash}")
}

/// The last recorded step of a finished episode, in the shape of a live sight: its view and
/// map from the store, the potentials of its last decision row as frontiers (without
/// pictures: the store keeps no frontier-to-image link) and its last decision exchange.
fn recorded_sight(run: &str, ep: &EpisodeRecord) -> Value {
    let last_view = ep.views.iter().max_by_key(|v| v.step);
    let (status, reason) = match &ep.status {
        EpisodeStatus::Finished => ("finished", None),
        EpisodeStatus::Failed(r) => ("failed", Some(r.as_str())),
    };
    let last_row = ep
        .subtasks
        .iter()
        .flat_map(|s| s.decisions.iter().map(move |d| (s, d)))
        .max_by_key(|(s, d)| (s.subtask, d.step, d.attempt));
    let frontiers: Vec<Value> = last_row
        .map(|(_, d)| {
            d.potentials
                .iter()
                .map(|(id, value)| json!({ "id": id, "value": value, "image_url": null }))
                .collect()
        })
        .unwrap_or_default();
    let decision = ep
        .exchanges
        .iter()
        .filter(|x| x.kind.starts_with("decision"))
        .max_by_key(|x| x.seq)
        .map(|x| {
            json!({
                "step": x.step,
                "kind": x.kind,
                "prompt": x.prompt_text,
                "answer": if x.status == "ok" { x.response_text.as_str() } else { x.status.as_str() },
                "image_urls": x.image_hashes.iter().map(|h| image_url(run, h)).collect::<Vec<_>>(),
            })
        });
    let subtask = last_view
        .map(|v| v.subtask as usize)
        .or_else(|| ep.subtasks.last().map(|s| s.subtask));
    let goal = subtask
        .and_then(|i| ep.subtasks.iter().find(|s| s.subtask == i))
        .map(|s| s.goal.clone())
        .unwrap_or_default();
    json!({
        "state": "recorded",
        "status": status,
        "reason": reason,
        "run": run,
        "episode": ep.index,
        "step": last_view.map_or(ep.steps, |v| v.step),
        "subtask": subtask,
        "goal": goal,
        "view_url": last_view.and_then(|v| v.view.as_deref()).map(|h| image_url(run, h)),
        "map_url": last_view.and_then(|v| v.map.as_deref()).map(|h| image_url(run, h)),
        "frontiers": frontiers,
        "decision": decision,
    })
}

/// Why a sight could not be read.
#[derive(Debug)]
enum LookupError {
    /// The store failed (or does not know the run).
    Store(scope_eval::store::StoreError),
    /// The live sight did not serialize.
    Json(serde_json::Error),
}

impl LookupError {
    /// The error response.
    fn response(self) -> HttpResponse {
        match self {
            LookupError::Store(e) => store_error(e),
            LookupError::Json(e) => error(StatusCode::INTERNAL_SERVER_ERROR, e),
        }
    }
}

/// The sight of one episode: `Ok(Some)` with `state` `running` or `recorded`, `Ok(None)` when
/// the run has no such episode running or recorded.
fn sight_of(st: &AppState, run: &str, index: u32) -> Result<Option<Value>, LookupError> {
    if let Some(s) = st.hub.live_sight(run, index) {
        let mut v = serde_json::to_value(s).map_err(LookupError::Json)?;
        v["state"] = json!("running");
        v["status"] = json!("running");
        return Ok(Some(v));
    }
    let eps = lock_store(&st.store)
        .episodes(run)
        .map_err(LookupError::Store)?;
    Ok(eps
        .iter()
        .find(|e| e.index == index)
        .map(|e| recorded_sight(run, e)))
}

/// `GET /api/runs/{id}/episodes/{index}/sight`.
pub(super) async fn sight(st: Data<AppState>, path: UrlPath<(String, u32)>) -> HttpResponse {
    let (id, index) = path.into_inner();
    if let Some(r) = bad_id(&id) {
        return r;
    }
    match sight_of(&st, &id, index) {
        Ok(Some(v)) => HttpResponse::Ok()
            .insert_header(("Cache-Control", "no-store"))
            .json(v),
        Ok(None) => error(
            StatusCode::NOT_FOUND,
            format!("run {id} has no episode {index} recorded or running"),
        ),
        Err(e) => e.response(),
    }
}

/// Serves one live picture, encoding it on the blocking pool.
async fn picture(st: Data<AppState>, id: String, index: u32, which: SightPicture) -> HttpResponse {
    if let Some(r) = bad_id(&id) {
        return r;
    }
    let hub = st.hub.clone();
    let run = id.clone();
    let got = web::block(move || hub.sight_image(&run, index, which)).await;
    let what = match which {
        SightPicture::View => "forward view".to_owned(),
        SightPicture::Frontier(f) => format!("picture of frontier {f}"),
        SightPicture::Decision(n) => format!("decision image {n}"),
    };
    match got {
        Ok(Ok(Some(img))) => HttpResponse::Ok()
            .content_type(img.mime)
            .insert_header(("Cache-Control", "no-store"))
            .body(img.data.to_vec()),
        Ok(Ok(None)) => error(
            StatusCode::NOT_FOUND,
            format!("episode {index} of run {id} is not running or has no {what} now"),
        ),
        Ok(Err(e)) => error(StatusCode::INTERNAL_SERVER_ERROR, e),
        Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, e),
    }
}

/// `GET /api/runs/{id}/episodes/{index}/sight/view.jpg`.
pub(super) async fn view_jpg(st: Data<AppState>, path: UrlPath<(String, u32)>) -> HttpResponse {
    let (id, index) = path.into_inner();
    picture(st, id, index, SightPicture::View).await
}

/// `GET /api/runs/{id}/episodes/{index}/sight/frontier/{fid}.jpg`.
pub(super) async fn frontier_jpg(
    st: Data<AppState>,
    path: UrlPath<(String, u32, u32)>,
) -> HttpResponse {
    let (id, index, fid) = path.into_inner();
    picture(st, id, index, SightPicture::Frontier(fid)).await
}

/// `GET /api/runs/{id}/episodes/{index}/sight/decision/{n}.jpg`.
pub(super) async fn decision_jpg(
    st: Data<AppState>,
    path: UrlPath<(String, u32, usize)>,
) -> HttpResponse {
    let (id, index, n) = path.into_inner();
    if n == 0 {
        return error(
            StatusCode::BAD_REQUEST,
            "decision images are numbered from 1, as <image n> in the prompt",
        );
    }
    picture(st, id, index, SightPicture::Decision(n)).await
}

/// `GET /api/runs/{id}/images/{hash}`: an image the run stored, with its MIME type.
pub(super) async fn stored_image(
    st: Data<AppState>,
    path: UrlPath<(String, String)>,
) -> HttpResponse {
    let (id, hash) = path.into_inner();
    if let Some(r) = bad_id(&id) {
        return r;
    }
    if !valid_hash(&hash) {
        return error(
            StatusCode::BAD_REQUEST,
            "image hash must be 64 lowercase hex digits (the SHA-256 of the stored file)",
        );
    }
    let s = lock_store(&st.store);
    match s.image(&id, &hash) {
        Ok(Some(img)) => HttpResponse::Ok()
            .content_type(img.mime)
            // Named by its content: the same URL is always the same file.
            .insert_header(("Cache-Control", "private, max-age=86400, immutable"))
            .body(img.data),
        Ok(None) => match s.run(&id) {
            Ok(_) => error(
                StatusCode::NOT_FOUND,
                format!("run {id} has no stored image {hash}"),
            ),
            Err(e) => store_error(e),
        },
        Err(e) => store_error(e),
    }
}

/// JSON safe inside an HTML `<script>` element (no `</script>` or `<!--` can appear).
fn script_json(v: &Value) -> String {
    v.to_string()
        .replace('<', "\\u003c")
        .replace('>', "\\u003e")
        .replace('&', "\\u0026")
}

/// `GET /runs/{id}/episodes/{index}`: the episode page, with the sight of the moment already in
/// it (its script draws it before the page has loaded, then follows the event stream).
pub(super) async fn page(st: Data<AppState>, path: UrlPath<(String, u32)>) -> HttpResponse {
    let (id, index) = path.into_inner();
    if let Some(r) = bad_id(&id) {
        return r;
    }
    if let Err(e) = lock_store(&st.store).run(&id) {
        return store_error(e);
    }
    let initial = match sight_of(&st, &id, index) {
        Ok(v) => v.unwrap_or(Value::Null),
        Err(e) => return e.response(),
    };
    let page = include_str!("../../assets/episode.html")
        .replace("{{RUN}}", &super::live::escape(&id))
        .replace("{{EPISODE}}", &index.to_string())
        .replace("{{INITIAL}}", &script_json(&initial));
    HttpResponse::Ok()
        .content_type("text/html; charset=utf-8")
        .insert_header(("Cache-Control", "no-store"))
        .insert_header(("Content-Security-Policy", super::live::PAGE_CSP))
        .body(page)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hashes_are_64_lowercase_hex_digits() {
        assert!(valid_hash(&"0123456789abcdef".repeat(4)));
        for bad in [
            String::new(),
            "ab".repeat(31),
            "ab".repeat(33),
            "AB".repeat(32),
            format!("{}g", "a".repeat(63)),
            format!("{}/", "a".repeat(63)),
        ] {
            assert!(!valid_hash(&bad), "{bad}");
        }
    }

    #[test]
    fn embedded_json_cannot_close_its_script() {
        let v = json!({ "prompt": "</script><!-- a & b -->" });
        let s = script_json(&v);
        assert!(
            !s.contains('<') && !s.contains('>') && !s.contains('&'),
            "{s}"
        );
        let back: Value = serde_json::from_str(&s).unwrap();
        assert_eq!(back, v);
    }
}
