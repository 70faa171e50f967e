//! The per-run record on disk: `metrics.csv` and TensorBoard event files with the same scalars.

use std::fs::{File, OpenOptions};
use std::io::{self, BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::status::{EvalRow, UpdateRow};
use crate::tensorboard::{EventWriter, TbError};

/// Name of the CSV file in the run directory.
pub const METRICS_CSV: &str = "metrics.csv";

/// TensorBoard tag of each [`UpdateRow`] field (`version` included; `env_steps` is the step).
///
/// Tags are grouped the way the page groups its charts, so `tensorboard --logdir runs` shows
/// the same sections.
pub fn update_tag(field: &str) -> String {
    let group = match field {
        "mean_return" | "min_flux" | "avg_speed" | "speed_tv" | "speed_std" | "travel_time"
        | "delay" | "fuel" => "episode",
        "policy_loss" | "value_loss" | "entropy" | "approx_kl" | "clip_frac"
        | "explained_variance" | "grad_norm" | "learning_rate" => "ppo",
        _ => "throughput",
    };
    format!("{group}/{field}")
}

/// Errors of writing a run directory; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum RunLogError {
    /// A file of the run directory could not be created, read or written.
    #[error("run log {path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: io::Error,
    },
    /// An existing metrics.csv has another header, so rows cannot be appended to it.
    #[error("run log {path}: existing header {found:?} differs from the expected {expected:?}")]
    HeaderMismatch {
        /// The CSV file.
        path: PathBuf,
        /// Its first line.
        found: String,
        /// The header this version writes.
        expected: String,
    },
    /// Writing the TensorBoard event file failed.
    #[error(transparent)]
    TensorBoard(#[from] TbError),
}

/// Writer of a run directory's `metrics.csv` and TensorBoard event file.
///
/// Every `append` is flushed, so `tail -f metrics.csv` and a running TensorBoard see each update
/// as it happens and a crash loses nothing already appended.
#[derive(Debug)]
pub struct RunLog {
    run_name: String,
    csv_path: PathBuf,
    csv: BufWriter<File>,
    events: EventWriter,
}

impl RunLog {
    /// Opens the run directory `run_dir` (created if missing) for run `run_name`.
    ///
    /// An existing `metrics.csv` with the same header is appended to (a resumed run keeps its
    /// history); one with another header is an error. A new event file is started each time, as
    /// TensorBoard merges all event files of a directory.
    pub fn create(run_dir: &Path, run_name: &str) -> Result<RunLog, RunLogError> {
        std::fs::create_dir_all(run_dir).map_err(|source| RunLogError::Io {
            path: run_dir.to_owned(),
            source,
        })?;
        let csv_path = run_dir.join(METRICS_CSV);
        let io_err = |source| RunLogError::Io {
            path: csv_path.clone(),
            source,
        };
        let expected = UpdateRow::FIELDS.join(",");
        let existing_header = match File::open(&csv_path) {
            Ok(f) => {
                let mut line = String::new();
                BufReader::new(f).read_line(&mut line).map_err(io_err)?;
                Some(line.trim_end().to_owned())
            }
            Err(e) if e.kind() == io::ErrorKind::NotFound => None,
            Err(e) => return Err(io_err(e)),
        };
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&csv_path)
            .map_err(io_err)?;
        let mut csv = BufWriter::new(file);
        match existing_header {
            Some(h) if h == expected => {
                // A run killed in the middle of a row leaves it without its newline: end it, so
                // the next row starts a line of its own (readers skip the broken one).
                if !ends_with_newline(&csv_path).map_err(io_err)? {
                    writeln!(csv).map_err(io_err)?;
                }
            }
            Some(h) if h.is_empty() => writeln!(csv, "{expected}").map_err(io_err)?,
            Some(found) => {
                return Err(RunLogError::HeaderMismatch {
                    path: csv_path,
                    found,
                    expected,
                });
            }
            None => writeln!(csv, "{expected}").map_err(io_err)?,
        }
        csv.flush().map_err(io_err)?;
        let events = EventWriter::create(run_dir)?;
        Ok(RunLog {
            run_name: run_name.to_owned(),
            csv_path,
            csv,
            events,
        })
    }

    /// The run's name.
    pub fn run_name(&self) -> &str {
        &self.run_name
    }

    /// Path of `metrics.csv`.
    pub fn csv_path(&self) -> &Path {
        &self.csv_path
    }

    /// Path of the TensorBoard event file being written.
    pub fn events_path(&self) -> &Path {
        self.events.path()
    }

    /// Records one update: a CSV row and one TensorBoard event at step `env_steps`.
    pub fn append(&mut self, row: &UpdateRow) -> Result<(), RunLogError> {
        let mut line = format!("{},{}", row.version, row.env_steps);
        for (_, v) in row.scalars() {
            line.push(',');
            line.push_str(&csv_float(v));
        }
        let io_err = |source| RunLogError::Io {
            path: self.csv_path.clone(),
            source,
        };
        writeln!(self.csv, "{line}").map_err(io_err)?;
        self.csv.flush().map_err(io_err)?;

        let tags: Vec<(String, f64)> = std::iter::once(("version", row.version as f64))
            .chain(row.scalars())
            .chain(row.operator_scalars())
            .map(|(f, v)| (update_tag(f), v))
            .collect();
        let scalars: Vec<(&str, f64)> = tags.iter().map(|(t, v)| (t.as_str(), *v)).collect();
        self.events
            .write_scalars(step_of(row.env_steps), &scalars)?;
        self.events.flush()?;
        Ok(())
    }

    /// Records an evaluation in TensorBoard under `eval/` at step `env_steps`.
    pub fn append_eval(&mut self, eval: &EvalRow) -> Result<(), RunLogError> {
        let tags: Vec<(String, f64)> = eval
            .scalars()
            .iter()
            .map(|&(f, v)| (format!("eval/{f}"), v))
            .collect();
        let scalars: Vec<(&str, f64)> = tags.iter().map(|(t, v)| (t.as_str(), *v)).collect();
        self.events
            .write_scalars(step_of(eval.env_steps), &scalars)?;
        self.events.flush()?;
        Ok(())
    }
}

