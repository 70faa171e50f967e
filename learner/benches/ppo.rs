//! PPO update throughput and batched inference, printed (no pass/fail).
//!
//! Shapes: batch 4 096 samples (64 envs x 64 steps), obs 52, act 1, actor and critic 64x64 tanh,
//! 10 epochs x 32 minibatches (128 samples each). The update runs in a 1-thread rayon pool
//! (`PpoConfig::threads`, the default; `--threads 2` runs each minibatch's critic half on a second
//! thread); inference is plain Rust on the calling thread. The update's figures include the CPU
//! time of all threads, which tells the update's work from the machine's load.
//! Also the recomputation of a batch's log-probabilities and values (`learner::trust::recompute`)
//! and, within it, the derivation of its observation statistics from its observations
//! (`Policy::observation_stats`), each as a fraction of the update.
//! Run: `cargo bench -p learner --bench ppo` (add `-- --threads 2` for a 2-thread pool,
//! `-- --only update|act|digest` for one part; `digest` prints what five updates compute, to
//! compare two builds bit for bit).
//! The PyTorch figure for the same shapes comes from `benches/ppo_torch.py`.

use learner::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

const OBS: usize = 52;
const ACT: usize = 1;
const ENVS: usize = 64;
const STEPS: usize = 64;

fn rollout(policy: &Policy, rng: &mut ChaCha8Rng) -> Rollout {
    let n = ENVS * STEPS;
    let raw: Vec<f32> = (0..n * OBS).map(|_| rng.random::<f32>()).collect();
    let mut out = ActBatch::new();
    policy
        .act(&raw, ActMode::Stochastic, rng, &mut out)
        .unwrap();
    let mut stats = RunningMeanStd::default();
    policy
        .observation_stats(&out.obs_scaled, &mut stats)
        .unwrap();
    Rollout {
        policy_version: policy.version(),
        n_steps: STEPS,
        n_envs: ENVS,
        obs_dim: OBS,
        act_dim: ACT,
        obs: out.obs_scaled.clone(),
        actions: out.actions.clone(),
        logprobs: out.logprobs.clone(),
        values: out.values.clone(),
        rewards: (0..n).map(|_| rng.random::<f32>() - 0.5).collect(),
        terminated: vec![false; n],
        truncated: (0..n).map(|i| i / ENVS % 40 == 39).collect(),
        truncation_values: vec![0.1; n],
        last_values: vec![0.0; ENVS],
        agent_counts: vec![],
        agent_envs: vec![],
        agent_ids: vec![],
        episodes: vec![],
        obs_stats: stats,
    }
}

