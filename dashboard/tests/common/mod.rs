//! Shared test fixtures: a fake training that feeds the status channel, a dashboard on port 0,
//! a minimal HTTP/1.1 client and a tiny PNG encoder (so no extra dev-dependency is needed).

#![allow(dead_code)]

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use dashboard::{EvalRow, LagStats, QuarantineRow, Status, StatusSender, UpdateRow, WorkerRow};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

/// A running dashboard fed by a fake training loop.
pub struct Fixture {
    pub addr: SocketAddr,
    pub handle: StatusSender,
    stop: Option<oneshot::Sender<()>>,
    server: Option<JoinHandle<std::io::Result<()>>>,
    trainer: Option<JoinHandle<()>>,
}

impl Fixture {
    /// Starts the dashboard on 127.0.0.1:0. With `tick = Some(d)`, a fake training publishes
    /// a new update every `d`; either way `steps` updates are published before this returns.
    pub async fn start(steps: u64, tick: Option<Duration>) -> Fixture {
        let mut status = Status {
            run_name: "fake-run".into(),
            mode: "async".into(),
            started_unix: now() - 42.0,
            target_env_steps: 10_000_000,
            ..Default::default()
        };
        for v in 1..=steps {
            advance(&mut status, v);
        }
        let (handle, rx) = dashboard::channel(status);
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (stop, stop_rx) = oneshot::channel::<()>();
        let server = tokio::spawn(dashboard::serve(listener, rx, async {
            let _ = stop_rx.await;
        }));
        let trainer = tick.map(|d| {
            let h = handle.clone();
            tokio::spawn(async move {
                let mut v = steps;
                loop {
                    tokio::time::sleep(d).await;
                    v += 1;
                    h.send_modify(|s| advance(Arc::make_mut(s), v));
                }
            })
        });
        Fixture {
            addr,
            handle,
            stop: Some(stop),
            server: Some(server),
            trainer,
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("http://{}{}", self.addr, path)
    }

    pub fn version(&self) -> u64 {
        self.handle.borrow().policy_version
    }

    /// Stops the fake training and the server, checking the server shut down cleanly.
    pub async fn stop(mut self) {
        if let Some(t) = self.trainer.take() {
            t.abort();
        }
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        if let Some(server) = self.server.take() {
            let res = tokio::time::timeout(Duration::from_secs(10), server)
                .await
                .expect("dashboard did not shut down within 10 s");
            res.expect("dashboard task panicked")
                .expect("dashboard returned an error");
        }
    }
}

pub fn now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

/// One step of the fake training: a new update row, workers, rejects, lag, and an evaluation
/// every 5 versions.
pub fn advance(s: &mut Status, v: u64) {
    let x = v as f64;
    let steps = v * 8192;
    s.policy_version = v;
    s.env_steps = steps;
    s.env_steps_per_sec = 20_000.0 + 500.0 * (x * 0.7).sin();
    s.batches_accepted = v * 3;
    s.snapshot_unix = now();
    s.push_update(UpdateRow {
        version: v,
        env_steps: steps,
        wall_seconds: x * 0.4,
        mean_return: -50.0 + 40.0 * (1.0 - (-x / 8.0).exp()) + (x * 1.3).sin(),
        min_flux: 0.05 + 0.1 * (1.0 - (-x / 10.0).exp()),
        avg_speed: 0.4 + 0.3 * (1.0 - (-x / 12.0).exp()),
        speed_tv: 2.0 * (-x / 9.0).exp() + 0.1,
        policy_loss: -0.01 * (x * 0.9).cos(),
        value_loss: 5.0 * (-x / 6.0).exp(),
        entropy: 1.4 - 0.02 * x,
        approx_kl: 0.01 + 0.005 * (x * 0.5).sin(),
        clip_frac: 0.1 + 0.05 * (x * 0.3).cos(),
        explained_variance: 1.0 - (-x / 5.0).exp(),
        grad_norm: 0.5 + 0.1 * x.sin(),
        learning_rate: 3e-4,
        env_steps_per_sec: s.env_steps_per_sec,
        mean_lag: 0.5 + 0.5 * (x * 0.2).sin().abs(),
        speed_std: 0.14 + 0.02 * (-x / 9.0).exp(),
        travel_time: 1.16 + 0.01 * (x * 0.4).sin(),
        delay: 0.79 - 0.01 * (1.0 - (-x / 10.0).exp()),
        fuel: 5.7 + 0.1 * (x * 0.3).cos(),
    });
    s.workers = (0..3u64)
        .map(|i| WorkerRow {
            id: i + 1,
            name: format!("worker-{}", i + 1),
            addr: format!("10.0.0.{}:5{:04}", i + 10, i),
            envs: 16,
            batches: v + i,
            steps_per_sec: 6_000.0 + 100.0 * i as f64,
            last_seen_secs_ago: 0.1 * i as f64,
            state: if i == 2 && v.is_multiple_of(4) {
                "idle"
            } else {
                "active"
            }
            .into(),
        })
        .collect();
    s.rejects = BTreeMap::from([
        ("stale_version".to_owned(), v / 3),
        ("non_finite".to_owned(), 1),
        ("inconsistent".to_owned(), 3),
    ]);
    s.quarantined = vec![QuarantineRow {
        name: "worker-<b>bad</b>".into(),
        addr: "10.0.0.99:50999".into(),
        rejects: 3,
        last_reject: "inconsistent: logprobs[0] = -1000".into(),
        remaining_secs: 42.5,
    }];
    s.batch_lag = LagStats {
        last: v % 3,
        mean: 0.7,
        max: 2,
    };
    if v.is_multiple_of(5) {
        s.latest_eval = Some(EvalRow {
            version: v,
            env_steps: steps,
            episodes: 4,
            mean_return: -20.0 + x,
            min_flux: 0.12,
            avg_speed: 0.6,
            speed_tv: 0.3,
            speed_std: 0.14,
            throughput: 0.25,
            travel_time: 1.16,
            delay: 0.79,
            fuel: 5.7,
        });
        s.latest_eval_png = Some(Arc::new(fake_time_space_png(160, 90, v)));
    }
}

/// A response of [`get`].
#[derive(Debug)]
pub struct Response {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl Response {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }

