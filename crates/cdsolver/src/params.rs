//! Integration and contact-law parameters of a run. Every field is
//! documented with its unit and default; the defaults are the reference
//! ("paper") values of SPEC.md section 1.

use serde::{Deserialize, Serialize};

use crate::error::{finite, non_negative, positive, CdError, Result};

/// Where cohesion acts (SPEC.md section 2, "bonds with memory").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum CohesionModel {
    /// A pair bonds when it closes (predicted gap <= 0), stays cohesive while
    /// its predicted gap stays below `keep_distance` and until the solve
    /// leaves it at the tensile limit and opening. The default.
    #[default]
    Bond,
    /// Cohesive wherever the predicted gap is below `cohesion_range`.
    Range,
    /// Only pairs bonded in the step where cohesion is switched on; a broken
    /// bond stays broken and new contacts never bond.
    Irreversible,
}

/// The Coulomb cone used with cohesion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum FrictionCone {
    /// |R_t| <= mu (R_n + h F_c): the cone shifted by the cohesion. The default.
    #[default]
    Shifted,
    /// |R_t| <= mu max(R_n, 0): friction only from compression.
    Unshifted,
}

/// The order in which the NLGS sweeps the contacts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SweepOrder {
    /// Contacts in key order (i, j): consecutive updates share bodies,
    /// which stalls the loop on memory dependencies.
    Natural,
    /// Round-robin over blocks of the key order, so that consecutive
    /// updates touch distant bodies. The default.
    #[default]
    Interleaved,
    /// A fresh random permutation each step (seeded, so deterministic).
    Random,
    /// Interleaved order forward, then backward (symmetric Gauss-Seidel).
    ForwardBackward,
    /// The parallel sweep's order at 2 threads, also at 1: four vertical
    /// bands of grains (by x), the even bands then the odd ones, each
    /// band's contacts interleaved. `threads = 1` and `threads = 2` give
    /// the same bits; k > 2 threads sweep 2k bands (other bits).
    Banded,
}

/// Which broad phase finds candidate pairs. Results do not depend on it
/// (contacts are kept in key order), only the cost does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum BroadPhaseKind {
    /// parry2d's bounding-volume hierarchy. The default.
    #[default]
    Bvh,
    /// A uniform cell grid.
    Grid,
}

