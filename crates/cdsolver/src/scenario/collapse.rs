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
    /// End time, in seconds (with an automatic stop: the latest end).
    pub until: f64,
    /// Stop once the failure is characterised or the grains are at rest.
    #[serde(default)]
    pub auto_stop: Option<AutoStop>,
}

/// `until = "auto"`: ends a collapse once the failure has been
/// characterised (the rate of grains passing r_th has fallen to 10 % of its
/// peak, t_90, and `margin` T more have passed) or once the grains are
/// back at rest, whichever comes first; `until` stays the latest end.
///
/// It follows the displacement-threshold analysis of SPEC.md section 3 at
/// each frame: cumulative path lengths, N_th, its rate and running peak.
/// The peak must reach `min_peak` grains per frame to count as a failure.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AutoStop {
    /// Threshold r_th, in units of d. Default 0.2.
    pub r_th: f64,
    /// Time after t_90 before stopping, in units of T. Default 0.5.
    pub margin: f64,
    /// Smallest peak rate that counts as a failure, grains per frame. Default 5.
    pub min_peak: u32,
    /// Why the run stopped (set when it did).
    pub reason: Option<String>,
    path: Vec<f64>,
    last_x: Vec<f64>,
    last_y: Vec<f64>,
    count: usize,
    peak: usize,
    t90: Option<f64>,
    rest_frames: u32,
}

impl Default for AutoStop {
    fn default() -> Self {
        AutoStop {
            r_th: 0.2,
            margin: 0.5,
            min_peak: 5,
            reason: None,
            path: Vec::new(),
            last_x: Vec::new(),
            last_y: Vec::new(),
            count: 0,
            peak: 0,
            t90: None,
            rest_frames: 0,
        }
    }
}

impl AutoStop {
    /// An automatic end at threshold `r_th` (in d), `margin` (in T) after
    /// t_90, counting peaks of at least `min_peak` grains per frame.
    pub fn new(r_th: f64, margin: f64, min_peak: u32) -> Self {
        AutoStop {
            r_th,
            margin,
            min_peak,
            ..Default::default()
        }
    }

    /// Updates the analysis with a new frame; returns true when the run may stop.
    fn on_frame(&mut self, world: &World, info: &DepositInfo, config: &StepConfig) -> bool {
        let b = world.bodies();
        let n = info.grains;
        let threshold = self.r_th * info.mean_diameter;
        let mut count = 0;
        for i in 0..n {
            self.path[i] += (b.x[i] - self.last_x[i]).hypot(b.y[i] - self.last_y[i]);
            self.last_x[i] = b.x[i];
            self.last_y[i] = b.y[i];
            count += usize::from(self.path[i] > threshold);
        }
        let rate = count.saturating_sub(self.count);
        self.count = count;
        let t = world.time();
        if rate > self.peak {
            self.peak = rate;
            self.t90 = None;
        } else if self.t90.is_none()
            && self.peak >= self.min_peak as usize
            && (rate as f64) <= 0.1 * self.peak as f64
        {
            self.t90 = Some(t);
        }
        let g = world.params().gravity_norm();
        let time_scale = info.time_scale(g);
        if let Some(t90) = self.t90 {
            if t >= t90 + self.margin * time_scale {
                self.reason = Some(format!(
                    "failure characterised: t90 = {t90:.4} s passed by {} T",
                    self.margin
                ));
                return true;
            }
        }
        let rest = config.rest_speed * (g * info.mean_diameter).sqrt();
        self.rest_frames = if b.max_speed() < rest {
            self.rest_frames + 1
        } else {
            0
        };
        if self.rest_frames >= config.rest_frames && t > time_scale {
            self.reason = Some("grains back at rest".into());
            return true;
        }
        false
    }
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
        // Shorter than a step, the run would end at t = 0 "complete" with
        // no step done.
        let dt = world.params().dt;
        if until < dt {
            return Err(crate::CdError::invalid(
                "until",
                until,
                format!("a time of at least one time step, dt = {dt} s"),
            ));
        }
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
                auto_stop: None,
            },
        })
    }

    /// Ends the run automatically (see [`AutoStop`]); `until` stays the latest end.
    pub fn with_auto_stop(mut self, auto: AutoStop) -> Result<Self> {
        if !(auto.r_th.is_finite() && auto.r_th > 0.0) {
            return Err(crate::CdError::invalid(
                "stop_r_th",
                auto.r_th,
                "a number > 0 (in d)",
            ));
        }
        non_negative("stop_margin_T", auto.margin)?;
        // Displacements count from t = 0, the state at this call.
        let n = self.info.grains;
        let b = self.world.bodies();
        let mut auto = auto;
        auto.path = vec![0.0; n];
        auto.last_x = b.x[..n].to_vec();
        auto.last_y = b.y[..n].to_vec();
        self.progress.auto_stop = Some(auto);
        Ok(self)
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
        let frame = self
            .progress
            .steps
            .is_multiple_of(self.config.frame_interval as u64);
        if frame {
            if let Some(auto) = self.progress.auto_stop.as_mut() {
                if auto.reason.is_none() && auto.on_frame(&self.world, &self.info, &self.config) {
                    // Stop here: the frame just recorded is the last one.
                }
            }
        }
        Ok((report, frame))
    }

    /// Index of the frame recorded after the current step.
    pub fn frame_index(&self) -> u64 {
        self.progress.steps / self.config.frame_interval as u64
    }

    /// Whether the run has reached its end time (to within half a step).
    pub fn is_done(&self) -> bool {
        let stopped = self
            .progress
            .auto_stop
            .as_ref()
            .is_some_and(|a| a.reason.is_some());
        stopped || self.world.time() >= self.progress.until - 0.5 * self.world.params().dt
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
