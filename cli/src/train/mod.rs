//! `learner train`: flags, the default run, and the final comparison.
//!
//! Without arguments this is README's main command: the learner service on 127.0.0.1 with two
//! in-process workers (the `worker` library, talking real gRPC over loopback), a progress line
//! per update (an INFO event of target `wavebreak::progress` on stderr: a readable line in text
//! mode, the fields in JSON; see [`crate::logging`]), then a deterministic evaluation of "no
//! control" (every AV drives at V_max, action 1.0) against the trained policy on fixed seeds,
//! printed and written to `<run-dir>/summary.json`. `--local` runs the same training loop
//! (`learner::Trainer::run`, through `run::local::train`) over `batches_per_update` collectors
//! in this process, no network. Both paths keep the run through the `run` library, identically:
//! `run::rundir::prepare` (resume only with `--resume`, else the earlier run set aside;
//! config.toml), the one observer `run::observer::RunObserver` (status.json, updates.jsonl, the
//! dashboard feed and run log, the progress events), the dashboard server
//! (`run::live::start_dashboard`), charts restored on resume (`run::live::restore_history`) and
//! summary.json (`run::summary`).

use std::io::Write;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::Context;
use learner::{CheckpointStore, UpdateReport};
use run::config::{Mode, RunConfig};
use run::live::{self, UpdateFeed};
use run::observer::RunObserver;
use server::serve::{ServeConfig, TlsIdentity};

use crate::UsageError;
use crate::logging::LogFormat;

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
    /// With `--resume`: when no checkpoint loads, move the unreadable run to
    /// `<run-dir>/previous/` and start over instead of stopping.
    #[arg(long)]
    pub fresh: bool,
    /// Train in this process without the network (`run::local::train`: the same loop, run
    /// directory and dashboard).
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
    #[arg(long, value_parser = parse_mode, value_name = "sync|async")]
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

fn parse_mode(s: &str) -> Result<Mode, String> {
    s.parse()
}

