//! `scope worker`: pulls work items from the cluster's work consumer, at most `parallel` at once
//! (it asks for one item only when a slot is free, so idle workers get the next item, not a
//! worker whose slots are full), runs each episode in its own actor runtime
//! ([`scope_runtime::scheduler::run_in_system`]: its own iceoryx2 node and arbiters), renews the
//! item's lease while the episode runs, sends its transcript images ahead as the episode names
//! them ([`crate::images`]), and when it ends publishes the record (in the result message, or
//! through the object store when too large) to the results stream (awaiting JetStream's ack),
//! then acks the item. The item's slot takes the next item as soon as the episode ends. A
//! worker that dies at any point leaves the item to be redelivered; the coordinator drops the
//! duplicate a redelivery can make.
//!
//! An item whose configuration does not hash to its hash is refused (recorded failed, naming
//! both hashes). The delivery after `cluster.max_deliveries` does not run the episode: it
//! records it failed, since every worker that took it died or lost its lease.
//!
//! Each delivery ends with a debug event `queue timing` (what `scope bench cluster` reads):
//! `fetch_ms` from the loop taking a free slot, or from the item's publication if later, to the
//! item in hand; `run_ms` the episode with its set-up; `put_ms` the wait, after the episode,
//! for its images sent ahead ([`crate::images`]) and the object-store put of a result too large
//! for a message; `publish_ms` that and the header until the results stream acked it;
//! `ack_ms` the item's ack; `queued_unix_ms` when the server took the item; `payload_bytes`
//! the result's size; `ahead_images` and `ahead_bytes` the images sent ahead and their size.

use crate::images::ImagesAhead;
use crate::link::{Link, LinkError};
use crate::wire::{ItemSource, ResultHeader, WorkItem, WorkerBeat, encode_payload};
use async_nats::jetstream::{AckKind, Message};
use futures_util::StreamExt as _;
use scope_core::config::{ClusterConfig, ScopeConfig};
use scope_runtime::driver::BothProgress;
use scope_runtime::record::{EpisodeRecord, EpisodeStatus};
use scope_runtime::scheduler::{RunControl, RunPlan, run_in_system};
use scope_runtime::spec::{EmbeddedScenes, EpisodeSpec, from_dataset, generated, generated_one};
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};
use tokio::sync::{OnceCell, OwnedSemaphorePermit, Semaphore, watch};
use tracing::Instrument as _;

/// How a worker runs.
#[derive(Clone, Debug)]
pub struct WorkerOptions {
    /// The server (`nats://host:port`).
    pub url: String,
    /// The cluster settings (the token's variable, the prefix, heartbeats).
    pub cluster: ClusterConfig,
    /// Episodes at once (at least 1).
    pub parallel: u32,
    /// The worker's id in heartbeats and results.
    pub id: String,
    /// Its host name.
    pub host: String,
    /// Where datasets named by items are looked up (relative paths below it); `None`: items
    /// of dataset runs are recorded failed, naming the missing setting.
    pub datasets_dir: Option<PathBuf>,
    /// Where dataset episodes get their worlds; `None`: the embedded simulator (the scenes a
    /// dataset written by `scope episodes generate` carries).
    pub worlds: Option<Arc<dyn DatasetWorlds>>,
}

/// A world other than the embedded simulator's for the episodes of dataset runs (the binary's
/// `scope worker --world habitat --scenes HM3D_ROOT`: habitat-sim bridges on this machine).
pub trait DatasetWorlds: Send + Sync + std::fmt::Debug {
    /// The episodes of the dataset at `dir` for `benchmark`, run under `cfg` with seed `seed`,
    /// their worlds from this source.
    ///
    /// # Errors
    /// Why the dataset or its scenes cannot be loaded here (each missing file named).
    fn episodes(
        &self,
        dir: &std::path::Path,
        benchmark: scope_runtime::spec::Benchmark,
        seed: u64,
        cfg: &ScopeConfig,
    ) -> Result<Vec<EpisodeSpec>, String>;
}

/// What a worker did, when it stops.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct WorkerSummary {
    /// Deliveries whose result was published.
    pub finished: u64,
    /// Deliveries refused or given up (recorded failed without running).
    pub refused: u64,
}

