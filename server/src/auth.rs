//! Who may open a stream, and under which name: the bearer-token interceptor and the worker
//! identities (docs/protocol.md, "Security").
//!
//! Three ways to authenticate a stream, checked in a tonic interceptor before any service code
//! runs ([`TokenCheck`]); refusals are counted in the shared [`crate::status::Counters`]:
//! - **none** (loopback development; the CLI warns beyond loopback);
//! - **one shared token**, the simple default: compared in constant time
//!   ([`subtle::ConstantTimeEq`]) so response timing leaks nothing about its prefix. The Join's
//!   name is whatever the worker says;
//! - **a tokens file** ([`TokensFile`]): one line per worker, its name and the SHA-256 of its own
//!   token. The presented token's hash selects the line, and the interceptor hands the service
//!   the name bound to it ([`BoundName`], in the request's extensions): a Join under any other
//!   name is refused with PERMISSION_DENIED. The file is read again every
//!   [`TOKENS_RELOAD_INTERVAL`] ([`watch_tokens_file`]): a removed line revokes that worker alone
//!   (its open stream is ended, its next one refused), an added line admits a new worker, and
//!   nothing restarts.
//!
//! Mutual TLS (`--tls-client-ca`) is orthogonal: the TLS layer refuses a certificate that is not
//! from that CA (the handshake fails), the interceptor refuses a stream without one
//! ([`TokenCheck::requiring_client_certificates`]; health probes need none), and
//! [`certificate_names`] binds the Join's name to the certificate (it must be one of its DNS
//! names).
//!
//! The file stores hashes, not tokens: reading it does not let anyone join. A token is looked up
//! by its hash in a map, which is not constant-time in the hash, but timing reveals at most
//! something about the SHA-256 of a guess, which says nothing about any stored token.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, RwLock};
use std::time::Duration;

use subtle::ConstantTimeEq;
use tokio::sync::watch;
use tonic::{Request, Status};

use crate::status::Counters;

/// How often [`watch_tokens_file`] reads the tokens file again.
pub const TOKENS_RELOAD_INTERVAL: Duration = Duration::from_secs(1);

/// Longest worker name (the service keeps the first 64 characters of a Join's name).
pub const MAX_NAME_CHARS: usize = 64;

/// SHA-256 of a token: what a tokens file stores.
pub type TokenHash = [u8; 32];

/// SHA-256 of `token`'s bytes.
pub fn token_hash(token: &str) -> TokenHash {
    let digest = ring::digest::digest(&ring::digest::SHA256, token.as_bytes());
    let mut out = [0u8; 32];
    out.copy_from_slice(digest.as_ref());
    out
}

/// Lower-case hex of `bytes`.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// A tokens file's line for a worker: `NAME HEX` with the SHA-256 of its token, what
/// `printf %s "$TOKEN" | sha256sum` prints.
pub fn tokens_file_line(name: &str, token: &str) -> String {
    format!("{name} {}", hex(&token_hash(token)))
}

/// Why a tokens file cannot be used.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum AuthError {
    /// The file could not be read.
    #[error("tokens file {file}: {message}")]
    Io {
        /// The file.
        file: String,
        /// The OS's message.
        message: String,
    },
    /// A line is not `NAME SHA256-HEX`, or repeats a name or a token.
    #[error("tokens file {file}, line {line}: {message}")]
    Line {
        /// The file.
        file: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong and what was expected.
        message: String,
    },
}

/// The credentials of a tokens file: token hash -> worker name, one token per name.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct TokenTable {
    by_hash: BTreeMap<TokenHash, String>,
}

