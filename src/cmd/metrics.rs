//! The Prometheus recorder behind `scope serve`'s `/metrics`.

use super::{Classify as _, CmdResult};
use std::sync::Arc;

/// Installs the process's metrics recorder (explicit histogram buckets from `[telemetry]`) and
/// returns its renderer.
///
/// # Errors
/// When a recorder is already installed (exit 1).
pub fn recorder(
    cfg: &scope_core::config::TelemetryConfig,
) -> CmdResult<scope_serve::api::MetricsRender> {
    let handle = super::telemetry::install_prometheus(cfg)
        .work_ctx(|| "cannot install the metrics recorder".to_owned())?;
    Ok(Arc::new(move || handle.render()))
}
