//! Temporary (untracked): a fingerprint of every built-in's trajectories through the public API,
//! to compare the code before and after a change bit for bit.
use sim::{Env, Scenario, Simulation, VecEnv, run_episode};

struct H(u64);
impl H {
    fn f(&mut self, x: f64) {
        self.u(x.to_bits())
    }
    fn u(&mut self, x: u64) {
        for b in x.to_le_bytes() {
            self.0 ^= b as u64;
            self.0 = self.0.wrapping_mul(0x100000001b3);
        }
    }
    fn s(&mut self, s: &str) {
        for b in s.bytes() {
            self.u(b as u64)
        }
    }
}

#[test]
#[ignore]
fn fingerprint() {
    let names = [
        "shockwave",
        "ring",
        "bottleneck",
        "peak-hour",
        "incident",
        "variable-demand",
        "ring-stopgo",
        "highway-stopgo",
    ];
    let mut out = String::new();
    for name in names {
        let sc = Scenario::load(name).unwrap();
        let mut h = H(0xcbf29ce484222325);
        for seed in [0u64, 5] {
            let mut env = Env::new(&sc);
            env.reset(seed);
            h.s(&format!("{:?}", env.obs()));
            for k in 0..sc.episode_steps() {
                let a = vec![((k * 7 % 11) as f32) / 10.0; sc.act_dim()];
                let o = env.step(&a).unwrap();
                h.f(o.reward);
                h.s(&format!("{:?}{:?}", o.obs, o.metrics));
                env.density().iter().for_each(|&x| h.f(x));
                env.av_positions().iter().for_each(|&x| h.f(x));
                env.av_speeds().iter().for_each(|&x| h.f(x));
                env.vehicles().positions().iter().for_each(|&x| h.f(x));
                env.vehicles().speeds().iter().for_each(|&x| h.f(x));
                h.s(&format!("{:?}", env.vehicles().av_labels()));
            }
            h.s(&format!("{:?}", env.summary()));
        }
        let mut sim = Simulation::new(&sc, 3);
        for _ in 0..200 {
            sim.substep();
        }
        sim.density().iter().for_each(|&x| h.f(x));
        sim.av_positions().iter().for_each(|&x| h.f(x));
        sim.av_ahead().iter().for_each(|&x| h.f(x));
        let mut v = VecEnv::new(&sc, 3, 9);
        for k in 0..(sc.episode_steps() as usize + 5) {
            let a = vec![((k % 5) as f32) / 4.0; 3 * sc.act_dim()];
            v.step(&a).unwrap();
            v.obs().iter().for_each(|&x| h.u(x.to_bits() as u64));
            v.rewards().iter().for_each(|&x| h.u(x.to_bits() as u64));
            h.s(&format!("{:?}", v.finished()));
        }
        let rec = run_episode(&sc, 11, &mut |_, _| {}).unwrap();
        rec.times.iter().for_each(|&x| h.f(x));
        rec.density.iter().flatten().for_each(|&x| h.f(x));
        rec.speed.iter().flatten().for_each(|&x| h.f(x));
        rec.queue.iter().for_each(|&x| h.f(x));
        for a in &rec.avs {
            h.f(a.t);
            h.u(a.av as u64);
            h.f(a.position);
            h.f(a.speed);
        }
        rec.vehicle_positions.iter().flatten().for_each(|&x| h.f(x));
        rec.vehicle_first.iter().for_each(|&x| h.u(x as u64));
        h.s(&format!("{:?}", rec.summary));
        out.push_str(&format!("{name} {:016x}\n", h.0));
    }
    let path = std::env::var("FP_OUT").unwrap_or("/tmp/fp/out.txt".into());
    std::fs::write(&path, &out).unwrap();
    eprintln!("{out}");
}
