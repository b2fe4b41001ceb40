//! The daemon as a cluster coordinator (`scope serve --cluster URL`): a run's pending episodes
//! become work items on the cluster's queue instead of running here, and one task commits the
//! results workers publish. A result is committed in one store transaction and acked only
//! after it; a result for an episode the store already has (a redelivery after a worker died,
//! or a result committed just before the coordinator died) is dropped, as is one for another
//! configuration of the run (its hash differs) or for a cancelled run. So each episode is in
//! the store exactly once, whichever process dies when.
//!
//! The run's own task ([`execute`]) waits until every planned episode is in the store, then
//! computes the metrics as for a local run. A cancel purges the run's queued items; a drain
//! (shutdown) leaves them queued, and the restarted daemon's resume queues only what is
//! missing (the queue refuses an item it still holds).

use crate::engine::{SharedStore, lock_store};
use crate::hub::Hub;
use scope_cluster::coordinator::{Coordinator, Incoming};
use scope_cluster::images::{AheadImage, ImageFeed, fetch_image};
use scope_cluster::{ItemSource, WorkItem};
use scope_eval::store::{RunRow, RunStatus, StoreError};
use scope_runtime::record::EpisodeRecord;
use scope_runtime::scheduler::{RunControl, StopLevel};
use scope_runtime::spec::EpisodeSpec;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::mpsc;
use tracing::Instrument as _;

/// What the result task tells a run's task.
#[derive(Debug)]
pub(crate) enum RunEvent {
    /// An episode of the run was committed.
    Recorded(u32),
    /// A worker reported that the run's VLM calls failed beyond what `[eval]` allows.
    VlmFailure(String),
}

/// The coordinator's state shared by the engine and the result task.
#[derive(Debug)]
pub(crate) struct ClusterSide {
    coord: Coordinator,
    waiters: Mutex<HashMap<String, mpsc::UnboundedSender<RunEvent>>>,
}

/// How a cluster run ended.
#[derive(Debug)]
pub(crate) enum ClusterEnd {
    /// Every planned episode is in the store.
    Done,
    /// Stopped by a cancel (its queued items were purged) or a drain (they stay queued).
    Stopped,
    /// It failed: why.
    Failed(String),
}

impl ClusterSide {
    /// The side over a connected coordinator.
    pub(crate) fn new(coord: Coordinator) -> Arc<Self> {
        Arc::new(Self {
            coord,
            waiters: Mutex::new(HashMap::new()),
        })
    }

    fn waiters(
        &self,
    ) -> std::sync::MutexGuard<'_, HashMap<String, mpsc::UnboundedSender<RunEvent>>> {
        self.waiters.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn notify(&self, run: &str, ev: RunEvent) {
        if let Some(tx) = self.waiters().get(run) {
            let _ = tx.send(ev);
        }
    }
}

/// Queues the run's `pending` episodes and waits until the store has every one of them, or
/// the run is stopped, or a worker reports that its VLM calls failed.
pub(crate) async fn execute(
    side: &Arc<ClusterSide>,
    store: &SharedStore,
    row: &RunRow,
    dataset: Option<PathBuf>,
    episodes_planned: u32,
    pending: &[EpisodeSpec],
    control: &RunControl,
) -> ClusterEnd {
    let run = row.run_id.clone();
    let (tx, mut rx) = mpsc::unbounded_channel();
    side.waiters().insert(run.clone(), tx);
    // The run's span: workers' spans of its episodes join its trace (scope_cluster::trace).
    let span = tracing::info_span!("cluster_run", run = %run, episodes = pending.len());
    let end = wait_run(
        side,
        store,
        row,
        dataset,
        episodes_planned,
        pending,
        control,
        &mut rx,
        scope_cluster::trace::traceparent(&span),
    )
    .instrument(span)
    .await;
    side.waiters().remove(&run);
    end
}

