//! The trainable actor-critic on candle, and the PPO loss as a pure function of tensors.
//!
//! The networks are `candle_nn::Linear` layers whose variables a `candle_nn::VarMap` holds under
//! the names of the weights file ([`PolicyArch::param_specs`]):
//!
//! ```text
//! actor.0.weight  actor.0.bias  ...  actor.L.weight  actor.L.bias   (L = actor_hidden.len())
//! actor.log_std
//! critic.0.weight critic.0.bias ...  critic.L.weight critic.L.bias  (L = critic_hidden.len())
//! ```
//!
//! A weight is `[out, in]`, the layout of both `Linear` (`y = x W^T + b`) and the safetensors
//! file, so parameters go in and out without a transpose or a renaming. [`ActorCritic::vars`]
//! lists the same variables in `param_specs` order, the order in which gradients, gradient
//! clipping, Adam moments and the serialised weights line up by index. On a `[B, in]` input
//! `Linear::forward` is one `matmul` with `W^T` and one `broadcast_add` of `b`, the same two
//! candle ops as a layer written by hand, so the layers cost nothing in numbers or in time
//! (docs/benchmarks.md, "candle-nn actor-critic").

use crate::config::Activation;
use crate::weights::PolicyArch;
use candle_core::{CpuStorage, CustomOp1, DType, Device, Layout, Result, Shape, Tensor, Var};
use candle_nn::{Init, Linear, Module, VarBuilder, VarMap};

/// ln(2 pi) / 2, the Gaussian log-density's constant.
pub(crate) const HALF_LN_2PI: f64 = 0.918_938_533_204_672_7;

/// tanh through one `exp` (libm's `tanhf`, which candle calls, is about three times slower and
/// was 40% of an update); absolute error < 2e-7, relative error < 2e-5 (a cubic Taylor branch near
/// 0 avoids the cancellation). Training and inference both use it, so they agree to rounding.
#[inline]
pub(crate) fn tanh_f32(x: f32) -> f32 {
    if x.abs() < 0.01 {
        x - x * x * x / 3.0
    } else {
        let e = (2.0 * x.clamp(-15.0, 15.0)).exp();
        1.0 - 2.0 / (e + 1.0)
    }
}

/// tanh as a candle custom op: the fast f32 forward above (exact `tanh` in f64, which the
/// gradient tests use), and a backward from the saved output, `grad (1 - tanh^2)`, instead of
/// candle's, which recomputes tanh.
struct FastTanh;

impl CustomOp1 for FastTanh {
    fn name(&self) -> &'static str {
        "fast-tanh"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let out = match storage {
            CpuStorage::F32(v) => {
                CpuStorage::F32(candle_core::cpu_backend::unary_map(v, layout, tanh_f32))
            }
            CpuStorage::F64(v) => {
                CpuStorage::F64(candle_core::cpu_backend::unary_map(v, layout, f64::tanh))
            }
            other => {
                use candle_core::backend::BackendStorage;
                return Err(candle_core::Error::UnsupportedDTypeForOp(
                    other.dtype(),
                    "fast-tanh",
                ));
            }
        };
        Ok((out, layout.shape().clone()))
    }

    fn bwd(&self, _arg: &Tensor, res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(grad_res.mul(&res.sqr()?.affine(-1.0, 1.0)?)?))
    }
}

/// Actor MLP (action means), state-independent log-std, critic MLP (value).
pub struct ActorCritic {
    /// Shape of the network.
    pub arch: PolicyArch,
    /// Every variable, by name (the names of [`PolicyArch::param_specs`]).
    varmap: VarMap,
    /// The same variables in [`PolicyArch::param_specs`] order.
    vars: Vec<Var>,
    /// Hidden layers then the mean head.
    actor: Vec<Linear>,
    /// `[act_dim]`, the value of `actor.log_std`.
    log_std: Tensor,
    /// Hidden layers then the value head (one output).
    critic: Vec<Linear>,
}

/// What one forward pass of a minibatch gives.
pub struct Forward {
    /// `[B, act_dim]` action means.
    pub mean: Tensor,
    /// `[act_dim]` log standard deviations.
    pub log_std: Tensor,
    /// `[B]` values.
    pub value: Tensor,
}

