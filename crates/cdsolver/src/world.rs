//! The world: bodies, walls, contacts and parameters, and the time step that
//! reads like the algorithm of SPEC.md section 2.

use std::time::Instant;

use rand::SeedableRng;
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};

use crate::bands::BandPartition;
use crate::bodies::BodySet;
use crate::broad_phase::BroadPhase;
use crate::contacts::{split_key, ContactSet};
use crate::error::{finite, non_negative, CdError, Result};
use crate::fork;
use crate::integrator::{self, StepScratch};
use crate::laws;
use crate::narrow_phase;
use crate::narrow_phase::NarrowPart;
use crate::nlgs::{
    private_immovables, Nlgs, SolveSettings, SolverBody, SolverContact, PADDING, PADDING_SLOTS,
};
use crate::params::{CohesionModel, Parameters, SweepOrder};
use crate::walls::WallSet;

/// What one step did: the per-step record of a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StepReport {
    /// Index of the step (1 for the first step of the world).
    pub step: u64,
    /// Time at the end of the step, in seconds.
    pub time: f64,
    /// Contacts within the alert distance.
    pub contacts: usize,
    /// NLGS sweeps.
    pub iterations: u32,
    /// Final quadratic-mean residual of the convergence test.
    pub residual: f64,
    /// Whether the NLGS met its tolerance before the iteration cap.
    pub converged: bool,
    /// Largest overlap at the end of the step, in metres.
    pub max_overlap: f64,
    /// Largest overlap over the mean diameter.
    pub max_overlap_d: f64,
    /// Kinetic energy at the end of the step, in joules per metre of depth.
    pub kinetic_energy: f64,
    /// Cohesive contacts in this step.
    pub cohesive: usize,
    /// Bonds broken in this step.
    pub bonds_broken: usize,
    /// Wall time of detection (prediction, broad and narrow phase, set-up), in seconds.
    pub detect_seconds: f64,
    /// Wall time of the NLGS, in seconds.
    pub solve_seconds: f64,
    /// At more than one thread: whether this step's stages around the
    /// NLGS ran on the calling thread alone ([`fork::StagePlan`]'s trial
    /// or choice), not in parts on the pool.
    #[serde(default)]
    pub stages_on_one_thread: bool,
    /// At more than one thread: whether this step's bands were swept in
    /// turn on the calling thread (the sweep plan's trial or choice).
    #[serde(default)]
    pub sweeps_on_one_thread: bool,
}

/// The exact, serialisable state of a world: what a checkpoint holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorldState {
    pub params: Parameters,
    pub bodies: BodySet,
    pub walls: WallSet,
    /// Last step's contacts: the warm-start store and the bond memory.
    pub contacts: ContactSet,
    /// Simulated time, in seconds: always [`clock_time`] of the two
    /// fields below and `step_index` (kept for readers of the state).
    pub time: f64,
    /// Steps done.
    pub step_index: u64,
    /// The time at which the clock was last set (0 for a new world).
    pub clock_origin: f64,
    /// The step index at which the clock was last set (or `dt` changed).
    pub clock_origin_step: u64,
    /// The kernel's random stream (random sweep order).
    pub rng: Pcg64,
    /// An irreversible run has switched cohesion on: no new bond may form.
    pub bonds_frozen: bool,
}

impl WorldState {
    /// Why this state would make the kernel index out of bounds, if it
    /// would: unequal array lengths, contact keys naming missing bodies or
    /// walls or out of increasing order, invalid parameters. A checkpoint's
    /// CRC catches corruption; this catches a forged or mismatched file.
    pub fn inconsistency(&self) -> Option<String> {
        if let Err(e) = self.params.validate() {
            return Some(e.to_string());
        }
        let b = &self.bodies;
        let n = b.len();
        let lengths = [
            b.y.len(),
            b.theta.len(),
            b.vx.len(),
            b.vy.len(),
            b.omega.len(),
            b.radius.len(),
            b.mass.len(),
            b.inv_mass.len(),
            b.inv_inertia.len(),
            b.fixed.len(),
        ];
        if lengths.iter().any(|&l| l != n) {
            return Some(format!("body arrays of unequal lengths ({n}, {lengths:?})"));
        }
        let c = &self.contacts;
        let m = c.len();
        let lengths = [
            c.nx.len(),
            c.ny.len(),
            c.gap.len(),
            c.normal_impulse.len(),
            c.tangent_impulse.len(),
            c.cohesion_threshold.len(),
            c.bonded.len(),
        ];
        if lengths.iter().any(|&l| l != m) {
            return Some(format!(
                "contact arrays of unequal lengths ({m}, {lengths:?})"
            ));
        }
        if !self.clock_origin.is_finite() || self.clock_origin_step > self.step_index {
            return Some(format!(
                "clock origin {} at step {} after step {}",
                self.clock_origin, self.clock_origin_step, self.step_index
            ));
        }
        let walls = self.walls.len();
        for (a, &key) in c.key.iter().enumerate() {
            let (i, j, wall) = split_key(key);
            let (i, j) = (i as usize, j as usize);
            let ok = i < n && if wall { j < walls } else { i < j && j < n };
            if !ok || (a > 0 && c.key[a - 1] >= key) {
                return Some(format!("contact {a} (key {key:#x}) names no valid pair"));
            }
        }
        None
    }
}

