//! One PPO minibatch step (forward, loss, backward) without candle's autograd graph.
//!
//! [`crate::model::ActorCritic`] + [`crate::model::ppo_loss`] + `Tensor::backward` spend most of
//! a minibatch in candle's per-op overhead: about 60 tensor ops forward and twice as many
//! backward, each allocating its output, plus a strided sum for every bias gradient. Here the
//! matrix products are candle's `matmul` (the same `gemm` calls, on the same operand layouts, as
//! the graph's forward and backward), and everything else (bias, activation, the Gaussian
//! log-density, the clipped surrogate and value losses, their derivatives) is a plain loop over
//! host buffers that performs, element by element, the f32 operations candle's ops and their
//! backward rules perform, in the same order. The gradients are therefore the graph's, bit for
//! bit (tested below against the graph itself), and so are the updated weights.
//!
//! The actor (mean network, `log_std`, surrogate and entropy) and the critic (value network,
//! value loss) share no parameter and no intermediate value: `total = pg - ent_coef * entropy +
//! vf_coef * v_loss`, and d total / d pg and d total / d v_loss are constants. So the two halves
//! of a step are independent computations: `partner::Runner` runs them in sequence,
//! or on two threads in parallel, with the same results either way. Each half also applies its
//! share of the previous minibatch's Adam step first (Adam is element-wise; only the global
//! gradient norm needs both halves), so the threads meet once per minibatch.

use crate::config::Activation;
use crate::model::{HALF_LN_2PI, LossCoefs, tanh_f32};
use crate::optim::AdamStep;
use crate::weights::PolicyArch;
use candle_core::{CpuStorage, Device, Result, Storage, Tensor};

/// One minibatch: `B` rows gathered from the flat batch.
pub(crate) struct Minibatch {
    /// `[B, obs_dim]`, as the networks see them.
    pub obs: Tensor,
    /// `[B * act_dim]`.
    pub actions: Vec<f32>,
    /// `[B]`, the behaviour policy's.
    pub old_logprob: Vec<f32>,
    /// `[B]`, GAE (normalised in the step when `norm_adv`).
    pub advantages: Vec<f32>,
    /// `[B]`, the critic's at collection.
    pub old_value: Vec<f32>,
    /// `[B]`, value targets.
    pub returns: Vec<f32>,
}

impl Minibatch {
    /// Gathers `rows` of the flat batch (`obs` is `[N, obs_dim]`, `actions` `[N, act_dim]`, the
    /// others `[N]`).
    #[allow(clippy::too_many_arguments)]
    pub fn gather(
        rows: &[u32],
        (obs, od): (&[f32], usize),
        (actions, ad): (&[f32], usize),
        logprobs: &[f32],
        advantages: &[f32],
        values: &[f32],
        returns: &[f32],
        device: &Device,
    ) -> Result<Minibatch> {
        let pick = |v: &[f32]| rows.iter().map(|&r| v[r as usize]).collect::<Vec<f32>>();
        let rows_of = |v: &[f32], w: usize| {
            let mut out = Vec::with_capacity(rows.len() * w);
            for &r in rows {
                out.extend_from_slice(&v[r as usize * w..(r as usize + 1) * w]);
            }
            out
        };
        Ok(Minibatch {
            obs: Tensor::from_vec(rows_of(obs, od), (rows.len(), od), device)?,
            actions: rows_of(actions, ad),
            old_logprob: pick(logprobs),
            advantages: pick(advantages),
            old_value: pick(values),
            returns: pick(returns),
        })
    }

    fn len(&self) -> usize {
        self.old_logprob.len()
    }
}

/// What the actor half of a step reports.
pub(crate) struct ActorOut {
    /// Clipped surrogate loss.
    pub pg_loss: f32,
    /// Policy entropy.
    pub entropy: f32,
    /// `ln r` per sample (approximate KL and clip fraction).
    pub log_ratio: Vec<f32>,
}

/// What a whole step reports; the gradients are written into the caller's buffers.
pub(crate) struct StepOut {
    /// The actor's half.
    pub actor: ActorOut,
    /// Value loss.
    pub v_loss: f32,
    /// `pg_loss - ent_coef * entropy + vf_coef * v_loss`, as the graph computes it.
    pub total: f32,
}

