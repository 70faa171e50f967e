//! The baseline controllers every trained policy is compared with.
//!
//! - **No control**: every AV commands V_max (action 1.0). The AV is then a human-like vehicle
//!   that only follows traffic (its speed is min(V_max, v(rho ahead)) = v(rho ahead)), which is
//!   the paper's "No control" row.
//! - **Constant speed**: every AV commands the same fraction of V_max all episode long.
//! - **FollowerStopper idea** (Stern et al., Transp. Res. C 89, 2018, where the FollowerStopper
//!   drives the controlled car at a desired speed U at or below the equilibrium speed of the
//!   ring): every AV commands the equilibrium speed of the road's mean density,
//!   U = V_eq(mean of the sensor bins). On a ring the mean density is fixed, so this is the
//!   speed of the uniform flow that the AV tries to impose on the platoon behind it. Stateless.
//! - **PI with saturation** (Stern et al. 2018, the "PI controller with saturation"): the AV
//!   estimates the equilibrium speed by the running mean U of its own speed over the last
//!   `window` time units (the integral action), adds a saturated catch-up term when the road just
//!   ahead of it is lighter than the road's mean (the macroscopic counterpart of a large gap to
//!   the car ahead: space headway is 1 / rho), v_target = U + catch_up * clamp((rho_bar -
//!   rho_ahead) / rho_bar, 0, 1), and low-pass filters its command,
//!   v_cmd <- v_cmd + gain (v_target - v_cmd), saturated to [0, V_max]. Stern's third term,
//!   which blends towards the leader's speed when the gap is small, is built into the model: an
//!   AV never drives faster than the traffic just downstream of it (dy/dt = min(V_cmd,
//!   v(rho(y+)))). Stateful per episode.
//! - **Density rule**: a hand-written feedback law read off the observation. Each AV looks at the
//!   sensor bins of the `lookahead` fraction of the road directly downstream of it (the bins
//!   after the one it is in; on a ring they wrap around, on an open road they stop at the end) and
//!   takes the *largest* density among them. While that density is above `threshold` (a fraction
//!   of rho_max) the AV commands `slow` (a fraction of V_max); otherwise it commands V_max. The
//!   idea is the paper's mechanism in its simplest form: brake before reaching a jam, so that a
//!   low-density gap opens ahead of the traffic behind the AV, and let the jam drain into it.
//!
//! They read the observation layout of `sim` (docs/scenarios.md, "Observation"): `sensors`
//! density bins (rho / rho_max, bin k covers cells k n / b .. (k + 1) n / b, i.e. the road's k-th
//! fraction; with `[control] frame = "av"` counted from the first AV's cell, round the ring),
//! then for each AV its position / L and its speed / V_max ([`ObsLayout`]).

use sim::Scenario;

/// Default constant speed of the constant-speed baseline, as a fraction of V_max.
///
/// On the shockwave benchmark the arriving traffic drives at about 0.55-0.65 V_max and the
/// discharge at 0.5, so 0.4 constrains the AV for most of the episode without stopping it.
pub const DEFAULT_CONSTANT_SPEED: f64 = 0.4;

/// Parameters of the density rule (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RuleParams {
    /// Fraction of the road length looked at downstream of the AV, in (0, 1].
    pub lookahead: f64,
    /// Density (fraction of rho_max) above which the AV slows down, in [0, 1].
    pub threshold: f64,
    /// Speed commanded while slowing down, as a fraction of V_max, in [0, 1].
    pub slow: f64,
}

impl Default for RuleParams {
    /// 30% of the road ahead, threshold 0.8 rho_max, slow to 0.05 V_max: the best minimum flux
    /// of a small grid (lookahead 0.1-0.3, threshold 0.5-0.8, slow 0.05-0.3) on the shockwave
    /// benchmark, measured on the training runs' evaluation seeds (1 000 000..), not the held-out
    /// ones. It raises the minimum flux (~+10%) and the average speed (~+2%) and roughly doubles
    /// the speed deviation: an almost stopped AV is a sharp speed jump (see docs/results.md).
    fn default() -> Self {
        RuleParams {
            lookahead: 0.3,
            threshold: 0.8,
            slow: 0.05,
        }
    }
}

