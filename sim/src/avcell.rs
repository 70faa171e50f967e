//! The road split at each AV: the AV is a sharp moving interface inside its cell, so that it is
//! a vehicle of the flow (shared by the LWR and ARZ schemes).
//!
//! # Why
//! A finite-volume cell holds a number of vehicles, not their order. The reconstruction of
//! Chalons, Delle Monache & Goatin (2017) reads the AV's cell as rho_hat | rho_check with the jump
//! placed where the cell's mass puts it, `d = (rho_m - rho_check) / (rho_hat - rho_check)`, while
//! the ODE moves the AV by dt min(V, v(rho_{m+1})) from its own position. The two positions
//! differ, and the face timing follows one of them: vehicles that were ahead of the AV when it
//! entered the cell are still in the cell (the free part passes g_check = 0 for alpha = 0) when
//! the AV leaves it, so they end up behind it. Counted with Newell's cumulative curves from the
//! scheme's face fluxes, an AV that cannot be passed moved through 5 to 8 of about 60 vehicles
//! per `ring-stopgo` episode under FollowerStopper (docs/arz.md, "Vehicles cross no AV").
//!
//! # The scheme
//! The AV's cell is cut at the AV (a cut cell, front tracking of the AV's trajectory on the fixed
//! grid; cf. the front-tracking scheme of Delle Monache & Goatin, J. Differential Equations 257,
//! 2014). The mass between each AV and the nearer of its cell's downstream face and the next AV in
//! the cell, `ahead` (and its y for ARZ), is part of the state. Per PDE step, around every AV the
//! cells m - 1, m, m + 1 form a *cluster* (touching clusters merge); the AVs split a cluster into
//! regions (behind the first AV, between two AVs, ahead of the last), each read as uniform. Then:
//! 1. each AV's speed is s = min(V, v(region ahead)): the state just ahead of the AV, not the
//!    next cell's average;
//! 2. the cluster's two boundary faces get the model's Godunov flux between the outside cell and
//!    the adjacent region; the flux through AV i, in its frame, is the classical relative flux
//!    (the Riemann solution between the regions sampled at xi = s) capped by the constraint,
//!    `R_i = clamp(rho* (v* - s), 0, F_alpha(s))`: exactly 0 for alpha = 0;
//! 3. region masses change by these fluxes (limited so that no region goes negative), the AVs
//!    move by dt s, never into the AV ahead nor so far that the vehicles ahead of them would
//!    exceed the jam density (the vehicles ahead occupy space), and each region is spread
//!    uniformly over its new extent; the cluster's cells and the AVs' `ahead` masses are written
//!    from the regions.
//!
//! Every face outside the clusters keeps its scheme; a cluster exchanges mass with the rest only
//! through its two boundary faces, with one flux each, so the scheme stays conservative. For an
//! AV with alpha = 0 the count of vehicles ahead of it changes only by what leaves the cluster
//! downstream, and the count behind only by what enters upstream: no vehicle label crosses the
//! AV in either direction (tested with labels from the face fluxes, sim/tests/no_leak.rs). For
//! alpha > 0 the flux across the AV's path is at most F_alpha(s) at every step. The regions are
//! at least one cell wide on the outer sides (the clusters reach one full cell beyond the AV's
//! cell), so the CFL condition of the boundary faces is the grid's. The cluster is first order
//! in space and time (at second order the cluster's boundary fluxes are computed once per step
//! and used in both Runge-Kutta stages).
//!
//! The non-classical solution of the constrained Riemann problem follows without being built
//! in: with the relative flux capped at F_alpha, the region behind the AV fills to rho_hat and
//! the region ahead drains to rho_check (the tests against the exact solutions, sim/tests/
//! riemann.rs and arz_riemann.rs).

/// A conserved state (rho, y) of a region or cell, or a flux of it; y = 0 for LWR.
pub(crate) type U = [f64; 2];

/// What a model supplies to the AV cells: its face fluxes, the constrained flux through an AV,
/// speeds and the jam bound, for conserved states (rho, y) given as densities.
pub(crate) trait AvRoad {
    /// The Godunov flux between a left and a right state; `cl`, `cr`: their capacity factors.
    fn face(&self, l: U, cl: f64, r: U, cr: f64) -> U;
    /// The flux (mass, y) through an AV of lane fraction `alpha` at speed `s`, in its frame,
    /// between the state behind and the state ahead: >= 0, <= F_alpha(s) in mass.
    fn through(&self, behind: U, ahead: U, s: f64, alpha: f64, cap: f64) -> U;
    /// The speed of a state (V_max on vacuum), >= 0.
    fn speed(&self, u: U, cap: f64) -> f64;
    /// The largest density a region of this state may hold (speed 0).
    fn jam(&self, u: U, cap: f64) -> f64;
    /// The flux through the road's upstream end given the first region's state (open roads).
    fn upstream(&self, first: U, cap: f64) -> U;
    /// The flux through the road's downstream end given the last region's state (open roads).
    fn downstream(&self, last: U, cap: f64) -> U;
}