/// A contact as reported to users: mean forces over the last step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactForce {
    pub i: usize,
    /// The other disk, or the wall index when `wall`.
    pub j: usize,
    pub wall: bool,
    /// Mean normal force R_n / h, in N (positive: compression).
    pub normal_force: f64,
    /// Mean tangential force R_t / h, in N.
    pub tangent_force: f64,
    /// Predicted gap of the last step, in metres.
    pub gap: f64,
    pub nx: f64,
    pub ny: f64,
    pub bonded: bool,
}

/// How the last step's contacts were laid out for the parallel sweep.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ParallelLayout {
    /// Bands (0 when sequential).
    pub bands: usize,
    /// Threads that swept them (1: in turn, on the calling thread; 0 when
    /// sequential): the `threads` parameter, or fewer under a cap.
    pub threads: usize,
    /// Rows of the seam, swept by one thread alone.
    pub seam_rows: usize,
    /// Body slots two bands of one phase would both touch: must be 0 at
    /// `threads > 1` (at 1 thread, in the banded order, the bands are swept
    /// in turn and the immovable bodies are not copied: the count then only
    /// describes the layout).
    pub conflicts: usize,
    /// Grains the rows of two threads both touch (in different phases).
    pub shared: usize,
    /// Of those, the ones outside the chunks prefetched before each phase
    /// (0 when the layout does what it says).
    pub shared_unprefetched: usize,
    /// Slots the rows of the even bands touch outside the slots their pair
    /// of bands combines after a mixing ([`crate::nlgs::Nlgs::pair_slots`]):
    /// must be 0 at `threads > 1`, as a thread goes from its combination
    /// to the next sweep's even bands without a barrier.
    pub unowned: usize,
}

/// A 2D world of rigid disks and walls in contact dynamics.
pub struct World {
    state: WorldState,
    broad: BroadPhase,
    scratch: StepScratch,
    next: ContactSet,
    cohesive: Vec<bool>,
    /// The solver rows in key order, before the permutation to sweep order.
    rows_by_key: Vec<SolverContact>,
    nlgs: Nlgs,
    /// The bands of the parallel NLGS (see [`BandPartition::partition`]).
    bands: BandPartition,
    /// The narrow phase's parts, one per thread: part 0 is swapped with
    /// `next` for the step, the others are appended to it.
    narrow_parts: Vec<NarrowPart>,
    /// Scratch of the store: each contact's row in sweep order, and each
    /// part's cohesive and broken counts.
    row_of_key: Vec<u32>,
    store_counts: Vec<(usize, usize)>,
    validated: bool,
    mean_diameter: f64,
    /// The most threads the parallel NLGS may use ([`World::set_max_threads`]);
    /// None: `GRANSTEP_MAX_THREADS`, else the `threads` parameter.
    max_threads: Option<u32>,
    /// At more than one thread: the stages around the NLGS in parts or on
    /// the calling thread, whichever is faster here (the same bits).
    /// (This step's choice is `nlgs.serial_setup`, which the solve's set-up
    /// reads too.)
    stage_plan: fork::StagePlan,
    /// At more than one thread: the bands swept by the threads or in turn
    /// on the calling thread (the same bits), whichever sweeps faster
    /// here. Its trial goes by pairs of steps, the stage plan's by single
    /// steps, so that each sees the other's two ways equally often.
    sweep_plan: fork::StagePlan,
}

/// The environment variable that caps the threads a run uses (see
/// [`World::set_max_threads`]).
pub const MAX_THREADS_ENV: &str = "GRANSTEP_MAX_THREADS";

/// The cap on threads read from [`MAX_THREADS_ENV`]'s value: None when
/// unset or empty, an error naming the variable for anything but an
/// integer >= 1.
pub fn max_threads_from_env(value: Option<&str>) -> Result<Option<u32>> {
    match value.map(str::trim) {
        None | Some("") => Ok(None),
        Some(v) => match v.parse::<u32>() {
            Ok(n) if n >= 1 => Ok(Some(n)),
            _ => Err(CdError::invalid(
                MAX_THREADS_ENV,
                format!("{v:?}"),
                "an integer >= 1: the most threads a run may use",
            )),
        },
    }
}

/// The time `steps` steps of `dt` after `origin`.
///
/// Counted from the step number rather than summed step by step: a sum of
/// `dt` drifts (0.98999999999992 after 9900 steps of 1e-4 s, frames at
/// 0.0020000000000000005 s). When `1/dt` is a whole number N of steps per
/// second, the elapsed time is `steps / N`, the double nearest to the
/// decimal time, so that a frame every 10 steps of 1e-4 s reads 0.002.
pub fn clock_time(origin: f64, steps: u64, dt: f64) -> f64 {
    let per_second = (1.0 / dt).round();
    let k = steps as f64;
    let whole = per_second >= 1.0 && (per_second * dt - 1.0).abs() <= 4.0 * f64::EPSILON;
    origin + if whole { k / per_second } else { k * dt }
}

impl World {
    /// An empty world with these parameters.
    pub fn new(params: Parameters) -> Result<Self> {
        params.validate()?;
        let rng = Pcg64::seed_from_u64(params.seed);
        Ok(Self::from_state(WorldState {
            params,
            bodies: BodySet::default(),
            walls: WallSet::default(),
            contacts: ContactSet::default(),
            time: 0.0,
            step_index: 0,
            clock_origin: 0.0,
            clock_origin_step: 0,
            rng,
            bonds_frozen: false,
        }))
    }