impl TokenTable {
    /// Parses a tokens file: one `NAME SHA256-HEX` per line (the hash may be written
    /// `sha256:HEX`), `#` starts a comment, blank lines are skipped. A name is 1 to 64 printable
    /// characters without spaces; no name and no token may appear twice (every worker has its
    /// own token). `file` names the source in errors.
    pub fn parse(text: &str, file: &str) -> Result<TokenTable, AuthError> {
        let mut by_hash = BTreeMap::new();
        let mut names: BTreeMap<String, usize> = BTreeMap::new();
        let mut lines_of: BTreeMap<TokenHash, usize> = BTreeMap::new();
        for (i, raw) in text.lines().enumerate() {
            let line = i + 1;
            let err = |message: String| AuthError::Line {
                file: file.to_string(),
                line,
                message,
            };
            let content = raw.split('#').next().unwrap_or("").trim();
            if content.is_empty() {
                continue;
            }
            let fields: Vec<&str> = content.split_whitespace().collect();
            let [name, hash] = fields[..] else {
                return Err(err(format!(
                    "{} fields, expected 2: `NAME SHA256-HEX` (the SHA-256 of the worker's token, e.g. from `printf %s \"$TOKEN\" | sha256sum`)",
                    fields.len()
                )));
            };
            if name.chars().count() > MAX_NAME_CHARS || name.chars().any(char::is_control) {
                return Err(err(format!(
                    "name `{}` is not 1 to {MAX_NAME_CHARS} printable characters",
                    name.escape_debug()
                )));
            }
            let hex_part = hash.strip_prefix("sha256:").unwrap_or(hash);
            let digest = parse_hex32(hex_part).ok_or_else(|| {
                err(format!(
                    "`{hash}` is not a SHA-256 in hex (64 characters 0-9a-f)"
                ))
            })?;
            if let Some(first) = names.insert(name.to_string(), line) {
                return Err(err(format!(
                    "`{name}` already has a token on line {first}: one token per worker name"
                )));
            }
            if let Some(first) = lines_of.insert(digest, line) {
                return Err(err(format!(
                    "the token of `{name}` is already the token of line {first}: every worker needs its own token"
                )));
            }
            by_hash.insert(digest, name.to_string());
        }
        Ok(TokenTable { by_hash })
    }

    /// The name bound to a token hash.
    pub fn name_of(&self, hash: &TokenHash) -> Option<&str> {
        self.by_hash.get(hash).map(String::as_str)
    }

    /// Number of credentials.
    pub fn len(&self) -> usize {
        self.by_hash.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.by_hash.is_empty()
    }

    /// The worker names, sorted.
    pub fn names(&self) -> Vec<&str> {
        let mut n: Vec<&str> = self.by_hash.values().map(String::as_str).collect();
        n.sort_unstable();
        n
    }
}

fn parse_hex32(s: &str) -> Option<TokenHash> {
    if s.len() != 64 || !s.is_ascii() {
        return None;
    }
    let mut out = [0u8; 32];
    for (i, b) in out.iter_mut().enumerate() {
        *b = u8::from_str_radix(&s[2 * i..2 * i + 2], 16).ok()?;
    }
    Some(out)
}

/// What a reload changed.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Reloaded {
    /// Names that gained a credential (new, or a new token).
    pub added: Vec<String>,
    /// Names whose credential is gone (removed, or replaced by a new token).
    pub revoked: Vec<String>,
    /// Credentials now in force.
    pub credentials: usize,
}

/// A tokens file and the table in force, shared by the interceptor, the sessions and the
/// reloader. Sessions watch [`TokensFile::subscribe`] and end when their credential is gone.
#[derive(Debug)]
pub struct TokensFile {
    path: PathBuf,
    table: RwLock<Arc<TokenTable>>,
    /// The bytes the table was parsed from (a reload with the same bytes changes nothing).
    text: Mutex<Vec<u8>>,
    /// Bumped at every change of the table.
    generation: watch::Sender<u64>,
}

