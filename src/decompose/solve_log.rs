//! Per-solve iteration record of the decomposition solvers: objective and step curves,
//! stop reason (named `solve_log`, not `log`, so it does not shadow the `log` crate).

use crate::math::Real;
use serde::Serialize;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// Ran the requested number of iterations.
    IterationLimit,
    /// The step fell below the tolerance.
    Converged,
    /// The objective increased on consecutive iterations or became non-finite.
    Diverged,
    /// Not iterative (linear blending).
    Direct,
}

#[derive(Clone, Debug, Serialize)]
pub struct SolveLog {
    pub solver: String,
    pub iterations: usize,
    /// Objective `½‖Kx − b‖²` of each iterate `x_0 … x_n` (the solver's own system).
    pub objective: Vec<Real>,
    /// RMS change of the display images per iteration.
    pub step_rms: Vec<Real>,
    pub stop_reason: StopReason,
    /// First iteration at which divergence was detected.
    pub diverged_at: Option<usize>,
    pub alpha: Option<Real>,
    pub alpha_hat: Option<Real>,
    pub precompute_s: Real,
    pub iterate_s: Real,
    /// Objective entries before this index are not checked for monotonicity
    /// (blur-gradient steps minimise a different objective).
    #[serde(skip)]
    pub check_from: usize,
    /// Whether the method is a descent method on the objective (Jacobi below the bound,
    /// projected gradient). ADMM is not: there only non-finite values or an objective
    /// beyond ten times the starting one count as divergence.
    #[serde(skip)]
    pub expect_descent: bool,
}

impl SolveLog {
    pub fn new(solver: &str) -> Self {
        SolveLog {
            solver: solver.to_string(),
            iterations: 0,
            objective: Vec::new(),
            step_rms: Vec::new(),
            stop_reason: StopReason::IterationLimit,
            diverged_at: None,
            alpha: None,
            alpha_hat: None,
            precompute_s: 0.0,
            iterate_s: 0.0,
            check_from: 0,
            expect_descent: true,
        }
    }

    /// Record the objective of the current iterate; returns true when divergence is
    /// detected: a non-finite value, or any increase beyond rounding. For α below the
    /// strict bound 2α̂ projected Jacobi is a descent method (the descent lemma with the
    /// Λ/α metric), so an increase means the step is too long.
    pub fn push_objective(&mut self, value: Real) -> bool {
        self.objective.push(value);
        let n = self.objective.len();
        let scale = self.objective[0].abs().max(Real::MIN_POSITIVE);
        let blown =
            !self.expect_descent && value > 10.0 * self.objective[0].abs().max(Real::MIN_POSITIVE);
        let rises = self.expect_descent
            && n >= 2
            && n - 2 >= self.check_from
            && self.objective[n - 1] > self.objective[n - 2] * (1.0 + 1e-9) + 1e-12 * scale;
        let diverged = !value.is_finite() || rises || blown;
        if diverged && self.diverged_at.is_none() {
            self.diverged_at = Some(n - 1);
        }
        diverged
    }

    /// Record one iteration's RMS step; returns true (and marks the solve converged)
    /// when it fell below `tolerance`.
    pub fn record_step(&mut self, step: Real, tolerance: Real) -> bool {
        self.step_rms.push(step);
        self.iterations += 1;
        if step < tolerance {
            self.stop_reason = StopReason::Converged;
            return true;
        }
        false
    }
}
