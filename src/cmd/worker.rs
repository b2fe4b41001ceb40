//! `scope worker`: one evaluation worker of a cluster (crate `scope-cluster`). It connects to
//! the NATS server the coordinator (`scope serve --cluster URL`) uses, with the token from the
//! environment variable `cluster.token_env`, pulls work items at most `--parallel` at a time,
//! runs each episode and publishes its record. SIGTERM/SIGINT stop it taking items; the running
//! episodes finish and are published before it exits.

use super::{CmdResult, bad_input, failed};
use scope_cluster::LinkError;
use scope_cluster::worker::{DatasetWorlds, WorkerOptions, run_worker_blocking};
use scope_core::ScopeConfig;
use std::path::PathBuf;

/// Arguments of `scope worker`.
#[derive(clap::Args, Debug)]
pub struct WorkerArgs {
    /// The NATS server (`nats://HOST:PORT`) of the cluster.
    #[arg(long, value_name = "URL")]
    pub nats: String,
    /// Episodes run at once.
    #[arg(long, default_value_t = 4)]
    pub parallel: u32,
    /// The worker's id in the dashboard and in results (default `HOST-PID`).
    #[arg(long)]
    pub id: Option<String>,
    /// Where the datasets named by runs are (relative paths below it; default
    /// `daemon.datasets_dir` of the configuration).
    #[arg(long, value_name = "DIR")]
    pub datasets: Option<PathBuf>,
    /// The world of dataset episodes: `embedded` (the scenes a generated dataset carries) or
    /// `habitat` (real HM3D scenes through habitat-sim bridges on this machine; needs
    /// `--scenes`). Generated runs always use the embedded simulator.
    #[arg(long, value_enum, default_value = "embedded")]
    pub world: WorkerWorld,
    /// The HM3D tree (`--world habitat`), as for `scope eval --world habitat --scenes`.
    #[arg(long, value_name = "DIR")]
    pub scenes: Option<PathBuf>,
}

/// The worlds a worker runs dataset episodes in.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum WorkerWorld {
    /// The embedded simulator.
    Embedded,
    /// habitat-sim through the bridge.
    Habitat,
}

/// Dataset episodes in real HM3D scenes through this machine's habitat-sim bridges: the run's
/// configuration, with this worker's own machine settings of `[world.habitat]` (interpreter,
/// timeouts, pool size).
#[derive(Debug)]
struct HabitatWorlds {
    scenes: PathBuf,
    local: scope_core::config::HabitatConfig,
}

impl DatasetWorlds for HabitatWorlds {
    fn episodes(
        &self,
        dir: &std::path::Path,
        benchmark: scope_runtime::spec::Benchmark,
        seed: u64,
        cfg: &ScopeConfig,
    ) -> Result<Vec<scope_runtime::spec::EpisodeSpec>, String> {
        let mut cfg = cfg.clone();
        let h = &mut cfg.world.habitat;
        h.python = self.local.python.clone();
        h.request_timeout_s = self.local.request_timeout_s;
        h.start_timeout_s = self.local.start_timeout_s;
        h.pool_size = self.local.pool_size;
        h.stop_grace_s = self.local.stop_grace_s;
        let pool = super::habitat::pool(&cfg);
        super::habitat::episodes(dir, &self.scenes, benchmark, seed, &cfg, pool)
            .map_err(|e| format!("{:#}", e.error))
    }
}

/// Runs `scope worker` until a signal.
///
/// # Errors
/// Bad input (exit 2): `--parallel 0`, a URL that is not `nats://`, a server that refuses the
/// token. Failures while working exit 1.
pub fn run(args: WorkerArgs, cfg: &ScopeConfig) -> CmdResult {
    if args.parallel == 0 || args.parallel > 256 {
        return Err(bad_input(anyhow::anyhow!(
            "--parallel {}: must be in 1..=256",
            args.parallel
        )));
    }
    if !args.nats.starts_with("nats://") {
        return Err(bad_input(anyhow::anyhow!(
            "--nats {}: must be a nats://HOST:PORT URL",
            args.nats
        )));
    }
    let worlds: Option<std::sync::Arc<dyn DatasetWorlds>> = match (args.world, &args.scenes) {
        (WorkerWorld::Embedded, None) => None,
        (WorkerWorld::Embedded, Some(_)) => {
            return Err(bad_input(anyhow::anyhow!(
                "--scenes belongs to --world habitat"
            )));
        }
        (WorkerWorld::Habitat, None) => {
            return Err(bad_input(anyhow::anyhow!(
                "--world habitat needs --scenes HM3D_ROOT"
            )));
        }
        (WorkerWorld::Habitat, Some(dir)) => {
            // The bridge this machine will start, checked before taking any item.
            let line = super::habitat::preflight(cfg).map_err(|e| bad_input(anyhow::anyhow!(e)))?;
            tracing::info!("{line}");
            Some(std::sync::Arc::new(HabitatWorlds {
                scenes: dir.clone(),
                local: cfg.world.habitat.clone(),
            }))
        }
    };
    let host = hostname();
    let datasets = args.datasets.clone().or_else(|| {
        let d = &cfg.daemon.datasets_dir;
        (!d.as_os_str().is_empty()).then(|| d.clone())
    });
    let opts = WorkerOptions {
        url: args.nats.clone(),
        cluster: cfg.cluster.clone(),
        parallel: args.parallel,
        id: args
            .id
            .clone()
            .unwrap_or_else(|| format!("{host}-{}", std::process::id())),
        host,
        datasets_dir: datasets,
        worlds,
    };
    let summary = run_worker_blocking(opts, stop_signal());
    match summary {
        Ok(s) => {
            println!(
                "scope worker: stopped after {} episode(s) ({} refused or given up)",
                s.finished, s.refused
            );
            Ok(())
        }
        Err(e @ LinkError::Connect { .. }) => Err(bad_input(anyhow::anyhow!(e))),
        Err(e) => Err(failed(anyhow::anyhow!(e))),
    }
}

async fn stop_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        if let Ok(mut term) = signal(SignalKind::terminate()) {
            tokio::select! {
                _ = term.recv() => {}
                _ = tokio::signal::ctrl_c() => {}
            }
            return;
        }
    }
    let _ = tokio::signal::ctrl_c().await;
}

/// The machine's host name (`/etc/hostname`, else `$HOSTNAME`, else `host`).
fn hostname() -> String {
    std::fs::read_to_string("/etc/hostname")
        .ok()
        .map(|s| s.trim().to_owned())
        .filter(|s| !s.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok().filter(|s| !s.is_empty()))
        .unwrap_or_else(|| "host".into())
}
