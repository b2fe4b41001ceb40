//! Worker spans join the run's trace (issue 17: "worker spans join the run's trace"), end to
//! end through an OTLP collector: a real nats-server, `scope serve --cluster` and one `scope
//! worker`, both exporting OTLP/HTTP to a collector of the test's own (it decodes the
//! protobuf requests the exporter sends). The coordinator's `cluster_run` span and, on the
//! worker, each episode's `work_item` span and the `episode` span under it share one trace id,
//! and the worker's spans name the worker's service.
#![allow(clippy::expect_used, clippy::unwrap_used)] // the harness fails loudly on a broken setup

mod support;

use opentelemetry_proto::tonic::collector::trace::v1::ExportTraceServiceRequest;
use prost::Message as _;
use scope_cluster::local::LocalServer;
use std::io::{BufRead as _, BufReader, Read as _, Write as _};
use std::net::TcpListener;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use support::cluster::wait_logged;
use support::*;

/// One exported span: its service, trace id (hex) and name.
#[derive(Clone, Debug, PartialEq, Eq)]
struct Exported {
    service: String,
    trace: String,
    name: String,
}

type Spans = Arc<Mutex<Vec<Exported>>>;

/// An OTLP/HTTP traces collector on a free loopback port: every `POST` body is decoded as an
/// `ExportTraceServiceRequest` and its spans kept. Returns its endpoint URL and the spans.
fn collector() -> (String, Spans) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}/v1/traces", listener.local_addr().unwrap());
    let spans: Spans = Arc::default();
    let got = spans.clone();
    std::thread::spawn(move || {
        for conn in listener.incoming() {
            let Ok(conn) = conn else { continue };
            let got = got.clone();
            std::thread::spawn(move || serve(conn, &got));
        }
    });
    (url, spans)
}

/// Answers the requests of one connection (the exporter keeps it alive) until it closes.
fn serve(conn: std::net::TcpStream, got: &Spans) {
    let mut out = conn.try_clone().unwrap();
    let mut r = BufReader::new(conn);
    loop {
        let mut length = 0usize;
        let mut line = String::new();
        if r.read_line(&mut line).unwrap_or(0) == 0 {
            return;
        }
        loop {
            line.clear();
            if r.read_line(&mut line).unwrap_or(0) == 0 {
                return;
            }
            let l = line.trim_end();
            if l.is_empty() {
                break;
            }
            if let Some((k, v)) = l.split_once(':')
                && k.eq_ignore_ascii_case("content-length")
            {
                length = v.trim().parse().unwrap();
            }
        }
        let mut body = vec![0; length];
        r.read_exact(&mut body).unwrap();
        let req = ExportTraceServiceRequest::decode(&body[..]).expect("an OTLP trace export");
        let mut spans = got.lock().unwrap();
        for rs in req.resource_spans {
            let service = rs
                .resource
                .iter()
                .flat_map(|r| r.attributes.iter())
                .find(|a| a.key == "service.name")
                .and_then(|a| a.value.as_ref())
                .map(|v| format!("{:?}", v.value))
                .unwrap_or_default();
            for ss in rs.scope_spans {
                for s in ss.spans {
                    let trace: String = s.trace_id.iter().map(|b| format!("{b:02x}")).collect();
                    spans.push(Exported {
                        service: service.clone(),
                        trace,
                        name: s.name,
                    });
                }
            }
        }
        drop(spans);
        let _ = out.write_all(
            b"HTTP/1.1 200 OK\r\ncontent-type: application/x-protobuf\r\ncontent-length: 0\r\n\r\n",
        );
    }
}

#[test]
fn a_workers_episode_spans_are_in_the_coordinators_run_trace() {
    let dir = tempfile::tempdir().unwrap();
    let nats = LocalServer::start(&dir.path().join("nats"), None).unwrap();
    let url = nats.url();
    let (otlp, spans) = collector();
    let telemetry = |service: &str| {
        sets(&[
            &format!("telemetry.otlp_endpoint={otlp}"),
            &format!("telemetry.service_name={service}"),
        ])
    };
    let mut args = small(0.002);
    args.extend(sets(&["cluster.prefix=TT1", "cluster.heartbeat_s=0.5"]));
    let mut coord_args = args.clone();
    coord_args.extend(["--cluster".to_owned(), url.clone()]);
    coord_args.extend(telemetry("coordinator"));
    let mut worker_args = args.clone();
    worker_args.extend(telemetry("worker-w1"));
    let d = Daemon::start(dir.path(), &coord_args, &[]);
    let _w = support::cluster::worker(dir.path(), &url, &worker_args, "w1", 2, &[]);
    let id = submit(&d.addr, r#"{"variant":"scope","episodes":2,"seed":3}"#).remove(0);
    wait_logged(dir.path(), Duration::from_secs(240), "the run", || {
        status_of(&d.addr, &id) == "finished"
    });
    // The exporters send every few seconds (the batch processor's delay).
    let mut run_trace = None;
    let joined = |spans: &[Exported], t: &str, name: &str| {
        spans
            .iter()
            .filter(|s| s.trace == t && s.name == name && s.service.contains("worker-w1"))
            .count()
    };
    wait_logged(
        dir.path(),
        Duration::from_secs(60),
        "the worker's spans in the run's trace",
        || {
            let s = spans.lock().unwrap().clone();
            run_trace = s
                .iter()
                .find(|x| x.name == "cluster_run" && x.service.contains("coordinator"))
                .map(|x| x.trace.clone());
            run_trace
                .as_deref()
                .is_some_and(|t| joined(&s, t, "work_item") >= 2 && joined(&s, t, "episode") >= 2)
        },
    );
    let t = run_trace.unwrap();
    let s = spans.lock().unwrap().clone();
    assert_ne!(t, "0".repeat(32), "a real trace id");
    // The coordinator's run is one trace: no other trace holds the worker's episodes.
    let elsewhere = s
        .iter()
        .filter(|x| x.name == "work_item" && x.trace != t)
        .count();
    assert_eq!(elsewhere, 0, "work items outside the run's trace: {s:?}");
}
