//! The trainable actor-critic on candle, and the PPO loss as a pure function of tensors.
//!
//! Parameters live in `Var`s in the canonical order of [`PolicyArch::param_specs`], so gradients,
//! Adam moments and the serialised weights all line up by index.

use crate::config::Activation;
use crate::weights::PolicyArch;
use candle_core::{CpuStorage, CustomOp1, DType, Device, Layout, Result, Shape, Tensor, Var};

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
    /// One `Var` per parameter, in [`PolicyArch::param_specs`] order.
    pub vars: Vec<Var>,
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

impl ActorCritic {
    /// Builds `Var`s holding `params` (same order and element counts as the specs) in `dtype`.
    pub fn new(
        arch: &PolicyArch,
        params: &[Vec<f32>],
        dtype: DType,
        device: &Device,
    ) -> Result<ActorCritic> {
        let vars = arch
            .param_specs()
            .iter()
            .zip(params)
            .map(|((_, shape), data)| {
                Var::from_tensor(
                    &Tensor::from_slice(data, shape.as_slice(), device)?.to_dtype(dtype)?,
                )
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(ActorCritic {
            arch: arch.clone(),
            vars,
        })
    }

    /// Overwrites every parameter from host buffers.
    pub fn set(&self, params: &[Vec<f32>]) -> Result<()> {
        for (var, data) in self.vars.iter().zip(params) {
            let t = Tensor::from_slice(data, var.shape(), var.device())?.to_dtype(var.dtype())?;
            var.set(&t)?;
        }
        Ok(())
    }

    fn mlp(&self, x: &Tensor, first_var: usize, n_layers: usize) -> Result<Tensor> {
        let mut h = x.clone();
        for l in 0..n_layers {
            let w = self.vars[first_var + 2 * l].as_tensor();
            let b = self.vars[first_var + 2 * l + 1].as_tensor();
            h = h.matmul(&w.t()?)?.broadcast_add(b)?;
            if l + 1 < n_layers {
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
        let n_actor = self.arch.actor_hidden.len() + 1;
        let mean = self.mlp(obs, 0, n_actor)?;
        let ls = self.arch.log_std_index();
        let value = self
            .mlp(obs, ls + 1, self.arch.critic_hidden.len() + 1)?
            .squeeze(1)?;
        Ok(Forward {
            mean,
            log_std: self.vars[ls].as_tensor().clone(),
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