impl TokensFile {
    /// Reads and parses `path`; an unreadable or malformed file is an error (the learner does
    /// not start).
    pub fn load(path: &Path) -> Result<TokensFile, AuthError> {
        let text = read(path)?;
        let table =
            TokenTable::parse(&String::from_utf8_lossy(&text), &path.display().to_string())?;
        Ok(TokensFile {
            path: path.to_path_buf(),
            table: RwLock::new(Arc::new(table)),
            text: Mutex::new(text),
            generation: watch::channel(0).0,
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The table in force.
    pub fn current(&self) -> Arc<TokenTable> {
        self.table.read().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// Changes whenever the table does.
    pub fn subscribe(&self) -> watch::Receiver<u64> {
        self.generation.subscribe()
    }

    /// Whether `name` is still bound to `hash`.
    pub fn still_bound(&self, hash: &TokenHash, name: &str) -> bool {
        self.current().name_of(hash) == Some(name)
    }

    /// Reads the file again. `Ok(None)`: its bytes did not change. On an error the table in force
    /// stays (a half-written or unreadable file must not lock every worker out).
    pub fn reload(&self) -> Result<Option<Reloaded>, AuthError> {
        let text = read(&self.path)?;
        let mut last = self.text.lock().unwrap_or_else(|p| p.into_inner());
        if *last == text {
            return Ok(None);
        }
        let table = TokenTable::parse(
            &String::from_utf8_lossy(&text),
            &self.path.display().to_string(),
        )?;
        let old = self.current();
        let pairs = |t: &TokenTable| -> Vec<(TokenHash, String)> {
            t.by_hash.iter().map(|(h, n)| (*h, n.clone())).collect()
        };
        let (before, after) = (pairs(&old), pairs(&table));
        let names = |from: &[(TokenHash, String)], not_in: &[(TokenHash, String)]| {
            let mut v: Vec<String> = from
                .iter()
                .filter(|p| !not_in.contains(p))
                .map(|(_, n)| n.clone())
                .collect();
            v.sort();
            v
        };
        let report = Reloaded {
            added: names(&after, &before),
            revoked: names(&before, &after),
            credentials: table.len(),
        };
        *self.table.write().unwrap_or_else(|p| p.into_inner()) = Arc::new(table);
        *last = text;
        self.generation.send_modify(|g| *g += 1);
        Ok(Some(report))
    }
}

fn read(path: &Path) -> Result<Vec<u8>, AuthError> {
    std::fs::read(path).map_err(|e| AuthError::Io {
        file: path.display().to_string(),
        message: e.to_string(),
    })
}

/// Reads the tokens file every `every` until `stop` is raised, logging what changed.
pub async fn watch_tokens_file(
    file: Arc<TokensFile>,
    every: Duration,
    mut stop: watch::Receiver<bool>,
) {
    let mut tick = tokio::time::interval(every);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = stop.wait_for(|s| *s) => return,
        }
        let f = file.clone();
        let Ok(result) = tokio::task::spawn_blocking(move || f.reload()).await else {
            continue;
        };
        match result {
            Ok(None) => {}
            Ok(Some(r)) => {
                tracing::info!(file = %file.path().display(), credentials = r.credentials, added = ?r.added, revoked = ?r.revoked, "reloaded the tokens file")
            }
            Err(e) => {
                tracing::warn!(error = %e, "the tokens file could not be reloaded; the credentials in force stay")
            }
        }
    }
}

/// The name a stream's credential is bound to, put in the request's extensions by
/// [`TokenCheck`] in tokens-file mode: the service refuses a Join under any other name.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BoundName {
    /// The worker name.
    pub name: String,
    /// The hash of the token presented (to notice its revocation).
    pub hash: TokenHash,
}

/// What the interceptor checks.
#[derive(Clone, Debug)]
pub enum Credentials {
    /// Nothing: every request passes (loopback development only; the CLI warns).
    Open,
    /// One token for every worker; names are not verified.
    Shared(Arc<[u8]>),
    /// A token per worker, each bound to a name.
    File(Arc<TokensFile>),
}

impl Credentials {
    /// Short name of the mode for logs and the status: `none`, `shared_token`, `tokens_file`.
    pub fn mode(&self) -> &'static str {
        match self {
            Credentials::Open => "none",
            Credentials::Shared(_) => "shared_token",
            Credentials::File(_) => "tokens_file",
        }
    }
}

/// Checks `authorization: Bearer <token>` on every request, and with mutual TLS that the
/// connection presented a client certificate.
#[derive(Clone)]
pub struct TokenCheck {
    credentials: Credentials,
    counters: Arc<Counters>,
    require_client_cert: bool,
}

/// Why a request's token is refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refusal {
    /// No `authorization` header.
    Missing,
    /// A header that is not `Bearer <token>`, or a token that is not the shared one.
    Wrong,
    /// A token no line of the tokens file holds (never issued, or revoked).
    Unknown,
}

impl TokenCheck {
    /// A check for one shared `token` (`None` lets every request through).
    pub fn new(token: Option<&str>, counters: Arc<Counters>) -> TokenCheck {
        let credentials = match token {
            Some(t) => Credentials::Shared(Arc::from(t.as_bytes())),
            None => Credentials::Open,
        };
        TokenCheck::with(credentials, counters)
    }

    /// A check for `credentials`.
    pub fn with(credentials: Credentials, counters: Arc<Counters>) -> TokenCheck {
        TokenCheck {
            credentials,
            counters,
            require_client_cert: false,
        }
    }

    /// Also refuses (UNAUTHENTICATED) a request whose connection presented no client
    /// certificate. The TLS layer accepts such connections (client authentication is optional
    /// there, so that health probes without a certificate work) but verifies every certificate
    /// that is presented against the client CA: one from another CA fails the handshake.
    pub fn requiring_client_certificates(mut self, required: bool) -> TokenCheck {
        self.require_client_cert = required;
        self
    }

