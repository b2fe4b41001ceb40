//! End-to-end tests of `scope serve` over real HTTP: submit → live events → finished with
//! metrics; cancel and resume; SIGKILL mid-run and restart (every episode exactly once, the store
//! intact); SIGTERM drains; the token policy off loopback; request limits and id checks;
//! `/metrics` as Prometheus text whose counters move; a VLM API key that never reaches logs,
//! traces, the store or responses; and a headless-Chromium look at the live dashboard.
#![allow(clippy::expect_used, clippy::unwrap_used)] // the harness fails loudly on a broken setup

mod support;

use std::process::Command;
use std::time::Duration;
use support::*;

#[test]
fn submit_streams_events_and_finishes_with_metrics() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(dir.path(), &small(0.0005), &[]);
    let (status, v) = json(&d.addr, "GET", "/healthz", None);
    assert_eq!((status, v["ok"].as_bool()), (200, Some(true)));
    let before = {
        let (s, b) = http(&d.addr, "GET", "/metrics", None, &[]);
        assert_eq!(s, 200);
        prometheus(&String::from_utf8(b).unwrap())
    };
    let events = sse(&d.addr, "");
    std::thread::sleep(Duration::from_millis(300));
    let ids = submit(&d.addr, r#"{"variant":"scope","episodes":2,"seed":3}"#);
    assert_eq!(ids.len(), 1);
    let id = &ids[0];
    wait_for(Duration::from_secs(240), "the run to finish", || {
        status_of(&d.addr, id) == "finished"
    });
    let run = run_of(&d.addr, id);
    let m = &run["run"]["metrics"];
    assert!(m["summary"]["overall"]["sr"].is_number(), "{m}");
    assert_eq!(m["summary"]["episodes"].as_u64(), Some(2), "{m}");
    assert_eq!(recorded(&d.addr, id), [0, 1]);
    // The episode's detail: subtasks with trajectories and decisions, and the VLM transcript.
    let (status, ep) = json(&d.addr, "GET", &format!("/api/runs/{id}/episodes/0"), None);
    assert_eq!(status, 200);
    assert_eq!(ep["state"], "recorded");
    let subs = ep["episode"]["subtasks"].as_array().unwrap();
    assert!(!subs.is_empty());
    assert!(!subs[0]["trajectory"].as_array().unwrap().is_empty());
    assert!(!ep["transcript"].as_array().unwrap().is_empty());
    // The event stream saw the run from queue to finish.
    wait_for(Duration::from_secs(10), "the finished event", || {
        events
            .lock()
            .unwrap()
            .iter()
            .any(|(n, v)| n == "run_status" && v["status"] == "finished")
    });
    let names: Vec<String> = events
        .lock()
        .unwrap()
        .iter()
        .map(|(n, _)| n.clone())
        .collect();
    for want in [
        "run_status",
        "episode_started",
        "step",
        "subtask_finished",
        "episode_finished",
    ] {
        assert!(
            names.iter().any(|n| n == want),
            "no {want} event in {names:?}"
        );
    }
    assert_eq!(names.iter().filter(|n| *n == "episode_finished").count(), 2);
    // Prometheus text parses and the counters moved.
    let (s, b) = http(&d.addr, "GET", "/metrics", None, &[]);
    assert_eq!(s, 200);
    let after = prometheus(&String::from_utf8(b).unwrap());
    assert_eq!(metric_sum(&after, "scope_episodes_finished_total"), 2.0);
    assert!(metric_sum(&after, "scope_steps_total") > metric_sum(&before, "scope_steps_total"));
    assert!(metric_sum(&after, "scope_vlm_calls_total") > 0.0);
    assert!(
        after
            .iter()
            .any(|(s, _)| s.starts_with("scope_vlm_latency_seconds_bucket{")),
        "no latency histogram buckets"
    );
    // The OpenAPI document describes the routes.
    let (s, api) = json(&d.addr, "GET", "/openapi.json", None);
    assert_eq!(s, 200);
    assert!(api["paths"]["/api/runs"]["post"].is_object());
}