/// The `Linear` layers of an MLP `fan_in -> hidden... -> out`, named `{vb prefix}.{i}.weight`
/// (`[out_i, in_i]`) and `.bias` (`[out_i]`). `candle_nn::linear` would draw its own (Kaiming)
/// initial values; these variables start at zero and [`ActorCritic::set`] fills them, because the
/// initialisation is the orthogonal one of [`crate::init`], done on host buffers.
fn mlp_layers(vb: &VarBuilder, fan_in: usize, hidden: &[usize], out: usize) -> Result<Vec<Linear>> {
    let mut fan_in = fan_in;
    let mut layers = Vec::with_capacity(hidden.len() + 1);
    for (i, &width) in hidden.iter().chain(std::iter::once(&out)).enumerate() {
        let vb = vb.pp(i);
        let w = vb.get_with_hints((width, fan_in), "weight", Init::Const(0.0))?;
        let b = vb.get_with_hints(width, "bias", Init::Const(0.0))?;
        layers.push(Linear::new(w, Some(b)));
        fan_in = width;
    }
    Ok(layers)
}

impl ActorCritic {
    /// Builds the layers in `dtype` and sets them to `params` (same order and element counts as
    /// [`PolicyArch::param_specs`]).
    pub fn new(
        arch: &PolicyArch,
        params: &[Vec<f32>],
        dtype: DType,
        device: &Device,
    ) -> Result<ActorCritic> {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, dtype, device);
        let actor = mlp_layers(
            &vb.pp("actor"),
            arch.obs_dim,
            &arch.actor_hidden,
            arch.act_dim,
        )?;
        let log_std = vb
            .pp("actor")
            .get_with_hints(arch.act_dim, "log_std", Init::Const(0.0))?;
        let critic = mlp_layers(&vb.pp("critic"), arch.obs_dim, &arch.critic_hidden, 1)?;
        let vars = {
            let by_name = varmap
                .data()
                .lock()
                .map_err(|_| candle_core::Error::Msg("the VarMap's lock is poisoned".into()))?;
            let specs = arch.param_specs();
            if by_name.len() != specs.len() {
                candle_core::bail!(
                    "the layers hold {} variables, the architecture {}",
                    by_name.len(),
                    specs.len()
                );
            }
            specs
                .iter()
                .map(|(name, _)| {
                    by_name.get(name).cloned().ok_or_else(|| {
                        candle_core::Error::Msg(format!("no variable named `{name}`"))
                    })
                })
                .collect::<Result<Vec<_>>>()?
        };
        let model = ActorCritic {
            arch: arch.clone(),
            varmap,
            vars,
            actor,
            log_std,
            critic,
        };
        model.set(params)?;
        Ok(model)
    }

    /// The variables in [`PolicyArch::param_specs`] order (gradients are read in this order).
    pub fn vars(&self) -> &[Var] {
        &self.vars
    }

    /// The variables by name.
    pub fn varmap(&self) -> &VarMap {
        &self.varmap
    }

    /// Overwrites every parameter from host buffers ([`PolicyArch::param_specs`] order).
    pub fn set(&self, params: &[Vec<f32>]) -> Result<()> {
        if params.len() != self.vars.len() {
            candle_core::bail!(
                "{} parameter buffers for {} variables",
                params.len(),
                self.vars.len()
            );
        }
        for (var, data) in self.vars.iter().zip(params) {
            let t = Tensor::from_slice(data, var.shape(), var.device())?.to_dtype(var.dtype())?;
            var.set(&t)?;
        }
        Ok(())
    }

    fn mlp(&self, x: &Tensor, layers: &[Linear]) -> Result<Tensor> {
        let mut h = x.clone();
        for (l, layer) in layers.iter().enumerate() {
            h = layer.forward(&h)?;
            if l + 1 < layers.len() {
                h = match self.arch.activation {
                    Activation::Tanh => h.apply_op1(FastTanh)?,
                    Activation::Relu => h.relu()?,
                };
            }
        }
        Ok(h)
    }

    /// Runs both networks on `obs` (`[B, obs_dim]`, already normalised).
    pub fn forward(&self, obs: &Tensor) -> Result<Forward> {
        let mean = self.mlp(obs, &self.actor)?;
        let value = self.mlp(obs, &self.critic)?.squeeze(1)?;
        Ok(Forward {
            mean,
            log_std: self.log_std.clone(),
            value,
        })
    }
}

