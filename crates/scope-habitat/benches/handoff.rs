//! Cross-process frame handoff, Python → Rust (issue 15 item 6), and the bridge loop's frames
//! per second.
//!
//! Run with `SCOPE_BRIDGE_PYTHON=<python with ./bridge installed> cargo bench -p scope-habitat
//! --bench handoff` (`bash .ci/run` makes such an interpreter in `target/bridge-venv/`). The
//! Python side is `python -m scope_habitat handoff-bench` (`bridge/src/scope_habitat/
//! handoff_bench.py`), run with this checkout's `bridge/src` first on `PYTHONPATH`.
//!
//! **Handoff.** For each frame size the Python side hands over 20 warm-up frames, then 200
//! measured ones, one at a time (the next frame is released only after this side has taken the
//! previous one, so nothing queues), in two ways:
//!
//! - *iceoryx2*: exactly as the bridge server publishes a render — loan the whole `[u8]` sample
//!   of `P/frames`, one `np.copyto` per plane out of habitat-like observations (flipped views of
//!   reused buffers), fill the 160-byte header, send — then notify a benchmark-only event
//!   service, as the server answers the render after publishing. This side waits on that event,
//!   takes the sample off its subscriber, checks it with the crate's own
//!   [`BridgeFrame::from_sample`] (what [`scope_habitat::BridgeClient::take_frame`] does) and reads
//!   every plane in place (one byte per 4 KiB page), without a copy.
//! - *pickle over a Unix socket* (the baseline): `pickle.dumps` of a dict of the same numpy
//!   arrays, length-prefixed, `sendall`. This side reads the whole message into a reused buffer
//!   — the least a Rust consumer of pickle must do; it does not unpickle, which a Python
//!   receiver would also pay (that cost is measured on the Python side and printed apart).
//!
//! The latency is send stamp → planes read here: the stamp is CLOCK_MONOTONIC (shared by all
//! processes), taken on the Python side when the frame is in hand, before the loan or the
//! pickling, and carried in the frame header's `request_id` (iceoryx2) or the message prefix
//! (pickle). So it includes Python's copy into the loan (or its pickling), which the Python
//! side also times per frame: the table splits it off, and the handoff proper is send → planes
//! read. Sizes: 1280² protocol frames (depth, semantic, RGBA: 12 B/px, 19.66 MB, the issue's
//! figure) and 320².
//!
//! **Bridge loop.** The real bridge (`python -m scope_habitat serve`) on the tests' stand-in
//! `habitat_sim`, started through [`BridgeProcess`], renders a pose in a loop: a `render`
//! request, [`scope_habitat::BridgeClient::take_frame`], every plane read in place. The render
//! reply carries no timings, so this is frames per second end to end (the stand-in renders by
//! numpy ray casting, so it measures the stand-in more than the bridge).
//!
//! Every iceoryx2 use has its own service prefix and an iceoryx2 root folder and file prefix of
//! this run only; at the end the files left in either are listed (iceoryx2's per-prefix
//! `global_mgmt` segment aside) and everything is removed.

use anyhow::{Context, Result, anyhow, bail};
use iceoryx2::node::NodeBuilder;
use iceoryx2::prelude::{Alignment, ServiceName, SignalHandlingMode, ipc_threadsafe};
use scope_habitat::protocol::{HabitatFrameHeader, Kind, PAYLOAD_ALIGNMENT, frames_service};
use scope_habitat::{BridgeFrame, BridgeOptions, BridgeProcess, BridgeSpawn};
use std::hint::black_box;
use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::UnixListener;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::time::{Duration, Instant};

/// Frames handed over before measuring.
const WARMUP: usize = 20;
/// Frames measured per way and size.
const MEASURED: usize = 200;
/// The latency target of the issue (median, 1280²).
const TARGET_MS: f64 = 1.0;
/// Longest wait for one frame or message.
const FRAME_TIMEOUT: Duration = Duration::from_secs(30);
/// The bytes between two touched bytes of a plane.
const PAGE: usize = 4096;

/// The benchmark-only event service the Python side notifies after each frame (its
/// `SENT_SUFFIX`).
fn sent_service(prefix: &str) -> String {
    format!("{prefix}/handoff/sent")
}

/// CLOCK_MONOTONIC in nanoseconds, the clock of Python's `time.monotonic_ns()`.
fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec we own.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sums one byte of every 4 KiB page of `bytes`, so reading the plane cannot be elided.
fn touch(bytes: &[u8]) -> u64 {
    bytes.iter().step_by(PAGE).map(|&b| u64::from(b)).sum()
}

