//! Test support: a strict checker of the Prometheus text exposition format, shared by this crate's
//! tests and `learner-cli`'s live-dashboard tests.
//! Also the small HTTP GET ([`http_get`]) those tests read pages with, and the headless-Chromium
//! helpers.
//!
//! It is meant for tests: on the first violation it panics with a message naming the line, so a
//! failing assertion points at what is wrong. Nothing in the dashboard itself calls it, and it is
//! compiled only with the cargo feature `testing` (off by default; the tests' dev-dependencies
//! turn it on).

use std::collections::BTreeMap;

/// One metric family of the text format.
#[derive(Debug, Default)]
pub struct Family {
    /// The `# TYPE` of the family (counter, gauge, ...).
    pub kind: String,
    /// Whether a `# HELP` line declared it.
    pub help: bool,
    /// Its samples: labels and value, in order.
    pub samples: Vec<(BTreeMap<String, String>, f64)>,
}

/// A strict-enough parser of the Prometheus text format 0.0.4: every sample belongs to a family
/// declared by `# HELP` and `# TYPE` before it, names and labels are well-formed, label values are
/// properly escaped, values are floats (`NaN`, `+Inf`, `-Inf` allowed), counters end in `_total`,
/// and no family is declared twice or has a duplicate series.
pub fn parse_prometheus(text: &str) -> BTreeMap<String, Family> {
    fn valid_name(n: &str) -> bool {
        let mut c = n.chars();
        c.next()
            .is_some_and(|f| f.is_ascii_alphabetic() || f == '_' || f == ':')
            && c.all(|x| x.is_ascii_alphanumeric() || x == '_' || x == ':')
    }
    let mut fams: BTreeMap<String, Family> = BTreeMap::new();
    assert!(text.ends_with('\n'), "exposition must end with a newline");
    for (no, line) in text.lines().enumerate() {
        let ctx = || format!("line {}: {line:?}", no + 1);
        if line.is_empty() {
            continue;
        }
        if let Some(rest) = line.strip_prefix("# HELP ") {
            let (name, _help) = rest.split_once(' ').unwrap_or((rest, ""));
            assert!(valid_name(name), "{}", ctx());
            let f = fams.entry(name.to_owned()).or_default();
            assert!(!f.help, "HELP twice, {}", ctx());
            assert!(f.samples.is_empty(), "HELP after samples, {}", ctx());
            f.help = true;
        } else if let Some(rest) = line.strip_prefix("# TYPE ") {
            let (name, kind) = rest.split_once(' ').expect("TYPE name kind");
            assert!(valid_name(name), "{}", ctx());
            assert!(
                ["counter", "gauge", "histogram", "summary", "untyped"].contains(&kind),
                "{}",
                ctx()
            );
            if kind == "counter" {
                assert!(
                    name.ends_with("_total"),
                    "counter without _total, {}",
                    ctx()
                );
            }
            let f = fams.entry(name.to_owned()).or_default();
            assert!(f.kind.is_empty(), "TYPE twice, {}", ctx());
            assert!(f.samples.is_empty(), "TYPE after samples, {}", ctx());
            f.kind = kind.to_owned();
        } else if line.starts_with('#') {
            continue;
        } else {
            let name_end = line
                .find(['{', ' '])
                .unwrap_or_else(|| panic!("no value, {}", ctx()));
            let name = &line[..name_end];
            assert!(valid_name(name), "{}", ctx());
            let mut rest = &line[name_end..];
            let mut labels = BTreeMap::new();
            if let Some(r) = rest.strip_prefix('{') {
                let mut it = r.chars();
                loop {
                    let mut lname = String::new();
                    let mut c = it
                        .next()
                        .unwrap_or_else(|| panic!("open labels, {}", ctx()));
                    if c == '}' && lname.is_empty() {
                        break;
                    }
                    while c != '=' {
                        lname.push(c);
                        c = it
                            .next()
                            .unwrap_or_else(|| panic!("label without =, {}", ctx()));
                    }
                    assert!(
                        valid_name(&lname) && !lname.contains(':'),
                        "label {lname:?}, {}",
                        ctx()
                    );
                    assert_eq!(it.next(), Some('"'), "{}", ctx());
                    let mut value = String::new();
                    loop {
                        match it.next() {
                            Some('\\') => match it.next() {
                                Some('\\') => value.push('\\'),
                                Some('"') => value.push('"'),
                                Some('n') => value.push('\n'),
                                e => panic!("bad escape {e:?}, {}", ctx()),
                            },
                            Some('"') => break,
                            None => panic!("unterminated label value, {}", ctx()),
                            Some(c) => value.push(c),
                        }
                    }
                    assert!(
                        labels.insert(lname, value).is_none(),
                        "duplicate label, {}",
                        ctx()
                    );
                    match it.next() {
                        Some(',') => {}
                        Some('}') => break,
                        other => panic!("expected , or }} got {other:?}, {}", ctx()),
                    }
                }
                rest = it.as_str();
            }
            assert!(
                rest.starts_with(' '),
                "no space before the value, {}",
                ctx()
            );
            let mut parts = rest.split_whitespace();
            let v = parts
                .next()
                .unwrap_or_else(|| panic!("no value, {}", ctx()));
            let value: f64 = match v {
                "NaN" => f64::NAN,
                "+Inf" => f64::INFINITY,
                "-Inf" => f64::NEG_INFINITY,
                v => v
                    .parse()
                    .unwrap_or_else(|_| panic!("bad value {v:?}, {}", ctx())),
            };
            if let Some(ts) = parts.next() {
                ts.parse::<i64>()
                    .unwrap_or_else(|_| panic!("bad timestamp, {}", ctx()));
            }
            assert!(parts.next().is_none(), "trailing text, {}", ctx());
            let f = fams
                .get_mut(name)
                .unwrap_or_else(|| panic!("sample before its HELP/TYPE, {}", ctx()));
            assert!(
                f.help && !f.kind.is_empty(),
                "missing HELP or TYPE, {}",
                ctx()
            );
            assert!(
                !f.samples.iter().any(|(l, _)| *l == labels),
                "duplicate series, {}",
                ctx()
            );
            f.samples.push((labels, value));
        }
    }
    for (name, f) in &fams {
        assert!(f.help && !f.kind.is_empty(), "{name} lacks HELP or TYPE");
    }
    fams
}

