//! Frame channel tests: header round trips, in-place round trips, clean shutdown, wake-ups.

use super::super::TransportError;
use super::super::test_support::{prefix, runtime};
use super::super::{TransportNode, leftover_files, raise_fd_limit, remove_leftovers};
use super::*;
use proptest::prelude::*;
use scope_core::config::{ScopeConfig, TransportConfig};
use scope_core::frame::{camera_pose, yaw_rotation};
use scope_core::world::OwnedFrame;
use scope_core::world::World;
use scope_core::{Point3, Pose};
use std::path::PathBuf;
use std::time::Duration;

const TIMEOUT: Duration = Duration::from_secs(20);

fn k(w: u32, h: u32) -> PinholeIntrinsics {
    PinholeIntrinsics::from_hfov(w, h, 90.0).unwrap()
}

fn header(seq: u64, w: u32, h: u32) -> FrameHeader {
    let pose = Pose::from_parts(Vec3::new(1.5, 1.25, -2.0).into(), yaw_rotation(0.7));
    FrameHeader::new(seq, 3, 11, 1, 3, &pose, &k(w, h))
}

fn contains(outer: &Range<usize>, ptr: usize, bytes: usize) -> bool {
    outer.start <= ptr && ptr + bytes <= outer.end
}

/// Drops the ports and the node, removes iceoryx2's per-prefix counter segment and checks
/// nothing else of the prefix is left.
fn assert_clean(p: &str) {
    let left = leftover_files(p);
    assert!(
        left.iter()
            .all(|f| f.to_string_lossy().ends_with(".global_mgmt")),
        "only the global_mgmt segment may stay behind: {left:?}"
    );
    remove_leftovers(p).unwrap();
    assert_eq!(leftover_files(p), Vec::<PathBuf>::new());
}

#[test]
fn frame_ports_and_samples_are_send() {
    fn is_send<T: Send>() {}
    is_send::<FramePublisher>();
    is_send::<FrameLoan>();
    is_send::<FrameSubscriber>();
    is_send::<ReceivedFrame>();
    assert_eq!(std::mem::size_of::<FrameHeader>(), 80);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn header_pose_and_intrinsics_round_trip(
        x in -50.0f32..50.0, y in -2.0f32..5.0, z in -50.0f32..50.0,
        yaw in -3.1f32..3.1, tilt in -1.0f32..1.0,
        w in 1u32..2000, h in 1u32..2000, hfov in 30.0f32..150.0,
    ) {
        let pose = camera_pose(&Point3::new(x, 0.0, z), yaw, y, tilt);
        let k = PinholeIntrinsics::from_hfov(w, h, hfov).unwrap();
        let hd = FrameHeader::new(9, 1, 2, 0, 1, &pose, &k);
        prop_assert_eq!(hd.intrinsics(), k);
        let back = hd.pose();
        prop_assert!((back.translation.vector - pose.translation.vector).norm() < 1e-5);
        prop_assert!(back.rotation.angle_to(&pose.rotation) < 1e-5);
        prop_assert_eq!(hd.payload_len(), Some(11 * w as usize * h as usize));
    }
}

#[test]
fn an_invalid_rotation_reads_as_identity() {
    let hd = FrameHeader::default();
    assert_eq!(hd.pose(), Pose::identity());
}