/// What [`read_metrics`] found in a run directory's `metrics.csv`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MetricsHistory {
    /// The rows, in file order (oldest first).
    pub rows: Vec<UpdateRow>,
    /// Lines that were not a row of this header (e.g. one cut short by a kill), skipped.
    pub skipped_lines: usize,
}

/// Reads the rows a [`RunLog`] appended to `<run_dir>/metrics.csv`, so that a resumed run can show
/// its history again. A missing file is an empty history; a file with another header is
/// [`RunLogError::HeaderMismatch`] (as for [`RunLog::create`]); lines that do not parse as a row
/// (wrong field count, not a number) are skipped and counted.
pub fn read_metrics(run_dir: &Path) -> Result<MetricsHistory, RunLogError> {
    let path = run_dir.join(METRICS_CSV);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(MetricsHistory::default()),
        Err(source) => return Err(RunLogError::Io { path, source }),
    };
    let mut lines = text.lines();
    let expected = UpdateRow::FIELDS.join(",");
    match lines.next().map(str::trim_end) {
        None | Some("") => return Ok(MetricsHistory::default()),
        Some(h) if h == expected => {}
        Some(found) => {
            return Err(RunLogError::HeaderMismatch {
                path,
                found: found.to_owned(),
                expected,
            });
        }
    }
    let mut history = MetricsHistory::default();
    for line in lines {
        if line.trim().is_empty() {
            continue;
        }
        match parse_row(line.trim_end()) {
            Some(row) => history.rows.push(row),
            None => history.skipped_lines += 1,
        }
    }
    Ok(history)
}

/// One metrics.csv line back into an [`UpdateRow`] (the inverse of [`RunLog::append`]).
fn parse_row(line: &str) -> Option<UpdateRow> {
    let fields: Vec<&str> = line.split(',').collect();
    if fields.len() != UpdateRow::FIELDS.len() {
        return None;
    }
    let f = |i: usize| fields[i].trim().parse::<f64>().ok();
    Some(UpdateRow {
        version: fields[0].trim().parse().ok()?,
        env_steps: fields[1].trim().parse().ok()?,
        wall_seconds: f(2)?,
        mean_return: f(3)?,
        min_flux: f(4)?,
        avg_speed: f(5)?,
        speed_tv: f(6)?,
        policy_loss: f(7)?,
        value_loss: f(8)?,
        entropy: f(9)?,
        approx_kl: f(10)?,
        clip_frac: f(11)?,
        explained_variance: f(12)?,
        grad_norm: f(13)?,
        learning_rate: f(14)?,
        env_steps_per_sec: f(15)?,
        mean_lag: f(16)?,
        // Not in metrics.csv: unknown for a restored row.
        speed_std: f64::NAN,
        travel_time: f64::NAN,
        delay: f64::NAN,
        fuel: f64::NAN,
    })
}

/// Whether a non-empty file ends with `\n` (an empty file counts as ending with one).
fn ends_with_newline(path: &Path) -> io::Result<bool> {
    use std::io::{Read, Seek, SeekFrom};
    let mut f = File::open(path)?;
    if f.metadata()?.len() == 0 {
        return Ok(true);
    }
    f.seek(SeekFrom::End(-1))?;
    let mut last = [0u8; 1];
    f.read_exact(&mut last)?;
    Ok(last[0] == b'\n')
}

fn step_of(env_steps: u64) -> i64 {
    i64::try_from(env_steps).unwrap_or(i64::MAX)
}

