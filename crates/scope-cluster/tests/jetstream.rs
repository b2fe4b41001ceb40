//! The cluster's JetStream calls against a real nats-server (Debian's 2.9.10 in CI): queueing
//! with de-duplication, leases and redelivery, results through the object store, purging,
//! transcript images sent ahead of their results.

use futures_util::StreamExt as _;
use scope_cluster::coordinator::Coordinator;
use scope_cluster::local::LocalServer;
use scope_cluster::wire::{ItemSource, ResultHeader, WorkItem, encode_payload};
use scope_core::config::ClusterConfig;
use scope_runtime::record::{EpisodeRecord, EpisodeStatus};
use scope_runtime::spec::Benchmark;
use scope_vlm::encode::EncodedImage;
use std::sync::Arc;
use std::time::Duration;

fn item(run: &str, index: u32) -> WorkItem {
    let toml = format!("# run {run}\n");
    WorkItem {
        run_id: run.into(),
        index,
        episode_id: format!("gen-{index}/ep-0"),
        scene: format!("gen-{index}"),
        benchmark: Benchmark::Goat,
        seed: 0,
        source: ItemSource::Generated {
            episodes: 8,
            house: None,
        },
        config_hash: scope_eval::store::config_hash(&toml),
        traceparent: None,
        config_toml: toml,
    }
}