/// Test 1: a 1280² frame written through `buffers()` arrives equal; the buffers are the
/// sample's memory.
#[test]
fn a_full_size_frame_goes_round_trip_in_place() {
    let p = prefix("frame_rt");
    let node = TransportNode::new(&p).unwrap();
    let cfg = TransportConfig::default();
    let (publisher, mut subscriber) = node.frame_channel("ep3/frames", 1280, 1280, &cfg).unwrap();
    let hd = header(42, 1280, 1280);
    let n = hd.pixel_count();
    let mut loan = publisher.loan(hd).unwrap();
    let range = loan.payload_range();
    assert_eq!(range.len(), 11 * n);
    {
        let b = loan.buffers();
        assert!(contains(&range, b.rgb.as_ptr() as usize, b.rgb.len()));
        assert!(contains(
            &range,
            b.depth_m.as_ptr() as usize,
            4 * b.depth_m.len()
        ));
        assert!(contains(
            &range,
            b.instance.as_ptr() as usize,
            4 * b.instance.len()
        ));
        assert_eq!(
            (b.rgb.len(), b.depth_m.len(), b.instance.len()),
            (3 * n, n, n)
        );
        for (i, v) in b.rgb.iter_mut().enumerate() {
            *v = (i * 31 % 251) as u8;
        }
        for (i, v) in b.depth_m.iter_mut().enumerate() {
            *v = i as f32 * 0.001;
        }
        for (i, v) in b.instance.iter_mut().enumerate() {
            *v = (i as u32).wrapping_mul(2_654_435_761);
        }
    }
    assert_eq!(*loan.header(), hd);
    loan.send().unwrap();

    let got = runtime().block_on(async {
        tokio::time::timeout(TIMEOUT, subscriber.recv())
            .await
            .unwrap()
            .unwrap()
    });
    assert_eq!(*got.header(), hd);
    assert_eq!(got.payload_range().unwrap().len(), 11 * n);
    assert!(!got.is_held());
    assert!(
        got.view()
            .rgb
            .iter()
            .enumerate()
            .all(|(i, &v)| v == (i * 31 % 251) as u8)
    );
    assert!(
        got.depth_m()
            .iter()
            .enumerate()
            .all(|(i, &v)| v == i as f32 * 0.001)
    );
    assert!(
        got.instance()
            .iter()
            .enumerate()
            .all(|(i, &v)| v == (i as u32).wrapping_mul(2_654_435_761))
    );
    let dbg = format!("{got:?}");
    assert!(
        dbg.contains("rgb_len: 4915200") && dbg.len() < 2000,
        "{dbg}"
    );

    // A frame larger than the channel is refused before any loan.
    let err = publisher.loan(header(43, 1281, 10)).unwrap_err();
    assert!(matches!(err, TransportError::TooLarge { .. }));
    assert!(err.to_string().contains("ep3/frames"));

    drop((got, publisher, subscriber, node));
    assert_clean(&p);
}

/// Test 2: the real renderer writes straight into the loan; bit-identical to a render into
/// plain Vecs.
#[test]
fn the_renderer_writes_into_the_loan() {
    let cfg = ScopeConfig::default();
    let scene = scope_sim::scene::generate::generate(3, &cfg.scene, &cfg.agent).unwrap();
    let world = scope_sim::sim_world::SimWorld::new(scene, &cfg).unwrap();
    let c = world.scene().rooms[0].rect.center();
    let base = world.snap_point(&Point3::new(c[0], 0.0, c[1])).unwrap();
    let pose = camera_pose(&base, 0.4, 1.2, -0.2);
    let kk = k(160, 120);
    let n = kk.pixel_count();

    let (mut rgb, mut depth, mut inst) = (vec![0u8; 3 * n], vec![0f32; n], vec![0u32; n]);
    world
        .render(
            &pose,
            &kk,
            FrameBuffers {
                rgb: &mut rgb,
                depth_m: &mut depth,
                instance: &mut inst,
            },
        )
        .unwrap();
    assert!(inst.iter().any(|&i| i != 0), "the view sees something");

    let p = prefix("frame_render");
    let node = TransportNode::new(&p).unwrap();
    let (publisher, mut subscriber) = node
        .frame_channel("render", 320, 240, &TransportConfig::default())
        .unwrap();
    // Dirty a first sample so the second loan of the same memory starts from garbage.
    for seq in 0..2 {
        let mut loan = publisher
            .loan(FrameHeader::new(seq, 0, 0, 0, 1, &pose, &kk))
            .unwrap();
        if seq == 0 {
            let b = loan.buffers();
            b.rgb.fill(0xAB);
            b.depth_m.fill(f32::NAN);
            b.instance.fill(u32::MAX);
        } else {
            world.render(&pose, &kk, loan.buffers()).unwrap();
        }
        loan.send().unwrap();
        let got = subscriber.try_recv().unwrap().unwrap();
        if seq == 1 {
            assert_eq!(got.header().intrinsics(), kk);
            assert_eq!(got.view().rgb, &rgb[..]);
            assert_eq!(got.instance(), &inst[..]);
            let bits = |v: &[f32]| v.iter().map(|d| d.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(got.depth_m()), bits(&depth));
        }
    }
    drop((publisher, subscriber, node));
    assert_clean(&p);
}

