//! Broad phase: candidate pairs of disks that may come within the alert
//! distance, kept as a Verlet list. Disks are enlarged by half the alert
//! distance plus a margin; the pair list is rebuilt only when some disk has
//! moved more than the margin since the last build, which keeps it a
//! superset of the pairs within the alert distance (two disks that each
//! moved less than the margin got at most twice the margin closer).
//!
//! Two pair finders sit behind the same interface: parry2d's BVH (a
//! self-traversal of the bounding-volume test tree, as in Rapier's BVH
//! broad phase) and a uniform cell grid, so that they can be measured
//! against each other. The narrow phase keeps contacts in key order, so the
//! results of a run do not depend on which finder is used or when it
//! rebuilds.
//!
//! At `threads > 1` the BVH is one tree per part of the disks (contiguous
//! id ranges), each refitted and traversed against itself by its part on
//! the pool, the pairs across two trees found tree against tree after: a
//! rebuild (1.4 ms on one thread at reference size, in one collapse step
//! out of five during the failure) was the largest serial piece of a
//! 2-thread step.

use std::ops::Range;

use parry2d_f64::bounding_volume::Aabb;
use parry2d_f64::partitioning::{Bvh, BvhBuildStrategy, BvhWorkspace};

use crate::fork;
use crate::math::Point2;
use crate::params::BroadPhaseKind;

/// Rebuilds of the Verlet list between two fresh BVH builds (the ones
/// between refit the last tree).
const BVH_REBUILD_EVERY: u32 = 16;

/// Candidate pairs `(i, j)` with `i < j`, stored row by row (CSR by `i`),
/// each row sorted by `j`.
#[derive(Default)]
pub struct BroadPhase {
    kind: BroadPhaseKind,
    margin: f64,
    reach: f64,
    ref_x: Vec<f64>,
    ref_y: Vec<f64>,
    valid: bool,
    offsets: Vec<u32>,
    partners: Vec<u32>,
    raw_pairs: Vec<(u32, u32)>,
    /// Scratch of `build_rows` (the rows' write cursors, then their ends
    /// without repeats), kept so that a rebuild allocates nothing.
    cursors: Vec<u32>,
    deduped: Vec<u32>,
    /// The BVH's trees, one per part of the disks (one on one thread).
    trees: Vec<PartTree>,
    refits: u32,
    grid: CellGrid,
    /// Number of rebuilds since creation (diagnostics).
    pub rebuilds: u64,
}

impl BroadPhase {
    /// A broad phase of the given kind and Verlet margin (metres).
    pub fn new(kind: BroadPhaseKind, margin: f64) -> Self {
        BroadPhase {
            kind,
            margin,
            ..Default::default()
        }
    }

    /// Forces a rebuild at the next update (bodies added, teleported, ...).
    pub fn invalidate(&mut self) {
        self.valid = false;
        self.trees.clear();
    }

    /// Refreshes the candidate pairs for disks at `(x, y)` and an alert
    /// distance `alert`. Returns true when the list was rebuilt.
    pub fn update(
        &mut self,
        x: &[f64],
        y: &[f64],
        radius: &[f64],
        fixed: &[bool],
        alert: f64,
    ) -> bool {
        self.update_on(None, x, y, radius, fixed, alert)
    }

    /// [`update`](Self::update) with a rebuild of the BVH in parts on
    /// `pool`'s threads and the caller (one part without a pool, or below
    /// [`fork::set_min_part`] disks a part). The pairs are the same
    /// whatever the parts.
    pub fn update_on(
        &mut self,
        pool: Option<&rayon::ThreadPool>,
        x: &[f64],
        y: &[f64],
        radius: &[f64],
        fixed: &[bool],
        alert: f64,
    ) -> bool {
        let n = x.len();
        if self.valid
            && self.ref_x.len() == n
            && self.reach == alert
            && !self.moved_beyond_margin(x, y, fixed)
        {
            return false;
        }
        self.rebuild(pool, x, y, radius, fixed, alert);
        true
    }