/// Runs `learner train`.
pub fn run_cli(args: TrainArgs) -> anyhow::Result<()> {
    crate::logging::init(args.log_format);
    let isa = sim::simd::check_env()?;
    tracing::debug!(simd = %isa, "PDE loops compiled for {isa}");
    let mut cfg = run_config(&args)?;
    // Loaded once, with the run's reward applied and pinned into cfg (config.toml and every
    // checkpoint state the whole reward the run trains on).
    let scenario = run::scenario::load_for_run(&mut cfg.train)?;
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

/// What both paths open before training starts, once the ports are bound: the prepared run
/// directory and its checkpoint store, the dashboard (served when a listener is given) and the
/// observer with the run log and the progress events.
struct Opened {
    checkpoints: CheckpointStore,
    observer: RunObserver,
    dash: dashboard::StatusSender,
    dashboard_task: Option<tokio::task::JoinHandle<std::io::Result<()>>>,
}

/// Prepares the run directory (`run::rundir::prepare`: a resume that cannot resume stops here,
/// naming the files; a fresh run sets the earlier one aside before the run log opens), then the
/// dashboard and the observer. Must be called within a Tokio runtime.
fn open_run(
    cfg: &RunConfig,
    scenario: &sim::Scenario,
    args: &TrainArgs,
    dashboard_listener: Option<tokio::net::TcpListener>,
    stop: tokio::sync::watch::Receiver<bool>,
) -> anyhow::Result<Opened> {
    let checkpoints = run::rundir::prepare(&args.run_dir, cfg, args.resume, args.fresh)?;
    let mut initial = if args.local {
        live::initial_local_status(&args.run_dir, cfg)
    } else {
        live::initial_status(&args.run_dir, cfg)
    };
    if args.resume {
        live::restore_history(&mut initial, &args.run_dir);
    }
    let run_name = initial.run_name.clone();
    let (dash, dash_rx) = dashboard::channel(initial);
    let dashboard_task = match dashboard_listener {
        Some(l) => Some(live::start_dashboard(l, &args.run_dir, dash_rx, stop)?),
        None => None,
    };
    let run_log = dashboard::RunLog::create(&args.run_dir, &run_name)
        .with_context(|| format!("run log in {}", args.run_dir.display()))?;
    let periodic = periodic_eval(args, cfg, scenario);
    let feed = if args.local {
        UpdateFeed::in_process(dash.clone(), Some(run_log), live::local_envs(cfg), periodic)
    } else {
        UpdateFeed::new(dash.clone(), Some(run_log), periodic)
    };
    let workers = !args.local;
    let observer = RunObserver::new(&args.run_dir, feed)
        .with_hook(Box::new(move |r: &UpdateReport| log_progress(r, workers)));
    Ok(Opened {
        checkpoints,
        observer,
        dash,
        dashboard_task,
    })
}

/// `--local`: the training loop over in-process collectors (`run::local::train`) on this
/// thread, with the dashboard on a small runtime of its own.
///
/// No signal handler is installed: Ctrl-C ends the process at once, as it always has for
/// `--local` (the loop cannot be interrupted; every metrics.csv row and updates.jsonl line is
/// already flushed and `--resume` continues from the newest checkpoint).
fn train_in_process(
    cfg: &RunConfig,
    scenario: &sim::Scenario,
    args: &TrainArgs,
) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("dashboard")
        .enable_all()
        .build()?;
    // The dashboard first: a taken port fails before training starts.
    let dashboard_listener = if args.no_dashboard {
        None
    } else {
        Some(runtime.block_on(live::bind_dashboard(&args.dashboard))?)
    };
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let opened = {
        let _guard = runtime.enter();
        open_run(cfg, scenario, args, dashboard_listener, stop_rx)?
    };
    let Opened {
        checkpoints,
        mut observer,
        dashboard_task,
        ..
    } = opened;
    let feed = observer.feed();
    let trained = run::local::train(
        cfg,
        scenario.clone(),
        checkpoints,
        args.resume,
        &mut observer,
    );
    {
        let mut feed = feed.lock().unwrap_or_else(|p| p.into_inner());
        feed.local_finished();
        // The last periodic evaluation writes eval/ too: let it finish first.
        feed.wait_for_evaluations(std::time::Duration::from_secs(30));
    }
    let result = trained.map_err(anyhow::Error::from).and_then(|outcome| {
        println!(
            "trained {} updates, {} env steps in {:.1} s ({:.0} env steps/s)",
            outcome.updates,
            outcome.env_steps,
            outcome.wall_time_s,
            outcome.env_steps as f64 / outcome.wall_time_s.max(1e-9)
        );
        if args.no_eval || !outcome.finished {
            return Ok(());
        }
        final_evaluation(
            &feed,
            scenario,
            cfg,
            args,
            &outcome.weights,
            outcome.env_steps,
        )
    });
    let _ = stop_tx.send(true);
    if let Some(task) = dashboard_task {
        runtime.block_on(live::stop_dashboard(task));
    }
    runtime.shutdown_timeout(std::time::Duration::from_secs(1));
    result
}

/// As both paths end a finished run: the final policy's diagram on the dashboard and eval/* in
/// TensorBoard, then summary.json.
fn final_evaluation(
    feed: &Mutex<UpdateFeed>,
    scenario: &sim::Scenario,
    cfg: &RunConfig,
    args: &TrainArgs,
    weights: &learner::PolicyWeights,
    env_steps: u64,
) -> anyhow::Result<()> {
    live::final_dashboard_eval(
        &mut feed.lock().unwrap_or_else(|p| p.into_inner()),
        scenario,
        weights,
        cfg.train.eval_seed,
        env_steps,
        &args.run_dir,
    );
    run::summary::write_summary(scenario, &args.run_dir, weights, env_steps)?;
    Ok(())
}