/// Parameters of the PI controller with saturation (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PiParams {
    /// Length of the running mean of the AV's own speed, in the scenario's time units (> 0).
    pub window: f64,
    /// Filter gain per control step, in (0, 1]: the command moves this fraction of the way to
    /// the target each step.
    pub gain: f64,
    /// Largest catch-up speed added to the running mean, as a fraction of V_max, in [0, 1].
    pub catch_up: f64,
    /// Fraction of the road looked at downstream of the AV for the catch-up term, in (0, 1].
    pub lookahead: f64,
}

impl Default for PiParams {
    /// A window of 2 time units (about two laps of a wave around a unit ring at the
    /// equilibrium speed ~0.6), a gain of 0.2 per control step and a catch-up of 0.05 V_max over
    /// the 10% of the road ahead.
    fn default() -> Self {
        PiParams {
            window: 2.0,
            gain: 0.2,
            catch_up: 0.05,
            lookahead: 0.1,
        }
    }
}

impl PiParams {
    /// Checks every field's range; the error names the flag.
    pub fn validate(&self) -> Result<(), BaselineError> {
        check(
            "--pi-window",
            self.window,
            self.window > 0.0,
            "a time > 0 (the scenario's time units)",
        )?;
        check(
            "--pi-gain",
            self.gain,
            self.gain > 0.0 && self.gain <= 1.0,
            "a gain in (0, 1]",
        )?;
        check(
            "--pi-catch-up",
            self.catch_up,
            (0.0..=1.0).contains(&self.catch_up),
            "a speed fraction in [0, 1]",
        )?;
        check(
            "--pi-lookahead",
            self.lookahead,
            self.lookahead > 0.0 && self.lookahead <= 1.0,
            "a fraction of the road in (0, 1]",
        )
    }
}

/// A baseline parameter out of its range.
#[derive(Debug, thiserror::Error)]
#[error("{flag} = {value}: expected {expected}")]
pub struct BaselineError {
    /// The flag or field name.
    pub flag: &'static str,
    /// The value given.
    pub value: f64,
    /// What would have been accepted.
    pub expected: &'static str,
}

/// `Ok` when `value` is finite and `ok`; else the error naming `flag`, `value` and `expected`.
fn check(
    flag: &'static str,
    value: f64,
    ok: bool,
    expected: &'static str,
) -> Result<(), BaselineError> {
    if value.is_finite() && ok {
        Ok(())
    } else {
        Err(BaselineError {
            flag,
            value,
            expected,
        })
    }
}

impl RuleParams {
    /// Checks every field's range; the error names the flag.
    pub fn validate(&self) -> Result<(), BaselineError> {
        check(
            "--rule-lookahead",
            self.lookahead,
            self.lookahead > 0.0 && self.lookahead <= 1.0,
            "a fraction of the road in (0, 1]",
        )?;
        check(
            "--rule-threshold",
            self.threshold,
            (0.0..=1.0).contains(&self.threshold),
            "a density fraction in [0, 1]",
        )?;
        check(
            "--rule-slow",
            self.slow,
            (0.0..=1.0).contains(&self.slow),
            "a speed fraction in [0, 1]",
        )
    }
}

/// Checks a constant-speed baseline's speed (a fraction of V_max).
pub fn validate_constant(speed: f64) -> Result<(), BaselineError> {
    if speed.is_finite() && (0.0..=1.0).contains(&speed) {
        Ok(())
    } else {
        Err(BaselineError {
            flag: "--constant-speed",
            value: speed,
            expected: "a speed fraction in [0, 1]",
        })
    }
}