    /// Judges the given metadata value (`Bearer <token>`): `Ok(Some(..))` with the name bound to
    /// the token in tokens-file mode, `Ok(None)` when the token is good and binds no name.
    pub fn judge(&self, header: Option<&[u8]>) -> Result<Option<BoundName>, Refusal> {
        if matches!(self.credentials, Credentials::Open) {
            return Ok(None);
        }
        let value = header.ok_or(Refusal::Missing)?;
        let presented = value.strip_prefix(b"Bearer ").ok_or(Refusal::Wrong)?;
        match &self.credentials {
            Credentials::Open => Ok(None),
            // ct_eq on slices of different lengths returns false without comparing; the length
            // of the token is not a secret worth hiding.
            Credentials::Shared(expected) => {
                if bool::from(presented.ct_eq(expected)) {
                    Ok(None)
                } else {
                    Err(Refusal::Wrong)
                }
            }
            Credentials::File(file) => {
                let token = std::str::from_utf8(presented).map_err(|_| Refusal::Unknown)?;
                let hash = token_hash(token);
                let table = file.current();
                let name = table.name_of(&hash).ok_or(Refusal::Unknown)?;
                Ok(Some(BoundName {
                    name: name.to_string(),
                    hash,
                }))
            }
        }
    }

    /// Whether the given metadata value carries an accepted token.
    pub fn accepts(&self, header: Option<&[u8]>) -> bool {
        self.judge(header).is_ok()
    }

    /// The interceptor function: refuses with UNAUTHENTICATED, or passes the request on with the
    /// bound name (if any) in its extensions.
    #[allow(clippy::result_large_err)]
    pub fn check(&self, mut req: Request<()>) -> Result<Request<()>, Status> {
        if self.require_client_cert && req.peer_certs().is_none_or(|c| c.is_empty()) {
            self.counters.count_unauthenticated();
            tracing::warn!(addr = ?req.remote_addr(), "refused a request without a client certificate");
            return Err(Status::unauthenticated(
                "no client certificate: this learner requires one signed by its client CA (worker --tls-cert, --tls-key)",
            ));
        }
        let header = req
            .metadata()
            .get(proto::AUTHORIZATION_HEADER)
            .map(|v| v.as_bytes());
        match self.judge(header) {
            Ok(bound) => {
                if let Some(b) = bound {
                    req.extensions_mut().insert(b);
                }
                Ok(req)
            }
            Err(refusal) => {
                let reason = match refusal {
                    Refusal::Missing => "missing token",
                    Refusal::Wrong => "wrong token",
                    Refusal::Unknown => "unknown or revoked token",
                };
                self.counters.count_unauthenticated();
                tracing::warn!(reason, addr = ?req.remote_addr(), "refused a request without a valid token");
                let hint = match self.credentials {
                    Credentials::File(_) => {
                        "send `authorization: Bearer <token>` with this worker's own token (worker --token, --token-file or WAVEBREAK_TOKEN), one the learner's tokens file holds"
                    }
                    _ => "send `authorization: Bearer <token>` (worker --token or WAVEBREAK_TOKEN)",
                };
                Err(Status::unauthenticated(format!("{reason}: {hint}")))
            }
        }
    }
}

impl tonic::service::Interceptor for TokenCheck {
    fn call(&mut self, req: Request<()>) -> Result<Request<()>, Status> {
        self.check(req)
    }
}

