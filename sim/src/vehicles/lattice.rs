//! The label lattice k_j = k_0 + j Delta of one episode, the labels' positions on a count curve,
//! and the samples of them that the speeds are measured between.

use super::curve::{Curve, State};
use crate::scenario::config::Config;

/// The most labels an open road lists at once (a road of 2 000 cells holds about 150 at the
/// default spacing; a count beyond this is a broken state, not traffic).
pub(crate) const MAX_LABELS: i64 = 1 << 22;

/// The label lattice of one episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Lattice {
    pub ring: bool,
    /// k_0.
    pub anchor: f64,
    /// Delta (0: no vehicles at all, e.g. an empty ring).
    pub spacing: f64,
    /// Ring: M; open road: unused.
    pub count: usize,
    pub length: f64,
}

impl Lattice {
    /// k_j.
    #[inline]
    pub fn label(&self, j: i64) -> f64 {
        self.anchor + j as f64 * self.spacing
    }

    /// The largest j with k_j <= `n` (open roads).
    #[inline]
    pub(super) fn floor_index(&self, n: f64) -> i64 {
        ((n - self.anchor) / self.spacing).floor() as i64
    }

    /// The positions of the labels on the road at the state `curve` was built from, into
    /// `out`: on a ring all M, unwrapped (label j's position grows with time), returning 0; on
    /// an open road the labels E < k <= mass_in, downstream first, returning the lattice index
    /// of `out[0]`.
    ///
    /// A state whose counts are not finite (outside the simulator's invariant domain, which
    /// sim/tests/agents.rs and proptest.rs hold it to) reads as no labels rather than a panic,
    /// and an open road lists at most [`MAX_LABELS`] of them.
    pub fn positions(&self, curve: &Curve, out: &mut Vec<f64>) -> i64 {
        out.clear();
        if self.spacing <= 0.0 || !(curve.n0().is_finite() && curve.nl().is_finite()) {
            return 0;
        }
        if self.ring {
            let m = self.count;
            let mass = curve.n0() - curve.nl();
            out.resize(m, 0.0);
            if mass <= 0.0 {
                return 0;
            }
            let n0 = curve.n0();
            // The lap p_j that brings k_j + p_j m into [N(L), N(0)): then x_j = x'(k_j + p_j m)
            // + p_j L is the inf over the unwrapped road. p_j is non-increasing in j and takes
            // at most two values, p_0 and p_0 - 1 (the labels span less than m), so the targets
            // in decreasing order are j = d - 1, .., 0, then M - 1, .., d, d the first j with
            // p_j < p_0.
            let p0 = ((n0 - self.label(0)) / mass).ceil() - 1.0;
            let lap = |j: usize| {
                if self.label(j as i64) + p0 * mass < n0 {
                    p0
                } else {
                    p0 - 1.0
                }
            };
            let (mut lo, mut hi) = (0usize, m);
            while lo < hi {
                let mid = (lo + hi) / 2;
                if lap(mid) == p0 {
                    lo = mid + 1;
                } else {
                    hi = mid;
                }
            }
            let d = lo;
            let mut b = 0;
            for j in (0..d).rev().chain((d..m).rev()) {
                let p = lap(j);
                let t = self.label(j as i64) + p * mass;
                out[j] = curve.locate(&mut b, t) + p * self.length;
            }
            0
        } else {
            let first = self.floor_index(curve.nl()).saturating_add(1);
            let last = self
                .floor_index(curve.n0())
                .min(first.saturating_add(MAX_LABELS - 1));
            if last < first {
                return first;
            }
            let count = (last - first + 1) as usize;
            out.resize(count, 0.0);
            let mut b = 0;
            for j in (first..=last).rev() {
                out[(j - first) as usize] = curve.locate(&mut b, self.label(j));
            }
            first
        }
    }

    /// The lattice label each AV replaces (see the module docs), into `out` (input order): the
    /// one nearest its current label, among the labels `first..first + on_road` on an open
    /// road; an AV whose nearest labels are all taken by AVs before it, or that is off the
    /// road, replaces none.
    pub(super) fn av_labels(
        &self,
        curve: &Curve,
        av_y: &[f64],
        first: i64,
        on_road: usize,
        out: &mut [Option<i64>],
    ) {
        out.fill(None);
        if self.spacing <= 0.0 {
            return;
        }
        let na = av_y.len();
        let mass = curve.n0() - curve.nl();
        for i in 0..na {
            let n = curve.av_n[i];
            if !n.is_finite() {
                continue;
            }
            let k = if self.ring {
                n - (av_y[i] / self.length).floor() * mass
            } else {
                n
            };
            let r = (k - self.anchor) / self.spacing;
            let base = r.round() as i64;
            let up = r >= base as f64;
            'search: for d in 0..=na as i64 {
                let (c1, c2) = if up {
                    (base + d, base - d)
                } else {
                    (base - d, base + d)
                };
                for c in [c1, c2] {
                    let c = if self.ring {
                        c.rem_euclid(self.count as i64)
                    } else if c < first || c >= first + on_road as i64 {
                        continue;
                    } else {
                        c
                    };
                    if !out[..i].contains(&Some(c)) {
                        out[i] = Some(c);
                        break 'search;
                    }
                }
            }
        }
    }
}

