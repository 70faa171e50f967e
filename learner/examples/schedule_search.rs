//! How much can an AV gain on a scenario? Searches open-loop speed schedules (one desired speed per
//! control step, the same for every episode): constant blocks, then coordinate descent, and prints
//! the best mean return next to no control's. Not a test; used to read the learning test's figures.
//!
//! `cargo run -p learner --example schedule_search -- shockwave [w1 w2 w3]`
use learner::*;
fn main() {
    let name = std::env::args().nth(1).unwrap_or("shockwave".into());
    let w: Vec<f64> = std::env::args()
        .skip(2)
        .map(|x| x.parse().unwrap())
        .collect();
    let mut sc = sim::Scenario::load(&name).unwrap();
    if w.len() == 3 {
        sc = sc.with_reward_weights([w[0], w[1], w[2]]);
    }
    let steps = sc.episode_steps() as usize;
    let seeds: Vec<u64> = (0..8).map(|i| 1_000_000 + i).collect();
    let eval = |sched: &[f32]| {
        let mut k = 0usize;
        mean_return(
            &evaluate(
                &sc,
                &mut |_, a: &mut [f32]| {
                    a.fill(sched[k % steps]);
                    k += 1;
                },
                &seeds,
            )
            .unwrap(),
        )
    };
    let mut sched = vec![1.0f32; steps];
    let base = eval(&sched);
    println!("no control {base:.4}");
    let mut best = base;
    for &v in &[0.0f32, 0.1, 0.2, 0.3, 0.4, 0.5] {
        for start in (0..steps).step_by(2) {
            for len in [2usize, 4, 8, 16, 40] {
                let mut s = vec![1.0f32; steps];
                s[start..(start + len).min(steps)].fill(v);
                let r = eval(&s);
                if r > best {
                    best = r;
                    sched = s;
                }
            }
        }
    }
    println!("blocks: best {best:.4}");
    for pass in 0..2 {
        for t in 0..steps {
            for &v in &[0.0f32, 0.2, 0.3, 0.4, 0.5, 1.0] {
                let old = sched[t];
                sched[t] = v;
                let r = eval(&sched);
                if r > best + 1e-9 {
                    best = r;
                } else {
                    sched[t] = old;
                }
            }
        }
        println!("pass {pass}: best {best:.4} sched {:?}", sched);
    }
}