#[allow(clippy::too_many_arguments)]
async fn wait_run(
    side: &Arc<ClusterSide>,
    store: &SharedStore,
    row: &RunRow,
    dataset: Option<PathBuf>,
    episodes_planned: u32,
    pending: &[EpisodeSpec],
    control: &RunControl,
    rx: &mut mpsc::UnboundedReceiver<RunEvent>,
    traceparent: Option<String>,
) -> ClusterEnd {
    let run = &row.run_id;
    let source = |s: &EpisodeSpec| match &dataset {
        Some(path) => ItemSource::Dataset { path: path.clone() },
        None => ItemSource::Generated {
            episodes: episodes_planned,
            house: s.generated,
        },
    };
    let items: Vec<WorkItem> = pending
        .iter()
        .map(|s| WorkItem {
            run_id: run.clone(),
            index: s.index,
            episode_id: s.id.clone(),
            scene: s.scene.clone(),
            benchmark: row.benchmark,
            seed: row.seed,
            source: source(s),
            config_toml: row.config_toml.clone(),
            config_hash: row.config_hash.clone(),
            traceparent: traceparent.clone(),
        })
        .collect();
    match side.coord.submit(&items).await {
        Ok(s) => tracing::info!(
            run = %run,
            queued = s.queued,
            already = s.already,
            "run queued on the cluster"
        ),
        Err(e) => return ClusterEnd::Failed(format!("cannot queue the run's episodes: {e}")),
    }
    let mut remaining: BTreeSet<u32> = pending.iter().map(|s| s.index).collect();
    let mut tick = tokio::time::interval(Duration::from_secs(2));
    loop {
        if remaining.is_empty() {
            return ClusterEnd::Done;
        }
        tokio::select! {
            ev = rx.recv() => match ev {
                Some(RunEvent::Recorded(i)) => { remaining.remove(&i); }
                Some(RunEvent::VlmFailure(why)) => {
                    purge(side, run).await;
                    return ClusterEnd::Failed(why);
                }
                None => return ClusterEnd::Failed("the coordinator's result task ended".into()),
            },
            level = control.stopped() => {
                if level == StopLevel::Abort {
                    purge(side, run).await;
                }
                return ClusterEnd::Stopped;
            }
            _ = tick.tick() => {
                // Results committed before this task listened (a restarted coordinator).
                let have = lock_store(store).finished_episodes(run);
                if let Ok(have) = have {
                    remaining.retain(|i| !have.contains(i));
                }
            }
        }
    }
}

async fn purge(side: &ClusterSide, run: &str) {
    match side.coord.purge_run(run).await {
        Ok(n) => tracing::info!(run, purged = n, "the run's queued items removed"),
        Err(e) => tracing::warn!(run, error = %e, "cannot purge the run's queued items"),
    }
}

/// Commits results until the process ends: the coordinator's one consumer of the results
/// stream.
pub(crate) async fn commit_results(side: Arc<ClusterSide>, store: SharedStore, hub: Arc<Hub>) {
    actix::spawn(write_images(side.clone(), store.clone(), hub.clone()));
    loop {
        let mut feed = loop {
            match side.coord.results().await {
                Ok(f) => break f,
                Err(e) => {
                    hub.error(None, format!("cluster: cannot consume results: {e}"));
                    tokio::time::sleep(Duration::from_secs(2)).await;
                }
            }
        };
        loop {
            match feed.next(Duration::from_secs(5)).await {
                Ok(Some(inc)) => commit_one(&side, &store, &hub, inc).await,
                Ok(None) => {}
                Err(e) => {
                    // A new feed: results its old pull held come again after the ack wait.
                    tracing::warn!(error = %e, "cluster: cannot fetch results; consuming anew");
                    tokio::time::sleep(Duration::from_secs(1)).await;
                    break;
                }
            }
        }
    }
}

/// Writes the transcript images workers send ahead of their results to the store as they
/// come, a batch per transaction, until the process ends ([`scope_cluster::images`]).
async fn write_images(side: Arc<ClusterSide>, store: SharedStore, hub: Arc<Hub>) {
    loop {
        let mut feed = loop {
            match ImageFeed::new(side.coord.link()).await {
                Ok(f) => break f,
                Err(e) => {
                    hub.error(None, format!("cluster: cannot consume images: {e}"));
                    tokio::time::sleep(Duration::from_secs(2)).await;
                }
            }
        };
        loop {
            let batch = match feed.next_batch(Duration::from_secs(5), 256).await {
                Ok(b) => b,
                Err(e) => {
                    tracing::warn!(error = %e, "cluster: cannot fetch images; consuming anew");
                    tokio::time::sleep(Duration::from_secs(1)).await;
                    break;
                }
            };
            let mut per_run: BTreeMap<String, Vec<AheadImage>> = BTreeMap::new();
            for img in batch {
                if let Err(e) = &img.image {
                    tracing::warn!(error = %e, "cluster: an unreadable image was dropped");
                    img.done().await;
                    continue;
                }
                per_run.entry(img.run.clone()).or_default().push(img);
            }
            for (run, imgs) in per_run {
                let files: Vec<_> = imgs
                    .iter()
                    .filter_map(|i| i.image.as_ref().ok().cloned())
                    .collect();
                let written = lock_store(&store).put_images(&run, &files);
                let taken = match written {
                    Ok(new) => {
                        metrics::counter!("scope_cluster_images_total").increment(new as u64);
                        true
                    }
                    // A run the store does not have: nothing will ever name them.
                    Err(StoreError::UnknownRun { .. }) => true,
                    Err(e) => {
                        tracing::warn!(run, error = %e, "cluster: cannot store images; asking again");
                        false
                    }
                };
                for i in imgs {
                    if taken {
                        i.done().await;
                    } else {
                        i.later(Duration::from_secs(5)).await;
                    }
                }
            }
        }
    }
}

