//! A loopback HTTP server for tests at the VLM boundary: it records every request it receives
//! (head and body, as text) and answers each with one fixed status and JSON body. As an
//! OpenAI-compatible endpoint that answers everything with HTTP 400 it is a broken VLM; as a
//! URL that must receive nothing it catches any request a test's client should never send.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpListener;
use std::sync::{Arc, Mutex};

/// A running catcher (its thread lives until the test process ends).
pub struct Catcher {
    /// `127.0.0.1:PORT`.
    pub addr: String,
    requests: Arc<Mutex<Vec<String>>>,
    partials: Arc<Mutex<Vec<String>>>,
}

impl Catcher {
    /// Starts a catcher that answers every request with `status` and `body`.
    pub fn start(status: u16, body: &str) -> Catcher {
        let listener = TcpListener::bind("127.0.0.1:0").expect("bind a loopback port");
        let addr = listener.local_addr().expect("local addr").to_string();
        let requests = Arc::new(Mutex::new(Vec::new()));
        let seen = requests.clone();
        let partials = Arc::new(Mutex::new(Vec::new()));
        let partial = partials.clone();
        let body = body.to_owned();
        std::thread::spawn(move || {
            for stream in listener.incoming() {
                let Ok(mut stream) = stream else { continue };
                let mut reader = BufReader::new(stream.try_clone().expect("clone the stream"));
                let mut head = String::new();
                let mut len = 0usize;
                let mut complete = false;
                loop {
                    let mut line = String::new();
                    if reader.read_line(&mut line).unwrap_or(0) == 0 {
                        break;
                    }
                    if line == "\r\n" {
                        complete = true;
                        break;
                    }
                    if let Some(v) = line.to_ascii_lowercase().strip_prefix("content-length:") {
                        len = v.trim().parse().unwrap_or(0);
                    }
                    head.push_str(&line);
                }
                let mut buf = vec![0u8; len.min(64 << 20)];
                complete = complete && reader.read_exact(&mut buf).is_ok();
                head.push_str(&String::from_utf8_lossy(&buf));
                if !complete {
                    // A client that gave up mid-request (an aborted run): its partial bytes
                    // are kept apart.
                    partial.lock().expect("catcher log").push(head);
                    continue;
                }
                seen.lock().expect("catcher log").push(head);
                let reason = if status < 300 { "OK" } else { "Error" };
                let _ = write!(
                    stream,
                    "HTTP/1.1 {status} {reason}\r\ncontent-type: application/json\r\n\
                     content-length: {}\r\nconnection: close\r\n\r\n{body}",
                    body.len()
                );
            }
        });
        Catcher {
            addr,
            requests,
            partials,
        }
    }

    /// The base URL as an OpenAI-compatible client takes it (`http://127.0.0.1:PORT/v1`).
    pub fn base_url(&self) -> String {
        format!("http://{}/v1", self.addr)
    }

    /// Every complete request received so far (head and body).
    pub fn requests(&self) -> Vec<String> {
        self.requests.lock().expect("catcher log").clone()
    }

    /// Requests whose client hung up before sending all of it (what arrived of each).
    pub fn partial_requests(&self) -> Vec<String> {
        self.partials.lock().expect("catcher log").clone()
    }
}