/// The dashboard's evaluations during training (`--eval-every-secs`; none without a dashboard).
fn periodic_eval(
    args: &TrainArgs,
    cfg: &RunConfig,
    scenario: &sim::Scenario,
) -> Option<live::PeriodicEval> {
    (args.eval_every_secs.is_finite() && args.eval_every_secs > 0.0 && !args.no_dashboard).then(
        || live::PeriodicEval {
            scenario: scenario.clone(),
            seed: cfg.train.eval_seed,
            run_dir: args.run_dir.clone(),
            every: std::time::Duration::from_secs_f64(args.eval_every_secs),
        },
    )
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

/// The service's TLS identity from the flags, if any.
fn tls_identity(args: &TrainArgs) -> anyhow::Result<Option<TlsIdentity>> {
    Ok(match (&args.tls_cert, &args.tls_key) {
        (Some(c), Some(k)) => Some(TlsIdentity {
            cert_pem: read(c)?,
            key_pem: read(k)?,
            client_ca_pem: args.tls_client_ca.as_deref().map(read).transpose()?,
        }),
        _ => None,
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
    let tls = tls_identity(args)?;
    if args.local_workers > 0 && (args.tokens_file.is_some() || args.tls_client_ca.is_some()) {
        return Err(usage(format!(
            "--tokens-file and --tls-client-ca give every worker a credential of its own, which the {} in-process workers do not have: add --local-workers 0 and start the workers with theirs",
            args.local_workers
        )));
    }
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
        Some(live::bind_dashboard(&args.dashboard).await?)
    };
    // One shutdown for everything: the signal (or the end of the run) raises this flag.
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let signal_task = {
        let stop_tx = stop_tx.clone();
        tokio::spawn(async move {
            shutdown_signal().await;
            let _ = stop_tx.send(true);
        })
    };
    // Both ports are bound before the run directory is touched (a taken port changes nothing);
    // the run directory is prepared before the port is announced (a run that cannot be resumed
    // fails with its files as they were, and nothing says it listens).
    let listener = tokio::net::TcpListener::bind(addr).await.with_context(|| {
        format!("cannot listen on {addr} (choose another address with --listen ADDR)")
    })?;
    let bound = listener.local_addr()?;
    let opened = open_run(&cfg, &scenario, args, dashboard_listener, stop_rx.clone())?;
    // Tests and scripts read the port from here (or from the stdout line below).
    std::fs::write(args.run_dir.join("learner.addr"), bound.to_string())
        .with_context(|| args.run_dir.join("learner.addr").display().to_string())?;
    println!("listening on {bound}");
    tracing::info!(%bound, "listening");
    let _ = std::io::stdout().flush();
    let (stop_workers, workers) =
        spawn_local_workers(&cfg, args, bound, tls.as_ref(), token.clone())?;
    let config = ServeConfig {
        scenario: scenario.clone(),
        run: cfg.clone(),
        checkpoints: opened.checkpoints,
        resume: args.resume,
        token,
        tokens_file: args.tokens_file.clone(),
        tls,
    };
    let feed = opened.observer.feed();
    let (refresh_stop, refresh_stop_rx) = tokio::sync::watch::channel(false);
    let refresher = tokio::spawn(live::refresh_loop(
        opened.observer.status(),
        opened.dash.clone(),
        refresh_stop_rx,
    ));
    let mut stop = stop_rx.clone();
    let stopped = async move {
        let _ = stop.wait_for(|s| *s).await;
    };
    let outcome = server::serve::serve(listener, config, opened.observer, stopped).await;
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
            opened.dash.send_modify(|s| {
                live::apply_snapshot(std::sync::Arc::make_mut(s), &outcome.status);
            });
            finish(&scenario, &cfg, args, outcome, &feed)
        }
        Err(e) => Err(e.into()),
    };
    let _ = stop_tx.send(true);
    signal_task.abort();
    if let Some(task) = opened.dashboard_task {
        live::stop_dashboard(task).await;
    }
    result
}

/// The in-process workers (`--local-workers`): the worker library as tasks of this runtime, over
/// real loopback gRPC; they stop when the returned flag is raised.
#[allow(clippy::type_complexity)]
fn spawn_local_workers(
    cfg: &RunConfig,
    args: &TrainArgs,
    bound: SocketAddr,
    tls: Option<&TlsIdentity>,
    token: Option<String>,
) -> anyhow::Result<(
    tokio::sync::watch::Sender<bool>,
    Vec<tokio::task::JoinHandle<Result<worker::Outcome, worker::WorkerError>>>,
)> {
    let local_ca = match &args.tls_ca {
        Some(path) => Some(read(path)?),
        None => tls.map(|t| t.cert_pem.clone()),
    };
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
        wc.tls_domain = tls.map(|_| "localhost".to_string());
        wc.max_message_bytes = cfg.distributed.max_message_bytes;
        let mut rx = workers_stop_rx.clone();
        workers.push(tokio::spawn(async move {
            worker::run(wc, async move {
                let _ = rx.wait_for(|s| *s).await;
            })
            .await
        }));
    }
    Ok((stop_workers, workers))
}

/// After the service: the final line, and for a finished run the dashboard's evaluation and
/// summary.json.
fn finish(
    scenario: &sim::Scenario,
    cfg: &RunConfig,
    args: &TrainArgs,
    outcome: server::serve::ServeOutcome,
    feed: &Mutex<UpdateFeed>,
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
    final_evaluation(
        feed,
        scenario,
        cfg,
        args,
        &outcome.weights,
        outcome.env_steps,
    )
}