/// A run's episodes as this worker built them (once per run and configuration).
struct RunBundle {
    cfg: Arc<ScopeConfig>,
    specs: Vec<EpisodeSpec>,
}

/// A run's bundle, built by the first item of the run that needs it (or why it cannot be).
type BundleCell = Arc<OnceCell<Result<Arc<RunBundle>, String>>>;

#[derive(Default)]
struct State {
    runs: Mutex<HashMap<String, BundleCell>>,
    endpoints: crate::endpoints::Endpoints,
    running: AtomicU32,
    finished: AtomicU64,
    refused: AtomicU64,
    counter: AtomicU64,
}

/// Runs a worker in an actix System of its own over a multi-thread tokio runtime (one worker
/// thread per core) until `stop` resolves, then as [`run_worker`].
///
/// # Errors
/// [`LinkError`] as [`run_worker`]; [`LinkError::Connect`] naming the runtime when it cannot
/// be built.
pub fn run_worker_blocking(
    opts: WorkerOptions,
    stop: impl std::future::Future<Output = ()> + 'static,
) -> Result<WorkerSummary, LinkError> {
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(cores.max(2))
        .enable_all()
        .build()
        .map_err(|e| LinkError::Connect {
            url: opts.url.clone(),
            message: format!("cannot start the async runtime: {e}"),
        })?;
    let system = actix::System::with_tokio_rt(move || rt);
    system.block_on(async move {
        let (tx, rx) = watch::channel(false);
        actix::spawn(async move {
            stop.await;
            tracing::info!("stopping: finishing the running episodes");
            let _ = tx.send(true);
        });
        run_worker(opts, rx).await
    })
}

/// Runs a worker until `stop` turns true, then lets the running episodes finish and publish.
/// Must be called inside an actix System over a multi-thread tokio runtime.
///
/// # Errors
/// [`LinkError`] when the server cannot be reached or the cluster's streams cannot be made;
/// once running, lost connections are retried and failures of single items are recorded.
pub async fn run_worker(
    opts: WorkerOptions,
    mut stop: watch::Receiver<bool>,
) -> Result<WorkerSummary, LinkError> {
    let link = Link::connect(&opts.url, &opts.cluster).await?;
    let consumer = link.work_consumer().await?;
    let state = Arc::new(State::default());
    let slots = Arc::new(Semaphore::new(opts.parallel.max(1) as usize));
    let started = Instant::now();
    let beat = {
        let (link, state, opts) = (link.clone(), state.clone(), opts.clone());
        tokio::spawn(async move {
            let mut tick =
                tokio::time::interval(Duration::from_secs_f64(link.cfg.heartbeat_s.max(0.1)));
            loop {
                tokio::select! {
                    _ = tick.tick() => {}
                    () = state.endpoints.report_now.notified() => {}
                }
                let b = WorkerBeat {
                    worker: opts.id.clone(),
                    host: opts.host.clone(),
                    parallel: opts.parallel.max(1),
                    running: state.running.load(Ordering::Relaxed),
                    finished: state.finished.load(Ordering::Relaxed),
                    refused: state.refused.load(Ordering::Relaxed),
                    uptime_s: started.elapsed().as_secs_f64(),
                    endpoints: {
                        state.endpoints.lapse();
                        state.endpoints.report()
                    },
                };
                let subject = link.names.heartbeat(&opts.id);
                if let Err(e) = link.client.publish(subject, b.to_json().into()).await {
                    tracing::debug!(error = %e, "heartbeat not sent");
                }
            }
        })
    };
    // The coordinator's grants of VLM limits (crate::shares).
    let mut grants = link
        .client
        .subscribe(link.names.grants(&opts.id))
        .await
        .map_err(|e| LinkError::js("subscribe to VLM share grants", e))?;
    let grant_task = {
        let state = state.clone();
        tokio::spawn(async move {
            while let Some(m) = grants.next().await {
                match serde_json::from_slice::<crate::shares::Grants>(&m.payload) {
                    Ok(g) => state.endpoints.apply(&g),
                    Err(e) => tracing::debug!(error = %e, "unreadable grant skipped"),
                }
            }
        })
    };
    tracing::info!(worker = %opts.id, parallel = opts.parallel, "worker started");
    let mut tasks = tokio::task::JoinSet::new();
    loop {
        let permit = tokio::select! {
            biased;
            _ = stop.wait_for(|s| *s) => break,
            p = slots.clone().acquire_owned() => match p {
                Ok(p) => p,
                Err(_) => break,
            },
        };
        let slot_free = SystemTime::now();
        let next = async {
            let mut batch = consumer
                .batch()
                .max_messages(1)
                .expires(Duration::from_secs(2))
                .messages()
                .await
                .map_err(|e| e.to_string())?;
            match batch.next().await {
                Some(Ok(m)) => Ok(Some(m)),
                Some(Err(e)) => Err(e.to_string()),
                None => Ok(None),
            }
        };
        let msg = tokio::select! {
            biased;
            _ = stop.wait_for(|s| *s) => break,
            m = next => m,
        };
        match msg {
            Ok(Some(m)) => {
                let fetched = Fetched::of(slot_free, &m);
                let (link, state, opts) = (link.clone(), state.clone(), opts.clone());
                tasks.spawn_local(async move {
                    let slot = SlotHeld::take(permit, &state);
                    handle(&link, &state, &opts, Arc::new(m), fetched, slot).await;
                });
            }
            Ok(None) => {}
            Err(e) => {
                tracing::warn!(error = %e, "cannot fetch work; retrying");
                tokio::time::sleep(Duration::from_millis(500)).await;
            }
        }
        while tasks.try_join_next().is_some() {}
    }
    tracing::info!(
        running = tasks.len(),
        "worker stopping: finishing the running episodes"
    );
    while tasks.join_next().await.is_some() {}
    // Acks are sent without waiting for the server: let them out before leaving.
    if let Err(e) = link.client.flush().await {
        tracing::debug!(error = %e, "acks not flushed");
    }
    beat.abort();
    grant_task.abort();
    Ok(WorkerSummary {
        finished: state.finished.load(Ordering::Relaxed),
        refused: state.refused.load(Ordering::Relaxed),
    })
}

