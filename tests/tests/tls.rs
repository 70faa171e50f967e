//! TLS with rustls: a learner with a certificate signed by a test CA, a worker that trusts the CA.
//! The certificates are made with the `openssl` command line tool.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use tests::*;

fn openssl(dir: &Path, args: &[&str]) {
    let out = Command::new("openssl")
        .current_dir(dir)
        .args(args)
        .output()
        .expect("the openssl command is needed for this test");
    assert!(
        out.status.success(),
        "openssl {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A CA and a leaf certificate for localhost / 127.0.0.1 signed by it.
fn make_certs(dir: &Path) {
    openssl(
        dir,
        &[
            "req",
            "-x509",
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:P-256",
            "-nodes",
            "-keyout",
            "ca.key",
            "-out",
            "ca.pem",
            "-days",
            "2",
            "-subj",
            "/CN=wavebreak test CA",
        ],
    );
    openssl(
        dir,
        &[
            "req",
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:P-256",
            "-nodes",
            "-keyout",
            "leaf.key",
            "-out",
            "leaf.csr",
            "-subj",
            "/CN=localhost",
        ],
    );
    std::fs::write(dir.join("leaf.ext"), "subjectAltName=DNS:localhost,IP:127.0.0.1\nextendedKeyUsage=serverAuth\nbasicConstraints=CA:FALSE\n").unwrap();
    openssl(
        dir,
        &[
            "x509",
            "-req",
            "-in",
            "leaf.csr",
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca.key",
            "-CAcreateserial",
            "-out",
            "leaf.pem",
            "-days",
            "2",
            "-extfile",
            "leaf.ext",
        ],
    );
}

#[test]
fn worker_trains_over_tls_with_a_token() {
    let dir = tempfile::tempdir().unwrap();
    make_certs(dir.path());
    let run = dir.path().join("run");
    let cert = dir.path().join("leaf.pem");
    let key = dir.path().join("leaf.key");
    let ca = dir.path().join("ca.pem");
    let mut learner = start_learner(
        &run,
        &tiny_config(4, "", ""),
        None,
        &[
            "--tls-cert",
            cert.to_str().unwrap(),
            "--tls-key",
            key.to_str().unwrap(),
            "--token",
            "tls-secret",
        ],
    );
    let url = format!("https://localhost:{}", learner.addr.port());
    let mut w = start_worker(
        dir.path(),
        &url,
        "secure",
        &["--tls-ca", ca.to_str().unwrap(), "--token", "tls-secret"],
    );
    let status = learner.proc.wait_timeout(Duration::from_secs(60));
    assert!(
        status.is_some_and(|s| s.success()),
        "{status:?}\n{}\n{}",
        learner.proc.log_tail(30),
        w.log_tail(30)
    );
    assert_eq!(read_updates(&run).len(), 4);
    let s = w.wait_timeout(Duration::from_secs(10));
    assert!(s.is_some_and(|s| s.success()), "{s:?}\n{}", w.log_tail(20));
}