/// A controller as `sim::run_episode` and `learner::evaluate` call it: `(obs, actions)`.
pub type Controller<'a> = Box<dyn FnMut(&[f32], &mut [f32]) + Send + 'a>;

/// One of the hand-made controllers.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Baseline {
    /// Every AV at V_max: it only follows traffic.
    NoControl,
    /// Every AV at this fraction of V_max.
    Constant(f64),
    /// The density rule.
    Rule(RuleParams),
    /// Every AV at the equilibrium speed of the road's mean density (FollowerStopper idea).
    FollowerStopper,
    /// The PI controller with saturation on the AV's own average speed.
    Pi(PiParams),
}

impl Baseline {
    /// The name used in tables and file names: `no-control`, `constant-0.4`, `rule`.
    pub fn name(&self) -> String {
        match self {
            Baseline::NoControl => "no-control".to_string(),
            Baseline::Constant(v) => format!("constant-{v}"),
            Baseline::Rule(_) => "rule".to_string(),
            Baseline::FollowerStopper => "follower-stopper".to_string(),
            Baseline::Pi(_) => "pi".to_string(),
        }
    }

    /// A one-line description for reports.
    pub fn describe(&self) -> String {
        match self {
            Baseline::NoControl => "AV commands V_max (follows traffic)".to_string(),
            Baseline::Constant(v) => format!("AV commands a constant {v} V_max"),
            Baseline::Rule(p) => format!(
                "AV commands {} V_max while the largest density in the {} L ahead exceeds {} rho_max, else V_max",
                p.slow, p.lookahead, p.threshold
            ),
            Baseline::FollowerStopper => {
                "AV commands V_eq(mean density) (FollowerStopper idea, Stern et al. 2018)"
                    .to_string()
            }
            Baseline::Pi(p) => format!(
                "AV commands a filtered running mean of its own speed over {} time units plus up to {} V_max catch-up (PI with saturation, Stern et al. 2018)",
                p.window, p.catch_up
            ),
        }
    }

    /// The controller `(obs, actions)` for `scenario` (one env: `obs` of length `obs_dim`,
    /// `actions` of length `n_avs`), as `sim::run_episode` and `learner::evaluate` call it.
    /// A stateful controller (PI) starts a new episode's memory: build one per episode.
    pub fn controller(&self, scenario: &Scenario) -> Controller<'static> {
        match *self {
            Baseline::NoControl => Box::new(|_obs: &[f32], actions: &mut [f32]| actions.fill(1.0)),
            Baseline::Constant(v) => {
                let v = v as f32;
                Box::new(move |_obs: &[f32], actions: &mut [f32]| actions.fill(v))
            }
            Baseline::Rule(p) => {
                let layout = ObsLayout::of(scenario);
                Box::new(move |obs: &[f32], actions: &mut [f32]| {
                    for (i, a) in actions.iter_mut().enumerate() {
                        let ahead = max_density_ahead(obs, &layout, i, p.lookahead);
                        *a = if ahead > p.threshold {
                            p.slow as f32
                        } else {
                            1.0
                        };
                    }
                })
            }
            Baseline::FollowerStopper => {
                let sensors = scenario.sensors();
                let sc = scenario.clone();
                Box::new(move |obs: &[f32], actions: &mut [f32]| {
                    let u = sc.equilibrium_speed(mean_density(obs, sensors)) as f32;
                    actions.fill(u.clamp(0.0, 1.0));
                })
            }
            Baseline::Pi(p) => Box::new(PiController::new(scenario, p).into_fn()),
        }
    }
}

/// Mean of the sensor bins (rho / rho_max), the road's mean density.
pub fn mean_density(obs: &[f32], sensors: usize) -> f64 {
    let bins = &obs[..sensors.min(obs.len())];
    if bins.is_empty() {
        return 0.0;
    }
    bins.iter().map(|&b| b as f64).sum::<f64>() / bins.len() as f64
}

