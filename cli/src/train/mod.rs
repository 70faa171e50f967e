//! `learner train`: flags, the default run, and the final comparison.
//!
//! Without arguments this is README's main command: the learner service on 127.0.0.1 with two
//! in-process workers (the `worker` library, talking real gRPC over loopback), a progress line
//! per update (an INFO event of target `wavebreak::progress` on stderr: a readable line in text
//! mode, the fields in JSON; see [`crate::logging`]), then a deterministic evaluation of "no
//! control" (every AV drives at V_max, action 1.0) against the trained policy on fixed seeds,
//! printed and written to `<run-dir>/summary.json`. `--local` runs the same training loop
//! (`learner::Trainer::run`) over `batches_per_update` collectors in this process, no network,
//! with the same reports feeding the same progress events, config.toml, updates.jsonl, dashboard
//! (episode metrics, periodic evaluations) and run log (`live::UpdateFeed::in_process`). Both
//! paths serve the dashboard through `start_dashboard`, and a resumed run starts its charts from
//! metrics.csv (`live::restore_history`).

use std::io::Write;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use anyhow::Context;
use learner::{Policy, PolicyWeights};
use serde::Serialize;

pub mod live;

use crate::UsageError;
use crate::logging::LogFormat;
use learner::UpdateReport;
use server::config::{Mode, RunConfig};
use server::serve::{Hooks, ServeConfig, TlsIdentity, serve_with};
use server::status::StatusHandle;

/// Flags of `learner train`.
#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    /// Run file: TrainConfig TOML, optionally with a `[distributed]` table (docs/protocol.md).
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
    /// Continue from the newest good checkpoint in the run directory. If the newest does not
    /// load, an older one is used (and said so); if none loads, `learner train` stops with an
    /// error naming them, unless `--fresh` is given.
    #[arg(long)]
    pub resume: bool,
    /// With `--resume` (or `--local` over existing checkpoints): when no checkpoint loads, move
    /// the unreadable run to `<run-dir>/previous/` and start over instead of stopping.
    #[arg(long)]
    pub fresh: bool,
    /// Train in this process without the network (learner::train_local).
    #[arg(long)]
    pub local: bool,
    /// Shared secret workers must present.
    #[arg(long, env = "WAVEBREAK_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// A worker identity per token instead of one shared token: a file of `NAME SHA256-HEX`
    /// lines (the SHA-256 of each worker's own token, `printf %s "$TOKEN" | sha256sum`). A worker
    /// joins only under the name its token is bound to; the file is read again every second, so
    /// removing a line revokes that worker alone. Needs --local-workers 0 (in-process workers
    /// have no token of their own).
    #[arg(long, env = "WAVEBREAK_TOKENS_FILE", conflicts_with = "token")]
    pub tokens_file: Option<PathBuf>,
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
    /// Mutual TLS: PEM CA of the workers' client certificates. Every worker must present one
    /// (the handshake fails otherwise) and join under one of its DNS names. Needs --tls-cert and
    /// --local-workers 0.
    #[arg(long, requires = "tls_cert")]
    pub tls_client_ca: Option<PathBuf>,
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
    /// Address of the dashboard's web server (port 0: any free port; the bound one is printed
    /// and written to `<run-dir>/dashboard.addr`).
    #[arg(
        long,
        default_value = "127.0.0.1:8080",
        conflicts_with = "no_dashboard"
    )]
    pub dashboard: String,
    /// Serve no dashboard (metrics.csv and the TensorBoard events are still written).
    #[arg(long)]
    pub no_dashboard: bool,
    /// During training, evaluate the newest policy for the dashboard's time-space diagram at most
    /// this often, starting after the first update (one deterministic episode on a side thread;
    /// 0: only after training).
    #[arg(long, default_value_t = 60.0, value_name = "SECS")]
    pub eval_every_secs: f64,
}

