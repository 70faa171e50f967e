//! Environments with a variable number of agents (`[control] observation = "agent"`): the
//! per-AV observation by hand (ring wrap, open-road edges, the gap), shapes and ids as AVs
//! arrive and leave, terminations exactly once, determinism, VecEnv = Env bit for bit with
//! auto-reset, every entry in OBS_RANGE, and the errors of bad input and bad actions.

use std::collections::{BTreeSet, HashSet};

use sim::{ActionError, Env, ObsKind, Scenario, VecEnv, episode_seed};

/// A short open ARZ road (length 1, 100 cells) with a constant demand 0.25, 20% of the
/// admitted vehicles AVs (regular), one fixed AV at 0.5, and `control` extra `[control]` keys.
fn road(control: &str) -> String {
    format!(
        r#"
name = "agents"
[road]
length = 1.0
cells = 100
boundary = "open"
[model]
kind = "arz"
order = 1
[model.noise]
amplitude = 0.01
[initial]
segments = [ {{ from = 0.0, to = 1.0, rho = 0.2 }} ]
noise = 0.01
[inflow]
points = [ {{ t = 0.0, flux = 0.25 }} ]
av_share = 0.2
av_mode = "regular"
av_alpha = 0.6
av_speed = 0.8
[[av]]
position = 0.5
alpha = 0.6
speed = 0.9
[time]
horizon = 3.0
warmup = 0.5
cfl = 0.9
[control]
interval = 0.1
{control}
[vehicles]
count = 100
"#
    )
}

const AGENT: &str = "observation = \"agent\"\nahead = 0.3\nbehind = 0.2\nbins = 4";

fn scenario(text: &str) -> Scenario {
    Scenario::from_toml_str(text, "agents.toml").unwrap_or_else(|e| panic!("{e}\n{text}"))
}

fn err(text: &str) -> String {
    match Scenario::from_toml_str(text, "bad.toml") {
        Ok(_) => panic!("accepted:\n{text}"),
        Err(e) => e.to_string(),
    }
}

/// A deterministic action for AV `id` at step `k`.
fn action(id: u64, k: usize) -> f32 {
    ((id as usize * 3 + k) % 11) as f32 / 10.0 + if k.is_multiple_of(5) { 0.3 } else { 0.0 }
}

fn in_range(xs: &[f32]) -> bool {
    xs.iter()
        .all(|x| (sim::OBS_RANGE.0..=sim::OBS_RANGE.1).contains(x))
}

/// LWR with `n` cells on [0, 1], density 0.25 on [0, 0.5) and 0.75 on [0.5, 1), fixed AVs at
/// `avs`, the agent window `window`.
fn by_hand(boundary: &str, avs: &[f64], window: &str) -> Env {
    let avs: String = avs
        .iter()
        .map(|y| format!("[[av]]\nposition = {y}\nalpha = 0.0\nspeed = 1.0\n"))
        .collect();
    let text = format!(
        r#"
name = "by-hand"
[road]
length = 1.0
cells = 8
boundary = "{boundary}"
[initial]
segments = [ {{ from = 0.0, to = 0.5, rho = 0.25 }}, {{ from = 0.5, to = 1.0, rho = 0.75 }} ]
{avs}
[time]
horizon = 1.0
cfl = 0.9
[control]
interval = 0.25
observation = "agent"
{window}
"#
    );
    Env::new(&scenario(&text))
}