    fn moved_beyond_margin(&self, x: &[f64], y: &[f64], fixed: &[bool]) -> bool {
        let m2 = self.margin * self.margin;
        (0..x.len()).any(|i| {
            let dx = x[i] - self.ref_x[i];
            let dy = y[i] - self.ref_y[i];
            !fixed[i] && dx * dx + dy * dy > m2
        })
    }

    fn rebuild(
        &mut self,
        pool: Option<&rayon::ThreadPool>,
        x: &[f64],
        y: &[f64],
        radius: &[f64],
        fixed: &[bool],
        alert: f64,
    ) {
        let n = x.len();
        self.reach = alert;
        self.ref_x.clear();
        self.ref_x.extend_from_slice(x);
        self.ref_y.clear();
        self.ref_y.extend_from_slice(y);
        self.valid = true;
        self.rebuilds += 1;
        let grow = 0.5 * alert + self.margin;
        self.raw_pairs.clear();
        // Pairs whose enlarged disks (not just boxes) overlap, and never
        // two fixed disks.
        let keeps = |a: u32, b: u32| {
            let (a, b) = (a as usize, b as usize);
            if a == b || (fixed[a] && fixed[b]) {
                return false;
            }
            let reach = radius[a] + radius[b] + 2.0 * grow;
            let dx = x[a] - x[b];
            let dy = y[a] - y[b];
            dx * dx + dy * dy < reach * reach
        };
        match self.kind {
            BroadPhaseKind::Bvh => {
                let k = fork::part_count(pool, n);
                if self.trees.len() != k || self.trees.last().map(|t| t.ids.end) != Some(n) {
                    // New trees over k id ranges of equal counts.
                    self.trees.clear();
                    self.trees.extend((0..k).map(|t| PartTree {
                        ids: n * t / k..n * (t + 1) / k,
                        ..Default::default()
                    }));
                    self.refits = 0;
                }
                let fresh = self.refits >= BVH_REBUILD_EVERY;
                self.refits = if fresh { 0 } else { self.refits + 1 };
                fork::for_each_part(pool, self.trees.iter_mut(), |_, tree| {
                    tree.refit_and_find(x, y, radius, grow, fresh, &keeps);
                });
                // The pairs across two trees (a strip along each cut), kept
                // by the lower tree: its disk is the pair's first.
                for t in 0..self.trees.len() {
                    let (lower, higher) = self.trees.split_at_mut(t + 1);
                    let a = &mut lower[t];
                    a.across.clear();
                    for b in higher.iter() {
                        a.pairs_with(b, &keeps);
                    }
                }
                self.build_rows_by_tree(pool, n);
            }
            BroadPhaseKind::Grid => {
                self.grid
                    .find_pairs(x, y, radius, grow, &mut self.raw_pairs);
                self.raw_pairs.retain(|&(a, b)| keeps(a, b));
                self.build_rows(n);
            }
        }
    }

    /// The CSR rows from the trees' pairs, the rows of each tree's disks
    /// by its part: the pairs of a row are all in its tree (`pairs` and
    /// `across`), and a traversal reports a pair of leaves once, so there
    /// are no repeats to drop.
    fn build_rows_by_tree(&mut self, pool: Option<&rayon::ThreadPool>, n: usize) {
        self.offsets.clear();
        self.offsets.resize(n + 1, 0);
        // Row i's count at offsets[i + 1], each part its disks' slots.
        let mut rest = &mut self.offsets[1..];
        let counts = self.trees.iter().map(|tree| {
            let (mine, others) = std::mem::take(&mut rest).split_at_mut(tree.ids.len());
            rest = others;
            (tree, mine)
        });
        fork::for_each_part(pool, counts, |_, (tree, count)| {
            let first = tree.ids.start as u32;
            for &(a, _) in tree.pairs.iter().chain(&tree.across) {
                count[(a - first) as usize] += 1;
            }
        });
        for i in 0..n {
            self.offsets[i + 1] += self.offsets[i];
        }
        self.partners.clear();
        self.partners.resize(self.offsets[n] as usize, 0);
        let offsets = &self.offsets;
        let mut rest = &mut self.partners[..];
        let rows = self.trees.iter_mut().map(|tree| {
            let ids = tree.ids.clone();
            let len = (offsets[ids.end] - offsets[ids.start]) as usize;
            let (mine, others) = std::mem::take(&mut rest).split_at_mut(len);
            rest = others;
            (tree, &offsets[ids.start..=ids.end], mine)
        });
        fork::for_each_part(pool, rows, |_, (tree, ends, partners)| {
            let (first, base) = (tree.ids.start as u32, ends[0]);
            let cursor = &mut tree.cursors;
            cursor.clear();
            cursor.extend(ends[..ends.len() - 1].iter().map(|&e| e - base));
            for &(a, b) in tree.pairs.iter().chain(&tree.across) {
                let k = &mut cursor[(a - first) as usize];
                partners[*k as usize] = b;
                *k += 1;
            }
            for w in ends.windows(2) {
                let row = &mut partners[(w[0] - base) as usize..(w[1] - base) as usize];
                row.sort_unstable();
                debug_assert!(row.windows(2).all(|p| p[0] < p[1]), "a pair reported twice");
            }
        });
    }

