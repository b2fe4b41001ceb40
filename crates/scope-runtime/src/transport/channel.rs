//! Byte channels with a typed header: the generic core under every transport channel.
//!
//! A channel is an iceoryx2 publish-subscribe service with a `[u8]` slice payload aligned to
//! [`PAYLOAD_ALIGN`] bytes and a `repr(C)` user header `H`, plus an event service of the same
//! name with one notifier (next to the publisher) and one listener (next to the subscriber). A
//! send delivers the sample, then notifies; a receive takes samples and, when there are none,
//! awaits the listener's file descriptor through tokio's `AsyncFd`. A send into a full
//! subscriber buffer waits for room by sleeping ([`wait_for_room`]), not by iceoryx2's own
//! retry loop, which yields the thread 10 000 times before it first sleeps. A loan already
//! waits until the buffer has room ([`Backlog`]), so a publisher never fills a sample it could
//! not send yet: a sample a channel has never used costs the first touch of its pages (about a
//! millisecond of page faults per megabyte here), and drawing ahead bought nothing, since the
//! sample would wait in the buffer anyway.

use super::{Svc, TransportError};
use iceoryx2::node::Node;
use iceoryx2::port::backpressure_strategy::BackpressureStrategy;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::{
    Alignment, AllocationStrategy, FileDescriptorBased, ServiceName, ZeroCopySend,
};
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use std::fmt;
use std::ops::Range;
use std::os::fd::{AsRawFd, RawFd};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use tokio::io::Interest;
use tokio::io::unix::AsyncFd;

/// Alignment (bytes) of every sample payload, so `f32`/`u32` planes can be viewed in place.
pub(super) const PAYLOAD_ALIGN: usize = 8;

/// Nodes that may open one service: ours plus one other process (e.g. a Habitat bridge).
const MAX_NODES: usize = 2;

/// The first sleep of a publisher waiting for room in its subscriber's buffer.
const ROOM_WAIT_FIRST: std::time::Duration = std::time::Duration::from_micros(20);

/// The longest sleep between two looks for room: a consumer that frees a sample is seen at
/// most this late, which is shorter than any consumer's handling of the sample it just took.
const ROOM_WAIT_MAX: std::time::Duration = std::time::Duration::from_millis(1);

/// What a publisher does while its subscriber's buffer is full (a frame's renderer ahead of
/// perception): sleeps, from [`ROOM_WAIT_FIRST`] doubling up to [`ROOM_WAIT_MAX`], then looks
/// again; no sample is ever dropped. iceoryx2's default for
/// [`BackpressureStrategy::RetryUntilDelivered`] yields the thread 10 000 times before it first
/// sleeps: with 32 episodes' renderers ahead of their perception at once, that spinning took
/// a tenth of the CPU at a run's start, where every episode waits for CPU.
fn wait_for_room(info: &BackpressureInfo) -> BackpressureAction {
    sleep_for_room(info.retries);
    BackpressureAction::Retry
}

/// The `retries`-th sleep of a wait for room: [`ROOM_WAIT_FIRST`] doubling per retry up to
/// [`ROOM_WAIT_MAX`].
fn sleep_for_room(retries: u64) {
    let doublings = retries.min(16) as u32;
    std::thread::sleep(
        ROOM_WAIT_FIRST
            .saturating_mul(1 << doublings)
            .min(ROOM_WAIT_MAX),
    );
}

/// The samples sent on a channel and not yet taken by its subscriber, shared by its two ends
/// (within one process; a subscriber elsewhere leaves the count at zero and loans never wait).
#[derive(Debug)]
struct Backlog {
    /// Samples sent (or being sent) and not yet received.
    unreceived: AtomicUsize,
    /// How many the subscriber buffers.
    buffer: usize,
    /// False once the subscriber is dropped (a loan then stops waiting; its send fails).
    subscribed: AtomicBool,
}

impl Backlog {
    /// The backlog of a new channel whose subscriber buffers `buffer` samples (at least 1).
    fn new(buffer: usize) -> Arc<Self> {
        Arc::new(Self {
            unreceived: AtomicUsize::new(0),
            buffer: buffer.max(1),
            subscribed: AtomicBool::new(true),
        })
    }

    /// Waits (sleeping, as a send into a full buffer does) until the buffer has room for one
    /// more sample or the subscriber is gone.
    fn wait_for_room(&self) {
        let mut retries = 0;
        while self.unreceived.load(Ordering::Acquire) >= self.buffer
            && self.subscribed.load(Ordering::Acquire)
        {
            sleep_for_room(retries);
            retries += 1;
        }
    }