/// `[B]` log-density of `actions` (`[B, act_dim]`) under `N(mean, exp(log_std)^2)`, summed over AVs.
pub fn gaussian_log_prob(actions: &Tensor, mean: &Tensor, log_std: &Tensor) -> Result<Tensor> {
    let z = actions.sub(mean)?.broadcast_mul(&log_std.neg()?.exp()?)?;
    let act_dim = log_std.dims1()? as f64;
    // -0.5 sum z^2 - sum log_std - act_dim / 2 ln(2 pi)
    (z.sqr()?.sum(1)? * -0.5)?.broadcast_sub(&log_std.sum_all()?)? - act_dim * HALF_LN_2PI
}

/// Entropy of the diagonal Gaussian (a scalar: the std does not depend on the state).
pub fn gaussian_entropy(log_std: &Tensor) -> Result<Tensor> {
    let act_dim = log_std.dims1()? as f64;
    log_std.sum_all()? + act_dim * (0.5 + HALF_LN_2PI)
}

/// Loss coefficients (a view of [`crate::PpoConfig`]).
#[derive(Clone, Copy, Debug)]
pub struct LossCoefs {
    /// Surrogate clipping epsilon (also the value clip when `clip_vloss`).
    pub clip_coef: f64,
    /// Clip the value loss around the old values.
    pub clip_vloss: bool,
    /// Entropy bonus weight.
    pub ent_coef: f64,
    /// Value loss weight.
    pub vf_coef: f64,
    /// Normalise advantages within the minibatch.
    pub norm_adv: bool,
}

/// Minibatch inputs of the PPO loss, all `[B]` except `entropy` (a scalar).
pub struct LossInputs<'a> {
    /// log pi_theta(a | s) under the current parameters.
    pub new_logprob: &'a Tensor,
    /// log pi_old(a | s), recorded at collection time.
    pub old_logprob: &'a Tensor,
    /// GAE advantages (normalised here when `norm_adv`).
    pub advantages: &'a Tensor,
    /// V_theta(s).
    pub new_value: &'a Tensor,
    /// V_old(s), recorded at collection time.
    pub old_value: &'a Tensor,
    /// GAE returns (value targets).
    pub returns: &'a Tensor,
    /// Policy entropy.
    pub entropy: &'a Tensor,
}

/// The PPO loss and its parts.
pub struct Losses {
    /// `pg_loss - ent_coef * entropy + vf_coef * v_loss`: what is differentiated.
    pub total: Tensor,
    /// Clipped surrogate `mean(max(-A r, -A clip(r, 1-e, 1+e)))`.
    pub pg_loss: Tensor,
    /// `0.5 mean(max((V - R)^2, (V_old + clip(V - V_old, -e, e) - R)^2))` (or unclipped).
    pub v_loss: Tensor,
    /// Log of the importance ratio, `[B]` (for approx_kl and the clip fraction).
    pub log_ratio: Tensor,
}

