//! The coordinator's side of the queue: submitting a run's items (an item already queued or
//! running is not queued twice: at most one item per subject, and JetStream's de-duplication by
//! `run:index:hash`), purging a cancelled run's items, the feed of results (each fetched from
//! the object store, acked only when the caller says it is committed) and the workers'
//! heartbeats.

use crate::link::{Link, LinkError};
use crate::wire::{ResultHeader, WireError, WorkItem, WorkerBeat, decode_payload};
use async_nats::jetstream::{AckKind, Message, consumer::PullConsumer, object_store::ObjectStore};
use futures_util::StreamExt as _;
use scope_core::config::ClusterConfig;
use scope_runtime::record::EpisodeRecord;
use std::time::Duration;
use tokio::io::AsyncReadExt as _;

/// How a submission went.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Submitted {
    /// Items newly queued.
    pub queued: usize,
    /// Items that were in the queue already (queued or running since before).
    pub already: usize,
}

/// The coordinator's connection.
#[derive(Clone, Debug)]
pub struct Coordinator {
    link: Link,
}

impl Coordinator {
    /// Connects and makes sure the cluster's objects exist ([`Link::connect`]).
    ///
    /// # Errors
    /// [`LinkError`].
    pub async fn connect(url: &str, cfg: &ClusterConfig) -> Result<Self, LinkError> {
        Ok(Self {
            link: Link::connect(url, cfg).await?,
        })
    }

    /// The connection.
    pub fn link(&self) -> &Link {
        &self.link
    }

    /// Queues `items`.
    ///
    /// # Errors
    /// [`LinkError::JetStream`] when the stream does not take an item for another reason than
    /// that it holds it already.
    pub async fn submit(&self, items: &[WorkItem]) -> Result<Submitted, LinkError> {
        let mut out = Submitted::default();
        for item in items {
            let mut headers = async_nats::HeaderMap::new();
            headers.insert("Nats-Msg-Id", item.msg_id().as_str());
            let subject = self.link.names.item_subject(&item.run_id, item.index);
            let sent = self
                .link
                .js
                .publish_with_headers(subject, headers, item.to_json().into())
                .await
                .map_err(|e| {
                    LinkError::js(format!("queue item {}/{}", item.run_id, item.index), e)
                })?;
            match sent.await {
                Ok(ack) if ack.duplicate => out.already += 1,
                Ok(_) => out.queued += 1,
                // The stream keeps one item per subject: this one is queued or running.
                Err(e) if e.to_string().contains("per subject") => out.already += 1,
                Err(e) => {
                    return Err(LinkError::js(
                        format!("queue item {}/{}", item.run_id, item.index),
                        e,
                    ));
                }
            }
        }
        Ok(out)
    }

    /// Removes a run's queued items (running ones finish; their results are dropped by the
    /// caller if the run is no longer wanted). Returns how many were removed.
    ///
    /// # Errors
    /// [`LinkError::JetStream`].
    pub async fn purge_run(&self, run: &str) -> Result<u64, LinkError> {
        let n = &self.link.names;
        let stream = self
            .link
            .js
            .get_stream(n.work_stream())
            .await
            .map_err(|e| LinkError::js(format!("stream {}", n.work_stream()), e))?;
        let r = stream
            .purge()
            .filter(n.run_items(run))
            .await
            .map_err(|e| LinkError::js(format!("purge the items of {run}"), e))?;
        Ok(r.purged)
    }

    /// Items waiting in the queue or running (not yet acked by a worker), over every run.
    ///
    /// # Errors
    /// [`LinkError::JetStream`].
    pub async fn queue_depth(&self) -> Result<u64, LinkError> {
        let n = &self.link.names;
        let mut stream = self
            .link
            .js
            .get_stream(n.work_stream())
            .await
            .map_err(|e| LinkError::js(format!("stream {}", n.work_stream()), e))?;
        let info = stream
            .info()
            .await
            .map_err(|e| LinkError::js(format!("stream {}", n.work_stream()), e))?;
        Ok(info.state.messages)
    }