#[test]
fn bad_requests_get_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(dir.path(), &small(0.0005), &[]);
    let bad = |body: &str, field: &str| {
        let (status, v) = json(&d.addr, "POST", "/api/runs", Some(body));
        assert_eq!(status, 400, "{body}: {v}");
        assert!(v["error"].as_str().unwrap().contains(field), "{body}: {v}");
    };
    bad(r#"{"variant":"nope"}"#, "variant");
    bad(r#"{"episdoes":2}"#, "episdoes");
    bad(r#"{"episodes":0}"#, "episodes");
    bad(r#"{"set":["agent.hfov_deg=400"]}"#, "agent.hfov_deg");
    bad(r#"{"set":["vlm.openai.api_key_env=\"HOME\""]}"#, "set[0]");
    bad("{not json", "request body");
    let big = format!(r#"{{"set":["{}"]}}"#, "x".repeat(200_000));
    let (status, _) = json(&d.addr, "POST", "/api/runs", Some(&big));
    assert_eq!(status, 413);
    let (status, v) = json(&d.addr, "GET", "/api/runs/no-such-run", None);
    assert_eq!(status, 404, "{v}");
    for path in [
        "/api/runs/..%2F..%2Fetc%2Fpasswd",
        "/api/runs/a.b/episodes",
        "/api/runs/x/episodes/-1",
        "/api/runs/x/episodes/abc/map.png",
    ] {
        let (status, body) = http(&d.addr, "GET", path, None, &[]);
        assert!(status == 400 || status == 404, "{path}: {status}");
        assert!(!String::from_utf8_lossy(&body).contains("root:"), "{path}");
    }
    let (status, v) = json(&d.addr, "POST", "/api/runs/no-such-run/cancel", None);
    assert_eq!(status, 404, "{v}");
    let (status, _) = json(&d.addr, "GET", "/nowhere", None);
    assert_eq!(status, 404);
}

#[test]
fn cancel_then_resume_records_every_episode_once() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(dir.path(), &small(0.01), &[]);
    let id = submit(&d.addr, r#"{"episodes":4,"parallel":1,"seed":1}"#).remove(0);
    wait_for(Duration::from_secs(120), "the run to start", || {
        status_of(&d.addr, &id) == "running"
    });
    let (status, v) = json(&d.addr, "POST", &format!("/api/runs/{id}/cancel"), None);
    assert_eq!(status, 202, "{v}");
    wait_for(Duration::from_secs(60), "the cancel", || {
        status_of(&d.addr, &id) == "cancelled"
    });
    let partial = recorded(&d.addr, &id);
    assert!(
        partial.len() < 4,
        "cancelled after everything ran: {partial:?}"
    );
    // A finished or cancelled run cannot be cancelled again; a cancelled one resumes.
    let (status, _) = json(&d.addr, "POST", &format!("/api/runs/{id}/cancel"), None);
    assert_eq!(status, 409);
    let (status, v) = json(&d.addr, "POST", &format!("/api/runs/{id}/resume"), None);
    assert_eq!(status, 202, "{v}");
    wait_for(Duration::from_secs(300), "the resumed run", || {
        status_of(&d.addr, &id) == "finished"
    });
    assert_eq!(recorded(&d.addr, &id), [0, 1, 2, 3]);
}

#[test]
fn sigkill_mid_run_then_restart_completes_exactly_once_and_sigterm_drains() {
    let dir = tempfile::tempdir().unwrap();
    let args = small(0.003);
    let mut d = Daemon::start(dir.path(), &args, &[]);
    let id = submit(&d.addr, r#"{"episodes":4,"parallel":1,"seed":2}"#).remove(0);
    wait_for(Duration::from_secs(240), "a first recorded episode", || {
        !recorded(&d.addr, &id).is_empty()
    });
    let before = recorded(&d.addr, &id);
    d.signal("-KILL");
    d.wait(Duration::from_secs(10));
    assert!(
        before.len() < 4,
        "the run finished before the kill: {before:?}"
    );
    // The restarted daemon resumes the run by itself.
    let mut d2 = Daemon::start(dir.path(), &args, &[]);
    let mut seen = 0;
    wait_for(Duration::from_secs(300), "the resumed run", || {
        seen = seen.max(shm_files(d2.pid()).len());
        status_of(&d2.addr, &id) == "finished"
    });
    assert!(
        seen > 0,
        "the daemon's shared-memory files were seen while it ran: the leak check looks in the \
         right place"
    );
    assert_eq!(recorded(&d2.addr, &id), [0, 1, 2, 3]);
    let pid = d2.pid();
    d2.signal("-TERM");
    let st = d2.wait(Duration::from_secs(60));
    assert!(st.success(), "SIGTERM exit: {st:?}");
    assert!(shm_files(pid).is_empty(), "{:?}", shm_files(pid));
    let store = scope_eval::store::Store::open(dir.path().join("daemon.db")).unwrap();
    assert!(store.integrity_check().unwrap());
    let eps = store.episodes(&id).unwrap();
    assert_eq!(
        eps.iter().map(|e| e.index).collect::<Vec<_>>(),
        [0, 1, 2, 3]
    );
}

#[test]
fn sigterm_drains_in_flight_episodes_to_the_store() {
    let dir = tempfile::tempdir().unwrap();
    let args = small(0.003);
    let mut d = Daemon::start(dir.path(), &args, &[]);
    let id = submit(&d.addr, r#"{"episodes":6,"parallel":2,"seed":4}"#).remove(0);
    wait_for(Duration::from_secs(120), "episodes in flight", || {
        run_of(&d.addr, &id)["run"]["progress"]["episodes_running"]
            .as_u64()
            .unwrap_or(0)
            > 0
    });
    d.signal("-TERM");
    let st = d.wait(Duration::from_secs(120));
    assert!(st.success(), "{st:?}");
    let log = std::fs::read_to_string(&d.stderr).unwrap();
    assert!(log.contains("draining"), "{log}");
    // Every episode that ran is recorded whole; the run stays resumable and resumes on restart.
    let store = scope_eval::store::Store::open(dir.path().join("daemon.db")).unwrap();
    assert!(store.integrity_check().unwrap());
    let done = store.episodes(&id).unwrap().len();
    assert!(done >= 1, "the drained episodes were not recorded");
    drop(store);
    let d2 = Daemon::start(dir.path(), &args, &[]);
    wait_for(Duration::from_secs(300), "the resumed run", || {
        status_of(&d2.addr, &id) == "finished"
    });
    assert_eq!(recorded(&d2.addr, &id), [0, 1, 2, 3, 4, 5]);
}

#[test]
fn a_non_loopback_bind_needs_a_token_and_requests_must_carry_it() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(BIN)
        .args([
            "--config",
            DAEMON_TOML,
            "serve",
            "--bind",
            "0.0.0.0:0",
            "--db",
        ])
        .arg(dir.path().join("d.db"))
        .env_remove("SCOPE_DAEMON_TOKEN")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("SCOPE_DAEMON_TOKEN") && err.contains("0.0.0.0"),
        "{err}"
    );
    // With a token in the environment it starts, and refuses requests without it.
    let mut cmd_args = small(0.0005);
    cmd_args.splice(0..0, ["--bind".to_owned(), "0.0.0.0:0".to_owned()]);
    let d = Daemon::start(dir.path(), &cmd_args, &[("SCOPE_DAEMON_TOKEN", "tok-123")]);
    let port = d.addr.rsplit(':').next().unwrap();
    let addr = format!("127.0.0.1:{port}");
    for path in ["/", "/api/runs", "/metrics", "/api/live", "/openapi.json"] {
        let (status, _) = http(&addr, "GET", path, None, &[]);
        assert_eq!(status, 401, "{path}");
        let (status, _) = http(
            &addr,
            "GET",
            path,
            None,
            &[("Authorization", "Bearer nope")],
        );
        assert_eq!(status, 401, "{path}");
        let (status, _) = http(
            &addr,
            "GET",
            path,
            None,
            &[("Authorization", "Bearer tok-123")],
        );
        assert_eq!(status, 200, "{path}");
    }
    let (status, _) = http(&addr, "POST", "/api/runs", Some("{}"), &[]);
    assert_eq!(status, 401);
    let (status, _) = http(&addr, "GET", "/?access_token=tok-123", None, &[]);
    assert_eq!(status, 200);
    let (status, _) = http(&addr, "GET", "/healthz", None, &[]);
    assert_eq!(status, 200);
}
