//! Narrow phase: gaps, normals and the contact list on the predicted
//! configuration, for the candidate pairs of the broad phase and for every
//! disk against every active wall. Keeps the pairs whose predicted gap is
//! below the alert distance, in key order.

use std::ops::Range;

use crate::broad_phase::BroadPhase;
use crate::contacts::{disk_key, wall_key, ContactSet};
use crate::walls::WallSet;

/// One thread's part of the narrow phase: its contacts and its scratch.
#[derive(Default)]
pub struct NarrowPart {
    /// The contacts of the part's disks, in key order.
    pub contacts: ContactSet,
    /// Each disk's nearby walls (see [`detect`]).
    pub near_walls: Vec<u64>,
}

/// Fills `out` with the contacts of the disks `disks` (geometry only, no
/// history): those with a partner `j > i` and with walls, for `i` in the
/// range. The parts of a step's detection cover `0..n` and are joined in
/// order ([`crate::contacts::ContactSet::append`]): each pair is tested
/// exactly as in one pass over all disks, so the join is the same set.
///
/// `near_walls` is scratch: for each disk of the range, a bit per wall
/// (the first 64) that it is within the alert distance of, found in one
/// pass per wall over the coordinate arrays before the per-disk loop.
#[allow(clippy::too_many_arguments)]
pub fn detect(
    x: &[f64],
    y: &[f64],
    radius: &[f64],
    fixed: &[bool],
    broad: &BroadPhase,
    walls: &WallSet,
    alert: f64,
    disks: Range<usize>,
    out: &mut ContactSet,
    near_walls: &mut Vec<u64>,
) {
    out.clear();
    let listed = walls.walls.len().min(64);
    let first = disks.start;
    near_walls.clear();
    near_walls.resize(disks.len(), 0);
    for (w, wall) in walls.walls[..listed].iter().enumerate() {
        if !wall.active {
            continue;
        }
        for (k, mask) in near_walls.iter_mut().enumerate() {
            let i = first + k;
            let gap = wall.distance(x[i], y[i]) - radius[i];
            *mask |= ((gap < alert) as u64) << w;
        }
    }
    for i in disks {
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
        let mut mask = near_walls[i - first];
        while mask != 0 {
            let w = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            let wall = &walls.walls[w];
            let gap = wall.distance(xi, yi) - ri;
            out.push_geometry(
                wall_key(i as u32, w as u32),
                wall.normal[0],
                wall.normal[1],
                gap,
            );
        }
        // Walls beyond the first 64 (never in the scenarios): tested one by one.
        for (w, wall) in walls.walls.iter().enumerate().skip(listed) {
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

#[cfg(test)]
mod tests {
    use crate::contacts::split_key;
    use crate::{Parameters, World};

    /// Disks touch walls through the per-wall masks (the first 64 walls)
    /// and the one-by-one test beyond them, in key order either way.
    #[test]
    fn contacts_with_walls_below_and_beyond_the_sixty_fourth() {
        let r = 0.0025;
        let mut w = World::new(Parameters::default()).unwrap();
        w.add_wall([0.0, 0.0], [0.0, 1.0]).unwrap(); // the floor, wall 0
        for k in 1..70 {
            // Far walls, except 40 (mask) and 66 (beyond): just right of the disk.
            let x = if k == 40 || k == 66 {
                0.1 + 1e-5
            } else {
                10.0 + k as f64
            };
            w.add_wall([x, 0.0], [-1.0, 0.0]).unwrap();
        }
        w.add_disk(0.1 - r, r, r, false).unwrap();
        w.add_disk(0.05, r, r, false).unwrap();
        w.step().unwrap();
        let walls: Vec<(u32, u32)> = w
            .contacts()
            .key
            .iter()
            .map(|&k| split_key(k))
            .filter(|k| k.2)
            .map(|(i, j, _)| (i, j))
            .collect();
        assert_eq!(walls, vec![(0, 0), (0, 40), (0, 66), (1, 0)]);
        let mut sorted = w.contacts().key.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, w.contacts().key);
    }
}
