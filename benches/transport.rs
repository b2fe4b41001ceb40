//! Transport benchmarks: handing a frame from one thread to another.
//!
//! Four ways to hand over a payload of 64 B and of 11 468 800 B (1280² RGB + f32 depth, as a
//! blob channel payload of exactly that size), each time to a receiver thread that waits on a
//! tokio current-thread runtime, touches the header and acknowledges through an atomic the
//! sender spins on:
//!
//! (a) `in place`: iceoryx2 loan, write 8 bytes (the renderer has already written the frame in
//!     place, so that is not part of the handoff), send; the receiver wakes through `AsyncFd`;
//! (b) `memcpy`: the same, but the payload is copied into the loan from a `Vec`;
//! (c) `Arc`: an `Arc<Vec<u8>>` through a tokio mpsc;
//! (d) `clone`: a cloned `Vec<u8>` through a tokio mpsc — the baseline.
//!
//! Plus the in-place handoff of a real frame-channel sample (1280², incl. the instance plane:
//! 18 MB), and the cost of a loan alone (`assume_init`, no write) against a loan that zeroes the
//! payload (what iceoryx2's `loan_slice` would do). A table of medians and ratios against (d)
//! is printed at the end. Run with `cargo bench --bench transport`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // a bench fails loudly on a broken setup

use criterion::Criterion;
use scope_core::PinholeIntrinsics;
use scope_core::Pose;
use scope_core::config::TransportConfig;
use scope_runtime::transport::{
    BlobPublisher, BlobSubscriber, FrameHeader, FramePublisher, FrameSubscriber, TransportNode,
    remove_leftovers,
};
use std::hint::black_box;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// 1280² pixels × (3 B RGB + 4 B depth).
const FRAME_BYTES: usize = 1280 * 1280 * 7;
/// The small payload.
const SMALL_BYTES: usize = 64;
/// The sequence number that tells a receiver to stop.
const STOP: u64 = u64::MAX;
/// Handoffs timed one by one for the median table.
const TABLE_ITERS: usize = 300;

/// The sender's side of one way of handing over a payload.
trait Handoff {
    /// Hands over payload number `seq` and returns once the receiver has acknowledged it.
    fn handoff(&mut self, seq: u64);
}

fn header(seq: u64) -> FrameHeader {
    let k = PinholeIntrinsics::from_hfov(1280, 1280, 90.0).unwrap();
    FrameHeader::new(seq, 0, 0, 0, 1, &Pose::identity(), &k)
}

fn wait_ack(ack: &AtomicU64, seq: u64) {
    while ack.load(Ordering::Acquire) != seq {
        std::hint::spin_loop();
    }
}

fn receiver_thread<F, Fut>(body: F) -> JoinHandle<()>
where
    F: FnOnce() -> Fut + Send + 'static,
    Fut: std::future::Future<Output = ()>,
{
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(body());
    })
}

/// (a) and (b): iceoryx2 blob channel; `copy_from` is the Vec copied into the loan for (b).
struct Iceoryx {
    publisher: BlobPublisher<FrameHeader>,
    ack: Arc<AtomicU64>,
    copy_from: Option<Vec<u8>>,
    len: usize,
    receiver: Option<JoinHandle<()>>,
}

impl Iceoryx {
    fn new(node: &TransportNode, name: &str, len: usize, copy: bool) -> Self {
        let (publisher, subscriber) = node
            .blob_channel::<FrameHeader>(name, len, &TransportConfig::default())
            .unwrap();
        let ack = Arc::new(AtomicU64::new(STOP - 1));
        let receiver = Some(Self::receiver(subscriber, ack.clone()));
        Self {
            publisher,
            ack,
            copy_from: copy.then(|| (0..len).map(|i| (i % 251) as u8).collect()),
            len,
            receiver,
        }
    }

    fn receiver(
        mut subscriber: BlobSubscriber<FrameHeader>,
        ack: Arc<AtomicU64>,
    ) -> JoinHandle<()> {
        receiver_thread(move || async move {
            loop {
                let sample = subscriber.recv().await.unwrap();
                let seq = black_box(sample.header().seq);
                drop(sample);
                if seq == STOP {
                    return;
                }
                ack.store(seq, Ordering::Release);
            }
        })
    }
}

impl Handoff for Iceoryx {
    fn handoff(&mut self, seq: u64) {
        let mut loan = self.publisher.loan(header(seq), self.len).unwrap();
        match &self.copy_from {
            Some(src) => loan.bytes().copy_from_slice(src),
            None => loan.bytes()[..8].copy_from_slice(&seq.to_le_bytes()),
        }
        loan.send().unwrap();
        wait_ack(&self.ack, seq);
    }
}

