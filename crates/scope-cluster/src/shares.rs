//! Cluster-wide VLM limits: the coordinator splits each endpoint's limits (`max_concurrent`,
//! requests and tokens per minute of one `[vlm]` setting) into shares, one per worker that
//! uses the endpoint, in proportion to the workers' `--parallel`, and rebalances them as
//! workers join and leave. Chosen over a JetStream key-value token bucket because it costs
//! nothing per call (a bucket is a compare-and-set round trip per call, contended by every
//! worker) and keeps working while the coordinator is away (shares stay in force for their
//! lease).
//!
//! The invariant, per endpoint and per limit: the shares that may be in use never add up to
//! more than the limit. A worker's share may be in use from the moment a grant is sent until
//! the worker reports it applied a smaller one and, for `max_concurrent`, that its calls in
//! flight fit in it. So the [`Allocator`] shrinks a share at once but counts the old one until
//! that report, and grows a share only into what is free. A worker applies a grant when it
//! arrives and drops its share to zero when no grant has renewed it for the lease; the
//! coordinator forgets a silent worker (freeing its share) only a heartbeat after that lease.
//!
//! A limit smaller than the number of workers cannot give each a slot: the remainder of the
//! split rotates over the workers each round, so none waits for ever.

use scope_vlm::gateway::LimitShare;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// A grant to one worker for one endpoint.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Grant {
    /// Increases with every change of this worker's share of this endpoint.
    pub epoch: u64,
    /// The share.
    pub share: LimitShare,
}

/// What a worker reports about one endpoint in its heartbeat.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EndpointUse {
    /// The endpoint: a hash of its `[vlm]` settings ([`endpoint_key`]).
    pub key: String,
    /// The endpoint's limits as configured.
    pub limits: LimitShare,
    /// The epoch of the grant it applies (0: none yet, or lapsed).
    pub epoch: u64,
    /// The share it applies (what a restarted coordinator learns outstanding grants from).
    #[serde(default)]
    pub share: LimitShare,
    /// Calls in flight now.
    pub in_flight: u32,
    /// The longest one call attempt may run (seconds: the gateway's attempt timeout): how
    /// long a silent worker's calls may outlive its lease.
    #[serde(default)]
    pub longest_call_s: f64,
}

/// The grants a coordinator sends one worker each round (`P.grants.<worker>`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Grants {
    /// Per endpoint key, the worker's grant.
    pub grants: Vec<(String, Grant)>,
    /// How long the grants stay in force without a renewal (seconds).
    pub lease_s: f64,
}

/// The key of an endpoint: 16 hex digits of the SHA-256 of its `[vlm]` settings as TOML.
pub fn endpoint_key(vlm_toml: &str) -> String {
    use sha2::Digest as _;
    scope_vlm::request::hex(&sha2::Sha256::digest(vlm_toml.as_bytes()))[..16].to_owned()
}

#[derive(Clone, Debug)]
struct Slot {
    weight: u32,
    /// The share it reported applied.
    settled: LimitShare,
    /// The latest grant sent, if it has not reported it applied yet.
    pending: Option<Grant>,
    /// Per limit, the largest of `settled` and every grant sent since: what it may apply.
    peak: LimitShare,
    /// The epoch of the latest grant sent.
    epoch: u64,
    in_flight: u32,
    /// The allocator's round when it was last heard from.
    seen: u64,
}

fn max_share(a: LimitShare, b: LimitShare) -> LimitShare {
    LimitShare {
        max_concurrent: a.max_concurrent.max(b.max_concurrent),
        requests_per_minute: a.requests_per_minute.max(b.requests_per_minute),
        tokens_per_minute: a.tokens_per_minute.max(b.tokens_per_minute),
    }
}

impl Slot {
    /// What it may be using: the largest share it may apply, and its calls in flight.
    fn committed(&self) -> LimitShare {
        LimitShare {
            max_concurrent: self.peak.max_concurrent.max(self.in_flight),
            ..self.peak
        }
    }

    fn current(&self) -> Grant {
        self.pending.unwrap_or(Grant {
            epoch: self.epoch,
            share: self.settled,
        })
    }
}