/// A worker slot held by one delivery, counted as running, until its episode ends: the
/// result's publication then goes on beside the slot's next item.
struct SlotHeld {
    _permit: OwnedSemaphorePermit,
    state: Arc<State>,
}

impl SlotHeld {
    fn take(permit: OwnedSemaphorePermit, state: &Arc<State>) -> Self {
        state.running.fetch_add(1, Ordering::Relaxed);
        Self {
            _permit: permit,
            state: state.clone(),
        }
    }
}

impl Drop for SlotHeld {
    fn drop(&mut self) {
        self.state.running.fetch_sub(1, Ordering::Relaxed);
    }
}

/// One delivery of one item, to its published result (or a nak when it cannot be published).
/// The slot is let go when the episode ends, before the result is published.
async fn handle(
    link: &Link,
    state: &Arc<State>,
    opts: &WorkerOptions,
    msg: Arc<Message>,
    fetched: Fetched,
    slot: SlotHeld,
) {
    let delivery = msg.info().map_or(1, |i| i.delivered.max(1) as u32);
    let item = match WorkItem::from_json(&msg.payload) {
        Ok(i) => i,
        Err(e) => {
            // Nothing names the episode: it cannot be recorded; take it off the queue.
            tracing::error!(error = %e, subject = %msg.subject, "unreadable work item dropped");
            let _ = msg.ack_with(AckKind::Term).await;
            return;
        }
    };
    let span = tracing::info_span!("work_item", run = %item.run_id, episode = item.index, delivery);
    if let Some(tp) = &item.traceparent
        && !crate::trace::adopt(&span, tp)
    {
        tracing::debug!(traceparent = %tp, "malformed traceparent ignored");
    }
    handle_item(link, state, opts, &msg, item, delivery, fetched, slot)
        .instrument(span)
        .await;
}

