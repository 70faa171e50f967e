//! Feeds the learner's dashboard (crate `dashboard`) from the training loop, both paths: one
//! [`dashboard::UpdateRow`] per update (pushed to the page and appended to the run directory's
//! metrics.csv and TensorBoard events through [`dashboard::RunLog`]), the workers table and the
//! rejects refreshed about once a second from the run's [`StatusHandle`], and the newest
//! evaluation's time-space diagram.
//!
//! Both paths report the same `learner::UpdateReport` (the training loop is written once) and
//! [`crate::observer::RunObserver`] feeds it to the same [`UpdateFeed::on_update`];
//! `learner train --local` has no service, so its
//! feed ([`UpdateFeed::in_process`]) shows one worker row, `in-process`, for the collectors.
//!
//! A resumed run starts its charts from the run directory's metrics.csv ([`restore_history`]).
//!
//! Every change is a `send_modify` on the dashboard's watch channel: the HTTP side only reads the
//! newest `Arc<Status>`, so a slow browser never holds up training.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use dashboard::{EvalRow, LagStats, RunLog, Status, UpdateRow, WorkerRow, unix_now};

use learner::UpdateReport;

use crate::config::{Mode, RunConfig};
use crate::status::{StatusHandle, StatusSnapshot, WorkerState};

/// Batches over which the mean and max batch lag are taken.
const LAG_WINDOW: usize = 256;

/// The dashboard's initial status for a run.
pub fn initial_status(run_dir: &Path, cfg: &RunConfig) -> Status {
    let run_name = run_dir.file_name().map_or_else(
        || run_dir.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    let now = unix_now();
    Status {
        run_name,
        mode: mode_name(cfg.distributed.mode).to_string(),
        started_unix: now,
        snapshot_unix: now,
        target_env_steps: cfg.train.total_env_steps,
        ..Status::default()
    }
}

/// Name of the worker row `learner train --local` shows (the process itself).
pub const IN_PROCESS_WORKER: &str = "in-process";

/// The dashboard's initial status for `learner train --local`: mode `local` and the one worker
/// row, the process's collectors (`batches_per_update x n_envs` environments), not yet collecting.
pub fn initial_local_status(run_dir: &Path, cfg: &RunConfig) -> Status {
    let mut s = initial_status(run_dir, cfg);
    s.mode = "local".to_string();
    s.workers = vec![in_process_worker(local_envs(cfg), 0, 0.0, "idle")];
    s
}

/// Environments of the in-process collectors of `--local`.
pub fn local_envs(cfg: &RunConfig) -> usize {
    cfg.train.n_envs * cfg.train.batches_per_update
}

fn in_process_worker(envs: usize, batches: u64, steps_per_sec: f64, state: &str) -> WorkerRow {
    WorkerRow {
        id: 0,
        name: IN_PROCESS_WORKER.to_string(),
        addr: String::new(),
        envs: u32::try_from(envs).unwrap_or(u32::MAX),
        batches,
        steps_per_sec,
        last_seen_secs_ago: 0.0,
        state: state.to_string(),
    }
}

/// Puts the rows of `<run_dir>/metrics.csv` (an earlier run in the same directory, i.e. the run
/// being resumed) on the charts, before any update of this process. Returns how many rows it
/// restored; an unreadable file is logged and restores nothing (training does not depend on it).
///
/// The counters (`policy_version`, `env_steps`) are left alone: the service or the first update
/// sets them from the checkpoint actually resumed, which may be older than the newest row. The
/// rows newer than that checkpoint are dropped from the charts when its first update arrives
/// (see [`push_row`]).
pub fn restore_history(status: &mut Status, run_dir: &Path) -> usize {
    match dashboard::read_metrics(run_dir) {
        Ok(history) => {
            if history.skipped_lines > 0 {
                tracing::warn!(
                    skipped = history.skipped_lines,
                    "metrics.csv: lines that are not a row were left off the charts"
                );
            }
            let n = history.rows.len();
            for row in history.rows {
                push_row(status, row);
            }
            if n > 0 {
                tracing::info!(rows = n, "chart history restored from metrics.csv");
            }
            n
        }
        Err(e) => {
            tracing::warn!(error = %e, "cannot restore the chart history; the charts start empty");
            0
        }
    }
}

/// Appends `row` to the charts. Rows of the same or a later version are dropped first: after a
/// resume from a checkpoint older than the newest row of metrics.csv, those rows belong to updates
/// the resume went back over, and the curve continues from the checkpoint instead of folding back.
pub fn push_row(s: &mut Status, row: UpdateRow) {
    if s.last_update().is_some_and(|l| l.version >= row.version) {
        s.updates.retain(|u| u.version < row.version);
    }
    s.push_update(row);
}

/// One dashboard row, the same mapping on both paths: `(version, env_steps, wall_seconds)`, the
/// update's episode means (`NaN` columns when no episode finished), its PPO diagnostics, the
/// env-steps rate and the mean policy lag of its batches.
fn update_row(
    (version, env_steps, wall_seconds): (u64, u64, f64),
    episodes: Option<&learner::EpisodeMeans>,
    stats: &learner::UpdateStats,
    env_steps_per_sec: f64,
    mean_lag: f64,
) -> UpdateRow {
    let episode = |f: fn(&learner::EpisodeMeans) -> f64| episodes.map_or(f64::NAN, f);
    UpdateRow {
        version,
        env_steps,
        wall_seconds,
        mean_return: episode(|m| m.episode_return),
        min_flux: episode(|m| m.min_flux),
        avg_speed: episode(|m| m.avg_speed),
        speed_tv: episode(|m| m.speed_tv),
        speed_std: episode(|m| m.speed_std),
        travel_time: episode(|m| m.travel_time),
        delay: episode(|m| m.delay),
        fuel: episode(|m| m.fuel),
        policy_loss: stats.policy_loss,
        value_loss: stats.value_loss,
        entropy: stats.entropy,
        approx_kl: stats.approx_kl,
        clip_frac: stats.clip_frac,
        explained_variance: stats.explained_variance,
        grad_norm: stats.grad_norm,
        learning_rate: stats.learning_rate,
        env_steps_per_sec,
        mean_lag,
    }
}

fn mode_name(mode: Mode) -> &'static str {
    match mode {
        Mode::Sync => "sync",
        Mode::Async => "async",
    }
}