#[test]
fn the_agent_row_by_hand_ring_wraps_and_open_road_reads_its_edge_cells() {
    // Ring, dx = 1/8, AVs at 0.25 and 0.5; windows of 4 bins of one cell each.
    let env = by_hand("ring", &[0.25, 0.5], "ahead = 0.5\nbehind = 0.5\nbins = 4");
    assert_eq!(env.agent_obs_dim(), 2 * 4 * 2 + 3);
    let a = env.agents();
    assert_eq!(
        (a.len(), a.ids(), a.envs()),
        (2, &[0u64, 1][..], &[0u32, 0][..])
    );
    let r = a.row(0);
    // Ahead of 0.25: cells 2, 3, 4, 5 (rho / rho_max, then v = 1 - rho for LWR).
    assert_eq!(&r[..8], &[0.25, 0.25, 0.75, 0.75, 0.75, 0.75, 0.25, 0.25]);
    // Behind, nearest first: cells 1, 0, then wrapping 7, 6.
    assert_eq!(&r[8..16], &[0.25, 0.25, 0.75, 0.75, 0.75, 0.75, 0.25, 0.25]);
    // Gap to the AV at 0.5: 0.25 / ahead = 0.5; position 0.25.
    assert_eq!((r[17], r[18]), (0.5, 0.25));
    // The AV at 0.5: its next AV is the first one a lap on, 0.75 away: beyond the window, 1.
    assert_eq!((a.row(1)[17], a.row(1)[18]), (1.0, 0.5));
    assert!((0.0..=1.0).contains(&r[16]));

    // Open road: ahead of the AV in the last cell, every bin reads the last cell; behind the
    // AV in cell 0, every bin reads cell 0.
    let env = by_hand(
        "open",
        &[0.0625, 0.9375],
        "ahead = 0.5\nbehind = 0.5\nbins = 4",
    );
    let a = env.agents();
    let (r0, r1) = (a.row(0), a.row(1));
    assert_eq!(
        &r0[8..16],
        &[0.25, 0.25, 0.25, 0.25, 0.75, 0.75, 0.75, 0.75]
    );
    assert_eq!(&r1[..8], &[0.75, 0.75, 0.75, 0.75, 0.25, 0.25, 0.25, 0.25]);
    // No AV ahead of the last one: gap 1.
    assert_eq!(r1[17], 1.0);
    assert_eq!(r1[18], 0.9375);

    // Bins wider than a cell average the cells they overlap; no window behind by default.
    let env = by_hand("ring", &[0.25], "ahead = 0.5\nbins = 2");
    assert_eq!(env.agent_obs_dim(), 2 * 2 + 3);
    assert_eq!(&env.agents().row(0)[..4], &[0.25, 0.75, 0.75, 0.25]);
}

/// Runs one episode of `env` from `seed` with [`action`], checking shapes, ids, terminations
/// and arrivals; returns the trace (rewards, flags and observations as bits).
fn agent_episode(env: &mut Env, seed: u64) -> Vec<u64> {
    env.reset(seed);
    let d = env.agent_obs_dim();
    let mut ended: HashSet<u64> = HashSet::new();
    let (mut arrivals, mut leaves) = (0, 0);
    let mut trace = Vec::new();
    let mut actions = Vec::new();
    let steps = env.scenario().episode_steps() as usize;
    for k in 0..steps {
        let before = env.agents();
        let ids: Vec<u64> = before.ids().to_vec();
        assert_eq!(before.obs().len(), ids.len() * d);
        assert!(in_range(before.obs()), "step {k}: {:?}", before.obs());
        assert!(
            ids.iter().all(|i| !ended.contains(i)),
            "an ended AV came back"
        );
        actions.clear();
        actions.extend(ids.iter().map(|&i| action(i, k)));
        let out = env.step_agents(&actions).unwrap();
        // One row per row of the view the step acted on, same ids and envs.
        assert_eq!(out.len(), ids.len());
        assert_eq!(out.ids(), &ids[..]);
        assert!(out.envs().iter().all(|&e| e == 0));
        assert_eq!(out.final_obs().len(), ids.len() * d);
        assert!(in_range(out.final_obs()));
        let last = k + 1 == steps;
        assert!(out.truncated().iter().all(|&t| t == last));
        let mut gone = BTreeSet::new();
        #[allow(clippy::needless_range_loop)]
        for r in 0..out.len() {
            trace.push(out.rewards()[r].to_bits() as u64);
            trace.push(out.terminated()[r] as u64);
            trace.extend(out.final_row(r).iter().map(|x| x.to_bits() as u64));
            if out.terminated()[r] {
                assert!(ended.insert(ids[r]), "AV {} terminated twice", ids[r]);
                gone.insert(ids[r]);
            }
        }
        let after: Vec<u64> = env.agents().ids().to_vec();
        leaves += gone.len();
        for i in &ids {
            assert_eq!(after.contains(i), !gone.contains(i), "AV {i}");
        }
        let new: Vec<&u64> = after.iter().filter(|i| !ids.contains(i)).collect();
        arrivals += new.len();
        // New arrivals enter behind every AV (first rows) with fresh ids.
        for (r, i) in new.iter().enumerate() {
            assert_eq!(after[r], **i);
            assert!(ids.iter().all(|j| j < i));
        }
    }
    assert!(
        arrivals > 0 && leaves > 0,
        "arrivals {arrivals}, leaves {leaves}"
    );
    // The fixed AV (id 0) drove off the exit within the episode and ended once.
    assert!(ended.contains(&0));
    trace
}

