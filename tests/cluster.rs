//! The cluster end to end on loopback (issue 17's must-hold): a real nats-server with JetStream,
//! `scope serve --cluster` as the coordinator and three `scope worker` processes run 12
//! episodes with the same results as the same run in one process; a worker killed with SIGKILL
//! mid-episode has that episode redelivered and recorded once; the coordinator killed with
//! SIGKILL mid-run and restarted finishes the run with every episode exactly once and the store
//! intact. Every test uses its own `cluster.prefix`.
#![allow(clippy::expect_used, clippy::unwrap_used)] // the harness fails loudly on a broken setup

mod support;

use scope_cluster::local::LocalServer;
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;
use support::cluster::{worker as spawn_worker, worker_log};
use support::*;

/// The cluster settings of a test (prefix `prefix`, 2 s leases, fast heartbeats).
fn cluster_sets(prefix: &str) -> Vec<String> {
    sets(&[
        &format!("cluster.prefix={prefix}"),
        "cluster.ack_wait_s=2",
        "cluster.heartbeat_s=0.5",
    ])
}

/// Per episode: its index, status and steps, and per subtask what the agent did and scored
/// (everything but timings).
fn outcomes(addr: &str, id: &str) -> Vec<Value> {
    let keys = [
        "success",
        "spl",
        "steps",
        "end",
        "chosen_instance",
        "path_m",
        "final_distance_m",
    ];
    let mut out = Vec::new();
    for i in recorded(addr, id) {
        let (status, v) = json(addr, "GET", &format!("/api/runs/{id}/episodes/{i}"), None);
        assert_eq!(status, 200, "{v}");
        let ep = &v["episode"];
        let subs: Vec<Value> = ep["subtasks"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| Value::Array(keys.iter().map(|k| s[*k].clone()).collect()))
            .collect();
        out.push(serde_json::json!([i, ep["status"], ep["steps"], subs]));
    }
    out
}

fn summary(addr: &str, id: &str) -> Value {
    run_of(addr, id)["run"]["metrics"]["summary"]["overall"].clone()
}

/// Every image the exchanges and step views of `run` name.
fn named_images(store: &scope_eval::store::Store, run: &str) -> std::collections::BTreeSet<String> {
    store
        .episodes(run)
        .unwrap()
        .iter()
        .flat_map(|e| e.image_refs())
        .collect()
}

/// Episodes of `log` (a worker's) that it started for `run`, in order.
fn started(log: &str, run: &str) -> Vec<u64> {
    log.lines()
        .filter(|l| l.contains("episode started") && l.contains(run))
        .filter_map(|l| {
            let rest = l.split("episode=").nth(1)?;
            let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
            digits.parse().ok()
        })
        .collect()
}

