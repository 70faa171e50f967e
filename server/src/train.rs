//! `learner train`: flags, the default run, and the final comparison.
//!
//! Without arguments this is README's main command: the learner service on 127.0.0.1 with two
//! in-process workers (the `worker` library, talking real gRPC over loopback), a progress line
//! per update, then a deterministic evaluation of "no control" (every AV drives at V_max, action
//! 1.0) against the trained policy on fixed seeds, printed and written to
//! `<run-dir>/summary.json`. `--local` trains with `learner::train_local` in this process, no
//! network (the baseline the distributed path is measured against).

use std::io::Write;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use anyhow::Context;
use learner::{Policy, PolicyWeights};
use serde::Serialize;

use crate::UsageError;
use crate::config::{Mode, RunConfig};
use crate::logging::LogFormat;
use crate::serve::{Hooks, ServeConfig, TlsIdentity, UpdateReport, serve_with};

/// Flags of `learner train`.
#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    /// Run file: TrainConfig TOML, optionally with a [distributed] table (docs/protocol.md).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Address of the gRPC service (port 0: any free port; the bound one is printed).
    #[arg(long, default_value = "127.0.0.1:50051")]
    pub listen: String,
    /// Workers run inside this process, over loopback gRPC (0: remote workers only).
    #[arg(long, default_value_t = 2)]
    pub local_workers: usize,
    /// Run directory: config, checkpoints, updates.jsonl, status.json, summary.json.
    #[arg(long, default_value = "runs/default")]
    pub run_dir: PathBuf,
    /// Continue from the newest good checkpoint in the run directory.
    #[arg(long)]
    pub resume: bool,
    /// Train in this process without the network (learner::train_local).
    #[arg(long)]
    pub local: bool,
    /// Shared secret workers must present.
    #[arg(long, env = "WAVEBREAK_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// PEM certificate chain for TLS (with --tls-key).
    #[arg(long, requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key for TLS (with --tls-cert).
    #[arg(long, requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// PEM CA the in-process workers trust (default: --tls-cert itself, right for a self-signed
    /// certificate).
    #[arg(long, requires = "tls_cert")]
    pub tls_ca: Option<PathBuf>,
    /// Log format on standard error.
    #[arg(long, value_enum, default_value = "text")]
    pub log_format: LogFormat,
    /// Override the run's env-step budget.
    #[arg(long)]
    pub total_env_steps: Option<u64>,
    /// Override the run's master seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override the collection mode.
    #[arg(long, value_enum)]
    pub mode: Option<Mode>,
    /// Stop after this many updates.
    #[arg(long)]
    pub max_updates: Option<u64>,
    /// Skip the final evaluation and summary.json.
    #[arg(long)]
    pub no_eval: bool,
}

/// The metrics compared in summary.json (means over the evaluation episodes).
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct EvalMetrics {
    /// Mean flux over the road.
    pub avg_flux: f64,
    /// Mean over steps of the minimum flux.
    pub min_flux: f64,
    /// Mean speed of the AVs.
    pub ego_speed: f64,
    /// Density-weighted mean speed.
    pub avg_speed: f64,
    /// Total variation of speed.
    pub speed_tv: f64,
    /// Mean episode return.
    pub episode_return: f64,
}

impl EvalMetrics {
    /// Means over episodes.
    pub fn of(episodes: &[sim::EpisodeSummary]) -> EvalMetrics {
        let n = episodes.len().max(1) as f64;
        let mean = |f: fn(&sim::EpisodeSummary) -> f64| episodes.iter().map(f).sum::<f64>() / n;
        EvalMetrics {
            avg_flux: mean(|e| e.avg_flux),
            min_flux: mean(|e| e.min_flux),
            ego_speed: mean(|e| e.ego_speed),
            avg_speed: mean(|e| e.avg_speed),
            speed_tv: mean(|e| e.speed_tv),
            episode_return: mean(|e| e.episode_return),
        }
    }
}

/// summary.json.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Evaluation seeds.
    pub seeds: Vec<u64>,
    /// Final policy version.
    pub policy_version: u64,
    /// Env steps trained.
    pub env_steps: u64,
    /// Every AV at V_max (action 1.0).
    pub no_control: EvalMetrics,
    /// The trained policy, deterministic.
    pub trained: EvalMetrics,
}

fn usage(msg: impl Into<String>) -> anyhow::Error {
    UsageError(msg.into()).into()
}

/// Builds the run configuration from `--config` and the override flags.
pub fn run_config(args: &TrainArgs) -> anyhow::Result<RunConfig> {
    let mut cfg = match &args.config {
        Some(path) => RunConfig::load(path).map_err(|e| usage(e.to_string()))?,
        None => RunConfig::default(),
    };
    if let Some(n) = args.total_env_steps {
        cfg.train.total_env_steps = n;
    }
    if let Some(s) = args.seed {
        cfg.train.seed = s;
    }
    if let Some(m) = args.mode {
        cfg.distributed.mode = m;
    }
    if let Some(m) = args.max_updates {
        cfg.distributed.max_updates = m;
    }
    cfg.train.validate().map_err(|e| usage(e.to_string()))?;
    cfg.distributed
        .validate("flags")
        .map_err(|e| usage(e.to_string()))?;
    Ok(cfg)
}

