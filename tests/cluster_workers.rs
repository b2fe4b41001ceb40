//! The cluster's workers as the coordinator lists them (issue 17, deliverable 5), end to end on
//! loopback: a real nats-server, `scope serve --cluster` and two `scope worker` processes with
//! 0.3 s heartbeats. `GET /api/workers` lists both alive with their `--parallel`; a 2-episode
//! run finishes and the results recorded per worker sum to 2; a worker killed with SIGKILL turns
//! `lost`; the `scope_cluster_worker*` series of `/metrics` follow; an unreadable heartbeat is
//! skipped; headless Chromium renders the dashboard's Workers panel with both ids, and a worker
//! id and host made of HTML stay text. A daemon that coordinates no cluster answers
//! `cluster: false` and no workers (behind its bearer token), and shows no Workers panel.
#![allow(clippy::expect_used, clippy::unwrap_used)] // the harness fails loudly on a broken setup

mod support;

use scope_cluster::local::LocalServer;
use serde_json::Value;
use std::path::Path;
use std::time::{Duration, Instant};
use support::chromium::dump_dom;
use support::cluster::wait_logged;
use support::*;

const PREFIX: &str = "TW1";
const HEARTBEAT_S: f64 = 0.3;

/// `scope worker` with this test's cluster settings.
fn worker(dir: &Path, url: &str, id: &str, parallel: u32) -> Proc {
    support::cluster::worker(dir, url, &cluster_sets(), id, parallel, &[])
}

/// The cluster settings both sides use.
fn cluster_sets() -> Vec<String> {
    sets(&[
        &format!("cluster.prefix={PREFIX}"),
        &format!("cluster.heartbeat_s={HEARTBEAT_S}"),
    ])
}

/// `GET /api/workers`; asserts 200.
fn workers(addr: &str) -> Value {
    let (status, v) = json(addr, "GET", "/api/workers", None);
    assert_eq!(status, 200, "{v}");
    v
}

/// The entry of worker `id` in `list`, if listed.
fn entry<'a>(list: &'a Value, id: &str) -> Option<&'a Value> {
    list["workers"].as_array()?.iter().find(|w| w["id"] == id)
}

/// The worker's state (`alive`, `lost`), or `""` when it is not listed.
fn state(list: &Value, id: &str) -> String {
    entry(list, id)
        .and_then(|w| w["state"].as_str())
        .unwrap_or("")
        .to_owned()
}

fn metrics(addr: &str) -> Vec<(String, f64)> {
    let (status, body) = http(addr, "GET", "/metrics", None, &[]);
    assert_eq!(status, 200);
    prometheus(&String::from_utf8(body).unwrap())
}

/// The value of exactly `series` (name with labels), if present.
fn sample(samples: &[(String, f64)], series: &str) -> Option<f64> {
    samples.iter().find(|(s, _)| s == series).map(|(_, v)| *v)
}

/// Publishes raw heartbeat payloads on the cluster's subject of `worker` (a fake worker).
fn publish_beats(url: &str, worker: &str, payloads: Vec<Vec<u8>>) {
    let cfg = scope_core::config::ClusterConfig {
        prefix: PREFIX.into(),
        heartbeat_s: HEARTBEAT_S,
        ..Default::default()
    };
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let link = scope_cluster::Link::connect(url, &cfg).await.unwrap();
        for p in payloads {
            let subject = link.names.heartbeat(worker);
            link.client.publish(subject, p.into()).await.unwrap();
        }
        link.client.flush().await.unwrap();
    });
}

