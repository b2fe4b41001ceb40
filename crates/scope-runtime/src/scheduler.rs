//! The multi-episode scheduler: one actix System over a multi-thread tokio runtime, one
//! iceoryx2 node for the run (its own prefix), a set of arbiters the episodes' actors are
//! spread over, and a queue that runs up to `parallel_episodes` episodes at once (`concurrent`)
//! or one at a time (`serial`, with the driver making one call at a time: the reference
//! harness's order and the baseline of every speed-up). An episode that fails — an actor error,
//! an actor panic, a driver panic — is recorded as failed with its reason and the run goes on.
//! Each record is handed to `on_episode` the moment its episode ends (the results writer
//! persists it then), and the run's shared-memory files are checked and cleaned at the end.
//! A run whose VLM calls keep failing is stopped by its [`HealthGuard`] and reported as such
//! ([`RunOutcome::vlm_failure`]).

use crate::driver::{EpisodeContext, Progress, run_episode};
use crate::health::HealthGuard;
use crate::record::{EpisodeRecord, EpisodeStatus};
use crate::spec::EpisodeSpec;
use crate::transport::{TransportNode, leftover_files, raise_fd_limit, remove_leftovers};
use futures_util::FutureExt as _;
use scope_core::config::{Schedule, ScopeConfig};
use scope_vlm::Gateway;
use scope_vlm::gateway::GatewayStats;
use scope_vlm::prompt::PromptSet;
use std::sync::Arc;
use tracing::Instrument as _;

/// Errors that stop a whole run (per-episode failures never do).
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The tokio runtime could not be built.
    #[error("cannot start the async runtime: {0}")]
    Runtime(std::io::Error),
    /// The iceoryx2 node could not be created.
    #[error("cannot set up the shared-memory transport (prefix {prefix}): {message}")]
    Transport {
        /// The run's prefix.
        prefix: String,
        /// Why.
        message: String,
    },
    /// The VLM gateway could not be set up.
    #[error("cannot set up the VLM gateway: {0}")]
    Gateway(String),
    /// The results sink refused a record: the run is aborted at once (what was recorded
    /// stays; the episodes still running are dropped unrecorded).
    #[error("cannot record episode {index}: {message}")]
    Sink {
        /// The episode.
        index: u32,
        /// Why.
        message: String,
    },
}

/// How a run is set up.
#[derive(Clone, Debug)]
pub struct RunPlan {
    /// The resolved configuration (`runtime.schedule`, `runtime.parallel_episodes` apply).
    pub cfg: Arc<ScopeConfig>,
    /// The run seed.
    pub seed: u64,
    /// The iceoryx2 prefix of the run ([A-Za-z0-9_-], unique per run and process).
    pub prefix: String,
}

/// What a run did.
#[derive(Debug)]
pub struct RunOutcome {
    /// Every episode's record, in queue order.
    pub episodes: Vec<EpisodeRecord>,
    /// Wall time of the run (seconds), set-up included.
    pub wall_s: f64,
    /// The gateway's counters at the end (cumulative over every run when the gateway is shared).
    pub gateway: GatewayStats,
    /// Files of the run left in shared memory after the clean shutdown (before cleaning them);
    /// empty when iceoryx2 removed everything itself.
    pub leftovers: Vec<std::path::PathBuf>,
    /// Worker threads and arbiters used.
    pub threads: usize,
    /// The stop level at the end ([`StopLevel::Run`] when nothing asked the run to stop; else
    /// the episodes not in `episodes` were not run or were dropped unrecorded).
    pub stopped: StopLevel,
    /// Set when the run's VLM calls failed beyond what `[eval]` allows ([`crate::health`]): why,
    /// naming the endpoint and the first error. The run was aborted and is a failed run; its
    /// metrics are not a result.
    pub vlm_failure: Option<String>,
    /// The run's own VLM calls that came back, and how many failed for good.
    pub vlm_calls: (u64, u64),
}

/// A sink for finished episodes (called once per episode, in completion order).
pub type EpisodeSink<'a> = dyn FnMut(&EpisodeRecord) -> Result<(), String> + 'a;

fn failed_record(spec: &EpisodeSpec, reason: String) -> EpisodeRecord {
    EpisodeRecord::empty(
        spec.index,
        &spec.id,
        &spec.scene,
        spec.benchmark,
        EpisodeStatus::Failed(reason),
    )
}

