//! [`Policy`]: batched inference in plain Rust (no candle, no allocation once warm).
//!
//! Design choices, stated once:
//! - **Joint action.** One Gaussian per AV: the actor maps one env's whole observation to
//!   `act_dim = n_avs` means, with a state-independent log-std per AV. Every AV sees the whole road,
//!   which is what a coordinated wave-damping controller needs; the cost is that the policy is tied
//!   to the scenario's number of AVs.
//! - **Clipping, not squashing.** The env executes `clip(a, 0, 1)` of the raw Gaussian sample `a`
//!   and the rollout stores `a` and `log N(a; mu, sigma)` (CleanRL's convention). This is
//!   consistent: the clip is part of the environment's dynamics, the policy is the Gaussian over
//!   the unbounded `a`, and the importance ratio of PPO compares two Gaussians on the same sample,
//!   so the policy gradient is unbiased for that MDP. (Squashing with tanh would need the Jacobian
//!   correction and saturates at the bounds, where "drive at V_max" lives.)
//! - **Initial mean.** The mean head starts with near-zero weights (orthogonal, gain 0.01) and bias
//!   `init_action_mean` (0.75): the first policy drives at three quarters of V_max with noise
//!   std e^-1 ~ 0.37, so it explores both braking and cruising without most samples being clipped at
//!   0 (a stopped AV blocks the road) or at 1 (no control). A zero bias would start at 0 = stopped.
//! - **Two forward implementations.** Training runs on candle (autograd); inference here is a few
//!   explicit loops, because with 64 envs and 64-wide layers candle's per-op allocation and
//!   dispatch cost more than the arithmetic. A test checks they agree.

use crate::config::Activation;
use crate::model::tanh_f32;
use crate::normalize::RunningMeanStd;
use crate::weights::{PolicyArch, PolicyWeights, WeightsError};
use rand::Rng;
use rand_distr::StandardNormal;

/// How [`Policy::act`] picks actions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ActMode {
    /// Sample from the Gaussian (training).
    Stochastic,
    /// Take the mean (evaluation): no oscillation from exploration noise.
    Deterministic,
}

/// Why [`Policy::act`] refused its input.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// The observation slice is not a whole number of rows of `obs_dim`.
    #[error("observation buffer of length {len} is not a multiple of obs_dim = {obs_dim}")]
    ObsShape {
        /// Length received.
        len: usize,
        /// Expected row length.
        obs_dim: usize,
    },
    /// An observation holds NaN or infinity.
    #[error("observation row {row} holds a non-finite value")]
    NonFinite {
        /// The offending row (env index).
        row: usize,
    },
    /// The action buffer does not hold `act_dim` actions per observation row.
    #[error("action buffer of length {len}, expected {expected} (rows x act_dim)")]
    ActionShape {
        /// Length received.
        len: usize,
        /// Expected length.
        expected: usize,
    },
}

/// Outputs of [`Policy::act`] for `n` envs, reused across calls (no allocation once sized).
#[derive(Clone, Debug, Default)]
pub struct ActBatch {
    /// Normalised, clipped observations, `[n, obs_dim]`: what the networks saw.
    pub obs_norm: Vec<f32>,
    /// Normalised observations before the clip, `[n, obs_dim]` (`obs_norm` is them clipped to
    /// `±obs_clip`): what a rollout stores, so that the raw observations can be recovered from
    /// it exactly ([`Policy::observation_stats`]). Filled by [`Policy::act`] and
    /// [`Policy::values`].
    pub obs_scaled: Vec<f32>,
    /// Raw Gaussian actions, `[n, act_dim]` (log-probs are of these).
    pub actions: Vec<f32>,
    /// Actions clipped to [0, 1], `[n, act_dim]`: what the env executes.
    pub env_actions: Vec<f32>,
    /// Log-probabilities of `actions`, `[n]`.
    pub logprobs: Vec<f32>,
    /// Critic values, `[n]`.
    pub values: Vec<f32>,
    /// Hidden activations scratch, ping-pong `[n, max hidden]`.
    scratch_a: Vec<f32>,
    scratch_b: Vec<f32>,
    /// Action means `[n, act_dim]`.
    means: Vec<f32>,
}