/// summary.json.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Evaluation seeds: the held-out window of `learner eval` (7 000 000 000 + i, i < 32).
    pub seeds: Vec<u64>,
    /// The reward weights [w1, w2, w3] the policy was trained for (`episode_return` uses them).
    pub reward_weights: [f64; 3],
    /// The whole reward the policy was trained for and `episode_return` uses: the weights, the
    /// deviation term and the delay/fuel weights.
    pub reward: sim::RewardSpec,
    /// Final policy version.
    pub policy_version: u64,
    /// Env steps trained.
    pub env_steps: u64,
    /// Every AV at V_max (action 1.0): the means over the evaluation episodes.
    pub no_control: learner::EpisodeMeans,
    /// The trained policy, deterministic: the means over the evaluation episodes.
    pub trained: learner::EpisodeMeans,
}

fn usage(msg: impl Into<String>) -> anyhow::Error {
    UsageError(msg.into()).into()
}

/// Builds the run configuration from `--config` and the override flags.
pub fn run_config(args: &TrainArgs) -> anyhow::Result<RunConfig> {
    let mut cfg = match &args.config {
        Some(path) => RunConfig::load(path).map_err(|e| usage(e.to_string()))?,
        None => RunConfig::default_run(),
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
    let isa = sim::simd::check_env()?;
    tracing::debug!(simd = %isa, "PDE loops compiled for {isa}");
    let mut cfg = run_config(&args)?;
    let scenario = cfg
        .train
        .scenario_for_training(crate::ngsim_scenario::load(&cfg.train.scenario)?);
    // The run's config.toml (and every checkpoint's TrainConfig) states the whole reward it
    // trains on, including what the scenario left to defaults (the deviation form).
    cfg.train.pin_reward(&scenario.reward());
    // Before anything starts: a resume that cannot resume stops here, naming the files.
    if args.resume || (args.local && args.run_dir.join("checkpoints").exists()) {
        server::rundir::check_resumable(&args.run_dir, cfg.train.keep_checkpoints, args.fresh)?;
    }
    if args.local {
        return train_in_process(&cfg, &scenario, &args);
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let result = runtime.block_on(train_distributed(cfg, scenario, &args));
    runtime.shutdown_timeout(std::time::Duration::from_secs(1));
    result
}

fn write_summary(
    scenario: &sim::Scenario,
    args: &TrainArgs,
    weights: &PolicyWeights,
    env_steps: u64,
) -> anyhow::Result<()> {
    let summary = compare(scenario, weights, env_steps)?;
    print_summary(&summary);
    let path = args.run_dir.join("summary.json");
    std::fs::create_dir_all(&args.run_dir).with_context(|| args.run_dir.display().to_string())?;
    std::fs::write(&path, serde_json::to_vec_pretty(&summary)?)
        .with_context(|| path.display().to_string())?;
    println!("wrote {}", path.display());
    Ok(())
}

/// `--local`: the training loop over in-process collectors (`learner::train_local_with`) on
/// this thread, with the dashboard (on a small runtime of its own) and the run log fed from its
/// reports.
///
/// No signal handler is installed: Ctrl-C ends the process at once, as it always has for
/// `--local` (train_local cannot be interrupted; every metrics.csv row is already flushed and
/// `--resume` continues from the newest checkpoint).
fn train_in_process(
    cfg: &RunConfig,
    scenario: &sim::Scenario,
    args: &TrainArgs,
) -> anyhow::Result<()> {
    let resuming = args.resume || args.run_dir.join("checkpoints").exists();
    if !args.resume && resuming {
        tracing::info!(
            "--local without --resume still continues from existing checkpoints (train_local's behaviour)"
        );
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("dashboard")
        .enable_all()
        .build()?;
    // The dashboard first: a taken port fails before training starts.
    let dashboard_listener = if args.no_dashboard {
        None
    } else {
        Some(runtime.block_on(bind_dashboard(&args.dashboard))?)
    };
    std::fs::create_dir_all(&args.run_dir).with_context(|| args.run_dir.display().to_string())?;
    // The resolved run (file, flags and defaults), as the distributed path writes it.
    write_config(&args.run_dir, cfg)?;
    let mut initial = crate::train::live::initial_local_status(&args.run_dir, cfg);
    if resuming {
        crate::train::live::restore_history(&mut initial, &args.run_dir);
    }
    let run_name = initial.run_name.clone();
    let (dash_tx, dash_rx) = dashboard::channel(initial);
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let dashboard_task = match dashboard_listener {
        Some(l) => {
            let _guard = runtime.enter();
            Some(start_dashboard(l, &args.run_dir, dash_rx, stop_rx)?)
        }
        None => None,
    };
    let run_log = dashboard::RunLog::create(&args.run_dir, &run_name)
        .with_context(|| format!("run log in {}", args.run_dir.display()))?;
    let mut feed = crate::train::live::UpdateFeed::in_process(
        dash_tx,
        Some(run_log),
        crate::train::live::local_envs(cfg),
        periodic_eval(args, cfg, scenario),
    );
    // The same loop as the service's, over collectors in this process, with the same report
    // feeding the same progress line, dashboard and updates.jsonl.
    let updates_jsonl = args.run_dir.join("updates.jsonl");
    let mut on_update = |r: &UpdateReport| {
        log_progress(r, false);
        feed.on_update(r);
        if let Err(e) = server::rundir::append_jsonl(&updates_jsonl, r) {
            tracing::warn!(error = %e, "cannot append to updates.jsonl");
        }
    };
    let limits = learner::Limits {
        max_updates: cfg.distributed.max_updates,
        max_failed_updates: cfg.distributed.max_failed_updates,
    };
    let trained = learner::train_local_with(
        &cfg.train,
        scenario.clone(),
        Some(&args.run_dir),
        limits,
        &mut on_update,
    );
    feed.local_finished();
    // The last periodic evaluation writes eval/ too: let it finish first.
    feed.wait_for_evaluations(std::time::Duration::from_secs(30));
    let result = trained.map_err(anyhow::Error::from).and_then(|outcome| {
        println!(
            "trained {} updates, {} env steps in {:.1} s ({:.0} env steps/s)",
            outcome.updates,
            outcome.env_steps,
            outcome.wall_time_s,
            outcome.env_steps as f64 / outcome.wall_time_s.max(1e-9)
        );
        if args.no_eval {
            return Ok(());
        }
        // As the distributed path does: the final policy's diagram on the dashboard and eval/*
        // in TensorBoard, then summary.json.
        final_dashboard_eval(
            &mut feed,
            scenario,
            &outcome.weights,
            cfg.train.eval_seed,
            outcome.env_steps,
            &args.run_dir,
        );
        write_summary(scenario, args, &outcome.weights, outcome.env_steps)
    });
    let _ = stop_tx.send(true);
    if let Some(task) = dashboard_task {
        runtime.block_on(stop_dashboard(task));
    }
    runtime.shutdown_timeout(std::time::Duration::from_secs(1));
    result
}

/// The final policy's evaluation episode on the dashboard (its time-space diagram, `eval/*` in
/// TensorBoard), both training paths. A failure is logged, not fatal: summary.json follows.
fn final_dashboard_eval(
    feed: &mut crate::train::live::UpdateFeed,
    scenario: &sim::Scenario,
    weights: &PolicyWeights,
    seed: u64,
    env_steps: u64,
    run_dir: &Path,
) {
    match crate::train::live::evaluate_for_dashboard(scenario, weights, seed, env_steps, run_dir) {
        Ok((row, png)) => {
            let version = row.version;
            feed.on_eval(row, Some(png));
            tracing::info!(version, "evaluation diagram on the dashboard");
        }
        Err(e) => tracing::warn!(error = %e, "the dashboard's evaluation episode failed"),
    }
}

/// Writes `<run_dir>/config.toml`: the resolved run (write then rename).
fn write_config(run_dir: &Path, cfg: &RunConfig) -> anyhow::Result<()> {
    Ok(server::rundir::write_atomic(
        &run_dir.join("config.toml"),
        cfg.to_toml_string().as_bytes(),
    )?)
}

/// The dashboard's evaluations during training (`--eval-every-secs`; none without a dashboard).
fn periodic_eval(
    args: &TrainArgs,
    cfg: &RunConfig,
    scenario: &sim::Scenario,
) -> Option<crate::train::live::PeriodicEval> {
    (args.eval_every_secs.is_finite() && args.eval_every_secs > 0.0 && !args.no_dashboard).then(
        || crate::train::live::PeriodicEval {
            scenario: scenario.clone(),
            seed: cfg.train.eval_seed,
            run_dir: args.run_dir.clone(),
            every: std::time::Duration::from_secs_f64(args.eval_every_secs),
        },
    )
}

/// Serves the dashboard on `listener` until `stop` is raised: writes `<run_dir>/dashboard.addr`,
/// prints `dashboard on http://HOST:PORT/` and logs it. Must be called within a Tokio runtime.
fn start_dashboard(
    listener: tokio::net::TcpListener,
    run_dir: &Path,
    rx: dashboard::StatusReceiver,
    mut stop: tokio::sync::watch::Receiver<bool>,
) -> anyhow::Result<tokio::task::JoinHandle<std::io::Result<()>>> {
    let dash_bound = listener.local_addr()?;
    let path = run_dir.join("dashboard.addr");
    std::fs::write(&path, dash_bound.to_string()).with_context(|| path.display().to_string())?;
    let host = if dash_bound.ip().is_unspecified() {
        "127.0.0.1".to_string()
    } else {
        dash_bound.ip().to_string()
    };
    println!("dashboard on http://{host}:{}/", dash_bound.port());
    let _ = std::io::stdout().flush();
    tracing::info!(addr = %dash_bound, url = %format!("http://{host}:{}/", dash_bound.port()), "dashboard");
    Ok(tokio::spawn(dashboard::serve(listener, rx, async move {
        let _ = stop.wait_for(|s| *s).await;
    })))
}

/// Waits (at most 5 s) for the dashboard server to drain after its stop was raised.
async fn stop_dashboard(task: tokio::task::JoinHandle<std::io::Result<()>>) {
    match tokio::time::timeout(std::time::Duration::from_secs(5), task).await {
        Ok(Ok(Ok(()))) => {}
        Ok(Ok(Err(e))) => tracing::warn!(error = %e, "the dashboard server failed"),
        Ok(Err(e)) => tracing::warn!(error = %e, "the dashboard task panicked"),
        Err(_) => tracing::warn!("the dashboard did not drain within 5 s"),
    }
}

/// The progress line of one update (both paths); `workers` shows how many batches (one per
/// worker) the update used, left out for `--local`.
fn progress_line(r: &UpdateReport, workers: bool) -> String {
    let or_dash = |x: Option<f64>, digits: usize| {
        x.map_or_else(|| "-".to_string(), |x| format!("{x:.digits$}"))
    };
    let m = r.finished_episodes();
    format!(
        "update {:>4}  env steps {:>9}  {}return {:>8}  min flux {:>6}  speed {:>6}  kl {:.4}  clip {:.3}  ev {:.3}  {:>7.0} steps/s{}",
        r.version,
        r.env_steps,
        if workers {
            format!("workers {}  ", r.batches.len())
        } else {
            String::new()
        },
        or_dash(m.map(|m| m.episode_return), 3),
        or_dash(m.map(|m| m.min_flux), 4),
        or_dash(m.map(|m| m.avg_speed), 4),
        r.stats.approx_kl,
        r.stats.clip_frac,
        r.stats.explained_variance,
        r.env_steps_per_sec,
        if r.timed_out {
            "  (barrier timed out)"
        } else {
            ""
        }
    )
}

/// The progress event ([`crate::logging::PROGRESS_TARGET`], INFO): the line as its message, the
/// numbers as fields (episode means absent when no episode finished; `workers` absent for
/// `--local`).
fn log_progress(r: &UpdateReport, workers: bool) {
    if !tracing::enabled!(target: crate::logging::PROGRESS_TARGET, tracing::Level::INFO) {
        return;
    }
    let m = r.finished_episodes();
    let s = &r.stats;
    tracing::info!(
        target: crate::logging::PROGRESS_TARGET,
        version = r.version,
        env_steps = r.env_steps,
        workers = workers.then_some(r.batches.len() as u64),
        episodes = r.episodes.episodes as u64,
        mean_return = m.map(|m| m.episode_return),
        min_flux = m.map(|m| m.min_flux),
        avg_speed = m.map(|m| m.avg_speed),
        speed_tv = m.map(|m| m.speed_tv),
        approx_kl = s.approx_kl,
        clip_frac = s.clip_frac,
        explained_variance = s.explained_variance,
        entropy = s.entropy,
        value_loss = s.value_loss,
        policy_loss = s.policy_loss,
        steps_per_sec = r.env_steps_per_sec,
        timed_out = r.timed_out,
        "{}",
        progress_line(r, workers)
    );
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

/// Binds the dashboard's listener, or fails naming the address and the flags.
async fn bind_dashboard(addr: &str) -> anyhow::Result<tokio::net::TcpListener> {
    let parsed: SocketAddr = addr.parse().map_err(|e| {
        usage(format!(
            "--dashboard {addr}: {e} (expected HOST:PORT, e.g. 127.0.0.1:8080)"
        ))
    })?;
    tokio::net::TcpListener::bind(parsed).await.map_err(|e| {
        anyhow::anyhow!(
            "cannot serve the dashboard on {parsed}: {e} (is another learner running? choose another address with --dashboard ADDR, e.g. --dashboard 127.0.0.1:0, or turn it off with --no-dashboard)"
        )
    })
}

async fn train_distributed(
    cfg: RunConfig,
    scenario: sim::Scenario,
    args: &TrainArgs,
) -> anyhow::Result<()> {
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
            client_ca_pem: args.tls_client_ca.as_deref().map(read).transpose()?,
        }),
        _ => None,
    };
    if args.local_workers > 0 && (args.tokens_file.is_some() || args.tls_client_ca.is_some()) {
        return Err(usage(format!(
            "--tokens-file and --tls-client-ca give every worker a credential of its own, which the {} in-process workers do not have: add --local-workers 0 and start the workers with theirs",
            args.local_workers
        )));
    }
    let local_ca = match &args.tls_ca {
        Some(path) => Some(read(path)?),
        None => tls.as_ref().map(|t| t.cert_pem.clone()),
    };
    let token = args.token.clone().filter(|t| !t.is_empty());
    if token.is_none()
        && args.tokens_file.is_none()
        && args.tls_client_ca.is_none()
        && !addr.ip().is_loopback()
    {
        tracing::warn!(%addr, "listening beyond loopback without --token: anyone who reaches the port can send batches");
    }
    // The dashboard first: a taken port fails before anything else has started.
    let dashboard_listener = if args.no_dashboard {
        None
    } else {
        Some(bind_dashboard(&args.dashboard).await?)
    };
    let listener = tokio::net::TcpListener::bind(addr).await.with_context(|| {
        format!("cannot listen on {addr} (choose another address with --listen ADDR)")
    })?;
    let bound = listener.local_addr()?;
    std::fs::create_dir_all(&args.run_dir).with_context(|| args.run_dir.display().to_string())?;
    // Tests and scripts read the port from here (or from the stdout line below).
    std::fs::write(args.run_dir.join("learner.addr"), bound.to_string())
        .with_context(|| args.run_dir.join("learner.addr").display().to_string())?;
    println!("listening on {bound}");
    tracing::info!(%bound, "listening");

    // One shutdown for everything: the signal (or the end of the run) raises this flag.
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let signal_task = {
        let stop_tx = stop_tx.clone();
        tokio::spawn(async move {
            shutdown_signal().await;
            let _ = stop_tx.send(true);
        })
    };

    // A fresh run moves an earlier run's files (metrics.csv and event files included) aside
    // before the run log opens them; serve's own call then finds nothing more to move.
    if !args.resume {
        server::rundir::set_aside_previous_run(&args.run_dir)?;
    }
    // The dashboard, on its own listener; a resumed run starts with its charts' history.
    let mut initial = crate::train::live::initial_status(&args.run_dir, &cfg);
    if args.resume {
        crate::train::live::restore_history(&mut initial, &args.run_dir);
    }
    let run_name = initial.run_name.clone();
    let (dash_tx, dash_rx) = dashboard::channel(initial);
    let dashboard_task = match dashboard_listener {
        Some(l) => Some(start_dashboard(l, &args.run_dir, dash_rx, stop_rx.clone())?),
        None => None,
    };
    let _ = std::io::stdout().flush();
    let run_log = dashboard::RunLog::create(&args.run_dir, &run_name)
        .with_context(|| format!("run log in {}", args.run_dir.display()))?;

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
        scenario: scenario.clone(),
        run: cfg.clone(),
        run_dir: args.run_dir.clone(),
        resume: args.resume,
        token,
        tokens_file: args.tokens_file.clone(),
        tls,
    };
    let service_status = StatusHandle::new();
    let periodic = periodic_eval(args, &cfg, &scenario);
    let feed = Arc::new(Mutex::new(crate::train::live::UpdateFeed::new(
        dash_tx.clone(),
        service_status.clone(),
        Some(run_log),
        periodic,
    )));
    let (refresh_stop, refresh_stop_rx) = tokio::sync::watch::channel(false);
    let refresher = tokio::spawn(crate::train::live::refresh_loop(
        service_status.clone(),
        dash_tx.clone(),
        refresh_stop_rx,
    ));
    let hooks = Hooks {
        status: service_status,
        on_update: Some(Box::new({
            let feed = feed.clone();
            move |r: &UpdateReport| {
                log_progress(r, true);
                feed.lock().unwrap_or_else(|p| p.into_inner()).on_update(r);
            }
        })),
    };
    let mut stop = stop_rx.clone();
    let stopped = async move {
        let _ = stop.wait_for(|s| *s).await;
    };
    let outcome = serve_with(listener, config, stopped, hooks).await;
    let _ = stop_workers.send(true);
    for w in workers {
        match w.await {
            Ok(Ok(_)) => {}
            Ok(Err(e)) => tracing::warn!(error = %e, "a local worker failed"),
            Err(e) => tracing::warn!(error = %e, "a local worker panicked"),
        }
    }
    let _ = refresh_stop.send(true);
    let _ = refresher.await;
    let result = match outcome {
        Ok(outcome) => {
            dash_tx.send_modify(|s| {
                crate::train::live::apply_snapshot(Arc::make_mut(s), &outcome.status);
            });
            finish(&scenario, &cfg, args, outcome, &feed)
        }
        Err(e) => Err(e.into()),
    };
    let _ = stop_tx.send(true);
    signal_task.abort();
    if let Some(task) = dashboard_task {
        stop_dashboard(task).await;
    }
    result
}