/// The observation's layout as the baselines read it: how many density bins, whether they wrap
/// (a ring), and the frame they are measured in (`[control] frame`).
#[derive(Clone, Copy, Debug)]
pub struct ObsLayout {
    /// Density bins at the start of the observation.
    pub sensors: usize,
    /// The bins wrap round (a ring road).
    pub ring: bool,
    /// Where bin 0 starts.
    pub frame: sim::ObsFrame,
}

impl ObsLayout {
    /// The layout of `scenario`'s observation.
    pub fn of(scenario: &Scenario) -> ObsLayout {
        ObsLayout {
            sensors: scenario.sensors(),
            ring: scenario.is_ring(),
            frame: scenario.obs_frame(),
        }
    }

    /// The bin that holds AV `av` (None when the observation has no such AV). In the road frame
    /// the bin of its position; in the AV frame (rings) the bins start at the first AV, so its
    /// bin is that of its distance downstream of the first AV.
    fn own_bin(&self, obs: &[f32], av: usize) -> Option<usize> {
        let pos = *obs.get(self.sensors + 2 * av)? as f64;
        let x = match self.frame {
            sim::ObsFrame::Road => pos,
            sim::ObsFrame::Av => (pos - *obs.get(self.sensors)? as f64).rem_euclid(1.0),
        };
        Some(((x * self.sensors as f64) as usize).min(self.sensors.saturating_sub(1)))
    }

    /// The density bins in the `lookahead` fraction of the road downstream of AV `av`, nearest
    /// first (wrapping on a ring, stopping at the end of an open road); None without that AV.
    fn ahead<'a>(
        &self,
        obs: &'a [f32],
        av: usize,
        lookahead: f64,
    ) -> Option<impl Iterator<Item = f64> + 'a> {
        let own = self.own_bin(obs, av)?;
        let n_ahead = ((lookahead * self.sensors as f64).ceil() as usize).max(1);
        let (sensors, ring) = (self.sensors, self.ring);
        Some(
            (1..=n_ahead)
                .map(move |k| own + k)
                .map_while(move |bin| match ring {
                    true => Some(bin % sensors),
                    false => (bin < sensors).then_some(bin),
                })
                .map(move |bin| obs[bin] as f64),
        )
    }
}

/// Mean sensor density in the `lookahead` fraction of the road downstream of AV `av` (the
/// road's mean when no bin lies ahead).
pub fn mean_density_ahead(obs: &[f32], layout: &ObsLayout, av: usize, lookahead: f64) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for d in layout.ahead(obs, av, lookahead).into_iter().flatten() {
        sum += d;
        n += 1;
    }
    if n == 0 {
        mean_density(obs, layout.sensors)
    } else {
        sum / n as f64
    }
}

/// The PI controller with saturation of one episode (module documentation): per AV, a ring
/// buffer of its own speeds over the window and the filtered command.
struct PiController {
    p: PiParams,
    layout: ObsLayout,
    /// `[av]` each AV's memory.
    memory: Vec<PiMemory>,
}

impl PiController {
    fn new(scenario: &Scenario, p: PiParams) -> PiController {
        let window = pi_window(scenario, &p);
        PiController {
            p,
            layout: ObsLayout::of(scenario),
            memory: (0..scenario.n_avs())
                .map(|_| PiMemory::new(window))
                .collect(),
        }
    }

    fn act(&mut self, obs: &[f32], actions: &mut [f32]) {
        let sensors = self.layout.sensors;
        let rho_bar = mean_density(obs, sensors);
        for (i, (a, m)) in actions.iter_mut().zip(&mut self.memory).enumerate() {
            let Some(&own) = obs.get(sensors + 2 * i + 1) else {
                continue;
            };
            let ahead = mean_density_ahead(obs, &self.layout, i, self.p.lookahead);
            *a = m.command(&self.p, own as f64, openness(rho_bar, ahead)) as f32;
        }
    }

    fn into_fn(mut self) -> impl FnMut(&[f32], &mut [f32]) + Send + 'static {
        move |obs: &[f32], actions: &mut [f32]| self.act(obs, actions)
    }
}

