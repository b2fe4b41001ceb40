//! Tests of the vlm-sim server: the OpenAI client against it, faults as real HTTP errors, the
//! request log.

use super::*;
use crate::backend::{BackendError, VlmBackend};
use crate::encode::ImageEncoder;
use crate::openai::OpenAiBackend;
use crate::prompt::*;
use crate::request::{ImageId, VisibleInstance};
use scope_core::InstanceId;
use scope_core::config::{NoiseProfileKind, VlmConfig};

fn frame(id: u64, visible: &[(u32, &str, f32)]) -> Arc<Image> {
    Arc::new(
        Image::from_rgb(ImageId(id), 16, 16, vec![90u8; 16 * 16 * 3])
            .unwrap()
            .with_grounding(
                visible
                    .iter()
                    .map(|(i, c, s)| VisibleInstance {
                        id: InstanceId(*i),
                        category: (*c).into(),
                        pixel_share: *s,
                    })
                    .collect(),
                None,
            ),
    )
}

fn client(url: &str, grounding: bool) -> OpenAiBackend {
    let mut cfg = VlmConfig::default();
    cfg.openai.base_url = url.into();
    cfg.openai.model = "scope-surrogate".into();
    cfg.openai.send_grounding = grounding;
    cfg.openai.request_timeout_s = 5.0;
    cfg.image_size = 16;
    OpenAiBackend::with_key(&cfg, None, Arc::new(ImageEncoder::new(&cfg))).unwrap()
}