/// The actor's or the critic's tensors ([`PolicyArch::param_specs`] order), with their gradient
/// buffers and Adam moments.
pub(crate) struct Part<'a> {
    /// Parameters.
    pub params: &'a mut [Vec<f32>],
    /// Gradient buffers, written by the step.
    pub grads: &'a mut [Vec<f32>],
    /// Adam's first moments.
    pub m: &'a mut [Vec<f32>],
    /// Adam's second moments.
    pub v: &'a mut [Vec<f32>],
}

impl<'a> Part<'a> {
    /// The actor's part (its layers and `actor.log_std`) and the critic's, of the parameters,
    /// their gradients and Adam's moments `m`, `v`.
    pub fn split(
        arch: &PolicyArch,
        params: &'a mut [Vec<f32>],
        grads: &'a mut [Vec<f32>],
        (m, v): (&'a mut [Vec<f32>], &'a mut [Vec<f32>]),
    ) -> (Part<'a>, Part<'a>) {
        let at = arch.log_std_index() + 1;
        let (pa, pc) = params.split_at_mut(at);
        let (ga, gc) = grads.split_at_mut(at);
        let (ma, mc) = m.split_at_mut(at);
        let (va, vc) = v.split_at_mut(at);
        let actor = Part {
            params: pa,
            grads: ga,
            m: ma,
            v: va,
        };
        let critic = Part {
            params: pc,
            grads: gc,
            m: mc,
            v: vc,
        };
        (actor, critic)
    }

    /// Applies `pending` (the previous minibatch's Adam step, with its gradients still in the
    /// buffers) to this part.
    pub(crate) fn catch_up(&mut self, pending: Option<&AdamStep>) {
        if let Some(s) = pending {
            s.apply(self.params, self.grads, self.m, self.v);
        }
    }

    /// `pending`, then the actor's forward, loss and backward (this is the actor's part).
    pub(crate) fn actor_half(
        &mut self,
        arch: &PolicyArch,
        coefs: &LossCoefs,
        mb: &Minibatch,
        pending: Option<&AdamStep>,
    ) -> Result<ActorOut> {
        self.catch_up(pending);
        actor_step(arch, coefs, self.params, mb, self.grads)
    }

    /// `pending`, then the critic's forward, loss and backward (this is the critic's part).
    pub(crate) fn critic_half(
        &mut self,
        arch: &PolicyArch,
        coefs: &LossCoefs,
        mb: &Minibatch,
        pending: Option<&AdamStep>,
    ) -> Result<f32> {
        self.catch_up(pending);
        critic_step(arch, coefs, self.params, mb, self.grads)
    }
}

/// Widths of an MLP's layers: `[fan_in, hidden..., out]`.
fn widths(fan_in: usize, hidden: &[usize], out: usize) -> Vec<usize> {
    std::iter::once(fan_in)
        .chain(hidden.iter().copied())
        .chain(std::iter::once(out))
        .collect()
}

/// The actor half: mean network, log-density, entropy, clipped surrogate and their gradients
/// (`params`/`grads`: the actor's layers then `actor.log_std`).
fn actor_step(
    arch: &PolicyArch,
    coefs: &LossCoefs,
    params: &[Vec<f32>],
    mb: &Minibatch,
    grads: &mut [Vec<f32>],
) -> Result<ActorOut> {
    let w = widths(arch.obs_dim, &arch.actor_hidden, arch.act_dim);
    let net = Net::new(&w, params, mb.obs.device())?;
    let log_std = &params[2 * net.layers()];
    let tape = net.forward(&mb.obs, arch.activation)?;
    let (out, g_mean, g_log_std) = actor_head(coefs, log_std, &tape.out, mb);
    let (g_layers, g_ls) = grads.split_at_mut(2 * net.layers());
    g_ls[0].copy_from_slice(&g_log_std);
    net.backward(&tape, arch.activation, g_mean, g_layers)?;
    Ok(out)
}