    /// A world continuing exactly from `state`.
    pub fn from_state(state: WorldState) -> Self {
        let broad = BroadPhase::new(state.params.broad_phase, state.params.verlet_margin);
        let mean_diameter = state.bodies.mean_diameter();
        World {
            state,
            broad,
            scratch: StepScratch::default(),
            next: ContactSet::default(),
            cohesive: Vec::new(),
            rows_by_key: Vec::new(),
            nlgs: Nlgs::default(),
            bands: BandPartition::default(),
            narrow_parts: Vec::new(),
            row_of_key: Vec::new(),
            store_counts: Vec::new(),
            validated: true,
            mean_diameter,
            max_threads: None,
            stage_plan: fork::StagePlan::default(),
            sweep_plan: fork::StagePlan::with_stride(2),
        }
    }

    /// Caps the threads the parallel NLGS uses at `n` (None: the
    /// `GRANSTEP_MAX_THREADS` environment variable if set, else no cap).
    /// The `threads` parameter sets the partition into `2 x threads` bands,
    /// which sets the results; the cap only sets how many threads sweep
    /// them (each a run of consecutive band pairs), so a run keeps its bits
    /// on a machine with fewer cores, and a run capped at one thread sweeps
    /// the bands in turn. Not part of the state: a checkpoint does not
    /// carry it.
    pub fn set_max_threads(&mut self, n: Option<u32>) -> Result<()> {
        if n == Some(0) {
            return Err(CdError::invalid(
                "max_threads",
                0,
                "an integer >= 1, or none for the `threads` parameter",
            ));
        }
        self.max_threads = n;
        Ok(())
    }

    /// The threads that sweep this step's bands: the `threads` parameter,
    /// capped by [`World::set_max_threads`] or `GRANSTEP_MAX_THREADS`.
    fn executing_threads(&self) -> Result<usize> {
        let cap = match self.max_threads {
            Some(n) => Some(n),
            None => max_threads_from_env(std::env::var(MAX_THREADS_ENV).ok().as_deref())?,
        };
        Ok(self.state.params.threads.min(cap.unwrap_or(u32::MAX)) as usize)
    }

    /// The exact state (for checkpoints).
    pub fn state(&self) -> &WorldState {
        &self.state
    }

    /// Parameters of the run.
    pub fn params(&self) -> &Parameters {
        &self.state.params
    }

    /// Replaces the parameters (validated; the broad phase is rebuilt).
    pub fn set_params(&mut self, params: Parameters) -> Result<()> {
        params.validate()?;
        self.broad = BroadPhase::new(params.broad_phase, params.verlet_margin);
        if params.dt != self.state.params.dt {
            // The steps to come are of another length: count them from now.
            self.state.clock_origin = self.state.time;
            self.state.clock_origin_step = self.state.step_index;
        }
        self.state.params = params;
        Ok(())
    }

    /// Sets the Bond number B for the next steps.
    pub fn set_bond_number(&mut self, bond: f64) -> Result<()> {
        non_negative("bond_number", bond)?;
        self.state.params.bond_number = bond;
        Ok(())
    }

    /// The disks.
    pub fn bodies(&self) -> &BodySet {
        &self.state.bodies
    }

    /// The walls.
    pub fn walls(&self) -> &WallSet {
        &self.state.walls
    }

    /// Last step's contacts.
    pub fn contacts(&self) -> &ContactSet {
        &self.state.contacts
    }

    /// Simulated time, in seconds.
    pub fn time(&self) -> f64 {
        self.state.time
    }

    /// Resets the clock (a collapse starts at t = 0 from a deposit).
    pub fn set_time(&mut self, time: f64) -> Result<()> {
        self.state.time = finite("time", time)?;
        self.state.clock_origin = time;
        self.state.clock_origin_step = self.state.step_index;
        Ok(())
    }

    /// Steps done since the world was created.
    pub fn step_index(&self) -> u64 {
        self.state.step_index
    }

    /// Mean diameter of the moving disks, in metres.
    pub fn mean_diameter(&self) -> f64 {
        if self.mean_diameter.is_nan() {
            return self.state.bodies.mean_diameter();
        }
        self.mean_diameter
    }

    /// Adds a disk of the parameters' density at rest; returns its index.
    pub fn add_disk(&mut self, x: f64, y: f64, radius: f64, fixed: bool) -> Result<usize> {
        let density = self.state.params.density;
        let i = self.state.bodies.add_disk(x, y, radius, density, fixed)?;
        self.structure_changed();
        Ok(i)
    }

    /// Adds a half-plane wall (a point and the normal into the allowed side).
    pub fn add_wall(&mut self, point: [f64; 2], normal: [f64; 2]) -> Result<usize> {
        let w = self.state.walls.add(point, normal)?;
        self.validated = false;
        Ok(w)
    }

    /// Removes a wall; its contacts vanish at the next step.
    pub fn remove_wall(&mut self, index: usize) -> Result<()> {
        self.state.walls.remove(index)
    }

    /// Sets the velocity of a disk.
    pub fn set_velocity(&mut self, index: usize, vx: f64, vy: f64, omega: f64) -> Result<()> {
        self.state.bodies.set_velocity(index, vx, vy, omega)
    }

