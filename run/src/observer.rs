//! The one observer of a training run, on both paths: [`RunObserver`] watches
//! `learner::Trainer::run` (in process, [`crate::local::train`], or in the service,
//! `server::serve`) and keeps the run directory and the dashboard the same way:
//!
//! - `status.json`: the [`StatusSnapshot`] after every update and every failed update (the
//!   service adds its workers, rejects and quarantine through a [`ServiceView`]);
//! - `updates.jsonl`: one [`UpdateReport`] per update;
//! - the dashboard feed ([`UpdateFeed`]: metrics.csv, TensorBoard, the live page, periodic
//!   evaluations);
//! - the caller's hook (the CLI's progress line).
//!
//! A file of the run directory that cannot be written stops the run on both paths
//! ([`TrainError::Observer`], naming the file): a run whose record is being lost should not go on
//! spending compute. The run log (metrics.csv, TensorBoard) is the exception: the feed says so
//! once at ERROR and stops writing it, because updates.jsonl holds the same numbers.
//! Checkpoints are saved by the loop itself, into the store [`crate::rundir::prepare`] opened.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use learner::{FailedUpdate, Observer, TrainError, UpdateReport};

use crate::live::UpdateFeed;
use crate::rundir;
use crate::status::{StatusHandle, StatusSnapshot};

/// What the service adds to a run's status: its workers, rejects and quarantine.
pub trait ServiceView: Send {
    /// Copies the service's live state into `status` (workers, rejects, quarantine, elapsed).
    fn refresh(&self, status: &mut StatusSnapshot);
    /// A failed update: the service counts it and names the batches it dropped.
    fn on_failed_update(&self, failure: &FailedUpdate);
}

/// A progress callback, called after every update (on the training thread).
pub type OnUpdate = Box<dyn FnMut(&UpdateReport) + Send>;

/// The observer of one run (see the module documentation).
pub struct RunObserver {
    run_dir: PathBuf,
    status: StatusHandle,
    started: Instant,
    feed: Arc<Mutex<UpdateFeed>>,
    on_update: Option<OnUpdate>,
    service: Option<Box<dyn ServiceView>>,
}

impl RunObserver {
    /// An observer writing into `run_dir` and feeding `feed`.
    pub fn new(run_dir: &Path, feed: UpdateFeed) -> RunObserver {
        RunObserver {
            run_dir: run_dir.to_path_buf(),
            status: StatusHandle::new(),
            started: Instant::now(),
            feed: Arc::new(Mutex::new(feed)),
            on_update: None,
            service: None,
        }
    }

    /// An observer of a run in `run_dir` with no dashboard and no run log: status.json and
    /// updates.jsonl only.
    pub fn without_dashboard(run_dir: &Path) -> RunObserver {
        RunObserver::new(run_dir, UpdateFeed::detached())
    }

    /// Calls `hook` after every update (after the files are written).
    pub fn with_hook(mut self, hook: OnUpdate) -> RunObserver {
        self.on_update = Some(hook);
        self
    }

    /// The service this run is trained by (called by `server::serve` once it has started it).
    pub fn attach_service(&mut self, service: Box<dyn ServiceView>) {
        self.service = Some(service);
        self.started = Instant::now();
    }

    /// The run's live status (what status.json and the dashboard's `/api/status` show).
    pub fn status(&self) -> StatusHandle {
        self.status.clone()
    }

    /// The dashboard feed (shared: the final evaluation is shown through it after the loop).
    pub fn feed(&self) -> Arc<Mutex<UpdateFeed>> {
        self.feed.clone()
    }

    /// The run directory.
    pub fn run_dir(&self) -> &Path {
        &self.run_dir
    }

    /// Refreshes the status from the service (if any) and writes status.json.
    pub fn write_status(&self) -> Result<(), TrainError> {
        self.refresh();
        rundir::write_json(&self.run_dir.join("status.json"), &self.status.snapshot())
            .map_err(|e| TrainError::Observer(e.to_string()))
    }

    /// Copies the service's state into the status (nothing in process but the elapsed time).
    pub fn refresh(&self) {
        let elapsed = self.started.elapsed().as_secs_f64();
        self.status.update(|s| {
            s.elapsed_secs = elapsed;
            if let Some(service) = &self.service {
                service.refresh(s);
            }
        });
    }

    /// Marks the run finished (or not) and writes the final status.json.
    pub fn finish(&self, finished: bool) -> Result<StatusSnapshot, rundir::RunDirError> {
        self.refresh();
        self.status.update(|s| s.finished = finished);
        let snapshot = self.status.snapshot();
        rundir::write_json(&self.run_dir.join("status.json"), &snapshot)?;
        Ok(snapshot)
    }

    fn feed_lock(&self) -> std::sync::MutexGuard<'_, UpdateFeed> {
        self.feed.lock().unwrap_or_else(|p| p.into_inner())
    }
}

impl Observer for RunObserver {
    fn on_update(&mut self, r: &UpdateReport) -> Result<(), TrainError> {
        let steps_here: u64 = r.batches.iter().map(|b| b.env_steps).sum();
        let elapsed = self.started.elapsed().as_secs_f64();
        self.status.update(|s| {
            s.policy_version = r.version;
            s.env_steps = r.env_steps;
            s.updates = r.updates;
            s.batches_used += r.batches.len() as u64;
            s.steps_this_process += steps_here;
            s.env_steps_per_sec = if elapsed > 0.0 {
                s.steps_this_process as f64 / elapsed
            } else {
                0.0
            };
            s.last_update = Some(r.stats);
            if let Some(m) = r.finished_episodes() {
                s.last_episodes = Some(m.clone());
            }
        });
        self.write_status()?;
        rundir::append_jsonl(&self.run_dir.join("updates.jsonl"), r)
            .map_err(|e| TrainError::Observer(e.to_string()))?;
        {
            let snapshot = self.service.is_some().then(|| self.status.snapshot());
            self.feed_lock().on_update(r, snapshot.as_ref());
        }
        if let Some(f) = self.on_update.as_mut() {
            f(r);
        }
        Ok(())
    }

    fn on_failed_update(&mut self, failure: &FailedUpdate) -> Result<(), TrainError> {
        if let Some(service) = &self.service {
            service.on_failed_update(failure);
        } else {
            tracing::warn!(version = failure.version, error = %failure.error, "the update failed; its batches are dropped");
        }
        self.write_status()
    }
}
