//! The run manager: a thread with its own actix System over a multi-thread tokio runtime (the
//! episodes' actors run there, never on the HTTP server's threads). It keeps the queue of
//! submitted runs, runs up to `daemon.max_running_runs` of them at once, gives runs with the same
//! `[vlm]` settings one shared gateway (so its concurrency and rate limits hold across runs),
//! records every episode in the store the moment it ends, computes a run's metrics when it
//! finishes, and handles cancel, resume and the graceful drain on shutdown. On start it
//! re-queues the daemon's runs that were queued or running when the previous process stopped.

use crate::cluster::{ClusterEnd, ClusterSide};
use crate::hub::Hub;
use crate::request::DaemonPlan;
use scope_cluster::coordinator::Coordinator;
use scope_core::config::ScopeConfig;
use scope_eval::store::{RunRow, RunStatus, Store};
use scope_runtime::record::EpisodeStatus;
use scope_runtime::scheduler::{RunControl, RunPlan, StopLevel, run_in_system};
use scope_runtime::spec::{EmbeddedScenes, EpisodeSpec, RemoteScenes, from_dataset, generated};
use scope_vlm::Gateway;
use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;
use tokio::sync::{mpsc, oneshot};

/// The store, shared by the engine and the HTTP handlers.
pub type SharedStore = Arc<Mutex<Store>>;

/// Locks the store (a panic elsewhere does not poison it for good).
pub fn lock_store(store: &SharedStore) -> MutexGuard<'_, Store> {
    store.lock().unwrap_or_else(|e| e.into_inner())
}

/// Why a cancel or resume was refused.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ControlError {
    /// No such run.
    #[error("no run {0}")]
    Unknown(String),
    /// The run is not in a state that allows it.
    #[error("run {run} is {status}: {message}")]
    Conflict {
        /// Run id.
        run: String,
        /// Its state.
        status: String,
        /// What is allowed.
        message: String,
    },
    /// The engine is shutting down or gone.
    #[error("the daemon is shutting down")]
    Stopping,
    /// The store failed.
    #[error("{0}")]
    Store(String),
}

enum Command {
    Enqueue(String),
    Cancel(String, oneshot::Sender<Result<(), ControlError>>),
    Resume(String, oneshot::Sender<Result<(), ControlError>>),
    Drain(Duration, oneshot::Sender<()>),
}

/// The handle the HTTP side holds.
#[derive(Clone, Debug)]
pub struct EngineHandle {
    tx: mpsc::UnboundedSender<Command>,
}

impl EngineHandle {
    /// Queues a run already created in the store (status `queued`).
    ///
    /// # Errors
    /// [`ControlError::Stopping`] when the engine is gone.
    pub fn enqueue(&self, run: &str) -> Result<(), ControlError> {
        self.tx
            .send(Command::Enqueue(run.to_owned()))
            .map_err(|_| ControlError::Stopping)
    }

    /// Cancels a queued or running run (running episodes are dropped unrecorded).
    ///
    /// # Errors
    /// [`ControlError`].
    pub async fn cancel(&self, run: &str) -> Result<(), ControlError> {
        let (tx, rx) = oneshot::channel();
        self.tx
            .send(Command::Cancel(run.to_owned(), tx))
            .map_err(|_| ControlError::Stopping)?;
        rx.await.map_err(|_| ControlError::Stopping)?
    }

    /// Re-queues a cancelled or failed run; finished episodes are not redone.
    ///
    /// # Errors
    /// [`ControlError`].
    pub async fn resume(&self, run: &str) -> Result<(), ControlError> {
        let (tx, rx) = oneshot::channel();
        self.tx
            .send(Command::Resume(run.to_owned(), tx))
            .map_err(|_| ControlError::Stopping)?;
        rx.await.map_err(|_| ControlError::Stopping)?
    }

    /// Stops starting runs, lets running episodes finish and be recorded for up to `timeout`,
    /// drops the rest (they are redone on restart) and returns when the engine is idle.
    pub async fn drain(&self, timeout: Duration) {
        let (tx, rx) = oneshot::channel();
        if self.tx.send(Command::Drain(timeout, tx)).is_ok() {
            let _ = rx.await;
        }
    }
}

struct Shared {
    store: SharedStore,
    hub: Arc<Hub>,
    gateways: Mutex<BTreeMap<String, Arc<Gateway>>>,
    counter: std::sync::atomic::AtomicU64,
    shutting_down: std::sync::atomic::AtomicBool,
    /// `daemon.drain_timeout_s`: how long in-flight episodes may take when the daemon stops.
    drain_timeout: Duration,
    /// Set when the daemon coordinates a cluster (`scope serve --cluster`): runs go to workers.
    cluster: Option<Arc<ClusterSide>>,
}