/// One AV as the cluster computation reads it.
#[derive(Clone, Copy, Debug)]
pub(crate) struct AvIn {
    /// Position (unwrapped on a ring).
    pub y: f64,
    /// Commanded speed.
    pub v_cmd: f64,
    /// Lane fraction left open.
    pub alpha: f64,
    /// The (mass, y) between the AV and the nearer of its cell's downstream face and the next
    /// AV in the cell.
    pub ahead: U,
}

/// One AV after the step.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct AvOut {
    /// New position.
    pub y: f64,
    /// Speed over the step.
    pub speed: f64,
    /// New ahead (mass, y).
    pub ahead: U,
    /// The cell it is in after the step.
    pub cell: usize,
}

/// A piece of a written cell (or an AV's ahead part): its content (mass, y) and the uniform
/// density state of the region it belongs to (a relaxation source acts per piece).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Piece {
    pub content: U,
    pub state: U,
}

/// The grid as the AV cells see it.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Geometry {
    pub cells: usize,
    pub dx: f64,
    pub ring: bool,
    /// AVs leave at the exit of an open road (AV arrivals, `crate::arrivals`): a cluster at the
    /// exit does not end there, the road goes on beyond it. Its AVs drive on past the exit at
    /// their speeds, the part of each region that lies beyond the exit after the step leaves
    /// through the exit face (all the vehicles still ahead of an AV that passed it, and the
    /// downstream part of a region between an AV that passed and one that did not), and the
    /// exit face is a free outflow (the road's `downstream` with an empty road beyond: the
    /// last region's demand, its own flux when it is free). Without it (the fixed-AV
    /// scenarios, kept bit for bit) the cluster ends at the exit with a transparent end (the
    /// ghost copies its last region): its last AV stops at the exit until the vehicles ahead of
    /// it have drained, and as it closes in on the exit it squeezes the sliver ahead of it,
    /// which the vehicles passing it keep filling, into congestion, where the copy passes
    /// less. With AVs following each other out that ends in a standstill: a jam-full sliver at
    /// the exit that passes nothing, the AVs behind it waiting for good.
    pub leave_at_exit: bool,
}

impl Geometry {
    fn length(&self) -> f64 {
        self.cells as f64 * self.dx
    }

    /// The cell of unwrapped index `k` (wrapped on a ring).
    #[inline]
    fn wrap(&self, k: i64) -> usize {
        k.rem_euclid(self.cells as i64) as usize
    }

    /// Whether an AV at `y` constrains the road (on an open road: on it).
    #[inline]
    pub fn active(&self, y: f64) -> bool {
        self.ring || (y >= 0.0 && y < self.length())
    }
}

/// A cluster: cells `k0..=k1` (unwrapped indices), AVs `first..first + count` of the input in
/// road order (on a ring a cluster can wrap: its AV indices then run past the end, modulo the
/// number of AVs, and `lap` says which of its AVs are counted one lap further).
#[derive(Clone, Copy, Debug)]
struct Cluster {
    k0: i64,
    k1: i64,
    first: usize,
    count: usize,
}

/// Reusable buffers of [`plan`] (no allocation per step once sized).
#[derive(Clone, Debug, Default)]
pub(crate) struct AvCells {
    clusters: Vec<Cluster>,
    /// Per active AV (in road order): its unwrapped cell, its offset in the cell, input index.
    cell: Vec<i64>,
    offset: Vec<f64>,
    index: Vec<usize>,
    /// Per cluster region: start mass and y, new mass and y, capacity factor.
    mass: Vec<U>,
    new_mass: Vec<U>,
    cap: Vec<f64>,
    /// Per AV of a cluster: local positions before and after, speed, flux through it.
    xi: Vec<f64>,
    xi_new: Vec<f64>,
    speed: Vec<f64>,
    /// The flux overrides of the step: (face, flux).
    pub overrides: Vec<(usize, U)>,
    /// The cells to write after the update: (cell, rho, y).
    pub writes: Vec<(usize, U)>,
    /// For each write, the region pieces it is made of, for a per-piece relaxation:
    /// (start in `pieces`, count).
    pub write_pieces: Vec<(usize, usize)>,
    /// The pieces of the written cells, then the AVs' ahead parts.
    pub pieces: Vec<Piece>,
    /// The new state of every AV (input order).
    pub out: Vec<AvOut>,
    /// For each AV, the piece that is its `ahead` part (an index into `pieces`), if it is on
    /// the road.
    pub ahead_piece: Vec<Option<usize>>,
}

impl AvCells {
    /// Buffers for `avs` AVs.
    pub fn new(avs: usize) -> AvCells {
        let mut a = AvCells::default();
        a.reserve(avs);
        a
    }

