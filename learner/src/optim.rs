//! Adam with visible, saveable moments, and global gradient-norm clipping.
//!
//! candle-nn's `AdamW` keeps its moments private, so a checkpoint could not resume it exactly.
//! This one works on plain `f32` slices (one per parameter tensor, in a fixed order), which makes
//! its state trivial to save and its arithmetic easy to check against the reference formula:
//!
//! ```text
//! m <- b1 m + (1 - b1) g            v <- b2 v + (1 - b2) g^2
//! p <- p - lr * (m / (1 - b1^t)) / (sqrt(v / (1 - b2^t)) + eps)
//! ```
//!
//! exactly PyTorch's `Adam` (eps added after the square root), no weight decay. The buffers are in
//! [`crate::weights::PolicyArch::param_specs`] order, the order of
//! [`crate::model::ActorCritic::vars`], in which the update reads the gradients.

/// Adam state: step count and per-parameter first and second moments.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Added to the denominator after the square root.
    pub eps: f64,
    /// Steps taken so far (t in the bias corrections).
    pub step: u64,
    /// First moments, one buffer per parameter, same shapes.
    pub m: Vec<Vec<f32>>,
    /// Second moments, one buffer per parameter, same shapes.
    pub v: Vec<Vec<f32>>,
}

impl Adam {
    /// Zero moments for parameters of the given element counts.
    pub fn new(sizes: &[usize], beta1: f64, beta2: f64, eps: f64) -> Adam {
        Adam {
            beta1,
            beta2,
            eps,
            step: 0,
            m: sizes.iter().map(|&n| vec![0.0; n]).collect(),
            v: sizes.iter().map(|&n| vec![0.0; n]).collect(),
        }
    }

    /// One Adam step over every parameter with learning rate `lr`.
    pub fn step(&mut self, params: &mut [Vec<f32>], grads: &[Vec<f32>], lr: f64) {
        let s = self.begin_step(lr, None);
        s.apply(params, grads, &mut self.m, &mut self.v);
    }

    /// Counts one step and returns what applying it needs, so that it can be applied to disjoint
    /// parts of the parameters (with their gradients and moments) separately, on different
    /// threads: [`AdamStep::apply`] on every part is [`Adam::step`]. `clip` is a gradient scale
    /// ([`clip_scale`]) applied first, as [`clip_grad_norm`] would have.
    pub fn begin_step(&mut self, lr: f64, clip: Option<f32>) -> AdamStep {
        self.step += 1;
        AdamStep::new((self.beta1, self.beta2, self.eps), self.step, lr, clip)
    }
}

/// One Adam step's constants (from [`Adam::begin_step`]).
#[derive(Clone, Copy, Debug)]
pub struct AdamStep {
    b1: f32,
    b2: f32,
    step_size: f32,
    sqrt_bc2: f32,
    eps: f32,
    clip: Option<f32>,
}

impl AdamStep {
    /// The constants of step `t` (counted from 1) with decays and eps `(beta1, beta2, eps)`.
    pub(crate) fn new(
        (beta1, beta2, eps): (f64, f64, f64),
        t: u64,
        lr: f64,
        clip: Option<f32>,
    ) -> Self {
        let t = t as i32;
        let bc1 = 1.0 - beta1.powi(t);
        let bc2 = 1.0 - beta2.powi(t);
        AdamStep {
            b1: beta1 as f32,
            b2: beta2 as f32,
            // PyTorch's arrangement: step = lr / bc1, denom = sqrt(v) / sqrt(bc2) + eps.
            step_size: (lr / bc1) as f32,
            sqrt_bc2: bc2.sqrt() as f32,
            eps: eps as f32,
            clip,
        }
    }