/// Where the daemon's episodes run when it coordinates a cluster: the NATS server and the
/// `[cluster]` settings.
#[derive(Clone, Debug)]
pub struct ClusterPlan {
    /// The server (`nats://host:port`).
    pub url: String,
    /// The settings.
    pub cfg: scope_core::config::ClusterConfig,
}

/// Starts the engine thread and re-queues the daemon's unfinished runs from the store. With a
/// `cluster`, it first connects to its server (and fails when it cannot) and commits the
/// results its workers publish.
///
/// # Errors
/// A message when the thread, the runtime, the store read or the cluster connection fails.
pub fn start(
    store: SharedStore,
    hub: Arc<Hub>,
    max_running: usize,
    drain_timeout: Duration,
    cluster: Option<ClusterPlan>,
) -> Result<(EngineHandle, std::thread::JoinHandle<()>), String> {
    // Daemons killed with SIGKILL leave their iceoryx2 files behind (each has its own prefix).
    if let Err(e) = scope_runtime::transport::remove_dead_process_files("scoped_") {
        tracing::warn!(error = %e, "cannot remove the shared-memory files of dead daemons");
    }
    let (tx, rx) = mpsc::unbounded_channel();
    let pending = {
        let s = lock_store(&store);
        let mut runs = s.list_runs().map_err(|e| e.to_string())?;
        runs.sort_by_key(|r| (r.status != RunStatus::Running, r.created_at_unix_s));
        runs.into_iter()
            .filter(|r| matches!(r.status, RunStatus::Running | RunStatus::Queued))
            .filter(|r| {
                serde_json::from_str::<DaemonPlan>(&r.plan).is_ok_and(|p| p.source == "daemon")
            })
            .map(|r| r.run_id)
            .collect::<Vec<_>>()
    };
    for r in &pending {
        tracing::info!(run = %r, "re-queueing a run the previous daemon did not finish");
        let _ = tx.send(Command::Enqueue(r.clone()));
    }
    let shared = Shared {
        store,
        hub,
        gateways: Mutex::new(BTreeMap::new()),
        counter: std::sync::atomic::AtomicU64::new(0),
        shutting_down: std::sync::atomic::AtomicBool::new(false),
        drain_timeout,
        cluster: None,
    };
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(cores.max(2))
        .enable_all()
        .build()
        .map_err(|e| e.to_string())?;
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), String>>();
    let join = std::thread::Builder::new()
        .name("scope-engine".into())
        .spawn(move || {
            let system = actix::System::with_tokio_rt(move || rt);
            system.block_on(async move {
                let mut shared = shared;
                if let Some(plan) = cluster {
                    match Coordinator::connect(&plan.url, &plan.cfg).await {
                        Ok(c) => {
                            tracing::info!(url = %plan.url, "coordinating the cluster");
                            actix::spawn(scope_cluster::coordinator::share_limits(c.clone()));
                            // The workers' table, fed by their heartbeats (GET /api/workers).
                            let beat = Duration::try_from_secs_f64(plan.cfg.heartbeat_s)
                                .unwrap_or(Duration::from_secs(2));
                            shared.hub.watch_workers(beat);
                            actix::spawn(crate::hub::workers::follow_heartbeats(
                                c.clone(),
                                shared.hub.clone(),
                                beat,
                            ));
                            // The live maps of the episodes the workers run (the dashboard's).
                            actix::spawn(crate::hub::remote::follow_live_maps(
                                c.clone(),
                                shared.hub.clone(),
                            ));
                            shared.cluster = Some(ClusterSide::new(c));
                        }
                        Err(e) => {
                            let _ = ready_tx.send(Err(e.to_string()));
                            return;
                        }
                    }
                }
                let shared = Arc::new(shared);
                let _ = ready_tx.send(Ok(()));
                if let Some(side) = &shared.cluster {
                    actix::spawn(crate::cluster::commit_results(
                        side.clone(),
                        shared.store.clone(),
                        shared.hub.clone(),
                    ));
                }
                engine_loop(shared, rx, max_running.max(1)).await;
            });
        })
        .map_err(|e| e.to_string())?;
    match ready_rx.recv() {
        Ok(Ok(())) => Ok((EngineHandle { tx }, join)),
        Ok(Err(e)) => {
            let _ = join.join();
            Err(e)
        }
        Err(_) => {
            let _ = join.join();
            Err("the engine thread ended while starting".into())
        }
    }
}