    /// One sample fewer waits in the buffer.
    fn taken(&self) {
        // Never below zero, whatever the order of a send's count and its receipt.
        let _ = self
            .unreceived
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| n.checked_sub(1));
    }
}

/// A user header for blob channels. Implementors must be `#[repr(C)]` plain data (no pointers,
/// no references) with a derived iceoryx2 [`ZeroCopySend`]; `Default` is what a freshly loaned
/// sample holds before the header is written.
pub trait BlobHeader: fmt::Debug + Copy + Default + ZeroCopySend + Send + Sync + 'static {}

/// The header of an occupancy/explored grid: one byte of bit flags per cell
/// ([`GridHeader::OCCUPIED`], [`GridHeader::EXPLORED`]), row-major, `height` rows of `width`
/// cells. Row `r`, column `c` is the cell whose integer map coordinates are
/// `(min_x + c, min_z + r)`, i.e. the square of side `cell_m` starting at habitat
/// `x = (min_x + c) · cell_m`, `z = (min_z + r) · cell_m` (metres).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
pub struct GridHeader {
    /// Episode index in the run.
    pub episode: u32,
    /// Step of the episode the grid was made at.
    pub step: u32,
    /// Cells per row.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Map x index (cells) of column 0.
    pub min_x: i32,
    /// Map z index (cells) of row 0.
    pub min_z: i32,
    /// Cell side (metres).
    pub cell_m: f32,
    /// Height of the floor the grid lies on (metres, habitat y).
    pub floor_y: f32,
}

impl GridHeader {
    /// Flag bit: the cell holds an obstacle.
    pub const OCCUPIED: u8 = 1;
    /// Flag bit: the cell has been observed.
    pub const EXPLORED: u8 = 2;

    /// Cells in the grid (`width · height`), i.e. the payload length in bytes.
    pub fn cell_count(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

impl BlobHeader for GridHeader {}

/// The header of an RGB8 image (e.g. a frontier snapshot): `height` rows of `width` pixels,
/// 3 bytes each, top row first.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
pub struct ImageHeader {
    /// Episode index in the run.
    pub episode: u32,
    /// Step of the episode the image was taken at.
    pub step: u32,
    /// What the image is of (for frontier snapshots: the frontier id).
    pub tag: u32,
    /// Width (pixels).
    pub width: u32,
    /// Height (pixels).
    pub height: u32,
}

impl ImageHeader {
    /// Payload length in bytes (`3 · width · height`).
    pub fn byte_len(&self) -> usize {
        3 * self.width as usize * self.height as usize
    }
}

impl BlobHeader for ImageHeader {}

/// Creates the paired services of channel `name` and its four ports.
pub(super) fn open<H: BlobHeader>(
    node: &Node<Svc>,
    name: &str,
    max_bytes: usize,
    buffer: usize,
    max_loaned: usize,
) -> Result<(BlobPublisher<H>, BlobSubscriber<H>), TransportError> {
    if max_bytes == 0 {
        return Err(TransportError::ZeroSize {
            channel: name.to_owned(),
        });
    }
    let channel: Arc<str> = name.into();
    let service_name = ServiceName::new(name).map_err(|e| TransportError::InvalidName {
        channel: name.to_owned(),
        detail: e.to_string(),
    })?;
    let setup = |what: &'static str| {
        let channel = name.to_owned();
        move |e: &dyn fmt::Display| TransportError::Setup {
            channel,
            what,
            detail: e.to_string(),
        }
    };
    let max_loaned = max_loaned.max(1);
    let buffer = buffer.max(1);
    let pubsub = node
        .service_builder(&service_name)
        .publish_subscribe::<[u8]>()
        .user_header::<H>()
        .payload_alignment(Alignment::ALIGN_8)
        .max_publishers(1)
        .max_subscribers(1)
        .max_nodes(MAX_NODES)
        .subscriber_max_buffer_size(buffer)
        .subscriber_max_borrowed_samples(max_loaned)
        .history_size(0)
        // No sample is ever dropped: a full subscriber buffer makes the publisher wait (see
        // the backpressure strategy below), so small buffers are safe.
        .enable_safe_overflow(false)
        .create()
        .map_err(|e| setup("publish-subscribe service")(&e))?;
    let event = node
        .service_builder(&service_name)
        .event()
        .max_notifiers(1)
        .max_listeners(1)
        .max_nodes(MAX_NODES)
        .disable_notifier_created_event()
        .disable_notifier_dropped_event()
        .disable_notifier_dead_event()
        .create()
        .map_err(|e| setup("event service")(&e))?;
    let publisher = pubsub
        .publisher_builder()
        .initial_max_slice_len(max_bytes)
        .allocation_strategy(AllocationStrategy::Static)
        .max_loaned_samples(max_loaned)
        .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
        .set_backpressure_handler(wait_for_room)
        .create()
        .map_err(|e| setup("publisher")(&e))?;
    let subscriber = pubsub
        .subscriber_builder()
        .buffer_size(buffer)
        .create()
        .map_err(|e| setup("subscriber")(&e))?;
    let notifier = event
        .notifier_builder()
        .create()
        .map_err(|e| setup("event notifier")(&e))?;
    let listener = event
        .listener_builder()
        .create()
        .map_err(|e| setup("event listener")(&e))?;
    let backlog = Backlog::new(buffer);
    tracing::debug!(
        channel = name,
        max_bytes,
        buffer,
        max_loaned,
        "channel created"
    );
    Ok((
        BlobPublisher {
            channel: channel.clone(),
            max_bytes,
            publisher,
            notifier: Arc::new(notifier),
            backlog: backlog.clone(),
        },
        BlobSubscriber {
            async_fd: None,
            channel,
            subscriber,
            listener,
            backlog,
        },
    ))
}

/// The sending side of a blob channel. `Send`.
pub struct BlobPublisher<H: BlobHeader> {
    channel: Arc<str>,
    max_bytes: usize,
    publisher: Publisher<Svc, [u8], H>,
    notifier: Arc<Notifier<Svc>>,
    backlog: Arc<Backlog>,
}

impl<H: BlobHeader> fmt::Debug for BlobPublisher<H> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("BlobPublisher")
            .field("channel", &self.channel)
            .field("max_bytes", &self.max_bytes)
            .finish_non_exhaustive()
    }
}