#[allow(clippy::too_many_arguments)]
async fn handle_item(
    link: &Link,
    state: &Arc<State>,
    opts: &WorkerOptions,
    msg: &Arc<Message>,
    item: WorkItem,
    delivery: u32,
    fetched: Fetched,
    slot: SlotHeld,
) {
    let max = link.cfg.max_deliveries;
    let t_run = Instant::now();
    let (record, vlm_failure, refused, ahead) = if let Err(e) = item.verify() {
        tracing::warn!(error = %e, "work item refused");
        (
            failed(&item, format!("refused by worker {}: {e}", opts.id)),
            None,
            true,
            None,
        )
    } else if delivery > max {
        let why = format!(
            "given up after {max} deliveries: each worker that took this episode died or lost its \
             lease (cluster.ack_wait_s = {} s) before publishing a result",
            link.cfg.ack_wait_s
        );
        (failed(&item, why), None, true, None)
    } else {
        // Renew the lease while the episode runs.
        let every = Duration::from_secs_f64((link.cfg.ack_wait_s / 3.0).max(0.2));
        let renew = {
            let msg = msg.clone();
            tokio::spawn(async move {
                let mut tick = tokio::time::interval(every);
                tick.tick().await;
                loop {
                    tick.tick().await;
                    if let Err(e) = msg.ack_with(AckKind::Progress).await {
                        tracing::debug!(error = %e, "lease not renewed");
                    }
                }
            })
        };
        tracing::info!(worker = %opts.id, "episode started");
        let ahead = ImagesAhead::new(link, &item.run_id);
        let r = run_item(link, state, opts, &item, ahead.clone()).await;
        renew.abort();
        match r {
            Ok((rec, vlm)) => (rec, vlm, false, ahead),
            Err(why) => (failed(&item, why), None, false, ahead),
        }
    };
    let run_ms = ms(t_run.elapsed());
    drop(slot);
    let t_publish = Instant::now();
    // The images the stream stored while the episode ran stay out of the result.
    let mut record = record;
    let kept_bytes = |r: &EpisodeRecord| r.images.iter().map(|i| i.len()).sum::<usize>();
    let before = kept_bytes(&record);
    let went_ahead = match &ahead {
        Some(a) => a.settle_into(&mut record.images).await,
        None => Vec::new(),
    };
    let (ahead_images, ahead_bytes) = (went_ahead.len(), before - kept_bytes(&record));
    let settle = t_publish.elapsed();
    match publish(
        link,
        opts,
        &item,
        delivery,
        &record,
        vlm_failure,
        went_ahead,
    )
    .await
    {
        Ok((payload_bytes, put)) => {
            let put = put + settle;
            let publish_ms = ms(t_publish.elapsed());
            let t_ack = Instant::now();
            // Not awaited: the result is published, and a lost ack only brings the item again,
            // whose result is then a duplicate the coordinator drops.
            if let Err(e) = msg.ack().await {
                tracing::warn!(error = %e, "item not acked after its result was published");
            }
            tracing::debug!(
                worker = %opts.id,
                run = %item.run_id,
                episode = item.index,
                delivery,
                queued_unix_ms = fetched.queued_unix_ms,
                fetch_ms = fetched.fetch_ms,
                run_ms,
                put_ms = ms(put),
                publish_ms,
                ack_ms = ms(t_ack.elapsed()),
                payload_bytes,
                ahead_images,
                ahead_bytes,
                "queue timing"
            );
            if refused {
                state.refused.fetch_add(1, Ordering::Relaxed);
            } else {
                state.finished.fetch_add(1, Ordering::Relaxed);
            }
        }
        Err(e) => {
            tracing::error!(error = %e, "cannot publish the result; the item goes back to the queue");
            let _ = msg
                .ack_with(AckKind::Nak(Some(Duration::from_secs(1))))
                .await;
        }
    }
}