/// How far a run has been asked to stop.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord)]
pub enum StopLevel {
    /// Run everything.
    #[default]
    Run,
    /// Start no new episode; let the running ones finish and be recorded (graceful shutdown).
    Drain,
    /// Start no new episode and drop the running ones unrecorded (cancel): each episode is
    /// either fully recorded or absent, so a later resume redoes exactly the missing ones.
    Abort,
}

/// The handle that stops a run (cloneable; every clone controls the same run).
#[derive(Clone, Debug)]
pub struct RunControl {
    tx: Arc<tokio::sync::watch::Sender<StopLevel>>,
}

impl Default for RunControl {
    fn default() -> Self {
        Self::new()
    }
}

impl RunControl {
    /// A control at [`StopLevel::Run`].
    pub fn new() -> Self {
        Self {
            tx: Arc::new(tokio::sync::watch::channel(StopLevel::Run).0),
        }
    }

    /// Raises the stop level (it never goes down).
    pub fn stop(&self, level: StopLevel) {
        self.tx.send_if_modified(|l| {
            if level > *l {
                *l = level;
                true
            } else {
                false
            }
        });
    }

    /// The current level.
    pub fn level(&self) -> StopLevel {
        *self.tx.borrow()
    }

    /// Waits until the run is asked to stop ([`StopLevel::Drain`] or above) and returns the
    /// level.
    pub async fn stopped(&self) -> StopLevel {
        let mut rx = self.subscribe();
        reached(&mut rx, StopLevel::Drain).await;
        self.level()
    }

    fn subscribe(&self) -> tokio::sync::watch::Receiver<StopLevel> {
        self.tx.subscribe()
    }
}

async fn reached(rx: &mut tokio::sync::watch::Receiver<StopLevel>, level: StopLevel) {
    // The sender lives in the control the caller holds; if it were dropped, never stop.
    if rx.wait_for(|l| *l >= level).await.is_err() {
        std::future::pending::<()>().await;
    }
}

/// Runs `episodes` and returns their records. `make_gateway` is called inside the run's async
/// runtime (HTTP clients need one). It builds the run's own actix System over a multi-thread
/// tokio runtime and blocks until the run ends; see [`run_in_system`] to run inside a System
/// that already exists (the daemon).
///
/// # Errors
/// [`RunError`] when the run cannot start or the sink refuses a record; episode failures are
/// recorded, not returned.
pub fn run(
    episodes: Vec<EpisodeSpec>,
    plan: &RunPlan,
    make_gateway: impl FnOnce() -> Result<Gateway, String>,
    progress: Arc<dyn Progress>,
    on_episode: &mut EpisodeSink<'_>,
) -> Result<RunOutcome, RunError> {
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(cores.max(2))
        .enable_all()
        .build()
        .map_err(RunError::Runtime)?;
    let system = actix::System::with_tokio_rt(move || rt);
    system.block_on(async {
        let gateway = Arc::new(make_gateway().map_err(RunError::Gateway)?);
        run_in_system(
            episodes,
            plan,
            gateway,
            progress,
            on_episode,
            &RunControl::new(),
        )
        .await
    })
}