/// The critic half: value network, value loss and their gradients.
fn critic_step(
    arch: &PolicyArch,
    coefs: &LossCoefs,
    params: &[Vec<f32>],
    mb: &Minibatch,
    grads: &mut [Vec<f32>],
) -> Result<f32> {
    let w = widths(arch.obs_dim, &arch.critic_hidden, 1);
    let net = Net::new(&w, params, mb.obs.device())?;
    let tape = net.forward(&mb.obs, arch.activation)?;
    let (v_loss, g_value) = critic_head(coefs, &tape.out, mb);
    net.backward(&tape, arch.activation, g_value, grads)?;
    Ok(v_loss)
}

/// Runs `f` on the elements of a contiguous f32 CPU tensor, without a copy.
fn with_f32<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    let (storage, layout) = t.storage_and_layout();
    match (&*storage, layout.contiguous_offsets()) {
        (Storage::Cpu(CpuStorage::F32(v)), Some((a, b))) => Ok(f(&v[a..b])),
        _ => candle_core::bail!("the fused step needs contiguous f32 CPU tensors"),
    }
}

/// candle's `maximum` and `minimum` (`op.rs`), ties and NaNs included.
fn maximum(a: f32, b: f32) -> f32 {
    if a < b { b } else { a }
}
fn minimum(a: f32, b: f32) -> f32 {
    if a > b { b } else { a }
}
/// A 0/1 mask as candle's `eq(..).to_dtype(f32)`.
fn eq(a: f32, b: f32) -> f32 {
    if a == b { 1.0 } else { 0.0 }
}
/// The gradient candle's `maximum`/`minimum` backward gives the argument whose mask is `mine`
/// (the other's `other`): `mine * g / (other + 1)`, half of it on ties.
fn pick_grad(mine: f32, other: f32, g: f32) -> f32 {
    (mine * g) / (other * 1.0 + 1.0)
}

/// An MLP's weights as tensors (for the products) and biases as slices.
struct Net<'a> {
    /// `[out_l, in_l]` per layer.
    w: Vec<Tensor>,
    /// `[out_l]` per layer.
    b: Vec<&'a [f32]>,
}

/// What the backward pass of an MLP needs from its forward pass.
struct Tape {
    /// Input of each layer: the observations, then each hidden layer's activation.
    xs: Vec<Tensor>,
    /// Pre-activations of the hidden layers (kept for relu only).
    pre: Vec<Vec<f32>>,
    /// The output layer's `[B, out]`.
    out: Vec<f32>,
}