impl<H: BlobHeader> BlobPublisher<H> {
    /// The channel's name.
    pub fn channel(&self) -> &str {
        &self.channel
    }

    /// The largest payload (bytes) a loan may have.
    pub fn max_bytes(&self) -> usize {
        self.max_bytes
    }

    /// Loans a sample of exactly `len` payload bytes with `header` already in place, once the
    /// subscriber's buffer has room for it (until then it waits, sleeping: call it from a
    /// thread that may block). The bytes hold whatever an earlier sample left there (zeros at
    /// first): write all of them.
    ///
    /// # Errors
    /// [`TransportError::TooLarge`] when `len` exceeds the channel's maximum,
    /// [`TransportError::Loan`] when iceoryx2 has no sample to lend (e.g. `max_loaned`
    /// samples are already out).
    pub fn loan(&self, header: H, len: usize) -> Result<BlobLoan<H>, TransportError> {
        if len > self.max_bytes {
            return Err(TransportError::TooLarge {
                channel: self.channel.to_string(),
                requested: len,
                max: self.max_bytes,
            });
        }
        self.backlog.wait_for_room();
        let mut uninit =
            self.publisher
                .loan_slice_uninit(len)
                .map_err(|e| TransportError::Loan {
                    channel: self.channel.to_string(),
                    detail: e.to_string(),
                })?;
        *uninit.user_header_mut() = header;
        // SAFETY: `assume_init` asks that all `len` payload bytes are initialised. They are
        // bytes of the publisher's data segment, a POSIX shared-memory object that iceoryx2
        // creates with `zero_memory` (memset to 0 right after `mmap`, on top of the OS's own
        // zero-fill of a new shm object), and that afterwards is only ever written through
        // `&mut [u8]` views of `SampleMut<[u8]>` payloads (by us, or by another process through
        // the same shared mapping — memory outside the Rust abstract machine, which it treats
        // as holding plain bytes). Nothing ever writes padding or other uninitialised bytes
        // into it: the payload type is `[u8]`, and the `f32`/`u32` views carved from it have no
        // padding. So every byte is an initialised `u8` (possibly stale from an earlier
        // sample), and `u8` has no invalid bit patterns. Writing zeros instead would cost
        // ~1 ms for an 11.5 MB frame, which is the whole point of lending in place.
        let sample = unsafe { uninit.assume_init() };
        if !(sample.payload().as_ptr() as usize).is_multiple_of(PAYLOAD_ALIGN) {
            return Err(TransportError::Loan {
                channel: self.channel.to_string(),
                detail: format!("payload is not aligned to {PAYLOAD_ALIGN} bytes"),
            });
        }
        Ok(BlobLoan {
            channel: self.channel.clone(),
            sample,
            notifier: self.notifier.clone(),
            backlog: self.backlog.clone(),
        })
    }
}

