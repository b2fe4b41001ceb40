//! A worker's VLM endpoints: one gateway per distinct `[vlm]` setting (so its limits hold
//! across the runs that share it), each limited to the share of the endpoint's limits the
//! coordinator grants ([`crate::shares`]). A gateway starts with no share (its calls wait for
//! the first grant, a heartbeat or so), applies each newer grant as it comes, and falls back to
//! no share when no grant renewed it for the lease.

use crate::shares::{EndpointUse, Grants, endpoint_key};
use scope_core::config::ScopeConfig;
use scope_vlm::Gateway;
use scope_vlm::gateway::LimitShare;
use std::collections::HashMap;
use std::sync::Arc;
use std::sync::Mutex;
use std::time::{Duration, Instant};

struct Endpoint {
    gw: Arc<Gateway>,
    /// The epoch applied (0: none, or lapsed).
    epoch: u64,
    /// The share applied.
    share: LimitShare,
    /// When a grant last renewed it.
    at: Instant,
    /// How long it stays in force without one.
    lease: Duration,
}

/// The worker's endpoints.
#[derive(Default)]
pub(crate) struct Endpoints {
    map: Mutex<HashMap<String, Endpoint>>,
    /// Woken when the worker should beat at once: an endpoint is first used (its calls wait
    /// for the coordinator's first grant), or a new grant was applied (a share given up is
    /// free for the other workers only once the coordinator hears it was applied).
    pub(crate) report_now: tokio::sync::Notify,
}

impl std::fmt::Debug for Endpoints {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Endpoints").finish_non_exhaustive()
    }
}

impl Endpoints {
    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<String, Endpoint>> {
        self.map.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The gateway for `cfg`'s `[vlm]` settings (made with no share on first use).
    pub(crate) fn gateway(&self, cfg: &ScopeConfig) -> Result<Arc<Gateway>, String> {
        let toml = toml::to_string(&cfg.vlm).map_err(|e| e.to_string())?;
        let key = endpoint_key(&toml);
        let mut m = self.lock();
        if let Some(e) = m.get(&key) {
            return Ok(e.gw.clone());
        }
        let gw = Arc::new(
            Gateway::from_config(&cfg.vlm)
                .map_err(|e| format!("cannot set up the VLM gateway: {e}"))?,
        );
        gw.set_share(LimitShare::default());
        m.insert(
            key,
            Endpoint {
                gw: gw.clone(),
                epoch: 0,
                share: LimitShare::default(),
                at: Instant::now(),
                lease: Duration::ZERO,
            },
        );
        drop(m);
        self.report_now.notify_one();
        Ok(gw)
    }

    /// Applies the grants of a round (those newer than what each endpoint applies); a new one
    /// wakes [`Endpoints::report_now`].
    pub(crate) fn apply(&self, grants: &Grants) {
        let now = Instant::now();
        let mut applied = false;
        let mut m = self.lock();
        for (key, g) in &grants.grants {
            let Some(e) = m.get_mut(key) else { continue };
            e.at = now;
            e.lease = Duration::from_secs_f64(grants.lease_s.max(0.0));
            if g.epoch > e.epoch {
                e.gw.set_share(g.share);
                e.epoch = g.epoch;
                e.share = g.share;
                applied = true;
                tracing::debug!(endpoint = %key, epoch = g.epoch, share = ?g.share, "VLM share applied");
            }
        }
        drop(m);
        if applied {
            self.report_now.notify_one();
        }
    }

    /// Drops to no share every endpoint whose grant was not renewed for its lease.
    pub(crate) fn lapse(&self) {
        let now = Instant::now();
        for (key, e) in self.lock().iter_mut() {
            if e.epoch > 0 && now.duration_since(e.at) > e.lease {
                tracing::warn!(endpoint = %key, "VLM share lapsed: no grant from the coordinator");
                e.gw.set_share(LimitShare::default());
                e.epoch = 0;
                e.share = LimitShare::default();
            }
        }
    }

    /// What the heartbeat reports per endpoint.
    pub(crate) fn report(&self) -> Vec<EndpointUse> {
        self.lock()
            .iter()
            .map(|(key, e)| EndpointUse {
                key: key.clone(),
                limits: e.gw.limits(),
                epoch: e.epoch,
                share: e.share,
                in_flight: e.gw.in_flight(),
                longest_call_s: e.gw.attempt_timeout().as_secs_f64(),
            })
            .collect()
    }
}