/// CPU time of every thread of this process so far (Linux `/proc/self/task/*/schedstat`, ns),
/// to tell the update's work from the machine's load; `None` elsewhere.
fn cpu_ns() -> Option<u64> {
    let mut total = 0;
    for task in std::fs::read_dir("/proc/self/task").ok()? {
        let stat = std::fs::read_to_string(task.ok()?.path().join("schedstat")).ok()?;
        total += stat.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(total)
}

/// FNV-1a, 64 bits.
fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

/// `--only digest`: what the update computes, to compare two builds bit for bit: five updates
/// of a fresh learner (seed 0) on five batches of the benchmark's shapes, each collected with the
/// current policy, printing every `UpdateStats` and a hash of the weights' bytes.
fn digest(cfg: PpoConfig) {
    let threads = cfg.threads;
    let mut learner = PpoLearner::new(cfg, OBS, ACT, 0).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    println!("digest  5 updates, batch 4096, {threads} thread(s)");
    for u in 0..5 {
        let policy = Policy::from_weights(&learner.weights()).unwrap();
        let batch = rollout(&policy, &mut rng);
        let s = learner.update(std::slice::from_ref(&batch)).unwrap();
        println!("  update {u}: {s:?}");
        let h = fnv1a64(&learner.weights().to_bytes());
        println!("  update {u}: weights fnv1a64 {h:016x}");
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let threads = args
        .iter()
        .position(|a| a == "--threads")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let only = args
        .iter()
        .position(|a| a == "--only")
        .and_then(|i| args.get(i + 1))
        .cloned()
        .unwrap_or_default();
    let cfg = PpoConfig {
        threads,
        anneal_lr: false,
        ..PpoConfig::default()
    };
    if only == "digest" {
        digest(cfg);
        return;
    }
    let mut learner = PpoLearner::new(cfg, OBS, ACT, 0).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0);

    // PPO update.
    if only != "act" {
        let policy = Policy::from_weights(&learner.weights()).unwrap();
        let batch = rollout(&policy, &mut rng);
        learner.update(std::slice::from_ref(&batch)).unwrap(); // warm-up
        let reps = 5;
        let mut times = Vec::new();
        let mut cpu = Vec::new();
        for _ in 0..reps {
            let (t, c) = (Instant::now(), cpu_ns());
            let s = learner.update(std::slice::from_ref(&batch)).unwrap();
            times.push(t.elapsed().as_secs_f64());
            if let (Some(a), Some(b)) = (c, cpu_ns()) {
                cpu.push(b.saturating_sub(a) as f64 * 1e-9);
            }
            assert_eq!(s.epochs_run, 10);
        }
        times.sort_by(|a, b| a.total_cmp(b));
        cpu.sort_by(|a, b| a.total_cmp(b));
        let median = times[reps / 2];
        let n = (ENVS * STEPS) as f64;
        println!(
            "ppo_update  batch 4096, obs 52, 64x64 tanh, 10 epochs x 32 minibatches, {threads} thread(s)"
        );
        println!(
            "  median {:.1} ms/update (min {:.1}, max {:.1})",
            median * 1e3,
            times[0] * 1e3,
            times[reps - 1] * 1e3
        );
        println!(
            "  {:.0} samples/s (batch / update time), {:.0} sample-passes/s (x10 epochs)",
            n / median,
            10.0 * n / median
        );
        println!(
            "  {:.0} us per minibatch step (forward + backward + clip + Adam)",
            median / 320.0 * 1e6
        );
        if cpu.len() == reps {
            println!(
                "  CPU time (all threads) median {:.1} ms/update (min {:.1}): {:.0} samples per CPU-second",
                cpu[reps / 2] * 1e3,
                cpu[0] * 1e3,
                n / cpu[reps / 2]
            );
        }

        // What the distributed learner adds per batch before an update: re-scoring it with the
        // weights of its version (bounds, actor and critic forward, comparison, value range).
        let policy = Policy::from_weights(&learner.weights()).unwrap();
        let fresh = rollout(&policy, &mut rng);
        let mut scratch = ActBatch::new();
        let mut times = Vec::new();
        for _ in 0..(4 * reps) {
            let mut b = fresh.clone();
            let t = Instant::now();
            trust::recompute(&mut b, &policy, &mut scratch).unwrap();
            times.push(t.elapsed().as_secs_f64());
        }
        times.sort_by(|a, b| a.total_cmp(b));
        let rec = times[times.len() / 2];
        println!(
            "recompute   the same 4096 samples, logprobs + values + bounds + observation statistics (learner::trust)"
        );
        println!(
            "  median {:.2} ms = {:.1}% of the update's median",
            rec * 1e3,
            100.0 * rec / median
        );

        // Of which: the observation statistics the normaliser merges, derived from the batch's
        // normalised observations by inverting the version's normaliser (two passes over
        // 4096 x 52 entries).
        let mut stats = RunningMeanStd::default();
        let mut times = Vec::new();
        for _ in 0..(20 * reps) {
            let t = Instant::now();
            policy.observation_stats(&fresh.obs, &mut stats).unwrap();
            times.push(t.elapsed().as_secs_f64());
        }
        assert_eq!(stats.count, n);
        times.sort_by(|a, b| a.total_cmp(b));
        let st = times[times.len() / 2];
        println!(
            "obs_stats   the same 4096 x 52 observations, normaliser inverted + mean and variance (Policy::observation_stats)"
        );
        println!(
            "  median {:.3} ms = {:.3}% of the update's median",
            st * 1e3,
            100.0 * st / median
        );
    }

    // Batched inference, 64 envs.
    if only == "update" {
        return;
    }
    let policy = Policy::from_weights(&learner.weights()).unwrap();
    let obs: Vec<f32> = (0..ENVS * OBS).map(|_| rng.random::<f32>()).collect();
    let mut out = ActBatch::new();
    for _ in 0..100 {
        policy
            .act(&obs, ActMode::Stochastic, &mut rng, &mut out)
            .unwrap();
    }
    let iters = 20_000;
    let t = Instant::now();
    for _ in 0..iters {
        policy
            .act(&obs, ActMode::Stochastic, &mut rng, &mut out)
            .unwrap();
    }
    let per = t.elapsed().as_secs_f64() / iters as f64;
    println!("policy_act  64 envs, obs 52, actor + critic 64x64, stochastic");
    println!(
        "  {:.1} us per call, {:.0} env-steps/s",
        per * 1e6,
        ENVS as f64 / per
    );
}