/// Runs `learner train`.
pub fn run_cli(args: TrainArgs) -> anyhow::Result<()> {
    crate::logging::init(args.log_format);
    let cfg = run_config(&args)?;
    let scenario = sim::Scenario::load(&cfg.train.scenario)?;
    let weights = if args.local {
        train_in_process(&cfg, &args)?
    } else {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .enable_all()
            .build()?;
        let weights = runtime.block_on(train_distributed(cfg.clone(), &args))?;
        runtime.shutdown_timeout(std::time::Duration::from_secs(1));
        weights
    };
    let Some((weights, env_steps)) = weights else {
        return Ok(());
    };
    if args.no_eval {
        return Ok(());
    }
    let summary = compare(&scenario, &cfg, &weights, env_steps)?;
    print_summary(&summary);
    let path = args.run_dir.join("summary.json");
    std::fs::create_dir_all(&args.run_dir).with_context(|| args.run_dir.display().to_string())?;
    std::fs::write(&path, serde_json::to_vec_pretty(&summary)?)
        .with_context(|| path.display().to_string())?;
    println!("wrote {}", path.display());
    Ok(())
}

fn train_in_process(
    cfg: &RunConfig,
    args: &TrainArgs,
) -> anyhow::Result<Option<(PolicyWeights, u64)>> {
    if !args.resume && args.run_dir.join("checkpoints").exists() {
        tracing::info!(
            "--local without --resume still continues from existing checkpoints (train_local's behaviour)"
        );
    }
    let mut on_update = |r: &learner::UpdateReport| {
        println!(
            "update {:>4}  env steps {:>9}  return {:>9}  kl {:.4}  clip {:.3}  ev {:.3}  {:>7.0} steps/s",
            r.version,
            r.env_steps,
            r.mean_episode_return
                .map_or("-".to_string(), |x| format!("{x:.3}")),
            r.stats.approx_kl,
            r.stats.clip_frac,
            r.stats.explained_variance,
            r.env_steps_per_s
        );
    };
    let outcome = learner::train_local(&cfg.train, Some(&args.run_dir), &mut on_update)?;
    println!(
        "trained {} updates, {} env steps in {:.1} s ({:.0} env steps/s)",
        outcome.updates,
        outcome.env_steps,
        outcome.wall_time_s,
        outcome.env_steps as f64 / outcome.wall_time_s.max(1e-9)
    );
    Ok(Some((outcome.weights, outcome.env_steps)))
}

fn print_progress(r: &UpdateReport) {
    let ret = if r.episodes.episodes > 0 {
        format!("{:.3}", r.episodes.episode_return)
    } else {
        "-".into()
    };
    println!(
        "update {:>4}  env steps {:>9}  workers {}  return {:>8}  min flux {:.4}  kl {:.4}  clip {:.3}  ev {:.3}  {:>7.0} steps/s{}",
        r.version,
        r.env_steps,
        r.batches.len(),
        ret,
        r.episodes.min_flux,
        r.stats.approx_kl,
        r.stats.clip_frac,
        r.stats.explained_variance,
        r.env_steps_per_sec,
        if r.timed_out {
            "  (barrier timed out)"
        } else {
            ""
        }
    );
    let _ = std::io::stdout().flush();
}

async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        if let Ok(mut term) = signal(SignalKind::terminate()) {
            tokio::select! {
                _ = ctrl_c => {}
                _ = term.recv() => {}
            }
            return;
        }
    }
    let _ = ctrl_c.await;
}

fn read(path: &Path) -> anyhow::Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| usage(format!("{}: {e}", path.display())))
}