impl ActBatch {
    /// Empty buffers; they grow on first use.
    pub fn new() -> ActBatch {
        ActBatch::default()
    }
}

struct Layer {
    /// Transposed weight `[in, out]`, so that the inner loop runs over outputs (vectorises).
    wt: Vec<f32>,
    b: Vec<f32>, // [out]
    n_in: usize,
    n_out: usize,
}

/// Inference-only policy built from [`PolicyWeights`].
pub struct Policy {
    version: u64,
    arch: PolicyArch,
    actor: Vec<Layer>,
    critic: Vec<Layer>,
    log_std: Vec<f32>,
    std: Vec<f32>,
    /// `-sum(log_std) - act_dim/2 ln(2 pi)`: the log-density at the mean.
    logp_const: f32,
    /// 1 / std, `[act_dim]`.
    inv_std: Vec<f32>,
    /// Observation mean, `[obs_dim]`, from the weights' statistics.
    obs_mean: Vec<f32>,
    /// 1 / sqrt(var + 1e-8), `[obs_dim]`.
    obs_scale: Vec<f32>,
}

/// [`crate::model`]'s ln(2 pi) / 2 in f32 (the same f32 as the literal 0.918_938_5).
const HALF_LN_2PI: f32 = crate::model::HALF_LN_2PI as f32;

impl Policy {
    /// Builds the policy; fails when the weights' shapes do not match their architecture.
    pub fn from_weights(w: &PolicyWeights) -> Result<Policy, WeightsError> {
        let specs = w.arch.param_specs();
        if specs.len() != w.params.len() {
            return Err(WeightsError::Mismatch(format!(
                "{} parameter tensors, expected {}",
                w.params.len(),
                specs.len()
            )));
        }
        for ((name, shape), p) in specs.iter().zip(&w.params) {
            if p.len() != shape.iter().product::<usize>() {
                return Err(WeightsError::Shape {
                    name: name.clone(),
                    expected: format!("{shape:?}"),
                    found: format!("{} elements", p.len()),
                });
            }
        }
        if w.obs_rms.dim() != w.arch.obs_dim
            || w.obs_rms.var.len() != w.arch.obs_dim
            || !w.obs_rms.is_valid()
        {
            return Err(WeightsError::Mismatch(
                "observation statistics do not match obs_dim".into(),
            ));
        }
        let n_actor = w.arch.actor_hidden.len() + 1;
        let layer = |i: usize| Layer {
            wt: transpose(&w.params[i], specs[i].1[0], specs[i].1[1]),
            b: w.params[i + 1].clone(),
            n_in: specs[i].1[1],
            n_out: specs[i].1[0],
        };
        let actor: Vec<Layer> = (0..n_actor).map(|l| layer(2 * l)).collect();
        let log_std = w.params[w.arch.log_std_index()].clone();
        let critic_start = w.arch.log_std_index() + 1;
        let critic: Vec<Layer> = (0..w.arch.critic_hidden.len() + 1)
            .map(|l| layer(critic_start + 2 * l))
            .collect();
        let std: Vec<f32> = log_std.iter().map(|l| l.exp()).collect();
        let logp_const = -log_std.iter().sum::<f32>() - w.arch.act_dim as f32 * HALF_LN_2PI;
        Ok(Policy {
            version: w.version,
            arch: w.arch.clone(),
            actor,
            critic,
            inv_std: std.iter().map(|s| 1.0 / s).collect(),
            std,
            log_std,
            logp_const,
            // Normalising in f32 with a precomputed 1/sqrt(var + eps) may differ from
            // RunningMeanStd::normalize_into by an ulp; the rollout stores what was computed here.
            obs_mean: w.obs_rms.mean.iter().map(|&m| m as f32).collect(),
            obs_scale: w
                .obs_rms
                .var
                .iter()
                .map(|&v| (1.0 / (v + 1e-8).sqrt()) as f32)
                .collect(),
        })
    }

