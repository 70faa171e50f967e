//! The snapshot of a training run that the dashboard renders, and the channel that carries it.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Serialize, Serializer};
use tokio::sync::watch;

/// The publishing end: the training service owns it and sends a new `Arc<Status>` whenever
/// something worth showing changed (every update, and about once a second for the workers table).
pub type StatusSender = watch::Sender<Arc<Status>>;

/// The reading end handed to [`crate::serve`]; cloning it is cheap.
pub type StatusReceiver = watch::Receiver<Arc<Status>>;

/// A new status channel holding `initial` (usually `Status::default()` with the run name filled in).
pub fn channel(initial: Status) -> (StatusSender, StatusReceiver) {
    watch::channel(Arc::new(initial))
}

/// Seconds since the Unix epoch (0 if the clock is before it): the clock of the `*_unix` fields
/// of [`Status`] (and of the TensorBoard events' wall times).
pub fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// Everything the dashboard shows about one training run, as of one moment.
///
/// The training service builds it; the dashboard only reads it. Non-finite floats are allowed and
/// appear as `null` in `/api/status` and as `NaN`/`+Inf`/`-Inf` in `/metrics`.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Status {
    /// Name of the run (its directory under `runs/`).
    pub run_name: String,
    /// Training mode as the service names it, e.g. `"sync"` or `"async"`.
    pub mode: String,
    /// When the run started, seconds since the Unix epoch.
    pub started_unix: f64,
    /// When this snapshot was taken, seconds since the Unix epoch (0 = unknown). The page adds the
    /// snapshot's age to `last_seen_secs_ago`, so a status published rarely still ages on screen.
    pub snapshot_unix: f64,
    /// Version of the newest policy published to the workers.
    pub policy_version: u64,
    /// Environment steps consumed by the learner so far.
    pub env_steps: u64,
    /// The run's budget of environment steps (0 = unbounded or unknown).
    pub target_env_steps: u64,
    /// Current environment-step throughput over all workers.
    pub env_steps_per_sec: f64,
    /// Rollout batches accepted so far (a counter: it never decreases, even when workers leave).
    pub batches_accepted: u64,
    /// One row per PPO update, oldest first. The service may thin old rows out (see
    /// [`Status::push_update`]); the charts only need the shape.
    pub updates: Vec<UpdateRow>,
    /// The workers the registry knows, connected or recently gone.
    pub workers: Vec<WorkerRow>,
    /// Rejected batches by reason (e.g. `"stale_version"`, `"shape"`, `"non_finite"`; and
    /// `"update_failed"`: PPO updates dropped): counters.
    pub rejects: BTreeMap<String, u64>,
    /// Worker names in quarantine: their batches were rejected repeatedly, and joins under the
    /// name are refused for a while.
    pub quarantined: Vec<QuarantineRow>,
    /// Policy-version lag of incoming batches.
    pub batch_lag: LagStats,
    /// The newest evaluation's time-space diagram as PNG bytes, served at `/eval.png`.
    /// In JSON it appears only as the boolean `has_eval_png`.
    #[serde(rename = "has_eval_png", serialize_with = "serialize_is_some")]
    pub latest_eval_png: Option<Arc<Vec<u8>>>,
    /// Summary of the newest evaluation.
    pub latest_eval: Option<EvalRow>,
}

impl Status {
    /// Most update rows [`Status::push_update`] keeps before it thins the history out.
    pub const MAX_UPDATE_ROWS: usize = 4096;

    /// Appends `row` to `updates`, keeping at most [`Status::MAX_UPDATE_ROWS`] rows: when full,
    /// every other old row is dropped, so a long run keeps its whole curve at half the resolution
    /// and cloning the status stays cheap.
    pub fn push_update(&mut self, row: UpdateRow) {
        if self.updates.len() >= Self::MAX_UPDATE_ROWS {
            // Keep rows 0, 2, 4, ...: the first row stays, the newest is pushed below.
            let mut i = 0usize;
            self.updates.retain(|_| {
                i += 1;
                i % 2 == 1
            });
        }
        self.updates.push(row);
    }