    /// The CSR rows of the grid's pairs (`raw_pairs`).
    fn build_rows(&mut self, n: usize) {
        self.offsets.clear();
        self.offsets.resize(n + 1, 0);
        for &(a, _) in &self.raw_pairs {
            self.offsets[a as usize + 1] += 1;
        }
        for i in 0..n {
            self.offsets[i + 1] += self.offsets[i];
        }
        self.partners.clear();
        self.partners.resize(self.raw_pairs.len(), 0);
        let fill = &mut self.cursors;
        fill.clear();
        fill.extend_from_slice(&self.offsets[..n]);
        for &(a, b) in &self.raw_pairs {
            let k = &mut fill[a as usize];
            self.partners[*k as usize] = b;
            *k += 1;
        }
        for i in 0..n {
            let row = &mut self.partners[self.offsets[i] as usize..self.offsets[i + 1] as usize];
            row.sort_unstable();
        }
        // A pair may be reported twice by a finder; rows are sorted, so drop repeats.
        let mut write = 0usize;
        let new_offsets = &mut self.deduped;
        new_offsets.clear();
        new_offsets.resize(n + 1, 0);
        for i in 0..n {
            let (s, e) = (self.offsets[i] as usize, self.offsets[i + 1] as usize);
            let mut last = u32::MAX;
            for k in s..e {
                let p = self.partners[k];
                if p != last {
                    self.partners[write] = p;
                    write += 1;
                    last = p;
                }
            }
            new_offsets[i + 1] = write as u32;
        }
        self.partners.truncate(write);
        std::mem::swap(&mut self.offsets, &mut self.deduped);
    }

    /// The candidate partners `j > i` of disk `i`, sorted.
    #[inline]
    pub fn partners(&self, i: usize) -> &[u32] {
        &self.partners[self.offsets[i] as usize..self.offsets[i + 1] as usize]
    }

    /// Part `t` of `parts` of the disks, cut where the candidate pairs
    /// (the narrow phase's work) are near equal: contiguous ranges that
    /// tile the disks in order.
    pub fn rows_of_part(&self, parts: usize, t: usize) -> Range<usize> {
        let n = self.offsets.len().saturating_sub(1);
        if parts <= 1 {
            return 0..n;
        }
        let total = self.partners.len() as u64;
        // The first disk whose row starts at or beyond a share of the pairs.
        let cut = |t: usize| {
            if t == 0 {
                0
            } else if t == parts {
                n
            } else {
                let share = (total * t as u64 / parts as u64) as u32;
                self.offsets[..n].partition_point(|&o| o < share)
            }
        };
        cut(t)..cut(t + 1)
    }

    /// Number of candidate pairs.
    pub fn pair_count(&self) -> usize {
        self.partners.len()
    }

    /// All candidate pairs, in (i, j) order.
    pub fn pairs(&self) -> Vec<(u32, u32)> {
        let n = self.offsets.len().saturating_sub(1);
        (0..n)
            .flat_map(|i| self.partners(i).iter().map(move |&j| (i as u32, j)))
            .collect()
    }
}