/// This run's scratch space: the iceoryx2 root folder and file prefix, the socket, the scenes.
struct Scratch {
    dir: tempfile::TempDir,
    iox_prefix: String,
    python: String,
    repo: PathBuf,
    next: u32,
}

impl Scratch {
    fn new() -> Result<Self> {
        let python = match std::env::var("SCOPE_BRIDGE_PYTHON") {
            Ok(p) if !p.trim().is_empty() => p,
            _ => bail!(
                "SCOPE_BRIDGE_PYTHON is not set: set it to a Python interpreter with the bridge \
                 installed (`python3 -m venv target/bridge-venv && target/bridge-venv/bin/pip \
                 install -e ./bridge`, or run `bash .ci/run`, which makes target/bridge-venv)"
            ),
        };
        Ok(Self {
            dir: tempfile::tempdir().context("create the scratch folder")?,
            iox_prefix: format!("scopeho{}_", std::process::id()),
            python,
            repo: Path::new(env!("CARGO_MANIFEST_DIR")).join("../.."),
            next: 0,
        })
    }

    fn iox_root(&self) -> PathBuf {
        self.dir.path().join("iox")
    }

    /// A service prefix used once in this run.
    fn service_prefix(&mut self, what: &str) -> String {
        self.next += 1;
        format!("scope-bench/{}/{what}/{}", std::process::id(), self.next)
    }

    fn options(&self) -> BridgeOptions {
        BridgeOptions {
            iceoryx2_root: Some(self.iox_root()),
            iceoryx2_prefix: Some(self.iox_prefix.clone()),
            connect_timeout: Duration::from_secs(60),
            request_timeout: Duration::from_secs(120),
        }
    }

    /// `PYTHONPATH` with this checkout's `bridge/src` (and `extra`) first.
    fn pythonpath(&self, extra: &[PathBuf]) -> String {
        let mut parts: Vec<String> = extra
            .iter()
            .chain(std::iter::once(&self.repo.join("bridge/src")))
            .map(|p| p.to_string_lossy().into_owned())
            .collect();
        if let Ok(old) = std::env::var("PYTHONPATH")
            && !old.is_empty()
        {
            parts.push(old);
        }
        parts.join(":")
    }