    /// The newest update row, if any.
    pub fn last_update(&self) -> Option<&UpdateRow> {
        self.updates.last()
    }
}

fn serialize_is_some<S: Serializer, T>(v: &Option<T>, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_bool(v.is_some())
}

/// One PPO update: what metrics.csv, TensorBoard and the charts record.
///
/// The field order is the column order of metrics.csv ([`UpdateRow::FIELDS`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct UpdateRow {
    /// Policy version produced by this update.
    pub version: u64,
    /// Environment steps consumed when the update finished (the x-axis of every chart).
    pub env_steps: u64,
    /// Seconds since the run started.
    pub wall_seconds: f64,
    /// Mean return of the episodes that finished in this update's batches.
    pub mean_return: f64,
    /// Mean over those episodes of their `min_flux`.
    pub min_flux: f64,
    /// Mean over those episodes of their average speed.
    pub avg_speed: f64,
    /// Mean over those episodes of the speed's total variation (the deviation shown).
    pub speed_tv: f64,
    /// Clipped-surrogate policy loss (mean over the minibatches of the update).
    pub policy_loss: f64,
    /// Value-function loss.
    pub value_loss: f64,
    /// Policy entropy.
    pub entropy: f64,
    /// Approximate KL divergence between the old and new policy.
    pub approx_kl: f64,
    /// Fraction of samples whose ratio was clipped.
    pub clip_frac: f64,
    /// Explained variance of the value function on the batch.
    pub explained_variance: f64,
    /// Gradient norm before clipping.
    pub grad_norm: f64,
    /// Learning rate used.
    pub learning_rate: f64,
    /// Environment-step throughput during this update's collection.
    pub env_steps_per_sec: f64,
    /// Mean policy-version lag of the batches used.
    pub mean_lag: f64,
    /// Mean over the update's episodes of the standard deviation of speed across vehicles.
    /// This and the next three are not columns of metrics.csv (whose header older run
    /// directories keep, so that they can be resumed); TensorBoard and the page show them.
    pub speed_std: f64,
    /// Mean over the update's episodes of the total travel time (road and entrance queue).
    pub travel_time: f64,
    /// Mean over the update's episodes of the delay against free flow.
    pub delay: f64,
    /// Mean over the update's episodes of the fuel burnt (litres).
    pub fuel: f64,
}

impl UpdateRow {
    /// Field names in CSV column order: the header of metrics.csv.
    pub const FIELDS: [&'static str; 17] = [
        "version",
        "env_steps",
        "wall_seconds",
        "mean_return",
        "min_flux",
        "avg_speed",
        "speed_tv",
        "policy_loss",
        "value_loss",
        "entropy",
        "approx_kl",
        "clip_frac",
        "explained_variance",
        "grad_norm",
        "learning_rate",
        "env_steps_per_sec",
        "mean_lag",
    ];

    /// The floating-point fields (all but `version` and `env_steps`), paired with their names,
    /// in CSV order.
    pub fn scalars(&self) -> [(&'static str, f64); 15] {
        [
            ("wall_seconds", self.wall_seconds),
            ("mean_return", self.mean_return),
            ("min_flux", self.min_flux),
            ("avg_speed", self.avg_speed),
            ("speed_tv", self.speed_tv),
            ("policy_loss", self.policy_loss),
            ("value_loss", self.value_loss),
            ("entropy", self.entropy),
            ("approx_kl", self.approx_kl),
            ("clip_frac", self.clip_frac),
            ("explained_variance", self.explained_variance),
            ("grad_norm", self.grad_norm),
            ("learning_rate", self.learning_rate),
            ("env_steps_per_sec", self.env_steps_per_sec),
            ("mean_lag", self.mean_lag),
        ]
    }

    /// The episode metrics beyond metrics.csv's columns (TensorBoard `episode/` and the page).
    pub fn operator_scalars(&self) -> [(&'static str, f64); 4] {
        [
            ("speed_std", self.speed_std),
            ("travel_time", self.travel_time),
            ("delay", self.delay),
            ("fuel", self.fuel),
        ]
    }
}

/// One worker as the registry sees it.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct WorkerRow {
    /// Registry id, unique within the run.
    pub id: u64,
    /// Name the worker gave when it joined.
    pub name: String,
    /// Peer address, `ip:port`.
    pub addr: String,
    /// Environments it simulates.
    pub envs: u32,
    /// Batches accepted from it.
    pub batches: u64,
    /// Its recent environment-step throughput.
    pub steps_per_sec: f64,
    /// Seconds since its last message, as of `Status::snapshot_unix`.
    pub last_seen_secs_ago: f64,
    /// State as the service names it, e.g. `"active"`, `"idle"`, `"gone"`.
    pub state: String,
}

/// A worker name in quarantine.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct QuarantineRow {
    /// The name it joined with.
    pub name: String,
    /// Peer address of the stream that earned the quarantine, `ip:port`.
    pub addr: String,
    /// Rejects in a row that earned it.
    pub rejects: u32,
    /// The last of them (reason and detail).
    pub last_reject: String,
    /// Seconds until joins under the name are accepted again, as of `Status::snapshot_unix`.
    pub remaining_secs: f64,
}