/// After the service: the final line, and for a finished run the dashboard's evaluation and
/// summary.json.
fn finish(
    scenario: &sim::Scenario,
    cfg: &RunConfig,
    args: &TrainArgs,
    outcome: server::serve::ServeOutcome,
    feed: &Mutex<crate::train::live::UpdateFeed>,
) -> anyhow::Result<()> {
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
    feed.lock()
        .unwrap_or_else(|p| p.into_inner())
        .wait_for_evaluations(std::time::Duration::from_secs(30));
    if !outcome.finished || args.no_eval {
        return Ok(());
    }
    // One deterministic episode for the dashboard's time-space diagram; the PPO evaluation
    // threads are not needed by anyone else now, so this runs right here.
    final_dashboard_eval(
        &mut feed.lock().unwrap_or_else(|p| p.into_inner()),
        scenario,
        &outcome.weights,
        cfg.train.eval_seed,
        outcome.env_steps,
        &args.run_dir,
    );
    write_summary(scenario, args, &outcome.weights, outcome.env_steps)
}

/// Episodes of the final comparison in summary.json (held-out seeds 7 000 000 000 + i).
pub const SUMMARY_EPISODES: usize = 32;

/// Evaluates no control and the trained policy on the same fixed held-out seeds.
pub fn compare(
    scenario: &sim::Scenario,
    weights: &PolicyWeights,
    env_steps: u64,
) -> anyhow::Result<Summary> {
    // Held-out seeds, disjoint from training episodes and checkpoint evaluations (eval.rs).
    let seeds = crate::eval::held_out_seeds(crate::eval::HELD_OUT_SEED_BASE, SUMMARY_EPISODES);
    let mut full_speed = |_: &[f32], actions: &mut [f32]| actions.fill(1.0);
    let baseline = learner::evaluate(scenario, &mut full_speed, &seeds)?;
    let policy = Policy::from_weights(weights)?;
    let mut controller = learner::deterministic_controller(&policy);
    let trained = learner::evaluate(scenario, &mut controller, &seeds)?;
    Ok(Summary {
        scenario: scenario.name().to_string(),
        seeds,
        reward_weights: scenario.reward_weights(),
        reward: scenario.reward(),
        policy_version: weights.version,
        env_steps,
        no_control: learner::EpisodeMeans::of(&baseline),
        trained: learner::EpisodeMeans::of(&trained),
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
        "(deterministic policy, mean over episodes; return under {})",
        s.reward
    );
    println!(
        "{:<12} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10}",
        "",
        "avg_flux",
        "min_flux",
        "ego_speed",
        "avg_speed",
        "speed_std",
        "speed_tv",
        "throughput",
        "travel_t",
        "delay",
        "fuel_L",
        "return"
    );
    let (a, b) = (&s.no_control, &s.trained);
    for (name, m) in [("no control", a), ("trained", b)] {
        println!(
            "{:<12} {:>10.4} {:>10.4} {:>10.4} {:>10.4} {:>10.4} {:>10.4} {:>10.4} {:>10.4} {:>10.4} {:>10.3} {:>10.4}",
            name,
            m.avg_flux,
            m.min_flux,
            m.ego_speed,
            m.avg_speed,
            m.speed_std,
            m.speed_tv,
            m.throughput,
            m.travel_time,
            m.delay,
            m.fuel,
            m.episode_return
        );
    }
    let pct = |t: f64, n: f64| {
        if n.abs() > 1e-12 {
            format!("{:+.1}%", 100.0 * (t - n) / n.abs())
        } else {
            "-".into()
        }
    };
    println!(
        "{:<12} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10}",
        "change",
        pct(b.avg_flux, a.avg_flux),
        pct(b.min_flux, a.min_flux),
        pct(b.ego_speed, a.ego_speed),
        pct(b.avg_speed, a.avg_speed),
        pct(b.speed_std, a.speed_std),
        pct(b.speed_tv, a.speed_tv),
        pct(b.throughput, a.throughput),
        pct(b.travel_time, a.travel_time),
        pct(b.delay, a.delay),
        pct(b.fuel, a.fuel),
        pct(b.episode_return, a.episode_return)
    );
}