    fn reserve(&mut self, avs: usize) {
        let r = avs + 1;
        self.clusters.reserve(r);
        self.cell.reserve(r);
        self.offset.reserve(r);
        self.index.reserve(r);
        self.mass.reserve(2 * r);
        self.new_mass.reserve(2 * r);
        self.cap.reserve(2 * r);
        self.xi.reserve(r);
        self.xi_new.reserve(r);
        self.speed.reserve(r);
        self.overrides.reserve(3 * r);
        self.writes.reserve(4 * r);
        self.write_pieces.reserve(4 * r);
        self.pieces.reserve(8 * r + 8);
        self.out.reserve(r);
        self.ahead_piece.reserve(r);
    }

    /// Heap bytes held.
    pub fn heap_bytes(&self) -> usize {
        use std::mem::size_of;
        self.clusters.capacity() * size_of::<Cluster>()
            + (self.cell.capacity() + self.index.capacity()) * 8
            + (self.offset.capacity()
                + self.cap.capacity()
                + self.xi.capacity()
                + self.xi_new.capacity()
                + self.speed.capacity())
                * 8
            + (self.mass.capacity() + self.new_mass.capacity()) * 16
            + self.overrides.capacity() * size_of::<(usize, U)>()
            + self.writes.capacity() * size_of::<(usize, U)>()
            + self.write_pieces.capacity() * size_of::<(usize, usize)>()
            + self.pieces.capacity() * size_of::<Piece>()
            + self.out.capacity() * size_of::<AvOut>()
            + self.ahead_piece.capacity() * size_of::<Option<usize>>()
    }
}

/// The content `a - b` of what is left of `a` when `b` is taken from it (`b` part of `a` or a
/// flux out of it), with the marker y / rho (ARZ's w; 0 for LWR) of `a` when almost nothing
/// is left, and nothing when nothing is left.
///
/// When `b` is almost all of `a` (a region almost emptied by its outflow, `rho - dt q` and
/// `y - dt q w`; a cell's content minus the ahead part of an AV at its upstream face) the two
/// differences cancel and the round-off left in y is no longer small against what is left in
/// rho: w = y / rho can then take any value (seen as w ~ 1e11 with several slow AVs in one
/// cell, which the next Godunov fluxes turned into a blow-up, rewards of -1e34, and a
/// non-finite vehicle count). Below 1e-9 of `a` the rest takes `a`'s marker: ARZ's w is
/// transported (Aw & Rascle 2000), so the remnant of a region is of the region's own traffic,
/// and y is conserved to 1e-9 of the content's y times the spread of w there.
#[inline]
fn difference(a: U, b: U) -> U {
    let d = a[0] - b[0];
    if d <= 0.0 {
        [0.0, 0.0]
    } else if d < 1e-9 * a[0] {
        [d, d * (a[1] / a[0])]
    } else {
        [d, a[1] - b[1]]
    }
}

/// The density state of a region of mass `m` over width `w` (vacuum when empty or of no width).
#[inline]
fn density(m: U, w: f64) -> U {
    if w > 0.0 && m[0] > 0.0 {
        [m[0] / w, m[1] / w]
    } else {
        [0.0, 0.0]
    }
}

/// The cell average of cell `j` (y = 0 when the model has none).
#[inline]
fn cell_state(rho: &[f64], y: &[f64], j: usize) -> U {
    [rho[j], if y.is_empty() { 0.0 } else { y[j] }]
}