/// Every live label of a state, for recordings (allocates only in `out`'s growth).
#[derive(Clone, Debug)]
pub(crate) struct Snapshot {
    pub(super) curve: Curve,
    pub(super) av: Vec<Option<i64>>,
}

impl Snapshot {
    pub fn new(cfg: &Config) -> Snapshot {
        Snapshot {
            curve: Curve::new(cfg.cells, cfg.av_capacity),
            av: vec![None; cfg.av_capacity],
        }
    }

    /// The positions of the live labels of `st` under `lat` into `out`: those on the road (as
    /// [`super::Vehicles::positions`], the AVs' labels at the AVs), then on an open road one 0 per
    /// queued label. Returns (lattice index of `out[0]`, how many are on the road).
    pub fn take(
        &mut self,
        cfg: &Config,
        lat: &Lattice,
        st: &State<'_>,
        out: &mut Vec<f64>,
    ) -> (i64, usize) {
        self.curve.build(cfg, st);
        let first = lat.positions(&self.curve, out);
        let on_road = out.len();
        let na = st.av_y.len();
        lat.av_labels(&self.curve, st.av_y, first, on_road, &mut self.av[..na]);
        for (i, lab) in self.av[..na].iter().enumerate() {
            if let Some(j) = *lab {
                let p = &mut out[(j - first) as usize];
                let y = st.av_y[i];
                *p = if cfg.ring {
                    y + cfg.length * ((*p - y) / cfg.length).round()
                } else {
                    y
                };
            }
        }
        if !cfg.ring && lat.spacing > 0.0 {
            let last = lat.floor_index(st.mass_in + st.queue);
            let queued = (last - (first + on_road as i64 - 1)).max(0) as usize;
            out.resize(on_road + queued, 0.0);
        }
        (first, on_road)
    }
}

/// Positions of the labels and of the AVs at one sample time.
#[derive(Clone, Debug, Default)]
pub(super) struct Slot {
    /// Positions of the labels on the road (see [`Lattice::positions`]).
    pub(super) pos: Vec<f64>,
    /// Lattice index of `pos[0]`.
    pub(super) first: i64,
    /// The AVs' positions and ids (the AVs present, in road order).
    pub(super) av_y: Vec<f64>,
    pub(super) av_id: Vec<u64>,
    /// Open road: A = mass_in + queue, and the first cell's density, at the sample.
    pub(super) arrived: f64,
    pub(super) rho0: f64,
}

impl Slot {
    pub(super) fn new(road: usize, avs: usize) -> Slot {
        Slot {
            pos: Vec::with_capacity(road),
            first: 0,
            av_y: Vec::with_capacity(avs),
            av_id: Vec::with_capacity(avs),
            arrived: 0.0,
            rho0: 0.0,
        }
    }

    /// The position of the AV with id `id` at this sample (`hint`: its slot at a later
    /// sample, where it usually still is), if it was present.
    #[inline]
    pub(super) fn av_at(&self, id: u64, hint: usize) -> Option<f64> {
        if self.av_id.get(hint) == Some(&id) {
            return Some(self.av_y[hint]);
        }
        self.av_id
            .iter()
            .position(|&x| x == id)
            .map(|k| self.av_y[k])
    }

    /// Label j's position on an open road: L once it has left, 0 while it waits in the
    /// queue, and before it arrived upstream of the road as if the first cell's density went on
    /// upstream, x = -(k_j - A) / rho_0 (0 on an empty first cell).
    #[inline]
    pub(super) fn at(&self, j: i64, lat: &Lattice) -> f64 {
        if j < self.first {
            lat.length
        } else if j < self.first + self.pos.len() as i64 {
            self.pos[(j - self.first) as usize]
        } else {
            let k = lat.label(j);
            if k <= self.arrived || self.rho0 <= 0.0 {
                0.0
            } else {
                -(k - self.arrived) / self.rho0
            }
        }
    }
}
