//! The dashboard's HTTP endpoints against a real server on port 0: `/api/status` has its
//! documented shape (docs/dashboard.md), `/metrics` parses as Prometheus text, `/healthz`,
//! `/eval.png`, and bad requests get 4xx rather than a panic.

mod common;

use std::collections::{BTreeMap, BTreeSet};

use common::{Fixture, get, request};
use dashboard::testing::parse_prometheus;
use serde_json::Value;

#[tokio::test]
async fn api_status_has_the_documented_shape() {
    let fx = Fixture::start(7, None).await;
    let r = get(fx.addr, "/api/status").await;
    assert_eq!(r.status, 200);
    assert!(
        r.header("content-type")
            .is_some_and(|c| c.starts_with("application/json")),
        "{:?}",
        r.headers
    );
    let j: Value = serde_json::from_slice(&r.body).expect("/api/status is JSON");

    let int = |k: &str| {
        j[k].as_u64()
            .unwrap_or_else(|| panic!("{k} should be a non-negative integer: {}", j[k]))
    };
    let num = |v: &Value, k: &str| {
        assert!(v[k].is_number() || v[k].is_null(), "{k}: {}", v[k]);
    };
    assert_eq!(int("policy_version"), 7);
    assert_eq!(int("env_steps"), 7 * 8192);
    int("target_env_steps");
    int("batches_accepted");
    for k in [
        "started_unix",
        "snapshot_unix",
        "served_unix",
        "env_steps_per_sec",
    ] {
        num(&j, k);
    }
    assert_eq!(j["run_name"], "fake-run");
    assert!(j["mode"].is_string());
    assert!(j["has_eval_png"].is_boolean());

    let workers = j["workers"].as_array().expect("workers is a list");
    assert_eq!(workers.len(), 3);
    for w in workers {
        assert!(
            w["id"].is_u64() && w["envs"].is_u64() && w["batches"].is_u64(),
            "{w}"
        );
        assert!(w["name"].is_string() && w["addr"].is_string() && w["state"].is_string());
        num(w, "steps_per_sec");
        num(w, "last_seen_secs_ago");
    }

    let updates = j["updates"].as_array().expect("updates is a list");
    assert_eq!(updates.len(), 7);
    for u in updates {
        let keys: BTreeSet<&str> = u.as_object().unwrap().keys().map(|k| k.as_str()).collect();
        let want: BTreeSet<&str> = dashboard::UpdateRow::FIELDS.into_iter().collect();
        assert_eq!(keys, want);
        assert!(u["version"].is_u64() && u["env_steps"].is_u64());
    }

    let rejects = j["rejects"].as_object().expect("rejects is an object");
    assert!(rejects.values().all(Value::is_u64));
    assert_eq!(rejects["non_finite"], 1);
    for k in ["last", "max"] {
        assert!(j["batch_lag"][k].is_u64(), "batch_lag.{k}");
    }
    num(&j["batch_lag"], "mean");
    let ev = &j["latest_eval"];
    assert!(ev.is_object(), "an eval at version 5: {ev}");
    assert_eq!(ev["version"], 5);

    // max_updates thins the curve, keeping the newest row.
    let j2: Value =
        serde_json::from_slice(&get(fx.addr, "/api/status?max_updates=3").await.body).unwrap();
    let ups = j2["updates"].as_array().unwrap();
    assert_eq!(ups.len(), 3);
    assert_eq!(ups[2]["version"], 7);
    assert_eq!(ups[0]["version"], 1);
    fx.stop().await;
}

#[tokio::test]
async fn empty_status_is_valid_and_non_finite_is_null() {
    let fx = Fixture::start(0, None).await;
    fx.handle.send_modify(|s| {
        std::sync::Arc::make_mut(s).env_steps_per_sec = f64::NAN;
    });
    let j: Value = serde_json::from_slice(&get(fx.addr, "/api/status").await.body).unwrap();
    assert_eq!(j["policy_version"], 0);
    assert!(j["workers"].as_array().unwrap().is_empty());
    assert!(j["env_steps_per_sec"].is_null());
    assert_eq!(j["latest_eval"], Value::Null);
    assert_eq!(j["has_eval_png"], false);
    assert_eq!(get(fx.addr, "/eval.png").await.status, 404);
    let m = get(fx.addr, "/metrics").await.text();
    parse_prometheus(&m);
    fx.stop().await;
}