/// Plans one PDE step of every AV cluster from the state at the start of the step: the flux
/// overrides of the clusters' boundary faces (and of face 0 on a ring when it lies inside a
/// cluster, with the flux that actually crossed it, so that the boundary counters stay exact),
/// the cells to write once the rest of the road has been updated ([`AvCells::writes`]), and the
/// AVs' new positions, speeds and ahead masses ([`AvCells::out`]). `cap`: capacity factors per
/// cell (empty = all 1). Allocates nothing once the buffers have grown to the number of AVs.
#[allow(clippy::too_many_arguments)]
pub(crate) fn plan<R: AvRoad>(
    road: &R,
    g: Geometry,
    rho: &[f64],
    y: &[f64],
    cap: &[f64],
    avs: &[AvIn],
    dt: f64,
    ws: &mut AvCells,
) {
    let n = g.cells;
    let dx = g.dx;
    let na = avs.len();
    ws.overrides.clear();
    ws.writes.clear();
    ws.write_pieces.clear();
    ws.pieces.clear();
    ws.out.clear();
    ws.ahead_piece.clear();
    ws.cell.clear();
    ws.offset.clear();
    ws.index.clear();
    ws.clusters.clear();
    ws.mass.clear();
    ws.new_mass.clear();
    ws.cap.clear();
    ws.xi.clear();
    ws.xi_new.clear();
    ws.speed.clear();
    // Every buffer is empty here: this allocates only when the number of AVs grew.
    ws.reserve(na);
    for a in avs {
        ws.out.push(AvOut {
            y: a.y,
            speed: 0.0,
            ahead: [0.0, 0.0],
            cell: 0,
        });
        ws.ahead_piece.push(None);
    }
    // The active AVs in road order with their unwrapped cells.
    ws.cell.clear();
    ws.offset.clear();
    ws.index.clear();
    for (i, a) in avs.iter().enumerate() {
        if !g.active(a.y) {
            continue;
        }
        let k = (a.y / dx).floor();
        let o = (a.y - k * dx).clamp(0.0, dx * (1.0 - 1e-15));
        ws.cell.push(k as i64);
        ws.offset.push(o);
        ws.index.push(i);
    }
    let capf = |j: usize| if cap.is_empty() { 1.0 } else { cap[j] };
    // An AV beyond the exit of an open road constrains nothing; it drives on at min(V, v of
    // the last cell) (the ghost beyond the exit copies the last cell), never past the AV ahead.
    for i in (0..na).rev() {
        let a = &avs[i];
        if g.active(a.y) {
            continue;
        }
        let last = n - 1;
        let v = road.speed(cell_state(rho, y, last), capf(last));
        let mut y1 = a.y + dt * a.v_cmd.min(v).max(0.0);
        if i + 1 < na && !g.active(avs[i + 1].y) {
            y1 = y1.min(ws.out[i + 1].y);
        }
        let y1 = y1.max(a.y);
        ws.out[i] = AvOut {
            y: y1,
            speed: (y1 - a.y) / dt,
            ahead: [0.0, 0.0],
            cell: last,
        };
    }
    let nact = ws.index.len();
    if nact == 0 {
        return;
    }
    // Clusters: cells m - 1 ..= m + 1 of each AV, merged when they touch or overlap.
    ws.clusters.clear();
    for q in 0..nact {
        let m = ws.cell[q];
        let (mut lo, mut hi) = (m - 1, m + 1);
        if !g.ring {
            lo = lo.max(0);
            hi = hi.min(n as i64 - 1);
        }
        match ws.clusters.last_mut() {
            Some(c) if lo <= c.k1 + 1 => {
                c.k1 = c.k1.max(hi);
                c.count += 1;
            }
            _ => ws.clusters.push(Cluster {
                k0: lo,
                k1: hi,
                first: q,
                count: 1,
            }),
        }
    }
    if g.ring && ws.clusters.len() > 1 {
        // The first cluster one lap on may touch the last one: merge it into the last.
        let first = ws.clusters[0];
        let last = *ws.clusters.last().unwrap();
        if first.k0 + n as i64 <= last.k1 + 1 {
            let l = ws.clusters.last_mut().unwrap();
            l.k1 = l.k1.max(first.k1 + n as i64);
            l.count += first.count;
            ws.clusters.remove(0);
        }
    }
    for ci in 0..ws.clusters.len() {
        let c = ws.clusters[ci];
        plan_cluster(road, g, rho, y, &capf, avs, dt, ws, c);
    }
}

/// One cluster of [`plan`]: its regions' start masses, the AVs' speeds, the fluxes, the AVs'
/// motion, then the cluster's cells and the AVs' new states (the numbered steps below).
///
/// With capacity zones (LWR) a region may span cells of different capacity factors c_j; it is
/// then read as uniform *relative to capacity*: rho_j = theta c_j, so that no cell of it goes
/// above its own jam density, with theta = mass / sum_j c_j |region within cell j| (the
/// region's capacity-weighted width). Without zones this is the uniform reading.
#[allow(clippy::too_many_arguments)]
fn plan_cluster<R: AvRoad>(
    road: &R,
    g: Geometry,
    rho: &[f64],
    y: &[f64],
    capf: &impl Fn(usize) -> f64,
    avs: &[AvIn],
    dt: f64,
    ws: &mut AvCells,
    c: Cluster,
) {
    let n = g.cells as i64;
    let dx = g.dx;
    let nact = ws.index.len();
    let k = c.count; // AVs in the cluster; regions 0..=k
    let ncells = c.k1 - c.k0 + 1;
    let width = ncells as f64 * dx;
    let v = ClusterView {
        g,
        c,
        capf,
        n,
        dx,
        nact,
        k,
        ncells,
        width,
    };
    v.start(rho, y, avs, ws);
    v.speeds(road, avs, ws);
    let (f_left, mut f_right_used) = v.fluxes(road, rho, y, avs, dt, ws);
    let (f_left_used, left_road) = v.motion(road, avs, f_left, dt, ws);
    f_right_used[0] += left_road[0];
    f_right_used[1] += left_road[1];
    v.write_cells(rho, y, f_left_used, f_right_used, dt, ws);
    v.write_avs(avs, dt, ws);
}

