//! Live maps of remote episodes (issue 17: "live maps of remote episodes still show"), end to
//! end on loopback: a real nats-server, `scope serve --cluster` and one `scope worker` that
//! sends its episodes' maps every 0.2 s (`cluster.live_map_interval_s`). While a run with a
//! slow surrogate goes, `/api/live` lists the episode running on the worker with a step that
//! advances, its `map.png` (the URL `/api/live` gives) is a PNG of a map that changes, the
//! episode's page JSON shows it running and the dashboard's page carries it; once the run is
//! finished no entry of it is left and its map is gone. A tap on the subjects sees at most one
//! map per 0.2 s per episode, each naming the worker; maps published by someone else for a run
//! that is not running, on a subject that is not their own, or not maps at all, never show.
#![allow(clippy::expect_used, clippy::unwrap_used)] // the harness fails loudly on a broken setup

mod support;

use scope_cluster::LiveFrame;
use scope_cluster::local::LocalServer;
use serde_json::Value;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use support::cluster::wait_logged;
use support::*;

const PREFIX: &str = "TL1";

/// The cluster settings both sides use (the worker reads `live_map_interval_s`).
fn cluster_sets() -> Vec<String> {
    sets(&[
        &format!("cluster.prefix={PREFIX}"),
        "cluster.heartbeat_s=0.5",
        "cluster.live_map_interval_s=0.2",
    ])
}

/// The cluster settings of a client of the test's own.
fn cluster_cfg() -> scope_core::config::ClusterConfig {
    scope_core::config::ClusterConfig {
        prefix: PREFIX.into(),
        ..Default::default()
    }
}

/// Every live map message on the server from now on, with when it came (a thread of its own).
type Tapped = Arc<Mutex<Vec<(String, Instant, Vec<u8>)>>>;

fn tap(url: &str) -> Tapped {
    use futures_util::StreamExt as _;
    let got: Tapped = Arc::default();
    let (g, url) = (got.clone(), url.to_owned());
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async {
            let link = scope_cluster::Link::connect(&url, &cluster_cfg())
                .await
                .unwrap();
            let mut sub = link.client.subscribe(link.names.live_all()).await.unwrap();
            link.client.flush().await.unwrap();
            ready_tx.send(()).unwrap();
            while let Some(m) = sub.next().await {
                let subject = m.subject.as_str().to_owned();
                g.lock()
                    .unwrap()
                    .push((subject, Instant::now(), m.payload.to_vec()));
            }
        });
    });
    ready_rx.recv_timeout(Duration::from_secs(20)).unwrap();
    got
}

/// Publishes raw payloads on raw subjects (a client that is not a worker).
fn publish_raw(url: &str, messages: Vec<(String, Vec<u8>)>) {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let link = scope_cluster::Link::connect(url, &cluster_cfg())
            .await
            .unwrap();
        for (subject, payload) in messages {
            link.client.publish(subject, payload.into()).await.unwrap();
        }
        link.client.flush().await.unwrap();
    });
}

/// `scope worker` with this test's cluster settings (and the cluster crate's debug log).
fn worker(dir: &Path, url: &str, id: &str, parallel: u32) -> Proc {
    let env = [("RUST_LOG", "info,scope_cluster=debug")];
    support::cluster::worker(dir, url, &cluster_sets(), id, parallel, &env)
}

/// The live views of `run` that `/api/live` lists now.
fn live_of_run(addr: &str, run: &str) -> Vec<Value> {
    let (status, v) = json(addr, "GET", "/api/live", None);
    assert_eq!(status, 200, "GET /api/live: {v}");
    v["live"]
        .as_array()
        .cloned()
        .unwrap_or_default()
        .into_iter()
        .filter(|v| v["run"] == run)
        .collect()
}

/// GET a live map: it must be a PNG.
fn fetch_map(addr: &str, url: &str) -> image::RgbaImage {
    let (status, body) = http(addr, "GET", url, None, &[]);
    assert_eq!(
        status,
        200,
        "GET {url}: {}",
        String::from_utf8_lossy(&body[..body.len().min(400)])
    );
    assert!(
        body.starts_with(b"\x89PNG\r\n\x1a\n"),
        "GET {url}: not a PNG"
    );
    image::load_from_memory_with_format(&body, image::ImageFormat::Png)
        .unwrap_or_else(|e| panic!("GET {url}: {} bytes are not a PNG: {e}", body.len()))
        .to_rgba8()
}

