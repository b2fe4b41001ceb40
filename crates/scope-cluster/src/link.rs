//! The connection to NATS and the JetStream objects the cluster uses, named after
//! `cluster.prefix` (`P`):
//!
//! | object | name | what |
//! |---|---|---|
//! | work stream | `P_WORK`, subjects `P.work.<run>.<index>` | one item per planned episode; work-queue retention (an item leaves when a worker acks it), at most one item per subject, de-duplicated by `run:index:hash` |
//! | work consumer | `P_workers` (durable, pull) | shared by every worker; explicit acks, `ack_wait` = `cluster.ack_wait_s`, `max_deliver` = `cluster.max_deliveries + 1` (the last delivery only records the failure) |
//! | results stream | `P_RESULTS`, subjects `P.results.<run>` | one header per finished delivery; work-queue retention |
//! | results consumer | `P_coordinator` (durable, pull) | the coordinator's; acked after the store commit |
//! | object store | `P_RESULTS_OBJ` | a result too large for a message: its record and images; entries expire after `cluster.result_ttl_s` |
//! | images stream | `P_IMAGES`, subjects `P.images.<run>.<sha256>` | transcript images sent while their episode runs ([`crate::images`]); one message per subject, expiring after `cluster.result_ttl_s` |
//! | images consumer | `P_image_writer` (durable, pull) | the coordinator's; acked after the images are in the store |
//! | heartbeats | `P.workers.<id>` (core NATS) | a worker's [`crate::wire::WorkerBeat`] |
//! | live maps | `P.live.<run>.<index>` (core NATS) | a running episode's map as a [`crate::wire::LiveFrame`], at most every `cluster.live_map_interval_s` ([`crate::remote_live`]); none is kept |
//!
//! Everything is created if missing (idempotent: coordinator and workers may start in any
//! order). Only calls a 2.9 server knows are used (Debian's nats-server is 2.9.10).

use async_nats::jetstream::{self, consumer, object_store, stream};
use scope_core::config::ClusterConfig;
use std::time::Duration;

/// Errors talking to NATS.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The server cannot be reached or refused the connection (the token is never shown).
    #[error("cannot connect to NATS at {url}: {message}")]
    Connect {
        /// The server URL.
        url: String,
        /// Why.
        message: String,
    },
    /// A JetStream call failed.
    #[error("JetStream: {what}: {message}")]
    JetStream {
        /// What was being done.
        what: String,
        /// The server's or client's message.
        message: String,
    },
}

impl LinkError {
    pub(crate) fn js(what: impl Into<String>, e: impl std::fmt::Display) -> Self {
        LinkError::JetStream {
            what: what.into(),
            message: e.to_string(),
        }
    }
}

/// The names of the cluster's streams, consumers, bucket and subjects for one prefix.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Names {
    prefix: String,
}

impl Names {
    /// The names for `prefix` (`cluster.prefix`, already validated).
    pub fn new(prefix: &str) -> Self {
        Self {
            prefix: prefix.to_owned(),
        }
    }

    /// The work stream.
    pub fn work_stream(&self) -> String {
        format!("{}_WORK", self.prefix)
    }

    /// The workers' shared consumer.
    pub fn work_consumer(&self) -> String {
        format!("{}_workers", self.prefix)
    }

    /// The subject of one item.
    pub fn item_subject(&self, run: &str, index: u32) -> String {
        format!("{}.work.{}.{index}", self.prefix, run_token(run))
    }

    /// Every item subject of a run (for purging it).
    pub fn run_items(&self, run: &str) -> String {
        format!("{}.work.{}.*", self.prefix, run_token(run))
    }

    /// The results stream.
    pub fn results_stream(&self) -> String {
        format!("{}_RESULTS", self.prefix)
    }

    /// The coordinator's consumer of results.
    pub fn results_consumer(&self) -> String {
        format!("{}_coordinator", self.prefix)
    }

    /// The subject of a run's results.
    pub fn result_subject(&self, run: &str) -> String {
        format!("{}.results.{}", self.prefix, run_token(run))
    }

    /// The stream of transcript images sent ahead of their episodes' results.
    pub fn images_stream(&self) -> String {
        format!("{}_IMAGES", self.prefix)
    }