/// How long the allocator waits on a silent worker, in rounds (heartbeat periods).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Patience {
    /// A worker heard from within this many rounds gets renewals and its part of the limits.
    pub renew_within: u64,
    /// A worker not heard from for this many rounds is forgotten and its share freed. It must
    /// cover `renew_within`, the worker's lease (after which it starts no call) and the
    /// longest a call it started can still run (the gateway's attempt timeout).
    pub forget_after: u64,
}

impl Patience {
    /// The patience for a heartbeat period, a worker's lease and the longest call (seconds).
    pub fn of(heartbeat_s: f64, lease_s: f64, longest_call_s: f64) -> Self {
        let rounds = |s: f64| (s / heartbeat_s.max(1e-3)).ceil().max(0.0) as u64;
        let renew_within = 2;
        Self {
            renew_within,
            forget_after: renew_within + rounds(lease_s) + rounds(longest_call_s) + 2,
        }
    }
}

/// The shares of one endpoint's limits.
#[derive(Clone, Debug)]
pub struct Allocator {
    limits: LimitShare,
    slots: BTreeMap<String, Slot>,
    round: u64,
    /// Its grants' epochs start above this: above every earlier coordinator's.
    base: u64,
    /// Whether an earlier coordinator may have granted shares still in force.
    successor: bool,
}

fn sum(slots: &BTreeMap<String, Slot>, f: impl Fn(&LimitShare) -> u32) -> u64 {
    slots.values().map(|s| u64::from(f(&s.committed()))).sum()
}

fn parts(l: &LimitShare) -> [u32; 3] {
    [l.max_concurrent, l.requests_per_minute, l.tokens_per_minute]
}

fn of_parts(p: [u32; 3]) -> LimitShare {
    LimitShare {
        max_concurrent: p[0],
        requests_per_minute: p[1],
        tokens_per_minute: p[2],
    }
}

/// `total` split over `weights` in proportion, floors first, the remainder one by one starting
/// at `offset` (rotating) — the parts sum to `total`.
fn split(total: u32, weights: &[u32], offset: usize) -> Vec<u32> {
    let n = weights.len();
    if n == 0 {
        return Vec::new();
    }
    let wsum: u64 = weights.iter().map(|&w| u64::from(w.max(1))).sum();
    let mut out: Vec<u32> = weights
        .iter()
        .map(|&w| (u64::from(total) * u64::from(w.max(1)) / wsum) as u32)
        .collect();
    let mut rest = total - out.iter().sum::<u32>();
    let mut i = offset % n;
    while rest > 0 {
        out[i] += 1;
        rest -= 1;
        i = (i + 1) % n;
    }
    out
}

impl Allocator {
    /// An endpoint with `limits` and no workers yet, whose grants' epochs start above `base`
    /// (a coordinator passes its start time in microseconds, so a restarted coordinator's
    /// grants are newer than the ones of the process before it). A `successor` (a coordinator
    /// that found the cluster's streams already there, so an earlier one may have granted
    /// shares still in force) renews and shrinks but grows no share for its first
    /// `renew_within + 1` rounds: until every live worker has reported what it applies, what
    /// is free is not known.
    pub fn new(limits: LimitShare, base: u64, successor: bool) -> Self {
        Self {
            limits,
            slots: BTreeMap::new(),
            round: 0,
            base,
            successor,
        }
    }

    /// The endpoint's limits.
    pub fn limits(&self) -> LimitShare {
        self.limits
    }

    /// A heartbeat of `worker` (weight: its `--parallel`) for this endpoint: the grant it
    /// applies and its calls in flight. What it reports applying counts as in use (a grant of
    /// an earlier coordinator included) until it reports this allocator's latest grant. Returns
    /// whether this beat reports that grant applied for the first time (what the worker held
    /// beyond it may now go to others: worth a [`Allocator::regrant`] at once).
    pub fn observe(&mut self, worker: &str, weight: u32, used: &EndpointUse) -> bool {
        let (round, base) = (self.round, self.base);
        let slot = self.slots.entry(worker.to_owned()).or_insert(Slot {
            weight,
            settled: used.share,
            pending: None,
            peak: used.share,
            epoch: base,
            in_flight: used.in_flight,
            seen: round,
        });
        slot.weight = weight;
        slot.in_flight = used.in_flight;
        slot.seen = round;
        match slot.pending {
            Some(p) if used.epoch >= p.epoch => {
                // It applies the latest grant and ignores older ones from now on.
                slot.settled = p.share;
                slot.peak = p.share;
                slot.pending = None;
                true
            }
            _ => {
                slot.peak = max_share(slot.peak, used.share);
                false
            }
        }
    }

