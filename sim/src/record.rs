//! [`run_episode`]: one whole episode recorded for `learner simulate` (density.csv, av.csv), with
//! every vehicle's trajectory (the labels of [`crate::vehicles`]).

use crate::agents::Agents;
use crate::env::{ActionError, Env};
use crate::metrics::episode::EpisodeSummary;
use crate::scenario::config::Config;
use crate::scenario::validated::Scenario;
use crate::state::EnvMut;
use crate::vehicles::curve::State;
use crate::vehicles::lattice::{Lattice, Snapshot};

/// One AV sample of an [`EpisodeRecord`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct AvSample {
    /// Time.
    pub t: f64,
    /// AV index among the AVs present at `t` (upstream first).
    pub av: usize,
    /// The AV's id, unique within the episode (the `[[av]]` AVs 0..n, then the AVs that
    /// arrived with the traffic in the order they entered; see [`EpisodeRecord::av_tracks`]).
    pub id: u64,
    /// Position (wrapped into [0, L) on a ring; at most L on an open road).
    pub position: f64,
    /// Actual speed over the last PDE step, scenario units.
    pub speed: f64,
}

/// One AV of an episode: its id and when it was on the road.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct AvTrack {
    /// The AV's id ([`AvSample::id`]).
    pub id: u64,
    /// When it entered the road: 0 for the `[[av]]` AVs, the time its label crossed the
    /// entrance for an arriving one (negative: during the warm-up).
    pub entry: f64,
    /// When it passed the exit of an open road (None: still on the road at the end).
    pub exit: Option<f64>,
}

/// What one recorded episode holds, in the scenario's physical units.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EpisodeRecord {
    /// Saved times: 0, then every `time.save_every` (on the PDE time grid).
    pub times: Vec<f64>,
    /// Cell centres.
    pub cell_centers: Vec<f64>,
    /// `[saved time][cell]` densities.
    pub density: Vec<Vec<f64>>,
    /// `[saved time][cell]` speeds (the model's speed field: Greenshields for LWR, y / rho - p(rho)
    /// for ARZ, V_max on an empty cell).
    pub speed: Vec<Vec<f64>>,
    /// `[saved time]` vehicles waiting in the entrance queue (density x length units; always 0
    /// without an `[inflow]` demand).
    pub queue: Vec<f64>,
    /// Every AV present at every saved time.
    pub avs: Vec<AvSample>,
    /// Every AV that was on the road during the episode, by id: when it entered and left.
    pub av_tracks: Vec<AvTrack>,
    /// `[saved time]` the lattice index of the first entry of that time's `vehicle_positions`:
    /// entry i is vehicle label `vehicle_first[f] + i` ([`crate::Vehicles::label`]), so one
    /// index is one vehicle across the saved times (to draw every k-th vehicle, take the
    /// indices divisible by k). On a ring always 0, and vehicle 0 is the first AV.
    pub vehicle_first: Vec<i64>,
    /// `[saved time][vehicle]` position of every live vehicle label, downstream first: on a
    /// ring all `[vehicles] count` labels, *unwrapped* (a trajectory is continuous and grows;
    /// `rem_euclid(length)` puts it on the road); on an open road the labels on the road, then
    /// those waiting in the entrance queue at position 0. The label an AV replaces is at the AV.
    pub vehicle_positions: Vec<Vec<f64>>,
    /// `[saved time]` how many entries of `vehicle_positions` are on the road (the rest are
    /// queued).
    pub vehicle_on_road: Vec<usize>,
    /// The mass each vehicle label stands for (density x length units; Delta of
    /// `sim::vehicles`).
    pub vehicle_spacing: f64,
    /// The episode summary (normalized units).
    pub summary: EpisodeSummary,
    /// Road length.
    pub length: f64,
    /// Jam density.
    pub rho_max: f64,
    /// Free-flow speed.
    pub v_max: f64,
    /// True when the road has an entrance queue (an open road with an `[inflow]` demand).
    pub entrance_queue: bool,
}

/// The state one saved frame is taken from.
struct Frame<'a> {
    rho: &'a [f64],
    cap: &'a [f64],
    y: &'a [f64],
    queue: f64,
    av_y: &'a [f64],
    av_speed: &'a [f64],
    av_id: &'a [u64],
    labels: State<'a>,
}

impl<'a> Frame<'a> {
    fn of(s: &'a EnvMut<'_>) -> Frame<'a> {
        Frame {
            rho: s.rho,
            cap: s.cap,
            y: s.y,
            queue: *s.queue,
            av_y: s.av.ys(),
            av_speed: s.av.speeds(),
            av_id: s.av.ids(),
            labels: State::of(s),
        }
    }
}

/// Each AV's entry and exit, by id, as the episode runs.
#[derive(Default)]
struct Tracks(std::collections::BTreeMap<u64, AvTrack>);

impl Tracks {
    /// The AVs present in `s` and the exits of its last substep.
    fn update(&mut self, s: &EnvMut<'_>) {
        for (&id, &entry) in s.av.ids().iter().zip(s.av.entries()) {
            self.0.entry(id).or_insert(AvTrack {
                id,
                entry,
                exit: None,
            });
        }
        for e in s.av.exits() {
            let t = self.0.entry(e.id).or_insert(AvTrack {
                id: e.id,
                entry: e.entry,
                exit: None,
            });
            t.exit = Some(e.exit);
        }
    }
}

/// The episode's vehicle lattice and the scratch its snapshots use.
struct Labels {
    lattice: Lattice,
    snapshot: Snapshot,
}