/// The dashboard's name for a worker state (the page styles `active` and `gone`).
fn state_name(state: WorkerState) -> &'static str {
    match state {
        WorkerState::Collecting => "active",
        WorkerState::Waiting => "idle",
        WorkerState::Gone => "gone",
    }
}

/// The service's worker list as dashboard rows.
pub fn worker_rows(snapshot: &StatusSnapshot) -> Vec<WorkerRow> {
    snapshot
        .workers
        .iter()
        .map(|w| WorkerRow {
            id: w.id,
            name: w.name.clone(),
            addr: w.addr.clone().unwrap_or_default(),
            envs: u32::try_from(w.envs).unwrap_or(u32::MAX),
            batches: w.batches,
            steps_per_sec: w.steps_per_sec,
            last_seen_secs_ago: w.last_seen_secs,
            state: state_name(w.state).to_string(),
        })
        .collect()
}

/// Copies the parts of the service status that change between updates (workers, rejects,
/// counters) into the dashboard status.
pub fn apply_snapshot(s: &mut Status, snapshot: &StatusSnapshot) {
    s.snapshot_unix = unix_now();
    s.policy_version = s.policy_version.max(snapshot.policy_version);
    s.env_steps = s.env_steps.max(snapshot.env_steps);
    s.batches_accepted = s.batches_accepted.max(snapshot.batches_used);
    s.workers = worker_rows(snapshot);
    s.rejects = snapshot.rejects.clone();
    s.quarantined = snapshot
        .quarantined
        .iter()
        .map(|q| dashboard::QuarantineRow {
            name: q.name.clone(),
            addr: q.addr.clone().unwrap_or_default(),
            rejects: q.rejects,
            last_reject: q.last_reject.clone(),
            remaining_secs: q.remaining_secs,
        })
        .collect();
}

/// Refreshes the dashboard from the service status once a second until `stop` is set.
pub async fn refresh_loop(
    service: StatusHandle,
    dash: dashboard::StatusSender,
    mut stop: tokio::sync::watch::Receiver<bool>,
) {
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    loop {
        tokio::select! {
            _ = tick.tick() => {
                let snapshot = service.snapshot();
                dash.send_modify(|s| apply_snapshot(Arc::make_mut(s), &snapshot));
            }
            _ = stop.wait_for(|s| *s) => break,
        }
    }
}