/// Publishes a delivery's record: in the result message itself when it fits in the server's
/// message limit, else the payload to the object store and then the header. Returns the
/// payload's size and how long its object-store put took (zero when inline).
async fn publish(
    link: &Link,
    opts: &WorkerOptions,
    item: &WorkItem,
    delivery: u32,
    record: &EpisodeRecord,
    vlm_failure: Option<String>,
    ahead: Vec<String>,
) -> Result<(usize, Duration), LinkError> {
    let payload = encode_payload(record);
    let payload_bytes = payload.len();
    let mut header = ResultHeader {
        run_id: item.run_id.clone(),
        index: item.index,
        config_hash: item.config_hash.clone(),
        worker: opts.id.clone(),
        delivery,
        object: None,
        vlm_failure,
        ahead,
    };
    let subject = link.names.result_subject(&item.run_id);
    // Room for the header and NATS's own framing.
    let json = String::from_utf8(header.to_json()).unwrap_or_default();
    let inline = payload_bytes + json.len() + 16 * 1024 <= link.client.server_info().max_payload;
    let t_put = Instant::now();
    let ack = if inline {
        let mut headers = async_nats::HeaderMap::new();
        headers.insert(crate::wire::RESULT_HEADER, json.as_str());
        link.js
            .publish_with_headers(subject, headers, payload.into())
            .await
    } else {
        let objects = link.objects().await?;
        let name = format!(
            "{}.{}.{}.{}",
            crate::link::run_token(&item.run_id),
            item.index,
            crate::link::run_token(&opts.id),
            delivery
        );
        let mut reader: &[u8] = &payload;
        objects
            .put(name.as_str(), &mut reader)
            .await
            .map_err(|e| LinkError::js(format!("put result object {name}"), e))?;
        header.object = Some(name);
        link.js.publish(subject, header.to_json().into()).await
    };
    let put = if inline {
        Duration::ZERO
    } else {
        t_put.elapsed()
    };
    ack.map_err(|e| LinkError::js("publish a result", e))?
        .await
        .map_err(|e| LinkError::js("the results stream did not take a result", e))?;
    Ok((payload_bytes, put))
}

/// Milliseconds of `d`.
fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// When the server took an item, and how long the worker waited for it once it could take it
/// (the `queue timing` event's `queued_unix_ms` and `fetch_ms`).
#[derive(Clone, Copy, Debug)]
struct Fetched {
    queued_unix_ms: f64,
    fetch_ms: f64,
}

impl Fetched {
    /// The item `m`, in hand now, asked for when a slot was free at `slot_free`: the wait runs
    /// from the later of `slot_free` and the item's publication (an item published while the
    /// worker was already asking is waited for only since then).
    fn of(slot_free: SystemTime, m: &Message) -> Self {
        let unix_ns = |t: SystemTime| {
            t.duration_since(SystemTime::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos() as i128)
        };
        let now = unix_ns(SystemTime::now());
        let free = unix_ns(slot_free);
        let queued = m
            .info()
            .map_or(free, |i| i.published.unix_timestamp_nanos());
        Self {
            queued_unix_ms: queued as f64 / 1e6,
            fetch_ms: (now - free.max(queued)).max(0) as f64 / 1e6,
        }
    }
}

/// A failed record of `item`, not run.
fn failed(item: &WorkItem, reason: String) -> EpisodeRecord {
    EpisodeRecord::empty(
        item.index,
        &item.episode_id,
        &item.scene,
        item.benchmark,
        EpisodeStatus::Failed(reason),
    )
}