    /// One round: forgets the workers silent for longer than `patience.forget_after`, moves
    /// the share of every worker heard from recently towards its fair part (shrinking at once,
    /// growing only into what no worker may be using) and returns their grants, changed or
    /// not (resending renews the lease). Silent workers get nothing and keep what they hold
    /// until forgotten.
    pub fn round(&mut self, patience: Patience) -> Vec<(String, Grant)> {
        self.round += 1;
        self.regrant(patience)
    }

    /// A round's grants without the time of a round passing (the coordinator's answer to a
    /// worker that just started using the endpoint: its calls wait for a grant).
    pub fn regrant(&mut self, patience: Patience) -> Vec<(String, Grant)> {
        let now = self.round;
        self.slots
            .retain(|_, s| now.saturating_sub(s.seen) <= patience.forget_after);
        let live: Vec<String> = self
            .slots
            .iter()
            .filter(|(_, s)| now.saturating_sub(s.seen) <= patience.renew_within)
            .map(|(id, _)| id.clone())
            .collect();
        let weights: Vec<u32> = live.iter().map(|id| self.slots[id].weight).collect();
        let limit = parts(&self.limits);
        let targets: Vec<Vec<u32>> = limit
            .iter()
            .map(|&t| split(t, &weights, now as usize))
            .collect();
        // Shrinks first (they free nothing until reported), then growth into what is free,
        // once every live worker has reported.
        let settled_in = !self.successor || now > patience.renew_within + 1;
        for grow in [false, true] {
            for (k, id) in live.iter().enumerate() {
                let free: Vec<u64> = (0..3)
                    .map(|c| u64::from(limit[c]).saturating_sub(sum(&self.slots, |l| parts(l)[c])))
                    .collect();
                let Some(slot) = self.slots.get_mut(id) else {
                    continue;
                };
                let have = parts(&slot.current().share);
                let mut next = have;
                for c in 0..3 {
                    let want = targets[c][k];
                    if want < have[c] {
                        next[c] = want;
                    } else if grow && settled_in && want > have[c] {
                        next[c] = have[c] + (u64::from(want - have[c]).min(free[c]) as u32);
                    }
                }
                if next != have {
                    slot.epoch += 1;
                    let share = of_parts(next);
                    slot.pending = Some(Grant {
                        epoch: slot.epoch,
                        share,
                    });
                    slot.peak = max_share(slot.peak, share);
                }
            }
        }
        live.into_iter()
            .filter_map(|id| {
                let g = self.slots.get(&id)?.current();
                Some((id, g))
            })
            .collect()
    }

    /// What the workers may be using now, summed (never above the limits).
    pub fn committed(&self) -> LimitShare {
        LimitShare {
            max_concurrent: sum(&self.slots, |l| l.max_concurrent) as u32,
            requests_per_minute: sum(&self.slots, |l| l.requests_per_minute) as u32,
            tokens_per_minute: sum(&self.slots, |l| l.tokens_per_minute) as u32,
        }
    }

