//! The runtime configuration the solver reads: [`Config`], validated once from a scenario file
//! (`super::validate`) and used by the models, the solver, the metrics and the environments
//! without re-checking. Plain data, with the two geometric helpers every model shares
//! ([`cell_of`], [`local`]).

use super::profile::Profile;
use crate::arz::noise::NoiseSpec;
use crate::arz::params::ArzParams;
use crate::arz::scheme::Order;
use crate::lwr::flux::Greenshields;
use crate::metrics::observation::{AgentSpec, ObsFrame};
use crate::metrics::reward::RewardSpec;
use crate::metrics::units::{Physical, Units};
use crate::scenario::schema::AvMode;
use crate::vehicles::spec::VehicleSpec;

/// A value or a uniform range drawn from the reset seed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Range {
    pub lo: f64,
    pub hi: f64,
}

impl Range {
    pub fn fixed(v: f64) -> Range {
        Range { lo: v, hi: v }
    }
    /// Draws from the range; a fixed value consumes no randomness so that adding a range to one
    /// field does not change the draws of the others.
    pub fn draw(&self, rng: &mut impl rand::Rng) -> f64 {
        if self.hi > self.lo {
            rng.random_range(self.lo..self.hi)
        } else {
            self.lo
        }
    }
}

/// One initial segment, in physical units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Segment {
    pub from: f64,
    pub to: f64,
    pub rho: Range,
}

/// One AV's configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct AvConfig {
    pub position: Range,
    pub alpha: f64,
    /// sqrt(1 - alpha), for rho_check and rho_hat.
    pub root: f64,
    /// Desired speed when no policy drives the AV, physical units.
    pub speed: f64,
}

/// `[inflow] av_share` and its companions, validated: AVs that enter with the traffic
/// (`crate::arrivals`). Present only when p > 0.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Arrivals {
    /// p in (0, 1]: the share of the admitted vehicles that are AVs.
    pub share: f64,
    /// Which admitted vehicles are AVs.
    pub mode: AvMode,
    /// The arriving AVs' lane fraction alpha, in [0, 1).
    pub alpha: f64,
    /// The arriving AVs' desired speed (their constant command), physical units.
    pub speed: f64,
    /// The most arriving AVs on the road at once.
    pub max_avs: usize,
}

/// A capacity zone: cells whose centre lies in [from, to) keep a fraction `factor` of the
/// capacity (scaled rho_max) while start <= t < end.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Zone {
    pub from: f64,
    pub to: f64,
    pub factor: f64,
    pub start: f64,
    pub end: f64,
}

/// The validated configuration: everything the solver needs, checked once.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Config {
    pub name: String,
    pub fd: Greenshields,
    pub length: f64,
    pub cells: usize,
    pub dx: f64,
    pub ring: bool,
    pub segments: Vec<Segment>,
    pub shift: Range,
    pub noise: f64,
    pub avs: Vec<AvConfig>,
    /// Horizon actually simulated: `episode_steps * control_dt`.
    pub horizon: f64,
    pub cfl: f64,
    /// PDE time step; V_max dt / dx <= cfl.
    pub dt: f64,
    pub substeps: usize,
    pub control_dt: f64,
    pub episode_steps: u32,
    pub save_every: f64,
    /// PDE steps simulated at reset before the episode starts (`[time] warmup` / dt).
    pub warmup_steps: usize,
    pub sensors: usize,
    /// The frame the observation's density bins are measured in (`[control] frame`).
    pub frame: ObsFrame,
    /// `[control] observation = "agent"`: the per-AV observation's window (None: the road
    /// observation).
    pub agents: Option<AgentSpec>,
    pub weights: [f64; 3],
    /// The reward's deviation term and its optional delay / fuel terms.
    pub reward: RewardSpec,
    /// SI scales of the scenario's units (fuel model).
    pub physical: Physical,
    /// Factors from normalized step metrics to the episode summary's units.
    pub units: Units,
    pub inflow: Option<Profile>,
    pub outflow: Option<Profile>,
    pub zones: Vec<Zone>,
    /// The traffic model and its validated parameters.
    pub model: Model,
    /// The vehicle labels of the per-vehicle metrics (`[vehicles]`).
    pub vehicles: VehicleSpec,
    /// AVs that enter with the traffic (`[inflow] av_share` > 0), if any.
    pub arrivals: Option<Arrivals>,
    /// AV slots per environment: the fixed AVs (`[[av]]`) plus `max_avs` arriving ones.
    pub av_capacity: usize,
}

/// The validated traffic model of a scenario.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Model {
    /// LWR with `Config::fd` (Greenshields).
    Lwr,
    /// ARZ with relaxation.
    Arz(ArzModel),
}

/// `[model] kind = "arz"`, validated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct ArzModel {
    /// The model's parameters (beta, tau, the equilibrium diagram, CFL).
    pub params: ArzParams,
    /// Spatial order of the scheme.
    pub order: Order,
    /// The persistent forcing of the relaxation target, if any.
    pub noise: Option<NoiseSpec>,
    /// `[model] exit = "free"`: the road beyond the exit of an open road is empty (else its
    /// ghost copies the last cell).
    pub free_exit: bool,
}

/// Position `y` on the road: wrapped into [0, L) on a ring, as is on an open road.
#[inline]
pub(crate) fn local(cfg: &Config, y: f64) -> f64 {
    if cfg.ring {
        y.rem_euclid(cfg.length)
    } else {
        y
    }
}

/// The cell containing position `y` (wrapped on a ring, clamped on an open road).
#[inline]
pub(crate) fn cell_of(cfg: &Config, y: f64) -> usize {
    let k = (y / cfg.dx).floor();
    if cfg.ring {
        (k as i64).rem_euclid(cfg.cells as i64) as usize
    } else {
        k.clamp(0.0, (cfg.cells - 1) as f64) as usize
    }
}