/// Test 3: a send that reaches nobody is an error.
#[test]
fn sending_without_a_subscriber_is_an_error() {
    let p = prefix("nosub");
    let node = TransportNode::new(&p).unwrap();
    let (publisher, subscriber) = node
        .frame_channel("lonely", 8, 8, &TransportConfig::default())
        .unwrap();
    drop(subscriber);
    let err = publisher.loan(header(1, 8, 8)).unwrap().send().unwrap_err();
    assert!(
        matches!(&err, TransportError::NoSubscriber { channel } if channel == "lonely"),
        "{err}"
    );
    drop((publisher, node));
    assert_clean(&p);
}

/// Test 5: after everything is dropped, iceoryx2 leaves only its per-prefix counter.
#[test]
fn a_clean_shutdown_leaves_only_the_global_mgmt_segment() {
    let p = prefix("shutdown");
    let node = TransportNode::new(&p).unwrap();
    let cfg = TransportConfig::default();
    let (fp, mut fs) = node.frame_channel("f", 32, 32, &cfg).unwrap();
    let (bp, mut bs) = node
        .blob_channel::<super::super::ImageHeader>("i", 64, &cfg)
        .unwrap();
    fp.loan(header(0, 32, 32)).unwrap().send().unwrap();
    bp.loan(Default::default(), 12).unwrap().send().unwrap();
    let live = leftover_files(&p);
    assert!(
        live.len() > 4,
        "a live node with two channels has files: {live:?}"
    );
    let (f, b) = runtime().block_on(async { (fs.recv().await.unwrap(), bs.recv().await.unwrap()) });
    drop((f, b, fp, fs, bp, bs, node));
    let left = leftover_files(&p);
    assert_eq!(left.len(), 1, "{left:?}");
    assert!(left[0].starts_with("/dev/shm"), "{left:?}");
    assert!(
        left[0].to_string_lossy().ends_with(".global_mgmt"),
        "{left:?}"
    );
    let len = std::fs::metadata(&left[0]).unwrap().len();
    assert!(
        len <= 4096,
        "a small counter segment, not a data segment: {len} bytes"
    );
    assert_eq!(remove_leftovers(&p).unwrap(), 1);
    assert!(leftover_files(&p).is_empty());
}

/// Test 6: 64 frame channels on one node, each carrying a frame.
#[test]
fn sixty_four_frame_channels_on_one_node() {
    raise_fd_limit(TransportConfig::default().fd_limit).unwrap();
    let p = prefix("many");
    let node = TransportNode::new(&p).unwrap();
    let cfg = TransportConfig::default();
    let mut channels: Vec<_> = (0..64)
        .map(|i| {
            node.frame_channel(&format!("ep{i}/frames"), 16, 16, &cfg)
                .unwrap()
        })
        .collect();
    for (i, (publisher, _)) in channels.iter().enumerate() {
        let mut loan = publisher.loan(header(i as u64, 16, 16)).unwrap();
        loan.buffers().instance.fill(i as u32);
        loan.send().unwrap();
    }
    let rt = runtime();
    for (i, (_, subscriber)) in channels.iter_mut().enumerate() {
        let got = rt
            .block_on(async { tokio::time::timeout(TIMEOUT, subscriber.recv()).await })
            .unwrap()
            .unwrap();
        assert_eq!(got.header().seq, i as u64);
        assert!(got.instance().iter().all(|&v| v == i as u32));
    }
    drop((channels, rt, node));
    assert_clean(&p);
}