/// Evaluations during training: one deterministic episode of the newest policy at most every
/// `every`, on a thread of its own so the trainer never waits for it.
pub struct PeriodicEval {
    /// The run's scenario.
    pub scenario: sim::Scenario,
    /// Episode seed (the run's `eval_seed`).
    pub seed: u64,
    /// Where `eval/` goes.
    pub run_dir: PathBuf,
    /// Least time between two evaluations.
    pub every: Duration,
}

/// The per-update half of the feed: owns the run log and the lag window.
pub struct UpdateFeed {
    dash: dashboard::StatusSender,
    /// Environments of the in-process worker row (`--local`).
    local_envs: usize,
    /// Batches this feed has recorded (the in-process worker's).
    updates_here: u64,
    log: Option<RunLog>,
    lags: VecDeque<u64>,
    /// `elapsed_secs` of the previous update (for the per-update throughput).
    prev_elapsed: Option<f64>,
    periodic: Option<PeriodicEval>,
    last_eval: Option<Instant>,
    /// Set while an evaluation thread runs (one at a time: they share `eval/`).
    eval_running: Arc<AtomicBool>,
    /// Finished evaluations, recorded in TensorBoard at the next update.
    evals_tx: mpsc::Sender<EvalRow>,
    evals_rx: mpsc::Receiver<EvalRow>,
}

impl UpdateFeed {
    /// A feed into `dash` for the service (its workers come with every update's status);
    /// `log` records every row (metrics.csv, TensorBoard).
    pub fn new(
        dash: dashboard::StatusSender,
        log: Option<RunLog>,
        periodic: Option<PeriodicEval>,
    ) -> Self {
        UpdateFeed::with(dash, 0, log, periodic)
    }

    /// A feed that shows nothing and records nothing but the periodic evaluations' files: for a
    /// run without a dashboard or run log (tests, library callers).
    pub fn detached() -> Self {
        let (dash, _) = dashboard::channel(Status::default());
        UpdateFeed::with(dash, 0, None, None)
    }

    /// A feed for `learner train --local` (no service: the worker table is the one
    /// `in-process` row with `envs` environments).
    pub fn in_process(
        dash: dashboard::StatusSender,
        log: Option<RunLog>,
        envs: usize,
        periodic: Option<PeriodicEval>,
    ) -> Self {
        UpdateFeed::with(dash, envs, log, periodic)
    }

    fn with(
        dash: dashboard::StatusSender,
        local_envs: usize,
        log: Option<RunLog>,
        periodic: Option<PeriodicEval>,
    ) -> Self {
        let (evals_tx, evals_rx) = mpsc::channel();
        UpdateFeed {
            dash,
            local_envs,
            updates_here: 0,
            log,
            lags: VecDeque::with_capacity(LAG_WINDOW),
            prev_elapsed: None,
            periodic,
            last_eval: None,
            eval_running: Arc::new(AtomicBool::new(false)),
            evals_tx,
            evals_rx,
        }
    }

    /// Marks the in-process worker row `gone` (the training loop has returned).
    pub fn local_finished(&mut self) {
        self.dash.send_modify(|s| {
            let s = Arc::make_mut(s);
            s.snapshot_unix = unix_now();
            for w in &mut s.workers {
                w.state = "gone".to_string();
                w.steps_per_sec = 0.0;
            }
        });
    }

    fn append_to_log(&mut self, row: &UpdateRow) {
        if let Some(log) = self.log.as_mut()
            && let Err(e) = log.append(row)
        {
            // Losing the record must not stop training; say so once and stop writing.
            tracing::error!(error = %e, "cannot write the run log; metrics.csv and TensorBoard stop here");
            self.log = None;
        }
    }

