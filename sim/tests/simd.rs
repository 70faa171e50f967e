//! The PDE steps give the same bits under every instruction set (`sim::simd`): every built-in
//! scenario (LWR and ARZ; ARZ at both orders), a few control steps with varied commands,
//! stepped under each instruction set this CPU has and compared with the baseline x86-64 build
//! bit for bit: observations, rewards, metrics, densities, speeds, AV positions and the queue.

use sim::simd::{Isa, with_isa};
use sim::{Env, Scenario};

/// Everything an episode prefix produces, as bits.
#[derive(Debug, PartialEq, Eq)]
struct Trace {
    bits: Vec<u64>,
}

fn push(bits: &mut Vec<u64>, xs: impl IntoIterator<Item = f64>) {
    bits.extend(xs.into_iter().map(f64::to_bits));
}

fn trace(scenario: &Scenario, seed: u64, steps: usize) -> Trace {
    let mut env = Env::new(scenario);
    let mut bits = Vec::new();
    push(&mut bits, env.reset(seed).iter().map(|&o| o as f64));
    let commands = [0.3f32, 0.9, 0.55, 0.0, 1.0, 0.7];
    for k in 0..steps.min(scenario.episode_steps() as usize) {
        let a = vec![commands[k % commands.len()]; env.act_dim()];
        let out = env.step(&a).expect("valid actions");
        push(&mut bits, out.obs.iter().map(|&o| o as f64));
        push(
            &mut bits,
            [
                out.reward,
                out.metrics.min_flux,
                out.metrics.avg_speed,
                out.metrics.speed_std,
                out.metrics.cell_speed_std,
                out.metrics.spatial_speed_std,
                out.metrics.fuel,
                out.metrics.cell_fuel,
                out.metrics.throughput,
            ],
        );
        push(&mut bits, env.density().iter().copied());
        push(&mut bits, env.speeds());
        push(&mut bits, env.av_positions().iter().copied());
        push(&mut bits, env.av_speeds().iter().copied());
        push(&mut bits, [env.queue(), env.time()]);
    }
    Trace { bits }
}

fn scenarios() -> Vec<(String, Scenario)> {
    let mut out: Vec<(String, Scenario)> = Scenario::builtin_names()
        .iter()
        .map(|n| (n.to_string(), Scenario::load(n).expect("built-in")))
        .collect();
    for name in ["ring-stopgo", "highway-stopgo"] {
        let text = Scenario::load(name)
            .expect("built-in")
            .to_toml_string()
            .replace("order = 1", "order = 2");
        let sc = Scenario::from_toml_str(&text, "second-order variant").expect("valid");
        out.push((format!("{name}, order 2"), sc));
    }
    out
}

#[test]
fn every_instruction_set_gives_the_baseline_bits() {
    let isas = Isa::available();
    eprintln!("instruction sets compared: {isas:?}");
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        assert!(isas.contains(&Isa::Avx2), "AVX2 detected but not offered");
    }
    for (name, sc) in scenarios() {
        for seed in [0u64, 7] {
            let base = with_isa(Isa::Baseline, || trace(&sc, seed, 6)).expect("baseline");
            assert!(base.bits.len() > 100, "{name}: trace too short");
            for &isa in &isas[1..] {
                let t = with_isa(isa, || trace(&sc, seed, 6)).expect("available");
                if t != base {
                    let at = t
                        .bits
                        .iter()
                        .zip(&base.bits)
                        .position(|(a, b)| a != b)
                        .unwrap_or(t.bits.len().min(base.bits.len()));
                    panic!(
                        "{name}, seed {seed}: {isa} differs from baseline at value {at} of {}: {} vs {}",
                        base.bits.len(),
                        t.bits.get(at).map_or(f64::NAN, |&b| f64::from_bits(b)),
                        base.bits.get(at).map_or(f64::NAN, |&b| f64::from_bits(b)),
                    );
                }
            }
        }
    }
}