/// A loaned sample of a blob channel: write the bytes (and the header), then [`BlobLoan::send`].
/// Dropping it without sending returns the sample. `Send`.
pub struct BlobLoan<H: BlobHeader> {
    channel: Arc<str>,
    sample: SampleMut<Svc, [u8], H>,
    notifier: Arc<Notifier<Svc>>,
    backlog: Arc<Backlog>,
}

impl<H: BlobHeader> fmt::Debug for BlobLoan<H> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("BlobLoan")
            .field("channel", &self.channel)
            .field("header", self.sample.user_header())
            .field("len", &self.sample.payload().len())
            .finish()
    }
}

impl<H: BlobHeader> BlobLoan<H> {
    /// The payload: the sample's shared memory itself (no copy).
    pub fn bytes(&mut self) -> &mut [u8] {
        self.sample.payload_mut()
    }

    /// The header in the sample.
    pub fn header(&self) -> &H {
        self.sample.user_header()
    }

    /// The header in the sample, to change before sending.
    pub fn header_mut(&mut self) -> &mut H {
        self.sample.user_header_mut()
    }

    /// Address range of the payload in this process's address space.
    pub fn payload_range(&self) -> Range<usize> {
        let r = self.sample.payload().as_ptr_range();
        r.start as usize..r.end as usize
    }

    /// Sends the sample and notifies the subscriber's event.
    ///
    /// # Errors
    /// [`TransportError::NoSubscriber`] when the sample reached no subscriber,
    /// [`TransportError::Send`] / [`TransportError::Notify`] when iceoryx2 fails.
    pub fn send(self) -> Result<(), TransportError> {
        // Counted before it can be received, so the count never runs behind.
        self.backlog.unreceived.fetch_add(1, Ordering::AcqRel);
        let reached = self.sample.send().map_err(|e| {
            self.backlog.taken();
            TransportError::Send {
                channel: self.channel.to_string(),
                detail: e.to_string(),
            }
        })?;
        if reached == 0 {
            self.backlog.taken();
            return Err(TransportError::NoSubscriber {
                channel: self.channel.to_string(),
            });
        }
        self.notifier.notify().map_err(|e| TransportError::Notify {
            channel: self.channel.to_string(),
            detail: e.to_string(),
        })?;
        Ok(())
    }
}

/// The raw file descriptor of an event listener, for registration with tokio. It does not own
/// the descriptor: the [`Listener`] does, and outlives it.
struct ListenerFd(RawFd);

impl AsRawFd for ListenerFd {
    fn as_raw_fd(&self) -> RawFd {
        self.0
    }
}

/// The receiving side of a blob channel. `Send`. [`BlobSubscriber::recv`] needs a tokio runtime
/// with I/O enabled and stays bound to the runtime it first ran on.
pub struct BlobSubscriber<H: BlobHeader> {
    // Declared (and so dropped) before `listener`: deregisters the fd before it is closed.
    async_fd: Option<AsyncFd<ListenerFd>>,
    channel: Arc<str>,
    subscriber: Subscriber<Svc, [u8], H>,
    listener: Listener<Svc>,
    backlog: Arc<Backlog>,
}

impl<H: BlobHeader> Drop for BlobSubscriber<H> {
    fn drop(&mut self) {
        self.backlog.subscribed.store(false, Ordering::Release);
    }
}

impl<H: BlobHeader> fmt::Debug for BlobSubscriber<H> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("BlobSubscriber")
            .field("channel", &self.channel)
            .field("registered", &self.async_fd.is_some())
            .finish_non_exhaustive()
    }
}

impl<H: BlobHeader> BlobSubscriber<H> {
    /// The channel's name.
    pub fn channel(&self) -> &str {
        &self.channel
    }