async fn engine_loop(
    shared: Arc<Shared>,
    mut rx: mpsc::UnboundedReceiver<Command>,
    max_running: usize,
) {
    let mut queue: VecDeque<String> = VecDeque::new();
    let mut running: BTreeMap<String, RunControl> = BTreeMap::new();
    let (done_tx, mut done_rx) = mpsc::unbounded_channel::<String>();
    let mut draining: Option<(tokio::time::Instant, Option<oneshot::Sender<()>>)> = None;
    let mut closed = false;
    loop {
        // Start what fits.
        while draining.is_none() && running.len() < max_running {
            let Some(run) = queue.pop_front() else { break };
            if running.contains_key(&run) {
                continue;
            }
            let control = RunControl::new();
            running.insert(run.clone(), control.clone());
            let (sh, done) = (shared.clone(), done_tx.clone());
            actix::spawn(async move {
                execute(&sh, &run, &control).await;
                let _ = done.send(run);
            });
        }
        shared.hub.set_queue_depth(queue.len());
        if draining.is_some() && running.is_empty() {
            if let Some((_, Some(tx))) = draining.take() {
                let _ = tx.send(());
            }
            return;
        }
        let deadline = draining.as_ref().map(|d| d.0);
        tokio::select! {
            cmd = rx.recv(), if !closed => match cmd {
                None => {
                    // Every handle is gone (the HTTP side stopped): drain as on a signal.
                    closed = true;
                    shared.shutting_down.store(true, std::sync::atomic::Ordering::SeqCst);
                    for c in running.values() {
                        c.stop(StopLevel::Drain);
                    }
                    if draining.is_none() {
                        draining = Some((tokio::time::Instant::now() + shared.drain_timeout, None));
                    }
                }
                Some(Command::Enqueue(run)) => {
                    if !queue.contains(&run) && !running.contains_key(&run) {
                        queue.push_back(run);
                    }
                }
                Some(Command::Cancel(run, reply)) => {
                    let r = cancel(&shared, &run, &mut queue, &running);
                    let _ = reply.send(r);
                }
                Some(Command::Resume(run, reply)) => {
                    let r = if draining.is_some() {
                        Err(ControlError::Stopping)
                    } else {
                        resume(&shared, &run, &running).map(|()| {
                            if !queue.contains(&run) {
                                queue.push_back(run.clone());
                            }
                        })
                    };
                    let _ = reply.send(r);
                }
                Some(Command::Drain(timeout, reply)) => {
                    tracing::info!(running = running.len(), queued = queue.len(), "draining");
                    shared.shutting_down.store(true, std::sync::atomic::Ordering::SeqCst);
                    for c in running.values() {
                        c.stop(StopLevel::Drain);
                    }
                    draining = Some((tokio::time::Instant::now() + timeout, Some(reply)));
                }
            },
            Some(run) = done_rx.recv() => {
                running.remove(&run);
            }
            () = async {
                match deadline {
                    Some(d) => tokio::time::sleep_until(d).await,
                    None => std::future::pending().await,
                }
            } => {
                tracing::warn!(
                    running = running.len(),
                    "drain timeout: dropping in-flight episodes (they are redone on restart)"
                );
                for c in running.values() {
                    c.stop(StopLevel::Abort);
                }
                if let Some(d) = &mut draining {
                    d.0 = tokio::time::Instant::now() + Duration::from_secs(3600);
                }
            }
        }
    }
}

fn cancel(
    shared: &Shared,
    run: &str,
    queue: &mut VecDeque<String>,
    running: &BTreeMap<String, RunControl>,
) -> Result<(), ControlError> {
    if let Some(c) = running.get(run) {
        c.stop(StopLevel::Abort);
        return Ok(());
    }
    let mut store = lock_store(&shared.store);
    let row = store
        .run(run)
        .map_err(|_| ControlError::Unknown(run.to_owned()))?;
    match row.status {
        RunStatus::Queued | RunStatus::Running => {
            queue.retain(|r| r != run);
            store
                .set_run_status(run, RunStatus::Cancelled)
                .map_err(|e| ControlError::Store(e.to_string()))?;
            drop(store);
            shared.hub.run_status(run, "cancelled", None);
            Ok(())
        }
        s => Err(ControlError::Conflict {
            run: run.to_owned(),
            status: s.as_str().to_owned(),
            message: "only a queued or running run can be cancelled".to_owned(),
        }),
    }
}