    /// Workers holding a share.
    pub fn workers(&self) -> usize {
        self.slots.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn limits() -> LimitShare {
        LimitShare {
            max_concurrent: 5,
            requests_per_minute: 120,
            tokens_per_minute: 0,
        }
    }

    /// Rounds of the simulation: renewals for 1 silent round, a lease of 2 rounds, calls that
    /// end at most 2 rounds after the lease lapsed.
    const LEASE: u64 = 2;
    const LONGEST_CALL: u64 = 2;
    const PATIENCE: Patience = Patience {
        renew_within: 1,
        forget_after: 1 + LEASE + LONGEST_CALL + 2,
    };

    fn use_(epoch: u64, in_flight: u32) -> EndpointUse {
        EndpointUse {
            key: "k".into(),
            limits: limits(),
            epoch,
            share: LimitShare::default(),
            in_flight,
            longest_call_s: 1.0,
        }
    }

    #[test]
    fn split_sums_to_the_total_and_rotates_the_remainder() {
        assert_eq!(split(5, &[1, 1, 1], 0), vec![2, 2, 1]);
        assert_eq!(split(5, &[1, 1, 1], 1), vec![1, 2, 2]);
        assert_eq!(split(2, &[1, 1, 1], 2), vec![1, 0, 1]);
        assert_eq!(split(10, &[1, 4], 0), vec![2, 8]);
        assert!(split(3, &[], 0).is_empty());
        assert_eq!(endpoint_key("a").len(), 16);
        assert_ne!(endpoint_key("a"), endpoint_key("b"));
    }

    #[test]
    fn a_joining_worker_gets_its_part_only_after_the_others_gave_theirs_back() {
        let mut a = Allocator::new(limits(), 0, true);
        // A successor grows nothing until every live worker had its chance to report.
        for _ in 0..=PATIENCE.renew_within {
            a.observe("w1", 1, &use_(0, 0));
            assert_eq!(a.round(PATIENCE)[0].1.share.max_concurrent, 0);
        }
        a.observe("w1", 1, &use_(0, 0));
        let g = a.round(PATIENCE);
        assert_eq!(g[0].1.share.max_concurrent, 5);
        a.observe("w1", 1, &use_(g[0].1.epoch, 5));
        a.observe("w2", 1, &use_(0, 0));
        let g = a.round(PATIENCE);
        let (w1, w2) = (g[0].1, g[1].1);
        assert!(w1.share.max_concurrent < 5, "w1 shrinks");
        assert_eq!(
            w2.share.max_concurrent, 0,
            "w2 waits while w1 may still use 5"
        );
        // w1 applied its smaller share but still has 5 calls out: still nothing for w2.
        a.observe("w1", 1, &use_(w1.epoch, 5));
        a.observe("w2", 1, &use_(0, 0));
        let g = a.round(PATIENCE);
        assert_eq!(g[1].1.share.max_concurrent, 0);
        // Its calls returned: w2 gets the rest.
        a.observe("w1", 1, &use_(w1.epoch, 1));
        a.observe("w2", 1, &use_(0, 0));
        let g = a.round(PATIENCE);
        assert_eq!(
            g[0].1.share.max_concurrent + g[1].1.share.max_concurrent,
            5,
            "{g:?}"
        );
        assert!(g[1].1.share.max_concurrent > 0);
        // w1 goes silent: no renewal, and once forgotten its share is w2's.
        let mut last = Vec::new();
        for _ in 0..=PATIENCE.forget_after {
            let e = a.slots["w2"].current().epoch;
            a.observe("w2", 1, &use_(e, 0));
            last = a.round(PATIENCE);
        }
        assert_eq!(a.workers(), 1);
        assert_eq!(last.len(), 1);
        let e = a.slots["w2"].current().epoch;
        a.observe("w2", 1, &use_(e, 0));
        let g = a.round(PATIENCE);
        assert_eq!(g[0].1.share.max_concurrent, 5);
    }

    /// A simulated worker: the grant it applies, the one on its way, and its calls.
    #[derive(Clone, Debug, Default)]
    struct Sim {
        alive: bool,
        applied: Option<Grant>,
        inbox: Option<Grant>,
        /// Rounds since it last applied a grant.
        since: u64,
        in_flight: u32,
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        /// Workers join, die, go silent, get grants late or never, take and return calls, in
        /// any order: the calls in flight over all workers, and the rates they apply, never
        /// exceed the limits.
        #[test]
        fn the_workers_never_use_more_than_the_limits(
            events in prop::collection::vec((0u8..8, 0usize..4, 1u32..4), 1..300)
        ) {
            let l = limits();
            let mut restarts = 0u64;
            let mut since_restart = 0u64;
            let mut a = Allocator::new(l, 0, false);
            let mut sims: Vec<Sim> = vec![Sim::default(); 4];
            let mut weights = [1u32; 4];
            for (ev, w, x) in events {
                match ev {
                    0 => {
                        if !sims[w].alive {
                            sims[w] = Sim { alive: true, ..Sim::default() };
                            weights[w] = x;
                        }
                    }
                    1 => sims[w] = Sim::default(), // dies; its calls end with it
                    2 => {
                        // The grant on its way arrives (an older one than applied is ignored).
                        if let Some(g) = sims[w].inbox.take()
                            && sims[w].applied.is_none_or(|a| g.epoch > a.epoch)
                        {
                            sims[w].applied = Some(g);
                            sims[w].since = 0;
                        }
                    }
                    3 => {
                        let cap = sims[w].applied.map_or(0, |g| g.share.max_concurrent);
                        if sims[w].alive && sims[w].in_flight < cap {
                            sims[w].in_flight += 1;
                        }
                    }
                    4 => sims[w].in_flight = sims[w].in_flight.saturating_sub(1),
                    5 => {
                        if sims[w].alive {
                            let used = EndpointUse {
                                epoch: sims[w].applied.map_or(0, |g| g.epoch),
                                share: sims[w].applied.map(|g| g.share).unwrap_or_default(),
                                ..use_(0, sims[w].in_flight)
                            };
                            // A beat that settles a grant is answered at once.
                            if a.observe(&format!("w{w}"), weights[w], &used) {
                                for (to, g) in a.regrant(PATIENCE) {
                                    let k: usize = to[1..].parse().unwrap();
                                    if sims[k].alive {
                                        sims[k].inbox = Some(g);
                                    }
                                }
                            }
                        }
                    }
                    6 if x == 1 => {
                        // The coordinator dies and restarts: it remembers nothing, and grants
                        // of the old one may still be on their way.
                        restarts += 1;
                        a = Allocator::new(l, restarts * 1_000_000, true);
                        since_restart = 0;
                    }
                    6 if x == 2 => {
                        // Grants at once, as the coordinator answers a beat that joined or
                        // settled a grant: they replace one still on its way (the worker
                        // applies only newer epochs, so skipping the older one is a case of
                        // delivering both).
                        for (to, g) in a.regrant(PATIENCE) {
                            let k: usize = to[1..].parse().unwrap();
                            if sims[k].alive {
                                sims[k].inbox = Some(g);
                            }
                        }
                    }
                    _ => {
                        // A round: a grant not delivered by now is lost; leases age.
                        for s in sims.iter_mut().filter(|s| s.alive) {
                            s.inbox = None;
                            s.since += 1;
                            if s.since > LEASE {
                                s.applied = None; // lapsed: starts no call
                            }
                            if s.since > LEASE + LONGEST_CALL {
                                s.in_flight = 0; // its last calls timed out
                            }
                        }
                        for (to, g) in a.round(PATIENCE) {
                            let k: usize = to[1..].parse().unwrap();
                            if sims[k].alive {
                                sims[k].inbox = Some(g);
                            }
                        }
                        // Live workers beat every round while a new coordinator takes over
                        // (the assumption: no worker is cut off from NATS across a restart);
                        // their beats of this round come after its grants went out.
                        if since_restart <= PATIENCE.renew_within {
                            for (k, sm) in sims.iter().enumerate().filter(|(_, s)| s.alive) {
                                let used = EndpointUse {
                                    epoch: sm.applied.map_or(0, |g| g.epoch),
                                    share: sm.applied.map(|g| g.share).unwrap_or_default(),
                                    ..use_(0, sm.in_flight)
                                };
                                a.observe(&format!("w{k}"), weights[k], &used);
                            }
                        }
                        since_restart += 1;
                    }
                }
                let calls: u32 = sims.iter().map(|s| s.in_flight).sum();
                prop_assert!(calls <= l.max_concurrent, "{calls} calls in flight: {sims:?}");
                let rpm: u32 = sims
                    .iter()
                    .map(|s| s.applied.map_or(0, |g| g.share.requests_per_minute))
                    .sum();
                prop_assert!(rpm <= l.requests_per_minute, "{rpm} requests per minute");
                let c = a.committed();
                prop_assert!(c.max_concurrent <= l.max_concurrent);
                prop_assert!(c.requests_per_minute <= l.requests_per_minute);
            }
        }
    }
}
