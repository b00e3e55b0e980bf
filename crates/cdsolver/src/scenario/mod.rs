//! Scenarios of SPEC.md section 1: the deposit of a step by deposition under
//! gravity, and its collapse once the right wall is removed and cohesion
//! switched on. Both are step-driven (`step` advances one time step and
//! says whether a frame is due) so that the run layer can record frames and
//! write checkpoints between steps and resume exactly.

mod collapse;
mod config;
mod deposit;
mod measure;

pub use collapse::{AutoStop, CollapseProgress, CollapseRun};
pub use config::StepConfig;
pub use deposit::{DepositInfo, DepositProgress, DepositRun};
pub use measure::{measure_height, spatial_order};