impl Drop for Iceoryx {
    fn drop(&mut self) {
        self.publisher
            .loan(header(STOP), 8)
            .unwrap()
            .send()
            .unwrap();
        if let Some(r) = self.receiver.take() {
            r.join().unwrap();
        }
    }
}

/// The in-place handoff of a full frame-channel sample (1280², all three planes).
struct FrameInPlace {
    publisher: FramePublisher,
    ack: Arc<AtomicU64>,
    receiver: Option<JoinHandle<()>>,
}

impl FrameInPlace {
    fn new(node: &TransportNode) -> Self {
        let (publisher, mut subscriber): (FramePublisher, FrameSubscriber) = node
            .frame_channel("bench/frames", 1280, 1280, &TransportConfig::default())
            .unwrap();
        let ack = Arc::new(AtomicU64::new(STOP - 1));
        let ack2 = ack.clone();
        let receiver = Some(receiver_thread(move || async move {
            loop {
                let frame = subscriber.recv().await.unwrap();
                let seq = black_box(frame.header().seq);
                black_box(frame.depth_m()[0]);
                drop(frame);
                if seq == STOP {
                    return;
                }
                ack2.store(seq, Ordering::Release);
            }
        }));
        Self {
            publisher,
            ack,
            receiver,
        }
    }
}

impl Handoff for FrameInPlace {
    fn handoff(&mut self, seq: u64) {
        let mut loan = self.publisher.loan(header(seq)).unwrap();
        loan.buffers().depth_m[0] = seq as f32;
        loan.send().unwrap();
        wait_ack(&self.ack, seq);
    }
}

impl Drop for FrameInPlace {
    fn drop(&mut self) {
        self.publisher.loan(header(STOP)).unwrap().send().unwrap();
        if let Some(r) = self.receiver.take() {
            r.join().unwrap();
        }
    }
}

/// (c) and (d): a tokio mpsc of `(seq, payload)`.
struct Mpsc<T: Send + 'static> {
    tx: Option<tokio::sync::mpsc::Sender<(u64, T)>>,
    ack: Arc<AtomicU64>,
    make: Box<dyn FnMut() -> T>,
    receiver: Option<JoinHandle<()>>,
}

impl<T: Send + AsRef<[u8]> + 'static> Mpsc<T> {
    fn new(make: Box<dyn FnMut() -> T>) -> Self {
        let (tx, mut rx) = tokio::sync::mpsc::channel::<(u64, T)>(8);
        let ack = Arc::new(AtomicU64::new(STOP - 1));
        let ack2 = ack.clone();
        let receiver = Some(receiver_thread(move || async move {
            while let Some((seq, payload)) = rx.recv().await {
                black_box(payload.as_ref()[0]);
                drop(payload);
                ack2.store(seq, Ordering::Release);
            }
        }));
        Self {
            tx: Some(tx),
            ack,
            make,
            receiver,
        }
    }
}

impl<T: Send + 'static> Handoff for Mpsc<T> {
    fn handoff(&mut self, seq: u64) {
        let payload = (self.make)();
        self.tx
            .as_ref()
            .unwrap()
            .blocking_send((seq, payload))
            .unwrap();
        wait_ack(&self.ack, seq);
    }
}

impl<T: Send + 'static> Drop for Mpsc<T> {
    fn drop(&mut self) {
        self.tx.take();
        if let Some(r) = self.receiver.take() {
            r.join().unwrap();
        }
    }
}

/// Wraps a `Vec` so `Arc<Vec<u8>>` and `Vec<u8>` both expose their bytes.
struct ArcBytes(Arc<Vec<u8>>);

impl AsRef<[u8]> for ArcBytes {
    fn as_ref(&self) -> &[u8] {
        &self.0
    }
}

fn ways(node: &TransportNode, len: usize, tag: &str) -> Vec<(&'static str, Box<dyn Handoff>)> {
    let src: Arc<Vec<u8>> = Arc::new((0..len).map(|i| (i % 251) as u8).collect());
    let arc_src = src.clone();
    let clone_src = src.clone();
    vec![
        (
            "in place",
            Box::new(Iceoryx::new(
                node,
                &format!("bench/{tag}/inplace"),
                len,
                false,
            )),
        ),
        (
            "memcpy",
            Box::new(Iceoryx::new(
                node,
                &format!("bench/{tag}/memcpy"),
                len,
                true,
            )),
        ),
        (
            "Arc",
            Box::new(Mpsc::new(Box::new(move || ArcBytes(arc_src.clone())))),
        ),
        (
            "clone",
            Box::new(Mpsc::new(Box::new(move || clone_src.as_ref().clone()))),
        ),
    ]
}

