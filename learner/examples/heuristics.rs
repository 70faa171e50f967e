//! Scratch probe: best open-loop speed schedule on shockwave by coordinate descent (not a test).
use learner::*;
fn main() {
    let name = std::env::args().nth(1).unwrap_or("shockwave".into());
    let sc = sim::Scenario::load(&name).unwrap();
    let steps = sc.episode_steps() as usize;
    let seeds: Vec<u64> = (0..8).map(|i| 1_000_000 + i).collect();
    let eval = |sched: &[f32]| {
        let mut k = 0usize;
        mean_return(&evaluate(&sc, &mut |_, a: &mut [f32]| { a.fill(sched[k % steps]); k += 1; }, &seeds).unwrap())
    };
    let mut sched = vec![1.0f32; steps];
    let base = eval(&sched);
    println!("no control {base:.4}");
    let mut best = base;
    for pass in 0..3 {
        for t in 0..steps {
            for &v in &[0.0f32, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0] {
                let old = sched[t];
                sched[t] = v;
                let r = eval(&sched);
                if r > best + 1e-9 { best = r; } else { sched[t] = old; }
            }
        }
        println!("pass {pass}: best {best:.4} sched {:?}", sched);
    }
}