    /// Moves a disk (a user edit: overlaps are checked again at the next step).
    pub fn set_position(&mut self, index: usize, x: f64, y: f64) -> Result<()> {
        self.state.bodies.check_index(index)?;
        self.state.bodies.x[index] = finite("x", x)?;
        self.state.bodies.y[index] = finite("y", y)?;
        self.structure_changed();
        Ok(())
    }

    /// Keeps only the disks for which `keep` is true (e.g. to trim a deposit);
    /// the warm-start store is dropped.
    pub fn retain_disks(&mut self, keep: &[bool]) -> Result<()> {
        if keep.len() != self.state.bodies.len() {
            return Err(CdError::invalid(
                "keep",
                keep.len(),
                format!("one flag per disk ({})", self.state.bodies.len()),
            ));
        }
        let order: Vec<usize> = (0..keep.len()).filter(|&i| keep[i]).collect();
        self.state.bodies.permute(&order);
        self.state.contacts.clear();
        self.structure_changed();
        Ok(())
    }

    fn structure_changed(&mut self) {
        self.validated = false;
        self.broad.invalidate();
        // Recomputed lazily (at the next step), so adding N disks stays O(N).
        self.mean_diameter = f64::NAN;
    }

    /// Reorders the disks by `order` (new disk k is old disk `order[k]`),
    /// remapping the contact store so the run continues unchanged.
    pub fn renumber(&mut self, order: &[usize]) -> Result<()> {
        let n = self.state.bodies.len();
        let mut inverse = vec![usize::MAX; n];
        if order.len() != n {
            return Err(CdError::invalid(
                "order",
                order.len(),
                format!("a permutation of {n} disks"),
            ));
        }
        for (k, &o) in order.iter().enumerate() {
            if o >= n || inverse[o] != usize::MAX {
                return Err(CdError::invalid(
                    "order",
                    o,
                    format!("a permutation of {n} disks"),
                ));
            }
            inverse[o] = k;
        }
        self.state.bodies.permute(order);
        let old = std::mem::take(&mut self.state.contacts);
        let mut rows: Vec<(u64, usize)> = (0..old.len())
            .map(|a| {
                let (i, j, wall) = split_key(old.key[a]);
                let ni = inverse[i as usize] as u32;
                let key = if wall {
                    crate::contacts::wall_key(ni, j)
                } else {
                    let nj = inverse[j as usize] as u32;
                    crate::contacts::disk_key(ni.min(nj), ni.max(nj))
                };
                (key, a)
            })
            .collect();
        rows.sort_unstable();
        let mut new = ContactSet::default();
        for (key, a) in rows {
            let (i, _, wall) = split_key(old.key[a]);
            // The normal points from j to i: flip it when the pair's order flipped.
            let flip = !wall && (split_key(key).0 != inverse[i as usize] as u32);
            let s = if flip { -1.0 } else { 1.0 };
            new.push(key, s * old.nx[a], s * old.ny[a], old.gap[a]);
            let b = new.len() - 1;
            // Seen from the other body both n and t flip, so R_n and R_t keep their values.
            new.normal_impulse[b] = old.normal_impulse[a];
            new.tangent_impulse[b] = old.tangent_impulse[a];
            new.cohesion_threshold[b] = old.cohesion_threshold[a];
            new.bonded[b] = old.bonded[a];
        }
        self.state.contacts = new;
        self.broad.invalidate();
        Ok(())
    }

    /// Advances the world by one time step.
    pub fn step(&mut self) -> Result<StepReport> {
        self.state.params.validate()?;
        if !self.validated {
            self.check_configuration()?;
        }
        if self.mean_diameter.is_nan() {
            self.mean_diameter = self.state.bodies.mean_diameter();
        }
        let executing = self.executing_threads()?;
        let start = Instant::now();
        self.keep_pool(executing);
        self.nlgs.serial_setup = self.nlgs.pool.is_some() && self.stage_plan.serial_now();
        self.nlgs.serial_sweeps = self.nlgs.pool.is_some() && self.sweep_plan.serial_now();
        integrator::predict(&self.state.bodies, &self.state.params, &mut self.scratch);
        self.detect_contacts();
        self.prepare_solver();
        let solve_start = Instant::now();
        let stats = self.solve();
        let solve_seconds = solve_start.elapsed().as_secs_f64();
        let (cohesive, broken) = self.store_impulses_and_bonds();
        integrator::finish(&mut self.state.bodies, &self.state.params, &self.scratch);
        self.state.step_index += 1;
        self.state.time = clock_time(
            self.state.clock_origin,
            self.state.step_index - self.state.clock_origin_step,
            self.state.params.dt,
        );
        if self.state.params.cohesion == CohesionModel::Irreversible
            && self.state.params.bond_number > 0.0
        {
            self.state.bonds_frozen = true;
        }
        self.check_finite()?;
        let max_overlap = self.max_overlap();
        let total = start.elapsed().as_secs_f64();
        if self.nlgs.pool.is_some() {
            // The stages it chooses for: all but the sweeps.
            self.stage_plan
                .record(total - solve_seconds + self.nlgs.setup_seconds);
            // The sweeps by the sweep: their count changes from step to step.
            let sweeps = (solve_seconds - self.nlgs.setup_seconds).max(0.0);
            self.sweep_plan
                .record(sweeps / f64::from(stats.iterations.max(1)));
        }
        Ok(StepReport {
            step: self.state.step_index,
            time: self.state.time,
            contacts: self.state.contacts.len(),
            iterations: stats.iterations,
            residual: stats.residual,
            converged: stats.converged,
            max_overlap,
            max_overlap_d: if self.mean_diameter > 0.0 {
                max_overlap / self.mean_diameter
            } else {
                0.0
            },
            kinetic_energy: self.state.bodies.kinetic_energy(),
            cohesive,
            bonds_broken: broken,
            detect_seconds: total - solve_seconds,
            solve_seconds,
            stages_on_one_thread: self.nlgs.serial_setup,
            sweeps_on_one_thread: self.nlgs.serial_sweeps,
        })
    }