/// Control steps in the PI controller's window (at least 1).
pub(crate) fn pi_window(scenario: &Scenario, p: &PiParams) -> usize {
    ((p.window / scenario.control_interval()).round() as usize).max(1)
}

/// How open the road just ahead is against the AV's surroundings, in [0, 1]: (rho_around -
/// rho_ahead) / rho_around, 1 on an empty road (the PI controller's catch-up factor).
pub(crate) fn openness(rho_around: f64, rho_ahead: f64) -> f64 {
    if rho_around > 0.0 {
        ((rho_around - rho_ahead) / rho_around).clamp(0.0, 1.0)
    } else {
        1.0
    }
}

/// One AV's memory in the PI controller with saturation (Stern et al. 2018): its speeds over
/// the window and the filtered command.
pub(crate) struct PiMemory {
    /// Its speeds (fractions of V_max), oldest overwritten first, and their running sum.
    speeds: Vec<f64>,
    sum: f64,
    /// Samples seen so far (the mean is over min(seen, window) of them).
    seen: usize,
    /// The filtered command.
    command: f64,
}

impl PiMemory {
    pub(crate) fn new(window: usize) -> PiMemory {
        PiMemory {
            speeds: vec![0.0; window.max(1)],
            sum: 0.0,
            seen: 0,
            command: 1.0,
        }
    }

    /// The next command from the AV's speed `own` and how open the road ahead is (`open`):
    /// the running mean of its speed plus up to `catch_up` times `open`, filtered with `gain`;
    /// the first command continues the AV's current speed.
    pub(crate) fn command(&mut self, p: &PiParams, own: f64, open: f64) -> f64 {
        let window = self.speeds.len();
        let slot = self.seen % window;
        self.sum += own - self.speeds[slot];
        self.speeds[slot] = own;
        self.seen += 1;
        let mean = self.sum / self.seen.min(window) as f64;
        let target = mean + p.catch_up * open;
        if self.seen == 1 {
            self.command = own;
        }
        self.command = (self.command + p.gain * (target - self.command)).clamp(0.0, 1.0);
        self.command
    }
}