/// What every step of [`plan_cluster`] reads of its cluster: the geometry, the capacity
/// factors, and the cluster's extent in local coordinates (x = 0 at the left face of cell
/// `c.k0`).
struct ClusterView<'a, C: Fn(usize) -> f64> {
    g: Geometry,
    c: Cluster,
    capf: &'a C,
    n: i64,
    dx: f64,
    nact: usize,
    k: usize,
    ncells: i64,
    width: f64,
}

/// theta of region `r` (as a state) read in a cell of capacity factor `cf`.
#[inline]
fn theta(ws: &AvCells, r: usize, cf: f64) -> U {
    let t = ws.new_mass[r];
    [t[0] * cf, t[1] * cf]
}

impl<C: Fn(usize) -> f64> ClusterView<'_, C> {
    // Ranks past the end of the active AVs are one lap further (a cluster that wraps a ring).
    #[inline]
    fn rank(&self, j: usize) -> usize {
        (self.c.first + j) % self.nact
    }

    #[inline]
    fn lap(&self, j: usize) -> i64 {
        if self.c.first + j >= self.nact {
            self.n
        } else {
            0
        }
    }

    #[inline]
    fn cell_cap(&self, lc: i64) -> f64 {
        (self.capf)(self.g.wrap(self.c.k0 + lc.clamp(0, self.ncells - 1)))
    }

    // The local cell of each AV, from the same integer cell as everywhere else.
    #[inline]
    fn local_cell(&self, j: usize, ws: &AvCells) -> i64 {
        ws.cell[self.rank(j)] + self.lap(j) - self.c.k0
    }

    // The extent [a, b] of region r (local coordinates), before or after the step.
    #[inline]
    fn extent(&self, ws: &AvCells, r: usize, new: bool) -> (f64, f64) {
        let p = if new { &ws.xi_new } else { &ws.xi };
        let a = if r == 0 { 0.0 } else { p[r - 1] };
        let b = if r == self.k { self.width } else { p[r] };
        (a, b.max(a))
    }

    // The capacity-weighted width of [a, b], and the smallest capacity factor it touches.
    fn weighted(&self, a: f64, b: f64) -> (f64, f64) {
        let (dx, ncells) = (self.dx, self.ncells);
        let (mut w, mut cmin) = (0.0, f64::INFINITY);
        let lo = ((a / dx).floor() as i64).clamp(0, ncells - 1);
        let hi = ((b / dx).ceil() as i64).clamp(lo + 1, ncells);
        for lc in lo..hi {
            let (x0, x1) = (lc as f64 * dx, (lc + 1) as f64 * dx);
            let o = b.min(x1) - a.max(x0);
            let cf = self.cell_cap(lc);
            if o > 0.0 {
                w += cf * o;
            }
            if o > 0.0 || (b <= a && a >= x0 && a < x1) {
                cmin = cmin.min(cf);
            }
        }
        (
            w,
            if cmin.is_finite() {
                cmin
            } else {
                self.cell_cap(lo)
            },
        )
    }

    /// The AVs' local positions, the start masses of the regions and their theta.
    fn start(&self, rho: &[f64], y: &[f64], avs: &[AvIn], ws: &mut AvCells) {
        let (c, g, k, dx, ncells) = (self.c, self.g, self.k, self.dx, self.ncells);
        ws.xi.clear();
        for j in 0..k {
            let q = self.rank(j);
            let cell = ws.cell[q] + self.lap(j);
            ws.xi.push((cell - c.k0) as f64 * dx + ws.offset[q]);
        }
        // Start masses of the regions.
        ws.mass.clear();
        ws.cap.clear();
        for _ in 0..=k {
            ws.mass.push([0.0, 0.0]);
            ws.cap.push(0.0);
        }
        let mut j = 0;
        for lc in 0..ncells {
            let cell = g.wrap(c.k0 + lc);
            let u = cell_state(rho, y, cell);
            let start_region = j;
            let mut aheads = [0.0, 0.0];
            while j < k && self.local_cell(j, ws) == lc {
                let a = avs[ws.index[self.rank(j)]].ahead;
                ws.mass[j + 1][0] += a[0];
                ws.mass[j + 1][1] += a[1];
                aheads[0] += a[0];
                aheads[1] += a[1];
                j += 1;
            }
            // The part of the cell behind its first AV (all of it without AVs).
            let rest = if start_region == j {
                [u[0] * dx, u[1] * dx]
            } else {
                difference([u[0] * dx, u[1] * dx], aheads)
            };
            ws.mass[start_region][0] += rest[0];
            ws.mass[start_region][1] += rest[1];
        }
        // theta of each region at the start (mass per capacity-weighted width); the region's
        // density in a cell of capacity factor cf is theta cf.
        ws.new_mass.clear();
        for r in 0..=k {
            let (a, b) = self.extent(ws, r, false);
            let (w, cmin) = self.weighted(a, b);
            ws.cap[r] = cmin;
            // Kept in `new_mass` for now: theta (as a state) of region r.
            ws.new_mass.push(density(ws.mass[r], w));
        }
    }

    /// Step 1, speeds: s = min(V, v(region just ahead)), read in the AV's own cell.
    fn speeds<R: AvRoad>(&self, road: &R, avs: &[AvIn], ws: &mut AvCells) {
        ws.speed.clear();
        for j in 0..self.k {
            let a = &avs[ws.index[self.rank(j)]];
            let cf = self.cell_cap(self.local_cell(j, ws));
            let v = road.speed(theta(ws, j + 1, cf), cf);
            ws.speed.push(a.v_cmd.min(v).max(0.0));
        }
    }

    /// Step 2, fluxes from the start states: the boundary faces, and through each AV; the regions'
    /// new masses. Returns the flux through the cluster's upstream face and the one through its
    /// downstream face as used.
    fn fluxes<R: AvRoad>(
        &self,
        road: &R,
        rho: &[f64],
        y: &[f64],
        avs: &[AvIn],
        dt: f64,
        ws: &mut AvCells,
    ) -> (U, U) {
        let (c, g, k, n, ncells) = (self.c, self.g, self.k, self.n, self.ncells);
        let capf = self.capf;
        let open_left = !g.ring && c.k0 == 0;
        let open_right = !g.ring && c.k1 == n - 1;
        let (cf0, cf1) = (self.cell_cap(0), self.cell_cap(ncells - 1));
        let f_left = if open_left {
            road.upstream(theta(ws, 0, cf0), cf0)
        } else {
            let lc = g.wrap(c.k0 - 1);
            road.face(cell_state(rho, y, lc), capf(lc), theta(ws, 0, cf0), cf0)
        };
        let f_right = if open_right {
            road.downstream(theta(ws, k, cf1), cf1)
        } else {
            let rc = g.wrap(c.k1 + 1);
            road.face(theta(ws, k, cf1), cf1, cell_state(rho, y, rc), capf(rc))
        };
        // Region r gains `inflow` (through its upstream side: f_left for region 0, the flux
        // through AV r - 1 otherwise) and loses `out` (through AV r, or f_right for the last
        // region); an outflow that would leave the region negative is cut to what it holds, so
        // that it empties exactly (upstream to downstream: a cut outflow is the next region's
        // inflow).
        let mut inflow = f_left;
        let mut f_right_used = f_right;
        for r in 0..=k {
            let mut out = if r < k {
                let a = &avs[ws.index[self.rank(r)]];
                if a.alpha > 0.0 {
                    let cf = self.cell_cap(self.local_cell(r, ws));
                    road.through(
                        theta(ws, r, cf),
                        theta(ws, r + 1, cf),
                        ws.speed[r],
                        a.alpha,
                        cf,
                    )
                } else {
                    [0.0, 0.0]
                }
            } else {
                f_right
            };
            let m = ws.mass[r];
            if out[0] > 0.0 && dt * out[0] > m[0] {
                // More leaves than the region held at the start (a region narrower than what
                // crosses it in one step, between two AVs close together): the outflow is
                // first the region's own vehicles, then some of those that entered during the
                // step, each with its own marker y / rho (first in, first out). Taken all at the
                // region's marker instead, what is left is a small difference of large terms
                // whose marker can leave the data's range (w up to 2.3 > w_max = 1.5 seen).
                let m0 = m[0].max(0.0);
                let w_in = if inflow[0] > 0.0 {
                    inflow[1] / inflow[0]
                } else {
                    out[1] / out[0]
                };
                let w_r = if m0 > 0.0 { m[1] / m[0] } else { w_in };
                out[1] = (m0 * w_r + (dt * out[0] - m0) * w_in) / dt;
            }
            let avail = [m[0] + dt * inflow[0], m[1] + dt * inflow[1]];
            let nm = if dt * out[0] >= avail[0] && out[0] > 0.0 {
                out = [avail[0].max(0.0) / dt, avail[1] / dt];
                [0.0, 0.0]
            } else {
                difference(avail, [dt * out[0], dt * out[1]])
            };
            // `mass` now holds the new mass (the start mass is no longer needed).
            ws.mass[r] = nm;
            if r == k {
                f_right_used = out;
            }
            inflow = out;
        }
        (f_left, f_right_used)
    }

    /// Step 3, AV motion, and the cut of the cluster's inflow to the room left behind the first AV;
    /// the regions' theta after the step. Returns the flux through the upstream face as used,
    /// and the extra flux out through the exit (the vehicles ahead of an AV that left the road
    /// with [`Geometry::leave_at_exit`]; 0 otherwise).
    fn motion<R: AvRoad>(
        &self,
        road: &R,
        avs: &[AvIn],
        f_left: U,
        dt: f64,
        ws: &mut AvCells,
    ) -> (U, U) {
        let k = self.k;
        // 3. AV motion, front to back: dt s, never into the AV ahead nor compressing the
        // vehicles ahead beyond jam (they need at least mass / (jam c_min) of road).
        ws.xi_new.clear();
        ws.xi_new.extend(ws.xi.iter().copied());
        let mut limit = self.width;
        // With `leave_at_exit`, a cluster at the exit of an open road does not end there: the
        // road goes on outside it.
        let at_exit = self.g.leave_at_exit && !self.g.ring && self.c.k1 == self.n - 1;
        for j in (0..k).rev() {
            let ahead = ws.mass[j + 1];
            let x0 = ws.xi[j];
            let mut x1 = x0 + dt * ws.speed[j];
            if at_exit && j + 1 == k && x1 >= self.width {
                // The cluster's last AV passes the exit at its speed (the vehicles ahead of it
                // leave with it, below); the room the vehicles ahead of the AV behind it need
                // is then counted up to its new position, beyond the exit.
                ws.xi_new[j] = x1;
                limit = x1;
                continue;
            }
            let jam = road.jam(density(ahead, 1.0), 1.0) * ws.cap[j + 1];
            if ahead[0] > 0.0 {
                x1 = x1.min(limit - ahead[0] / jam.max(1e-300));
            } else {
                x1 = x1.min(limit);
            }
            x1 = x1.max(x0);
            ws.xi_new[j] = x1;
            // The flux through an AV that can be passed is bounded by the supply of the region
            // ahead at the start of the step, not by the room that region has once the AVs have
            // moved (a slow AV with little road left ahead of it, e.g. at an open exit, can
            // overfill it): what exceeds the room, jam x its width, goes back behind the AV
            // (the flux through it is cut by as much), before the AV behind moves. Nothing
            // crosses an AV that cannot be passed (its flux is 0: the region ahead only lost
            // vehicles and the motion above respects its room).
            if avs[ws.index[self.rank(j)]].alpha > 0.0 {
                let (w, _) = self.weighted(x1, limit);
                let m = ws.mass[j + 1];
                let room = (road.jam(density(m, 1.0), 1.0) * w).max(0.0);
                if m[0] > room && m[0] > 0.0 {
                    let f = ((m[0] - room) / m[0]).min(1.0);
                    let back = [f * m[0], f * m[1]];
                    ws.mass[j + 1] = [m[0] - back[0], m[1] - back[1]];
                    ws.mass[j][0] += back[0];
                    ws.mass[j][1] += back[1];
                }
            }
            limit = x1;
        }
        // With `leave_at_exit`, the part of each region beyond the exit after the motion has
        // left through the exit face: a region read as uniform over [a, b] loses the fraction
        // (b - L) / (b - a) of its content when a < L < b (behind an AV that passed the exit:
        // the vehicles that followed it out during the rest of the step, rho (y_new - L)), all
        // of it when a >= L (the vehicles ahead of an AV that passed the exit).
        let mut left_road = [0.0, 0.0];
        if at_exit {
            let l = self.width;
            for r in 0..=k {
                let a = if r == 0 { 0.0 } else { ws.xi_new[r - 1] };
                let b = if r == k { l } else { ws.xi_new[r] };
                let f = if a >= l {
                    1.0
                } else if b > l {
                    (b - l) / (b - a)
                } else {
                    continue;
                };
                let m = ws.mass[r];
                left_road[0] += f * m[0] / dt;
                left_road[1] += f * m[1] / dt;
                ws.mass[r] = [m[0] - f * m[0], m[1] - f * m[1]];
            }
        }
        // The region behind the first AV must not fill beyond jam: the inflow through the
        // cluster's upstream face is cut to the room left (the supply of a full region).
        let mut f_left_used = f_left;
        {
            let (a, b) = self.extent(ws, 0, true);
            let (w0, _) = self.weighted(a, b);
            let room = road.jam(density(ws.mass[0], 1.0), 1.0) * w0;
            if ws.mass[0][0] > room && f_left[0] > 0.0 {
                let cut = ((ws.mass[0][0] - room) / dt).min(f_left[0]);
                let fy = f_left[1] * cut / f_left[0];
                ws.mass[0] = difference(ws.mass[0], [dt * cut, dt * fy]);
                f_left_used = [f_left[0] - cut, f_left[1] - fy];
            }
        }
        // theta of each region after the step.
        for r in 0..=k {
            let (a, b) = self.extent(ws, r, true);
            let (w, _) = self.weighted(a, b);
            ws.new_mass[r] = density(ws.mass[r], w);
        }
        (f_left_used, left_road)
    }

    /// The overrides of the cluster's boundary faces, and 4. the cluster's cells from the new
    /// regions.
    fn write_cells(
        &self,
        rho: &[f64],
        y: &[f64],
        f_left_used: U,
        f_right_used: U,
        dt: f64,
        ws: &mut AvCells,
    ) {
        let (c, g, k, n, dx, ncells) = (self.c, self.g, self.k, self.n, self.dx, self.ncells);
        let open_left = !g.ring && c.k0 == 0;
        let open_right = !g.ring && c.k1 == n - 1;
        // Overrides of the boundary faces.
        let face_l = if open_left { 0 } else { g.wrap(c.k0) };
        let face_r = if open_right {
            g.cells
        } else {
            g.wrap(c.k1 + 1)
        };
        ws.overrides.push((face_l, f_left_used));
        ws.overrides.push((face_r, f_right_used));
        // 4. The cluster's cells from the new regions.
        let mut old_left = [0.0, 0.0]; // for the flux through face 0 inside a ring cluster
        let mut new_left = [0.0, 0.0];
        for lc in 0..ncells {
            let cell = g.wrap(c.k0 + lc);
            if g.ring && cell == 0 && lc > 0 {
                // Face 0 lies inside the cluster: what crossed it is what entered the cluster
                // minus what stayed upstream of it.
                let f = [
                    f_left_used[0] - (new_left[0] - old_left[0]) / dt,
                    f_left_used[1] - (new_left[1] - old_left[1]) / dt,
                ];
                ws.overrides.push((0, f));
            }
            let (x0, x1) = (lc as f64 * dx, (lc + 1) as f64 * dx);
            let cf = self.cell_cap(lc);
            let start = ws.pieces.len();
            let mut sum = [0.0, 0.0];
            for r in 0..=k {
                let (a, b) = self.extent(ws, r, true);
                let m = ws.mass[r];
                let piece = if b > a {
                    let o = b.min(x1) - a.max(x0);
                    if o <= 0.0 {
                        continue;
                    }
                    let u = theta(ws, r, cf);
                    Piece {
                        content: [u[0] * o, u[1] * o],
                        state: u,
                    }
                } else if m[0] > 0.0 && a >= x0 && a < x1 {
                    // A region of no width that still holds vehicles (two AVs at one point,
                    // with round-off between them): its content stays in the cell where it is.
                    Piece {
                        content: m,
                        state: density(m, dx),
                    }
                } else {
                    continue;
                };
                sum[0] += piece.content[0];
                sum[1] += piece.content[1];
                ws.pieces.push(piece);
            }
            let old = cell_state(rho, y, cell);
            old_left[0] += old[0] * dx;
            old_left[1] += old[1] * dx;
            new_left[0] += sum[0];
            new_left[1] += sum[1];
            ws.write_pieces.push((start, ws.pieces.len() - start));
            ws.writes.push((cell, [sum[0] / dx, sum[1] / dx]));
        }
    }

    /// Step 5, the AVs' new positions, speeds and ahead parts.
    fn write_avs(&self, avs: &[AvIn], dt: f64, ws: &mut AvCells) {
        let (c, g, k, dx, ncells, width) =
            (self.c, self.g, self.k, self.dx, self.ncells, self.width);
        // Front to back, so that an AV's new position can be kept behind the next one's: the
        // local positions are ordered (the motion never moves an AV into the AV ahead), but
        // y + (xi_new - xi) rounds, and two AVs at one point could swap by an ulp (the part
        // ahead of the one behind would then be read as of no width).
        let mut next_y: Option<f64> = None;
        for j in (0..k).rev() {
            let i = ws.index[self.rank(j)];
            let mut y_new = avs[i].y + (ws.xi_new[j] - ws.xi[j]);
            if let Some(yn) = next_y {
                // How far ahead the next AV is (on a ring the positions are unwrapped per AV:
                // the nearer way round).
                let gap = if g.ring {
                    let l = g.length();
                    let d = (yn - y_new).rem_euclid(l);
                    if d > 0.5 * l { d - l } else { d }
                } else {
                    yn - y_new
                };
                if gap < 0.0 {
                    y_new += gap;
                }
            }
            let y_new = y_new.max(avs[i].y);
            next_y = Some(y_new);
            let dy = y_new - avs[i].y;
            if !g.active(y_new) {
                ws.out[i] = AvOut {
                    y: y_new,
                    speed: dy / dt,
                    ahead: [0.0, 0.0],
                    cell: g.cells - 1,
                };
                continue;
            }
            // The AV's new cell, from its own position, the way every other part of the
            // simulator finds it.
            let lc = (((y_new / dx).floor() as i64) + self.lap(j) - c.k0).clamp(0, ncells - 1);
            let next = if j + 1 < k { ws.xi_new[j + 1] } else { width };
            let x_end = ((lc + 1) as f64 * dx).min(next);
            let u = theta(ws, j + 1, self.cell_cap(lc));
            let wdt = (x_end - ws.xi_new[j]).max(0.0);
            let ahead = [u[0] * wdt, u[1] * wdt];
            ws.out[i] = AvOut {
                y: y_new,
                speed: dy / dt,
                ahead,
                cell: g.wrap(c.k0 + lc),
            };
            ws.ahead_piece[i] = Some(ws.pieces.len());
            ws.pieces.push(Piece {
                content: ahead,
                state: u,
            });
        }
    }
}
