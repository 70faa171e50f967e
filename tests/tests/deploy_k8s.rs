//! The Kubernetes manifests in deploy/k8s validate against the Kubernetes schemas.
//!
//! The validator is `kubernetes-validate` (PyPI), which carries the official OpenAPI schemas of
//! each Kubernetes release; `.ci/run` installs it. Validation is strict: unknown fields fail.

use std::path::{Path, PathBuf};
use std::process::Command;

/// The Kubernetes release the manifests are written for (grpc probes need 1.24 or newer).
const K8S_VERSION: &str = "1.30";

fn k8s_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/k8s")
}

fn validator() -> &'static str {
    let ok = Command::new("kubernetes-validate")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        ok,
        "kubernetes-validate is not installed: `pip install kubernetes-validate` (.ci/run does this)"
    );
    "kubernetes-validate"
}

/// The `resources:` list of kustomization.yaml (a flat list of file names).
fn kustomize_resources() -> Vec<String> {
    let text = std::fs::read_to_string(k8s_dir().join("kustomization.yaml")).unwrap();
    let mut in_resources = false;
    let mut out = Vec::new();
    for line in text.lines() {
        if line.starts_with("resources:") {
            in_resources = true;
            continue;
        }
        if in_resources {
            match line.trim_start().strip_prefix("- ") {
                Some(name) if line.starts_with("  ") => out.push(name.trim().to_string()),
                _ => break,
            }
        }
    }
    out
}

fn validate(files: &[PathBuf]) -> std::process::Output {
    Command::new(validator())
        .args(["--strict", "--no-warn", "-k", K8S_VERSION])
        .args(files)
        .output()
        .unwrap()
}

#[test]
fn every_kustomize_resource_exists_and_validates_strictly() {
    let resources = kustomize_resources();
    for needed in [
        "learner.yaml",
        "learner-service.yaml",
        "worker.yaml",
        "configmap.yaml",
        "secret.yaml",
    ] {
        assert!(
            resources.iter().any(|r| r == needed),
            "kustomization.yaml lacks {needed}: {resources:?}"
        );
    }
    let files: Vec<PathBuf> = resources.iter().map(|r| k8s_dir().join(r)).collect();
    for f in &files {
        assert!(
            f.exists(),
            "kustomization.yaml lists {} which does not exist",
            f.display()
        );
    }
    let out = validate(&files);
    let report = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success(),
        "manifests failed validation:\n{report}"
    );
    assert_eq!(
        report.matches("passed").count(),
        files.len(),
        "not every file passed:\n{report}"
    );
}

#[test]
fn the_validator_rejects_a_broken_manifest() {
    // A negative control: the same worker Deployment with a misspelt field and a string replica
    // count must fail, or the test above proves nothing.
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(k8s_dir().join("worker.yaml")).unwrap();
    let broken = text
        .replace("replicas: 4", "replicas: \"four\"")
        .replace("readinessProbe:", "readynessProbe:");
    assert_ne!(broken, text);
    let path = dir.path().join("worker.yaml");
    std::fs::write(&path, broken).unwrap();
    let out = validate(&[path]);
    assert!(!out.status.success(), "a broken manifest passed validation");
}