fn resume(
    shared: &Shared,
    run: &str,
    running: &BTreeMap<String, RunControl>,
) -> Result<(), ControlError> {
    let mut store = lock_store(&shared.store);
    let row = store
        .run(run)
        .map_err(|_| ControlError::Unknown(run.to_owned()))?;
    let ours = serde_json::from_str::<DaemonPlan>(&row.plan).is_ok_and(|p| p.source == "daemon");
    if !ours {
        return Err(ControlError::Conflict {
            run: run.to_owned(),
            status: row.status.as_str().to_owned(),
            message: "not a daemon run (resume it with `scope eval --resume`)".to_owned(),
        });
    }
    match row.status {
        RunStatus::Cancelled | RunStatus::Failed if !running.contains_key(run) => {
            store
                .set_run_status(run, RunStatus::Queued)
                .map_err(|e| ControlError::Store(e.to_string()))?;
            drop(store);
            shared.hub.run_status(run, "queued", None);
            Ok(())
        }
        s => Err(ControlError::Conflict {
            run: run.to_owned(),
            status: s.as_str().to_owned(),
            message: "only a cancelled or failed run can be resumed".to_owned(),
        }),
    }
}

/// The gateway for `cfg`'s `[vlm]` settings, shared by every run with the same settings.
fn gateway_for(shared: &Shared, cfg: &ScopeConfig) -> Result<Arc<Gateway>, String> {
    let key = toml::to_string(&cfg.vlm).map_err(|e| e.to_string())?;
    let mut g = shared.gateways.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(gw) = g.get(&key) {
        return Ok(gw.clone());
    }
    let gw = Arc::new(Gateway::from_config(&cfg.vlm).map_err(|e| e.to_string())?);
    g.insert(key, gw.clone());
    Ok(gw)
}

fn set_status(shared: &Shared, run: &str, status: RunStatus, reason: Option<String>) {
    let stored = match (status, reason.as_deref()) {
        // A failed run keeps its reason in the store: reports and comparisons show it.
        (RunStatus::Failed, Some(why)) => lock_store(&shared.store).set_run_failed(run, why),
        _ => lock_store(&shared.store).set_run_status(run, status),
    };
    if let Err(e) = stored {
        shared
            .hub
            .error(Some(run), format!("cannot set the run's status: {e}"));
    }
    shared.hub.run_status(run, status.as_str(), reason);
}

/// Runs one run to its end (or its stop) and records its state.
async fn execute(shared: &Arc<Shared>, run: &str, control: &RunControl) {
    let prepared = prepare(shared, run).await;
    let (cfg, seed, specs, row, plan) = match prepared {
        Ok(p) => p,
        Err(reason) => {
            set_status(shared, run, RunStatus::Failed, Some(reason));
            return;
        }
    };
    let cfg = Arc::new(cfg);
    let gateway = match gateway_for(shared, &cfg) {
        Ok(g) => g,
        Err(e) => {
            set_status(
                shared,
                run,
                RunStatus::Failed,
                Some(format!("cannot set up the VLM gateway: {e}")),
            );
            return;
        }
    };
    set_status(shared, run, RunStatus::Running, None);
    if let Some(side) = &shared.cluster {
        let started = std::time::Instant::now();
        let end = crate::cluster::execute(
            side,
            &shared.store,
            &row,
            plan.request
                .dataset
                .clone()
                .filter(|_| plan.dataset.is_some()),
            plan.episodes,
            &specs,
            control,
        )
        .await;
        let end = match end {
            ClusterEnd::Done => RunEnd::Done(started.elapsed().as_secs_f64()),
            ClusterEnd::Failed(why) => RunEnd::Failed(why),
            ClusterEnd::Stopped => RunEnd::Stopped,
        };
        conclude(shared, run, &cfg, &gateway, end).await;
        return;
    }
    let n = shared
        .counter
        .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let plan = RunPlan {
        cfg: cfg.clone(),
        seed,
        prefix: format!("scoped_{}_{n}", std::process::id()),
    };
    let progress = shared.hub.progress_sink(run);
    let started = std::time::Instant::now();
    let (store, hub) = (shared.store.clone(), shared.hub.clone());
    let run_id = run.to_owned();
    let mut sink = move |rec: &scope_runtime::record::EpisodeRecord| -> Result<(), String> {
        lock_store(&store)
            .record_episode(&run_id, rec, &rec.exchanges)
            .map_err(|e| e.to_string())?;
        hub.episode_recorded(&run_id, rec);
        Ok(())
    };
    let outcome = run_in_system(specs, &plan, gateway.clone(), progress, &mut sink, control).await;
    shared.hub.episodes_dropped(run);
    let end = match outcome {
        Err(e) => RunEnd::Failed(e.to_string()),
        // The run's VLM calls kept failing: a failed run, never a result.
        Ok(o) if o.vlm_failure.is_some() => RunEnd::Failed(o.vlm_failure.unwrap_or_default()),
        Ok(o) if o.stopped == StopLevel::Run => RunEnd::Done(started.elapsed().as_secs_f64()),
        Ok(_) => RunEnd::Stopped,
    };
    conclude(shared, run, &cfg, &gateway, end).await;
}