/// Test 7: a publisher on another thread sends after 50 ms; the waiting task wakes through
/// the AsyncFd.
#[test]
fn recv_wakes_up_through_the_event_fd() {
    let p = prefix("wake");
    let node = TransportNode::new(&p).unwrap();
    let (publisher, mut subscriber) = node
        .frame_channel("wake", 8, 8, &TransportConfig::default())
        .unwrap();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let sender = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(50));
        for seq in 0..3 {
            publisher.loan(header(seq, 8, 8)).unwrap().send().unwrap();
        }
        publisher
    });
    let seqs = rt.block_on(async {
        tokio::time::timeout(TIMEOUT, async {
            let mut seqs = Vec::new();
            while seqs.len() < 3 {
                // select! with a timer on a single-threaded runtime: the wait must not block
                // the thread (or the timer could never win) and recv must be cancel-safe
                // (no frame lost when the timer wins).
                tokio::select! {
                    got = subscriber.recv() => seqs.push(got.unwrap().header().seq),
                    _ = tokio::time::sleep(Duration::from_millis(7)) => {}
                }
            }
            seqs
        })
        .await
        .unwrap()
    });
    assert_eq!(seqs, vec![0, 1, 2]);
    let publisher = sender.join().unwrap();
    drop((publisher, subscriber, rt, node));
    assert_clean(&p);
}

/// A frame a test world holds: RGBA, depth and ids in vectors of its own.
fn held(width: u32, height: u32, fill: u8) -> Box<OwnedFrame> {
    let n = (width * height) as usize;
    Box::new(OwnedFrame {
        width,
        height,
        rgb: vec![fill; 4 * n],
        rgb_channels: 4,
        depth_m: vec![f32::from(fill); n],
        instance: vec![u32::from(fill); n],
    })
}

#[test]
fn held_frames_arrive_in_order_and_are_read_where_the_world_keeps_them() {
    let p = prefix("held");
    let node = TransportNode::new(&p).unwrap();
    let cfg = TransportConfig::default();
    let (publisher, mut subscriber) = node.frame_channel("frames", 64, 48, &cfg).unwrap();
    let frames: Vec<Box<OwnedFrame>> = (0..4u8).map(|i| held(64, 48, 10 + i)).collect();
    let where_: Vec<usize> = frames.iter().map(|f| f.rgb.as_ptr() as usize).collect();
    // The queue holds `frame_buffer` (1) frames: the sender waits for the receiver.
    let sender = std::thread::spawn(move || {
        for (i, f) in frames.into_iter().enumerate() {
            publisher.send_held(header(i as u64, 64, 48), f).unwrap();
        }
        publisher
    });
    let got: Vec<(u64, usize, u8, usize)> = runtime().block_on(async {
        let mut got = Vec::new();
        for _ in 0..4 {
            let f = tokio::time::timeout(TIMEOUT, subscriber.recv())
                .await
                .unwrap()
                .unwrap();
            assert!(f.is_held() && f.payload_range().is_none());
            let v = f.view();
            assert_eq!(
                (v.rgb_channels, f.depth_m().len(), f.instance().len()),
                (4, 64 * 48, 64 * 48)
            );
            got.push((
                f.header().seq,
                v.rgb.as_ptr() as usize,
                v.rgb[0],
                f.instance()[7] as usize,
            ));
        }
        got
    });
    let publisher = sender.join().unwrap();
    for (i, (seq, ptr, colour, id)) in got.into_iter().enumerate() {
        assert_eq!(seq, i as u64, "in the order sent");
        assert_eq!(ptr, where_[i], "the planes were not copied");
        assert_eq!((colour, id), (10 + i as u8, 10 + i));
    }
    // One way per publisher: after held frames, a loan is refused (and the other way round).
    let err = publisher.loan(header(9, 64, 48)).unwrap_err();
    assert!(matches!(err, TransportError::BadFrame { .. }), "{err}");
    let (samples, _sub) = node.frame_channel("frames2", 64, 48, &cfg).unwrap();
    drop(samples.loan(header(0, 64, 48)).unwrap());
    let err = samples
        .send_held(header(1, 64, 48), held(64, 48, 1))
        .unwrap_err();
    assert!(err.to_string().contains("not both"), "{err}");
    drop((publisher, subscriber, samples, _sub, node));
    assert_clean(&p);
}

