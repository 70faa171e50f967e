//! The recomputation of `learner::trust` on real rollouts: an honest batch is reproduced to the
//! bit, and each kind of forged number is refused with the field named.

use learner::trust::{Distrust, recompute};
use learner::*;
use rand::SeedableRng;

fn setup() -> (Policy, Rollout) {
    let scenario = sim::Scenario::load("shockwave").unwrap();
    let cfg = PpoConfig {
        actor_hidden: vec![16],
        critic_hidden: vec![16],
        ..PpoConfig::default()
    };
    let mut learner = PpoLearner::new(cfg, scenario.obs_dim(), scenario.act_dim(), 3).unwrap();
    // One update, so that the normaliser is no longer the identity.
    let mut c = Collector::new(&scenario, 4, 11);
    let mut rng = rand::rngs::StdRng::seed_from_u64(4);
    let mut out = Rollout::default();
    let policy = Policy::from_weights(&learner.weights()).unwrap();
    c.collect(&policy, 64, &mut rng, &mut out).unwrap();
    learner.update(std::slice::from_ref(&out)).unwrap();
    let policy = Policy::from_bytes(&learner.weights().to_bytes()).unwrap();
    c.collect(&policy, 64, &mut rng, &mut out).unwrap();
    (policy, out)
}

#[test]
fn an_honest_rollout_is_reproduced_exactly() {
    let (policy, r) = setup();
    let mut b = r.clone();
    let got = recompute(&mut b, &policy, &mut ActBatch::new()).unwrap();
    assert_eq!(got.max_logprob_diff, 0.0);
    assert_eq!(got.max_value_diff, 0.0);
    assert!(got.max_action_z < 6.0, "{got:?}");
    assert_eq!(
        b, r,
        "recomputed numbers replace reported ones: equal for an honest batch"
    );
    // The critic's range holds every value it produced.
    let (lo, hi) = policy.value_range();
    assert!(
        r.values
            .iter()
            .chain(&r.last_values)
            .all(|&v| (lo..=hi).contains(&(v as f64)))
    );
    let (olo, ohi) = policy.obs_scaled_bounds();
    for (k, &x) in r.obs.iter().enumerate() {
        let i = k % r.obs_dim;
        assert!(
            olo[i] <= x && x <= ohi[i],
            "obs[{k}] = {x} not in [{}, {}]",
            olo[i],
            ohi[i]
        );
    }
}

#[test]
fn forged_numbers_are_refused_and_within_tolerance_replaced() {
    let (policy, r) = setup();
    let mut s = ActBatch::new();
    let reason = |f: &dyn Fn(&mut Rollout)| {
        let mut b = r.clone();
        f(&mut b);
        recompute(&mut b, &policy, &mut ActBatch::new()).err()
    };
    let inconsistent = |e: Option<Distrust>, field: &str| {
        assert!(
            matches!(&e, Some(Distrust::Inconsistent(m)) if m.contains(field)),
            "{field}: {e:?}"
        )
    };
    let out_of_range = |e: Option<Distrust>, field: &str| {
        assert!(
            matches!(&e, Some(Distrust::OutOfRange(m)) if m.contains(field)),
            "{field}: {e:?}"
        )
    };
    inconsistent(reason(&|b| b.logprobs.fill(-1000.0)), "logprobs[0]");
    inconsistent(reason(&|b| b.logprobs[7] = -100.0), "logprobs[7]");
    inconsistent(reason(&|b| b.values[3] += 1.0), "values[3]");
    out_of_range(reason(&|b| b.last_values[1] = 1e6), "last_values[1]");
    out_of_range(reason(&|b| b.actions[2] += 100.0), "actions[2]");
    out_of_range(reason(&|b| b.obs[9] = 500.0), "obs[9]");
    // Within the tolerance: accepted, and the learner's own numbers are used.
    let mut b = r.clone();
    b.logprobs[0] += 1e-4;
    b.values[0] -= 1e-4;
    let got = recompute(&mut b, &policy, &mut s).unwrap();
    assert!(got.max_logprob_diff > 0.0 && got.max_value_diff > 0.0);
    assert_eq!(b.logprobs, r.logprobs);
    assert_eq!(b.values, r.values);
}