/// Runs the item's episode; `Err` names why it could not be set up on this worker.
async fn run_item(
    link: &Link,
    state: &Arc<State>,
    opts: &WorkerOptions,
    item: &WorkItem,
    ahead: Option<Arc<ImagesAhead>>,
) -> Result<(EpisodeRecord, Option<String>), String> {
    let bundle = bundle(state, opts, item).await?;
    let spec = match &item.source {
        // This episode's house alone.
        ItemSource::Generated {
            house: Some(origin),
            ..
        } => {
            let (cfg, origin, benchmark, index) =
                (bundle.cfg.clone(), *origin, item.benchmark, item.index);
            tokio::task::spawn_blocking(move || generated_one(benchmark, origin, index, &cfg))
                .await
                .map_err(|e| format!("episode preparation panicked: {e}"))?
                .map_err(|e| {
                    format!(
                        "worker {}: cannot generate episode {}: {e}",
                        opts.id, item.index
                    )
                })?
        }
        _ => bundle
            .specs
            .iter()
            .find(|s| s.index == item.index)
            .cloned()
            .ok_or_else(|| {
                format!(
                    "worker {}: the run has no episode {} ({} episodes built)",
                    opts.id,
                    item.index,
                    bundle.specs.len()
                )
            })?,
    };
    if spec.id != item.episode_id {
        return Err(format!(
            "worker {}: episode {} is `{}` here, `{}` for the coordinator (different data?)",
            opts.id, item.index, spec.id, item.episode_id
        ));
    }
    let gateway = state.endpoints.gateway(&bundle.cfg)?;
    let n = state.counter.fetch_add(1, Ordering::Relaxed);
    let plan = RunPlan {
        cfg: bundle.cfg.clone(),
        seed: item.seed,
        prefix: format!("scopew_{}_{n}", std::process::id()),
    };
    let control = RunControl::new();
    let outcome = run_in_system(
        vec![spec],
        &plan,
        gateway,
        // The live maps go to the coordinator's dashboard (at most every
        // cluster.live_map_interval_s).
        {
            let live = crate::remote_live::RemoteLive::sink(
                link,
                &item.run_id,
                &opts.id,
                bundle.cfg.daemon.map_px_per_cell,
            );
            // Its transcript images go ahead of the result as the episode names them.
            match ahead {
                Some(a) => Arc::new(BothProgress(live, a)),
                None => live,
            }
        },
        &mut |_| Ok(()),
        &control,
    )
    .await
    .map_err(|e| format!("worker {}: {e}", opts.id))?;
    let record = outcome
        .episodes
        .into_iter()
        .next()
        .ok_or_else(|| format!("worker {}: the episode ended without a record", opts.id))?;
    Ok((record, outcome.vlm_failure))
}

/// The run's episodes, built once per (run, configuration hash) on this worker.
async fn bundle(
    state: &Arc<State>,
    opts: &WorkerOptions,
    item: &WorkItem,
) -> Result<Arc<RunBundle>, String> {
    let key = format!("{}:{}", item.run_id, item.config_hash);
    let cell = state
        .runs
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .entry(key)
        .or_default()
        .clone();
    let item = item.clone();
    let datasets = opts.datasets_dir.clone();
    let worlds = opts.worlds.clone();
    let id = opts.id.clone();
    cell.get_or_init(|| async move {
        let cfg: ScopeConfig = toml::from_str(&item.config_toml)
            .map_err(|e| format!("worker {id}: the run's configuration cannot be read: {e}"))?;
        cfg.validate()
            .map_err(|e| format!("worker {id}: the run's configuration is invalid: {e}"))?;
        let cfg = Arc::new(cfg);
        let c = cfg.clone();
        let specs = tokio::task::spawn_blocking(move || match &item.source {
            // Each item generates its own house (run_item).
            ItemSource::Generated { house: Some(_), .. } => Ok(Vec::new()),
            ItemSource::Generated {
                episodes,
                house: None,
            } => generated(item.benchmark, *episodes as usize, item.seed, &c)
                .map_err(|e| format!("cannot generate the episodes: {e}")),
            ItemSource::Dataset { path } => {
                let Some(root) = datasets else {
                    return Err(format!(
                        "the run reads the dataset `{}`, and this worker has no datasets \
                         directory (scope worker --datasets DIR)",
                        path.display()
                    ));
                };
                // The coordinator checked it at submission; a worker does not trust the network.
                let plain = path
                    .components()
                    .all(|c| matches!(c, std::path::Component::Normal(_)));
                if !plain || path.as_os_str().is_empty() {
                    return Err(format!(
                        "the dataset path `{}` is not a relative path of plain components",
                        path.display()
                    ));
                }
                let dir = root.join(path);
                match &worlds {
                    Some(w) => w.episodes(&dir, item.benchmark, item.seed, &c),
                    None => {
                        from_dataset(&dir, item.benchmark, &c, &mut EmbeddedScenes::new(&dir, &c))
                            .map_err(|e| e.to_string())
                    }
                }
            }
        })
        .await
        .map_err(|e| format!("episode preparation panicked: {e}"))?
        .map_err(|e| format!("worker {id}: {e}"))?;
        Ok(Arc::new(RunBundle { cfg, specs }))
    })
    .await
    .clone()
}
