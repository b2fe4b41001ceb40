//! The rows of `runs`: [`RunRow`], its [`RunStatus`] and the [`config_hash`] it carries.

use scope_runtime::spec::Benchmark;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// The state of a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RunStatus {
    /// Submitted to the daemon, waiting for a free slot.
    Queued,
    /// Created, episodes being recorded.
    Running,
    /// Every episode recorded.
    Finished,
    /// Stopped by an error.
    Failed,
    /// Stopped by the user.
    Cancelled,
}

impl RunStatus {
    /// The name (`queued`, `running`, `finished`, `failed`, `cancelled`), as stored.
    pub fn as_str(self) -> &'static str {
        match self {
            RunStatus::Queued => "queued",
            RunStatus::Running => "running",
            RunStatus::Finished => "finished",
            RunStatus::Failed => "failed",
            RunStatus::Cancelled => "cancelled",
        }
    }
}

/// One row of `runs`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunRow {
    /// Unique run id.
    pub run_id: String,
    /// Creation time (seconds since the Unix epoch, UTC).
    pub created_at_unix_s: i64,
    /// The resolved configuration (TOML text, `ScopeConfig::to_toml`).
    pub config_toml: String,
    /// SHA-256 of `config_toml`, lower-case hex ([`config_hash`]).
    pub config_hash: String,
    /// SCOPE-rs version that made the run.
    pub project_version: String,
    /// Seed of the run.
    pub seed: u64,
    /// Method variant (`scope`, `3dmem`, ...).
    pub variant: String,
    /// Benchmark.
    pub benchmark: Benchmark,
    /// State.
    pub status: RunStatus,
    /// What the run executes, as JSON chosen by the caller (the episode source, the output
    /// directory): what `--resume` needs to rebuild the same queue.
    pub plan: String,
}

impl RunRow {
    /// A new `Running` run created now, with the config hash and this crate's version filled in.
    pub fn new(
        run_id: impl Into<String>,
        config_toml: impl Into<String>,
        seed: u64,
        variant: impl Into<String>,
        benchmark: Benchmark,
    ) -> Self {
        let config_toml = config_toml.into();
        let created_at_unix_s = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| i64::try_from(d.as_secs()).unwrap_or(i64::MAX))
            .unwrap_or(0);
        Self {
            run_id: run_id.into(),
            created_at_unix_s,
            config_hash: config_hash(&config_toml),
            config_toml,
            project_version: env!("CARGO_PKG_VERSION").to_owned(),
            seed,
            variant: variant.into(),
            benchmark,
            status: RunStatus::Running,
            plan: "{}".to_owned(),
        }
    }
}

/// SHA-256 of a configuration's TOML text, lower-case hex (64 characters).
pub fn config_hash(config_toml: &str) -> String {
    let digest = Sha256::digest(config_toml.as_bytes());
    scope_vlm::request::hex(&digest)
}