/// Policy-version lag of incoming batches: `current version - version that produced the batch`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct LagStats {
    /// Lag of the newest batch.
    pub last: u64,
    /// Mean lag over a recent window of batches.
    pub mean: f64,
    /// Largest lag in that window.
    pub max: u64,
}

/// Summary of one evaluation (deterministic policy, fixed seeds).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct EvalRow {
    /// Policy version evaluated.
    pub version: u64,
    /// Environment steps consumed when it was evaluated.
    pub env_steps: u64,
    /// Episodes run.
    pub episodes: u32,
    /// Mean episode return.
    pub mean_return: f64,
    /// Mean of the episodes' `min_flux`.
    pub min_flux: f64,
    /// Mean of the episodes' average speed.
    pub avg_speed: f64,
    /// Mean of the episodes' speed total variation.
    pub speed_tv: f64,
    /// Mean of the episodes' standard deviation of speed across vehicles.
    pub speed_std: f64,
    /// Mean of the episodes' exit flux.
    pub throughput: f64,
    /// Mean of the episodes' total travel time (road and entrance queue).
    pub travel_time: f64,
    /// Mean of the episodes' delay against free flow.
    pub delay: f64,
    /// Mean of the episodes' fuel (litres).
    pub fuel: f64,
}

impl EvalRow {
    /// The floating-point fields paired with their names (what TensorBoard records under `eval/`).
    pub fn scalars(&self) -> [(&'static str, f64); 9] {
        [
            ("mean_return", self.mean_return),
            ("min_flux", self.min_flux),
            ("avg_speed", self.avg_speed),
            ("speed_tv", self.speed_tv),
            ("speed_std", self.speed_std),
            ("throughput", self.throughput),
            ("travel_time", self.travel_time),
            ("delay", self.delay),
            ("fuel", self.fuel),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_match_scalars_order() {
        let s = UpdateRow::default().scalars();
        assert_eq!(&UpdateRow::FIELDS[2..], s.map(|(n, _)| n).as_slice());
    }

    #[test]
    fn push_update_thins_but_keeps_ends() {
        let mut st = Status::default();
        let n = Status::MAX_UPDATE_ROWS as u64 * 3;
        for v in 1..=n {
            st.push_update(UpdateRow {
                version: v,
                ..Default::default()
            });
        }
        assert!(st.updates.len() <= Status::MAX_UPDATE_ROWS);
        assert_eq!(st.last_update().unwrap().version, n);
        assert_eq!(st.updates[0].version, 1);
        assert!(st.updates.windows(2).all(|w| w[0].version < w[1].version));
    }

    #[test]
    fn png_serializes_as_flag() {
        let mut st = Status::default();
        let j = serde_json::to_value(&st).unwrap();
        assert_eq!(j["has_eval_png"], false);
        st.latest_eval_png = Some(Arc::new(vec![1, 2, 3]));
        let j = serde_json::to_value(&st).unwrap();
        assert_eq!(j["has_eval_png"], true);
    }
}