fn cfg(prefix: &str) -> ClusterConfig {
    ClusterConfig {
        prefix: prefix.into(),
        ack_wait_s: 1.0,
        ..ClusterConfig::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn queue_lease_redelivery_results_and_purge_on_a_real_server() {
    let dir = tempfile::tempdir().unwrap();
    let server = LocalServer::start(dir.path(), None).unwrap();
    let c = cfg("T1");
    let coord = Coordinator::connect(&server.url(), &c).await.unwrap();

    // Queue three items; queueing them again adds nothing.
    let items: Vec<WorkItem> = (0..3).map(|i| item("run-a", i)).collect();
    let s = coord.submit(&items).await.unwrap();
    assert_eq!((s.queued, s.already), (3, 0));
    let s = coord.submit(&items).await.unwrap();
    assert_eq!((s.queued, s.already), (0, 3));
    assert_eq!(coord.queue_depth().await.unwrap(), 3);

    // A worker takes one and lets its lease lapse: it comes back as the second delivery.
    let work = coord.link().work_consumer().await.unwrap();
    let take = || async {
        let mut b = work
            .batch()
            .max_messages(1)
            .expires(Duration::from_secs(3))
            .messages()
            .await
            .unwrap();
        b.next().await.unwrap().unwrap()
    };
    let first = take().await;
    let it = WorkItem::from_json(&first.payload).unwrap();
    assert_eq!(first.info().unwrap().delivered, 1);
    // While it is out, queueing it again is refused as already there.
    let s = coord.submit(std::slice::from_ref(&it)).await.unwrap();
    assert_eq!((s.queued, s.already), (0, 1));
    tokio::time::sleep(Duration::from_millis(1600)).await;
    let mut seen = Vec::new();
    let again = loop {
        let m = take().await;
        let i = WorkItem::from_json(&m.payload).unwrap();
        if i.index == it.index {
            break m;
        }
        seen.push(m);
    };
    assert_eq!(again.info().unwrap().delivered, 2);
    // Progress acks keep a lease: held for 2.5 ack waits, it is not redelivered.
    for _ in 0..5 {
        tokio::time::sleep(Duration::from_millis(500)).await;
        again
            .ack_with(async_nats::jetstream::AckKind::Progress)
            .await
            .unwrap();
    }
    again.double_ack().await.unwrap();
    for m in &seen {
        m.double_ack().await.unwrap();
    }

    // A result bigger than a NATS message (the default max payload is 1 MB) goes through the
    // object store and comes back whole.
    let big: Vec<u8> = (0..3_000_000u32).map(|i| (i % 251) as u8).collect();
    let rec = EpisodeRecord {
        index: 1,
        id: "gen-1/ep-0".into(),
        scene: "gen-1".into(),
        benchmark: Benchmark::Goat,
        status: EpisodeStatus::Finished,
        subtasks: Vec::new(),
        steps: 3,
        wall_s: 0.5,
        map_bytes: 0,
        exchanges: Vec::new(),
        views: Vec::new(),
        images: vec![Arc::new(EncodedImage::from_file("image/jpeg", big))],
    };
    let objects = coord.link().objects().await.unwrap();
    let payload = encode_payload(&rec);
    let mut reader: &[u8] = &payload;
    objects.put("run-a.1.w.1", &mut reader).await.unwrap();
    let header = ResultHeader {
        run_id: "run-a".into(),
        index: 1,
        config_hash: it.config_hash.clone(),
        worker: "w".into(),
        delivery: 1,
        object: Some("run-a.1.w.1".into()),
        vlm_failure: None,
        ahead: Vec::new(),
    };
    coord
        .link()
        .js
        .publish(
            coord.link().names.result_subject("run-a"),
            header.to_json().into(),
        )
        .await
        .unwrap()
        .await
        .unwrap();
    let mut feed = coord.results().await.unwrap();
    let got = feed.next(Duration::from_secs(3)).await.unwrap().unwrap();
    assert_eq!(got.header.as_ref().unwrap(), &header);
    let back = got.record().await.unwrap();
    assert_eq!(back.images[0].hash(), rec.images[0].hash());
    got.done().await.unwrap();
    let gone = objects
        .info("run-a.1.w.1")
        .await
        .map_or(true, |i| i.deleted);
    assert!(gone, "object removed");
    assert!(
        feed.next(Duration::from_millis(300))
            .await
            .unwrap()
            .is_none(),
        "acked"
    );

    // Purging a run removes its queued items and no other run's.
    let before = coord.queue_depth().await.unwrap();
    coord
        .submit(&[item("run-b", 0), item("run-b", 1), item("run-c", 0)])
        .await
        .unwrap();
    assert_eq!(coord.purge_run("run-b").await.unwrap(), 2);
    assert_eq!(coord.queue_depth().await.unwrap(), before + 1);
    assert_eq!(coord.purge_run("run-c").await.unwrap(), 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_token_server_refuses_clients_without_it_and_the_error_does_not_show_it() {
    let dir = tempfile::tempdir().unwrap();
    let secret = "s3cret-token-5501";
    let server = LocalServer::start(dir.path(), Some(secret)).unwrap();
    let mut c = cfg("T2");
    c.token_env = "SCOPE_TEST_NATS_TOKEN_T2".into();
    // Not set: refused, and the message names the URL, never a token.
    let e = Coordinator::connect(&server.url(), &c)
        .await
        .unwrap_err()
        .to_string();
    assert!(e.contains(&server.url()), "{e}");
    // SAFETY: this test alone reads this variable.
    unsafe { std::env::set_var(&c.token_env, secret) };
    Coordinator::connect(&server.url(), &c).await.unwrap();
    unsafe { std::env::set_var(&c.token_env, "wrong-token") };
    let e = Coordinator::connect(&server.url(), &c)
        .await
        .unwrap_err()
        .to_string();
    assert!(!e.contains("wrong-token") && !e.contains(secret), "{e}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn images_sent_ahead_are_stored_once_fed_to_the_coordinator_and_found_by_hash() {
    use scope_cluster::images::{ImageFeed, ImagesAhead, fetch_image};
    use scope_runtime::driver::{Progress as _, ProgressEvent};
    let dir = tempfile::tempdir().unwrap();
    let server = LocalServer::start(dir.path(), None).unwrap();
    let coord = Coordinator::connect(&server.url(), &cfg("T3"))
        .await
        .unwrap();
    let link = coord.link();
    let run = "run.with.dots";
    let a = Arc::new(EncodedImage::from_file("image/jpeg", vec![7; 5000]));
    let b = Arc::new(EncodedImage::from_file("image/png", vec![8; 300]));
    let ahead = ImagesAhead::new(link, run).expect("inside a runtime");
    for img in [&a, &b, &a] {
        ahead.event(ProgressEvent::Image {
            index: 0,
            image: img.clone(),
        });
    }
    let mut images = vec![a.clone(), b.clone()];
    let stored = ahead.settle_into(&mut images).await;
    assert_eq!(stored.len(), 2, "each image once: {stored:?}");
    assert!(stored.contains(&a.hash()) && stored.contains(&b.hash()));
    assert!(images.is_empty(), "the stored images leave the result");
    // Found by hash (what a result's commit does for an image not yet written).
    let got = fetch_image(link, run, &a.hash()).await.unwrap().unwrap();
    assert_eq!(*got, *a);
    assert_eq!(got.data, a.data);
    assert!(
        fetch_image(link, run, &"0".repeat(64))
            .await
            .unwrap()
            .is_none()
    );
    assert!(
        fetch_image(link, "another-run", &a.hash())
            .await
            .unwrap()
            .is_none()
    );
    // The coordinator's feed hands both over with their run; acked, they do not come again.
    let mut feed = ImageFeed::new(link).await.unwrap();
    let mut seen = Vec::new();
    while seen.len() < 2 {
        let batch = feed.next_batch(Duration::from_secs(5), 16).await.unwrap();
        assert!(
            !batch.is_empty(),
            "the feed brought {} of 2 images",
            seen.len()
        );
        for i in batch {
            assert_eq!(i.run, run);
            seen.push(i.image.as_ref().unwrap().hash());
            i.done().await;
        }
    }
    seen.sort();
    let mut want = vec![a.hash(), b.hash()];
    want.sort();
    assert_eq!(seen, want);
    let again = feed
        .next_batch(Duration::from_millis(500), 16)
        .await
        .unwrap();
    assert!(again.is_empty(), "acked images came again");
}