#[test]
fn the_coordinator_lists_its_workers_counts_their_results_and_sees_one_lost() {
    let t0 = Instant::now();
    let dir = tempfile::tempdir().unwrap();
    let nats = LocalServer::start(&dir.path().join("nats"), None).unwrap();
    let url = nats.url();
    let mut args = small(0.002);
    args.extend(cluster_sets());
    args.extend(["--cluster".to_owned(), url.clone()]);
    let d = Daemon::start(dir.path(), &args, &[]);
    let before = workers(&d.addr);
    assert_eq!(before["cluster"], true, "{before}");
    assert!(
        (before["lost_after_s"].as_f64().unwrap() - 3.0 * HEARTBEAT_S).abs() < 1e-9,
        "{before}"
    );

    let _wa = worker(dir.path(), &url, "wa", 1);
    let mut wb = Some(worker(dir.path(), &url, "wb", 2));
    let mut list = Value::Null;
    wait_logged(
        dir.path(),
        Duration::from_secs(20),
        "both workers alive",
        || {
            list = workers(&d.addr);
            state(&list, "wa") == "alive" && state(&list, "wb") == "alive"
        },
    );
    for (id, parallel) in [("wa", 1), ("wb", 2)] {
        let w = entry(&list, id).unwrap();
        assert_eq!(w["parallel"], parallel, "{w}");
        assert!(w["host"].as_str().is_some_and(|h| !h.is_empty()), "{w}");
        assert!(w["heartbeat_age_s"].as_f64().unwrap() < 10.0, "{w}");
    }

    // A 2-episode run through the cluster: the results recorded per worker sum to 2.
    let run = submit(&d.addr, r#"{"variant":"scope","episodes":2,"seed":3}"#).remove(0);
    wait_logged(
        dir.path(),
        Duration::from_secs(240),
        "the run to finish",
        || status_of(&d.addr, &run) == "finished",
    );
    let sum = |list: &Value, key: &str| -> u64 {
        ["wa", "wb"]
            .iter()
            .map(|id| entry(list, id).unwrap()[key].as_u64().unwrap_or(0))
            .sum()
    };
    wait_logged(
        dir.path(),
        Duration::from_secs(10),
        "2 results recorded and 2 deliveries finished by the workers",
        || {
            list = workers(&d.addr);
            sum(&list, "recorded") == 2 && sum(&list, "finished") == 2
        },
    );
    for id in ["wa", "wb"] {
        let w = entry(&list, id).unwrap();
        let (recorded, per_min) = (
            w["recorded"].as_u64().unwrap(),
            w["episodes_per_min"].as_f64().unwrap(),
        );
        // A young worker's throughput is averaged over a minute: n results read as n per minute.
        assert!((per_min - recorded as f64).abs() < 1e-9, "{w}");
    }
    let m = metrics(&d.addr);
    assert_eq!(
        sample(&m, r#"scope_cluster_workers{state="alive"}"#),
        Some(2.0)
    );
    assert_eq!(
        sample(&m, r#"scope_cluster_workers{state="lost"}"#),
        Some(0.0)
    );
    assert_eq!(metric_sum(&m, "scope_cluster_worker_results_total"), 2.0);
    for id in ["wa", "wb"] {
        let age = sample(
            &m,
            &format!(r#"scope_cluster_worker_heartbeat_age_seconds{{worker="{id}"}}"#),
        );
        assert!(
            age.is_some_and(|a| (0.0..10.0).contains(&a)),
            "{id}: {age:?}"
        );
        let running = sample(
            &m,
            &format!(r#"scope_cluster_worker_running{{worker="{id}"}}"#),
        );
        assert!(running.is_some(), "no running gauge of {id}");
    }

    // SIGKILL wb: it turns lost after three silent periods; wa stays alive.
    drop(wb.take());
    wait_logged(dir.path(), Duration::from_secs(10), "wb lost", || {
        list = workers(&d.addr);
        state(&list, "wb") == "lost"
    });
    assert_eq!(state(&list, "wa"), "alive", "{list}");
    assert!(
        entry(&list, "wb").unwrap()["heartbeat_age_s"]
            .as_f64()
            .unwrap()
            > 3.0 * HEARTBEAT_S,
        "{list}"
    );
    let m = metrics(&d.addr);
    assert_eq!(
        sample(&m, r#"scope_cluster_workers{state="alive"}"#),
        Some(1.0)
    );
    assert_eq!(
        sample(&m, r#"scope_cluster_workers{state="lost"}"#),
        Some(1.0)
    );
    assert_eq!(
        sample(&m, r#"scope_cluster_worker_running{worker="wb"}"#),
        Some(0.0)
    );
    let age_wb = sample(
        &m,
        r#"scope_cluster_worker_heartbeat_age_seconds{worker="wb"}"#,
    );
    assert!(age_wb.is_some_and(|a| a > 3.0 * HEARTBEAT_S), "{age_wb:?}");

    // An unreadable heartbeat is skipped; the next one (a worker named in HTML) is listed.
    let hostile = r#"<img src=x onerror="document.title='pwned'">"#;
    // The JSON a worker sends (the fields the wire may add have defaults).
    let beat = serde_json::json!({
        "worker": hostile,
        "host": "<b>evil</b>&host",
        "parallel": 3,
        "running": 0,
        "finished": 0,
        "refused": 0,
        "uptime_s": 1.0,
    });
    publish_beats(
        &url,
        "fake",
        vec![b"{not a beat".to_vec(), beat.to_string().into_bytes()],
    );
    wait_logged(
        dir.path(),
        Duration::from_secs(10),
        "the fake worker listed",
        || entry(&workers(&d.addr), hostile).is_some(),
    );

    // The dashboard's Workers panel lists both ids (and the fake one as text).
    let dom = dump_dom(&format!("http://{}/", d.addr));
    let panel = dom
        .split(r#"id="workers-panel""#)
        .nth(1)
        .unwrap_or_else(|| panic!("no Workers panel: {dom}"));
    let panel = panel.split("</section>").next().unwrap();
    assert!(
        !dom.contains(r#"id="workers-panel" hidden"#),
        "the Workers panel is hidden in cluster mode"
    );
    for id in ["wa", "wb"] {
        assert!(
            panel.contains(&format!(r#"<td class="worker-id">{id}</td>"#)),
            "the Workers panel does not list {id}: {panel}"
        );
    }
    assert!(panel.contains(r#"class="worker-lost">lost<"#), "{panel}");
    assert!(panel.contains(r#"class="worker-alive">alive<"#), "{panel}");
    assert!(
        panel.contains("&lt;img src=x") && panel.contains("&lt;b&gt;evil&lt;/b&gt;&amp;host"),
        "the fake worker's id and host are not shown as text: {panel}"
    );
    assert!(
        !dom.contains("<img src=\"x\"")
            && !dom.contains("<b>evil</b>")
            && dom.contains("<title>SCOPE-rs daemon</title>"),
        "a worker id or host became markup: {panel}"
    );
    eprintln!("cluster_workers: {:?}", t0.elapsed());
}

#[test]
fn a_daemon_without_a_cluster_lists_no_workers_and_hides_the_panel() {
    let dir = tempfile::tempdir().unwrap();
    let token = "tok-workers-1";
    let d = Daemon::start(dir.path(), &small(0.002), &[("SCOPE_DAEMON_TOKEN", token)]);
    // Behind the token like every /api route.
    let (status, _) = http(&d.addr, "GET", "/api/workers", None, &[]);
    assert_eq!(status, 401);
    let bearer = format!("Bearer {token}");
    let (status, body) = http(
        &d.addr,
        "GET",
        "/api/workers",
        None,
        &[("Authorization", &bearer)],
    );
    assert_eq!(status, 200);
    let v: Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(v["cluster"], false, "{v}");
    assert_eq!(v["workers"], serde_json::json!([]), "{v}");
    let dom = dump_dom(&format!("http://{}/?access_token={token}", d.addr));
    assert!(
        dom.contains(r#"id="workers-panel" hidden"#),
        "the Workers panel is shown without a cluster"
    );
    assert!(
        dom.contains(r#"class="muted">runs queued: 0"#),
        "the page could not read the daemon with its token: {dom}"
    );
}