/// Checks that the client certificate `der` (the leaf the TLS layer verified against the client
/// CA) names `name` among its subjectAltName DNS names (wildcards as in server certificates).
/// `Err` says why not and which names it holds.
pub fn certificate_names(der: &[u8], name: &str) -> Result<(), String> {
    let der = rustls_pki_types::CertificateDer::from(der);
    let cert = webpki::EndEntityCert::try_from(&der)
        .map_err(|e| format!("the client certificate does not parse: {e}"))?;
    let held: Vec<&str> = cert.valid_dns_names().collect();
    let Ok(server_name) = rustls_pki_types::ServerName::try_from(name) else {
        return Err(format!(
            "`{name}` is not a DNS name, so no client certificate can hold it (its DNS names: {held:?})"
        ));
    };
    if !matches!(server_name, rustls_pki_types::ServerName::DnsName(_)) {
        return Err(format!(
            "`{name}` is an IP address, not a DNS name (the certificate's DNS names: {held:?})"
        ));
    }
    cert.verify_is_valid_for_subject_name(&server_name)
        .map_err(|_| format!("the client certificate is for {held:?}, not for `{name}`"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compares_tokens() {
        let counters = Arc::new(Counters::default());
        let check = TokenCheck::new(Some("s3cret"), counters.clone());
        assert!(check.accepts(Some(b"Bearer s3cret")));
        assert!(!check.accepts(Some(b"Bearer s3cre")));
        assert!(!check.accepts(Some(b"Bearer s3cret!")));
        assert!(!check.accepts(Some(b"s3cret")));
        assert!(!check.accepts(None));
        let open = TokenCheck::new(None, counters);
        assert!(open.accepts(None));
    }

    #[test]
    fn interceptor_counts_refusals() {
        let counters = Arc::new(Counters::default());
        let check = TokenCheck::new(Some("t"), counters.clone());
        let err = check.check(Request::new(())).unwrap_err();
        assert_eq!(err.code(), tonic::Code::Unauthenticated);
        assert_eq!(counters.rejects().get("unauthenticated"), Some(&1));
    }

    #[test]
    fn hashes_are_sha256() {
        // printf %s abc | sha256sum
        assert_eq!(
            hex(&token_hash("abc")),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        assert_eq!(
            tokens_file_line("w-1", "abc"),
            "w-1 ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn tokens_files_parse_and_errors_name_the_line() {
        let text = format!(
            "# workers\n{}\n\n{}  # the second\nc sha256:{}\n",
            tokens_file_line("a", "ta"),
            tokens_file_line("b", "tb"),
            hex(&token_hash("tc"))
        );
        let t = TokenTable::parse(&text, "f").unwrap();
        assert_eq!(t.names(), ["a", "b", "c"]);
        assert_eq!(t.name_of(&token_hash("tb")), Some("b"));
        assert_eq!(t.name_of(&token_hash("tx")), None);
        let bad = |text: &str| TokenTable::parse(text, "f").unwrap_err().to_string();
        let h = hex(&token_hash("x"));
        assert!(
            bad("a").starts_with("tokens file f, line 1: 1 fields"),
            "{}",
            bad("a")
        );
        assert!(bad("\na 1234").contains("line 2: `1234` is not a SHA-256"));
        let twice = format!("a {h}\nb {h}\n");
        assert!(bad(&twice).contains("line 2: the token of `b` is already the token of line 1"));
        let same_name = format!("a {h}\na {}\n", hex(&token_hash("y")));
        assert!(bad(&same_name).contains("line 2: `a` already has a token on line 1"));
        let long = format!("{} {h}", "n".repeat(65));
        assert!(bad(&long).contains("is not 1 to 64 printable characters"));
    }

    #[test]
    fn a_tokens_file_binds_names_and_reloads() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("tokens");
        let write = |lines: &[(&str, &str)]| {
            let text: Vec<String> = lines.iter().map(|(n, t)| tokens_file_line(n, t)).collect();
            std::fs::write(&path, text.join("\n")).unwrap();
        };
        write(&[("a", "ta"), ("b", "tb")]);
        let file = Arc::new(TokensFile::load(&path).unwrap());
        let counters = Arc::new(Counters::default());
        let check = TokenCheck::with(Credentials::File(file.clone()), counters.clone());
        let bound = check.judge(Some(b"Bearer ta")).unwrap().unwrap();
        assert_eq!(bound.name, "a");
        assert_eq!(check.judge(Some(b"Bearer tz")), Err(Refusal::Unknown));
        assert_eq!(check.judge(None), Err(Refusal::Missing));
        // The interceptor hands the name to the service.
        let mut req = Request::new(());
        req.metadata_mut()
            .insert("authorization", "Bearer tb".parse().unwrap());
        let req = check.check(req).unwrap();
        assert_eq!(req.extensions().get::<BoundName>().unwrap().name, "b");

        let mut generation = file.subscribe();
        assert_eq!(file.reload().unwrap(), None, "same bytes: nothing to do");
        // Revoke a, add c: b's credential is untouched.
        write(&[("b", "tb"), ("c", "tc")]);
        let r = file.reload().unwrap().unwrap();
        assert_eq!(
            (r.added, r.revoked, r.credentials),
            (vec!["c".into()], vec!["a".into()], 2)
        );
        assert!(generation.has_changed().unwrap());
        generation.mark_unchanged();
        assert_eq!(check.judge(Some(b"Bearer ta")), Err(Refusal::Unknown));
        assert!(!file.still_bound(&token_hash("ta"), "a"));
        assert!(file.still_bound(&token_hash("tb"), "b"));
        assert_eq!(check.judge(Some(b"Bearer tc")).unwrap().unwrap().name, "c");
        // A broken file keeps the credentials in force.
        std::fs::write(&path, "b\n").unwrap();
        assert!(matches!(
            file.reload(),
            Err(AuthError::Line { line: 1, .. })
        ));
        assert!(check.accepts(Some(b"Bearer tb")));
        assert!(!generation.has_changed().unwrap());
        std::fs::remove_file(&path).unwrap();
        assert!(matches!(file.reload(), Err(AuthError::Io { .. })));
        assert!(check.accepts(Some(b"Bearer tc")));
    }
}
