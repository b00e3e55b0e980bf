//! The body set: rigid disks stored as structure of arrays, so that the
//! integrator and the solver stream memory. Fixed ("glued") disks have zero
//! inverse mass and inertia and never move.

use serde::{Deserialize, Serialize};

use crate::error::{finite, positive, CdError, Result};

/// All disks of a world, one entry per disk in each array.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct BodySet {
    /// Centre abscissa, in metres.
    pub x: Vec<f64>,
    /// Centre ordinate, in metres.
    pub y: Vec<f64>,
    /// Rotation angle, in radians (counter-clockwise).
    pub theta: Vec<f64>,
    /// Velocity, in m/s.
    pub vx: Vec<f64>,
    /// Velocity, in m/s.
    pub vy: Vec<f64>,
    /// Angular velocity, in rad/s (counter-clockwise).
    pub omega: Vec<f64>,
    /// Radius, in metres.
    pub radius: Vec<f64>,
    /// Mass, in kg (areal density times pi r^2).
    pub mass: Vec<f64>,
    /// 1/m, zero for fixed disks.
    pub inv_mass: Vec<f64>,
    /// 1/I with I = m r^2 / 2, zero for fixed disks.
    pub inv_inertia: Vec<f64>,
    /// Glued disks never move.
    pub fixed: Vec<bool>,
}

impl BodySet {
    /// Number of disks.
    pub fn len(&self) -> usize {
        self.x.len()
    }

    /// True when there is no disk.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// Adds a disk of areal density `density` (kg/m^2) at rest; returns its index.
    pub fn add_disk(
        &mut self,
        x: f64,
        y: f64,
        radius: f64,
        density: f64,
        fixed: bool,
    ) -> Result<usize> {
        finite("x", x)?;
        finite("y", y)?;
        positive("radius", radius)?;
        positive("density", density)?;
        if self.len() >= (1 << 31) - 1 {
            return Err(CdError::invalid(
                "disk count",
                self.len(),
                "fewer than 2^31 - 1 disks",
            ));
        }
        let mass = density * std::f64::consts::PI * radius * radius;
        let inertia = 0.5 * mass * radius * radius;
        self.x.push(x);
        self.y.push(y);
        self.theta.push(0.0);
        self.vx.push(0.0);
        self.vy.push(0.0);
        self.omega.push(0.0);
        self.radius.push(radius);
        self.mass.push(mass);
        self.inv_mass.push(if fixed { 0.0 } else { 1.0 / mass });
        self.inv_inertia
            .push(if fixed { 0.0 } else { 1.0 / inertia });
        self.fixed.push(fixed);
        Ok(self.len() - 1)
    }

    /// Checks that `index` names a disk.
    pub fn check_index(&self, index: usize) -> Result<()> {
        if index < self.len() {
            Ok(())
        } else {
            Err(CdError::NoSuchBody {
                index,
                count: self.len(),
            })
        }
    }

    /// Sets the velocity of a (non-fixed) disk.
    pub fn set_velocity(&mut self, index: usize, vx: f64, vy: f64, omega: f64) -> Result<()> {
        self.check_index(index)?;
        finite("vx", vx)?;
        finite("vy", vy)?;
        finite("omega", omega)?;
        if self.fixed[index] && (vx != 0.0 || vy != 0.0 || omega != 0.0) {
            return Err(CdError::invalid(
                "velocity",
                format!("({vx}, {vy}, {omega}) for fixed disk {index}"),
                "zero: fixed disks never move",
            ));
        }
        self.vx[index] = vx;
        self.vy[index] = vy;
        self.omega[index] = omega;
        Ok(())
    }

    /// Mean diameter of the moving disks (of all disks if none moves), in metres.
    pub fn mean_diameter(&self) -> f64 {
        let (mut sum, mut n) = (0.0, 0usize);
        for (r, f) in self.radius.iter().zip(&self.fixed) {
            if !f {
                sum += 2.0 * r;
                n += 1;
            }
        }
        if n == 0 {
            let all: f64 = self.radius.iter().map(|r| 2.0 * r).sum();
            return if self.is_empty() {
                0.0
            } else {
                all / self.len() as f64
            };
        }
        sum / n as f64
    }

    /// Kinetic energy of translation and rotation, in joules (per unit depth).
    pub fn kinetic_energy(&self) -> f64 {
        let mut e = 0.0;
        for i in 0..self.len() {
            if self.fixed[i] {
                continue;
            }
            let inertia = 0.5 * self.mass[i] * self.radius[i] * self.radius[i];
            e += 0.5 * self.mass[i] * (self.vx[i] * self.vx[i] + self.vy[i] * self.vy[i])
                + 0.5 * inertia * self.omega[i] * self.omega[i];
        }
        e
    }

    /// Largest speed |v| of a moving disk, in m/s.
    pub fn max_speed(&self) -> f64 {
        let mut m: f64 = 0.0;
        for i in 0..self.len() {
            if !self.fixed[i] {
                m = m.max(self.vx[i].hypot(self.vy[i]));
            }
        }
        m
    }

    /// Reorders the disks by `order` (new index k holds old disk `order[k]`).
    pub fn permute(&mut self, order: &[usize]) {
        fn apply<T: Copy>(v: &mut Vec<T>, order: &[usize]) {
            let old = std::mem::take(v);
            *v = order.iter().map(|&k| old[k]).collect();
        }
        apply(&mut self.x, order);
        apply(&mut self.y, order);
        apply(&mut self.theta, order);
        apply(&mut self.vx, order);
        apply(&mut self.vy, order);
        apply(&mut self.omega, order);
        apply(&mut self.radius, order);
        apply(&mut self.mass, order);
        apply(&mut self.inv_mass, order);
        apply(&mut self.inv_inertia, order);
        apply(&mut self.fixed, order);
    }
}