/// CleanRL's PPO loss on one minibatch.
pub fn ppo_loss(c: &LossCoefs, x: &LossInputs<'_>) -> Result<Losses> {
    let log_ratio = x.new_logprob.sub(x.old_logprob)?;
    let ratio = log_ratio.exp()?;
    let adv = if c.norm_adv {
        let n = x.advantages.dims1()? as f64;
        let mean = x.advantages.mean_all()?;
        let centred = x.advantages.broadcast_sub(&mean)?;
        // Unbiased std, as torch.Tensor.std (n >= 2 is guaranteed by the minibatch split).
        let std = (centred.sqr()?.sum_all()? / (n - 1.0).max(1.0))?.sqrt()?;
        centred.broadcast_div(&(std + 1e-8)?)?
    } else {
        x.advantages.clone()
    };
    let pg1 = adv.mul(&ratio)?.neg()?;
    let pg2 = adv
        .mul(&ratio.clamp(1.0 - c.clip_coef, 1.0 + c.clip_coef)?)?
        .neg()?;
    let pg_loss = pg1.maximum(&pg2)?.mean_all()?;
    let unclipped = x.new_value.sub(x.returns)?.sqr()?;
    let v_loss = if c.clip_vloss {
        let dv = x
            .new_value
            .sub(x.old_value)?
            .clamp(-c.clip_coef, c.clip_coef)?;
        let clipped = x.old_value.add(&dv)?.sub(x.returns)?.sqr()?;
        (unclipped.maximum(&clipped)?.mean_all()? * 0.5)?
    } else {
        (unclipped.mean_all()? * 0.5)?
    };
    let total = ((&pg_loss - (x.entropy * c.ent_coef)?)? + (&v_loss * c.vf_coef)?)?;
    Ok(Losses {
        total,
        pg_loss,
        v_loss,
        log_ratio,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::normalize::RunningMeanStd;
    use crate::policy::{ActBatch, ActMode, Policy};
    use crate::weights::PolicyWeights;
    use rand::SeedableRng;

    /// A small network with every parameter set by a formula of its tensor and element index, so
    /// that a weight read from the wrong tensor, or transposed, changes the outputs.
    fn known_weights(activation: Activation) -> PolicyWeights {
        let arch = PolicyArch {
            obs_dim: 3,
            act_dim: 2,
            actor_hidden: vec![4, 5],
            critic_hidden: vec![4],
            activation,
            obs_clip: 10.0,
        };
        let params = arch
            .param_specs()
            .iter()
            .enumerate()
            .map(|(k, (_, shape))| {
                let n: usize = shape.iter().product();
                (0..n)
                    .map(|i| (0.37 * (k * 31 + i) as f32 + 0.11).sin() * 0.8)
                    .collect()
            })
            .collect();
        PolicyWeights {
            version: 7,
            arch,
            params,
            obs_rms: RunningMeanStd::new(3),
        }
    }

    #[test]
    fn variable_names_are_the_weights_file_names() {
        let arch = PolicyArch {
            obs_dim: 52,
            act_dim: 1,
            actor_hidden: vec![64, 64],
            critic_hidden: vec![64, 64],
            activation: Activation::Tanh,
            obs_clip: 10.0,
        };
        let want = [
            ("actor.0.weight", vec![64, 52]),
            ("actor.0.bias", vec![64]),
            ("actor.1.weight", vec![64, 64]),
            ("actor.1.bias", vec![64]),
            ("actor.2.weight", vec![1, 64]),
            ("actor.2.bias", vec![1]),
            ("actor.log_std", vec![1]),
            ("critic.0.weight", vec![64, 52]),
            ("critic.0.bias", vec![64]),
            ("critic.1.weight", vec![64, 64]),
            ("critic.1.bias", vec![64]),
            ("critic.2.weight", vec![1, 64]),
            ("critic.2.bias", vec![1]),
        ];
        let specs = arch.param_specs();
        let params: Vec<Vec<f32>> = specs
            .iter()
            .map(|(_, s)| vec![0.5; s.iter().product()])
            .collect();
        let model = ActorCritic::new(&arch, &params, DType::F32, &Device::Cpu).unwrap();
        // The VarMap holds exactly these names and shapes ...
        let by_name = model.varmap().data().lock().unwrap();
        let mut names: Vec<&str> = by_name.keys().map(String::as_str).collect();
        names.sort_unstable();
        let mut want_names: Vec<&str> = want.iter().map(|(n, _)| *n).collect();
        want_names.sort_unstable();
        assert_eq!(names, want_names);
        for (name, shape) in &want {
            assert_eq!(by_name[*name].dims(), shape.as_slice(), "{name}");
        }
        // ... `vars` lists them in the order of `param_specs`, the order of the weights file,
        // the gradients and Adam's moments ...
        assert_eq!(specs.len(), want.len());
        for (i, ((name, shape), var)) in specs.iter().zip(model.vars()).enumerate() {
            assert_eq!((name.as_str(), shape), (want[i].0, &want[i].1));
            assert_eq!(var.id(), by_name[name.as_str()].id(), "{name}");
        }
        assert_eq!(specs[arch.log_std_index()].0, "actor.log_std");
        drop(by_name);
        // ... and a wrong number of buffers is refused.
        assert!(ActorCritic::new(&arch, &params[1..], DType::F32, &Device::Cpu).is_err());
    }

    #[test]
    fn forward_from_known_weights_matches_the_plain_rust_policy() {
        for activation in [Activation::Tanh, Activation::Relu] {
            let w = known_weights(activation);
            let model = ActorCritic::new(&w.arch, &w.params, DType::F32, &Device::Cpu).unwrap();
            // The values went in by name, unchanged and untransposed: `[out, in]` as in the file.
            let by_name = model.varmap().data().lock().unwrap();
            for ((name, _), p) in w.arch.param_specs().iter().zip(&w.params) {
                let got = by_name[name.as_str()]
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap();
                assert_eq!(&got, p, "{name}");
            }
            drop(by_name);

            let policy = Policy::from_weights(&w).unwrap();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
            let n = 9;
            let raw: Vec<f32> = (0..n * 3).map(|i| (i as f32 * 0.61).cos() * 2.5).collect();
            let obs_t = |b: &ActBatch| Tensor::from_slice(&b.obs_norm, (n, 3), &Device::Cpu);

            let mut det = ActBatch::new();
            policy
                .act(&raw, ActMode::Deterministic, &mut rng, &mut det)
                .unwrap();
            let fwd = model.forward(&obs_t(&det).unwrap()).unwrap();
            let mean = fwd.mean.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let value = fwd.value.to_vec1::<f32>().unwrap();
            assert_eq!(fwd.mean.dims(), &[n, 2]);
            for (a, m) in det.actions.iter().zip(&mean) {
                assert!((a - m).abs() < 1e-5, "{activation:?}: mean {m} vs {a}");
            }
            for (v, m) in det.values.iter().zip(&value) {
                assert!((v - m).abs() < 1e-5, "{activation:?}: value {m} vs {v}");
            }
            assert_eq!(
                fwd.log_std.to_vec1::<f32>().unwrap(),
                w.params[w.arch.log_std_index()]
            );

            let mut sto = ActBatch::new();
            policy
                .act(&raw, ActMode::Stochastic, &mut rng, &mut sto)
                .unwrap();
            let fwd = model.forward(&obs_t(&sto).unwrap()).unwrap();
            let acts = Tensor::from_slice(&sto.actions, (n, 2), &Device::Cpu).unwrap();
            let lp = gaussian_log_prob(&acts, &fwd.mean, &fwd.log_std)
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            for (want, got) in sto.logprobs.iter().zip(&lp) {
                assert!((want - got).abs() < 1e-4, "{activation:?}: {got} vs {want}");
            }
            // Non-trivial outputs: the test would not pass with all-zero networks.
            assert!(mean.iter().any(|m| m.abs() > 0.05) && value.iter().any(|v| v.abs() > 0.05));
        }
    }

    fn t(v: &[f64]) -> Tensor {
        Tensor::new(v, &Device::Cpu).unwrap()
    }
    fn scalar(x: &Tensor) -> f64 {
        x.to_scalar::<f64>().unwrap()
    }
    const COEFS: LossCoefs = LossCoefs {
        clip_coef: 0.2,
        clip_vloss: true,
        ent_coef: 0.01,
        vf_coef: 0.5,
        norm_adv: false,
    };

    #[test]
    fn losses_match_hand_computed_values_on_four_samples() {
        // ratios e^{0.1}=1.105 (inside), e^{0.5}=1.649 (clipped above), e^{-0.5}=0.607 (clipped below), 1.
        let new_lp = t(&[0.1, 0.5, -0.5, 0.0]);
        let old_lp = t(&[0.0, 0.0, 0.0, 0.0]);
        let adv = t(&[1.0, 2.0, 1.0, -1.0]);
        let new_v = t(&[1.0, 0.0, 2.0, 0.5]);
        let old_v = t(&[0.9, 0.5, 1.0, 0.5]);
        let ret = t(&[1.5, 0.0, 3.0, -1.0]);
        let log_std = t(&[-1.0, 0.5]);
        let ent = gaussian_entropy(&log_std).unwrap();
        let x = LossInputs {
            new_logprob: &new_lp,
            old_logprob: &old_lp,
            advantages: &adv,
            new_value: &new_v,
            old_value: &old_v,
            returns: &ret,
            entropy: &ent,
        };
        let l = ppo_loss(&COEFS, &x).unwrap();

        let r = [0.1f64.exp(), 0.5f64.exp(), (-0.5f64).exp(), 1.0];
        let a = [1.0, 2.0, 1.0, -1.0];
        let pg: f64 = (0..4)
            .map(|i| f64::max(-a[i] * r[i], -a[i] * r[i].clamp(0.8, 1.2)))
            .sum::<f64>()
            / 4.0;
        // By hand: max(-1.105, -1.105) = -1.105; max(-3.297, -2.4) = -2.4; max(-0.607, -0.8) = -0.607; max(1, 1) = 1.
        assert!((pg - (-0.1f64.exp() - 2.4 - (-0.5f64).exp() + 1.0) / 4.0).abs() < 1e-12);
        assert!((scalar(&l.pg_loss) - pg).abs() < 1e-9);

        // Values: unclipped (V-R)^2 = [0.25, 0, 1, 2.25]; clipped V_old + clip(V - V_old) =
        // [1.0, 0.3, 1.2, 0.5] -> (.-R)^2 = [0.25, 0.09, 3.24, 2.25]; max = [0.25, 0.09, 3.24, 2.25].
        let v = 0.5 * (0.25 + 0.09 + 3.24 + 2.25) / 4.0;
        assert!(
            (scalar(&l.v_loss) - v).abs() < 1e-9,
            "{}",
            scalar(&l.v_loss)
        );

        // Entropy of N(., diag(e^-1, e^0.5)^2): sum(0.5 + 0.5 ln 2 pi + log_std).
        let e = 2.0 * (0.5 + 0.5 * (2.0 * std::f64::consts::PI).ln()) + (-1.0 + 0.5);
        assert!((scalar(&ent) - e).abs() < 1e-12);
        assert!((scalar(&l.total) - (pg - 0.01 * e + 0.5 * v)).abs() < 1e-9);

        // Without value clipping: 0.5 mean of the unclipped squares.
        let l2 = ppo_loss(
            &LossCoefs {
                clip_vloss: false,
                ..COEFS
            },
            &x,
        )
        .unwrap();
        assert!((scalar(&l2.v_loss) - 0.5 * 3.5 / 4.0).abs() < 1e-9);

        // Advantage normalisation: (A - mean) / (unbiased std + 1e-8).
        let l3 = ppo_loss(
            &LossCoefs {
                norm_adv: true,
                ..COEFS
            },
            &x,
        )
        .unwrap();
        let m = 0.75;
        let sd = ((0.0625 + 1.5625 + 0.0625 + 3.0625) / 3.0f64).sqrt();
        let an: Vec<f64> = a.iter().map(|x| (x - m) / (sd + 1e-8)).collect();
        let pg3: f64 = (0..4)
            .map(|i| f64::max(-an[i] * r[i], -an[i] * r[i].clamp(0.8, 1.2)))
            .sum::<f64>()
            / 4.0;
        assert!((scalar(&l3.pg_loss) - pg3).abs() < 1e-9);
    }

    #[test]
    fn log_prob_matches_the_gaussian_density() {
        let a = Tensor::new(&[[0.3f64, 1.2], [-0.4, 0.0]], &Device::Cpu).unwrap();
        let mu = Tensor::new(&[[0.5f64, 1.0], [0.0, 0.1]], &Device::Cpu).unwrap();
        let ls = t(&[-1.0, 0.2]);
        let lp = gaussian_log_prob(&a, &mu, &ls)
            .unwrap()
            .to_vec1::<f64>()
            .unwrap();
        let dens = |x: f64, m: f64, l: f64| {
            let s = l.exp();
            (-(x - m).powi(2) / (2.0 * s * s)).exp() / (s * (2.0 * std::f64::consts::PI).sqrt())
        };
        let want0 = (dens(0.3, 0.5, -1.0) * dens(1.2, 1.0, 0.2)).ln();
        let want1 = (dens(-0.4, 0.0, -1.0) * dens(0.0, 0.1, 0.2)).ln();
        assert!((lp[0] - want0).abs() < 1e-12 && (lp[1] - want1).abs() < 1e-12);
    }

    #[test]
    fn surrogate_gradients_match_finite_differences() {
        // d(total)/d(mean, log_std, value) through log-prob, clipped surrogate, value clip and entropy.
        let dev = Device::Cpu;
        let actions = Tensor::new(&[[0.2f64], [0.9], [0.5], [0.7]], &dev).unwrap();
        let old_lp = t(&[-0.3, -1.5, 0.2, -0.8]);
        let adv = t(&[0.5, -1.0, 2.0, 0.3]);
        let old_v = t(&[0.0, 1.0, 0.5, -0.5]);
        let ret = t(&[0.4, 0.2, 1.5, -0.2]);
        let mean0 = vec![0.3, 0.6, 0.45, 0.75];
        let log_std0 = -0.7;
        let value0 = vec![0.1, 0.95, 0.9, -0.4];
        let coefs = LossCoefs {
            norm_adv: true,
            ..COEFS
        };
        let loss_of = |mean: &Tensor, ls: &Tensor, v: &Tensor| -> Tensor {
            let lp = gaussian_log_prob(&actions, mean, ls).unwrap();
            let ent = gaussian_entropy(ls).unwrap();
            ppo_loss(
                &coefs,
                &LossInputs {
                    new_logprob: &lp,
                    old_logprob: &old_lp,
                    advantages: &adv,
                    new_value: v,
                    old_value: &old_v,
                    returns: &ret,
                    entropy: &ent,
                },
            )
            .unwrap()
            .total
        };
        let mean =
            Var::from_tensor(&Tensor::from_vec(mean0.clone(), (4, 1), &dev).unwrap()).unwrap();
        let ls = Var::from_tensor(&t(&[log_std0])).unwrap();
        let v = Var::from_tensor(&t(&value0)).unwrap();
        let grads = loss_of(mean.as_tensor(), ls.as_tensor(), v.as_tensor())
            .backward()
            .unwrap();
        let g_mean = grads
            .get(&mean)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f64>()
            .unwrap();
        let g_ls = grads.get(&ls).unwrap().to_vec1::<f64>().unwrap()[0];
        let g_v = grads.get(&v).unwrap().to_vec1::<f64>().unwrap();
        let h = 1e-6;
        let eval = |m: &[f64], l: f64, vv: &[f64]| {
            scalar(&loss_of(
                &Tensor::from_vec(m.to_vec(), (4, 1), &dev).unwrap(),
                &t(&[l]),
                &t(vv),
            ))
        };
        for i in 0..4 {
            let (mut p, mut q) = (mean0.clone(), mean0.clone());
            p[i] += h;
            q[i] -= h;
            let fd = (eval(&p, log_std0, &value0) - eval(&q, log_std0, &value0)) / (2.0 * h);
            assert!(
                (fd - g_mean[i]).abs() < 1e-6,
                "mean[{i}]: fd {fd} vs {}",
                g_mean[i]
            );
            let (mut p, mut q) = (value0.clone(), value0.clone());
            p[i] += h;
            q[i] -= h;
            let fd = (eval(&mean0, log_std0, &p) - eval(&mean0, log_std0, &q)) / (2.0 * h);
            assert!(
                (fd - g_v[i]).abs() < 1e-6,
                "value[{i}]: fd {fd} vs {}",
                g_v[i]
            );
        }
        let fd =
            (eval(&mean0, log_std0 + h, &value0) - eval(&mean0, log_std0 - h, &value0)) / (2.0 * h);
        assert!((fd - g_ls).abs() < 1e-6, "log_std: fd {fd} vs {g_ls}");
        // Some samples are clipped: their surrogate gradient must be zero, which the FD agrees with.
        assert!(g_mean.iter().any(|g| g.abs() > 1e-3));
    }
}