/// Adds to `rec` the images its worker sent ahead (`ahead`) that the store does not have yet
/// ([`write_images`] has not written them), read from the images stream. One the stream does
/// not have either is left out (its transcript shows the placeholder).
async fn complete_images(
    side: &ClusterSide,
    store: &SharedStore,
    run: &str,
    ahead: &[String],
    rec: &mut EpisodeRecord,
) {
    if ahead.is_empty() {
        return;
    }
    let missing = match lock_store(store).missing_images(run, ahead.iter().map(String::as_str)) {
        Ok(m) => m,
        Err(e) => {
            tracing::warn!(run, error = %e, "cluster: cannot look up a result's images");
            return;
        }
    };
    for hash in missing {
        match fetch_image(side.coord.link(), run, &hash).await {
            Ok(Some(img)) => rec.images.push(img),
            Ok(None) => tracing::warn!(
                run,
                episode = rec.index,
                image = %hash,
                "cluster: an image the result names is neither in it, nor stored, nor in the images stream"
            ),
            Err(e) => {
                tracing::warn!(run, episode = rec.index, image = %hash, error = %e, "cluster: cannot read an image sent ahead")
            }
        }
    }
}

/// What became of one result.
#[derive(Debug, PartialEq, Eq)]
enum Commit {
    Recorded,
    Duplicate,
    Dropped(&'static str),
}

async fn commit_one(side: &ClusterSide, store: &SharedStore, hub: &Hub, inc: Incoming) {
    let h = match &inc.header {
        Ok(h) => h.clone(),
        Err(e) => {
            hub.error(
                None,
                format!("cluster: an unreadable result was dropped: {e}"),
            );
            inc.discard().await;
            return;
        }
    };
    let verdict = {
        let s = lock_store(store);
        match s.run(&h.run_id) {
            Err(_) => Some(Commit::Dropped("unknown run")),
            Ok(row) if row.config_hash != h.config_hash => {
                Some(Commit::Dropped("another configuration of the run"))
            }
            Ok(row) if row.status == RunStatus::Cancelled => Some(Commit::Dropped("run cancelled")),
            Ok(_) => match s.finished_episodes(&h.run_id) {
                Ok(done) if done.contains(&h.index) => Some(Commit::Duplicate),
                _ => None,
            },
        }
    };
    let outcome = match verdict {
        Some(v) => v,
        None => {
            let rec = match inc.record().await {
                Ok(r) if r.index == h.index => r,
                Ok(r) => scope_runtime::record::EpisodeRecord {
                    status: scope_runtime::record::EpisodeStatus::Failed(format!(
                        "worker {} sent episode {} under episode {}'s header",
                        h.worker, r.index, h.index
                    )),
                    index: h.index,
                    ..r
                },
                Err(e) => {
                    hub.error(Some(&h.run_id), format!("cluster: {e}; asking again"));
                    inc.later(Duration::from_secs(5)).await;
                    return;
                }
            };
            let mut rec = rec;
            complete_images(side, store, &h.run_id, &h.ahead, &mut rec).await;
            let written = lock_store(store).record_episode(&h.run_id, &rec, &rec.exchanges);
            match written {
                Ok(()) => {
                    hub.remote_episode_recorded(&h.run_id, &rec);
                    hub.worker_recorded(&h.worker);
                    Commit::Recorded
                }
                Err(StoreError::AlreadyRecorded { .. }) => Commit::Duplicate,
                Err(e) => {
                    // Nothing is lost: the result stays in the stream until the store takes it.
                    hub.error(
                        Some(&h.run_id),
                        format!(
                            "cluster: cannot record episode {}: {e}; asking again",
                            h.index
                        ),
                    );
                    inc.later(Duration::from_secs(5)).await;
                    return;
                }
            }
        }
    };
    match &outcome {
        Commit::Recorded => {
            metrics::counter!("scope_cluster_results_total", "outcome" => "recorded").increment(1);
            tracing::info!(run = %h.run_id, episode = h.index, worker = %h.worker, delivery = h.delivery, "cluster result recorded");
        }
        Commit::Duplicate => {
            metrics::counter!("scope_cluster_results_total", "outcome" => "duplicate").increment(1);
            tracing::info!(run = %h.run_id, episode = h.index, worker = %h.worker, delivery = h.delivery, "duplicate cluster result dropped");
        }
        Commit::Dropped(why) => {
            metrics::counter!("scope_cluster_results_total", "outcome" => "dropped").increment(1);
            tracing::info!(run = %h.run_id, episode = h.index, why, "cluster result dropped");
        }
    }
    if let Err(e) = inc.done().await {
        tracing::warn!(error = %e, "cluster: a result's ack was not confirmed (it comes again as a duplicate)");
    }
    if outcome == Commit::Recorded {
        side.notify(&h.run_id, RunEvent::Recorded(h.index));
    }
    if let Some(why) = h.vlm_failure {
        side.notify(&h.run_id, RunEvent::VlmFailure(why));
    }
}