    /// The feed of results.
    ///
    /// # Errors
    /// [`LinkError::JetStream`].
    pub async fn results(&self) -> Result<ResultFeed, LinkError> {
        Ok(ResultFeed {
            consumer: self.link.results_consumer().await?,
            objects: self.link.objects().await?,
        })
    }

    /// The workers' heartbeats as they come (core NATS; none is kept).
    ///
    /// # Errors
    /// [`LinkError::JetStream`] when the subscription is refused.
    pub async fn heartbeats(&self) -> Result<async_nats::Subscriber, LinkError> {
        self.link
            .client
            .subscribe(self.link.names.heartbeats())
            .await
            .map_err(|e| LinkError::js("subscribe to worker heartbeats", e))
    }
}

/// Reads a heartbeat message.
///
/// # Errors
/// [`WireError::Json`].
pub fn beat_of(msg: &async_nats::Message) -> Result<WorkerBeat, WireError> {
    WorkerBeat::from_json(&msg.payload)
}

/// The coordinator's consumer of results.
pub struct ResultFeed {
    consumer: PullConsumer,
    objects: ObjectStore,
}

impl ResultFeed {
    /// The next result, waiting up to `wait`; `None` when none came.
    ///
    /// # Errors
    /// [`LinkError::JetStream`] when the server cannot be asked (the caller retries).
    pub async fn next(&mut self, wait: Duration) -> Result<Option<Incoming>, LinkError> {
        let mut batch = self
            .consumer
            .batch()
            .max_messages(1)
            .expires(wait)
            .messages()
            .await
            .map_err(|e| LinkError::js("fetch a result", e))?;
        match batch.next().await {
            Some(Ok(msg)) => Ok(Some(Incoming {
                header: ResultHeader::from_json(&msg.payload),
                msg,
                objects: self.objects.clone(),
            })),
            Some(Err(e)) => Err(LinkError::js("fetch a result", e)),
            None => Ok(None),
        }
    }
}

impl std::fmt::Debug for ResultFeed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ResultFeed").finish_non_exhaustive()
    }
}

/// One result, not yet acked.
pub struct Incoming {
    /// The header (an unreadable one is an error: [`Incoming::discard`] it).
    pub header: Result<ResultHeader, WireError>,
    msg: Message,
    objects: ObjectStore,
}

impl std::fmt::Debug for Incoming {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Incoming")
            .field("header", &self.header)
            .finish_non_exhaustive()
    }
}

impl Incoming {
    /// The record with its images, from the object store.
    ///
    /// # Errors
    /// A message naming the object when it is missing or malformed.
    pub async fn record(&self) -> Result<EpisodeRecord, String> {
        let h = self.header.as_ref().map_err(ToString::to_string)?;
        let mut obj = self
            .objects
            .get(&h.object)
            .await
            .map_err(|e| format!("result object {}: {e}", h.object))?;
        let mut bytes = Vec::new();
        obj.read_to_end(&mut bytes)
            .await
            .map_err(|e| format!("result object {}: {e}", h.object))?;
        decode_payload(&bytes).map_err(|e| format!("result object {}: {e}", h.object))
    }

    /// Acks the result (after the store commit, or to drop a duplicate) and removes its object.
    ///
    /// # Errors
    /// [`LinkError::JetStream`] when the ack is not confirmed (the result comes again and is
    /// then a duplicate).
    pub async fn done(self) -> Result<(), LinkError> {
        self.msg
            .double_ack()
            .await
            .map_err(|e| LinkError::js("ack a result", e))?;
        if let Ok(h) = &self.header
            && let Err(e) = self.objects.delete(&h.object).await
        {
            // It expires after cluster.result_ttl_s anyway.
            tracing::debug!(object = %h.object, error = %e, "result object not deleted");
        }
        Ok(())
    }

    /// Takes an unreadable result off the stream for good.
    pub async fn discard(self) {
        let _ = self.msg.ack_with(AckKind::Term).await;
    }

    /// Asks for the result again after `delay` (the store could not take it now).
    pub async fn later(self, delay: Duration) {
        let _ = self.msg.ack_with(AckKind::Nak(Some(delay))).await;
    }
}