/// Runs `episodes` inside the current actix System (which must run over a multi-thread tokio
/// runtime) with a `gateway` that may be shared with other runs (its limits then apply to all
/// of them). `control` stops the run early: episodes not started, and with
/// [`StopLevel::Abort`] the running ones too, are simply absent from the outcome.
///
/// # Errors
/// As [`run`].
pub async fn run_in_system(
    episodes: Vec<EpisodeSpec>,
    plan: &RunPlan,
    gateway: Arc<Gateway>,
    progress: Arc<dyn Progress>,
    on_episode: &mut EpisodeSink<'_>,
    control: &RunControl,
) -> Result<RunOutcome, RunError> {
    let started = std::time::Instant::now();
    let cfg = plan.cfg.clone();
    let span = tracing::info_span!("run", prefix = %plan.prefix, seed = plan.seed, episodes = episodes.len());
    match raise_fd_limit(cfg.runtime.transport.fd_limit) {
        Ok(n) => tracing::debug!(soft_limit = n, "RLIMIT_NOFILE"),
        Err(e) => tracing::warn!(error = %e, "cannot raise RLIMIT_NOFILE"),
    }
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    let threads = cores.max(2);
    let prefix = plan.prefix.clone();
    let node = TransportNode::new(&prefix).map_err(|e| RunError::Transport {
        prefix: prefix.clone(),
        message: e.to_string(),
    })?;
    let node = Arc::new(node);
    let n_arb = if cfg.runtime.arbiters == 0 {
        threads
    } else {
        cfg.runtime.arbiters as usize
    };
    let guard = Arc::new(HealthGuard::new(
        progress,
        gateway.clone(),
        control.clone(),
        &cfg.vlm,
        &cfg.eval,
    ));
    let result = async {
        let prompts = Arc::new(
            PromptSet::from_config(&cfg.vlm).map_err(|e| RunError::Gateway(e.to_string()))?,
        );
        let arbiters: Vec<actix::Arbiter> = (0..n_arb).map(|_| actix::Arbiter::new()).collect();
        let ctx = EpisodeContext {
            cfg: cfg.clone(),
            prompts,
            gateway: gateway.clone(),
            node: node.clone(),
            arbiters: Arc::new(arbiters.iter().map(actix::Arbiter::handle).collect()),
            seed: plan.seed,
            progress: guard.clone(),
        };
        let parallel = match cfg.runtime.schedule {
            Schedule::Serial => 1,
            Schedule::Concurrent => cfg.runtime.parallel_episodes.max(1) as usize,
        };
        let sem = Arc::new(tokio::sync::Semaphore::new(parallel));
        let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<EpisodeRecord>();
        let total = episodes.len();
        let mut tasks = Vec::with_capacity(total);
        for spec in episodes {
            let ctx = ctx.clone();
            let tx = tx.clone();
            let sem = sem.clone();
            let mut stop = control.subscribe();
            let fallback = failed_record(&spec, String::new());
            let episode_span = tracing::Span::current();
            tasks.push(tokio::spawn(
                async move {
                    let _permit = tokio::select! {
                        biased;
                        () = reached(&mut stop, StopLevel::Drain) => return,
                        p = sem.acquire_owned() => p,
                    };
                    if *stop.borrow() >= StopLevel::Drain {
                        return;
                    }
                    let episode =
                        std::panic::AssertUnwindSafe(run_episode(spec, ctx)).catch_unwind();
                    let rec = tokio::select! {
                        biased;
                        () = reached(&mut stop, StopLevel::Abort) => return,
                        r = episode => r,
                    };
                    let rec = rec.unwrap_or_else(|p| EpisodeRecord {
                        status: EpisodeStatus::Failed(format!(
                            "episode driver panicked: {}",
                            crate::supervise::panic_message(&*p)
                        )),
                        ..fallback
                    });
                    let _ = tx.send(rec);
                }
                .instrument(episode_span),
            ));
        }
        drop(tx);
        // The breaker check runs beside the episodes; the ratio check runs on every call.
        let watch = {
            let guard = guard.clone();
            tokio::spawn(async move {
                let mut tick = tokio::time::interval(std::time::Duration::from_millis(250));
                while !guard.check_breaker() {
                    tick.tick().await;
                }
            })
        };
        let mut records = Vec::with_capacity(total);
        let mut sink_error = None;
        while let Some(rec) = rx.recv().await {
            if sink_error.is_none()
                && let Err(message) = on_episode(&rec)
            {
                // Nothing more can be recorded (a full disk, a read-only store): stop now
                // rather than run episodes whose results would be lost.
                tracing::error!(episode = rec.index, error = %message, "cannot record an episode; the run stops");
                control.stop(StopLevel::Abort);
                sink_error = Some(RunError::Sink {
                    index: rec.index,
                    message,
                });
            }
            records.push(rec);
        }
        for t in tasks {
            let _ = t.await;
        }
        watch.abort();
        for a in &arbiters {
            a.stop();
        }
        // Joining blocks; the arbiters were told to stop, so this is short, but it must not
        // hold the System's thread (the daemon's HTTP server may share the process).
        let _ = tokio::task::spawn_blocking(move || {
            for a in arbiters {
                let _ = a.join();
            }
        })
        .await;
        records.sort_by_key(|r| r.index);
        match sink_error {
            Some(e) => Err(e),
            None => Ok((records, gateway.stats())),
        }
    }
    .instrument(span)
    .await;
    drop(node);
    let leftovers = leftover_files(&prefix);
    if !leftovers.is_empty() {
        tracing::debug!(files = ?leftovers, "removing the run's shared-memory files iceoryx2 left");
        if let Err(e) = remove_leftovers(&prefix) {
            tracing::warn!(error = %e, "cannot remove the run's shared-memory files");
        }
    }
    let (episodes, gateway) = result?;
    Ok(RunOutcome {
        episodes,
        wall_s: started.elapsed().as_secs_f64(),
        gateway,
        leftovers,
        threads,
        stopped: control.level(),
        vlm_failure: guard.tripped().map(str::to_owned),
        vlm_calls: guard.counts(),
    })
}