impl<'a> Net<'a> {
    /// The layers of widths `w` from `params` (`weight, bias` per layer, then anything else).
    fn new(w: &[usize], params: &'a [Vec<f32>], device: &Device) -> Result<Net<'a>> {
        let n = w.len() - 1;
        let mut net = Net {
            w: Vec::with_capacity(n),
            b: Vec::with_capacity(n),
        };
        for l in 0..n {
            net.w.push(Tensor::from_slice(
                &params[2 * l],
                (w[l + 1], w[l]),
                device,
            )?);
            net.b.push(&params[2 * l + 1]);
        }
        Ok(net)
    }

    fn layers(&self) -> usize {
        self.w.len()
    }

    /// `Linear` layers (`x W^T + b`) with the activation between them.
    fn forward(&self, x: &Tensor, act: Activation) -> Result<Tape> {
        let mut tape = Tape {
            xs: vec![x.clone()],
            pre: Vec::new(),
            out: Vec::new(),
        };
        for (l, (w, b)) in self.w.iter().zip(&self.b).enumerate() {
            let mm = tape.xs[l].matmul(&w.t()?)?;
            let (rows, out) = mm.dims2()?;
            let mut h = with_f32(&mm, |mm| {
                let mut h = Vec::with_capacity(mm.len());
                for row in mm.chunks_exact(out) {
                    h.extend(row.iter().zip(b.iter()).map(|(m, b)| m + b));
                }
                h
            })?;
            if l + 1 == self.layers() {
                tape.out = h;
                break;
            }
            match act {
                Activation::Tanh => h.iter_mut().for_each(|v| *v = tanh_f32(*v)),
                Activation::Relu => {
                    tape.pre.push(h.clone());
                    h.iter_mut().for_each(|v| *v = v.max(0.0));
                }
            }
            tape.xs.push(Tensor::from_vec(h, (rows, out), x.device())?);
        }
        Ok(tape)
    }

    /// Gradients of every layer's weight and bias (`grads`: `weight, bias` per layer) from the
    /// gradient `g` of the output, as candle's backward rules compute them.
    fn backward(
        &self,
        tape: &Tape,
        act: Activation,
        mut g: Vec<f32>,
        grads: &mut [Vec<f32>],
    ) -> Result<()> {
        for l in (0..self.layers()).rev() {
            let x = &tape.xs[l];
            let (rows, fan_in) = x.dims2()?;
            let out = g.len() / rows;
            // Bias: the broadcast's backward, a sum over rows in row order (then added to zero).
            let gb = &mut grads[2 * l + 1];
            gb.fill(0.0);
            for row in g.chunks_exact(out) {
                gb.iter_mut().zip(row).for_each(|(a, v)| *a += v);
            }
            gb.iter_mut().for_each(|a| *a = 0.0 + *a);
            // Weight: the product's rhs gradient `x^T g`, [in, out], transposed back to [out, in].
            let gt = Tensor::from_vec(g, (rows, out), x.device())?;
            let gw = &mut grads[2 * l];
            with_f32(&x.t()?.matmul(&gt)?, |m| {
                for (o, gw_row) in gw.chunks_exact_mut(fan_in).enumerate() {
                    for (i, v) in gw_row.iter_mut().enumerate() {
                        *v = 0.0 + m[i * out + o];
                    }
                }
            })?;
            if l == 0 {
                break; // the observations need no gradient
            }
            // The product's lhs gradient `g W`, then the activation's backward.
            let gx = gt.matmul(&self.w[l])?;
            g = match act {
                Activation::Tanh => with_f32(&tape.xs[l], |h| {
                    with_f32(&gx, |gx| {
                        gx.iter()
                            .zip(h)
                            .map(|(&gx, &h)| 0.0 + (0.0 + gx) * ((h * h) * -1.0 + 1.0))
                            .collect()
                    })
                })??,
                Activation::Relu => with_f32(&gx, |gx| {
                    gx.iter()
                        .zip(&tape.pre[l - 1])
                        .map(|(&gx, &p)| 0.0 + (0.0 + gx) * if p >= 0.0 { 1.0 } else { 0.0 })
                        .collect()
                })?,
            };
        }
        Ok(())
    }
}

/// candle's `mean_all` of host values: a sum in order from zero, times `1 / n` as an f32.
fn mean_all(v: impl Iterator<Item = f32>, n: usize) -> f32 {
    let mut s = 0.0f32;
    v.for_each(|x| s += x);
    s * (1.0 / n as f64) as f32 + 0.0
}

/// Advantages normalised within the minibatch, `(A - mean) / (unbiased std + 1e-8)`.
fn normalised_advantages(adv: &[f32]) -> Vec<f32> {
    let n = adv.len();
    let mean = mean_all(adv.iter().copied(), n);
    let centred: Vec<f32> = adv.iter().map(|a| a - mean).collect();
    let mut ss = 0.0f32;
    centred.iter().for_each(|c| ss += c * c);
    let var = ss * (1.0 / (n as f64 - 1.0).max(1.0)) as f32 + 0.0;
    let d = var.sqrt() * 1.0 + 1e-8f64 as f32;
    centred.iter().map(|c| c / d).collect()
}

/// The actor's part of the loss (`gaussian_log_prob`, `gaussian_entropy`, the clipped
/// surrogate of `ppo_loss`) and its backward: the outputs, d total / d mean (`[B * act_dim]`)
/// and d total / d log_std.
fn actor_head(
    c: &LossCoefs,
    log_std: &[f32],
    mean: &[f32],
    mb: &Minibatch,
) -> (ActorOut, Vec<f32>, Vec<f32>) {
    let (b, a) = (mb.len(), log_std.len());
    // Forward. inv_std = exp(-log_std); z = (action - mean) * inv_std; new_lp = -0.5 sum z^2
    // - sum log_std - a ln(2 pi) / 2.
    let inv_std: Vec<f32> = log_std.iter().map(|l| (-l).exp()).collect();
    let mut ls_sum = 0.0f32;
    log_std.iter().for_each(|l| ls_sum += l);
    let lp_const = (-(a as f64 * HALF_LN_2PI)) as f32;
    let mut d = vec![0.0f32; b * a]; // action - mean
    let mut log_ratio = Vec::with_capacity(b);
    for i in 0..b {
        let mut q = 0.0f32;
        for j in 0..a {
            d[i * a + j] = mb.actions[i * a + j] - mean[i * a + j];
            let z = d[i * a + j] * inv_std[j];
            q += z * z;
        }
        let new_lp = ((q * -0.5 + 0.0) - ls_sum) * 1.0 + lp_const;
        log_ratio.push(new_lp - mb.old_logprob[i]);
    }
    let entropy = ls_sum * 1.0 + (a as f64 * (0.5 + HALF_LN_2PI)) as f32;
    let adv = if c.norm_adv {
        normalised_advantages(&mb.advantages)
    } else {
        mb.advantages.clone()
    };
    let (lo, hi) = ((1.0 - c.clip_coef) as f32, (1.0 + c.clip_coef) as f32);
    let ratio: Vec<f32> = log_ratio.iter().map(|l| l.exp()).collect();
    let pg_loss = mean_all(
        (0..b).map(|i| {
            let pg1 = -(adv[i] * ratio[i]);
            let pg2 = -(adv[i] * minimum(maximum(ratio[i], lo), hi));
            maximum(pg1, pg2)
        }),
        b,
    );

    // Backward. d total / d pg_loss = 1, d total / d entropy = -ent_coef.
    let g_entropy = -1.0 * c.ent_coef as f32 + 0.0;
    let g_pg_sum = 1.0 * (1.0 / b as f64) as f32 + 0.0;
    let mut g_mean = vec![0.0f32; b * a];
    let mut g_inv_std = vec![0.0f32; a];
    let mut g_ls_sum = 0.0f32; // through `broadcast_sub(log_std.sum_all())`
    for i in 0..b {
        let g = g_pg_sum;
        let mx = maximum(ratio[i], lo);
        let rc = minimum(mx, hi);
        let pg1 = -(adv[i] * ratio[i]);
        let pg2 = -(adv[i] * rc);
        let pgm = maximum(pg1, pg2);
        let (m1, m2) = (eq(pgm, pg1), eq(pgm, pg2));
        let g_m1 = 0.0 - (0.0 + pick_grad(m1, m2, g));
        let g_m2 = 0.0 - (0.0 + pick_grad(m2, m1, g));
        let g_rc = g_m2 * adv[i];
        let g_mx = pick_grad(eq(rc, mx), eq(rc, hi), g_rc);
        let g_ratio = (0.0 + g_m1 * adv[i]) + pick_grad(eq(mx, ratio[i]), eq(mx, lo), g_mx);
        let g_lr = 0.0 + g_ratio * ratio[i];
        let g_n11 = (0.0 + g_lr) * 1.0 + 0.0;
        g_ls_sum += 0.0 - g_n11;
        let g_q = (0.0 + g_n11) * -0.5 + 0.0;
        for j in 0..a {
            let z = d[i * a + j] * inv_std[j];
            let g_z = (z * g_q) * 2.0 + 0.0;
            g_mean[i * a + j] = 0.0 - g_z * inv_std[j];
            g_inv_std[j] += g_z * d[i * a + j];
        }
    }
    let c_entropy = g_entropy * 1.0 + 0.0;
    let c_lp_sum = 0.0 + g_ls_sum;
    // The graph accumulates log_std's three contributions in this order: the entropy's sum,
    // the log-density's sum, then the log-density's `neg` (through exp), which subtracts.
    let g_log_std = (0..a)
        .map(|j| {
            let g_neg = 0.0 + (0.0 + g_inv_std[j]) * inv_std[j];
            ((0.0 + c_entropy) + c_lp_sum) - g_neg
        })
        .collect();
    let out = ActorOut {
        pg_loss,
        entropy,
        log_ratio,
    };
    (out, g_mean, g_log_std)
}

/// The critic's part of `ppo_loss` (value loss, clipped or not) and d total / d value.
fn critic_head(c: &LossCoefs, value: &[f32], mb: &Minibatch) -> (f32, Vec<f32>) {
    let b = value.len();
    let (lo, hi) = ((-c.clip_coef) as f32, c.clip_coef as f32);
    let inv_b = (1.0 / b as f64) as f32;
    let g_v_loss = 1.0 * c.vf_coef as f32 + 0.0;
    let g_sum = (g_v_loss * 0.5 + 0.0) * inv_b + 0.0;
    let mut s = 0.0f32;
    let mut g_value = Vec::with_capacity(b);
    for i in 0..b {
        let (v, ret) = (value[i], mb.returns[i]);
        let u0 = v - ret;
        let unclipped = u0 * u0;
        if c.clip_vloss {
            let old = mb.old_value[i];
            let dv0 = v - old;
            let mx = maximum(dv0, lo);
            let dv = minimum(mx, hi);
            let t3 = (old + dv) - ret;
            let clipped = t3 * t3;
            let vm = maximum(unclipped, clipped);
            s += vm;
            let (mu, mc) = (eq(vm, unclipped), eq(vm, clipped));
            let g_unc = pick_grad(mu, mc, g_sum);
            let g_t3 = (t3 * (0.0 + pick_grad(mc, mu, g_sum))) * 2.0 + 0.0;
            let g_dv = 0.0 + (0.0 + g_t3);
            let g_mx = pick_grad(eq(dv, mx), eq(dv, hi), g_dv);
            let g_dv0 = pick_grad(eq(mx, dv0), eq(mx, lo), g_mx);
            let g_u0 = (u0 * (0.0 + g_unc)) * 2.0 + 0.0;
            g_value.push((0.0 + g_u0) + g_dv0);
        } else {
            s += unclipped;
            g_value.push(0.0 + ((u0 * g_sum) * 2.0 + 0.0));
        }
    }
    let v_loss = (s * inv_b + 0.0) * 0.5 + 0.0;
    (v_loss, g_value)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{ActorCritic, LossInputs, gaussian_entropy, gaussian_log_prob, ppo_loss};
    use crate::optim::Adam;
    use crate::partner::with_runner;
    use candle_core::DType;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::sync::Arc;

    fn arch(activation: Activation, act_dim: usize) -> PolicyArch {
        PolicyArch {
            obs_dim: 7,
            act_dim,
            actor_hidden: vec![16, 12],
            critic_hidden: vec![16, 12],
            activation,
            obs_clip: 10.0,
        }
    }

    /// Random parameters, and a minibatch whose ratios and value changes straddle the clip
    /// bounds (some clipped, some not), with a few exact ties.
    fn setup(arch: &PolicyArch, b: usize, seed: u64) -> (Vec<Vec<f32>>, Arc<Minibatch>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut u = |s: f32| (rng.random::<f32>() * 2.0 - 1.0) * s;
        let params: Vec<Vec<f32>> = arch
            .param_specs()
            .iter()
            .map(|(_, shape)| (0..shape.iter().product()).map(|_| u(0.5)).collect())
            .collect();
        let ad = arch.act_dim;
        let obs: Vec<f32> = (0..b * arch.obs_dim).map(|_| u(2.0)).collect();
        let actions: Vec<f32> = (0..b * ad).map(|_| u(1.5)).collect();
        let old_logprob: Vec<f32> = (0..b).map(|_| u(1.0) - 1.0).collect();
        let advantages: Vec<f32> = (0..b).map(|i| if i == 3 { 0.0 } else { u(2.0) }).collect();
        let old_value: Vec<f32> = (0..b).map(|_| u(1.0)).collect();
        let returns: Vec<f32> = (0..b).map(|_| u(1.5)).collect();
        let mb = Minibatch {
            obs: Tensor::from_vec(obs, (b, arch.obs_dim), &Device::Cpu).unwrap(),
            actions,
            old_logprob,
            advantages,
            old_value,
            returns,
        };
        (params, Arc::new(mb))
    }

    /// The old update's computation: the candle graph and its backward.
    fn graph_step(
        arch: &PolicyArch,
        c: &LossCoefs,
        params: &[Vec<f32>],
        mb: &Minibatch,
    ) -> (Vec<Vec<f32>>, [f32; 4], Vec<f32>) {
        let dev = Device::Cpu;
        let model = ActorCritic::new(arch, params, DType::F32, &dev).unwrap();
        let b = mb.len();
        let t = |v: &Vec<f32>| Tensor::from_slice(v, b, &dev).unwrap();
        let fwd = model.forward(&mb.obs).unwrap();
        let acts = Tensor::from_slice(&mb.actions, (b, arch.act_dim), &dev).unwrap();
        let lp = gaussian_log_prob(&acts, &fwd.mean, &fwd.log_std).unwrap();
        let ent = gaussian_entropy(&fwd.log_std).unwrap();
        let l = ppo_loss(
            c,
            &LossInputs {
                new_logprob: &lp,
                old_logprob: &t(&mb.old_logprob),
                advantages: &t(&mb.advantages),
                new_value: &fwd.value,
                old_value: &t(&mb.old_value),
                returns: &t(&mb.returns),
                entropy: &ent,
            },
        )
        .unwrap();
        let grads = l.total.backward().unwrap();
        let g = model
            .vars()
            .iter()
            .map(|v| {
                grads
                    .get(v)
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1()
                    .unwrap()
            })
            .collect();
        let s = |x: &Tensor| x.to_scalar::<f32>().unwrap();
        let scalars = [s(&l.pg_loss), s(&l.v_loss), s(&ent), s(&l.total)];
        (g, scalars, l.log_ratio.to_vec1().unwrap())
    }

    /// One step, inline, without a pending Adam step.
    fn run_step(
        arch: &PolicyArch,
        c: &LossCoefs,
        params: &[Vec<f32>],
        mb: &Arc<Minibatch>,
        grads: &mut [Vec<f32>],
    ) -> StepOut {
        let mut params = params.to_vec();
        let sizes: Vec<usize> = params.iter().map(|p| p.len()).collect();
        let mut adam = Adam::new(&sizes, 0.9, 0.999, 1e-5);
        let (mut actor, critic) = Part::split(arch, &mut params, grads, (&mut adam.m, &mut adam.v));
        with_runner(false, arch, c, critic, |r| {
            r.step(arch, c, mb, &mut actor, None)
        })
        .unwrap()
    }

    /// Six minibatch steps with Adam in between, with or without the partner thread (in a
    /// 2-thread pool): the parameters, moments and losses after them.
    fn six_steps(two: bool) -> (Vec<Vec<f32>>, Adam, Vec<[u32; 3]>) {
        let arch = arch(Activation::Tanh, 2);
        let (mut params, _) = setup(&arch, 8, 9);
        let sizes: Vec<usize> = params.iter().map(|p| p.len()).collect();
        let mut grads: Vec<Vec<f32>> = sizes.iter().map(|&n| vec![0.0; n]).collect();
        let mut adam = Adam::new(&sizes, 0.9, 0.999, 1e-5);
        let c = LossCoefs {
            clip_coef: 0.2,
            clip_vloss: true,
            ent_coef: 0.01,
            vf_coef: 0.5,
            norm_adv: true,
        };
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let losses = pool.install(|| {
            let Adam {
                beta1,
                beta2,
                eps,
                step,
                m,
                v,
            } = &mut adam;
            let (mut actor, critic) = Part::split(&arch, &mut params, &mut grads, (m, v));
            with_runner(two, &arch, &c, critic, |r| {
                let mut pending = None;
                let mut losses = Vec::new();
                for seed in 0..6 {
                    let (_, mb) = setup(&arch, 50, 100 + seed);
                    let out = r
                        .step(&arch, &c, &mb, &mut actor, pending.as_ref())
                        .unwrap();
                    let norm = r.grad_norm(&actor);
                    *step += 1;
                    let clip = crate::optim::clip_scale(norm, 0.5);
                    pending = Some(AdamStep::new((*beta1, *beta2, *eps), *step, 1e-2, clip));
                    let l = [out.actor.pg_loss, out.v_loss, out.total];
                    losses.push(l.map(f32::to_bits));
                }
                r.finish(&mut actor, pending.as_ref().unwrap());
                losses
            })
        });
        (params, adam, losses)
    }

    #[test]
    fn the_partner_thread_gives_the_inline_steps_bit_for_bit() {
        let (inline, partner) = (six_steps(false), six_steps(true));
        assert_eq!(inline.2, partner.2);
        assert_eq!(inline.1.step, 6);
        assert_eq!(inline.1, partner.1);
        for (a, b) in inline.0.iter().zip(&partner.0) {
            assert_eq!(
                a.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                b.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
            );
        }
        let (start, _) = setup(&arch(Activation::Tanh, 2), 8, 9);
        assert_ne!(inline.0, start, "the steps moved the parameters");
    }

    /// Equal as f32 values (a zero's sign may differ, which nothing downstream can see).
    fn same(a: &[f32], b: &[f32]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x == y)
    }