    /// Applies the step to `params` with their `grads` and moments `m`, `v` (the same parts of
    /// [`Adam::m`] and [`Adam::v`]), each gradient scaled by the clip, if any, first.
    pub fn apply(
        &self,
        params: &mut [Vec<f32>],
        grads: &[Vec<f32>],
        m: &mut [Vec<f32>],
        v: &mut [Vec<f32>],
    ) {
        let AdamStep {
            b1,
            b2,
            step_size,
            sqrt_bc2,
            eps,
            clip,
        } = *self;
        for (((p, g), m), v) in params.iter_mut().zip(grads).zip(m).zip(v) {
            // Zipped slices, not indices: without bounds checks the loop runs on SIMD lanes
            // (the same f32 operations per element, so the same bits).
            let n = p.len();
            let (g, m, v) = (&g[..n], &mut m[..n], &mut v[..n]);
            // x * 1 is x exactly: without clipping the gradients are used as they are.
            let c = clip.unwrap_or(1.0);
            for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
                let g = g * c;
                *m = b1 * *m + (1.0 - b1) * g;
                *v = b2 * *v + (1.0 - b2) * g * g;
                *p -= step_size * *m / (v.sqrt() / sqrt_bc2 + eps);
            }
        }
    }
}

/// L2 norm of all gradients taken together.
pub fn global_grad_norm(grads: &[Vec<f32>]) -> f64 {
    grads
        .iter()
        .flat_map(|g| g.iter())
        .map(|&x| (x as f64) * (x as f64))
        .sum::<f64>()
        .sqrt()
}

/// The scale `max_norm / (norm + 1e-6)` that clipping applies to every gradient, when the global
/// `norm` exceeds `max_norm` (`torch.nn.utils.clip_grad_norm_`), as an f32.
pub fn clip_scale(norm: f64, max_norm: f64) -> Option<f32> {
    let coef = max_norm / (norm + 1e-6);
    (coef < 1.0).then_some(coef as f32)
}

/// Scales all gradients by [`clip_scale`]. Returns the norm before clipping.
pub fn clip_grad_norm(grads: &mut [Vec<f32>], max_norm: f64) -> f64 {
    let norm = global_grad_norm(grads);
    if let Some(c) = clip_scale(norm, max_norm) {
        grads
            .iter_mut()
            .flat_map(|g| g.iter_mut())
            .for_each(|x| *x *= c);
    }
    norm
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_adam_step_equals_the_reference_formula() {
        let mut params = vec![vec![1.0f32, -2.0, 0.5], vec![3.0]];
        let p0 = params.clone();
        let grads = vec![vec![0.1f32, -0.4, 2.0], vec![-1e-3]];
        let mut adam = Adam::new(&[3, 1], 0.9, 0.999, 1e-5);
        let lr = 3e-4;
        adam.step(&mut params, &grads, lr);
        for (k, (p, g)) in params.iter().zip(&grads).enumerate() {
            for i in 0..p.len() {
                let g = g[i] as f64;
                let m = 0.1 * g;
                let v = 0.001 * g * g;
                let mhat = m / (1.0 - 0.9);
                let vhat = v / (1.0 - 0.999);
                let want = p0[k][i] as f64 - lr * mhat / (vhat.sqrt() + 1e-5);
                assert!((p[i] as f64 - want).abs() < 1e-7, "{} vs {want}", p[i]);
            }
        }
        // Second step: moments carry over and t = 2 in the bias corrections.
        let p1 = params.clone();
        adam.step(&mut params, &grads, lr);
        let g = grads[0][0] as f64;
        let m = 0.9 * (0.1 * g) + 0.1 * g;
        let v = 0.999 * (0.001 * g * g) + 0.001 * g * g;
        let want = p1[0][0] as f64
            - lr * (m / (1.0 - 0.81)) / ((v / (1.0 - 0.999f64.powi(2))).sqrt() + 1e-5);
        assert!((params[0][0] as f64 - want).abs() < 1e-7);
        assert_eq!(adam.step, 2);
    }

    #[test]
    fn grad_clipping_scales_to_the_set_norm() {
        let mut grads = vec![vec![3.0f32, 0.0], vec![4.0]];
        let before = clip_grad_norm(&mut grads, 0.5);
        assert!((before - 5.0).abs() < 1e-9);
        assert!((global_grad_norm(&grads) - 0.5).abs() < 1e-6);
        // Direction is kept.
        assert!((grads[0][0] / grads[1][0] - 0.75).abs() < 1e-6);
        // Below the threshold nothing changes.
        let mut small = vec![vec![0.1f32, 0.2]];
        clip_grad_norm(&mut small, 0.5);
        assert_eq!(small, vec![vec![0.1f32, 0.2]]);
    }
}
