//! The two halves of a minibatch step ([`crate::step`]) in sequence on one thread, or the
//! critic's on a partner thread beside the actor's.

use crate::model::LossCoefs;
use crate::optim::AdamStep;
use crate::step::{Minibatch, Part, StepOut};
use crate::weights::PolicyArch;
use candle_core::Result;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

/// How a minibatch's two halves run: both on the calling thread, or the critic's on a partner
/// thread of the pool that waits for each minibatch by spinning (a rayon join per minibatch
/// mostly found the pool's other thread asleep: woken, it came too late to take the critic's
/// half, most of all on a loaded machine). The arithmetic is the same either way.
pub(crate) enum Runner<'p, 'a> {
    /// Both halves in sequence on this thread.
    Inline(&'p mut Part<'a>),
    /// The critic's half on the partner thread.
    Partner(&'p Partner<'a>),
}

/// Runs `f` with a [`Runner`] over the critic's part `critic`: with a partner thread when `two`
/// (which needs a pool of at least two threads: the partner is the other half of a
/// `rayon::join`), inline otherwise.
pub(crate) fn with_runner<'a, R: Send>(
    two: bool,
    arch: &PolicyArch,
    coefs: &LossCoefs,
    mut critic: Part<'a>,
    f: impl FnOnce(&mut Runner<'_, 'a>) -> R + Send,
) -> R {
    if !two {
        return f(&mut Runner::Inline(&mut critic));
    }
    let partner = Partner {
        critic: Mutex::new(critic),
        jobs: Slot::new(),
        results: Slot::new(),
        closed: AtomicBool::new(false),
    };
    let (r, ()) = rayon::join(
        || {
            let _closed = CloseOnDrop(&partner.closed);
            let r = f(&mut Runner::Partner(&partner));
            partner.jobs.put(None);
            r
        },
        || {
            let _closed = CloseOnDrop(&partner.closed);
            partner.serve(arch, coefs);
        },
    );
    r
}

impl<'a> Runner<'_, 'a> {
    /// One minibatch: first the previous minibatch's Adam step, if `pending`, then forward, loss
    /// and backward, which leave the gradient of the total loss with respect to every parameter
    /// in the parts' buffers.
    pub fn step(
        &mut self,
        arch: &PolicyArch,
        coefs: &LossCoefs,
        mb: &Arc<Minibatch>,
        actor: &mut Part<'_>,
        pending: Option<&AdamStep>,
    ) -> Result<StepOut> {
        let (out, v_loss) = match self {
            Runner::Inline(critic) => {
                let out = actor.actor_half(arch, coefs, mb, pending)?;
                (out, critic.critic_half(arch, coefs, mb, pending)?)
            }
            Runner::Partner(p) => {
                p.jobs.put(Some((Arc::clone(mb), pending.copied())));
                let out = actor.actor_half(arch, coefs, mb, pending);
                let v_loss = p.results.take(&p.closed);
                let v_loss = v_loss.unwrap_or_else(|| {
                    candle_core::bail!("the critic's thread of the update stopped")
                });
                (out?, v_loss?)
            }
        };
        // total = (pg_loss - entropy * ent_coef) + v_loss * vf_coef, each `* f64` an affine op.
        let e = out.entropy * coefs.ent_coef as f32 + 0.0;
        let v = v_loss * coefs.vf_coef as f32 + 0.0;
        let total = (out.pg_loss - e) + v;
        Ok(StepOut {
            actor: out,
            v_loss,
            total,
        })
    }

    /// The global L2 norm of the gradients, [`crate::optim::global_grad_norm`] over the actor's
    /// then the critic's buffers (one sum, in that order).
    pub fn grad_norm(&mut self, actor: &Part<'_>) -> f64 {
        let mut sum = 0.0f64;
        let mut add = |grads: &[Vec<f32>]| {
            for &x in grads.iter().flatten() {
                sum += (x as f64) * (x as f64);
            }
        };
        add(actor.grads);
        match self {
            Runner::Inline(critic) => add(critic.grads),
            Runner::Partner(p) => add(lock(&p.critic).grads),
        }
        sum.sqrt()
    }

    /// Applies the last Adam step to both parts.
    pub fn finish(&mut self, actor: &mut Part<'_>, pending: &AdamStep) {
        actor.catch_up(Some(pending));
        match self {
            Runner::Inline(critic) => critic.catch_up(Some(pending)),
            Runner::Partner(p) => lock(&p.critic).catch_up(Some(pending)),
        }
    }
}