    #[test]
    fn gradients_and_losses_are_the_graphs_bit_for_bit() {
        let mut checked = 0;
        for activation in [Activation::Tanh, Activation::Relu] {
            for act_dim in [1, 2] {
                for (clip_vloss, norm_adv) in [(true, true), (false, true), (true, false)] {
                    let arch = arch(activation, act_dim);
                    let c = LossCoefs {
                        clip_coef: 0.2,
                        clip_vloss,
                        ent_coef: 0.01,
                        vf_coef: 0.5,
                        norm_adv,
                    };
                    for (b, seed) in [(128, 1), (37, 2), (2, 3)] {
                        let (params, mb) = setup(&arch, b, seed);
                        let (want, s, want_lr) = graph_step(&arch, &c, &params, &mb);
                        let mut grads: Vec<Vec<f32>> =
                            params.iter().map(|p| vec![f32::NAN; p.len()]).collect();
                        let got = run_step(&arch, &c, &params, &mb, &mut grads);
                        let what = format!("{activation:?} act {act_dim} {c:?} b {b}");
                        assert_eq!(got.actor.pg_loss.to_bits(), s[0].to_bits(), "pg {what}");
                        assert_eq!(got.v_loss.to_bits(), s[1].to_bits(), "v {what}");
                        assert_eq!(got.actor.entropy.to_bits(), s[2].to_bits(), "ent {what}");
                        assert_eq!(got.total.to_bits(), s[3].to_bits(), "total {what}");
                        assert!(same(&got.actor.log_ratio, &want_lr), "log ratio {what}");
                        for (k, (g, w)) in grads.iter().zip(&want).enumerate() {
                            assert!(same(g, w), "gradient {k} {what}:\n{g:?}\n{w:?}");
                        }
                        checked += 1;
                    }
                }
            }
        }
        assert_eq!(checked, 36);
    }

