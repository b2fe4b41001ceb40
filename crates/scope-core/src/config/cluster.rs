//! The evaluation cluster (`[cluster]`): how `scope serve --cluster` and `scope worker` use NATS
//! JetStream (DESIGN.md "Beyond one machine"; crate `scope-cluster`). The operator's settings:
//! a run cannot change them.

use super::{ConfigError, check};
use serde::{Deserialize, Serialize};

/// Settings of the coordinator and its workers. Both sides must agree on `prefix`; the lease
/// settings are the coordinator's (it creates the work consumer with them).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClusterConfig {
    /// Name of the environment variable holding the NATS token; unset or empty connects
    /// without one. The token is never logged, stored or sent anywhere but to the server.
    pub token_env: String,
    /// Prefix of every stream, consumer, bucket and subject the cluster uses (`[A-Z0-9_]`,
    /// 1–32 characters): two clusters on one server differ in it.
    pub prefix: String,
    /// A worker's lease on an item (seconds): JetStream redelivers an item whose worker has
    /// not renewed it for this long. Workers renew it every third of it while the episode runs.
    pub ack_wait_s: f64,
    /// Deliveries of an item before it is recorded failed (each worker that took it died or
    /// lost its lease), at least 1.
    pub max_deliveries: u32,
    /// How often a worker announces itself (seconds): the dashboard's worker list and
    /// `/metrics`; a worker silent for three periods is listed as lost.
    pub heartbeat_s: f64,
    /// Object-store entries (episode results in transit) older than this are dropped by the
    /// server (seconds): a bound on what a coordinator that died between commit and clean-up
    /// leaves behind.
    pub result_ttl_s: f64,
    /// How often a worker sends the live map of each running episode to the coordinator's
    /// dashboard (seconds; at most one PNG per episode per period, skipped while the previous
    /// one is still rendering). 0 sends none.
    pub live_map_interval_s: f64,
}

impl Default for ClusterConfig {
    fn default() -> Self {
        Self {
            token_env: "SCOPE_NATS_TOKEN".to_owned(),
            prefix: "SCOPE".to_owned(),
            ack_wait_s: 30.0,
            max_deliveries: 3,
            heartbeat_s: 2.0,
            result_ttl_s: 7.0 * 24.0 * 3600.0,
            live_map_interval_s: 1.0,
        }
    }
}

impl ClusterConfig {
    /// Checks the cluster settings.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the offending key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check(
            "cluster.token_env",
            format!("{:?}", self.token_env),
            !self.token_env.trim().is_empty(),
            "must name an environment variable",
        )?;
        check(
            "cluster.prefix",
            format!("{:?}", self.prefix),
            (1..=32).contains(&self.prefix.len())
                && self
                    .prefix
                    .bytes()
                    .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit() || b == b'_'),
            "must be 1–32 characters of A-Z, 0-9 and _",
        )?;
        check(
            "cluster.ack_wait_s",
            self.ack_wait_s,
            self.ack_wait_s.is_finite() && (1.0..=3600.0).contains(&self.ack_wait_s),
            "must be in 1..=3600 seconds",
        )?;
        check(
            "cluster.max_deliveries",
            self.max_deliveries,
            (1..=100).contains(&self.max_deliveries),
            "must be in 1..=100",
        )?;
        check(
            "cluster.heartbeat_s",
            self.heartbeat_s,
            self.heartbeat_s.is_finite() && (0.1..=600.0).contains(&self.heartbeat_s),
            "must be in 0.1..=600 seconds",
        )?;
        check(
            "cluster.result_ttl_s",
            self.result_ttl_s,
            self.result_ttl_s.is_finite() && self.result_ttl_s >= 60.0,
            "must be at least 60 seconds",
        )?;
        check(
            "cluster.live_map_interval_s",
            self.live_map_interval_s,
            self.live_map_interval_s == 0.0
                || (self.live_map_interval_s.is_finite()
                    && (0.05..=3600.0).contains(&self.live_map_interval_s)),
            "must be 0 (no remote live maps) or in 0.05..=3600 seconds",
        )
    }
}

#[cfg(test)]
mod tests {
    use super::ClusterConfig;

    #[test]
    fn live_map_interval_is_zero_or_a_sane_period() {
        let with = |s: f64| ClusterConfig {
            live_map_interval_s: s,
            ..ClusterConfig::default()
        };
        assert_eq!(ClusterConfig::default().live_map_interval_s, 1.0);
        for ok in [0.0, 0.05, 1.0, 3600.0] {
            assert!(with(ok).validate().is_ok(), "{ok}");
        }
        for bad in [-1.0, 0.01, 3601.0, f64::NAN, f64::INFINITY] {
            let e = with(bad).validate().unwrap_err().to_string();
            assert!(e.contains("cluster.live_map_interval_s"), "{bad}: {e}");
        }
    }
}