    /// The coordinator's consumer of images sent ahead.
    pub fn images_consumer(&self) -> String {
        format!("{}_image_writer", self.prefix)
    }

    /// The subject of one image of a run (its SHA-256 in hex): the stream keeps one message
    /// per subject, so an image sent twice is kept once.
    pub fn image_subject(&self, run: &str, hash: &str) -> String {
        format!(
            "{}.images.{}.{}",
            self.prefix,
            run_token(run),
            run_token(hash)
        )
    }

    /// The object-store bucket of results in transit.
    pub fn bucket(&self) -> String {
        format!("{}_RESULTS_OBJ", self.prefix)
    }

    /// The heartbeat subject of a worker.
    pub fn heartbeat(&self, worker: &str) -> String {
        format!("{}.workers.{}", self.prefix, run_token(worker))
    }

    /// The subject a worker's VLM share grants come on.
    pub fn grants(&self, worker: &str) -> String {
        format!("{}.grants.{}", self.prefix, run_token(worker))
    }

    /// Every worker's heartbeat.
    pub fn heartbeats(&self) -> String {
        format!("{}.workers.*", self.prefix)
    }

    /// The subject of one running episode's live maps.
    pub fn live(&self, run: &str, index: u32) -> String {
        format!("{}.live.{}.{index}", self.prefix, run_token(run))
    }

    /// Every live map of every run.
    pub fn live_all(&self) -> String {
        format!("{}.live.>", self.prefix)
    }
}

/// A run id as one subject token: kept when it is all `[A-Za-z0-9_-]`, else those characters
/// with `_` for the rest and 8 hex digits of the id's SHA-256 (so two ids never share a token).
pub fn run_token(run: &str) -> String {
    let plain = !run.is_empty()
        && run
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if plain {
        return run.to_owned();
    }
    use sha2::Digest as _;
    let digest = sha2::Sha256::digest(run.as_bytes());
    let clean: String = run
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect();
    format!("{clean}-{}", &scope_vlm::request::hex(&digest)[..8])
}

/// The object store, looked up once per connection.
#[derive(Clone, Default)]
struct ObjectsCache(std::sync::Arc<tokio::sync::OnceCell<object_store::ObjectStore>>);

impl std::fmt::Debug for ObjectsCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ObjectsCache")
    }
}

/// A connection to the cluster's server with its JetStream context and names.
#[derive(Clone, Debug)]
pub struct Link {
    /// The core NATS client (heartbeats).
    pub client: async_nats::Client,
    /// The JetStream context.
    pub js: jetstream::Context,
    /// The names for the configured prefix.
    pub names: Names,
    /// The settings it was made with.
    pub cfg: ClusterConfig,
    /// Whether this connection found the cluster's work stream already there (an earlier
    /// coordinator or worker made it), rather than creating it.
    pub existed: bool,
    objects: ObjectsCache,
}

impl Link {
    /// Connects to `url` (`nats://host:port`) with the token in the environment variable
    /// `cfg.token_env` (none when it is unset or empty) and makes sure the streams, the
    /// consumers and the bucket exist.
    ///
    /// # Errors
    /// [`LinkError::Connect`] when the server cannot be reached or refuses the token;
    /// [`LinkError::JetStream`] when JetStream is off or refuses a definition.
    pub async fn connect(url: &str, cfg: &ClusterConfig) -> Result<Self, LinkError> {
        let token = std::env::var(&cfg.token_env).ok().filter(|t| !t.is_empty());
        // The first connect fails fast (a wrong URL or token is an error to show); once
        // connected, the client reconnects for ever and JetStream calls wait for it.
        let mut opts = async_nats::ConnectOptions::new()
            .name("scope")
            .connection_timeout(Duration::from_secs(5))
            .max_reconnects(None);
        if let Some(t) = token {
            opts = opts.token(t);
        }
        let client = opts.connect(url).await.map_err(|e| LinkError::Connect {
            url: url.to_owned(),
            message: e.to_string(),
        })?;
        let js = jetstream::new(client.clone());
        let mut link = Self {
            client,
            js,
            names: Names::new(&cfg.prefix),
            cfg: cfg.clone(),
            existed: false,
            objects: ObjectsCache::default(),
        };
        link.existed = link.js.get_stream(link.names.work_stream()).await.is_ok();
        link.ensure().await?;
        Ok(link)
    }