    /// Parses `bytes` ([`PolicyWeights::from_bytes`]) and builds the policy: exactly what a
    /// worker does with every `PolicyUpdate`, so the learner runs it before it publishes.
    pub fn from_bytes(bytes: &[u8]) -> Result<Policy, WeightsError> {
        Policy::from_weights(&PolicyWeights::from_bytes(bytes)?)
    }

    /// Policy version the weights came from.
    pub fn version(&self) -> u64 {
        self.version
    }
    /// Observation length of one env.
    pub fn obs_dim(&self) -> usize {
        self.arch.obs_dim
    }
    /// Action length of one env (one desired speed per AV).
    pub fn act_dim(&self) -> usize {
        self.arch.act_dim
    }
    /// The state-independent log standard deviations, `[act_dim]`.
    pub fn log_std(&self) -> &[f32] {
        &self.log_std
    }

    /// Normalises `obs_raw` (`[n, obs_dim]`), runs actor and critic, and fills `out`.
    pub fn act(
        &self,
        obs_raw: &[f32],
        mode: ActMode,
        rng: &mut impl Rng,
        out: &mut ActBatch,
    ) -> Result<(), PolicyError> {
        let n = self.prepare(obs_raw, out)?;
        let ad = self.arch.act_dim;
        self.forward_value(n, out);
        // Actor: means [n, act_dim].
        let mut means = std::mem::take(&mut out.means);
        self.mlp(&self.actor, n, out, &mut means);
        out.actions.resize(n * ad, 0.0);
        out.env_actions.resize(n * ad, 0.0);
        out.logprobs.resize(n, 0.0);
        for e in 0..n {
            let mut sq = 0.0f32;
            for j in 0..ad {
                let mu = means[e * ad + j];
                let a = match mode {
                    ActMode::Stochastic => mu + self.std[j] * rng.sample::<f32, _>(StandardNormal),
                    ActMode::Deterministic => mu,
                };
                let z = (a - mu) * self.inv_std[j];
                sq += z * z;
                out.actions[e * ad + j] = a;
                out.env_actions[e * ad + j] = a.clamp(0.0, 1.0);
            }
            out.logprobs[e] = self.logp_const - 0.5 * sq;
        }
        out.means = means;
        Ok(())
    }

    /// Critic values only: fills `out.obs_norm` and `out.values` for the rows of `obs_raw`.
    pub fn values(&self, obs_raw: &[f32], out: &mut ActBatch) -> Result<(), PolicyError> {
        let n = self.prepare(obs_raw, out)?;
        self.forward_value(n, out);
        Ok(())
    }

    /// The deterministic action means for `obs_raw`, written to `out.actions` (clipped copy in
    /// `out.env_actions`); no randomness involved.
    pub fn mean_actions(&self, obs_raw: &[f32], out: &mut ActBatch) -> Result<(), PolicyError> {
        let n = self.prepare(obs_raw, out)?;
        let mut means = std::mem::take(&mut out.means);
        self.mlp(&self.actor, n, out, &mut means);
        out.actions.clear();
        out.actions.extend_from_slice(&means);
        out.env_actions.clear();
        out.env_actions
            .extend(means.iter().map(|a| a.clamp(0.0, 1.0)));
        out.means = means;
        Ok(())
    }