#[test]
fn a_held_frame_that_does_not_fit_its_header_is_refused() {
    let p = prefix("held-bad");
    let node = TransportNode::new(&p).unwrap();
    let cfg = TransportConfig::default();
    let (publisher, _subscriber) = node.frame_channel("frames", 64, 48, &cfg).unwrap();
    let err = publisher
        .send_held(header(0, 64, 48), held(32, 48, 1))
        .unwrap_err();
    assert!(
        err.to_string().contains("32x48 frame sent with a 64x48"),
        "{err}"
    );
    let mut short = held(64, 48, 1);
    short.depth_m.pop();
    let err = publisher.send_held(header(0, 64, 48), short).unwrap_err();
    assert!(err.to_string().contains("depth"), "{err}");
    drop(publisher);
    // A subscriber gone: the send says so instead of waiting for ever.
    drop(_subscriber);
    let err = publisher_for_gone(&node);
    assert!(matches!(err, TransportError::NoSubscriber { .. }), "{err}");
    drop(node);
    assert_clean(&p);
}

fn publisher_for_gone(node: &TransportNode) -> TransportError {
    let cfg = TransportConfig::default();
    let (publisher, subscriber) = node.frame_channel("gone", 64, 48, &cfg).unwrap();
    drop(subscriber);
    publisher
        .send_held(header(0, 64, 48), held(64, 48, 1))
        .unwrap_err()
}

/// A renderer faster than its consumer waits for room before it loans, so a channel with a
/// buffer of one frame draws into two samples only (the one being read and the one being
/// drawn), frame after frame, and every frame arrives in order.
#[test]
fn a_renderer_ahead_of_its_consumer_draws_into_two_samples_only() {
    let p = prefix("frame_two_samples");
    let node = TransportNode::new(&p).unwrap();
    let cfg = TransportConfig::default();
    assert_eq!((cfg.frame_buffer, cfg.max_loaned), (1, 1));
    let (publisher, mut subscriber) = node.frame_channel("ep0/frames", 64, 64, &cfg).unwrap();
    const FRAMES: u64 = 10;
    let producer = std::thread::spawn(move || {
        let mut used = std::collections::BTreeSet::new();
        for seq in 0..FRAMES {
            let mut loan = publisher.loan(header(seq, 64, 64)).unwrap();
            used.insert(loan.payload_range().start);
            loan.buffers().rgb.fill(seq as u8);
            loan.send().unwrap();
        }
        (publisher, used)
    });
    let got: Vec<(u64, u8)> = runtime().block_on(async {
        let mut got = Vec::new();
        for _ in 0..FRAMES {
            let f = tokio::time::timeout(TIMEOUT, subscriber.recv())
                .await
                .unwrap()
                .unwrap();
            // Read slowly: the renderer is ahead and must wait for room.
            tokio::time::sleep(Duration::from_millis(15)).await;
            got.push((f.header().seq, f.view().rgb[0]));
        }
        got
    });
    let (publisher, used) = producer.join().unwrap();
    let want: Vec<(u64, u8)> = (0..FRAMES).map(|s| (s, s as u8)).collect();
    assert_eq!(got, want);
    assert!(
        used.len() <= 2,
        "{} samples drawn into: {used:?}",
        used.len()
    );
    drop((publisher, subscriber));
    drop(node);
    assert_clean(&p);
}

/// A loan does not wait for room that can never come: with the subscriber gone, it returns
/// and its send is the usual error.
#[test]
fn a_loan_with_a_full_buffer_and_no_subscriber_does_not_wait() {
    let p = prefix("frame_gone_full");
    let node = TransportNode::new(&p).unwrap();
    let cfg = TransportConfig::default();
    let (publisher, subscriber) = node.frame_channel("ep0/frames", 16, 16, &cfg).unwrap();
    publisher.loan(header(0, 16, 16)).unwrap().send().unwrap();
    drop(subscriber);
    let err = publisher.loan(header(1, 16, 16)).and_then(FrameLoan::send);
    assert!(err.is_err(), "{err:?}");
    drop(publisher);
    drop(node);
    assert_clean(&p);
}