async fn train_distributed(
    cfg: RunConfig,
    args: &TrainArgs,
) -> anyhow::Result<Option<(PolicyWeights, u64)>> {
    let addr: SocketAddr = args.listen.parse().map_err(|e| {
        usage(format!(
            "--listen {}: {e} (expected HOST:PORT, e.g. 127.0.0.1:50051)",
            args.listen
        ))
    })?;
    let tls = match (&args.tls_cert, &args.tls_key) {
        (Some(c), Some(k)) => Some(TlsIdentity {
            cert_pem: read(c)?,
            key_pem: read(k)?,
        }),
        _ => None,
    };
    let local_ca = match &args.tls_ca {
        Some(path) => Some(read(path)?),
        None => tls.as_ref().map(|t| t.cert_pem.clone()),
    };
    let token = args.token.clone().filter(|t| !t.is_empty());
    if token.is_none() && !addr.ip().is_loopback() {
        tracing::warn!(%addr, "listening beyond loopback without --token: anyone who reaches the port can send batches");
    }
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .with_context(|| format!("cannot listen on {addr}"))?;
    let bound = listener.local_addr()?;
    std::fs::create_dir_all(&args.run_dir).with_context(|| args.run_dir.display().to_string())?;
    // Tests and scripts read the port from here (or from the stdout line below).
    std::fs::write(args.run_dir.join("learner.addr"), bound.to_string())
        .with_context(|| args.run_dir.join("learner.addr").display().to_string())?;
    println!("listening on {bound}");
    tracing::info!(%bound, "listening");
    let _ = std::io::stdout().flush();

    // Local workers: the worker library as tasks of this runtime, over real loopback gRPC.
    let (stop_workers, workers_stop_rx) = tokio::sync::watch::channel(false);
    let mut workers = Vec::new();
    for i in 0..args.local_workers {
        let scheme = if tls.is_some() { "https" } else { "http" };
        let host = if bound.ip().is_unspecified() {
            "127.0.0.1".to_string()
        } else {
            bound.ip().to_string()
        };
        let mut wc = worker::WorkerConfig::new(format!("{scheme}://{host}:{}", bound.port()));
        wc.envs = cfg.train.n_envs;
        wc.token = token.clone();
        wc.name = format!("local-{i}");
        wc.tls_ca = local_ca.clone();
        wc.tls_domain = tls.as_ref().map(|_| "localhost".to_string());
        wc.max_message_bytes = cfg.distributed.max_message_bytes;
        let mut rx = workers_stop_rx.clone();
        workers.push(tokio::spawn(async move {
            worker::run(wc, async move {
                let _ = rx.wait_for(|s| *s).await;
            })
            .await
        }));
    }

    let config = ServeConfig {
        run: cfg,
        run_dir: args.run_dir.clone(),
        resume: args.resume,
        token,
        tls,
    };
    let hooks = Hooks {
        on_update: Some(Box::new(print_progress)),
        ..Hooks::default()
    };
    let outcome = serve_with(listener, config, shutdown_signal(), hooks).await;
    let _ = stop_workers.send(true);
    for w in workers {
        match w.await {
            Ok(Ok(_)) => {}
            Ok(Err(e)) => tracing::warn!(error = %e, "a local worker failed"),
            Err(e) => tracing::warn!(error = %e, "a local worker panicked"),
        }
    }
    let outcome = outcome?;
    let rejects: u64 = outcome.status.rejects.values().sum();
    println!(
        "trained to version {} ({} updates here, {} env steps in total, {:.0} env steps/s, {} rejected){}",
        outcome.weights.version,
        outcome.updates,
        outcome.env_steps,
        outcome.status.env_steps_per_sec,
        rejects,
        if outcome.finished {
            ""
        } else {
            " — stopped before the budget"
        }
    );
    if !outcome.finished {
        return Ok(None);
    }
    Ok(Some((outcome.weights, outcome.env_steps)))
}

/// Evaluates no control and the trained policy on the same fixed seeds.
pub fn compare(
    scenario: &sim::Scenario,
    cfg: &RunConfig,
    weights: &PolicyWeights,
    env_steps: u64,
) -> anyhow::Result<Summary> {
    let n = cfg.train.eval_episodes.max(1) as u64;
    let seeds: Vec<u64> = (0..n).map(|i| cfg.train.eval_seed + i).collect();
    let mut full_speed = |_: &[f32], actions: &mut [f32]| actions.fill(1.0);
    let baseline = learner::evaluate(scenario, &mut full_speed, &seeds)?;
    let policy = Policy::from_weights(weights)?;
    let mut controller = learner::deterministic_controller(&policy);
    let trained = learner::evaluate(scenario, &mut controller, &seeds)?;
    Ok(Summary {
        scenario: scenario.name().to_string(),
        seeds,
        policy_version: weights.version,
        env_steps,
        no_control: EvalMetrics::of(&baseline),
        trained: EvalMetrics::of(&trained),
    })
}

fn print_summary(s: &Summary) {
    println!();
    println!(
        "evaluation on {} seeds ({}), {} after {} env steps:",
        s.seeds.len(),
        s.scenario,
        s.policy_version,
        s.env_steps
    );
    println!(
        "{:<12} {:>10} {:>10} {:>10} {:>10} {:>10}",
        "", "avg_flux", "min_flux", "ego_speed", "avg_speed", "speed_tv"
    );
    for (name, m) in [("no control", &s.no_control), ("trained", &s.trained)] {
        println!(
            "{:<12} {:>10.4} {:>10.4} {:>10.4} {:>10.4} {:>10.4}",
            name, m.avg_flux, m.min_flux, m.ego_speed, m.avg_speed, m.speed_tv
        );
    }
}