/// Parameters of the time stepping and of the contact laws.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Parameters {
    /// Time step h, in seconds. Default 2e-4.
    pub dt: f64,
    /// Theta of the Moreau-Jean scheme, in (0, 1]. Default 0.5.
    pub theta: f64,
    /// Gravity, in m/s^2. Default (0, -9.81).
    pub gravity: [f64; 2],
    /// Coulomb micro friction mu for every contact. Default 0.2.
    pub friction: f64,
    /// Normal restitution e_n in [0, 1] (Newton's law). Default 0.
    pub restitution: f64,
    /// Granular Bond number B: F_c = B m_ij |g|. Default 0.
    pub bond_number: f64,
    /// Where cohesion acts. Default `bond`.
    pub cohesion: CohesionModel,
    /// Friction cone with cohesion. Default `shifted`.
    pub cone: FrictionCone,
    /// Predicted gap below which a bonded pair stays cohesive, in metres. Default 1e-6.
    pub keep_distance: f64,
    /// Predicted gap below which a pair is cohesive with `cohesion = "range"`, in metres. Default 0.
    pub cohesion_range: f64,
    /// Pairs whose predicted gap is below this enter the solve, in metres.
    /// Default 2.5e-4 (0.05 d for the reference grains).
    pub alert_distance: f64,
    /// Verlet margin of the broad phase: candidate pairs are recomputed when a
    /// grain has moved more than this, in metres. Default 1e-3 (0.2 d): in a
    /// failing step, half the rebuilds of 0.1 d for a sixth more candidate
    /// pairs. It changes the speed only, never the contacts (the narrow
    /// phase keeps exactly the pairs within the alert distance).
    pub verlet_margin: f64,
    /// Convergence tolerance of the NLGS (quadratic-mean test). Default 1.666e-4.
    pub tolerance: f64,
    /// Sweeps between two convergence checks. Default 10.
    pub check_interval: u32,
    /// Iteration cap of the NLGS. Default 5000.
    pub max_iterations: u32,
    /// Sweep order. Default `interleaved`.
    pub sweep_order: SweepOrder,
    /// Over-relaxation factor of the NLGS update, in (0, 2). Default 1.
    pub relaxation: f64,
    /// Warm-start persisting contacts with last step's impulses. Default true.
    pub warm_start: bool,
    /// Anderson acceleration of the NLGS: the number of past sweeps whose
    /// outputs are mixed (see `anderson.rs`), 0 for none, at most 8.
    /// Default 0: the energy step is the default acceleration. Naming it
    /// without `energy_interval` chooses mixing (or, at 0, the plain NLGS)
    /// and turns the energy step off ([`Parameters::choose_acceleration`]).
    /// Depth 2 every 4 sweeps was the default until session 14 (2.5x
    /// fewer sweeps per collapse step than the plain NLGS; BENCHMARKS.md,
    /// "Anderson mixing").
    pub anderson_depth: u32,
    /// Sweeps between two Anderson mixings, >= 1. Default 4.
    pub anderson_interval: u32,
    /// The energy step instead of Anderson mixing: every `energy_interval`
    /// sweeps the impulses move along the last two sweeps' increments by
    /// the combination that makes the contact velocities orthogonal to
    /// them (see `energy/`). 0 turns it off; otherwise at least 2, and
    /// `anderson_depth` must be 0 (one acceleration at a time). Default 5:
    /// against mixing, 38 % fewer sweeps over the study's collapses and
    /// 1.22x less time (session 14), the deposits as many steps to rest
    /// over 23 seeds (BENCHMARKS.md, "Session 13: the energy step" and
    /// "Session 14").
    pub energy_interval: u32,
    /// Broad phase. Default `bvh`.
    pub broad_phase: BroadPhaseKind,
    /// Largest overlap accepted in a configuration given by the user, in metres. Default 1e-6.
    pub max_initial_overlap: f64,
    /// Seed of the kernel's own random stream (random sweep order). Default 0.
    pub seed: u64,
    /// Areal density of new disks, in kg/m^2: m = rho pi r^2. Default 0.1.
    pub density: f64,
    /// Threads of the NLGS: 1 is the sequential sweep; k > 1 sweeps 2k
    /// vertical bands of grains (each thread's pair an equal share of the
    /// grains, narrow where two threads meet), the even ones in parallel
    /// then the odd ones, which is deterministic for a given k (and, with the banded
    /// sweep order, the same at 1 and 2 threads). `GRANSTEP_MAX_THREADS`
    /// (or `World::set_max_threads`) caps the threads that execute it
    /// without changing the bands or any bit. Default 1 (sweeps use one
    /// process per core instead).
    pub threads: u32,
}

impl Default for Parameters {
    fn default() -> Self {
        Parameters {
            dt: 2e-4,
            theta: 0.5,
            gravity: [0.0, -9.81],
            friction: 0.2,
            restitution: 0.0,
            bond_number: 0.0,
            cohesion: CohesionModel::Bond,
            cone: FrictionCone::Shifted,
            keep_distance: 1e-6,
            cohesion_range: 0.0,
            alert_distance: 2.5e-4,
            verlet_margin: 1e-3,
            tolerance: 1.666e-4,
            check_interval: 10,
            max_iterations: 5000,
            sweep_order: SweepOrder::Interleaved,
            relaxation: 1.0,
            warm_start: true,
            anderson_depth: 0,
            anderson_interval: 4,
            energy_interval: 5,
            broad_phase: BroadPhaseKind::Bvh,
            max_initial_overlap: 1e-6,
            seed: 0,
            density: 0.1,
            threads: 1,
        }
    }
}