    /// Re-scores recorded experience: for already normalised observations `obs_norm` (`[n,
    /// obs_dim]`, as [`ActBatch::obs_scaled`] or [`ActBatch::obs_norm`] holds them: they are
    /// clipped to `±obs_clip` here, as [`Policy::act`] clips) and raw actions (`[n, act_dim]`), writes
    /// `log N(a; mu(s), sigma)` to `out.logprobs` and V(s) to `out.values`, with the same
    /// arithmetic as [`Policy::act`] (so an honest rollout of this version is reproduced to the
    /// bit on the same build). Returns the largest `|a - mu| / sigma` over all entries (how many
    /// standard deviations the farthest action lies from the policy's mean) and its index in
    /// `actions`.
    pub fn score(
        &self,
        obs_norm: &[f32],
        actions: &[f32],
        out: &mut ActBatch,
    ) -> Result<(f32, usize), PolicyError> {
        let (od, ad) = (self.arch.obs_dim, self.arch.act_dim);
        if !obs_norm.len().is_multiple_of(od) {
            return Err(PolicyError::ObsShape {
                len: obs_norm.len(),
                obs_dim: od,
            });
        }
        let n = obs_norm.len() / od;
        if actions.len() != n * ad {
            return Err(PolicyError::ActionShape {
                len: actions.len(),
                expected: n * ad,
            });
        }
        if let Some(i) = obs_norm.iter().position(|x| !x.is_finite()) {
            return Err(PolicyError::NonFinite { row: i / od });
        }
        let clip = self.arch.obs_clip;
        out.obs_norm.clear();
        out.obs_norm
            .extend(obs_norm.iter().map(|z| z.clamp(-clip, clip)));
        self.forward_value(n, out);
        let mut means = std::mem::take(&mut out.means);
        self.mlp(&self.actor, n, out, &mut means);
        out.logprobs.resize(n, 0.0);
        let (mut max_z, mut at) = (0.0f32, 0usize);
        for e in 0..n {
            let mut sq = 0.0f32;
            for j in 0..ad {
                let z = (actions[e * ad + j] - means[e * ad + j]) * self.inv_std[j];
                sq += z * z;
                // NaN-proof: a non-finite z counts as infinitely far.
                if z.is_nan() || z.abs() > max_z {
                    (max_z, at) = (z.abs(), e * ad + j);
                }
            }
            out.logprobs[e] = self.logp_const - 0.5 * sq;
        }
        out.means = means;
        Ok((max_z, at))
    }

    /// Per-dimension bounds `(lo, hi)` of the normalised observations before the clip
    /// ([`ActBatch::obs_scaled`], what a rollout stores): raw entries in [`sim::OBS_RANGE`]
    /// mapped through this policy's normaliser, in the same f32 arithmetic as [`Policy::act`]
    /// (monotone, so every honest entry lies within). At most `1e4` in magnitude (the scale is
    /// at most `1 / sqrt(1e-8)`).
    pub fn obs_scaled_bounds(&self) -> (Vec<f32>, Vec<f32>) {
        let (a, b) = sim::OBS_RANGE;
        let map = |x: f32, i: usize| (x - self.obs_mean[i]) * self.obs_scale[i];
        (0..self.arch.obs_dim)
            .map(|i| (map(a, i), map(b, i)))
            .unzip()
    }

    /// Per-dimension bounds `(lo, hi)` of the normalised observations this policy can see: raw
    /// entries in [`sim::OBS_RANGE`] mapped through its normaliser and clip, in the same f32
    /// arithmetic as [`Policy::act`] (monotone, so every honest entry lies within).
    pub fn obs_norm_bounds(&self) -> (Vec<f32>, Vec<f32>) {
        let clip = self.arch.obs_clip;
        let (a, b) = sim::OBS_RANGE;
        let map =
            |x: f32, i: usize| ((x - self.obs_mean[i]) * self.obs_scale[i]).clamp(-clip, clip);
        (0..self.arch.obs_dim)
            .map(|i| (map(a, i), map(b, i)))
            .unzip()
    }

