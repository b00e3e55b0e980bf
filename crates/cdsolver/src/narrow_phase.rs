//! Narrow phase: gaps, normals and the contact list on the predicted
//! configuration, for the candidate pairs of the broad phase and for every
//! disk against every active wall. Keeps the pairs whose predicted gap is
//! below the alert distance, in key order.

use crate::broad_phase::BroadPhase;
use crate::contacts::{disk_key, wall_key, ContactSet};
use crate::walls::WallSet;

/// Fills `out` with this step's contacts (geometry only, no history).
#[allow(clippy::too_many_arguments)]
pub fn detect(
    x: &[f64],
    y: &[f64],
    radius: &[f64],
    fixed: &[bool],
    broad: &BroadPhase,
    walls: &WallSet,
    alert: f64,
    out: &mut ContactSet,
) {
    out.clear();
    let n = x.len();
    for i in 0..n {
        let (xi, yi, ri) = (x[i], y[i], radius[i]);
        for &j in broad.partners(i) {
            let j = j as usize;
            let dx = xi - x[j];
            let dy = yi - y[j];
            let reach = ri + radius[j] + alert;
            let d2 = dx * dx + dy * dy;
            if d2 >= reach * reach {
                continue;
            }
            let dist = d2.sqrt();
            if dist <= 0.0 {
                // Coincident centres: no normal can be defined. Cannot happen
                // from a valid state (overlaps are bounded); skip rather than NaN.
                continue;
            }
            let gap = dist - ri - radius[j];
            out.push_geometry(disk_key(i as u32, j as u32), dx / dist, dy / dist, gap);
        }
        if fixed[i] {
            continue;
        }
        for (w, wall) in walls.walls.iter().enumerate() {
            if !wall.active {
                continue;
            }
            let gap = wall.distance(xi, yi) - ri;
            if gap < alert {
                out.push_geometry(
                    wall_key(i as u32, w as u32),
                    wall.normal[0],
                    wall.normal[1],
                    gap,
                );
            }
        }
    }
    out.zero_history();
}
