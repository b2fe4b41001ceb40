//! The daemon's trust boundary, end to end over real HTTP (issue 13): a client's submission can
//! change what a run is about, never where the VLM endpoint is, which key is sent, what the
//! gateway does or where the daemon writes. Every spelling of the two payloads that once sent
//! the operator's API key to a client's URL and wrote a file at a client's path is refused with
//! HTTP 400 naming the key, and a loopback catcher server at the client's URL must receive
//! nothing. A run that picks `vlm: openai` uses the operator's endpoint, and when that endpoint
//! answers every call with HTTP 400 the run ends `failed` with the reason, not as a result.
#![allow(clippy::expect_used, clippy::unwrap_used)] // the harness fails loudly on a broken setup

mod support;

use std::time::Duration;
use support::catcher::Catcher;
use support::*;

const OPERATOR_KEY: &str = "sk-operator-secret-7f3a9c";

#[test]
fn no_spelling_of_a_reserved_key_reaches_the_endpoint_the_key_or_the_disk() {
    let dir = tempfile::tempdir().unwrap();
    // The operator's endpoint: broken (HTTP 400 "finished" for everything).
    let operator = Catcher::start(400, r#"{"error":{"message":"finished"}}"#);
    // The client's URL: must never be called.
    let client = Catcher::start(200, r#"{"choices":[]}"#);
    let mut args = small(0.0005);
    args.extend([
        "--set".to_owned(),
        format!("vlm.openai.base_url=\"{}\"", operator.base_url()),
        "--set".to_owned(),
        "eval.min_calls_for_failure_ratio=5".to_owned(),
    ]);
    let d = Daemon::start(dir.path(), &args, &[("OPENAI_API_KEY", OPERATOR_KEY)]);
    let url = client.base_url();
    let written = dir.path().join("client-chose-this.jsonl");
    let path = written.display().to_string();
    let payloads: Vec<(String, &str)> = vec![
        (
            format!(r#"vlm.openai={{base_url="{url}"}}"#),
            "vlm.openai.base_url",
        ),
        (
            format!(r#"vlm.openai.base_url="{url}""#),
            "vlm.openai.base_url",
        ),
        (
            format!(r#"vlm = {{ openai = {{ base_url = "{url}" }} }}"#),
            "vlm.openai.base_url",
        ),
        (
            format!(r#"vlm={{temperature=0.5,openai={{base_url="{url}"}}}}"#),
            "vlm.openai.base_url",
        ),
        (
            format!(r#""vlm"."openai".base_url="{url}""#),
            "vlm.openai.base_url",
        ),
        (
            format!(r#"'vlm' . 'openai' . 'base_url' = "{url}""#),
            "vlm.openai.base_url",
        ),
        (
            format!(r#" vlm . openai . base_url = "{url}""#),
            "vlm.openai.base_url",
        ),
        (
            r#"vlm.openai.api_key_env="HOME""#.to_owned(),
            "vlm.openai.api_key_env",
        ),
        (r#"vlm.openai={}"#.to_owned(), "vlm.openai"),
        (
            format!(r#"vlm.gateway={{cassette="record",cassette_path="{path}"}}"#),
            "vlm.gateway.cassette",
        ),
        (
            format!(r#"vlm.gateway.cassette_path="{path}""#),
            "vlm.gateway.cassette_path",
        ),
        (
            format!(r#"vlm = {{ gateway = {{ cassette = "record", cassette_path = "{path}" }} }}"#),
            "vlm.gateway.cassette",
        ),
        (
            format!(r#""vlm".gateway."cassette_path"="{path}""#),
            "vlm.gateway.cassette_path",
        ),
        (r#"vlm.prompts_dir="/etc""#.to_owned(), "vlm.prompts_dir"),
        (
            r#"daemon.datasets_dir="/""#.to_owned(),
            "daemon.datasets_dir",
        ),
        (
            r#"telemetry.otlp_endpoint="http://127.0.0.1:1/v1/traces""#.to_owned(),
            "telemetry.otlp_endpoint",
        ),
    ];
    for (set, key) in &payloads {
        let body = serde_json::json!({"vlm": "openai", "episodes": 1, "set": [set]}).to_string();
        let (status, v) = json(&d.addr, "POST", "/api/runs", Some(&body));
        assert_eq!(status, 400, "{set}: {v}");
        let text = v.to_string();
        assert!(
            text.contains("set[0]") && text.contains(key),
            "{set}: names {key}: {v}"
        );
    }
    // A dataset outside the operator's directory (none is set here) is refused too.
    let (status, v) = json(&d.addr, "POST", "/api/runs", Some(r#"{"dataset":"/etc"}"#));
    assert_eq!(status, 400, "{v}");
    let (_, runs) = json(&d.addr, "GET", "/api/runs", None);
    assert_eq!(
        runs.as_array().map(Vec::len),
        Some(0),
        "no refused submission made a run"
    );

    // A run that picks the openai backend goes to the operator's endpoint, and fails there.
    let id = submit(&d.addr, r#"{"vlm":"openai","episodes":2,"parallel":1}"#).remove(0);
    wait_for(Duration::from_secs(120), "the run to stop", || {
        matches!(status_of(&d.addr, &id).as_str(), "failed" | "finished")
    });
    let run = run_of(&d.addr, &id);
    let row = &run["run"];
    assert_eq!(
        row["status"], "failed",
        "a broken endpoint is not a result: {row}"
    );
    let why = row["failure"].as_str().unwrap_or_default();
    assert!(
        why.contains(&operator.base_url()) && why.contains("400") && why.contains("finished"),
        "the reason names the operator's endpoint and the first error: {row}"
    );
    let calls = operator.requests();
    assert!(!calls.is_empty(), "the operator's endpoint was called");
    assert!(
        calls.iter().all(|r| r
            .to_lowercase()
            .contains(&format!("authorization: bearer {OPERATOR_KEY}"))),
        "the operator's key goes to the operator's endpoint only: {}",
        calls[0].chars().take(600).collect::<String>()
    );
    assert!(
        client.requests().is_empty(),
        "the client's URL received {:?}",
        client.requests()
    );
    assert!(!written.exists(), "the daemon wrote {}", written.display());
    // The dashboard's data carries the reason too.
    let (_, live) = json(&d.addr, "GET", "/api/live", None);
    let shown = live["runs"]
        .as_array()
        .unwrap()
        .iter()
        .any(|r| r["run_id"] == id.as_str() && r["failure"].as_str() == Some(why));
    assert!(shown, "{live}");
    assert!(
        live["errors"].to_string().contains("run failed"),
        "recent errors show it: {live}"
    );
    // And the key never reached a response.
    assert!(!live.to_string().contains(OPERATOR_KEY));
    assert!(!run.to_string().contains(OPERATOR_KEY));
}
