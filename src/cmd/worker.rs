//! `scope worker`: one evaluation worker of a cluster (crate `scope-cluster`). It connects to
//! the NATS server the coordinator (`scope serve --cluster URL`) uses, with the token from the
//! environment variable `cluster.token_env`, pulls work items at most `--parallel` at a time,
//! runs each episode and publishes its record. SIGTERM/SIGINT stop it taking items; the running
//! episodes finish and are published before it exits.

use super::{CmdResult, bad_input, failed};
use scope_cluster::LinkError;
use scope_cluster::worker::{WorkerOptions, run_worker_blocking};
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