#[test]
fn agents_appear_and_leave_with_stable_ids_and_the_same_seed_repeats() {
    let sc = scenario(&road(AGENT));
    assert_eq!(sc.observation_kind(), ObsKind::Agent);
    assert_eq!(sc.agent_obs_dim(), 2 * 4 * 2 + 3);
    let mut env = Env::new(&sc);
    let a = agent_episode(&mut env, 7);
    let b = agent_episode(&mut env, 7);
    assert_eq!(a, b, "same seed, different agent episode");
    assert_ne!(a, agent_episode(&mut env, 8), "the seed should matter");
    // After the time limit the env refuses to step until reset.
    let n = env.agents().len();
    assert_eq!(
        env.step_agents(&vec![0.5; n]).unwrap_err(),
        ActionError::EpisodeOver
    );
}

#[test]
fn vec_env_equals_env_bit_for_bit_across_auto_resets() {
    vec_env_equals_env(&scenario(&road(AGENT)));
    vec_env_equals_env(&scenario(&road(&format!("{AGENT}\nreward = \"local\""))));
}

fn vec_env_equals_env(sc: &Scenario) {
    let sc = sc.clone();
    let (n, seed) = (3, 11);
    let mut v = VecEnv::new(&sc, n, seed);
    assert!(v.agent_capacity() >= n * (1 + sc.max_avs()));
    let mut envs: Vec<Env> = (0..n)
        .map(|e| {
            let mut env = Env::new(&sc);
            env.reset(episode_seed(seed, e, 0));
            env
        })
        .collect();
    let steps = sc.episode_steps() as usize;
    for k in 0..steps + 3 {
        let view = v.agents();
        // The view is the envs' views, in env order.
        let mut at = 0;
        for (e, env) in envs.iter().enumerate() {
            let a = env.agents();
            assert_eq!(&view.ids()[at..at + a.len()], a.ids(), "step {k} env {e}");
            assert!(
                view.envs()[at..at + a.len()]
                    .iter()
                    .all(|&x| x as usize == e)
            );
            let d = a.obs_dim();
            assert_eq!(&view.obs()[at * d..(at + a.len()) * d], a.obs());
            at += a.len();
        }
        assert_eq!(at, view.len());
        let actions: Vec<f32> = view.ids().iter().map(|&i| action(i, k)).collect();
        let out = v.step_agents(&actions).unwrap().clone();
        let mut at = 0;
        for (e, env) in envs.iter_mut().enumerate() {
            let acts: Vec<f32> = env.agents().ids().iter().map(|&i| action(i, k)).collect();
            let o = env.step_agents(&acts).unwrap();
            let r = at..at + o.len();
            assert_eq!(&out.ids()[r.clone()], o.ids());
            let bits = |x: &[f32]| x.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&out.rewards()[r.clone()]), bits(o.rewards()));
            assert_eq!(&out.terminated()[r.clone()], o.terminated());
            assert_eq!(&out.truncated()[r.clone()], o.truncated());
            let d = o.obs_dim();
            assert_eq!(
                bits(&out.final_obs()[r.start * d..r.end * d]),
                bits(o.final_obs())
            );
            at = r.end;
            if k + 1 == steps {
                // The VecEnv auto-reset this env: its next episode.
                assert!(o.truncated().iter().all(|&t| t));
                env.reset(episode_seed(seed, e, 1));
            }
        }
        assert_eq!(at, out.len());
        if k + 1 == steps {
            assert_eq!(v.finished().len(), n);
        }
    }
}