    /// Statistics of the raw observations behind normalised ones, written to `out` (its buffers
    /// are reused): every entry `z` of `obs_scaled` (`[n, obs_dim]`, normalised before the clip,
    /// as [`ActBatch::obs_scaled`] holds them and a rollout stores them) is mapped back through
    /// this policy's normaliser, `x = z / scale + mean` in f64 from the same f32 mean and scale
    /// [`Policy::act`] normalised with, clamped to [`sim::OBS_RANGE`], and the `n` rows are
    /// summarised in two passes (count, mean, population variance), ready for
    /// [`RunningMeanStd::merge`].
    ///
    /// This is what moves the learner's normaliser: the observations a batch carries, never
    /// statistics a worker reports. The inversion reproduces every observation to within the f32
    /// rounding of normalising it (about 1e-7 of its distance to the mean), outliers included:
    /// the entries are taken before the clip, which would have cut those more than `obs_clip`
    /// standard deviations out to the clip's edge, and with them the variance of a heavy-tailed
    /// entry. The clamp only removes rounding (and the slack the trust check allows) beyond
    /// [`sim::OBS_RANGE`], so the result always passes [`RunningMeanStd::check_range`] over that
    /// range. Both the collector that acted and the learner that re-scores a batch call this, so
    /// they agree to the bit.
    pub fn observation_stats(
        &self,
        obs_scaled: &[f32],
        out: &mut RunningMeanStd,
    ) -> Result<(), PolicyError> {
        let od = self.arch.obs_dim;
        if !obs_scaled.len().is_multiple_of(od) {
            return Err(PolicyError::ObsShape {
                len: obs_scaled.len(),
                obs_dim: od,
            });
        }
        if let Some(i) = obs_scaled.iter().position(|x| !x.is_finite()) {
            return Err(PolicyError::NonFinite { row: i / od });
        }
        let n = obs_scaled.len() / od;
        out.mean.clear();
        out.mean.resize(od, 0.0);
        out.var.clear();
        if n == 0 {
            out.var.resize(od, 1.0);
            out.count = 0.0;
            return Ok(());
        }
        out.var.resize(od, 0.0);
        let (lo, hi) = (sim::OBS_RANGE.0 as f64, sim::OBS_RANGE.1 as f64);
        let raw = |z: f32, i: usize| {
            (z as f64 / self.obs_scale[i] as f64 + self.obs_mean[i] as f64).clamp(lo, hi)
        };
        for row in obs_scaled.chunks_exact(od) {
            for (i, (m, &z)) in out.mean.iter_mut().zip(row).enumerate() {
                *m += raw(z, i);
            }
        }
        out.mean.iter_mut().for_each(|m| *m /= n as f64);
        for row in obs_scaled.chunks_exact(od) {
            for (i, ((v, &m), &z)) in out.var.iter_mut().zip(&out.mean).zip(row).enumerate() {
                let d = raw(z, i) - m;
                *v += d * d;
            }
        }
        out.var.iter_mut().for_each(|v| *v /= n as f64);
        out.count = n as f64;
        Ok(())
    }

    /// Bounds `(lo, hi)` of the critic's output over every observation this policy can see (the
    /// box of [`Policy::obs_norm_bounds`]), by interval arithmetic through the layers (interval
    /// bound propagation, Gowal et al. 2018: a dense layer maps the box with centre c and radius
    /// r to centre `W c + b` and radius `|W| r`; tanh and ReLU are monotone). In f64; sound but
    /// not tight.
    pub fn value_range(&self) -> (f64, f64) {
        let (lo, hi) = self.obs_norm_bounds();
        let mut l: Vec<f64> = lo.iter().map(|&x| x as f64).collect();
        let mut u: Vec<f64> = hi.iter().map(|&x| x as f64).collect();
        let last = self.critic.len() - 1;
        for (k, layer) in self.critic.iter().enumerate() {
            let (ni, no) = (layer.n_in, layer.n_out);
            let mut nl = vec![0.0f64; no];
            let mut nu = vec![0.0f64; no];
            for o in 0..no {
                let (mut c, mut r) = (layer.b[o] as f64, 0.0f64);
                for i in 0..ni {
                    let w = layer.wt[i * no + o] as f64;
                    c += w * 0.5 * (l[i] + u[i]);
                    r += w.abs() * 0.5 * (u[i] - l[i]);
                }
                nl[o] = c - r;
                nu[o] = c + r;
            }
            if k != last {
                let f = |x: f64| match self.arch.activation {
                    Activation::Tanh => x.tanh(),
                    Activation::Relu => x.max(0.0),
                };
                nl.iter_mut().for_each(|x| *x = f(*x));
                nu.iter_mut().for_each(|x| *x = f(*x));
            }
            (l, u) = (nl, nu);
        }
        (l[0], u[0])
    }