    /// Waits (at most `limit`) for a periodic evaluation still running, so that the final one
    /// does not write `eval/` at the same time.
    pub fn wait_for_evaluations(&mut self, limit: Duration) {
        let deadline = Instant::now() + limit;
        while self.eval_running.load(Ordering::Acquire) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(20));
        }
        self.record_finished_evals();
    }

    fn record_finished_evals(&mut self) {
        while let Ok(row) = self.evals_rx.try_recv() {
            if let Some(log) = self.log.as_mut()
                && let Err(e) = log.append_eval(&row)
            {
                tracing::error!(error = %e, "cannot write the evaluation to the run log");
            }
        }
    }

    /// Starts an evaluation of `weights()` on a thread of its own when one is due (`weights` is
    /// called only then).
    fn maybe_evaluate(
        &mut self,
        env_steps: u64,
        weights: impl FnOnce() -> Arc<learner::PolicyWeights>,
    ) {
        let Some(p) = &self.periodic else { return };
        if self.last_eval.is_some_and(|t| t.elapsed() < p.every)
            || self.eval_running.swap(true, Ordering::AcqRel)
        {
            return;
        }
        self.last_eval = Some(Instant::now());
        let (scenario, seed, run_dir) = (p.scenario.clone(), p.seed, p.run_dir.clone());
        let weights = weights();
        let running = self.eval_running.clone();
        let dash = self.dash.clone();
        let tx = self.evals_tx.clone();
        let spawned = std::thread::Builder::new()
            .name("dashboard-eval".into())
            .spawn(move || {
                match evaluate_for_dashboard(&scenario, &weights, seed, env_steps, &run_dir) {
                    Ok((row, png)) => {
                        dash.send_modify(|s| {
                            let s = Arc::make_mut(s);
                            s.latest_eval = Some(row);
                            s.latest_eval_png = Some(Arc::new(png));
                        });
                        let _ = tx.send(row);
                        tracing::debug!(version = row.version, "evaluation for the dashboard");
                    }
                    Err(e) => {
                        tracing::warn!(error = %e, "the dashboard's evaluation episode failed")
                    }
                }
                running.store(false, Ordering::Release);
            });
        if spawned.is_err() {
            self.eval_running.store(false, Ordering::Release);
        }
    }

    /// Records one update: a metrics.csv row, TensorBoard scalars, a point on every chart.
    /// `service` is the service's status after the update (workers, rejects); `None` in
    /// process, where the worker table is the one `in-process` row.
    pub fn on_update(&mut self, r: &UpdateReport, service: Option<&StatusSnapshot>) {
        let steps_here: u64 = r.batches.iter().map(|b| b.env_steps).sum();
        let interval = match self.prev_elapsed {
            Some(prev) => r.elapsed_secs - prev,
            None => r.wait_secs + r.update_secs,
        };
        self.prev_elapsed = Some(r.elapsed_secs);
        let rate = if interval > 0.0 {
            steps_here as f64 / interval
        } else {
            0.0
        };
        let batch_lags: Vec<u64> = r
            .batches
            .iter()
            .map(|b| r.from_version.saturating_sub(b.policy_version))
            .collect();
        let mean_lag = if batch_lags.is_empty() {
            0.0
        } else {
            batch_lags.iter().sum::<u64>() as f64 / batch_lags.len() as f64
        };
        for &l in &batch_lags {
            if self.lags.len() == LAG_WINDOW {
                self.lags.pop_front();
            }
            self.lags.push_back(l);
        }
        let row = update_row(
            (r.version, r.env_steps, r.wall_time_s),
            r.finished_episodes(),
            &r.stats,
            rate,
            mean_lag,
        );
        self.append_to_log(&row);
        let lag = LagStats {
            last: batch_lags.last().copied().unwrap_or(0),
            mean: if self.lags.is_empty() {
                0.0
            } else {
                self.lags.iter().sum::<u64>() as f64 / self.lags.len() as f64
            },
            max: self.lags.iter().copied().max().unwrap_or(0),
        };
        self.updates_here += r.batches.len() as u64;
        let local_worker = in_process_worker(
            self.local_envs,
            self.updates_here,
            r.env_steps_per_sec,
            "active",
        );
        self.dash.send_modify(|s| {
            let s = Arc::make_mut(s);
            match service {
                Some(snapshot) => apply_snapshot(s, snapshot),
                None => {
                    s.snapshot_unix = unix_now();
                    s.batches_accepted += r.batches.len() as u64;
                    s.workers = vec![local_worker];
                }
            }
            s.policy_version = r.version;
            s.env_steps = r.env_steps;
            s.env_steps_per_sec = rate;
            s.batch_lag = lag;
            push_row(s, row);
        });
        self.record_finished_evals();
        self.maybe_evaluate(r.env_steps, || r.weights.clone());
    }

    /// Records an evaluation (TensorBoard `eval/*`) and shows it with its diagram.
    pub fn on_eval(&mut self, eval: EvalRow, png: Option<Vec<u8>>) {
        if let Some(log) = self.log.as_mut()
            && let Err(e) = log.append_eval(&eval)
        {
            tracing::error!(error = %e, "cannot write the evaluation to the run log");
        }
        self.dash.send_modify(|s| {
            let s = Arc::make_mut(s);
            s.latest_eval = Some(eval);
            if let Some(png) = png {
                s.latest_eval_png = Some(Arc::new(png));
            }
        });
    }
}

