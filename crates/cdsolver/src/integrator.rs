//! The Moreau-Jean theta scheme: free velocities and the predicted
//! configuration at the start of a step, and the update of velocities and
//! positions once the impulses are known.
//!
//! Per step of length h:
//!   V_free = V_begin + h M^-1 F_ext,
//!   q_p    = q_begin + (1 - theta) h V_begin        (contacts detected here),
//!   V      = V_free + M^-1 H^T R                    (the NLGS),
//!   q      = q_begin + h ((1 - theta) V_begin + theta V) = q_p + theta h V.

use crate::bodies::BodySet;
use crate::params::Parameters;

/// Per-step scratch of the integrator, kept in the world so a step does not allocate.
#[derive(Default)]
pub struct StepScratch {
    /// Predicted centre abscissae q_p.
    pub pred_x: Vec<f64>,
    /// Predicted centre ordinates q_p.
    pub pred_y: Vec<f64>,
    /// Predicted angles.
    pub pred_theta: Vec<f64>,
    /// Velocities at the start of the step (vx, vy, omega).
    pub v_begin: Vec<[f64; 3]>,
    /// Solver velocities: V_free, then V; one extra zero-velocity sentinel
    /// at the end stands for walls.
    pub vel: Vec<[f64; 3]>,
}

/// Saves V_begin, computes q_p and V_free (into `scratch.vel`).
pub fn predict(bodies: &BodySet, params: &Parameters, scratch: &mut StepScratch) {
    let n = bodies.len();
    let h = params.dt;
    let a = (1.0 - params.theta) * h;
    let (gx, gy) = (params.gravity[0], params.gravity[1]);
    scratch.pred_x.resize(n, 0.0);
    scratch.pred_y.resize(n, 0.0);
    scratch.pred_theta.resize(n, 0.0);
    scratch.v_begin.resize(n, [0.0; 3]);
    scratch.vel.resize(n + 1, [0.0; 3]);
    for i in 0..n {
        let v = [bodies.vx[i], bodies.vy[i], bodies.omega[i]];
        scratch.v_begin[i] = v;
        scratch.pred_x[i] = bodies.x[i] + a * v[0];
        scratch.pred_y[i] = bodies.y[i] + a * v[1];
        scratch.pred_theta[i] = bodies.theta[i] + a * v[2];
        scratch.vel[i] = if bodies.fixed[i] {
            [0.0; 3]
        } else {
            [v[0] + h * gx, v[1] + h * gy, v[2]]
        };
    }
    scratch.vel[n] = [0.0; 3];
}

/// Writes V and q = q_p + theta h V back into the bodies.
pub fn finish(bodies: &mut BodySet, params: &Parameters, scratch: &StepScratch) {
    let b = params.theta * params.dt;
    for i in 0..bodies.len() {
        if bodies.fixed[i] {
            continue;
        }
        let v = scratch.vel[i];
        bodies.vx[i] = v[0];
        bodies.vy[i] = v[1];
        bodies.omega[i] = v[2];
        bodies.x[i] = scratch.pred_x[i] + b * v[0];
        bodies.y[i] = scratch.pred_y[i] + b * v[1];
        bodies.theta[i] = scratch.pred_theta[i] + b * v[2];
    }
}