#[test]
fn action_errors_and_the_road_observation() {
    let sc = scenario(&road(AGENT));
    let mut v = VecEnv::new(&sc, 2, 0);
    let n = v.agents().len();
    assert!(n > 0);
    let e = v.step_agents(&vec![0.5; n + 1]).unwrap_err();
    assert_eq!(
        e,
        ActionError::WrongAgentCount {
            expected: n,
            got: n + 1
        }
    );
    assert!(
        e.to_string()
            .contains(&format!("expected {n} agent actions")),
        "{e}"
    );
    assert!(e.to_string().contains(&format!("got {}", n + 1)), "{e}");
    let mut bad = vec![0.5; n];
    bad[n - 1] = f32::NAN;
    let id = v.agents().ids()[n - 1];
    let env = v.agents().envs()[n - 1] as usize;
    assert!(matches!(
        v.step_agents(&bad).unwrap_err(),
        ActionError::NotFinite { env: e, av, .. } if e == env && av == id as usize
    ));
    // Nothing moved: the view is unchanged and a good step goes through.
    assert_eq!(v.agents().len(), n);
    assert_eq!(v.episode_steps_taken(0), 0);
    v.step_agents(&vec![0.5; n]).unwrap();
    // `step` still works in agent mode: the road observation, the fixed AVs' actions.
    assert_eq!(v.obs_dim(), sc.sensors() + 2);
    v.step(&[0.5, 0.5]).unwrap();
    assert!(in_range(v.obs()));

    // The road observation has no agents and refuses step_agents.
    let road_sc = scenario(&road(""));
    assert_eq!(road_sc.observation_kind(), ObsKind::Road);
    assert_eq!(road_sc.agent_obs_dim(), 0);
    let mut env = Env::new(&road_sc);
    assert!(env.agents().is_empty());
    let e = env.step_agents(&[]).unwrap_err();
    assert_eq!(e, ActionError::NotAgentMode);
    assert!(e.to_string().contains("control.observation"), "{e}");
    // And its observation is today's, whatever the agent keys' defaults.
    let explicit = scenario(&road("observation = \"road\""));
    let (a, b) = (Env::new(&explicit), Env::new(&road_sc));
    assert_eq!((a.obs_dim(), a.obs()), (b.obs_dim(), b.obs()));
}