/// The flags every headless-Chromium check of the page uses: no sandbox or GPU (containers), no
/// background traffic, no first-run UI, and a virtual time budget long enough for several polls
/// of `/api/status`. Add `--user-data-dir=<fresh dir>`, `--dump-dom` or `--screenshot=...`.
pub const HEADLESS_CHROMIUM_FLAGS: [&str; 10] = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--no-first-run",
    "--no-default-browser-check",
    "--disable-extensions",
    "--disable-dev-shm-usage",
    "--hide-scrollbars",
    "--virtual-time-budget=6000",
];

/// The Chromium binary: `WAVEBREAK_CHROMIUM` if set, else `chromium`, `chromium-browser` or
/// `google-chrome` on `PATH`. Panics with install instructions when there is none.
pub fn chromium() -> std::path::PathBuf {
    if let Ok(p) = std::env::var("WAVEBREAK_CHROMIUM") {
        let p = std::path::PathBuf::from(p);
        assert!(
            p.is_file(),
            "WAVEBREAK_CHROMIUM={} is not a file",
            p.display()
        );
        return p;
    }
    let path = std::env::var_os("PATH").unwrap_or_default();
    for dir in std::env::split_paths(&path) {
        for name in ["chromium", "chromium-browser", "google-chrome"] {
            let p = dir.join(name);
            if p.is_file() {
                return p;
            }
        }
    }
    panic!(
        "headless Chromium not found: install Debian's package (`apt-get update && apt-get install \
         -y chromium`, as `cargo xtask test` does) or set WAVEBREAK_CHROMIUM to a Chrome/Chromium binary"
    );
}

/// Where tests keep their artifacts (screenshots, DOM dumps): `<target dir>/test-artifacts`,
/// created if needed.
pub fn artifact_dir() -> std::path::PathBuf {
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../target"));
    let dir = target.join("test-artifacts");
    std::fs::create_dir_all(&dir).expect("creating the test-artifacts directory");
    dir
}

/// Text content of the first element of a dumped DOM with `id`, assuming it holds only text.
pub fn text_of<'a>(dom: &'a str, id: &str) -> &'a str {
    let at = dom
        .find(&format!("id=\"{id}\""))
        .unwrap_or_else(|| panic!("DOM has no #{id}"));
    let start = at + dom[at..].find('>').map_or(0, |i| i + 1);
    let end = start + dom[start..].find('<').unwrap_or(dom.len() - start);
    dom[start..end].trim()
}

/// The markup from the element with `id` to the next `</{tag}>`.
pub fn element<'a>(dom: &'a str, id: &str, tag: &str) -> &'a str {
    let at = dom
        .find(&format!("id=\"{id}\""))
        .unwrap_or_else(|| panic!("DOM has no #{id}"));
    let end = at
        + dom[at..]
            .find(&format!("</{tag}>"))
            .unwrap_or_else(|| panic!("#{id} has no closing </{tag}>"));
    &dom[at..end]
}

/// A GET over HTTP/1.1 with `Connection: close` to a dashboard: status code and body, or None
/// when the server cannot be reached or answers garbage. Panics on a chunked body (the dashboard
/// sends sized bodies, and this reader does not de-chunk).
pub fn http_get(addr: std::net::SocketAddr, path: &str) -> Option<(u16, String)> {
    use std::io::{Read, Write};
    use std::time::Duration;
    let mut s = std::net::TcpStream::connect_timeout(&addr, Duration::from_secs(2)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(10))).ok()?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .ok()?;
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).ok()?;
    let raw = String::from_utf8_lossy(&raw).into_owned();
    let (head, body) = raw.split_once("\r\n\r\n")?;
    assert!(
        !head
            .to_ascii_lowercase()
            .contains("transfer-encoding: chunked"),
        "expected a sized body: {head}"
    );
    let code = head.split(' ').nth(1)?.parse().ok()?;
    Some((code, body.to_string()))
}