#[tokio::test]
async fn metrics_parse_as_prometheus_text() {
    let fx = Fixture::start(6, None).await;
    let r = get(fx.addr, "/metrics").await;
    assert_eq!(r.status, 200);
    assert!(
        r.header("content-type")
            .is_some_and(|c| c.starts_with("text/plain; version=0.0.4")),
        "{:?}",
        r.headers
    );
    let families = parse_prometheus(&r.text());
    let value = |name: &str, labels: &[(&str, &str)]| -> f64 {
        let f = families
            .get(name)
            .unwrap_or_else(|| panic!("no family {name}"));
        let want: BTreeMap<String, String> = labels
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        f.samples
            .iter()
            .find(|(l, _)| *l == want)
            .unwrap_or_else(|| panic!("no sample {name}{labels:?}"))
            .1
    };
    assert_eq!(families["wavebreak_env_steps_total"].kind, "counter");
    assert_eq!(value("wavebreak_env_steps_total", &[]), 6.0 * 8192.0);
    assert_eq!(value("wavebreak_batches_total", &[]), 18.0);
    assert_eq!(
        value(
            "wavebreak_rejected_batches_total",
            &[("reason", "stale_version")]
        ),
        2.0
    );
    assert_eq!(families["wavebreak_policy_version"].kind, "gauge");
    assert_eq!(value("wavebreak_policy_version", &[]), 6.0);
    assert_eq!(value("wavebreak_workers", &[]), 3.0);
    assert!(value("wavebreak_env_steps_per_second", &[]) > 0.0);
    for g in [
        "wavebreak_policy_loss",
        "wavebreak_value_loss",
        "wavebreak_entropy",
        "wavebreak_approx_kl",
        "wavebreak_clip_frac",
        "wavebreak_explained_variance",
    ] {
        assert_eq!(families[g].kind, "gauge", "{g}");
        assert!(value(g, &[]).is_finite(), "{g}");
    }
    assert_eq!(
        value(
            "wavebreak_worker_steps_per_second",
            &[("worker", "worker-2"), ("id", "2")]
        ),
        6100.0
    );
    fx.stop().await;
}

#[tokio::test]
async fn page_healthz_png_and_bad_requests() {
    let fx = Fixture::start(4, None).await;
    let page = get(fx.addr, "/").await;
    assert_eq!(page.status, 200);
    assert!(
        page.header("content-type")
            .unwrap()
            .starts_with("text/html")
    );
    let html = page.text();
    for id in [
        "policy-version",
        "chart-return",
        "chart-min-flux",
        "chart-avg-speed",
        "chart-speed-tv",
        "chart-approx-kl",
        "workers",
        "rejects",
        "eval-img",
    ] {
        assert!(html.contains(&format!("id=\"{id}\"")), "page lacks #{id}");
    }
    // Self-contained: nothing is loaded from another origin.
    for external in [
        "src=\"http",
        "href=\"http",
        "src=\"//",
        "href=\"//",
        "@import",
    ] {
        assert!(!html.contains(external), "page loads {external}…");
    }

    let h = get(fx.addr, "/healthz").await;
    assert_eq!((h.status, h.text().trim()), (200, "ok"));

    // No evaluation before version 5.
    assert_eq!(get(fx.addr, "/eval.png").await.status, 404);
    fx.handle
        .send_modify(|s| common::advance(std::sync::Arc::make_mut(s), 5));
    let png = get(fx.addr, "/eval.png").await;
    assert_eq!(png.status, 200);
    assert_eq!(png.header("content-type"), Some("image/png"));
    assert!(png.body.starts_with(b"\x89PNG\r\n\x1a\n"));

    assert_eq!(get(fx.addr, "/nope").await.status, 404);
    assert_eq!(
        get(fx.addr, "/api/status?max_updates=lots").await.status,
        400
    );
    assert_eq!(request(fx.addr, "POST", "/api/status").await.status, 405);
    // A malformed request line is answered (or dropped) without taking the server down.
    {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let mut s = tokio::net::TcpStream::connect(fx.addr).await.unwrap();
        s.write_all(b"\x00\x01garbage\r\n\r\n").await.unwrap();
        let mut sink = Vec::new();
        let _ =
            tokio::time::timeout(std::time::Duration::from_secs(5), s.read_to_end(&mut sink)).await;
    }
    assert_eq!(get(fx.addr, "/healthz").await.status, 200);
    fx.stop().await;
}

#[test]
fn prometheus_parser_accepts_escapes_and_rejects_junk() {
    let ok = "# HELP a_total x\n# TYPE a_total counter\na_total{r=\"q\\\"\\n\\\\\",s=\"\"} 1\n";
    let f = parse_prometheus(ok);
    assert_eq!(f["a_total"].samples[0].0["r"], "q\"\n\\");
    let bad = [
        "x 1\n",
        "# HELP a x\n# TYPE a gauge\na one\n",
        "# HELP b x\n# TYPE b counter\nb 1\n",
    ];
    for b in bad {
        assert!(
            std::panic::catch_unwind(|| parse_prometheus(b)).is_err(),
            "{b:?}"
        );
    }
}
