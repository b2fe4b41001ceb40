//! `scope serve`: the long-running evaluation daemon (crate `scope-serve`). It reads the bearer
//! token from the environment variable named by `daemon.token_env`, installs the Prometheus
//! recorder behind `/metrics`, prints the address it listens on, and runs until SIGTERM/SIGINT,
//! when it drains in-flight episodes before exiting.

use super::{CmdResult, bad_input, failed};
use scope_core::ScopeConfig;
use std::path::PathBuf;

/// Arguments of `scope serve` (the config file is the global `--config`, conventionally
/// `config/daemon.toml`).
#[derive(clap::Args, Debug)]
pub struct ServeArgs {
    /// Listen here instead of `daemon.bind` (`ip:port`; port 0 picks a free one).
    #[arg(long, value_name = "ADDR")]
    pub bind: Option<String>,
    /// Keep runs in this store instead of `daemon.db`.
    #[arg(long, value_name = "FILE")]
    pub db: Option<PathBuf>,
    /// Coordinate a cluster: episodes become work items on this NATS JetStream server
    /// (`nats://HOST:PORT`) for `scope worker` processes; the token is read from the variable
    /// `cluster.token_env`.
    #[arg(long, value_name = "URL")]
    pub cluster: Option<String>,
}

/// Runs `scope serve`.
///
/// # Errors
/// Bad input (exit 2): an invalid address, a non-loopback bind without a token, a store file
/// that is not ours. Failures while serving exit 1.
pub fn run(
    args: ServeArgs,
    mut cfg: ScopeConfig,
    file: Option<PathBuf>,
    sets: Vec<String>,
) -> CmdResult {
    if let Some(b) = args.bind {
        cfg.daemon.bind = b;
    }
    if let Some(db) = args.db {
        cfg.daemon.db = db;
    }
    cfg.daemon
        .validate()
        .map_err(|e| bad_input(anyhow::anyhow!(e)))?;
    let token = std::env::var(&cfg.daemon.token_env)
        .ok()
        .filter(|t| !t.is_empty());
    if let Some(url) = &args.cluster
        && !url.starts_with("nats://")
    {
        return Err(bad_input(anyhow::anyhow!(
            "--cluster {url}: must be a nats://HOST:PORT URL"
        )));
    }
    let cluster = args.cluster.map(|url| scope_serve::engine::ClusterPlan {
        url,
        cfg: cfg.cluster.clone(),
    });
    let metrics = super::metrics::recorder(&cfg.telemetry)?;
    let opts = scope_serve::ServeOptions {
        base_file: file,
        base_sets: sets,
        token,
        metrics: Some(metrics),
        cluster,
        on_bound: Some(Box::new(|addr| {
            println!(
                "scope serve: listening on http://{addr}/ (dashboard), API under /api, /metrics, /openapi.json"
            );
        })),
    };
    scope_serve::serve(cfg, opts).map_err(|e| match e {
        scope_serve::ServeError::TokenRequired { .. }
        | scope_serve::ServeError::Bind { .. }
        | scope_serve::ServeError::Store(_) => bad_input(anyhow::anyhow!(e)),
        other => failed(anyhow::anyhow!(other)),
    })
}
