//! Helpers shared by the integration tests: Riemann-problem scenarios and exact references.
#![allow(dead_code)]

use sim::flux::Greenshields;
use sim::riemann::ConstrainedRiemann;
use sim::{Scenario, Simulation};

/// A Riemann problem on [0, 1] with the jump at `x0`, optionally an AV there.
pub struct Riemann {
    pub rl: f64,
    pub rr: f64,
    pub x0: f64,
    pub t_end: f64,
    /// (alpha, V) of an AV starting at x0.
    pub av: Option<(f64, f64)>,
}

/// Result of one numerical run against the exact solution.
pub struct Run {
    pub l1: f64,
    /// The numerical densities at t_end.
    pub rho: Vec<f64>,
    pub av_position: Option<f64>,
    pub exact_av_position: Option<f64>,
    pub dx: f64,
}

impl Riemann {
    pub fn scenario(&self, cells: usize) -> Scenario {
        let mut text = format!(
            "name = \"riemann\"\n[road]\nlength = 1.0\ncells = {cells}\nboundary = \"open\"\n\
             [initial]\nsegments = [ {{ from = 0.0, to = {x0}, rho = {rl} }}, {{ from = {x0}, to = 1.0, rho = {rr} }} ]\n\
             [time]\nhorizon = {t}\ncfl = 0.9\n",
            x0 = self.x0,
            rl = self.rl,
            rr = self.rr,
            t = self.t_end
        );
        if let Some((alpha, v)) = self.av {
            text.push_str(&format!(
                "[[av]]\nposition = {}\nalpha = {alpha}\nspeed = {v}\n",
                self.x0
            ));
        }
        Scenario::from_toml_str(&text, "riemann-test").unwrap()
    }

    pub fn run(&self, cells: usize) -> Run {
        let sc = self.scenario(cells);
        let mut sim = Simulation::new(&sc, 0);
        let n = sc.episode_steps() as usize * sc.substeps();
        for _ in 0..n {
            sim.substep();
        }
        assert!(
            (sim.time() - self.t_end).abs() < 1e-9,
            "{} vs {}",
            sim.time(),
            self.t_end
        );
        let (alpha, v) = self.av.unwrap_or((0.5, 1.0));
        let exact = ConstrainedRiemann::new(Greenshields::NORMALIZED, alpha, self.rl, self.rr, v);
        let dx = 1.0 / cells as f64;
        let mut ex = vec![0.0; cells];
        exact.cell_averages(self.x0, self.t_end, 0.0, dx, &mut ex);
        let l1 = sim
            .density()
            .iter()
            .zip(&ex)
            .map(|(a, b)| (a - b).abs())
            .sum::<f64>()
            * dx;
        Run {
            l1,
            rho: sim.density().to_vec(),
            av_position: self.av.map(|_| sim.av_positions()[0]),
            exact_av_position: self.av.map(|_| self.x0 + exact.av_speed * self.t_end),
            dx,
        }
    }
}

/// Observed orders log2(e_k / e_{k+1}) of a refinement sequence.
pub fn orders(errors: &[f64]) -> Vec<f64> {
    errors.windows(2).map(|w| (w[0] / w[1]).log2()).collect()
}
