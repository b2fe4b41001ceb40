//! `scope vlm-sim serve`: the grounded surrogate VLM as an OpenAI-compatible HTTP server
//! (`/v1/chat/completions`, `/v1/models`), so the `openai` client path can be exercised end to
//! end. It answers with the `[vlm.surrogate]` settings (seed, noise profile, latencies × time
//! scale, fault injection) and reads the grounding from the request's `scope` extension field
//! (clients set `vlm.openai.send_grounding = true`). Stops on Ctrl-C / SIGTERM.
//!
//! `--log-requests FILE` appends one JSON line per chat request received (call kind, prompt
//! text with image placeholders, image hashes; never headers), so a run's stored transcripts
//! can be checked against what really arrived.

use anyhow::Context as _;
use scope_core::ScopeConfig;
use std::net::SocketAddr;
use std::path::PathBuf;

/// Arguments of `scope vlm-sim`.
#[derive(clap::Args, Debug)]
pub struct VlmSimArgs {
    /// What to do.
    #[command(subcommand)]
    pub action: VlmSimAction,
}

/// `scope vlm-sim` subcommands.
#[derive(clap::Subcommand, Debug)]
pub enum VlmSimAction {
    /// Serve the surrogate VLM over HTTP until interrupted.
    Serve {
        /// Address to listen on (loopback by default; port 0 picks a free one).
        #[arg(long, default_value = "127.0.0.1:8790")]
        addr: SocketAddr,
        /// HTTP worker threads.
        #[arg(long, default_value_t = 2)]
        workers: usize,
        /// Append one JSON line per chat request received to FILE (created if needed):
        /// `{"kind", "prompt", "image_hashes"}`, before answering.
        #[arg(long, value_name = "FILE")]
        log_requests: Option<PathBuf>,
    },
}

/// Runs `scope vlm-sim`.
///
/// # Errors
/// The address cannot be bound, or the server fails.
pub fn run(args: VlmSimArgs, cfg: &ScopeConfig) -> anyhow::Result<()> {
    match args.action {
        VlmSimAction::Serve {
            addr,
            workers,
            log_requests,
        } => {
            let s = &cfg.vlm.surrogate;
            println!(
                "scope vlm-sim: serving model `{}` (profile {:?}, seed {}, time scale {}) at http://{addr}/v1",
                s.model, s.profile, s.seed, s.time_scale
            );
            if let Some(p) = &log_requests {
                println!(
                    "scope vlm-sim: logging every chat request to {}",
                    p.display()
                );
            }
            let opts = scope_vlm::server::ServerOptions {
                workers,
                log_requests,
            };
            scope_vlm::server::serve_blocking_with(s, addr, &opts)
                .with_context(|| format!("vlm-sim server on {addr}"))
        }
    }
}