    /// Stage 1: candidate pairs on q_p (broad phase), then the contacts
    /// within the alert distance (narrow phase), inheriting last step's
    /// impulses and bonds.
    fn detect_contacts(&mut self) {
        let p = &self.state.params;
        let b = &self.state.bodies;
        let s = &self.scratch;
        let pool = self.nlgs.stage_pool();
        self.broad.update_on(
            pool,
            &s.pred_x,
            &s.pred_y,
            &b.radius,
            &b.fixed,
            p.alert_distance,
        );
        // One part per thread, each a range of disks of near-equal
        // candidate pairs, inheriting from the whole of last step's store.
        let k = fork::part_count(pool, b.len());
        let parts = &mut self.narrow_parts;
        parts.resize_with(k, NarrowPart::default);
        std::mem::swap(&mut self.next, &mut parts[0].contacts);
        let (broad, walls, previous) = (&self.broad, &self.state.walls, &self.state.contacts);
        fork::for_each_part(pool, parts[..k].iter_mut(), |t, part| {
            narrow_phase::detect(
                &s.pred_x,
                &s.pred_y,
                &b.radius,
                &b.fixed,
                broad,
                walls,
                p.alert_distance,
                broad.rows_of_part(k, t),
                &mut part.contacts,
                &mut part.near_walls,
            );
            part.contacts.inherit(previous, p.warm_start);
        });
        std::mem::swap(&mut self.next, &mut parts[0].contacts);
        for part in &parts[1..k] {
            self.next.append(&part.contacts);
        }
        std::mem::swap(&mut self.next, &mut self.state.contacts);
    }