fn sur_cfg() -> SurrogateConfig {
    SurrogateConfig {
        profile: NoiseProfileKind::Weak,
        time_scale: 0.0,
        ..SurrogateConfig::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn openai_client_against_the_http_surrogate_matches_in_process_answers() {
    let srv = spawn(&sur_cfg(), "127.0.0.1:0".parse().unwrap(), 1).unwrap();
    let b = client(&srv.base_url(), true);
    assert_eq!(
        b.list_models().await.unwrap(),
        vec!["scope-surrogate".to_string()]
    );
    let set = PromptSet::embedded().unwrap();
    let local = Surrogate::new(&sur_cfg());
    for i in 0..20u64 {
        let p = DecisionGoatPrompt {
            goal: Goal::object("bed"),
            forward: Some(frame(100 + i, &[(1, "floor", 0.4)])),
            snapshots: vec![SnapshotView {
                image: frame(200 + i, &[(4, "bed", 0.1), (5, "lamp", 0.02)]),
                objects: vec![SnapshotObject {
                    category: "bed".into(),
                    crop: None,
                    instance: Some(InstanceId(4)),
                }],
            }],
            frontiers: vec![FrontierView {
                image: Some(frame(300 + i, &[(9, "toilet", 0.1)])),
                description: None,
                score: Some(2.5),
            }],
            note: None,
        };
        let req = set.request(&p, Sampling::default()).unwrap();
        let over_http = b.call(&req).await.unwrap();
        assert_eq!(over_http.text, local.answer(&req).text, "request {i}");
        assert_eq!(over_http.model, "scope-surrogate");
    }
    // Without the extension the server says what is missing.
    let plain = client(&srv.base_url(), false);
    let req = judge();
    let e = plain.call(&req).await.unwrap_err();
    assert!(
        matches!(&e, BackendError::BadRequest { status: 400, snippet, .. } if snippet.contains("scope")),
        "{e:?}"
    );
    srv.stop();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn injected_faults_arrive_as_real_http_errors() {
    let mut c = sur_cfg();
    c.faults.rate_429 = 1.0;
    c.faults.retry_after_s = 3.0;
    let srv = spawn(&c, "127.0.0.1:0".parse().unwrap(), 1).unwrap();
    let b = client(&srv.base_url(), true);
    let req = judge();
    let e = b.call(&req).await.unwrap_err();
    assert!(
        matches!(e, BackendError::RateLimited { retry_after: Some(d), .. } if d == std::time::Duration::from_secs(3)),
        "{e:?}"
    );
    drop(srv);

    let mut c = sur_cfg();
    c.faults.rate_500 = 0.5;
    c.faults.rate_truncated = 0.5;
    let srv = spawn(&c, "127.0.0.1:0".parse().unwrap(), 1).unwrap();
    let b = client(&srv.base_url(), true);
    let (mut s500, mut trunc) = (0, 0);
    for _ in 0..30 {
        match b.call(&req).await {
            Err(BackendError::Server { status: 500, .. }) => s500 += 1,
            Err(BackendError::Malformed { .. }) => trunc += 1,
            other => panic!("{other:?}"),
        }
    }
    assert!(s500 > 3 && trunc > 3, "{s500} {trunc}");
    assert!(
        spawn(&c, srv.addr, 1).is_err(),
        "a taken port must be an error"
    );
}

fn judge() -> VlmRequest {
    PromptSet::embedded()
        .unwrap()
        .request(
            &JudgePrompt {
                question: "is <this> & \"that\" here?".into(),
                reference: "a".into(),
                extra_answers: vec![],
                candidate: "a".into(),
            },
            Sampling::default(),
        )
        .unwrap()
}

fn log_lines(path: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_request_log_keeps_what_arrived_even_for_faults_and_bad_requests() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("requests.jsonl");
    let opts = ServerOptions {
        workers: 1,
        log_requests: Some(path.clone()),
    };
    let srv = spawn_with(&sur_cfg(), "127.0.0.1:0".parse().unwrap(), &opts).unwrap();
    let b = client(&srv.base_url(), true);
    let set = PromptSet::embedded().unwrap();
    let p = DecisionGoatPrompt {
        goal: Goal::object("bed"),
        forward: Some(frame(1, &[(1, "floor", 0.4)])),
        snapshots: vec![SnapshotView {
            image: frame(2, &[(4, "bed", 0.1)]),
            objects: vec![SnapshotObject {
                category: "bed".into(),
                crop: None,
                instance: Some(InstanceId(4)),
            }],
        }],
        frontiers: vec![],
        note: None,
    };
    let decision = set.request(&p, Sampling::default()).unwrap();
    b.call(&decision).await.unwrap();
    // Without the extension: a 400, still logged (with no kind).
    client(&srv.base_url(), false)
        .call(&judge())
        .await
        .unwrap_err();
    srv.stop();
    // Every request answered with an injected fault is logged too.
    let mut c = sur_cfg();
    c.faults.rate_500 = 1.0;
    let srv = spawn_with(&c, "127.0.0.1:0".parse().unwrap(), &opts).unwrap();
    let e = client(&srv.base_url(), true)
        .call(&judge())
        .await
        .unwrap_err();
    assert!(
        matches!(e, BackendError::Server { status: 500, .. }),
        "{e:?}"
    );
    srv.stop();

    // What the client's transcript keeps is what the server logged.
    let enc = ImageEncoder::new(&VlmConfig {
        image_size: 16,
        ..VlmConfig::default()
    });
    let (td, tj) = (
        crate::transcript::Transcript::of(&decision, &enc).unwrap(),
        crate::transcript::Transcript::of(&judge(), &enc).unwrap(),
    );
    assert_eq!(td.images.len(), 2);
    let lines = log_lines(&path);
    assert_eq!(lines.len(), 3, "{lines:?}");
    let expect = [
        (serde_json::json!("decision-goat"), &td),
        (serde_json::Value::Null, &tj),
        (serde_json::json!("answer-judge"), &tj),
    ];
    for (line, (kind, t)) in lines.iter().zip(expect) {
        assert_eq!(line["kind"], kind);
        assert_eq!(line["prompt"], t.prompt.as_str());
        assert_eq!(line["image_hashes"], serde_json::json!(t.image_hashes()));
        // One request at a time here: each arrived alone.
        assert_eq!(line["in_flight"], 1, "{line}");
        assert!(line["t_ms"].is_u64(), "{line}");
        assert_eq!(
            line.as_object().unwrap().len(),
            5,
            "only these fields: {line}"
        );
    }
    assert!(
        tj.prompt.contains("<this> & \"that\""),
        "the logged prompt is the text as sent: {}",
        tj.prompt
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_request_log_that_cannot_be_written_never_fails_a_request() {
    let dir = tempfile::tempdir().unwrap();
    // A log that cannot be opened is an error at start, naming the file.
    let bad = ServerOptions {
        workers: 1,
        log_requests: Some(dir.path().join("missing-dir/requests.jsonl")),
    };
    let e = spawn_with(&sur_cfg(), "127.0.0.1:0".parse().unwrap(), &bad).unwrap_err();
    assert!(e.to_string().contains("missing-dir"), "{e}");
    // A log whose writes fail (a full device) leaves the answers as they are.
    let full = Path::new("/dev/full");
    if !full.exists() {
        return;
    }
    let opts = ServerOptions {
        workers: 1,
        log_requests: Some(full.to_owned()),
    };
    let srv = spawn_with(&sur_cfg(), "127.0.0.1:0".parse().unwrap(), &opts).unwrap();
    let b = client(&srv.base_url(), true);
    let local = Surrogate::new(&sur_cfg());
    for _ in 0..3 {
        let ans = b.call(&judge()).await.unwrap();
        assert_eq!(ans.text, local.answer(&judge()).text);
    }
    srv.stop();
}
