//! The deposit: a seeded sequence of diameters, a loose lattice in a box of
//! width R (left wall, temporary right wall, floor with glued grains along
//! several R), deposition under gravity without cohesion until every grain
//! is at rest.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};

use super::config::StepConfig;
use super::measure::measure_height;
use crate::error::{CdError, Result};
use crate::world::{StepReport, World};

/// What identifies the parts of a deposit's world.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DepositInfo {
    /// The seed of the diameters and of the initial placement.
    pub seed: u64,
    /// Moving grains are disks `0..grains`; glued floor grains follow.
    pub grains: usize,
    /// Number of glued floor grains.
    pub glued: usize,
    /// Wall indices.
    pub floor_wall: usize,
    pub left_wall: usize,
    pub right_wall: usize,
    /// Width R of the box, in metres.
    pub width: f64,
    /// Mean diameter d of the moving grains, in metres.
    pub mean_diameter: f64,
    /// Measured height H (set when the deposit is done), in metres.
    pub height: f64,
}

impl DepositInfo {
    /// T = sqrt(H / g), in seconds.
    pub fn time_scale(&self, gravity: f64) -> f64 {
        (self.height / gravity).sqrt()
    }
}

/// How far a deposit has come (part of its checkpoint).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DepositProgress {
    /// Steps done.
    pub steps: u64,
    /// Consecutive frames with every grain below the rest speed.
    pub rest_frames: u32,
    /// Largest grain speed at the last frame, in m/s.
    pub last_max_speed: f64,
    /// The deposit is at rest (done).
    pub at_rest: bool,
}

/// A deposit in progress.
pub struct DepositRun {
    pub world: World,
    pub config: StepConfig,
    pub info: DepositInfo,
    pub progress: DepositProgress,
}

impl DepositRun {
    /// Builds the loose initial state of seed `seed`.
    pub fn new(config: &StepConfig, seed: u64) -> Result<Self> {
        config.validate()?;
        let mut params = config.solver.clone();
        params.bond_number = 0.0; // deposition is without cohesion
        let mut world = World::new(params)?;
        let mut rng = Pcg64::seed_from_u64(seed);
        let (dmin, dmax) = (config.diameter_min, config.diameter_max);
        let draw = |rng: &mut Pcg64| {
            if dmax > dmin {
                rng.random_range(dmin..dmax)
            } else {
                dmin
            }
        };
        let diameters: Vec<f64> = (0..config.grains).map(|_| draw(&mut rng)).collect();

        // The loose lattice: cells of side s, rows bottom-up, each grain
        // jittered inside its cell so that no two grains overlap. Grains
        // are numbered row by row, a spatial order that deposition keeps
        // (grains fall nearly vertically), so neighbours stay neighbours in
        // memory and grain ids never change during a run.
        let s = config.initial_spacing * dmax;
        let columns = ((config.width / s).floor() as usize).max(1);
        let slack = config.width - columns as f64 * s;
        let y0 = dmax + 0.5 * s + 1e-6;
        for (k, &d) in diameters.iter().enumerate() {
            let (row, col) = (k / columns, k % columns);
            let room = 0.5 * (s - d);
            let jx = if room > 0.0 {
                rng.random_range(-room..=room)
            } else {
                0.0
            };
            let jy = if room > 0.0 {
                rng.random_range(-room..=room)
            } else {
                0.0
            };
            let x = 0.5 * slack + (col as f64 + 0.5) * s + jx;
            let y = y0 + row as f64 * s + jy;
            world.add_disk(x, y, 0.5 * d, false)?;
        }
        // The rough floor: glued grains side by side on y = 0, from the left wall on.
        let floor_end = config.floor_length * config.width;
        let mut x = 0.0;
        let mut glued = 0;
        loop {
            let r = 0.5 * draw(&mut rng);
            if x + 2.0 * r > floor_end {
                break;
            }
            world.add_disk(x + r, r, r, true)?;
            x += 2.0 * r;
            glued += 1;
        }
        let floor_wall = world.add_wall([0.0, 0.0], [0.0, 1.0])?;
        let left_wall = world.add_wall([0.0, 0.0], [1.0, 0.0])?;
        let right_wall = world.add_wall([config.width, 0.0], [-1.0, 0.0])?;
        let info = DepositInfo {
            seed,
            grains: config.grains,
            glued,
            floor_wall,
            left_wall,
            right_wall,
            width: config.width,
            mean_diameter: world.mean_diameter(),
            height: 0.0,
        };
        Ok(DepositRun {
            world,
            config: config.clone(),
            info,
            progress: DepositProgress::default(),
        })
    }

    /// A deposit continuing from a checkpointed world.
    pub fn resume(
        world: World,
        config: StepConfig,
        info: DepositInfo,
        progress: DepositProgress,
    ) -> Self {
        DepositRun {
            world,
            config,
            info,
            progress,
        }
    }

    /// The rest speed 1e-3 sqrt(g d) (configurable), in m/s.
    pub fn rest_speed(&self) -> f64 {
        self.config.rest_speed
            * (self.world.params().gravity_norm() * self.info.mean_diameter).sqrt()
    }

    /// Advances one step. Returns the step's report and whether a frame is
    /// due after it (every `frame_interval` steps).
    pub fn step(&mut self) -> Result<(StepReport, bool)> {
        let report = self.world.step()?;
        self.progress.steps += 1;
        let frame = self
            .progress
            .steps
            .is_multiple_of(self.config.frame_interval as u64);
        if frame {
            let v = self.world.bodies().max_speed();
            self.progress.last_max_speed = v;
            if v < self.rest_speed() {
                self.progress.rest_frames += 1;
            } else {
                self.progress.rest_frames = 0;
            }
            if self.progress.rest_frames >= self.config.rest_frames {
                self.finish()?;
            }
        }
        if !self.progress.at_rest && self.world.time() >= self.config.max_deposit_time {
            return Err(CdError::Scenario(format!(
                "deposit of seed {} not at rest after max_deposit_time = {} s: largest grain speed {:.3e} m/s, \
                 rest speed {:.3e} m/s",
                self.info.seed,
                self.config.max_deposit_time,
                self.progress.last_max_speed,
                self.rest_speed()
            )));
        }
        Ok((report, frame))
    }

    /// Whether the deposit is done.
    pub fn is_done(&self) -> bool {
        self.progress.at_rest
    }

    /// Runs to rest, calling `on_step` after each step.
    pub fn run(
        &mut self,
        mut on_step: impl FnMut(&World, &StepReport, bool) -> Result<()>,
    ) -> Result<()> {
        while !self.is_done() {
            let (report, frame) = self.step()?;
            on_step(&self.world, &report, frame)?;
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<()> {
        self.info.height = measure_height(
            self.world.bodies(),
            self.info.width,
            self.info.mean_diameter,
        );
        self.progress.at_rest = true;
        Ok(())
    }
}