    async fn ensure(&self) -> Result<(), LinkError> {
        let n = &self.names;
        let work = self
            .js
            .get_or_create_stream(stream::Config {
                name: n.work_stream(),
                subjects: vec![format!("{}.work.>", self.cfg.prefix)],
                retention: stream::RetentionPolicy::WorkQueue,
                discard: stream::DiscardPolicy::New,
                discard_new_per_subject: true,
                max_messages_per_subject: 1,
                duplicate_window: Duration::from_secs(120),
                ..Default::default()
            })
            .await
            .map_err(|e| LinkError::js(format!("stream {}", n.work_stream()), e))?;
        work.get_or_create_consumer(
            &n.work_consumer(),
            consumer::pull::Config {
                durable_name: Some(n.work_consumer()),
                ack_policy: consumer::AckPolicy::Explicit,
                ack_wait: Duration::from_secs_f64(self.cfg.ack_wait_s),
                max_deliver: i64::from(self.cfg.max_deliveries) + 1,
                ..Default::default()
            },
        )
        .await
        .map_err(|e| LinkError::js(format!("consumer {}", n.work_consumer()), e))?;
        let results = self
            .js
            .get_or_create_stream(stream::Config {
                name: n.results_stream(),
                subjects: vec![format!("{}.results.>", self.cfg.prefix)],
                retention: stream::RetentionPolicy::WorkQueue,
                ..Default::default()
            })
            .await
            .map_err(|e| LinkError::js(format!("stream {}", n.results_stream()), e))?;
        results
            .get_or_create_consumer(
                &n.results_consumer(),
                consumer::pull::Config {
                    durable_name: Some(n.results_consumer()),
                    ack_policy: consumer::AckPolicy::Explicit,
                    ack_wait: Duration::from_secs(60),
                    ..Default::default()
                },
            )
            .await
            .map_err(|e| LinkError::js(format!("consumer {}", n.results_consumer()), e))?;
        let images = self
            .js
            .get_or_create_stream(stream::Config {
                name: n.images_stream(),
                subjects: vec![format!("{}.images.>", self.cfg.prefix)],
                max_messages_per_subject: 1,
                max_age: Duration::from_secs_f64(self.cfg.result_ttl_s),
                ..Default::default()
            })
            .await
            .map_err(|e| LinkError::js(format!("stream {}", n.images_stream()), e))?;
        images
            .get_or_create_consumer(
                &n.images_consumer(),
                consumer::pull::Config {
                    durable_name: Some(n.images_consumer()),
                    ack_policy: consumer::AckPolicy::Explicit,
                    ack_wait: Duration::from_secs(60),
                    ..Default::default()
                },
            )
            .await
            .map_err(|e| LinkError::js(format!("consumer {}", n.images_consumer()), e))?;
        self.objects().await?;
        Ok(())
    }

    /// The object store of results in transit (created if missing).
    ///
    /// # Errors
    /// [`LinkError::JetStream`].
    pub async fn objects(&self) -> Result<object_store::ObjectStore, LinkError> {
        self.objects
            .0
            .get_or_try_init(|| self.open_objects())
            .await
            .cloned()
    }

    async fn open_objects(&self) -> Result<object_store::ObjectStore, LinkError> {
        let bucket = self.names.bucket();
        if let Ok(s) = self.js.get_object_store(&bucket).await {
            return Ok(s);
        }
        self.js
            .create_object_store(object_store::Config {
                bucket: bucket.clone(),
                max_age: Duration::from_secs_f64(self.cfg.result_ttl_s),
                ..Default::default()
            })
            .await
            .map_err(|e| LinkError::js(format!("object store {bucket}"), e))
    }

    /// The workers' consumer.
    ///
    /// # Errors
    /// [`LinkError::JetStream`].
    pub async fn work_consumer(&self) -> Result<consumer::PullConsumer, LinkError> {
        let n = &self.names;
        self.js
            .get_consumer_from_stream(&n.work_consumer(), &n.work_stream())
            .await
            .map_err(|e| LinkError::js(format!("consumer {}", n.work_consumer()), e))
    }