#[test]
fn bad_agent_keys_name_the_field_and_value() {
    let e = err(&road("observation = \"agent\"\nahead = 25"));
    assert!(
        e.contains("`control.ahead` = 25: expected a window length in (0, 1]"),
        "{e}"
    );
    let e = err(&road("observation = \"agent\"\nbehind = 1.5"));
    assert!(e.contains("`control.behind` = 1.5: expected"), "{e}");
    let e = err(&road("observation = \"agent\"\nbehind = -0.1"));
    assert!(e.contains("`control.behind` = -0.1"), "{e}");
    let e = err(&road("observation = \"agent\"\nahead = 0"));
    assert!(e.contains("`control.ahead` = 0"), "{e}");
    let e = err(&road("observation = \"agent\"\nbins = 0"));
    assert!(
        e.contains("`control.bins` = 0: expected an integer in [1, 10000]"),
        "{e}"
    );
    let e = err(&road(
        "observation = \"agent\"\nreward = \"local\"\nfuel_weight = 0.1",
    ));
    assert!(e.contains("`control.reward` = \"local\""), "{e}");
    assert!(e.contains("fuel_weight"), "{e}");
    // Agent keys without the agent observation.
    let e = err(&road("ahead = 0.5"));
    assert!(e.contains("`control.ahead` = 0.5"), "{e}");
    assert!(e.contains("set control.observation = \"agent\""), "{e}");
    let e = err(&road("bins = 3"));
    assert!(e.contains("`control.bins` = 3"), "{e}");
    // An unknown observation names the key and the allowed values.
    let e = err(&road("observation = \"lane\""));
    assert!(e.contains("observation") && e.contains("agent"), "{e}");
    // The default window is 1.0, or the road's length if shorter; reward global is accepted.
    let s = scenario(&road("observation = \"agent\"\nreward = \"global\""));
    assert_eq!(s.agent_window(), Some((1.0, 0.0, 10)));
    assert_eq!(s.agent_obs_dim(), 23);
    let short = road("observation = \"agent\"")
        .replace("length = 1.0", "length = 0.5")
        .replace("to = 1.0", "to = 0.5")
        .replace("position = 0.5", "position = 0.25");
    assert_eq!(scenario(&short).agent_window(), Some((0.5, 0.0, 10)));
}

/// `highway-waves-agents` is `highway-waves` with the agent keys: after the warm-up the AVs are
/// spread along the road and every one is an agent.
#[test]
fn the_highway_waves_agents_builtin() {
    let sc = Scenario::load("highway-waves-agents").unwrap();
    let base = Scenario::load("highway-waves").unwrap();
    let description = |t: &str| {
        t.lines()
            .find(|l| l.starts_with("description"))
            .unwrap()
            .to_string()
    };
    let text = sc.to_toml_string();
    let want = base
        .to_toml_string()
        .replace(
            "name = \"highway-waves\"",
            "name = \"highway-waves-agents\"",
        )
        .replace(&description(&base.to_toml_string()), &description(&text))
        .replace(
            "deviation = \"std\"\n",
            "deviation = \"std\"\nobservation = \"agent\"\nahead = 1.0\nbehind = 0.5\nbins = 10\n\
             reward = \"global\"\n",
        );
    assert!(want.contains("bins = 10"), "{want}");
    let want = Scenario::from_toml_str(&want, "want").unwrap();
    assert_eq!(want.to_toml_string(), text);
    assert_eq!(sc.agent_window(), Some((1.0, 0.5, 10)));
    assert_eq!((sc.agent_obs_dim(), sc.av_share()), (43, 0.05));
    assert_eq!((sc.obs_dim(), sc.act_dim()), (base.obs_dim(), 0));
    let mut env = Env::new(&sc);
    for k in 0..3 {
        let a = env.agents();
        assert!(a.len() >= 5, "{} agents after the warm-up", a.len());
        assert!(in_range(a.obs()));
        // Positions increase along the rows (road order).
        let pos: Vec<f32> = (0..a.len()).map(|r| a.row(r)[42]).collect();
        assert!(pos.windows(2).all(|w| w[0] <= w[1]), "{pos:?}");
        let acts = vec![0.1 * k as f32 + 0.7; a.len()];
        let out = env.step_agents(&acts).unwrap();
        assert!(
            out.rewards().windows(2).all(|w| w[0] == w[1]),
            "global reward"
        );
    }
}