/// How a run's execution ended, local or on the cluster.
enum RunEnd {
    /// Every episode is recorded, after this wall time (seconds).
    Done(f64),
    /// It failed: why.
    Failed(String),
    /// Stopped by a cancel or by the daemon's shutdown.
    Stopped,
}

/// Records how a run ended: metrics and `finished`, `failed` with the reason, `cancelled`, or
/// (on shutdown) still `running` in the store, to resume on restart.
async fn conclude(
    shared: &Arc<Shared>,
    run: &str,
    cfg: &ScopeConfig,
    gateway: &Gateway,
    end: RunEnd,
) {
    let shutting_down = shared
        .shutting_down
        .load(std::sync::atomic::Ordering::SeqCst);
    match end {
        RunEnd::Done(wall) => match finish_metrics(shared, run, cfg, gateway, wall).await {
            Ok(()) => set_status(shared, run, RunStatus::Finished, None),
            Err(e) => set_status(
                shared,
                run,
                RunStatus::Failed,
                Some(format!("cannot compute the run's metrics: {e}")),
            ),
        },
        RunEnd::Failed(why) => set_status(shared, run, RunStatus::Failed, Some(why)),
        RunEnd::Stopped if shutting_down => shared.hub.run_status(run, "interrupted", None),
        RunEnd::Stopped => set_status(shared, run, RunStatus::Cancelled, None),
    }
}

type Prepared = (ScopeConfig, u64, Vec<EpisodeSpec>, RunRow, DaemonPlan);

async fn prepare(shared: &Arc<Shared>, run: &str) -> Result<Prepared, String> {
    let row = lock_store(&shared.store)
        .run(run)
        .map_err(|e| e.to_string())?;
    let cfg: ScopeConfig = toml::from_str(&row.config_toml)
        .map_err(|e| format!("its stored configuration cannot be read: {e}"))?;
    cfg.validate()
        .map_err(|e| format!("its stored configuration is invalid: {e}"))?;
    let plan: DaemonPlan = serde_json::from_str(&row.plan)
        .map_err(|e| format!("its stored plan cannot be read: {e}"))?;
    let (benchmark, seed) = (row.benchmark, row.seed);
    let cfg2 = cfg.clone();
    let plan2 = plan.clone();
    // A coordinator only plans: its workers load the worlds (embedded or habitat-sim).
    let remote = shared.cluster.is_some();
    let all = tokio::task::spawn_blocking(move || match &plan2.dataset {
        Some(dir) if remote => {
            from_dataset(dir, benchmark, &cfg2, &mut RemoteScenes).map_err(|e| e.to_string())
        }
        Some(dir) => from_dataset(dir, benchmark, &cfg2, &mut EmbeddedScenes::new(dir, &cfg2))
            .map_err(|e| e.to_string()),
        None => generated(benchmark, plan2.episodes as usize, seed, &cfg2)
            .map_err(|e| format!("cannot generate the episodes: {e}")),
    })
    .await
    .map_err(|e| format!("episode preparation panicked: {e}"))??;
    let total = all.len();
    let (done, failed) = {
        let s = lock_store(&shared.store);
        let done = s.finished_episodes(run).map_err(|e| e.to_string())?;
        let failed = s
            .episodes(run)
            .map_err(|e| e.to_string())?
            .iter()
            .filter(|e| matches!(e.status, EpisodeStatus::Failed(_)))
            .count();
        (done, failed)
    };
    shared
        .hub
        .run_started(run, total as u32, done.len() as u32, failed as u32);
    let specs = all
        .into_iter()
        .filter(|s| !done.contains(&s.index))
        .collect();
    Ok((cfg, seed, specs, row, plan))
}

/// Computes and stores the metrics of a finished run.
async fn finish_metrics(
    shared: &Arc<Shared>,
    run: &str,
    cfg: &ScopeConfig,
    gateway: &Gateway,
    wall_s: f64,
) -> Result<(), String> {
    let episodes = lock_store(&shared.store)
        .episodes(run)
        .map_err(|e| e.to_string())?;
    let metrics = crate::api::run_metrics(cfg, gateway, &episodes, wall_s).await?;
    let json = serde_json::to_string(&metrics).map_err(|e| e.to_string())?;
    lock_store(&shared.store)
        .set_run_metrics(run, &json)
        .map_err(|e| e.to_string())
}