    /// The coordinator's consumer of images sent ahead.
    ///
    /// # Errors
    /// [`LinkError::JetStream`].
    pub async fn images_consumer(&self) -> Result<consumer::PullConsumer, LinkError> {
        let n = &self.names;
        self.js
            .get_consumer_from_stream(&n.images_consumer(), &n.images_stream())
            .await
            .map_err(|e| LinkError::js(format!("consumer {}", n.images_consumer()), e))
    }

    /// The coordinator's consumer of results.
    ///
    /// # Errors
    /// [`LinkError::JetStream`].
    pub async fn results_consumer(&self) -> Result<consumer::PullConsumer, LinkError> {
        let n = &self.names;
        self.js
            .get_consumer_from_stream(&n.results_consumer(), &n.results_stream())
            .await
            .map_err(|e| LinkError::js(format!("consumer {}", n.results_consumer()), e))
    }
}

/// One continuous pull of a consumer: the server hands over up to `in_flight` messages ahead
/// of their acks, so a message reaches the puller without a request of its own.
pub struct Follow {
    messages: consumer::pull::Stream,
    what: &'static str,
}

impl std::fmt::Debug for Follow {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Follow")
            .field("what", &self.what)
            .finish_non_exhaustive()
    }
}

impl Follow {
    /// Follows `consumer` (`what` names its messages in errors: "results", "images").
    ///
    /// # Errors
    /// [`LinkError::JetStream`].
    pub async fn new(
        consumer: &consumer::PullConsumer,
        in_flight: usize,
        what: &'static str,
    ) -> Result<Self, LinkError> {
        let messages = consumer
            .stream()
            .max_messages_per_batch(in_flight)
            .expires(Duration::from_secs(30))
            .heartbeat(Duration::from_secs(5))
            .messages()
            .await
            .map_err(|e| LinkError::js(format!("consume {what}"), e))?;
        Ok(Self { messages, what })
    }

    /// The next message, waiting up to `wait`; `None` when none came.
    ///
    /// # Errors
    /// [`LinkError::JetStream`] when the pull fails or ended (the consumer is gone): the
    /// caller follows anew.
    pub async fn next(&mut self, wait: Duration) -> Result<Option<jetstream::Message>, LinkError> {
        use futures_util::StreamExt as _;
        match tokio::time::timeout(wait, self.messages.next()).await {
            Err(_) => Ok(None),
            Ok(n) => self.read(n).map(Some),
        }
    }

    /// A message already here, without waiting (`None` when there is none now).
    pub fn ready(&mut self) -> Option<Result<jetstream::Message, LinkError>> {
        use futures_util::{FutureExt as _, StreamExt as _};
        let n = self.messages.next().now_or_never()?;
        Some(self.read(n))
    }

    fn read(
        &self,
        n: Option<Result<jetstream::Message, consumer::pull::MessagesError>>,
    ) -> Result<jetstream::Message, LinkError> {
        let what = self.what;
        match n {
            None => Err(LinkError::js(
                format!("fetch {what}"),
                format!("the {what} feed ended"),
            )),
            Some(Err(e)) => Err(LinkError::js(format!("fetch {what}"), e)),
            Some(Ok(m)) => Ok(m),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{Names, run_token};

    #[test]
    fn run_ids_become_single_distinct_tokens() {
        assert_eq!(run_token("scope-goat-s0-17"), "scope-goat-s0-17");
        let (a, b) = (run_token("a.b"), run_token("a_b"));
        assert!(a.starts_with("a_b-") && a.len() == 12, "{a}");
        assert_ne!(a, b);
        assert!(!run_token("x y*>").contains([' ', '*', '>', '.']));
        let n = Names::new("SCOPE");
        assert_eq!(n.item_subject("r1", 3), "SCOPE.work.r1.3");
        assert_eq!(n.run_items("r1"), "SCOPE.work.r1.*");
        assert_eq!(n.live("r1", 3), "SCOPE.live.r1.3");
        assert_eq!(n.live("a.b", 0), format!("SCOPE.live.{a}.0"));
        assert_eq!(n.live_all(), "SCOPE.live.>");
        assert_eq!(n.image_subject("r1", "ab12"), "SCOPE.images.r1.ab12");
    }
}