/// One tree of the BVH: the disks `ids` (leaf `l` is disk `ids.start +
/// l`), the boxes of the last rebuild, and the pairs found within it.
#[derive(Default)]
struct PartTree {
    ids: Range<usize>,
    /// Refitted to the new boxes at each rebuild (same leaves, same
    /// topology) and built afresh every `BVH_REBUILD_EVERY` rebuilds (in
    /// place: no allocation), and as a new tree the first time.
    bvh: Option<Bvh>,
    workspace: BvhWorkspace,
    aabbs: Vec<Aabb>,
    /// Pairs `(i, j)`, `i < j`, in disk ids: within the tree, and with a
    /// later tree's disks.
    pairs: Vec<(u32, u32)>,
    across: Vec<(u32, u32)>,
    /// The rows' write cursors (scratch of `build_rows_by_tree`).
    cursors: Vec<u32>,
}

impl PartTree {
    /// Boxes the disks enlarged by `grow`, refits (or builds) the tree and
    /// finds the pairs within it that `keeps`.
    fn refit_and_find(
        &mut self,
        x: &[f64],
        y: &[f64],
        radius: &[f64],
        grow: f64,
        fresh: bool,
        keeps: &(impl Fn(u32, u32) -> bool + Sync),
    ) {
        let ids = self.ids.clone();
        self.aabbs.clear();
        self.aabbs.extend(ids.clone().map(|i| {
            let e = radius[i] + grow;
            Aabb::new(
                Point2::new(x[i] - e, y[i] - e),
                Point2::new(x[i] + e, y[i] + e),
            )
        }));
        // Refitting keeps the pairs exact (every pair of overlapping boxes
        // is found whatever the tree); only the traversal's speed depends
        // on the tree's quality, hence the fresh builds from time to time,
        // in place (no allocation) while the leaves are the same disks.
        match &mut self.bvh {
            Some(tree) if tree.leaf_count() as usize == ids.len() => {
                for (l, aabb) in self.aabbs.iter().enumerate() {
                    tree.insert_or_update_partially(*aabb, l as u32, 0.0);
                }
                if fresh {
                    tree.rebuild(&mut self.workspace, BvhBuildStrategy::Binned);
                } else {
                    tree.refit(&mut self.workspace);
                }
            }
            _ => self.bvh = Some(Bvh::from_leaves(BvhBuildStrategy::Binned, &self.aabbs)),
        }
        let bvh = self.bvh.as_ref().expect("built above");
        let (pairs, first) = (&mut self.pairs, ids.start as u32);
        pairs.clear();
        bvh.traverse_bvtt_single_tree::<false>(&mut self.workspace, &mut |a, b| {
            let (a, b) = (first + a.min(b), first + a.max(b));
            if keeps(a, b) {
                pairs.push((a, b));
            }
        });
    }

    /// Appends to `across` the pairs between this tree's disks and
    /// `other`'s (higher ids) that `keeps`.
    fn pairs_with(&mut self, other: &PartTree, keeps: &impl Fn(u32, u32) -> bool) {
        let out = &mut self.across;
        let (Some(a), Some(b)) = (&self.bvh, &other.bvh) else {
            return;
        };
        let (fa, fb) = (self.ids.start as u32, other.ids.start as u32);
        for (i, j) in a.leaf_pairs(b, |p, q| p.intersects(q)) {
            let (i, j) = (fa + i, fb + j);
            if keeps(i, j) {
                out.push((i, j));
            }
        }
    }
}

/// A uniform grid of square cells, each at least one enlarged diameter wide,
/// so that overlapping disks are in the same or in neighbouring cells.
#[derive(Default)]
struct CellGrid {
    cell_start: Vec<u32>,
    cell_items: Vec<u32>,
    cell_of: Vec<u32>,
    /// The cells' write cursors (scratch, kept so that a rebuild allocates nothing).
    cursors: Vec<u32>,
}