#[test]
fn three_workers_match_one_process_and_survive_sigkill_of_a_worker_and_of_the_coordinator() {
    let dir = tempfile::tempdir().unwrap();
    let nats = LocalServer::start(&dir.path().join("nats"), None).unwrap();
    let url = nats.url();
    let mut args = small(0.002);
    args.extend(cluster_sets("TC1"));
    let mut coord_args = args.clone();
    coord_args.extend(["--cluster".to_owned(), url.clone()]);
    let cdir = dir.path().join("coordinator");
    std::fs::create_dir_all(&cdir).unwrap();
    let mut d = Daemon::start(&cdir, &coord_args, &[]);
    let mut workers: Vec<Option<Proc>> = ["w1", "w2", "w3"]
        .iter()
        .map(|w| Some(spawn_worker(dir.path(), &url, &args, w, 2, &[])))
        .collect();

    // 1. Twelve episodes through the cluster, and the same run in one process.
    let body = r#"{"variant":"scope","episodes":12,"seed":5}"#;
    let id = submit(&d.addr, body).remove(0);
    let ldir = dir.path().join("local");
    std::fs::create_dir_all(&ldir).unwrap();
    let local = Daemon::start(&ldir, &small(0.002), &[]);
    let lid = submit(&local.addr, body).remove(0);
    wait_for(Duration::from_secs(300), "the cluster run", || {
        status_of(&d.addr, &id) == "finished"
    });
    wait_for(Duration::from_secs(300), "the one-process run", || {
        status_of(&local.addr, &lid) == "finished"
    });
    let (cluster, one) = (outcomes(&d.addr, &id), outcomes(&local.addr, &lid));
    assert_eq!(cluster.len(), 12);
    assert_eq!(
        cluster, one,
        "the cluster's episodes differ from one process's"
    );
    assert_eq!(summary(&d.addr, &id), summary(&local.addr, &lid));
    drop(local);
    let by: Vec<usize> = ["w1", "w2", "w3"]
        .iter()
        .map(|w| started(&worker_log(dir.path(), w), &id).len())
        .collect();
    assert_eq!(by.iter().sum::<usize>(), 12, "deliveries by worker: {by:?}");
    assert!(
        by.iter().filter(|&&n| n > 0).count() >= 2,
        "one worker did everything: {by:?}"
    );

    // 2. SIGKILL a worker while it runs an episode: the episode is redelivered to another worker
    //    after its lease (2 s) lapses and recorded once.
    let id2 = submit(&d.addr, r#"{"variant":"scope","episodes":8,"seed":6}"#).remove(0);
    let mut victim = Vec::new();
    wait_for(Duration::from_secs(120), "w1 to start an episode", || {
        victim = started(&worker_log(dir.path(), "w1"), &id2);
        !victim.is_empty()
    });
    drop(workers[0].take()); // SIGKILL, reaped
    let done_before = recorded(&d.addr, &id2);
    let lost: Vec<u64> = victim
        .iter()
        .copied()
        .filter(|i| !done_before.contains(i))
        .collect();
    assert!(
        !lost.is_empty(),
        "w1 had finished its episodes before the kill"
    );
    wait_for(
        Duration::from_secs(300),
        "the run with a killed worker",
        || status_of(&d.addr, &id2) == "finished",
    );
    assert_eq!(recorded(&d.addr, &id2), (0..8).collect::<Vec<u64>>());
    let others = format!(
        "{}{}",
        worker_log(dir.path(), "w2"),
        worker_log(dir.path(), "w3")
    );
    for i in &lost {
        let redelivered = others.lines().any(|l| {
            l.contains("episode started")
                && l.contains(&id2)
                && l.contains(&format!("episode={i} "))
                && !l.contains("delivery=1")
        });
        assert!(
            redelivered,
            "episode {i} of the killed worker was not redelivered:\n{others}"
        );
    }

    // 3. SIGKILL the coordinator mid-run and restart it: the run finishes, each episode once.
    let id3 = submit(&d.addr, r#"{"variant":"scope","episodes":12,"seed":7}"#).remove(0);
    wait_for(Duration::from_secs(120), "a first recorded episode", || {
        !recorded(&d.addr, &id3).is_empty()
    });
    d.signal("-KILL");
    d.wait(Duration::from_secs(10));
    let before = {
        let store = scope_eval::store::Store::open(cdir.join("daemon.db")).unwrap();
        store.finished_episodes(&id3).unwrap().len()
    };
    assert!(before < 12, "the run finished before the kill");
    // Workers go on while the coordinator is down: results wait in the stream.
    std::thread::sleep(Duration::from_secs(2));
    let d2 = Daemon::start(&cdir, &coord_args, &[]);
    wait_for(Duration::from_secs(300), "the resumed cluster run", || {
        status_of(&d2.addr, &id3) == "finished"
    });
    assert_eq!(recorded(&d2.addr, &id3), (0..12).collect::<Vec<u64>>());
    drop(d2);
    drop(workers);
    let store = scope_eval::store::Store::open(cdir.join("daemon.db")).unwrap();
    assert!(store.integrity_check().unwrap());
    // The transcript images went ahead of the results (crate scope-cluster's `images`): the
    // store has every image the runs name, and the first run names the one process's images.
    let one = scope_eval::store::Store::open(ldir.join("daemon.db")).unwrap();
    let (ours, theirs) = (named_images(&store, &id), named_images(&one, &lid));
    assert!(!ours.is_empty(), "the run's transcripts name no image");
    assert_eq!(
        ours, theirs,
        "the cluster's images differ from one process's"
    );
    for run in [&id, &id2, &id3] {
        let missing: Vec<String> = named_images(&store, run)
            .into_iter()
            .filter(|h| store.image(run, h).unwrap().is_none())
            .collect();
        assert!(
            missing.is_empty(),
            "{run}: images named but not stored: {missing:?}"
        );
    }
    for run in [&id, &id2, &id3] {
        let eps = store.episodes(run).unwrap();
        let mut ix: Vec<u32> = eps.iter().map(|e| e.index).collect();
        ix.dedup();
        assert_eq!(ix.len(), eps.len(), "an episode of {run} is recorded twice");
        assert!(
            eps.iter()
                .all(|e| e.status == scope_runtime::record::EpisodeStatus::Finished),
            "{run}: {:?}",
            eps.iter().map(|e| &e.status).collect::<Vec<_>>()
        );
    }
}

/// `scope vlm-sim serve` on a free loopback port with calls of `time_scale` × the measured
/// latencies, logging each request (with the requests in flight at its arrival) to `log`.
fn vlm_sim(dir: &Path, time_scale: f64) -> (Proc, String, std::path::PathBuf) {
    let addr = format!("127.0.0.1:{}", free_port());
    let log = dir.join("vlm-requests.jsonl");
    let stderr = dir.join("vlm-sim.log");
    let mut p = Proc(
        Command::new(BIN)
            .args(sets(&[&format!("vlm.surrogate.time_scale={time_scale}")]))
            .args(["vlm-sim", "serve", "--addr", &addr, "--log-requests"])
            .arg(&log)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&stderr).unwrap())
            .spawn()
            .unwrap(),
    );
    for _ in 0..400 {
        assert!(p.0.try_wait().unwrap().is_none(), "vlm-sim exited");
        if std::net::TcpStream::connect(&addr).is_ok() {
            return (p, addr, log);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    panic!("vlm-sim never listened on {addr}");
}

#[test]
fn the_endpoints_in_flight_limit_holds_over_all_workers() {
    let dir = tempfile::tempdir().unwrap();
    let nats = LocalServer::start(&dir.path().join("nats"), None).unwrap();
    let url = nats.url();
    let (_sim, addr, log) = vlm_sim(dir.path(), 0.01);
    let limit = 3;
    let mut args = small(0.0);
    args.extend(cluster_sets("TC2"));
    args.extend(sets(&[
        "vlm.backend=openai",
        &format!(r#"vlm.openai.base_url="http://{addr}/v1""#),
        "vlm.openai.send_grounding=true",
        r#"vlm.openai.model="scope-surrogate""#,
        &format!("vlm.gateway.max_concurrent={limit}"),
        "cluster.heartbeat_s=0.2",
    ]));
    let mut coord_args = args.clone();
    coord_args.extend(["--cluster".to_owned(), url.clone()]);
    let key = [("OPENAI_API_KEY", "sk-test-cluster-limit")];
    let d = Daemon::start(dir.path(), &coord_args, &key);
    // Three workers of two slots each: alone, each would allow `limit` calls at once.
    let _workers: Vec<Proc> = ["l1", "l2", "l3"]
        .iter()
        .map(|w| spawn_worker(dir.path(), &url, &args, w, 2, &key))
        .collect();
    let id = submit(&d.addr, r#"{"variant":"scope","episodes":6,"seed":8}"#).remove(0);
    wait_for(Duration::from_secs(300), "the limited run", || {
        status_of(&d.addr, &id) == "finished"
    });
    assert_eq!(recorded(&d.addr, &id), (0..6).collect::<Vec<u64>>());
    let lines: Vec<Value> = std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(lines.len() > 50, "{} requests", lines.len());
    let peak = lines
        .iter()
        .map(|l| l["in_flight"].as_u64().unwrap())
        .max()
        .unwrap();
    assert!(
        peak <= limit,
        "{peak} requests in flight at once over the workers, limit {limit}"
    );
    assert!(
        peak >= 2,
        "the calls never overlapped (peak {peak}): the test shows nothing"
    );
    let by: Vec<usize> = ["l1", "l2", "l3"]
        .iter()
        .map(|w| started(&worker_log(dir.path(), w), &id).len())
        .collect();
    assert!(
        by.iter().filter(|&&n| n > 0).count() >= 2,
        "one worker did everything: {by:?}"
    );
}
