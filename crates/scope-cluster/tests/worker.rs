//! The worker's two ways of recording an episode without running it, against a real
//! nats-server: an item whose configuration does not hash to its hash is refused, and the
//! delivery after `cluster.max_deliveries` (its earlier takers died) is given up. Both publish
//! a failed record naming why.

use futures_util::StreamExt as _;
use scope_cluster::coordinator::Coordinator;
use scope_cluster::local::LocalServer;
use scope_cluster::wire::{ItemSource, WorkItem};
use scope_cluster::worker::{WorkerOptions, run_worker_blocking};
use scope_core::config::ClusterConfig;
use scope_runtime::record::EpisodeStatus;
use scope_runtime::spec::Benchmark;
use std::time::Duration;

fn item(run: &str, index: u32, toml: &str, hash: &str) -> WorkItem {
    WorkItem {
        run_id: run.into(),
        index,
        episode_id: format!("gen-{index}/ep-0"),
        scene: format!("gen-{index}"),
        benchmark: Benchmark::Goat,
        seed: 0,
        source: ItemSource::Generated {
            episodes: 4,
            house: None,
        },
        config_toml: toml.into(),
        config_hash: hash.into(),
        traceparent: None,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unverifiable_items_are_refused_and_spent_deliveries_given_up() {
    let dir = tempfile::tempdir().unwrap();
    let server = LocalServer::start(dir.path(), None).unwrap();
    let cfg = ClusterConfig {
        prefix: "TW".into(),
        ack_wait_s: 1.0,
        max_deliveries: 1,
        heartbeat_s: 0.2,
        ..ClusterConfig::default()
    };
    let coord = Coordinator::connect(&server.url(), &cfg).await.unwrap();
    let toml = "# a configuration\n";
    let good = scope_eval::store::config_hash(toml);
    // Item 0 claims another configuration's hash; item 1 is taken by a "worker" that dies.
    coord
        .submit(&[
            item("r", 0, "# tampered\n", &good),
            item("r", 1, toml, &good),
        ])
        .await
        .unwrap();
    let work = coord.link().work_consumer().await.unwrap();
    let mut b = work
        .batch()
        .max_messages(2)
        .expires(Duration::from_secs(3))
        .messages()
        .await
        .unwrap();
    let mut held = Vec::new();
    while let Some(Ok(m)) = b.next().await {
        let it = WorkItem::from_json(&m.payload).unwrap();
        if it.index == 1 {
            held.push(m); // never acked: the lease lapses after 1 s
        } else {
            m.ack_with(async_nats::jetstream::AckKind::Nak(None))
                .await
                .unwrap();
        }
    }
    assert_eq!(held.len(), 1);

    let opts = WorkerOptions {
        url: server.url(),
        cluster: cfg.clone(),
        parallel: 2,
        id: "wt".into(),
        host: "test".into(),
        datasets_dir: None,
        worlds: None,
    };
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let worker = std::thread::spawn(move || {
        run_worker_blocking(opts, async move {
            let _ = stop_rx.await;
        })
    });
    let mut beats = coord.heartbeats().await.unwrap();
    let mut feed = coord.results().await.unwrap();
    let mut got = Vec::new();
    for _ in 0..40 {
        if got.len() == 2 {
            break;
        }
        if let Some(inc) = feed.next(Duration::from_millis(500)).await.unwrap() {
            let rec = inc.record().await.unwrap();
            let h = inc.header.as_ref().unwrap().clone();
            inc.done().await.unwrap();
            got.push((h, rec));
        }
    }
    got.sort_by_key(|(h, _)| h.index);
    assert_eq!(got.len(), 2, "two failed records");
    let why = |i: usize| match &got[i].1.status {
        EpisodeStatus::Failed(w) => w.clone(),
        s => panic!("episode {i} was {s:?}"),
    };
    assert!(
        why(0).contains("refused by worker wt") && why(0).contains(&good),
        "{}",
        why(0)
    );
    assert!(why(1).contains("given up after 1 deliveries"), "{}", why(1));
    assert_eq!(got[1].0.delivery, 2);
    assert_eq!(got[1].1.id, "gen-1/ep-0");
    // The worker announced itself with its counters.
    let beat = tokio::time::timeout(Duration::from_secs(3), beats.next())
        .await
        .unwrap()
        .unwrap();
    let beat = scope_cluster::coordinator::beat_of(&beat).unwrap();
    assert_eq!((beat.worker.as_str(), beat.parallel), ("wt", 2));
    let _ = stop_tx.send(());
    let summary = worker.join().unwrap().unwrap();
    assert_eq!(summary.refused, 2);
    assert_eq!(
        coord.queue_depth().await.unwrap(),
        0,
        "both items left the queue"
    );
}