    /// Stage 2: the solver rows in sweep order: Delassus blocks, cohesion
    /// thresholds, velocity shifts, warm-start impulses.
    fn prepare_solver(&mut self) {
        let threads = self.state.params.threads as usize;
        let order = self.state.params.sweep_order;
        // The banded order is the 2-thread layout, also at 1 thread.
        let band_threads = if order == SweepOrder::Banded {
            threads.max(2)
        } else {
            threads
        };
        // With bands, each band's rows are interleaved on their own (from
        // key order, see BandPartition::partition).
        let interleaved = matches!(
            order,
            SweepOrder::Interleaved | SweepOrder::ForwardBackward | SweepOrder::Banded
        );
        let first_order = if band_threads > 1 && interleaved {
            SweepOrder::Natural
        } else {
            order
        };
        self.nlgs
            .make_order(self.state.contacts.len(), first_order, &mut self.state.rng);
        // The orders make_order leaves as the key order, 0..n.
        let in_key_order = matches!(first_order, SweepOrder::Natural | SweepOrder::Banded);
        if band_threads > 1 {
            let (bodies, keys) = (&self.state.bodies, &self.state.contacts.key);
            self.bands.partition(
                band_threads,
                interleaved,
                in_key_order,
                bodies,
                keys,
                &mut self.nlgs,
            );
        } else {
            self.nlgs.band_ends.clear();
            self.nlgs.body_of_slot.clear();
            self.nlgs
                .body_of_slot
                .extend(0..self.state.bodies.len() as u32);
        }
        let p = &self.state.params;
        let b = &self.state.bodies;
        let c = &mut self.state.contacts;
        let h = p.dt;
        let g = p.gravity_norm();
        let may_form = !self.state.bonds_frozen;
        // The solver bodies, in the slot order of the layout (padding slots
        // and the wall sentinel are zero bodies), and the inverse map.
        let nlgs = &mut self.nlgs;
        nlgs.slot_of_body.clear();
        nlgs.slot_of_body.resize(b.len(), u32::MAX);
        nlgs.bodies.clear();
        for (slot, &i) in nlgs.body_of_slot.iter().enumerate() {
            if i == PADDING {
                nlgs.bodies.push(SolverBody::default());
                continue;
            }
            let i = i as usize;
            nlgs.slot_of_body[i] = slot as u32;
            let v = self.scratch.vel[i];
            nlgs.bodies.push(SolverBody {
                vx: v[0],
                vy: v[1],
                rim: v[2] * b.radius[i],
                inv_mass: b.inv_mass[i],
            });
        }
        let wall_slot = nlgs.bodies.len() as u32;
        nlgs.bodies.push(SolverBody::default()); // the wall sentinel

        // The rows in key order (a sequential pass over the contact store),
        // then permuted into sweep order.
        let bond_number = p.bond_number;
        let (cohesion, keep_distance, cohesion_range, restitution) =
            (p.cohesion, p.keep_distance, p.cohesion_range, p.restitution);
        let n = c.len();
        let pool = nlgs.pool.as_ref().filter(|_| !nlgs.serial_setup);
        let per = fork::part_len(pool, n);
        let slot_of_body = &nlgs.slot_of_body;
        let v_begin = &self.scratch.v_begin;
        let mut thresholds = std::mem::take(&mut c.cohesion_threshold);
        let c = &*c;
        let row_of_contact = |a: usize| {
            let (i, j, wall) = split_key(c.key[a]);
            let (i, j) = (i as usize, j as usize);
            let imi = b.inv_mass[i];
            let imj = if wall { 0.0 } else { b.inv_mass[j] };
            let w_nn = imi + imj;
            let cohesive = laws::is_cohesive(
                cohesion,
                c.bonded[a],
                c.gap[a],
                keep_distance,
                cohesion_range,
                may_form,
            );
            let fc = if cohesive {
                laws::cohesion_threshold(bond_number, imi, imj, g)
            } else {
                0.0
            };
            let (nx, ny) = (c.nx[a], c.ny[a]);
            let vi = v_begin[i];
            let vj = if wall { [0.0; 3] } else { v_begin[j] };
            let approach = (vi[0] - vj[0]) * nx + (vi[1] - vj[1]) * ny;
            let shift_n = laws::normal_velocity_shift(c.gap[a], approach, restitution, h);
            let ch = h * fc;
            let (rn, rt) = (c.normal_impulse[a], c.tangent_impulse[a]);
            let row = SolverContact {
                bi: slot_of_body[i],
                bj: if wall { wall_slot } else { slot_of_body[j] },
                nx,
                ny,
                inv_w_nn: if w_nn > 0.0 { 1.0 / w_nn } else { 0.0 },
                shift_n,
                cohesion_impulse: ch,
                rn_shifted: (rn + ch).max(0.0),
                rt,
            };
            (row, cohesive, fc)
        };
        // Every element below is overwritten: resizing only fills what grows.
        let by_key = &mut self.rows_by_key;
        by_key.resize(n, SolverContact::default());
        self.cohesive.resize(n, false);
        let parts = by_key
            .chunks_mut(per)
            .zip(self.cohesive.chunks_mut(per))
            .zip(thresholds.chunks_mut(per));
        fork::for_each_part(pool, parts, |t, ((rows, cohesive), fcs)| {
            let first = t * per;
            for (o, ((row, cohesive), fc)) in rows.iter_mut().zip(cohesive).zip(fcs).enumerate() {
                (*row, *cohesive, *fc) = row_of_contact(first + o);
            }
        });
        self.state.contacts.cohesion_threshold = thresholds;
        let by_key = &self.rows_by_key;
        nlgs.rows.resize(n, SolverContact::default());
        let parts = nlgs.rows.chunks_mut(per).zip(nlgs.order.chunks(per));
        fork::for_each_part(pool, parts, |_, (rows, order)| {
            for (row, &a) in rows.iter_mut().zip(order) {
                *row = by_key[a as usize];
            }
        });
        // Copies for every layout of more than one thread, swept by one
        // thread or more (a cap): the same rows and bodies either way.
        if threads > 1 {
            let n_immovable = nlgs.bodies.len() - nlgs.first_immovable;
            private_immovables(
                &mut nlgs.rows,
                &mut nlgs.bodies,
                &nlgs.band_ends,
                nlgs.first_immovable,
            );
            // Pair p: its bands' chunks, then its copy of the immovable
            // bodies and the padding before the next copy.
            let (pairs, k) = (&self.bands.pair_starts, nlgs.band_ends.len() / 2);
            let (first, len) = (nlgs.first_immovable, nlgs.bodies.len());
            let copy = |p: usize| {
                let start = if p == k {
                    len
                } else {
                    first + p * (n_immovable + PADDING_SLOTS)
                };
                start as u32
            };
            nlgs.pair_slots.clear();
            nlgs.pair_slots.extend((0..k).map(|p| {
                let bands = (pairs[p] as u32, pairs[p + 1] as u32);
                [bands, (copy(p), copy(p + 1))]
            }));
        } else if nlgs.band_ends.len() >= 2 {
            // The banded order at 1 thread: the bands' slots as at 2, and
            // the one set of immovable bodies (what the energy step sums
            // over: the bodies of the 2-thread layout but for the copies,
            // whose sums are zeros).
            let (pairs, k) = (&self.bands.pair_starts, nlgs.band_ends.len() / 2);
            let (first, len) = (nlgs.first_immovable as u32, nlgs.bodies.len() as u32);
            nlgs.pair_slots.clear();
            nlgs.pair_slots.extend((0..k).map(|p| {
                let bands = (pairs[p] as u32, pairs[p + 1] as u32);
                [bands, if p == 0 { (first, len) } else { (len, len) }]
            }));
        }
    }

    /// The pool of the step's other threads: `executing - 1` of them when
    /// the layout has bands for them (the `threads` parameter at 2 or
    /// more), else none. Kept across steps; it sweeps the bands and runs
    /// the parts of detection, set-up and store ([`fork`]).
    fn keep_pool(&mut self, executing: usize) {
        let threads = self.state.params.threads as usize;
        let executing = executing.min(threads);
        if executing <= 1 {
            self.nlgs.pool = None;
            return;
        }
        let rebuild = self
            .nlgs
            .pool
            .as_ref()
            .is_none_or(|p| p.current_num_threads() != executing - 1);
        if rebuild {
            // Another pool: what its parts cost is to be found again.
            self.stage_plan = fork::StagePlan::default();
            self.sweep_plan = fork::StagePlan::with_stride(2);
            self.nlgs.pool = rayon::ThreadPoolBuilder::new()
                .num_threads(executing - 1)
                .build()
                .ok();
        }
    }