fn median(mut v: Vec<Duration>) -> Duration {
    v.sort();
    v[v.len() / 2]
}

/// Median time of `f` over `n` calls (after 20 warm-up calls).
fn median_of(n: usize, mut f: impl FnMut(u64)) -> Duration {
    for i in 0..20 {
        f(i);
    }
    let times = (0..n as u64)
        .map(|i| {
            let t = Instant::now();
            f(1000 + i);
            t.elapsed()
        })
        .collect();
    median(times)
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// `0.861 ms` above 0.1 ms, `5.2 µs` below.
fn show(d: Duration) -> String {
    if ms(d) >= 0.1 {
        format!("{:.3} ms", ms(d))
    } else {
        format!("{:.1} µs", d.as_secs_f64() * 1e6)
    }
}

fn main() {
    let prefix = format!("scopebench_transport_{}", std::process::id());
    let node = TransportNode::new(&prefix).unwrap();
    let mut c = Criterion::default()
        .configure_from_args()
        .sample_size(20)
        .measurement_time(Duration::from_secs(3));

    let mut table = Vec::new();
    for (len, tag) in [(SMALL_BYTES, "64B"), (FRAME_BYTES, "11.5MB")] {
        let mut ways = ways(&node, len, tag);
        let mut g = c.benchmark_group(format!("handoff_{tag}"));
        g.throughput(criterion::Throughput::Bytes(len as u64));
        for (name, way) in ways.iter_mut() {
            let mut seq = 1_000_000u64;
            g.bench_function(*name, |b| {
                b.iter(|| {
                    seq += 1;
                    way.handoff(seq)
                })
            });
        }
        g.finish();
        let medians: Vec<(&str, Duration)> = ways
            .iter_mut()
            .map(|(name, way)| (*name, median_of(TABLE_ITERS, |i| way.handoff(i))))
            .collect();
        table.push((tag, medians));
        drop(ways);
    }

    let frame_in_place = {
        let mut way = FrameInPlace::new(&node);
        median_of(TABLE_ITERS, |i| way.handoff(i))
    };

    // The loan alone: `assume_init` (what `loan` does) against zeroing the payload.
    let (publisher, _subscriber) = node
        .blob_channel::<FrameHeader>("bench/loan", FRAME_BYTES, &TransportConfig::default())
        .unwrap();
    let loan_only = median_of(TABLE_ITERS, |i| {
        black_box(publisher.loan(header(i), FRAME_BYTES).unwrap());
    });
    let loan_zeroed = median_of(TABLE_ITERS, |i| {
        let mut loan = publisher.loan(header(i), FRAME_BYTES).unwrap();
        loan.bytes().fill(0);
        black_box(loan);
    });
    drop((publisher, _subscriber));
    c.final_summary();

    println!();
    println!(
        "transport handoff, median of {TABLE_ITERS} (ratio = clone / way; clone is the baseline)"
    );
    for (tag, medians) in &table {
        let clone = medians
            .iter()
            .find(|(n, _)| *n == "clone")
            .map(|(_, d)| *d)
            .unwrap();
        let row: Vec<String> = medians
            .iter()
            .map(|(name, d)| {
                format!(
                    "{name} {} ({:.1}x)",
                    show(*d),
                    clone.as_secs_f64() / d.as_secs_f64().max(1e-12)
                )
            })
            .collect();
        println!("  {tag:>7}: {}", row.join(", "));
        if *tag == "11.5MB" {
            let in_place = medians[0].1;
            println!(
                "  target in place ≤ 0.2 ms at 11.5 MB: {} ({})",
                if ms(in_place) <= 0.2 { "met" } else { "MISSED" },
                show(in_place)
            );
        }
    }
    println!(
        "  frame channel 1280² incl. instance (18.0 MB sample) in place: {}",
        show(frame_in_place)
    );
    println!(
        "  loan of 11.5 MB (loan + drop, unsent): {} without writing (assume_init), {} zeroed ({:.0}x)",
        show(loan_only),
        show(loan_zeroed),
        loan_zeroed.as_secs_f64() / loan_only.as_secs_f64().max(1e-12)
    );
    drop(node);
    let _ = remove_leftovers(&prefix);
}
