//! The Prometheus recorder for `scope serve` (placeholder until the telemetry module lands).

use super::CmdResult;

/// Installs the process's metrics recorder and returns its renderer.
///
/// # Errors
/// When a recorder is already installed.
pub fn recorder() -> CmdResult<scope_serve::api::MetricsRender> {
    Err(super::failed(anyhow::anyhow!(
        "metrics recorder not wired yet"
    )))
}