    /// The threads the stages around the NLGS ran on at the last step: the
    /// pool's and the caller's, or 1 (one thread, or the stages on one
    /// thread by the plan's timing). What a run's recording may use
    /// between steps.
    pub fn stage_threads(&self) -> usize {
        self.nlgs
            .stage_pool()
            .map_or(1, |p| p.current_num_threads() + 1)
    }

    /// Whether the stages around the NLGS run on the calling thread alone
    /// at this world's threads, as the last timing of both ways found
    /// faster ([`fork::StagePlan`]; false at one thread).
    pub fn stages_on_one_thread(&self) -> bool {
        self.nlgs.pool.is_some() && self.stage_plan.serial()
    }

    /// Whether the bands are swept in turn on the calling thread at this
    /// world's threads, as the last timing of both ways found faster (the
    /// same bits; false at one thread).
    pub fn sweeps_on_one_thread(&self) -> bool {
        self.nlgs.pool.is_some() && self.sweep_plan.serial()
    }

    /// Stage 3: warm start, then the NLGS loop.
    fn solve(&mut self) -> crate::nlgs::SolveStats {
        let p = &self.state.params;
        let settings = SolveSettings {
            friction: p.friction,
            cone: p.cone,
            tolerance: p.tolerance,
            check_interval: p.check_interval,
            max_iterations: p.max_iterations,
            relaxation: p.relaxation,
            order: p.sweep_order,
            anderson_depth: p.anderson_depth,
            anderson_interval: p.anderson_interval,
            energy_interval: p.energy_interval,
        };
        let stats = self.nlgs.solve(&settings);
        let radius = &self.state.bodies.radius;
        for ((v, &slot), &r) in self
            .scratch
            .vel
            .iter_mut()
            .zip(&self.nlgs.slot_of_body)
            .zip(radius)
        {
            let b = &self.nlgs.bodies[slot as usize];
            // The change of rim velocity, so a grain without contacts keeps its spin exactly.
            let omega = v[2] + (b.rim - v[2] * r) / r;
            *v = [b.vx, b.vy, omega];
        }
        stats
    }

    /// Stage 4: impulses back into the contact store, and the bond memory:
    /// a cohesive pair left at the tensile limit (R~_n = 0) and opening
    /// (u~_n > 0) breaks; any other cohesive pair is bonded.
    fn store_impulses_and_bonds(&mut self) -> (usize, usize) {
        let nlgs = &self.nlgs;
        let n = nlgs.rows.len();
        let cohesive = &self.cohesive;
        // Row k (contact a): its impulses, and whether the pair is bonded
        // after the step, counted as cohesive / broken.
        let settle = |k: usize, a: usize, rn: &mut f64, rt: &mut f64, bonded: &mut bool| {
            let row = &nlgs.rows[k];
            *rn = row.rn_shifted - row.cohesion_impulse;
            *rt = row.rt;
            if !cohesive[a] {
                *bonded = false;
                return (0, 0);
            }
            let opening = nlgs.final_normal_velocity(k) > 0.0;
            let breaks = row.rn_shifted <= 0.0 && opening;
            let broken = usize::from(breaks && *bonded);
            *bonded = !breaks;
            (1, broken)
        };
        let c = &mut self.state.contacts;
        let pool = nlgs.pool.as_ref().filter(|_| !nlgs.serial_setup);
        let k = fork::part_count(pool, n);
        let add = |(c, b): (usize, usize), (ct, bt): (usize, usize)| (c + ct, b + bt);
        if k == 1 {
            // One pass in sweep order, writing the store at its rows' keys.
            return nlgs.order.iter().enumerate().fold((0, 0), |acc, (k, &a)| {
                let a = a as usize;
                let (rn, rt) = (&mut c.normal_impulse[a], &mut c.tangent_impulse[a]);
                add(acc, settle(k, a, rn, rt, &mut c.bonded[a]))
            });
        }
        // In parts, each writing a key range of the store, through each
        // contact's row.
        let row_of_key = &mut self.row_of_key;
        row_of_key.resize(n, 0);
        for (k, &a) in nlgs.order.iter().enumerate() {
            row_of_key[a as usize] = k as u32;
        }
        let per = n.div_ceil(k).max(1);
        let counts = &mut self.store_counts;
        counts.clear();
        counts.resize(k, (0, 0));
        let parts = c
            .normal_impulse
            .chunks_mut(per)
            .zip(c.tangent_impulse.chunks_mut(per))
            .zip(c.bonded.chunks_mut(per))
            .zip(counts.iter_mut());
        let row_of_key = &*row_of_key;
        fork::for_each_part(pool, parts, |t, (((rn, rt), bonded), count)| {
            let first = t * per;
            let keys = rn.iter_mut().zip(rt).zip(bonded).enumerate();
            *count = keys.fold((0, 0), |acc, (o, ((rn, rt), bonded))| {
                let a = first + o;
                add(acc, settle(row_of_key[a] as usize, a, rn, rt, bonded))
            });
        });
        counts.iter().copied().fold((0, 0), add)
    }

