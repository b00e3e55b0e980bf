//! The collapse: from a deposit at rest, cohesion is switched on at the
//! chosen Bond number and the right wall removed at t = 0; the step fails
//! under its own weight. Frame 0 is the state at t = 0.

use serde::{Deserialize, Serialize};

use super::config::StepConfig;
use super::deposit::DepositInfo;
use crate::error::{non_negative, positive, Result};
use crate::world::{StepReport, World};

/// How far a collapse has come (part of its checkpoint).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CollapseProgress {
    /// Steps done since t = 0.
    pub steps: u64,
    /// Bond number of the run.
    pub bond: f64,
    /// End time, in seconds.
    pub until: f64,
}

/// A collapse in progress.
pub struct CollapseRun {
    pub world: World,
    pub config: StepConfig,
    pub info: DepositInfo,
    pub progress: CollapseProgress,
}

impl CollapseRun {
    /// Starts a collapse at Bond number `bond` from a deposit's world, to time `until` (s).
    pub fn new(
        mut world: World,
        config: StepConfig,
        info: DepositInfo,
        bond: f64,
        until: f64,
    ) -> Result<Self> {
        non_negative("bond", bond)?;
        positive("until", until)?;
        world.set_bond_number(bond)?;
        world.remove_wall(info.right_wall)?;
        world.set_time(0.0)?;
        Ok(CollapseRun {
            world,
            config,
            info,
            progress: CollapseProgress {
                steps: 0,
                bond,
                until,
            },
        })
    }

    /// A collapse continuing from a checkpointed world.
    pub fn resume(
        world: World,
        config: StepConfig,
        info: DepositInfo,
        progress: CollapseProgress,
    ) -> Self {
        CollapseRun {
            world,
            config,
            info,
            progress,
        }
    }

    /// Advances one step; returns its report and whether a frame is due after it.
    pub fn step(&mut self) -> Result<(StepReport, bool)> {
        let report = self.world.step()?;
        self.progress.steps += 1;
        Ok((
            report,
            self.progress
                .steps
                .is_multiple_of(self.config.frame_interval as u64),
        ))
    }

    /// Index of the frame recorded after the current step.
    pub fn frame_index(&self) -> u64 {
        self.progress.steps / self.config.frame_interval as u64
    }

    /// Whether the run has reached its end time (to within half a step).
    pub fn is_done(&self) -> bool {
        self.world.time() >= self.progress.until - 0.5 * self.world.params().dt
    }

    /// Runs to the end time, calling `on_step` after each step.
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
}