/// One deterministic evaluation episode of `weights` on `seed`: its summary row and the PNG of
/// its time-space diagram (also written to `<run_dir>/eval/time_space.png` with the episode's
/// CSVs).
pub fn evaluate_for_dashboard(
    scenario: &sim::Scenario,
    weights: &learner::PolicyWeights,
    seed: u64,
    env_steps: u64,
    run_dir: &Path,
) -> anyhow::Result<(EvalRow, Vec<u8>)> {
    let policy = learner::Policy::from_weights(weights)?;
    let record = if scenario.is_agent_mode() {
        let mut controller = learner::deterministic_agent_controller(&policy);
        sim::run_agent_episode(scenario, seed, &mut controller)?
    } else {
        let mut controller = learner::deterministic_controller(&policy);
        sim::run_episode(scenario, seed, &mut controller)?
    };
    let out = run_dir.join("eval");
    let name = format!("policy v{}", weights.version);
    crate::render::write_outputs(&out, scenario, &record, seed, &name)?;
    let png_path = out.join("time_space.png");
    let png =
        std::fs::read(&png_path).map_err(|e| anyhow::anyhow!("{}: {e}", png_path.display()))?;
    let e = &record.summary;
    let row = EvalRow {
        version: weights.version,
        env_steps,
        episodes: 1,
        mean_return: e.episode_return,
        min_flux: e.min_flux,
        avg_speed: e.avg_speed,
        speed_tv: e.speed_tv,
        speed_std: e.speed_std,
        throughput: e.throughput,
        travel_time: e.travel_time,
        delay: e.delay,
        fuel: e.fuel,
    };
    Ok((row, png))
}

/// Binds the dashboard's listener, or fails naming the address and the flags.
pub async fn bind_dashboard(addr: &str) -> Result<tokio::net::TcpListener, crate::UsageError> {
    let parsed: std::net::SocketAddr = addr.parse().map_err(|e| {
        crate::UsageError(format!(
            "--dashboard {addr}: {e} (expected HOST:PORT, e.g. 127.0.0.1:8080)"
        ))
    })?;
    tokio::net::TcpListener::bind(parsed).await.map_err(|e| {
        crate::UsageError(format!(
            "cannot serve the dashboard on {parsed}: {e} (is another learner running? choose another address with --dashboard ADDR, e.g. --dashboard 127.0.0.1:0, or turn it off with --no-dashboard)"
        ))
    })
}

