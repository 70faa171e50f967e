//! The count curve N(x, t) of one state (Newell 1993; see the module docs of
//! [`crate::vehicles`]), through its knots at every face and every AV.

use crate::scenario::config::{Config, cell_of, local};
use crate::state::EnvMut;

/// What a label evaluation reads of one environment's state.
#[derive(Clone, Copy)]
pub(crate) struct State<'a> {
    pub rho: &'a [f64],
    /// The AVs present, in road order: positions, ahead masses, ids.
    pub av_y: &'a [f64],
    pub av_ahead: &'a [f64],
    pub av_id: &'a [u64],
    /// With AV arrivals: the count at which admission 0's label crosses the entrance
    /// (`crate::arrivals`), the lattice's k_0, so that each arriving AV is its own label.
    pub label_base: f64,
    pub mass_in: f64,
    pub mass_out: f64,
    pub queue: f64,
    pub t: f64,
}

impl<'a> State<'a> {
    pub fn of(s: &'a EnvMut<'_>) -> State<'a> {
        State {
            rho: s.rho,
            av_y: s.av.ys(),
            av_ahead: s.av.aheads(),
            av_id: s.av.ids(),
            label_base: *s.av.arr_base,
            mass_in: *s.mass_in,
            mass_out: *s.mass_out,
            queue: *s.queue,
            t: *s.t,
        }
    }
}

/// One knot of the piecewise-linear N(., t) on [0, L].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(super) struct Knot {
    pub(super) x: f64,
    pub(super) n: f64,
}

/// N(., t) through its knots: every face, and every AV on the road (scratch, reused).
#[derive(Clone, Debug, Default)]
pub(crate) struct Curve {
    pub(super) knots: Vec<Knot>,
    /// N at each AV's position (input order; NaN for an AV off an open road), road frame.
    pub(super) av_n: Vec<f64>,
    /// The AVs on the road in road order, and their cells (scratch).
    pub(super) order: Vec<usize>,
    pub(super) order_cell: Vec<usize>,
}

impl Curve {
    pub fn new(cells: usize, avs: usize) -> Curve {
        Curve {
            knots: Vec::with_capacity(cells + 1 + avs),
            av_n: vec![f64::NAN; avs],
            order: Vec::with_capacity(avs),
            order_cell: Vec::with_capacity(avs),
        }
    }

    pub(super) fn heap_bytes(&self) -> usize {
        self.knots.capacity() * std::mem::size_of::<Knot>()
            + self.av_n.capacity() * 8
            + (self.order.capacity() + self.order_cell.capacity()) * 8
    }

    /// Builds N(., t) of `st` (see the module docs).
    pub fn build(&mut self, cfg: &Config, st: &State<'_>) {
        let n = cfg.cells;
        let dx = cfg.dx;
        let na = st.av_y.len();
        self.knots.clear();
        self.order.clear();
        self.av_n.fill(f64::NAN);
        if cfg.ring {
            if na > 0 {
                // AVs never overtake, so the wrapped order is a rotation of the index order.
                let w = |i: usize| local(cfg, st.av_y[i]);
                let mut r0 = 0;
                for i in 1..na {
                    if w(i) < w(r0) {
                        r0 = i;
                    }
                }
                for q in 0..na {
                    self.order.push((r0 + q) % na);
                }
            }
        } else {
            for (i, &y) in st.av_y.iter().enumerate() {
                if (0.0..cfg.length).contains(&y) {
                    self.order.push(i);
                }
            }
        }
        self.order_cell.clear();
        for &i in &self.order {
            self.order_cell.push(cell_of(cfg, st.av_y[i]));
        }
        let Curve {
            knots,
            av_n,
            order,
            order_cell,
        } = self;
        // Every face and every AV on the road: written by index (no reallocation: the
        // capacity is cells + 1 + AVs).
        knots.resize(n + 1 + order.len(), Knot::default());
        let kn = &mut knots[..];
        let mut b = 0;
        let mut nl = st.mass_in;
        let mut q = 0;
        // The next AV's cell (n: none left).
        let mut next = order_cell.first().copied().unwrap_or(n);
        let rho = &st.rho[..n];
        for (j, &r) in rho.iter().enumerate() {
            let xl = j as f64 * dx;
            kn[b] = Knot { x: xl, n: nl };
            b += 1;
            let cell_mass = r * dx;
            let nr = nl - cell_mass;
            if next == j {
                let q0 = q;
                while q < order.len() && order_cell[q] == j {
                    q += 1;
                }
                next = order_cell.get(q).copied().unwrap_or(n);
                let xr = xl + dx;
                let mut ahead: f64 = (q0..q).map(|r| st.av_ahead[order[r]].max(0.0)).sum();
                for &i in &order[q0..q] {
                    let y = local(cfg, st.av_y[i]).clamp(xl, xr);
                    // N(y_i) = N(right face) + the ahead masses of AV i and of the cell's AVs
                    // ahead of it, never above N at the left face.
                    let v = (nr + ahead.min(cell_mass.max(0.0))).min(nl);
                    kn[b] = Knot { x: y, n: v };
                    b += 1;
                    av_n[i] = v;
                    ahead -= st.av_ahead[i].max(0.0);
                }
            }
            nl = nr;
        }
        kn[b] = Knot {
            x: n as f64 * dx,
            n: nl,
        };
        // An AV whose cell could not be matched in road order (round-off at a face) is no knot.
        knots.truncate(b + 1);
    }

    /// N at x = 0.
    #[inline]
    pub(super) fn n0(&self) -> f64 {
        self.knots[0].n
    }

    /// N at x = L.
    #[inline]
    pub(super) fn nl(&self) -> f64 {
        self.knots[self.knots.len() - 1].n
    }

    /// x = inf { x in [0, L] : N(x) <= target }, walking forward from knot `*b`: successive
    /// calls must come with non-increasing targets (positions then come out non-decreasing).
    /// A target below N(L) gives L.
    #[inline]
    pub(super) fn locate(&self, b: &mut usize, target: f64) -> f64 {
        let k = &self.knots;
        let mut i = *b;
        while i < k.len() && k[i].n > target {
            i += 1;
        }
        *b = i;
        if i == 0 {
            return k[0].x;
        }
        if i == k.len() {
            return k[i - 1].x;
        }
        let (a, c) = (k[i - 1], k[i]);
        // a.n > target >= c.n.
        a.x + (c.x - a.x) * ((a.n - target) / (a.n - c.n))
    }
}