/// A float as CSV text: shortest round-trip form, `NaN`, `inf`, `-inf` for the non-finite.
fn csv_float(v: f64) -> String {
    format!("{v}")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensorboard::read_events;

    /// `r` with the four fields that metrics.csv does not hold set to 0.
    pub(crate) fn without_operator_metrics(r: &UpdateRow) -> UpdateRow {
        UpdateRow {
            speed_std: 0.0,
            travel_time: 0.0,
            delay: 0.0,
            fuel: 0.0,
            ..*r
        }
    }

    fn row(v: u64) -> UpdateRow {
        UpdateRow {
            version: v,
            env_steps: v * 1000,
            mean_return: -10.0 + v as f64,
            approx_kl: 0.01,
            ..Default::default()
        }
    }

    #[test]
    fn csv_and_events_hold_the_same_rows() {
        let dir = tempfile::tempdir().unwrap();
        let mut log = RunLog::create(dir.path(), "t").unwrap();
        for v in 1..=3 {
            log.append(&row(v)).unwrap();
        }
        let text = std::fs::read_to_string(log.csv_path()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 4);
        assert_eq!(lines[0], UpdateRow::FIELDS.join(","));
        assert!(lines[3].starts_with("3,3000,0,-7,"), "{}", lines[3]);
        assert_eq!(lines[3].split(',').count(), UpdateRow::FIELDS.len());

        let evs = read_events(log.events_path()).unwrap();
        assert_eq!(evs.len(), 4);
        assert_eq!(evs[3].step, 3000);
        let ret = evs[3]
            .scalars
            .iter()
            .find(|s| s.tag == "episode/mean_return")
            .unwrap();
        assert_eq!(ret.value, -7.0);
        // Every CSV scalar but the step, and the four operator metrics that are not CSV columns.
        assert_eq!(
            evs[3].scalars.len(),
            UpdateRow::FIELDS.len() - 1 + row(3).operator_scalars().len()
        );
    }

    #[test]
    fn read_metrics_gives_back_the_appended_rows() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(read_metrics(dir.path()).unwrap(), MetricsHistory::default());
        let mut rows = Vec::new();
        {
            let mut log = RunLog::create(dir.path(), "t").unwrap();
            for v in 1..=3 {
                let mut r = row(v);
                r.min_flux = f64::NAN;
                r.grad_norm = f64::INFINITY;
                r.policy_loss = -0.1 / 3.0;
                r.wall_seconds = v as f64 * 0.1;
                log.append(&r).unwrap();
                rows.push(r);
            }
        }
        let h = read_metrics(dir.path()).unwrap();
        assert_eq!(h.skipped_lines, 0);
        assert_eq!(h.rows.len(), 3);
        for (got, want) in h.rows.iter().zip(&rows) {
            assert!(got.min_flux.is_nan());
            // The operator metrics are not metrics.csv columns: a restored row does not know them.
            assert!(
                got.operator_scalars().iter().all(|(_, v)| v.is_nan()),
                "{got:?}"
            );
            assert_eq!(
                UpdateRow {
                    min_flux: 0.0,
                    ..without_operator_metrics(got)
                },
                UpdateRow {
                    min_flux: 0.0,
                    ..without_operator_metrics(want)
                }
            );
        }
    }

    #[test]
    fn a_row_cut_short_is_skipped_and_the_next_one_starts_a_new_line() {
        let dir = tempfile::tempdir().unwrap();
        RunLog::create(dir.path(), "t")
            .unwrap()
            .append(&row(1))
            .unwrap();
        let path = dir.path().join(METRICS_CSV);
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(b"2,2000,0.5,-8").unwrap();
        drop(f);
        RunLog::create(dir.path(), "t")
            .unwrap()
            .append(&row(3))
            .unwrap();
        let h = read_metrics(dir.path()).unwrap();
        assert_eq!(h.rows.iter().map(|r| r.version).collect::<Vec<_>>(), [1, 3]);
        assert_eq!(h.skipped_lines, 1);

        std::fs::write(&path, "a,b\n1,2\n").unwrap();
        assert!(matches!(
            read_metrics(dir.path()),
            Err(RunLogError::HeaderMismatch { .. })
        ));
    }

    #[test]
    fn reopening_appends_and_other_header_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        RunLog::create(dir.path(), "t")
            .unwrap()
            .append(&row(1))
            .unwrap();
        RunLog::create(dir.path(), "t")
            .unwrap()
            .append(&row(2))
            .unwrap();
        let text = std::fs::read_to_string(dir.path().join(METRICS_CSV)).unwrap();
        assert_eq!(text.lines().count(), 3);

        std::fs::write(dir.path().join(METRICS_CSV), "a,b\n1,2\n").unwrap();
        let err = RunLog::create(dir.path(), "t").unwrap_err();
        assert!(matches!(err, RunLogError::HeaderMismatch { .. }));
        assert!(err.to_string().contains("metrics.csv"), "{err}");
    }
}