    #[test]
    fn the_fixture_exercises_both_sides_of_every_clip() {
        let arch = arch(Activation::Tanh, 1);
        let (params, mb) = setup(&arch, 128, 1);
        let c = LossCoefs {
            clip_coef: 0.2,
            clip_vloss: true,
            ent_coef: 0.01,
            vf_coef: 0.5,
            norm_adv: true,
        };
        let mut grads: Vec<Vec<f32>> = params.iter().map(|p| vec![0.0; p.len()]).collect();
        let out = run_step(&arch, &c, &params, &mb, &mut grads);
        let r: Vec<f32> = out.actor.log_ratio.iter().map(|l| l.exp()).collect();
        assert!(r.iter().any(|r| *r > 1.2) && r.iter().any(|r| *r < 0.8));
        assert!(r.iter().any(|r| (0.8..1.2).contains(r)));
        let tape = {
            let w = widths(arch.obs_dim, &arch.critic_hidden, 1);
            let p = &params[arch.log_std_index() + 1..];
            Net::new(&w, p, &Device::Cpu)
                .unwrap()
                .forward(&mb.obs, arch.activation)
                .unwrap()
        };
        let dv: Vec<f32> = tape
            .out
            .iter()
            .zip(&mb.old_value)
            .map(|(v, o)| v - o)
            .collect();
        assert!(dv.iter().any(|d| d.abs() > 0.2) && dv.iter().any(|d| d.abs() < 0.2));
    }
}