    /// Takes the next sample if one is there, without waiting.
    ///
    /// # Errors
    /// [`TransportError::Receive`] when iceoryx2 fails.
    pub fn try_recv(&mut self) -> Result<Option<ReceivedBlob<H>>, TransportError> {
        let sample = self
            .subscriber
            .receive()
            .map_err(|e| self.receive_error(e.to_string()))?;
        if sample.is_some() {
            self.backlog.taken();
        }
        Ok(sample.map(|sample| ReceivedBlob {
            channel: self.channel.clone(),
            sample,
        }))
    }

    /// Waits for the next sample without blocking the runtime thread (tokio `AsyncFd` on the
    /// paired event listener). Cancel-safe: dropping the future loses no sample.
    ///
    /// # Errors
    /// [`TransportError::Receive`] when iceoryx2 fails, when there is no tokio runtime, or when
    /// the listener's descriptor cannot be registered.
    pub async fn recv(&mut self) -> Result<ReceivedBlob<H>, TransportError> {
        loop {
            if let Some(sample) = self.try_recv()? {
                return Ok(sample);
            }
            self.register()?;
            if let Some(async_fd) = &self.async_fd {
                let mut guard = async_fd
                    .readable()
                    .await
                    .map_err(|e| self.receive_error(e.to_string()))?;
                // Clear first, then drain: a notification arriving after the drain sets the
                // readiness again, so none is lost (at worst one extra loop).
                guard.clear_ready();
            }
            self.drain_events()?;
        }
    }

    /// Consumes every pending notification of the listener (without blocking).
    fn drain_events(&self) -> Result<(), TransportError> {
        self.listener
            .try_wait(|_| {})
            .map_err(|e| self.receive_error(e.to_string()))?;
        Ok(())
    }

    /// Registers the listener's descriptor with the current tokio runtime (once).
    fn register(&mut self) -> Result<(), TransportError> {
        if self.async_fd.is_some() {
            return Ok(());
        }
        if tokio::runtime::Handle::try_current().is_err() {
            return Err(self.receive_error("recv() must run inside a tokio runtime".to_owned()));
        }
        // SAFETY: `native_handle` only reads the descriptor number; ownership stays with the
        // listener.
        let fd = unsafe { self.listener.file_descriptor().native_handle() };
        // SAFETY: `fd` is the listener's open unix datagram socket. iceoryx2 never replaces it
        // during the listener's lifetime ("the file descriptor and its reference never change
        // during the lifetime of the listener port"), `ListenerFd::as_raw_fd` always returns
        // the same number and never closes it, and `self.async_fd` is declared before
        // `self.listener`, so the registration is dropped (deregistered) before the listener
        // closes the descriptor. Nothing else in this struct can drop the listener early.
        let async_fd =
            unsafe { AsyncFd::register_with_interest(ListenerFd(fd), Interest::READABLE) }
                .map_err(|e| self.receive_error(format!("cannot register the event fd: {e}")))?;
        self.async_fd = Some(async_fd);
        Ok(())
    }

    fn receive_error(&self, detail: String) -> TransportError {
        TransportError::Receive {
            channel: self.channel.to_string(),
            detail,
        }
    }
}

/// A received blob: header and bytes in shared memory, returned to the publisher when dropped.
/// `Send`; `Debug` prints the header and the length, not the bytes.
pub struct ReceivedBlob<H: BlobHeader> {
    channel: Arc<str>,
    sample: Sample<Svc, [u8], H>,
}

impl<H: BlobHeader> fmt::Debug for ReceivedBlob<H> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ReceivedBlob")
            .field("channel", &self.channel)
            .field("header", self.sample.user_header())
            .field("len", &self.sample.payload().len())
            .finish()
    }
}

impl<H: BlobHeader> ReceivedBlob<H> {
    /// The channel it came through.
    pub fn channel(&self) -> &str {
        &self.channel
    }

    /// The header.
    pub fn header(&self) -> &H {
        self.sample.user_header()
    }

    /// The payload, in shared memory.
    pub fn bytes(&self) -> &[u8] {
        self.sample.payload()
    }