/// The local reward recomputed from the state after a step (docs/scenarios.md, "Agents"):
/// r = w1 min_J f + w2 ego - w3 Dev_J - w_delay Delay_J over the cells J of [y - behind,
/// y + ahead] clipped to the open road.
fn local_by_hand(env: &Env, y: f64, ego: f64, w: [f64; 3], tv: bool, w_delay: f64) -> f64 {
    let sc = env.scenario();
    let (ahead, behind, _) = sc.agent_window().unwrap();
    let n = sc.cells() as i64;
    let dx = sc.length() / sc.cells() as f64;
    let j0 = (((y - behind) / dx).floor() as i64).clamp(0, n - 1);
    let j1 = ((((y + ahead) / dx).ceil() as i64) - 1).clamp(j0, n - 1);
    let (rho, v) = (env.density(), env.speeds());
    let cells: Vec<(f64, f64)> = (j0..=j1)
        .map(|j| (rho[j as usize], v[j as usize]))
        .collect();
    let phi = cells
        .iter()
        .map(|(r, v)| r * v)
        .fold(f64::INFINITY, f64::min);
    let dev = if tv {
        cells
            .windows(2)
            .map(|p| (p[1].1 - p[0].1).abs())
            .sum::<f64>()
    } else {
        let m: f64 = cells.iter().map(|(r, _)| r).sum();
        let mean = cells.iter().map(|(r, v)| r * v).sum::<f64>() / m;
        (cells.iter().map(|(r, v)| r * v * v).sum::<f64>() / m - mean * mean)
            .max(0.0)
            .sqrt()
    };
    let delay = cells.iter().map(|(r, v)| r * (1.0 - v)).sum::<f64>() / cells.len() as f64;
    w[0] * phi + w[1] * ego - w[2] * dev - w_delay * delay
}

#[test]
fn local_rewards_are_the_road_terms_over_each_agents_window() {
    for (extra, tv, w_delay) in [
        ("", false, 0.0),
        ("deviation = \"tv\"\ndelay_weight = 0.5", true, 0.5),
    ] {
        let text = road(&format!("{AGENT}\nreward = \"local\""))
            .replace("interval = 0.1\n", &format!("interval = 0.1\n{extra}\n"));
        let sc = scenario(&text);
        assert_eq!(sc.agent_reward(), sim::AgentReward::Local);
        let w = sc.reward_weights();
        let (lo, hi) = sc.reward_range();
        let mut env = Env::new(&sc);
        let mut checked = 0;
        for k in 0..10 {
            let acts: Vec<f32> = env.agents().ids().iter().map(|&i| action(i, k)).collect();
            let out = env.step_agents(&acts).unwrap().clone();
            let mut distinct = std::collections::BTreeSet::new();
            for r in 0..out.len() {
                let rw = out.rewards()[r];
                assert!(
                    (lo..=hi).contains(&(rw as f64)),
                    "{rw} outside [{lo}, {hi}]"
                );
                distinct.insert(rw.to_bits());
                if out.terminated()[r] {
                    continue;
                }
                let id = out.ids()[r];
                let i = env.av_ids().iter().position(|&x| x == id).unwrap();
                let (y, ego) = (env.av_positions()[i], env.av_speeds()[i]);
                let want = local_by_hand(&env, y, ego.clamp(0.0, 1.0), w, tv, w_delay);
                assert!((rw as f64 - want).abs() < 1e-6, "{rw} vs {want}");
                checked += 1;
            }
            if out.len() > 2 {
                assert!(
                    distinct.len() > 1,
                    "local rewards should differ between agents"
                );
            }
        }
        assert!(checked > 10);
    }
}

/// On a ring the fixed AVs are agents for the whole episode: the same rows every step, none
/// terminated, every row truncated on the last step; `reset_with_seed` restarts the view.
#[test]
fn ring_agents_never_leave() {
    let mut env = by_hand(
        "ring",
        &[0.125, 0.25, 0.75],
        "ahead = 0.5\nbehind = 0.25\nbins = 2",
    );
    let sc = env.scenario().clone();
    let steps = sc.episode_steps() as usize;
    for k in 0..steps {
        assert_eq!(env.agents().ids(), &[0, 1, 2]);
        let out = env.step_agents(&[0.2, 0.5, 1.0]).unwrap();
        assert_eq!(out.terminated(), &[false; 3]);
        assert_eq!(out.truncated(), &[k + 1 == steps; 3]);
        assert!(in_range(out.final_obs()));
    }
    let mut v = VecEnv::new(&sc, 2, 5);
    let first: Vec<f32> = v.agents().obs().to_vec();
    v.step_agents(&[0.0; 6]).unwrap();
    assert_eq!(v.agents().envs(), &[0, 0, 0, 1, 1, 1]);
    v.reset_with_seed(5);
    assert_eq!(v.agents().obs(), &first[..]);
}