/// The largest sensor density in the `lookahead` fraction of the road downstream of AV `av`
/// (0 when no bin lies ahead, e.g. at the end of an open road).
pub fn max_density_ahead(obs: &[f32], layout: &ObsLayout, av: usize, lookahead: f64) -> f64 {
    layout
        .ahead(obs, av, lookahead)
        .into_iter()
        .flatten()
        .fold(0.0f64, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(bins: &[f32], pos: f32) -> Vec<f32> {
        let mut o = bins.to_vec();
        o.extend([pos, 0.5]);
        o
    }

    fn layout(ring: bool, frame: sim::ObsFrame) -> ObsLayout {
        ObsLayout {
            sensors: 5,
            ring,
            frame,
        }
    }

    #[test]
    fn looks_only_downstream_and_wraps_on_a_ring() {
        let bins = [0.9, 0.1, 0.2, 0.3, 0.95];
        let road = |ring| layout(ring, sim::ObsFrame::Road);
        // AV in bin 1; lookahead 0.4 of 5 bins = bins 2 and 3.
        assert_eq!(
            max_density_ahead(&obs(&bins, 0.3), &road(false), 0, 0.4),
            0.3f32 as f64
        );
        // AV in the last bin: nothing ahead on an open road, bin 0 on a ring.
        assert_eq!(
            max_density_ahead(&obs(&bins, 0.99), &road(false), 0, 0.2),
            0.0
        );
        assert_eq!(
            max_density_ahead(&obs(&bins, 0.99), &road(true), 0, 0.2),
            0.9f32 as f64
        );
        assert_eq!(
            mean_density_ahead(&obs(&bins, 0.3), &road(false), 0, 0.4),
            (0.2f32 as f64 + 0.3f32 as f64) / 2.0
        );
        // In the AV frame the first AV is in bin 0 wherever it is: bins 1 and 2 are ahead.
        let av = layout(true, sim::ObsFrame::Av);
        assert_eq!(
            max_density_ahead(&obs(&bins, 0.99), &av, 0, 0.4),
            0.2f32 as f64
        );
        // A second AV 0.65 L downstream of the first is in bin 3 and reads bin 4.
        let mut two = obs(&bins, 0.1);
        two.extend([0.75, 0.5]);
        assert_eq!(max_density_ahead(&two, &av, 1, 0.2), 0.95f32 as f64);
    }

    #[test]
    fn follower_stopper_commands_the_equilibrium_speed_of_the_mean_density() {
        let sc = Scenario::load("ring").unwrap();
        let mut c = Baseline::FollowerStopper.controller(&sc);
        let mut o = vec![0.3f32; sc.sensors()];
        o[0] = 0.7; // mean = 0.3 + 0.4 / sensors
        o.extend([0.1, 0.5]);
        let mut a = [0.0f32];
        c(&o, &mut a);
        let mean = 0.3 + 0.4 / sc.sensors() as f64;
        let want = sc.equilibrium_speed(mean as f32 as f64);
        assert!((a[0] as f64 - want).abs() < 1e-6, "{} vs {want}", a[0]);
    }

    #[test]
    fn pi_tracks_the_running_mean_of_the_avs_own_speed_and_saturates() {
        let sc = Scenario::load("ring").unwrap();
        let p = PiParams {
            window: sc.control_interval() * 4.0,
            gain: 1.0,
            catch_up: 0.0,
            lookahead: 0.1,
        };
        let mut c = Baseline::Pi(p).controller(&sc);
        let mut step = |speed: f32| {
            let mut o = vec![0.5f32; sc.sensors()];
            o.extend([0.1, speed]);
            let mut a = [0.0f32];
            c(&o, &mut a);
            a[0] as f64
        };
        // Gain 1, no catch-up: the command is the mean of the last (at most) 4 speeds.
        assert!((step(0.4) - 0.4).abs() < 1e-6);
        assert!((step(0.8) - 0.6).abs() < 1e-6);
        step(0.6);
        step(0.6);
        // The window now holds 0.8, 0.6, 0.6, 0.2: mean 0.55 (0.4 has left it).
        assert!((step(0.2) - 0.55).abs() < 1e-6);
        // A fresh controller forgets the episode.
        let mut fresh = Baseline::Pi(p).controller(&sc);
        let mut o = vec![0.5f32; sc.sensors()];
        o.extend([0.1, 0.9]);
        let mut a = [0.0f32];
        fresh(&o, &mut a);
        assert!((a[0] - 0.9).abs() < 1e-6);
        // Catch-up: an empty road ahead adds the full catch-up, saturated at V_max.
        let mut c = Baseline::Pi(PiParams { catch_up: 0.5, ..p }).controller(&sc);
        let mut o = vec![0.5f32; sc.sensors()];
        for b in o.iter_mut().skip(6).take(20) {
            *b = 0.0;
        }
        o.extend([0.1, 0.8]);
        c(&o, &mut a);
        assert!((a[0] - 1.0).abs() < 1e-6, "{}", a[0]);
        assert!(PiParams { gain: 0.0, ..p }.validate().is_err());
        assert!(
            PiParams { window: -1.0, ..p }
                .validate()
                .unwrap_err()
                .to_string()
                .contains("--pi-window")
        );
    }

    #[test]
    fn parameters_are_checked_with_the_flag_named() {
        assert!(RuleParams::default().validate().is_ok());
        let err = RuleParams {
            threshold: 1.5,
            ..RuleParams::default()
        }
        .validate()
        .unwrap_err();
        assert!(err.to_string().contains("--rule-threshold = 1.5"), "{err}");
        assert!(validate_constant(f64::NAN).is_err());
        assert!(validate_constant(0.5).is_ok());
    }
}
