//! `[vehicles]`, validated ([`VehicleSpec`]), and the bounds on the labels.

/// The fewest labels `[vehicles] count` may ask for.
pub const MIN_LABELS: usize = 2;
/// The most labels `[vehicles] count` may ask for.
pub const MAX_LABELS: usize = 10_000;
/// The most labels an open road may have live at once (on the road and in the entrance queue);
/// a scenario whose bound exceeds it is refused (`vehicles.count`).
pub const MAX_LIVE_LABELS: usize = 1_000_000;

/// The default speed interval h, in seconds of `[physical]` time (rounded to whole PDE steps,
/// at least one, at most half the control interval). On `ring-stopgo` (dt = 0.1 s) that is 3
/// steps; the episode's per-vehicle speed std then changes by about 1% between h and 2h
/// (tested), while h = 6 steps already loses 2-3% of it to the averaging over h: a speed
/// measured over a longer interval smooths the jumps at the waves' fronts.
pub const DEFAULT_SPEED_INTERVAL_S: f64 = 0.3;

/// `[vehicles]`, validated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct VehicleSpec {
    /// M.
    pub count: usize,
    /// h in PDE steps (>= 1).
    pub speed_steps: usize,
    /// Delta on an open road (mass units per label).
    pub open_spacing: f64,
    /// Ring: M; open road: the most labels the road can hold (a jam-full road) + 2.
    pub road_capacity: usize,
    /// Open road: the most labels live at once (road and the largest queue) + 2; ring: 0.
    pub trip_capacity: usize,
}