impl CellGrid {
    fn find_pairs(
        &mut self,
        x: &[f64],
        y: &[f64],
        radius: &[f64],
        grow: f64,
        out: &mut Vec<(u32, u32)>,
    ) {
        let n = x.len();
        if n < 2 {
            return;
        }
        let rmax = radius.iter().cloned().fold(0.0, f64::max) + grow;
        let cell = 2.0 * rmax;
        let (mut xmin, mut ymin, mut xmax, mut ymax) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for i in 0..n {
            xmin = xmin.min(x[i]);
            ymin = ymin.min(y[i]);
            xmax = xmax.max(x[i]);
            ymax = ymax.max(y[i]);
        }
        // Cap the grid size: a few stray disks far away must not allocate a huge grid.
        let mut cell = cell;
        let span = (xmax - xmin).max(ymax - ymin);
        let max_cells_per_side = (4.0 * (n as f64).sqrt()).max(16.0);
        if span / cell > max_cells_per_side {
            cell = span / max_cells_per_side;
        }
        let nx = ((xmax - xmin) / cell).floor() as usize + 1;
        let ny = ((ymax - ymin) / cell).floor() as usize + 1;
        let ncell = nx * ny;
        self.cell_of.clear();
        self.cell_of.extend((0..n).map(|i| {
            let cx = ((x[i] - xmin) / cell) as usize;
            let cy = ((y[i] - ymin) / cell) as usize;
            (cy.min(ny - 1) * nx + cx.min(nx - 1)) as u32
        }));
        self.cell_start.clear();
        self.cell_start.resize(ncell + 1, 0);
        for &c in &self.cell_of {
            self.cell_start[c as usize + 1] += 1;
        }
        for c in 0..ncell {
            self.cell_start[c + 1] += self.cell_start[c];
        }
        self.cell_items.clear();
        self.cell_items.resize(n, 0);
        let fill = &mut self.cursors;
        fill.clear();
        fill.extend_from_slice(&self.cell_start[..ncell]);
        for (i, &c) in self.cell_of.iter().enumerate() {
            self.cell_items[fill[c as usize] as usize] = i as u32;
            fill[c as usize] += 1;
        }
        // With a capped grid a disk may span several cells: search as many
        // neighbouring cells as its reach needs.
        let layers = ((2.0 * rmax) / cell).ceil().max(1.0) as isize;
        for i in 0..n {
            let c = self.cell_of[i] as usize;
            let (cx, cy) = ((c % nx) as isize, (c / nx) as isize);
            for dy in -layers..=layers {
                let yy = cy + dy;
                if yy < 0 || yy >= ny as isize {
                    continue;
                }
                for dx in -layers..=layers {
                    let xx = cx + dx;
                    if xx < 0 || xx >= nx as isize {
                        continue;
                    }
                    let cc = yy as usize * nx + xx as usize;
                    for &j in &self.cell_items
                        [self.cell_start[cc] as usize..self.cell_start[cc + 1] as usize]
                    {
                        let j = j as usize;
                        if j <= i {
                            continue;
                        }
                        let ei = radius[i] + grow;
                        let ej = radius[j] + grow;
                        if (x[i] - x[j]).abs() < ei + ej && (y[i] - y[j]).abs() < ei + ej {
                            out.push((i as u32, j as u32));
                        }
                    }
                }
            }
        }
    }
}

/// All pairs `(i, j)`, `i < j`, not both fixed, whose gap is below `reach`:
/// the O(n^2) reference the broad phase is tested against.
pub fn brute_force_pairs(
    x: &[f64],
    y: &[f64],
    radius: &[f64],
    fixed: &[bool],
    reach: f64,
) -> Vec<(u32, u32)> {
    let n = x.len();
    let mut out = Vec::new();
    for i in 0..n {
        for j in i + 1..n {
            if fixed[i] && fixed[j] {
                continue;
            }
            let gap = (x[i] - x[j]).hypot(y[i] - y[j]) - radius[i] - radius[j];
            if gap < reach {
                out.push((i as u32, j as u32));
            }
        }
    }
    out
}