    /// The iceoryx2 files of this run still present (the `global_mgmt` segment aside).
    fn leftovers(&self) -> Vec<PathBuf> {
        let mut out = Vec::new();
        for sub in ["nodes", "services"] {
            collect(&self.iox_root().join(sub), &mut out);
        }
        if let Ok(entries) = std::fs::read_dir("/dev/shm") {
            for e in entries.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                if name.starts_with(&self.iox_prefix) && !name.ends_with("global_mgmt") {
                    out.push(e.path());
                }
            }
        }
        out.sort();
        out
    }

    /// Waits up to 5 s for the leftovers to vanish and returns what remains.
    fn wait_clean(&self) -> Vec<PathBuf> {
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            let left = self.leftovers();
            if left.is_empty() || Instant::now() > deadline {
                return left;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Scratch {
    /// Removes this run's `/dev/shm` files (the scratch folder, holding the iceoryx2 root, goes
    /// with the `TempDir`).
    fn drop(&mut self) {
        if let Ok(entries) = std::fs::read_dir("/dev/shm") {
            for e in entries.flatten() {
                if e.file_name()
                    .to_string_lossy()
                    .starts_with(&self.iox_prefix)
                {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
    }
}

fn collect(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            collect(&p, out);
        } else {
            out.push(p);
        }
    }
}

/// A running `python -m scope_habitat handoff-bench`: frames are released through its stdin,
/// the ready line and the summary come on its stdout, its stderr is ours. Killed on drop unless
/// it has exited.
struct PySide {
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
}

impl PySide {
    fn spawn(scratch: &Scratch, args: &[String]) -> Result<Self> {
        let mut child = Command::new(&scratch.python)
            .args(["-m", "scope_habitat", "handoff-bench"])
            .args(args)
            .env("PYTHONPATH", scratch.pythonpath(&[]))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("run {}", scratch.python))?;
        let stdin = child.stdin.take().context("the child's stdin")?;
        let stdout = BufReader::new(child.stdout.take().context("the child's stdout")?);
        Ok(Self {
            child,
            stdin,
            stdout,
        })
    }

    /// Reads one JSON line from the child's stdout.
    fn line(&mut self) -> Result<serde_json::Value> {
        let mut line = String::new();
        let n = self.stdout.read_line(&mut line)?;
        if n == 0 {
            let status = self.child.wait()?;
            bail!("the Python side exited ({status}) without a line on stdout (see its stderr)");
        }
        serde_json::from_str(&line).with_context(|| format!("not JSON: {line:?}"))
    }

    /// Lets the Python side hand over its next frame (or, after the last, its summary).
    fn release(&mut self) -> Result<()> {
        self.stdin.write_all(b"n")?;
        self.stdin.flush()?;
        Ok(())
    }

    /// Whether the child is still running.
    fn alive(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// Releases the summary, reads it and waits for a clean exit.
    fn finish(mut self) -> Result<serde_json::Value> {
        self.release()?;
        let summary = self.line()?;
        let status = self.child.wait()?;
        if !status.success() {
            bail!("the Python side exited with {status}");
        }
        Ok(summary)
    }
}

impl Drop for PySide {
    fn drop(&mut self) {
        if self.alive() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// One way's latencies at one size, and the Python side's per-frame preparation times.
struct Measured {
    /// Payload (iceoryx2) or pickled message (pickle) bytes.
    bytes: u64,
    /// Send stamp → planes read here, per measured frame (ns).
    latency_ns: Vec<u64>,
    /// Python's loan + copies, or `pickle.dumps`, per measured frame (ns).
    prepare_ns: Vec<u64>,
    /// `pickle.loads` of the last message on the Python side (ns); empty for iceoryx2.
    loads_ns: Vec<u64>,
}

fn ns_list(v: &serde_json::Value, key: &str) -> Result<Vec<u64>> {
    v[key]
        .as_array()
        .with_context(|| format!("the summary has no {key}: {v}"))?
        .iter()
        .map(|x| x.as_u64().with_context(|| format!("{key} holds {x}")))
        .collect()
}

/// The measured frames of a summary's per-frame list (warm-up dropped).
fn measured_part(mut v: Vec<u64>) -> Vec<u64> {
    v.drain(..WARMUP.min(v.len()));
    v
}

/// Handoff through iceoryx2, received with the crate's frame path.
fn via_iceoryx2(scratch: &mut Scratch, width: u32, height: u32) -> Result<Measured> {
    let prefix = scratch.service_prefix("iox");
    let options = scratch.options();
    let config = options.iceoryx2_config()?;
    let node = NodeBuilder::new()
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc_threadsafe::Service>()
        .map_err(|e| anyhow!("create the iceoryx2 node: {e:?}"))?;
    let root = scratch.iox_root();
    let mut py = PySide::spawn(
        scratch,
        &[
            "--transport".into(),
            "iceoryx2".into(),
            "--width".into(),
            width.to_string(),
            "--height".into(),
            height.to_string(),
            "--frames".into(),
            (WARMUP + MEASURED).to_string(),
            "--service".into(),
            prefix.clone(),
            "--iceoryx2-prefix".into(),
            scratch.iox_prefix.clone(),
            "--iceoryx2-root".into(),
            format!("{}/", root.display()),
        ],
    )?;
    let ready = py.line()?;
    let align = Alignment::new(PAYLOAD_ALIGNMENT).context("the payload alignment")?;
    let frames = node
        .service_builder(&ServiceName::new(&frames_service(&prefix))?)
        .publish_subscribe::<[u8]>()
        .user_header::<HabitatFrameHeader>()
        .payload_alignment(align)
        .open()
        .map_err(|e| anyhow!("open {}: {e:?}", frames_service(&prefix)))?;
    let sent = node
        .service_builder(&ServiceName::new(&sent_service(&prefix))?)
        .event()
        .open()
        .map_err(|e| anyhow!("open {}: {e:?}", sent_service(&prefix)))?;
    let subscriber = frames
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow!("create the subscriber: {e:?}"))?;
    let listener = sent
        .listener_builder()
        .create()
        .map_err(|e| anyhow!("create the listener: {e:?}"))?;
    let mut latency_ns = Vec::with_capacity(WARMUP + MEASURED);
    let mut checksum = 0u64;
    for want in 1..=(WARMUP + MEASURED) as u64 {
        py.release()?;
        let start = Instant::now();
        let sample = loop {
            listener
                .timed_wait(|_| {}, Duration::from_millis(100))
                .map_err(|e| anyhow!("wait for frame {want}: {e:?}"))?;
            if let Some(s) = subscriber
                .receive()
                .map_err(|e| anyhow!("receive frame {want}: {e:?}"))?
            {
                break s;
            }
            if start.elapsed() > FRAME_TIMEOUT || !py.alive() {
                bail!("frame {want} did not arrive");
            }
        };
        let (seq, stamp) = (sample.user_header().seq, sample.user_header().request_id);
        if seq != want {
            bail!("got frame {seq}, expected {want}");
        }
        let frame = BridgeFrame::from_sample(sample, width, height)?;
        checksum += touch(bytemuck::cast_slice(frame.depth_m()));
        checksum += touch(bytemuck::cast_slice(frame.instance()));
        checksum += touch(frame.rgba());
        latency_ns.push(monotonic_ns().saturating_sub(stamp));
        drop(frame);
    }
    black_box(checksum);
    let summary = py.finish()?;
    drop((listener, subscriber, sent, frames, node));
    Ok(Measured {
        bytes: ready["frame_bytes"].as_u64().context("frame_bytes")?,
        latency_ns: measured_part(latency_ns),
        prepare_ns: measured_part(ns_list(&summary, "prepare_ns")?),
        loads_ns: Vec::new(),
    })
}

/// The baseline: the same planes pickled and sent over a Unix socket, read here into a buffer.
fn via_pickle(scratch: &mut Scratch, width: u32, height: u32) -> Result<Measured> {
    scratch.next += 1;
    let path = scratch
        .dir
        .path()
        .join(format!("pickle{}.sock", scratch.next));
    let socket = UnixListener::bind(&path).with_context(|| format!("bind {}", path.display()))?;
    socket.set_nonblocking(true)?;
    let mut py = PySide::spawn(
        scratch,
        &[
            "--transport".into(),
            "pickle".into(),
            "--width".into(),
            width.to_string(),
            "--height".into(),
            height.to_string(),
            "--frames".into(),
            (WARMUP + MEASURED).to_string(),
            "--socket".into(),
            path.to_string_lossy().into_owned(),
        ],
    )?;
    let start = Instant::now();
    let mut stream = loop {
        match socket.accept() {
            Ok((s, _)) => break s,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                if start.elapsed() > FRAME_TIMEOUT || !py.alive() {
                    bail!("the Python side did not connect to {}", path.display());
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            Err(e) => return Err(e).context("accept"),
        }
    };
    stream.set_nonblocking(false)?;
    stream.set_read_timeout(Some(FRAME_TIMEOUT))?;
    py.line()?;
    let mut buf: Vec<u8> = Vec::new();
    let mut latency_ns = Vec::with_capacity(WARMUP + MEASURED);
    let mut checksum = 0u64;
    let mut bytes = 0u64;
    for want in 1..=(WARMUP + MEASURED) as u64 {
        py.release()?;
        let mut prefix = [0u8; 24];
        stream.read_exact(&mut prefix).context("read a prefix")?;
        let word = |i: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&prefix[8 * i..8 * i + 8]);
            u64::from_le_bytes(b)
        };
        let (len, stamp, seq) = (word(0) as usize, word(1), word(2));
        if seq != want {
            bail!("got message {seq}, expected {want}");
        }
        if buf.len() < len {
            buf.resize(len, 0);
        }
        stream
            .read_exact(&mut buf[..len])
            .context("read a message")?;
        checksum += touch(&buf[..len]);
        latency_ns.push(monotonic_ns().saturating_sub(stamp));
        bytes = len as u64;
    }
    black_box(checksum);
    let summary = py.finish()?;
    drop(stream);
    let _ = std::fs::remove_file(&path);
    Ok(Measured {
        bytes,
        latency_ns: measured_part(latency_ns),
        prepare_ns: measured_part(ns_list(&summary, "prepare_ns")?),
        loads_ns: ns_list(&summary, "loads_ns")?,
    })
}

/// The `q`-quantile (nearest rank) of `v`, in milliseconds.
fn quantile_ms(v: &[u64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_unstable();
    let i = ((q * s.len() as f64).ceil() as usize).clamp(1, s.len()) - 1;
    s[i] as f64 / 1e6
}

fn median_ms(v: &[u64]) -> f64 {
    quantile_ms(v, 0.5)
}

/// Per-frame differences `a − b` (the part of the latency after Python's preparation).
fn minus(a: &[u64], b: &[u64]) -> Vec<u64> {
    a.iter().zip(b).map(|(x, y)| x.saturating_sub(*y)).collect()
}

/// One row of the handoff table.
struct Row {
    label: &'static str,
    iox: Measured,
    pickle: Measured,
}

fn handoff_rows(scratch: &mut Scratch) -> Result<Vec<Row>> {
    let mut rows = Vec::new();
    for (label, side) in [
        ("1280² protocol frame (RGBA)", 1280u32),
        ("320² protocol frame (RGBA)", 320),
    ] {
        eprintln!("handoff: {label} through iceoryx2 ...");
        let iox = via_iceoryx2(scratch, side, side)?;
        eprintln!("handoff: {label} pickled over a Unix socket ...");
        let pickle = via_pickle(scratch, side, side)?;
        rows.push(Row { label, iox, pickle });
    }
    Ok(rows)
}

fn print_handoff(rows: &[Row]) {
    println!();
    println!(
        "frame handoff Python → Rust, {MEASURED} frames after {WARMUP} warm-up, one at a time \
         (latency = CLOCK_MONOTONIC send stamp, taken with the frame in hand, → every plane read \
         on the Rust side)"
    );
    for r in rows {
        let (i, p) = (&r.iox, &r.pickle);
        let (im, pm) = (median_ms(&i.latency_ns), median_ms(&p.latency_ns));
        println!("  {}:", r.label);
        println!(
            "    iceoryx2: {} B payload, median {im:.3} ms, p95 {:.3} ms; of which Python's loan \
             + np.copyto per plane {:.3} ms, send → planes read {:.3} ms (medians)",
            i.bytes,
            quantile_ms(&i.latency_ns, 0.95),
            median_ms(&i.prepare_ns),
            median_ms(&minus(&i.latency_ns, &i.prepare_ns)),
        );
        println!(
            "    pickle over a Unix socket: {} B message, median {pm:.3} ms, p95 {:.3} ms; of \
             which pickle.dumps {:.3} ms, sendall → read into a buffer {:.3} ms (medians); a \
             Python receiver's pickle.loads would add {:.3} ms",
            p.bytes,
            quantile_ms(&p.latency_ns, 0.95),
            median_ms(&p.prepare_ns),
            median_ms(&minus(&p.latency_ns, &p.prepare_ns)),
            median_ms(&p.loads_ns),
        );
        println!("    ratio pickle / iceoryx2 (medians): {:.1}x", pm / im);
        if r.label.starts_with("1280") {
            let handoff = median_ms(&minus(&i.latency_ns, &i.prepare_ns));
            println!(
                "    target: the handoff (send → planes read in Rust) median ≤ {TARGET_MS} ms: {} \
                 ({handoff:.3} ms; {:.1}x faster than pickle's sendall → read); with Python's \
                 one np.copyto out of habitat's buffers: {im:.3} ms",
                if handoff <= TARGET_MS {
                    "met"
                } else {
                    "NOT met"
                },
                median_ms(&minus(&p.latency_ns, &p.prepare_ns)) / handoff,
            );
        }
    }
}

/// Writes the stand-in test room the crate's tests use (`bridge/tests/scenes.py`,
/// `write_scene(folder, semantic=True)`) and returns its scene file. The one place that knows
/// the stand-in's scene format, so it can follow a change of it.
fn standin_scene(scratch: &Scratch) -> Result<PathBuf> {
    let folder = scratch.dir.path().join("scenes");
    let script = "import json, sys\nsys.path.insert(0, sys.argv[1])\nimport scenes\n\
                  print(json.dumps(scenes.write_scene(sys.argv[2], semantic=True)))";
    let out = Command::new(&scratch.python)
        .arg("-c")
        .arg(script)
        .arg(scratch.repo.join("bridge/tests"))
        .arg(&folder)
        .env("PYTHONPATH", scratch.pythonpath(&[]))
        .output()
        .context("write the stand-in scene")?;
    if !out.status.success() {
        bail!(
            "writing the stand-in scene failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let paths: serde_json::Value = serde_json::from_slice(&out.stdout)?;
    let scene = paths["scene"].as_str().context("no scene path")?;
    Ok(PathBuf::from(scene))
}

/// Frames per second of the bridge loop at one size.
struct Loop {
    side: u32,
    frames: usize,
    elapsed: Duration,
}

/// `render` + `take_frame` + planes read in place, in a loop, through the real bridge on the
/// stand-in: 2 warm-up frames, then frames until `budget` has passed (at least 5).
fn bridge_loop(scratch: &mut Scratch, side: u32, budget: Duration) -> Result<Loop> {
    let spawn = BridgeSpawn {
        python: scratch.python.clone(),
        service_prefix: scratch.service_prefix("bridge"),
        options: scratch.options(),
        config_file: None,
        log_level: Some("warning".to_owned()),
        env: vec![(
            "PYTHONPATH".to_owned(),
            scratch.pythonpath(&[scratch.repo.join("bridge/tests/standin")]),
        )],
        stop_grace: Duration::from_secs(5),
    };
    let scene = standin_scene(scratch)?;
    let mut bridge = BridgeProcess::start(&spawn)?;
    let c = bridge.client();
    let _: serde_json::Value = c.request(
        Kind::LoadScene,
        &serde_json::json!({
            "scene": scene, "semantic": "on",
            "sensor": {"width": side, "height": side, "hfov_deg": 120.0},
        }),
    )?;
    #[derive(serde::Deserialize)]
    struct Rendered {
        seq: u64,
        request_id: u64,
    }
    let mut checksum = 0u64;
    let mut render = |i: usize| -> Result<()> {
        let yaw = i as f64 * 0.1;
        let r: Rendered = c.request(
            Kind::Render,
            &serde_json::json!({"position": [2.5, 0.0, 3.0], "yaw_rad": yaw}),
        )?;
        let frame = c.take_frame(r.request_id, r.seq, side, side, FRAME_TIMEOUT)?;
        checksum += touch(bytemuck::cast_slice(frame.depth_m()));
        checksum += touch(bytemuck::cast_slice(frame.instance()));
        checksum += touch(frame.rgba());
        Ok(())
    };
    for i in 0..2 {
        render(i)?;
    }
    let start = Instant::now();
    let mut frames = 0;
    while frames < 5 || start.elapsed() < budget {
        render(frames + 2)?;
        frames += 1;
    }
    let elapsed = start.elapsed();
    black_box(checksum);
    let status = bridge.stop()?;
    if !status.success() {
        bail!("the bridge exited with {status}");
    }
    Ok(Loop {
        side,
        frames,
        elapsed,
    })
}

/// The 1-minute load average (the machine is shared: a busy one widens the p95s).
fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().map(str::to_owned))
        .unwrap_or_else(|| "?".to_owned())
}

fn main() -> Result<()> {
    let mut scratch = Scratch::new()?;
    let load_before = load_average();
    let rows = handoff_rows(&mut scratch)?;
    let mut loops = Vec::new();
    for side in [320u32, 1280] {
        eprintln!("bridge loop at {side}² on the stand-in ...");
        loops.push(bridge_loop(&mut scratch, side, Duration::from_secs(20))?);
    }
    println!();
    println!(
        "{} cores, load average {load_before} before the run, {} after",
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        load_average()
    );
    print_handoff(&rows);
    println!();
    println!(
        "bridge loop on the stand-in habitat_sim (render request → reply → take_frame → planes \
         read in place; the reply carries no timings, so end to end only)"
    );
    for l in &loops {
        let per = l.elapsed.as_secs_f64() * 1e3 / l.frames as f64;
        let handoff = rows
            .iter()
            .find(|r| r.label.starts_with(&format!("{}²", l.side)) && r.label.contains("RGB)"))
            .map(|r| median_ms(&r.iox.latency_ns));
        println!(
            "  {}²: {:.2} frames/s, {per:.2} ms per frame ({} frames in {:.1} s){}",
            l.side,
            l.frames as f64 / l.elapsed.as_secs_f64(),
            l.frames,
            l.elapsed.as_secs_f64(),
            handoff
                .map(|h| format!(
                    "; the frame handoff alone (above) is {h:.3} ms of it ({:.1}%)",
                    100.0 * h / per
                ))
                .unwrap_or_default()
        );
    }
    let left = scratch.wait_clean();
    if left.is_empty() {
        println!("  iceoryx2 files left by the run: none (the global_mgmt segment is removed too)");
    } else {
        println!(
            "  iceoryx2 files left by the run (removed now): {}",
            left.iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    Ok(())
}
