//! Rigid walls as half-planes: a point on the boundary and the unit normal
//! pointing into the allowed side. Walls keep their index when others are
//! removed, so a user's handle stays valid.

use serde::{Deserialize, Serialize};

use crate::error::{finite, CdError, Result};

/// One half-plane wall.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Wall {
    /// A point of the boundary line, in metres.
    pub point: [f64; 2],
    /// Unit normal pointing into the allowed half-plane.
    pub normal: [f64; 2],
    /// Removed walls stay in the set, inactive, so indices are stable.
    pub active: bool,
}

impl Wall {
    /// Signed distance from the boundary to `(x, y)` along the normal.
    #[inline]
    pub fn distance(&self, x: f64, y: f64) -> f64 {
        (x - self.point[0]) * self.normal[0] + (y - self.point[1]) * self.normal[1]
    }
}

/// All walls of a world.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WallSet {
    pub walls: Vec<Wall>,
}

impl WallSet {
    /// Adds a wall; the normal is normalised. Returns its index.
    pub fn add(&mut self, point: [f64; 2], normal: [f64; 2]) -> Result<usize> {
        finite("point[0]", point[0])?;
        finite("point[1]", point[1])?;
        finite("normal[0]", normal[0])?;
        finite("normal[1]", normal[1])?;
        let len = normal[0].hypot(normal[1]);
        if len.is_nan() || len <= 1e-12 {
            return Err(CdError::invalid(
                "normal",
                format!("({}, {})", normal[0], normal[1]),
                "a non-zero vector",
            ));
        }
        self.walls.push(Wall {
            point,
            normal: [normal[0] / len, normal[1] / len],
            active: true,
        });
        Ok(self.walls.len() - 1)
    }

    /// Deactivates a wall; its index is not reused.
    pub fn remove(&mut self, index: usize) -> Result<()> {
        match self.walls.get_mut(index) {
            Some(w) if w.active => {
                w.active = false;
                Ok(())
            }
            _ => Err(CdError::NoSuchWall {
                index,
                count: self.walls.len(),
            }),
        }
    }

    /// Number of walls ever added (active or not).
    pub fn len(&self) -> usize {
        self.walls.len()
    }

    /// True when no wall was ever added.
    pub fn is_empty(&self) -> bool {
        self.walls.is_empty()
    }
}