    fn prepare(&self, obs_raw: &[f32], out: &mut ActBatch) -> Result<usize, PolicyError> {
        let od = self.arch.obs_dim;
        if !obs_raw.len().is_multiple_of(od) {
            return Err(PolicyError::ObsShape {
                len: obs_raw.len(),
                obs_dim: od,
            });
        }
        let n = obs_raw.len() / od;
        out.obs_norm.resize(n * od, 0.0);
        out.obs_scaled.resize(n * od, 0.0);
        let clip = self.arch.obs_clip;
        for (e, ((x, z), y)) in obs_raw
            .chunks_exact(od)
            .zip(out.obs_norm.chunks_exact_mut(od))
            .zip(out.obs_scaled.chunks_exact_mut(od))
            .enumerate()
        {
            for i in 0..od {
                if !x[i].is_finite() {
                    return Err(PolicyError::NonFinite { row: e });
                }
                y[i] = (x[i] - self.obs_mean[i]) * self.obs_scale[i];
                z[i] = y[i].clamp(-clip, clip);
            }
        }
        Ok(n)
    }

    fn forward_value(&self, n: usize, out: &mut ActBatch) {
        let mut values = std::mem::take(&mut out.values);
        self.mlp(&self.critic, n, out, &mut values);
        out.values = values;
    }

    /// Runs `layers` on `out.obs_norm` (`[n, obs_dim]`), writing the last layer to `dst`.
    fn mlp(&self, layers: &[Layer], n: usize, out: &mut ActBatch, dst: &mut Vec<f32>) {
        let last = layers.len() - 1;
        let (mut a, mut b) = (
            std::mem::take(&mut out.scratch_a),
            std::mem::take(&mut out.scratch_b),
        );
        for (l, layer) in layers.iter().enumerate() {
            let input: &[f32] = if l == 0 { &out.obs_norm } else { &a };
            let target: &mut Vec<f32> = if l == last { &mut *dst } else { &mut b };
            target.resize(n * layer.n_out, 0.0);
            dense(input, layer, n, target);
            if l != last {
                match self.arch.activation {
                    Activation::Tanh => target.iter_mut().for_each(|x| *x = tanh_f32(*x)),
                    Activation::Relu => target.iter_mut().for_each(|x| *x = x.max(0.0)),
                }
                std::mem::swap(&mut a, &mut b);
            }
        }
        out.scratch_a = a;
        out.scratch_b = b;
    }
}

/// `[rows, cols]` -> `[cols, rows]`.
fn transpose(w: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut t = vec![0.0; w.len()];
    for r in 0..rows {
        for c in 0..cols {
            t[c * rows + r] = w[r * cols + c];
        }
    }
    t
}

/// `out[r, :] = b + sum_i x[r, i] wt[i, :]`: row-times-matrix as a sum of scaled weight rows,
/// whose inner loop over the outputs has no reduction and vectorises.
fn dense(x: &[f32], layer: &Layer, n: usize, out: &mut [f32]) {
    dense_plain(x, layer, 0..n, 0..layer.n_out, out);
}

fn dense_plain(
    x: &[f32],
    layer: &Layer,
    rows: std::ops::Range<usize>,
    cols: std::ops::Range<usize>,
    out: &mut [f32],
) {
    let (ni, no) = (layer.n_in, layer.n_out);
    for r in rows {
        let xr = &x[r * ni..(r + 1) * ni];
        let orow = &mut out[r * no + cols.start..r * no + cols.end];
        orow.copy_from_slice(&layer.b[cols.clone()]);
        for (i, &xi) in xr.iter().enumerate() {
            let wrow = &layer.wt[i * no + cols.start..i * no + cols.end];
            for (o, &w) in orow.iter_mut().zip(wrow) {
                *o += xi * w;
            }
        }
    }
}