impl Parameters {
    /// One acceleration at a time, chosen by the fields a table of changes
    /// names (`names(field)`), applied after the changes: naming
    /// `anderson_depth` without `energy_interval` chooses Anderson mixing,
    /// or the plain NLGS at depth 0, and turns the energy step off; naming
    /// an `energy_interval` > 0 without `anderson_depth` turns mixing off.
    /// Naming both takes both as given (both on is refused by
    /// [`Parameters::validate`]). So a table written when mixing was the
    /// default (`anderson_depth = 2`, or 0 for the plain NLGS) runs as it
    /// did then.
    pub fn choose_acceleration(&mut self, names: impl Fn(&str) -> bool) {
        match (names("anderson_depth"), names("energy_interval")) {
            (true, false) => self.energy_interval = 0,
            (false, true) if self.energy_interval > 0 => self.anderson_depth = 0,
            _ => {}
        }
    }

    /// Checks every field, naming the first one out of its domain.
    pub fn validate(&self) -> Result<()> {
        positive("dt", self.dt)?;
        if !(self.theta.is_finite() && self.theta > 0.0 && self.theta <= 1.0) {
            return Err(CdError::invalid("theta", self.theta, "a number in (0, 1]"));
        }
        finite("gravity[0]", self.gravity[0])?;
        finite("gravity[1]", self.gravity[1])?;
        non_negative("friction", self.friction)?;
        if !(self.restitution.is_finite() && (0.0..=1.0).contains(&self.restitution)) {
            return Err(CdError::invalid(
                "restitution",
                self.restitution,
                "a number in [0, 1]",
            ));
        }
        non_negative("bond_number", self.bond_number)?;
        non_negative("keep_distance", self.keep_distance)?;
        finite("cohesion_range", self.cohesion_range)?;
        positive("alert_distance", self.alert_distance)?;
        non_negative("verlet_margin", self.verlet_margin)?;
        positive("tolerance", self.tolerance)?;
        if self.check_interval == 0 {
            return Err(CdError::invalid("check_interval", 0, "an integer >= 1"));
        }
        if self.max_iterations == 0 {
            return Err(CdError::invalid("max_iterations", 0, "an integer >= 1"));
        }
        if !(self.relaxation.is_finite() && self.relaxation > 0.0 && self.relaxation < 2.0) {
            return Err(CdError::invalid(
                "relaxation",
                self.relaxation,
                "a number in (0, 2)",
            ));
        }
        if self.anderson_depth > crate::anderson::MAX_DEPTH {
            return Err(CdError::invalid(
                "anderson_depth",
                self.anderson_depth,
                format!("an integer in [0, {}]", crate::anderson::MAX_DEPTH),
            ));
        }
        if self.anderson_interval == 0 {
            return Err(CdError::invalid("anderson_interval", 0, "an integer >= 1"));
        }
        if self.energy_interval == 1 {
            return Err(CdError::invalid(
                "energy_interval",
                1,
                "0 (off) or an integer >= 2 (the step needs two sweeps' increments)",
            ));
        }
        if self.energy_interval > 0 && self.anderson_depth > 0 {
            return Err(CdError::invalid(
                "anderson_depth",
                self.anderson_depth,
                format!(
                    "0 with energy_interval = {} (one acceleration at a time: \
                     anderson_depth = 0 for the energy step, energy_interval = 0 for mixing)",
                    self.energy_interval
                ),
            ));
        }
        non_negative("max_initial_overlap", self.max_initial_overlap)?;
        positive("density", self.density)?;
        if self.threads == 0 || self.threads > 1024 {
            return Err(CdError::invalid(
                "threads",
                self.threads,
                "an integer in [1, 1024]",
            ));
        }
        if self.keep_distance >= self.alert_distance {
            return Err(CdError::invalid(
                "keep_distance",
                self.keep_distance,
                format!("a distance below alert_distance = {}", self.alert_distance),
            ));
        }
        if self.cohesion == CohesionModel::Range && self.cohesion_range >= self.alert_distance {
            return Err(CdError::invalid(
                "cohesion_range",
                self.cohesion_range,
                format!("a distance below alert_distance = {}", self.alert_distance),
            ));
        }
        Ok(())
    }

    /// |g|, the gravity that sets the cohesion threshold F_c = B m_ij |g|.
    pub fn gravity_norm(&self) -> f64 {
        self.gravity[0].hypot(self.gravity[1])
    }
}