/// The partner thread's side: the critic's part and the two mailboxes.
pub(crate) struct Partner<'a> {
    critic: Mutex<Part<'a>>,
    /// A minibatch and the Adam step to apply first, or `None`: stop.
    jobs: Slot<Option<(Arc<Minibatch>, Option<AdamStep>)>>,
    /// The value loss of the last job.
    results: Slot<Result<f32>>,
    /// Set when either side has stopped (or panicked), so that the other stops waiting.
    closed: AtomicBool,
}

impl Partner<'_> {
    fn serve(&self, arch: &PolicyArch, coefs: &LossCoefs) {
        while let Some(Some((mb, pending))) = self.jobs.take(&self.closed) {
            let r = lock(&self.critic).critic_half(arch, coefs, &mb, pending.as_ref());
            self.results.put(r);
        }
    }
}

fn lock<'m, T>(m: &'m Mutex<T>) -> std::sync::MutexGuard<'m, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Sets the flag when dropped, unwinding included.
struct CloseOnDrop<'f>(&'f AtomicBool);

impl Drop for CloseOnDrop<'_> {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Release);
    }
}

/// A one-value mailbox between two threads. The receiver spins for [`SPIN`] (the wait between
/// two minibatches is tens of microseconds on an idle machine), then parks until the sender
/// unparks it: on a loaded machine a spinning thread would take CPU time from its partner.
struct Slot<T> {
    ready: AtomicBool,
    value: Mutex<Option<T>>,
    /// The receiver, while it is parked or about to park.
    waiter: Mutex<Option<std::thread::Thread>>,
}

/// How long a receiver spins before it parks.
const SPIN: std::time::Duration = std::time::Duration::from_micros(200);

impl<T> Slot<T> {
    fn new() -> Self {
        Slot {
            ready: AtomicBool::new(false),
            value: Mutex::new(None),
            waiter: Mutex::new(None),
        }
    }

    fn put(&self, v: T) {
        *lock(&self.value) = Some(v);
        self.ready.store(true, Ordering::Release);
        if let Some(t) = lock(&self.waiter).as_ref() {
            t.unpark();
        }
    }

    /// The next value, or `None` once `closed` is set and nothing is left. (Whoever sets
    /// `closed` wakes nobody: a parked receiver sees it within the park timeout.)
    fn take(&self, closed: &AtomicBool) -> Option<T> {
        let start = std::time::Instant::now();
        let mut spins = 0u32;
        loop {
            if self.ready.swap(false, Ordering::Acquire) {
                *lock(&self.waiter) = None;
                return lock(&self.value).take();
            }
            if closed.load(Ordering::Acquire) {
                *lock(&self.waiter) = None;
                let last = self.ready.swap(false, Ordering::Acquire);
                return if last { lock(&self.value).take() } else { None };
            }
            spins = spins.wrapping_add(1);
            if spins % 64 != 0 || start.elapsed() < SPIN {
                std::hint::spin_loop();
            } else {
                // Registered before the flag is read again, so a put() after that read unparks.
                *lock(&self.waiter) = Some(std::thread::current());
                if !self.ready.load(Ordering::Acquire) {
                    std::thread::park_timeout(std::time::Duration::from_millis(1));
                }
            }
        }
    }
}