    /// Address range of the payload in this process's address space.
    pub fn payload_range(&self) -> Range<usize> {
        let r = self.sample.payload().as_ptr_range();
        r.start as usize..r.end as usize
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{prefix, runtime};
    use super::super::{TransportNode, leftover_files, remove_leftovers};
    use super::*;
    use scope_core::config::TransportConfig;
    use std::time::Duration;

    fn grid(step: u32) -> GridHeader {
        GridHeader {
            episode: 7,
            step,
            width: 40,
            height: 30,
            min_x: -12,
            min_z: 5,
            cell_m: 0.1,
            floor_y: 0.0,
        }
    }

    #[test]
    fn ports_and_samples_are_send() {
        fn is_send<T: Send>() {}
        is_send::<BlobPublisher<GridHeader>>();
        is_send::<BlobLoan<GridHeader>>();
        is_send::<BlobSubscriber<GridHeader>>();
        is_send::<ReceivedBlob<GridHeader>>();
        is_send::<TransportNode>();
    }

    #[test]
    fn a_grid_goes_round_trip_and_an_oversize_loan_names_the_channel() {
        let p = prefix("blob");
        let node = TransportNode::new(&p).unwrap();
        let cfg = TransportConfig::default();
        let (publisher, mut subscriber) = node
            .blob_channel::<GridHeader>("ep7/grid", 40 * 30, &cfg)
            .unwrap();
        assert_eq!(publisher.max_bytes(), 1200);

        let header = grid(3);
        let mut loan = publisher.loan(header, header.cell_count()).unwrap();
        assert_eq!(loan.payload_range().start % PAYLOAD_ALIGN, 0);
        for (i, b) in loan.bytes().iter_mut().enumerate() {
            *b = (i % 3) as u8 | GridHeader::EXPLORED;
        }
        loan.header_mut().floor_y = 0.25;
        loan.send().unwrap();

        let got = runtime().block_on(async {
            tokio::time::timeout(Duration::from_secs(10), subscriber.recv())
                .await
                .unwrap()
                .unwrap()
        });
        assert_eq!(
            *got.header(),
            GridHeader {
                floor_y: 0.25,
                ..header
            }
        );
        assert_eq!(got.bytes().len(), 1200);
        assert!(
            got.bytes()
                .iter()
                .enumerate()
                .all(|(i, &b)| b == (i % 3) as u8 | GridHeader::EXPLORED)
        );
        assert!(format!("{got:?}").contains("len: 1200"));
        drop(got);
        assert!(subscriber.try_recv().unwrap().is_none());

        let err = publisher.loan(grid(4), 1201).unwrap_err();
        assert!(matches!(
            err,
            TransportError::TooLarge {
                requested: 1201,
                max: 1200,
                ..
            }
        ));
        assert!(err.to_string().contains("ep7/grid"), "{err}");

        // A second channel of the same name on the node is refused, naming it.
        let err = node
            .blob_channel::<GridHeader>("ep7/grid", 10, &cfg)
            .unwrap_err();
        assert!(err.to_string().contains("ep7/grid"), "{err}");

        drop((publisher, subscriber, node));
        remove_leftovers(&p).unwrap();
        assert!(leftover_files(&p).is_empty());
    }

    #[test]
    fn loans_are_bounded_by_max_loaned() {
        let p = prefix("maxloan");
        let node = TransportNode::new(&p).unwrap();
        let cfg = TransportConfig {
            max_loaned: 2,
            ..TransportConfig::default()
        };
        let (publisher, _subscriber) = node
            .blob_channel::<ImageHeader>("img", 3 * 8 * 8, &cfg)
            .unwrap();
        let a = publisher.loan(ImageHeader::default(), 10).unwrap();
        let b = publisher.loan(ImageHeader::default(), 10).unwrap();
        let err = publisher.loan(ImageHeader::default(), 10).unwrap_err();
        assert!(matches!(err, TransportError::Loan { .. }), "{err}");
        drop(a);
        let c = publisher.loan(ImageHeader::default(), 10).unwrap();
        drop((b, c));
        assert!(matches!(
            node.blob_channel::<ImageHeader>("zero", 0, &cfg),
            Err(TransportError::ZeroSize { .. })
        ));
        drop((publisher, _subscriber, node));
        remove_leftovers(&p).unwrap();
    }

    #[test]
    fn recv_outside_a_runtime_context_is_an_error_not_a_panic() {
        let p = prefix("nort");
        let node = TransportNode::new(&p).unwrap();
        let (_publisher, mut subscriber) = node
            .blob_channel::<ImageHeader>("img", 16, &TransportConfig::default())
            .unwrap();
        let err = futures_util::FutureExt::now_or_never(subscriber.recv())
            .unwrap()
            .unwrap_err();
        assert!(err.to_string().contains("tokio runtime"), "{err}");
        drop((_publisher, subscriber, node));
        remove_leftovers(&p).unwrap();
    }
}
