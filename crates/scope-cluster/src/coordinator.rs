//! The coordinator's side of the queue: submitting a run's items (an item already queued or
//! running is not queued twice: at most one item per subject, and JetStream's de-duplication by
//! `run:index:hash`), purging a cancelled run's items, the feed of results (each fetched from
//! the object store, acked only when the caller says it is committed), the workers'
//! heartbeats and the live maps of their episodes.
//!
//! Each acked result ends with a debug event `result timing` (what `scope bench cluster`
//! reads): `wait_ms` from the server taking the header to the coordinator holding it; `get_ms`
//! the object-store get and decode; `commit_ms` the rest until the ack is sent (the caller's
//! checks and store commit); `ack_ms` the ack until the server confirmed it.

use crate::link::{Follow, Link, LinkError};
use crate::shares::{Allocator, Grants, Patience};
use crate::wire::{
    LiveFrame, RESULT_HEADER, ResultHeader, WireError, WorkItem, WorkerBeat, decode_payload,
};
use async_nats::jetstream::{AckKind, Message, object_store::ObjectStore};
use futures_util::StreamExt as _;
use scope_core::config::ClusterConfig;
use scope_runtime::record::EpisodeRecord;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant, SystemTime};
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
        let consumer = self.link.results_consumer().await?;
        Ok(ResultFeed {
            messages: Follow::new(&consumer, RESULTS_IN_FLIGHT, "results").await?,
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

    /// The live maps of the episodes running on the workers as they come (core NATS; none is
    /// kept: [`crate::remote_live`]).
    ///
    /// # Errors
    /// [`LinkError::JetStream`] when the subscription is refused.
    pub async fn live_maps(&self) -> Result<async_nats::Subscriber, LinkError> {
        self.link
            .client
            .subscribe(self.link.names.live_all())
            .await
            .map_err(|e| LinkError::js("subscribe to live maps", e))
    }

    /// Reads a live map message of [`Coordinator::live_maps`].
    ///
    /// # Errors
    /// [`WireError::LiveMap`] when the payload is malformed ([`LiveFrame::decode`]) or names
    /// another run or episode than its subject.
    pub fn live_frame(&self, msg: &async_nats::Message) -> Result<LiveFrame, WireError> {
        let frame = LiveFrame::decode(&msg.payload)?;
        let subject = self
            .link
            .names
            .live(&frame.header.run, frame.header.episode);
        if msg.subject.as_str() != subject {
            return Err(WireError::LiveMap {
                message: format!(
                    "its header is of {subject}, it came on {}",
                    msg.subject.as_str()
                ),
            });
        }
        Ok(frame)
    }
}

/// Reads a heartbeat message.
///
/// # Errors
/// [`WireError::Json`].
pub fn beat_of(msg: &async_nats::Message) -> Result<WorkerBeat, WireError> {
    WorkerBeat::from_json(&msg.payload)
}

/// Results the server may hand the coordinator ahead of its commits: the next ones are in
/// hand while one commits (each is acked after its own commit; one held past the consumer's
/// ack wait comes again and is a duplicate the store refuses).
const RESULTS_IN_FLIGHT: usize = 8;

/// The coordinator's consumer of results: one continuous pull, so a result reaches the
/// coordinator without a request of its own.
pub struct ResultFeed {
    messages: Follow,
    objects: ObjectStore,
}

impl ResultFeed {
    /// The next result, waiting up to `wait`; `None` when none came.
    ///
    /// # Errors
    /// [`LinkError::JetStream`] when the pull fails or the feed ended (the consumer is gone):
    /// the caller makes a new feed ([`Coordinator::results`]).
    pub async fn next(&mut self, wait: Duration) -> Result<Option<Incoming>, LinkError> {
        Ok(self.messages.next(wait).await?.map(|msg| Incoming {
            header: header_of(&msg),
            wait_ms: waited_ms(&msg),
            in_hand: Instant::now(),
            get_ns: AtomicU64::new(0),
            msg,
            objects: self.objects.clone(),
        }))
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
    /// From the server taking the header to it being in hand (ms).
    wait_ms: f64,
    in_hand: Instant,
    /// How long [`Incoming::record`] took (ns).
    get_ns: AtomicU64,
}

/// A result message's header: in its [`RESULT_HEADER`] when the record is its payload, else
/// its payload.
fn header_of(msg: &Message) -> Result<ResultHeader, WireError> {
    match msg.headers.as_ref().and_then(|h| h.get(RESULT_HEADER)) {
        Some(v) => ResultHeader::from_json(v.as_str().as_bytes()),
        None => ResultHeader::from_json(&msg.payload),
    }
}

/// Milliseconds from the server taking `msg` to now (0 when its time is unknown).
fn waited_ms(msg: &Message) -> f64 {
    let Ok(info) = msg.info() else { return 0.0 };
    let now = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i128);
    (now - info.published.unix_timestamp_nanos()).max(0) as f64 / 1e6
}

impl std::fmt::Debug for Incoming {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Incoming")
            .field("header", &self.header)
            .finish_non_exhaustive()
    }
}