/// Serves the dashboard on `listener` until `stop` is raised: writes `<run_dir>/dashboard.addr`,
/// prints `dashboard on http://HOST:PORT/` and logs it. Must be called within a Tokio runtime.
pub fn start_dashboard(
    listener: tokio::net::TcpListener,
    run_dir: &Path,
    rx: dashboard::StatusReceiver,
    mut stop: tokio::sync::watch::Receiver<bool>,
) -> std::io::Result<tokio::task::JoinHandle<std::io::Result<()>>> {
    use std::io::Write as _;
    let dash_bound = listener.local_addr()?;
    let path = run_dir.join("dashboard.addr");
    std::fs::write(&path, dash_bound.to_string())
        .map_err(|e| std::io::Error::new(e.kind(), format!("{}: {e}", path.display())))?;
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
pub async fn stop_dashboard(task: tokio::task::JoinHandle<std::io::Result<()>>) {
    match tokio::time::timeout(Duration::from_secs(5), task).await {
        Ok(Ok(Ok(()))) => {}
        Ok(Ok(Err(e))) => tracing::warn!(error = %e, "the dashboard server failed"),
        Ok(Err(e)) => tracing::warn!(error = %e, "the dashboard task panicked"),
        Err(_) => tracing::warn!("the dashboard did not drain within 5 s"),
    }
}

/// The final policy's evaluation episode on the dashboard (its time-space diagram, `eval/*` in
/// TensorBoard), both training paths. A failure is logged, not fatal: summary.json follows.
pub fn final_dashboard_eval(
    feed: &mut UpdateFeed,
    scenario: &sim::Scenario,
    weights: &learner::PolicyWeights,
    seed: u64,
    env_steps: u64,
    run_dir: &Path,
) {
    match evaluate_for_dashboard(scenario, weights, seed, env_steps, run_dir) {
        Ok((row, png)) => {
            let version = row.version;
            feed.on_eval(row, Some(png));
            tracing::info!(version, "evaluation diagram on the dashboard");
        }
        Err(e) => tracing::warn!(error = %e, "the dashboard's evaluation episode failed"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(version: u64) -> UpdateRow {
        UpdateRow {
            version,
            env_steps: version * 100,
            ..Default::default()
        }
    }

    #[test]
    fn a_row_of_an_older_version_drops_the_rows_it_supersedes() {
        let mut s = Status::default();
        for v in 1..=5 {
            push_row(&mut s, row(v));
        }
        // Resumed from the checkpoint of version 3: its first update is version 4.
        push_row(&mut s, row(4));
        let versions: Vec<u64> = s.updates.iter().map(|u| u.version).collect();
        assert_eq!(versions, [1, 2, 3, 4]);
    }

    fn report(version: u64, env_steps: u64) -> UpdateReport {
        UpdateReport {
            version,
            from_version: version - 1,
            env_steps,
            updates: version,
            elapsed_secs: 2.0,
            wall_time_s: 2.0,
            env_steps_per_sec: 1.0,
            wait_secs: 0.5,
            update_secs: 0.5,
            timed_out: false,
            live_workers: 1,
            batches: Vec::new(),
            stats: learner::UpdateStats::default(),
            episodes: learner::EpisodeMeans::default(),
            mean_episode_return: Some(-3.0),
            eval_return: None,
            weights: Arc::new(
                learner::PpoLearner::new(learner::PpoConfig::default(), 2, 1, 0)
                    .unwrap()
                    .weights(),
            ),
        }
    }

    #[test]
    fn a_local_row_has_the_updates_own_episode_means_or_nan() {
        let (dash, rx) = dashboard::channel(Status::default());
        let mut feed = UpdateFeed::in_process(dash, None, 4, None);
        let mut r = report(7, 700);
        feed.on_update(&r, None);
        let row = *rx.borrow().last_update().unwrap();
        assert_eq!((row.version, row.env_steps, row.mean_lag), (7, 700, 0.0));
        for x in [row.mean_return, row.min_flux, row.avg_speed, row.speed_tv] {
            assert!(x.is_nan(), "{row:?}");
        }
        r.version = 8;
        r.episodes = learner::EpisodeMeans {
            episodes: 2,
            episode_return: -12.5,
            min_flux: 0.13,
            avg_speed: 0.33,
            speed_tv: 0.85,
            ..Default::default()
        };
        feed.on_update(&r, None);
        let row = *rx.borrow().last_update().unwrap();
        assert_eq!(
            (row.mean_return, row.min_flux, row.avg_speed, row.speed_tv),
            (-12.5, 0.13, 0.33, 0.85),
            "the update's means, not the running mean_episode_return"
        );
        assert_eq!(rx.borrow().workers[0].name, IN_PROCESS_WORKER);
    }

    #[test]
    fn restore_history_puts_metrics_csv_on_the_charts() {
        let dir = tempfile::tempdir().unwrap();
        let mut empty = Status::default();
        assert_eq!(restore_history(&mut empty, dir.path()), 0);
        assert!(empty.updates.is_empty());
        {
            let mut log = RunLog::create(dir.path(), "t").unwrap();
            for v in 1..=3 {
                log.append(&row(v)).unwrap();
            }
        }
        let mut s = Status::default();
        assert_eq!(restore_history(&mut s, dir.path()), 3);
        // metrics.csv holds every field but the four operator metrics, restored as NaN (unknown).
        assert!(
            s.updates
                .iter()
                .all(|u| u.operator_scalars().iter().all(|(_, v)| v.is_nan()))
        );
        let csv_part = |u: &UpdateRow| UpdateRow {
            speed_std: 0.0,
            travel_time: 0.0,
            delay: 0.0,
            fuel: 0.0,
            ..*u
        };
        assert_eq!(
            s.updates.iter().map(csv_part).collect::<Vec<_>>(),
            [row(1), row(2), row(3)]
                .iter()
                .map(csv_part)
                .collect::<Vec<_>>()
        );
        assert_eq!(
            s.policy_version, 0,
            "counters come from the resumed checkpoint"
        );
    }
}
