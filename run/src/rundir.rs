//! The run directory: what a training run leaves on disk, and how it is written.
//!
//! ```text
//! <run-dir>/config.toml       the resolved run (file, flags and defaults)
//! <run-dir>/checkpoints/      learner::CheckpointStore
//! <run-dir>/updates.jsonl     one learner::UpdateReport per update
//! <run-dir>/status.json       the newest status snapshot (both paths)
//! <run-dir>/metrics.csv, events.out.tfevents.*   the dashboard's run log
//! <run-dir>/previous/         an earlier run set aside by a fresh start
//! ```
//!
//! Every whole-file write goes through [`write_atomic`] (write a sibling, then rename), so a
//! reader or a kill never sees half a file.
//!
//! Both training paths start a run with [`prepare`], so they keep a run identically: a resume
//! that cannot resume stops before anything starts, a fresh start sets the earlier run aside,
//! config.toml is the resolved run.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use learner::{CheckpointError, CheckpointStore, PpoLearner};

use crate::config::RunConfig;
use serde::Serialize;

/// A file of the run directory that could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum RunDirError {
    /// An I/O failure on `path`.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A value could not be encoded as JSON.
    #[error("{path}: cannot encode: {message}")]
    Encode {
        /// The file.
        path: PathBuf,
        /// serde_json's message.
        message: String,
    },
    /// The checkpoints cannot be resumed.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
}

/// Maps an I/O error on `path` to a [`RunDirError`].
pub fn io(path: &Path) -> impl FnOnce(std::io::Error) -> RunDirError + '_ {
    move |source| RunDirError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `bytes` to `path` through a sibling `.tmp` file and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), RunDirError> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io(path))
}

/// Writes `value` as pretty JSON to `path` ([`write_atomic`]).
pub fn write_json(path: &Path, value: &impl Serialize) -> Result<(), RunDirError> {
    let text = serde_json::to_vec_pretty(value).map_err(|e| RunDirError::Encode {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    write_atomic(path, &text)
}

/// Appends `value` as one JSON line to `path` (created when missing).
pub fn append_jsonl(path: &Path, value: &impl Serialize) -> Result<(), RunDirError> {
    let mut line = serde_json::to_vec(value).map_err(|e| RunDirError::Encode {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    line.push(b'\n');
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(io(path))?;
    f.write_all(&line).map_err(io(path))
}

/// A fresh run (no `--resume`) in a directory that holds an earlier one moves the earlier run's
/// files into `<run_dir>/previous/` (replacing an older `previous/`): checkpoints,
/// updates.jsonl, status.json, and the dashboard's metrics.csv and TensorBoard event files, so
/// the new run neither resumes nor appends to them. Only the first three mark an earlier run,
/// so calling it again once this run's metrics.csv exists moves nothing. `learner train` calls
/// it before it opens its run log.
pub fn set_aside_previous_run(run_dir: &Path) -> Result<(), RunDirError> {
    let marks = ["checkpoints", "updates.jsonl", "status.json"];
    if !marks.iter().any(|n| run_dir.join(n).exists()) {
        return Ok(());
    }
    let previous = run_dir.join("previous");
    if previous.exists() {
        std::fs::remove_dir_all(&previous).map_err(io(&previous))?;
    }
    std::fs::create_dir_all(&previous).map_err(io(&previous))?;
    let mut names: Vec<String> = marks.iter().map(|n| n.to_string()).collect();
    names.push(dashboard::METRICS_CSV.to_string());
    for entry in std::fs::read_dir(run_dir).map_err(io(run_dir))?.flatten() {
        if let Some(n) = entry.file_name().to_str()
            && n.starts_with("events.out.tfevents.")
        {
            names.push(n.to_string());
        }
    }
    for n in names {
        let from = run_dir.join(&n);
        if from.exists() {
            std::fs::rename(&from, previous.join(&n)).map_err(io(&from))?;
        }
    }
    tracing::warn!(dir = %previous.display(), "the run directory held an earlier run (no --resume): moved it aside");
    Ok(())
}

/// What `learner train --resume` checks before it starts anything: if `<run_dir>/checkpoints`
/// holds checkpoints and none of them loads, an error naming each one and why; with `fresh`,
/// the unreadable run is moved to `<run_dir>/previous/` instead (said at WARN) and the run
/// starts over. A readable checkpoint (or none at all) passes.
pub fn check_resumable(run_dir: &Path, keep: usize, fresh: bool) -> Result<(), RunDirError> {
    let dir = run_dir.join("checkpoints");
    if !dir.exists() {
        return Ok(());
    }
    let store = CheckpointStore::new(dir, keep)?;
    match PpoLearner::load_resumable(&store) {
        Ok(_) => Ok(()),
        Err(CheckpointError::NoneReadable { failures, .. }) if fresh => {
            let names: Vec<String> = failures
                .iter()
                .map(|(p, e)| format!("{}: {e}", p.display()))
                .collect();
            tracing::warn!(unreadable = ?names, "--fresh: no checkpoint loads; moving the run aside and starting over");
            set_aside_previous_run(run_dir)
        }
        Err(e) => Err(e.into()),
    }
}

/// Prepares `run_dir` for a run, the same on both paths (`learner train`, `--local` or the
/// service): creates it; with `resume`, checks that its checkpoints can
/// be resumed ([`check_resumable`]: an error naming each unreadable one, or with `fresh` the run
/// set aside); without, sets an earlier run aside ([`set_aside_previous_run`]); then writes
/// `config.toml` (the resolved run) and opens the checkpoint store. Call it before the run log
/// (metrics.csv) is opened, so that a fresh run's log starts empty.
pub fn prepare(
    run_dir: &Path,
    cfg: &RunConfig,
    resume: bool,
    fresh: bool,
) -> Result<CheckpointStore, RunDirError> {
    std::fs::create_dir_all(run_dir).map_err(io(run_dir))?;
    if resume {
        check_resumable(run_dir, cfg.train.keep_checkpoints, fresh)?;
    } else {
        set_aside_previous_run(run_dir)?;
    }
    write_atomic(
        &run_dir.join("config.toml"),
        cfg.to_toml_string().as_bytes(),
    )?;
    Ok(CheckpointStore::new(
        run_dir.join("checkpoints"),
        cfg.train.keep_checkpoints,
    )?)
}