#[test]
fn the_coordinator_shows_the_live_map_of_an_episode_running_on_a_worker() {
    let t0 = Instant::now();
    let dir = tempfile::tempdir().unwrap();
    let nats = LocalServer::start(&dir.path().join("nats"), None).unwrap();
    let url = nats.url();
    let mut args = small(0.01);
    args.extend(cluster_sets());
    args.extend(["--cluster".to_owned(), url.clone()]);
    let d = Daemon::start(dir.path(), &args, &[]);
    let tapped = tap(&url);
    let _w = worker(dir.path(), &url, "wl", 1);
    let run = submit(&d.addr, r#"{"variant":"scope","episodes":2,"seed":4}"#).remove(0);

    // The worker's first episode shows on the coordinator, past its first step.
    let mut first = Value::Null;
    wait_logged(
        dir.path(),
        Duration::from_secs(40),
        "a remote episode in /api/live",
        || {
            let found = live_of_run(&d.addr, &run)
                .into_iter()
                .find(|v| v["step"].as_u64().unwrap_or(0) >= 1);
            found.map(|v| first = v).is_some()
        },
    );
    let episode = first["episode"].as_u64().unwrap();
    let step1 = first["step"].as_u64().unwrap();
    let map_url = first["map_url"].as_str().unwrap().to_owned();
    assert_eq!(
        map_url,
        format!("/api/runs/{run}/episodes/{episode}/map.png?step={step1}"),
        "{first}"
    );
    for key in ["subtask", "goal", "agent", "frontiers"] {
        assert!(!first[key].is_null(), "no {key} in {first}");
    }
    assert_eq!(first["agent"].as_array().unwrap().len(), 3, "{first}");
    let map1 = fetch_map(&d.addr, &map_url);
    assert!(
        map1.width() >= 32 && map1.height() >= 32,
        "map {}×{}",
        map1.width(),
        map1.height()
    );

    // The episode page JSON and the dashboard's page show it running.
    let (status, page) = json(
        &d.addr,
        "GET",
        &format!("/api/runs/{run}/episodes/{episode}"),
        None,
    );
    if status == 200 && page["state"] == "running" {
        assert_eq!(page["live"]["episode"], episode, "{page}");
    } else {
        // It was recorded in between: only then may it not be running.
        assert_eq!(page["state"], "recorded", "{status}: {page}");
    }
    let (status, html) = http(&d.addr, "GET", "/", None, &[]);
    assert_eq!(status, 200);
    let html = String::from_utf8(html).unwrap();
    let carried = html.contains(&format!("/api/runs/{run}/episodes/{episode}/map.png"));
    let still_live = || {
        live_of_run(&d.addr, &run)
            .iter()
            .any(|v| v["episode"] == episode)
    };
    assert!(
        carried || !still_live(),
        "GET / carries no live map of {run}/{episode}"
    );

    // Maps from elsewhere: one of a run that is not running, one on another episode's subject,
    // and bytes that are no map.
    let names = scope_cluster::Names::new(PREFIX);
    let mut stray = LiveFrame::decode(&tapped.lock().unwrap()[0].2).unwrap();
    stray.header.run = "not-running".into();
    stray.header.worker = "stray".into();
    let mut misfiled = stray.clone();
    misfiled.header.run = run.clone();
    misfiled.header.episode = 98;
    publish_raw(
        &url,
        vec![
            (names.live("not-running", 0), stray.encode()),
            (names.live(&run, 99), misfiled.encode()),
            (names.live(&run, 97), b"SCL1 not a map".to_vec()),
        ],
    );

    // The step advances (a new map came); each step's map is a PNG of its own.
    let mut second = Value::Null;
    wait_logged(
        dir.path(),
        Duration::from_secs(30),
        "the remote episode's step to advance",
        || {
            let views = live_of_run(&d.addr, &run);
            let Some(v) = views.into_iter().find(|v| v["episode"] == episode) else {
                panic!("{run}/{episode} left /api/live before its step advanced");
            };
            let advanced = v["step"].as_u64().unwrap() > step1;
            second = v;
            advanced
        },
    );
    let map2 = fetch_map(&d.addr, second["map_url"].as_str().unwrap());
    assert!(map2.width() >= 32 && map2.height() >= 32);
    assert!(
        map1 != map2,
        "the map at step {} equals the map at step {step1}",
        second["step"]
    );

    let (_, all) = json(&d.addr, "GET", "/api/live", None);
    for v in all["live"].as_array().unwrap() {
        assert!(
            v["run"] == run.as_str() && v["episode"].as_u64().unwrap() < 2,
            "a stray map is listed: {v}"
        );
    }

    // The run finishes: nothing of it is left in the live table.
    wait_logged(
        dir.path(),
        Duration::from_secs(90),
        "the run to finish",
        || status_of(&d.addr, &run) == "finished",
    );
    assert_eq!(recorded(&d.addr, &run), vec![0, 1]);
    let left = live_of_run(&d.addr, &run);
    assert!(left.is_empty(), "live entries left: {left:?}");
    let (status, _) = http(&d.addr, "GET", &map_url, None, &[]);
    assert_eq!(status, 404, "the map of a recorded episode is still served");

    // What the worker sent: maps of episodes 0 and 1 only, naming it, each at most every 0.2 s.
    let tapped = tapped.lock().unwrap();
    let mut per: std::collections::BTreeMap<String, Vec<Instant>> = Default::default();
    for (subject, at, payload) in tapped.iter() {
        let Ok(f) = LiveFrame::decode(payload) else {
            continue; // the bytes published above
        };
        if f.header.worker != "wl" {
            continue;
        }
        assert_eq!(subject, &names.live(&f.header.run, f.header.episode));
        assert!(f.png.starts_with(b"\x89PNG"), "{f:?}");
        per.entry(subject.clone()).or_default().push(*at);
    }
    let ours: Vec<&String> = per.keys().collect();
    assert_eq!(
        ours,
        [&names.live(&run, 0), &names.live(&run, 1)],
        "subjects of the worker's maps"
    );
    for (subject, times) in &per {
        let span = times[times.len() - 1] - times[0];
        let most = (span.as_secs_f64() / 0.2).floor() as usize + 2;
        assert!(
            times.len() >= 2 && times.len() <= most,
            "{subject}: {} maps over {span:?} (at most {most})",
            times.len()
        );
    }
    eprintln!(
        "cluster_live: {:?}, maps sent: {:?}",
        t0.elapsed(),
        per.values().map(Vec::len).collect::<Vec<_>>()
    );
}