impl Incoming {
    /// The record with its images: the message's payload, or from the object store.
    ///
    /// # Errors
    /// A message naming the object (or the message) when it is missing or malformed.
    pub async fn record(&self) -> Result<EpisodeRecord, String> {
        let h = self.header.as_ref().map_err(ToString::to_string)?;
        let t0 = Instant::now();
        let rec = match &h.object {
            None => decode_payload(&self.msg.payload)
                .map_err(|e| format!("the result of {}/{}: {e}", h.run_id, h.index)),
            Some(name) => {
                let mut obj = self
                    .objects
                    .get(name)
                    .await
                    .map_err(|e| format!("result object {name}: {e}"))?;
                let mut bytes = Vec::new();
                obj.read_to_end(&mut bytes)
                    .await
                    .map_err(|e| format!("result object {name}: {e}"))?;
                decode_payload(&bytes).map_err(|e| format!("result object {name}: {e}"))
            }
        };
        self.get_ns
            .store(t0.elapsed().as_nanos() as u64, Ordering::Relaxed);
        rec
    }

    /// Acks the result (after the store commit, or to drop a duplicate) and removes its object.
    /// The ack is not awaited: a lost one brings the result again, and it is then a duplicate
    /// the store already has.
    ///
    /// # Errors
    /// [`LinkError::JetStream`] when the ack cannot be sent.
    pub async fn done(self) -> Result<(), LinkError> {
        let held_ms = self.in_hand.elapsed().as_secs_f64() * 1e3;
        let t_ack = Instant::now();
        self.msg
            .ack()
            .await
            .map_err(|e| LinkError::js("ack a result", e))?;
        if let Ok(h) = &self.header {
            let get_ms = self.get_ns.load(Ordering::Relaxed) as f64 / 1e6;
            tracing::debug!(
                run = %h.run_id,
                episode = h.index,
                worker = %h.worker,
                delivery = h.delivery,
                wait_ms = self.wait_ms,
                get_ms,
                commit_ms = (held_ms - get_ms).max(0.0),
                ack_ms = t_ack.elapsed().as_secs_f64() * 1e3,
                "result timing"
            );
        }
        if let Ok(ResultHeader {
            object: Some(name), ..
        }) = &self.header
            && let Err(e) = self.objects.delete(name).await
        {
            // It expires after cluster.result_ttl_s anyway.
            tracing::debug!(object = %name, error = %e, "result object not deleted");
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

/// Splits the VLM limits of every endpoint the workers report ([`crate::shares`]) until the
/// process ends: each heartbeat feeds the endpoint's [`Allocator`]; every
/// `cluster.heartbeat_s` a round of grants goes to the workers (`P.grants.<worker>`), in force
/// for three heartbeats unless renewed.
pub async fn share_limits(coord: Coordinator) {
    let cfg = coord.link.cfg.clone();
    let lease_s = 3.0 * cfg.heartbeat_s;
    let mut beats = loop {
        match coord.heartbeats().await {
            Ok(s) => break s,
            Err(e) => {
                tracing::warn!(error = %e, "cannot follow worker heartbeats; retrying");
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
        }
    };
    let mut allocs: std::collections::BTreeMap<String, (Allocator, f64)> = Default::default();
    // An earlier coordinator may have granted shares still in force when the streams were
    // there before this process connected.
    let successor = coord.link.existed;
    // Grants of this process are newer than any earlier coordinator's.
    let base = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64);
    let mut tick = tokio::time::interval(Duration::from_secs_f64(cfg.heartbeat_s));
    loop {
        let mut ticked = false;
        let round_now = tokio::select! {
            m = beats.next() => {
                let Some(m) = m else { return };
                let Ok(b) = beat_of(&m) else { continue };
                // A worker that joins, or that applied its latest grant (a share it gave up is
                // free now), gets the others' grants moving at once.
                let mut now = false;
                for e in &b.endpoints {
                    let (a, longest) = allocs.entry(e.key.clone()).or_insert_with(|| {
                        (Allocator::new(e.limits, base, successor), e.longest_call_s)
                    });
                    *longest = longest.max(e.longest_call_s);
                    let before = a.workers();
                    now |= a.observe(&b.worker, b.parallel, e);
                    now |= a.workers() > before;
                }
                now
            }
            _ = tick.tick() => {
                ticked = true;
                true
            }
        };
        // A round every heartbeat period, and grants at once (without a round's time passing)
        // when a worker starts using an endpoint (its calls wait for a grant) or gave up a
        // share another one waits for.
        if !round_now {
            continue;
        }
        let mut per: std::collections::BTreeMap<String, Grants> = Default::default();
        for (key, (a, longest)) in &mut allocs {
            let patience = Patience::of(cfg.heartbeat_s, lease_s, *longest);
            let grants = if ticked {
                a.round(patience)
            } else {
                a.regrant(patience)
            };
            for (w, g) in grants {
                per.entry(w)
                    .or_insert_with(|| Grants {
                        grants: Vec::new(),
                        lease_s,
                    })
                    .grants
                    .push((key.clone(), g));
            }
            let c = a.committed();
            metrics::gauge!("scope_cluster_vlm_committed", "endpoint" => key.clone(), "limit" => "max_concurrent")
                .set(f64::from(c.max_concurrent));
        }
        for (w, g) in per {
            let body = serde_json::to_vec(&g).unwrap_or_default();
            let subject = coord.link.names.grants(&w);
            if let Err(e) = coord.link.client.publish(subject, body.into()).await {
                tracing::debug!(worker = %w, error = %e, "grant not sent");
            }
        }
    }
}