    pub fn text(&self) -> String {
        String::from_utf8(self.body.clone()).expect("body is UTF-8")
    }
}

/// A GET (or any method) over HTTP/1.1 with `Connection: close`.
pub async fn request(addr: SocketAddr, method: &str, path: &str) -> Response {
    let mut s = TcpStream::connect(addr).await.unwrap();
    let req = format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
    s.write_all(req.as_bytes()).await.unwrap();
    let mut raw = Vec::new();
    tokio::time::timeout(Duration::from_secs(10), s.read_to_end(&mut raw))
        .await
        .expect("response within 10 s")
        .unwrap();
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("response has a header block");
    let head = String::from_utf8(raw[..split].to_vec()).unwrap();
    let mut lines = head.split("\r\n");
    let status_line = lines.next().unwrap();
    let status: u16 = status_line
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("bad status line {status_line:?}"));
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_owned(), v.trim().to_owned()))
        .collect();
    let mut body = raw[split + 4..].to_vec();
    let chunked = headers.iter().any(|(k, v)| {
        k.eq_ignore_ascii_case("transfer-encoding") && v.eq_ignore_ascii_case("chunked")
    });
    if chunked {
        body = dechunk(&body);
    }
    Response {
        status,
        headers,
        body,
    }
}

pub async fn get(addr: SocketAddr, path: &str) -> Response {
    request(addr, "GET", path).await
}

fn dechunk(mut b: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let eol = b.windows(2).position(|w| w == b"\r\n").expect("chunk size");
        let size = usize::from_str_radix(std::str::from_utf8(&b[..eol]).unwrap().trim(), 16)
            .expect("hex chunk size");
        b = &b[eol + 2..];
        if size == 0 {
            return out;
        }
        out.extend_from_slice(&b[..size]);
        b = &b[size + 2..];
    }
}

/// A small RGB PNG (stored, uncompressed deflate) that looks vaguely like a time-space diagram.
pub fn fake_time_space_png(w: u32, h: u32, seed: u64) -> Vec<u8> {
    let mut raw = Vec::with_capacity(((w * 3 + 1) * h) as usize);
    for y in 0..h {
        raw.push(0); // filter: none
        for x in 0..w {
            let wave = ((x as f64 * 0.08 + y as f64 * 0.05 + seed as f64 * 0.3).sin() + 1.0) / 2.0;
            let d = (wave * 255.0) as u8;
            raw.extend_from_slice(&[d, 40, 255 - d]);
        }
    }
    let mut z = vec![0x78, 0x01];
    let mut chunks = raw.chunks(65_535).peekable();
    while let Some(c) = chunks.next() {
        z.push(u8::from(chunks.peek().is_none()));
        let len = c.len() as u16;
        z.extend_from_slice(&len.to_le_bytes());
        z.extend_from_slice(&(!len).to_le_bytes());
        z.extend_from_slice(c);
    }
    z.extend_from_slice(&adler32(&raw).to_be_bytes());

    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&w.to_be_bytes());
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    png_chunk(&mut png, b"IHDR", &ihdr);
    png_chunk(&mut png, b"IDAT", &z);
    png_chunk(&mut png, b"IEND", &[]);
    png
}

fn png_chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    out.extend_from_slice(&(data.len() as u32).to_be_bytes());
    let mut c = kind.to_vec();
    c.extend_from_slice(data);
    out.extend_from_slice(&c);
    out.extend_from_slice(&crc32_ieee(&c).to_be_bytes());
}

fn crc32_ieee(data: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in data {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 {
                (c >> 1) ^ 0xEDB8_8320
            } else {
                c >> 1
            };
        }
    }
    !c
}

fn adler32(data: &[u8]) -> u32 {
    let (mut a, mut b) = (1u32, 0u32);
    for &d in data {
        a = (a + u32::from(d)) % 65_521;
        b = (b + a) % 65_521;
    }
    (b << 16) | a
}
