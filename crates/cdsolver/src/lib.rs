//! # cdsolver — contact dynamics of cohesive rigid disks
//!
//! The kernel of granstep: two-dimensional rigid disks and half-plane walls
//! with Coulomb friction and a cohesion threshold set by a granular Bond
//! number, integrated by the Moreau-Jean theta scheme with a nonlinear
//! Gauss-Seidel contact solver (SPEC.md section 2).
//!
//! The pipeline of one step ([`World::step`]), one module per stage:
//! [`integrator`] (free velocities, predicted configuration) →
//! [`broad_phase`] (candidate pairs, parry2d BVH or a cell grid) →
//! [`narrow_phase`] (gaps and normals) → [`contacts`] (warm-start store,
//! bond memory) → [`laws`] and [`nlgs`] (the contact problem) →
//! [`integrator`] again (velocities and positions). [`scenario`] builds
//! deposits and collapses; [`checkpoint`] saves exact states.

pub mod anderson;
mod bands;
pub mod bodies;
pub mod broad_phase;
pub mod checkpoint;
pub mod contacts;
pub mod energy;
pub mod error;
pub mod fork;
pub mod integrator;
pub mod lanes;
pub mod laws;
pub mod math;
pub mod narrow_phase;
pub mod nlgs;
pub mod params;
pub mod recording;
pub mod runs;
pub mod scenario;
pub mod walls;
pub mod world;

pub use error::{CdError, Result};
pub use params::{BroadPhaseKind, CohesionModel, FrictionCone, Parameters, SweepOrder};
pub use world::{ContactForce, ParallelLayout, StepReport, World, WorldState};