    fn check_finite(&self) -> Result<()> {
        let b = &self.state.bodies;
        let fields: [(&'static str, &Vec<f64>); 5] = [
            ("x", &b.x),
            ("y", &b.y),
            ("vx", &b.vx),
            ("vy", &b.vy),
            ("omega", &b.omega),
        ];
        for (what, v) in fields {
            if let Some(index) = v.iter().position(|x| !x.is_finite()) {
                return Err(CdError::NonFinite {
                    step: self.state.step_index,
                    what,
                    index,
                    value: v[index],
                });
            }
        }
        Ok(())
    }

    /// Largest overlap among last step's contacts on the current configuration, in metres.
    pub fn max_overlap(&self) -> f64 {
        let b = &self.state.bodies;
        let c = &self.state.contacts;
        let walls = &self.state.walls.walls;
        let overlap = |a: usize| {
            let (i, j, wall) = split_key(c.key[a]);
            let (i, j) = (i as usize, j as usize);
            let gap = if wall {
                walls[j].distance(b.x[i], b.y[i]) - b.radius[i]
            } else {
                // sqrt, not hypot (a diagnostic: no overflow to guard against, 3x cheaper).
                let (dx, dy) = (b.x[i] - b.x[j], b.y[i] - b.y[j]);
                (dx * dx + dy * dy).sqrt() - b.radius[i] - b.radius[j]
            };
            -gap
        };
        // In parts on the run's threads: a maximum is the same in any order.
        let n = c.len();
        let pool = self.nlgs.stage_pool();
        let mut worst = [0.0f64; 8];
        let per = n
            .div_ceil(fork::part_count(pool, n).min(worst.len()))
            .max(1);
        let parts = (0..n).step_by(per).zip(worst.iter_mut());
        fork::for_each_part(pool, parts, |_, (first, worst)| {
            *worst = (first..(first + per).min(n))
                .map(overlap)
                .fold(0.0, f64::max);
        });
        worst.into_iter().fold(0.0, f64::max)
    }

    /// Refuses a user-given configuration with overlaps beyond
    /// `max_initial_overlap`, naming the first offending pair.
    fn check_configuration(&mut self) -> Result<()> {
        let p = &self.state.params;
        let b = &self.state.bodies;
        let tol = p.max_initial_overlap;
        let mut probe = BroadPhase::new(crate::params::BroadPhaseKind::Grid, 0.0);
        probe.update(&b.x, &b.y, &b.radius, &b.fixed, 0.0);
        for i in 0..b.len() {
            for &j in probe.partners(i) {
                let j = j as usize;
                let gap = (b.x[i] - b.x[j]).hypot(b.y[i] - b.y[j]) - b.radius[i] - b.radius[j];
                if -gap > tol {
                    return Err(CdError::InitialOverlap {
                        i,
                        j,
                        overlap: -gap,
                        tolerance: tol,
                    });
                }
            }
            if b.fixed[i] {
                continue;
            }
            for (w, wall) in self.state.walls.walls.iter().enumerate() {
                if !wall.active {
                    continue;
                }
                let gap = wall.distance(b.x[i], b.y[i]) - b.radius[i];
                if -gap > tol {
                    return Err(CdError::InitialWallOverlap {
                        i,
                        wall: w,
                        overlap: -gap,
                        tolerance: tol,
                    });
                }
            }
        }
        self.validated = true;
        Ok(())
    }

    /// Last step's contacts with their mean forces.
    pub fn contact_forces(&self) -> Vec<ContactForce> {
        let c = &self.state.contacts;
        let h = self.state.params.dt;
        (0..c.len())
            .map(|a| {
                let (i, j, wall) = split_key(c.key[a]);
                ContactForce {
                    i: i as usize,
                    j: j as usize,
                    wall,
                    normal_force: c.normal_impulse[a] / h,
                    tangent_force: c.tangent_impulse[a] / h,
                    gap: c.gap[a],
                    nx: c.nx[a],
                    ny: c.ny[a],
                    bonded: c.bonded[a],
                }
            })
            .collect()
    }

    /// Number of candidate pairs in the broad phase (diagnostics).
    pub fn broad_phase_pairs(&self) -> usize {
        self.broad.pair_count()
    }

    /// Broad-phase rebuilds so far in this session (diagnostics).
    pub fn broad_phase_rebuilds(&self) -> u64 {
        self.broad.rebuilds
    }

    /// The last step's parallel layout (diagnostics).
    pub fn parallel_layout(&self) -> ParallelLayout {
        match self.nlgs.band_ends.last() {
            Some(&end) => {
                let (shared, shared_unprefetched) = self.nlgs.shared_bodies();
                ParallelLayout {
                    bands: self.nlgs.band_ends.len(),
                    threads: match self.nlgs.pool.as_ref() {
                        Some(p) if !self.nlgs.serial_sweeps => p.current_num_threads() + 1,
                        _ => 1,
                    },
                    seam_rows: self.nlgs.rows.len() - end,
                    conflicts: self.nlgs.phase_conflicts(),
                    shared,
                    shared_unprefetched,
                    unowned: self.nlgs.unowned_touches(),
                }
            }
            None => ParallelLayout::default(),
        }
    }
}