/// Many AVs close together under uniformly random commands in [0, 1] (what an untrained policy
/// or PettingZoo's `parallel_api_test` sends) keep the state in ARZ's invariant domain: an open
/// road (L = 2, 80 cells) where 20% of the admitted vehicles are AVs (alpha 0.6, up to ~30 at
/// once, several in one cell) and a ring of 80 cells with 12 fixed AVs. Until issue 24 this
/// blew up (rewards -1e34, then an overflow in the vehicle lattice): the stale cut-cell
/// relaxation list once the last AV had left, two AVs swapping by an ulp, the marker of a
/// region emptied in one step, and the flux through an AV overfilling the region ahead
/// (sim/src/avcell.rs, sim/src/arz/scheme/step.rs).
#[test]
fn random_commands_on_a_crowded_road_keep_the_state_finite() {
    let text = r#"
name = "agents-small"
[road]
length = 2.0
cells = 80
boundary = "open"
[model]
kind = "arz"
exit = "free"
[initial]
segments = [ { from = 0.0, to = 2.0, rho = 0.3 } ]
[time]
horizon = 8.0
cfl = 0.9
[control]
interval = 0.5
observation = "agent"
ahead = 0.5
behind = 0.25
bins = 4
[inflow]
points = [ { t = 0.0, flux = 0.25 } ]
av_share = 0.2
max_avs = 40
"#;
    let mut ring = String::from(
        r#"
name = "agents-ring"
[road]
length = 2.0
cells = 80
boundary = "ring"
[model]
kind = "arz"
[initial]
segments = [ { from = 0.0, to = 2.0, rho = 0.4 } ]
[time]
horizon = 8.0
cfl = 0.9
[control]
interval = 0.5
observation = "agent"
ahead = 0.5
behind = 0.25
bins = 4
"#,
    );
    for i in 0..12 {
        ring.push_str(&format!(
            "[[av]]\nposition = {}\nalpha = 0.6\nspeed = 1.0\n",
            0.1 + 0.15 * i as f64
        ));
    }
    for text in [text, ring.as_str()] {
        crowded(&scenario(text));
    }
}

/// 20 episodes of `sc` with uniformly random commands: finite and bounded rewards, densities in
/// [0, rho_max], speeds in [0, V_max].
fn crowded(sc: &sim::Scenario) {
    let mut env = Env::new(sc);
    let mut z = 1u64;
    let name = sc.name();
    for seed in 0..20 {
        env.reset(seed);
        for _ in 0..sc.episode_steps() {
            let n = env.agents().len();
            let actions: Vec<f32> = (0..n)
                .map(|_| {
                    z = sim::splitmix64(z);
                    (z >> 40) as f32 / (1u64 << 24) as f32
                })
                .collect();
            let out = env.step_agents(&actions).expect("valid actions");
            assert!(
                out.rewards().iter().all(|r| r.is_finite() && r.abs() < 1e3),
                "{name} seed {seed}: rewards {:?}",
                out.rewards()
            );
            assert!(
                env.density()
                    .iter()
                    .all(|&r| (0.0..=1.0 + 1e-9).contains(&r)),
                "{name} seed {seed}: a density outside [0, rho_max]"
            );
            assert!(
                env.speeds()
                    .iter()
                    .all(|&v| (-1e-9..=1.0 + 1e-9).contains(&v)),
                "{name} seed {seed}: a speed outside [0, V_max]"
            );
        }
    }
}