fn save(cfg: &Config, t: f64, f: Frame<'_>, labels: &mut Labels, rec: &mut EpisodeRecord) {
    let Frame {
        rho,
        cap,
        y,
        queue,
        av_y,
        av_speed,
        av_id,
        labels: state,
    } = f;
    let mut positions = Vec::new();
    let (first, on_road) = labels
        .snapshot
        .take(cfg, &labels.lattice, &state, &mut positions);
    rec.vehicle_first.push(first);
    rec.vehicle_positions.push(positions);
    rec.vehicle_on_road.push(on_road);
    rec.times.push(t);
    rec.density.push(rho.to_vec());
    let mut v = vec![0.0; rho.len()];
    crate::solver::speed_field(cfg, rho, cap, y, &mut v);
    rec.speed
        .push(v.iter().map(|&s| s * cfg.fd.v_max).collect());
    rec.queue.push(queue);
    for (i, ((&y, &v), &id)) in av_y.iter().zip(av_speed).zip(av_id).enumerate() {
        let position = if cfg.ring {
            y.rem_euclid(cfg.length)
        } else {
            y.min(cfg.length)
        };
        rec.avs.push(AvSample {
            t,
            av: i,
            id,
            position,
            speed: v,
        });
    }
}

/// Runs one whole episode from `seed`. Before each control step `controller(obs, actions)` is
/// called with `actions` pre-filled with each AV's configured speed (fraction of V_max); it may
/// overwrite them. Returns the recording, or the first invalid action.
pub fn run_episode(
    scenario: &Scenario,
    seed: u64,
    controller: &mut dyn FnMut(&[f32], &mut [f32]),
) -> Result<EpisodeRecord, ActionError> {
    let defaults: Vec<f32> = scenario.av_speeds().iter().map(|&v| v as f32).collect();
    let mut actions = defaults.clone();
    let mut obs = Vec::new();
    record(scenario, seed, |env, hook| {
        obs.clear();
        obs.extend_from_slice(env.obs());
        actions.copy_from_slice(&defaults);
        controller(&obs, &mut actions);
        env.step_with(&actions, hook).map(|_| ())
    })
}

/// Runs one whole episode from `seed` of a scenario observed per AV (`[control] observation =
/// "agent"`, [`Env::step_agents`]). Before each control step `controller(agents, actions)` is
/// called with the agents present and `actions` (one per row of `agents`) pre-filled with the
/// arriving AVs' command (`[inflow] av_speed`, else 1 = V_max); it may overwrite them. Returns
/// the recording (as [`run_episode`]), or the first invalid action;
/// [`ActionError::NotAgentMode`] for a scenario with the road observation.
pub fn run_agent_episode(
    scenario: &Scenario,
    seed: u64,
    controller: &mut dyn FnMut(&Agents<'_>, &mut [f32]),
) -> Result<EpisodeRecord, ActionError> {
    if scenario.agent_obs_dim() == 0 {
        return Err(ActionError::NotAgentMode);
    }
    let default = scenario.arrival_speed().unwrap_or(1.0) as f32;
    let mut actions = Vec::with_capacity(scenario.av_capacity());
    record(scenario, seed, |env, hook| {
        let agents = env.agents();
        actions.clear();
        actions.resize(agents.len(), default);
        controller(&agents, &mut actions);
        env.step_agents_with(&actions, hook).map(|_| ())
    })
}

/// The recording loop shared by [`run_episode`] and [`run_agent_episode`]: `step(env, hook)`
/// makes one control step with `hook` called after every PDE substep.
fn record(
    scenario: &Scenario,
    seed: u64,
    mut step: impl FnMut(&mut Env, &mut dyn FnMut(&Config, &EnvMut<'_>)) -> Result<(), ActionError>,
) -> Result<EpisodeRecord, ActionError> {
    let cfg = scenario.config();
    let mut env = Env::new(scenario);
    env.reset(seed);
    let mut rec = EpisodeRecord {
        times: Vec::new(),
        cell_centers: (0..cfg.cells).map(|j| (j as f64 + 0.5) * cfg.dx).collect(),
        density: Vec::new(),
        speed: Vec::new(),
        queue: Vec::new(),
        avs: Vec::new(),
        av_tracks: Vec::new(),
        vehicle_first: Vec::new(),
        vehicle_positions: Vec::new(),
        vehicle_on_road: Vec::new(),
        vehicle_spacing: env.vehicles().spacing(),
        summary: EpisodeSummary::default(),
        length: cfg.length,
        rho_max: cfg.fd.rho_max,
        v_max: cfg.fd.v_max,
        entrance_queue: !cfg.ring && cfg.inflow.is_some(),
    };
    let mut labels = Labels {
        lattice: env.vehicles().lattice(),
        snapshot: Snapshot::new(cfg),
    };
    let mut tracks = Tracks::default();
    {
        let s = env.label_state();
        tracks.update(&s);
        save(cfg, 0.0, Frame::of(&s), &mut labels, &mut rec);
    }
    let mut next_save = cfg.save_every;
    let eps = 1e-9 * cfg.dt;
    for _ in 0..cfg.episode_steps {
        let mut hook = |cfg: &Config, s: &EnvMut<'_>| {
            tracks.update(s);
            if *s.t >= next_save - eps {
                save(cfg, *s.t, Frame::of(s), &mut labels, &mut rec);
                while next_save <= *s.t + eps {
                    next_save += cfg.save_every;
                }
            }
        };
        step(&mut env, &mut hook)?;
    }
    rec.summary = env.summary();
    rec.av_tracks = tracks.0.into_values().collect();
    Ok(rec)
}
