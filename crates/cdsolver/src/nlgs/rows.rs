//! The solver's rows and bodies: the layouts the sweeps read (one
//! array per field of a row, a body on half a cache line), the raw views
//! the sweeps write through, and the pairs of rows that share no body.

use super::*;

/// One contact as the solver sees it, in sweep order: one cache line.
///
/// For disks the local Delassus block is diagonal with W_tt = 3 W_nn
/// (I = m r^2 / 2 gives r^2 / I = 2 / m), so one inverse is stored.
#[derive(Debug, Clone, Copy, Default)]
#[repr(C, align(64))]
pub struct SolverContact {
    pub bi: u32,
    pub bj: u32,
    pub nx: f64,
    pub ny: f64,
    /// 1 / W_nn, with W_nn = 1/m_i + 1/m_j.
    pub inv_w_nn: f64,
    /// u~_n = u_n + shift_n (gap correction or Newton restitution), m/s.
    pub shift_n: f64,
    /// h F_c, N s (0 when not cohesive).
    pub cohesion_impulse: f64,
    /// Shifted normal impulse R~_n = R_n + h F_c, N s.
    pub rn_shifted: f64,
    /// Tangential impulse R_t, N s.
    pub rt: f64,
}

/// A body as the solver sees it, on half a cache line: its velocity and
/// its inverse mass. Walls are a sentinel body with zeros.
///
/// The spin is kept as the rim velocity w = omega r: for a disk
/// (I = m r^2 / 2) a tangential impulse P changes it by -2 P / m, so the
/// loop needs neither the radius nor the inertia.
#[derive(Debug, Clone, Copy, Default)]
#[repr(C, align(32))]
pub struct SolverBody {
    pub vx: f64,
    pub vy: f64,
    /// omega r, m/s.
    pub rim: f64,
    /// 1/m (0 for fixed bodies and walls).
    pub inv_mass: f64,
}

/// The rows as the sweeps read them: one array per field, in sweep order,
/// so that a field of two consecutive rows is one 16-byte load. Filled from
/// [`Nlgs::rows`] at the start of a solve; the impulses go back at its end.
#[derive(Default)]
pub struct RowArrays {
    pub(super) bi: Vec<u32>,
    pub(super) bj: Vec<u32>,
    pub(super) nx: Vec<f64>,
    pub(super) ny: Vec<f64>,
    pub(super) inv_nn: Vec<f64>,
    pub(super) shift_n: Vec<f64>,
    pub(super) cohesion: Vec<f64>,
    pub(super) rn: Vec<f64>,
    pub(super) rt: Vec<f64>,
}

impl RowArrays {
    /// Loads `rows`, in parts on the pool's threads (see [`crate::fork`]),
    /// and checks that each names two different bodies below `n_bodies`.
    pub(super) fn load(
        &mut self,
        rows: &[SolverContact],
        n_bodies: usize,
        pool: Option<&rayon::ThreadPool>,
    ) {
        let n = rows.len();
        macro_rules! resize {
            ($($field:ident),*) => { $(self.$field.resize(n, Default::default());)* };
        }
        // Every element is overwritten below: resizing only fills what grows.
        resize!(bi, bj, nx, ny, inv_nn, shift_n, cohesion, rn, rt);
        let per = fork::part_len(pool, n);
        let a = self;
        let parts = rows
            .chunks(per)
            .zip(a.bi.chunks_mut(per).zip(a.bj.chunks_mut(per)))
            .zip(a.nx.chunks_mut(per).zip(a.ny.chunks_mut(per)))
            .zip(a.inv_nn.chunks_mut(per).zip(a.shift_n.chunks_mut(per)))
            .zip(a.cohesion.chunks_mut(per))
            .zip(a.rn.chunks_mut(per).zip(a.rt.chunks_mut(per)));
        let in_range = AtomicBool::new(true);
        fork::for_each_part(pool, parts, |_, part| {
            let (((((rows, (bi, bj)), (nx, ny)), (inv_nn, shift_n)), cohesion), (rn, rt)) = part;
            // One pass over the rows (nine would read them nine times).
            let (mut named, mut twice) = (0u32, false);
            for (k, c) in rows.iter().enumerate() {
                bi[k] = c.bi;
                bj[k] = c.bj;
                nx[k] = c.nx;
                ny[k] = c.ny;
                inv_nn[k] = c.inv_w_nn;
                shift_n[k] = c.shift_n;
                cohesion[k] = c.cohesion_impulse;
                rn[k] = c.rn_shifted;
                rt[k] = c.rt;
                named = named.max(c.bi.max(c.bj));
                twice |= c.bi == c.bj;
            }
            if named as usize >= n_bodies || twice {
                in_range.store(false, Ordering::Relaxed);
            }
        });
        assert!(
            in_range.into_inner(),
            "a row names a body beyond the {n_bodies} slots, or one body twice"
        );
    }

    /// The impulses back into `rows`, in parts like [`RowArrays::load`].
    pub(super) fn store_impulses(
        &self,
        rows: &mut [SolverContact],
        pool: Option<&rayon::ThreadPool>,
    ) {
        let per = fork::part_len(pool, rows.len());
        let parts = rows
            .chunks_mut(per)
            .zip(self.rn.chunks(per).zip(self.rt.chunks(per)));
        fork::for_each_part(pool, parts, |_, (rows, (rn, rt))| {
            for ((c, &rn), &rt) in rows.iter_mut().zip(rn).zip(rt) {
                c.rn_shifted = rn;
                c.rt = rt;
            }
        });
    }

    pub(super) fn view(&mut self) -> RowsView {
        let len = self.rn.len();
        assert!([
            self.bi.len(),
            self.bj.len(),
            self.nx.len(),
            self.ny.len(),
            self.inv_nn.len(),
            self.shift_n.len(),
            self.cohesion.len(),
            self.rt.len()
        ]
        .iter()
        .all(|&l| l == len));
        RowsView {
            bi: self.bi.as_ptr(),
            bj: self.bj.as_ptr(),
            nx: self.nx.as_ptr(),
            ny: self.ny.as_ptr(),
            inv_nn: self.inv_nn.as_ptr(),
            shift_n: self.shift_n.as_ptr(),
            cohesion: self.cohesion.as_ptr(),
            rn: self.rn.as_mut_ptr(),
            rt: self.rt.as_mut_ptr(),
            len,
        }
    }
}

/// Raw access to a range of the row arrays during a sweep. SAFETY
/// contract: made by [`RowArrays::view`] (every array `len` long) or
/// [`RowsView::range`] of one; the sweeps read index `k < len` only, and
/// only one thread writes a range's impulses at a time (see [`BodyView`]).
#[derive(Clone, Copy)]
pub(super) struct RowsView {
    pub(super) bi: *const u32,
    pub(super) bj: *const u32,
    pub(super) nx: *const f64,
    pub(super) ny: *const f64,
    pub(super) inv_nn: *const f64,
    pub(super) shift_n: *const f64,
    pub(super) cohesion: *const f64,
    pub(super) rn: *mut f64,
    pub(super) rt: *mut f64,
    pub(super) len: usize,
}

unsafe impl Send for RowsView {}
unsafe impl Sync for RowsView {}

impl RowsView {
    /// The rows as the energy step reads them, and their impulses.
    ///
    /// SAFETY: between sweeps only, with no other thread touching these
    /// rows, and the slices dropped before the next sweep.
    pub(super) unsafe fn step_rows<'a>(self) -> (StepRows<'a>, &'a mut [f64], &'a mut [f64]) {
        let n = self.len;
        let whole = |p: *const f64| unsafe { std::slice::from_raw_parts(p, n) };
        let rows = StepRows {
            bi: unsafe { std::slice::from_raw_parts(self.bi, n) },
            bj: unsafe { std::slice::from_raw_parts(self.bj, n) },
            nx: whole(self.nx),
            ny: whole(self.ny),
            shift_n: whole(self.shift_n),
            cohesion: whole(self.cohesion),
        };
        let (rn, rt) = unsafe { self.impulses_mut() };
        (rows, rn, rt)
    }

    /// The energy step on every row and body (see [`crate::energy`]).
    ///
    /// SAFETY: between sweeps only, with no other thread sweeping or
    /// touching the bodies.
    pub(super) unsafe fn energy_step(
        self,
        energy: &mut EnergyStep,
        bodies: &mut [SolverBody],
        s: &SolveSettings,
    ) {
        let (rows, rn, rt) = unsafe { self.step_rows() };
        energy.step(&rows, rn, rt, bodies, s.friction, s.cone);
    }

    /// Keeps the state before a sweep for the energy step.
    ///
    /// SAFETY: as for [`RowsView::energy_step`].
    pub(super) unsafe fn keep_for_energy(
        self,
        energy: &mut EnergyStep,
        slot: Slot,
        bodies: &[SolverBody],
    ) {
        let (rn, rt) = unsafe { self.impulses_mut() };
        energy.keep(slot, rn, rt, bodies);
    }

    /// The impulses R~_n and R_t of every row, for the mixing.
    ///
    /// SAFETY: between sweeps only, with no other thread sweeping, and the
    /// slices dropped before the next sweep.
    pub(super) unsafe fn impulses_mut<'a>(self) -> (&'a mut [f64], &'a mut [f64]) {
        unsafe {
            (
                std::slice::from_raw_parts_mut(self.rn, self.len),
                std::slice::from_raw_parts_mut(self.rt, self.len),
            )
        }
    }

    /// The impulse arrays, for the mixing's ranges (a method, so that a
    /// closure captures the whole view, which is Sync, not the pointer).
    pub(super) fn rn_ptr(self) -> *mut f64 {
        self.rn
    }

    pub(super) fn rt_ptr(self) -> *mut f64 {
        self.rt
    }

    /// Rows `lo..hi` of this view.
    pub(super) fn range(self, lo: usize, hi: usize) -> RowsView {
        assert!(lo <= hi && hi <= self.len);
        unsafe {
            RowsView {
                bi: self.bi.add(lo),
                bj: self.bj.add(lo),
                nx: self.nx.add(lo),
                ny: self.ny.add(lo),
                inv_nn: self.inv_nn.add(lo),
                shift_n: self.shift_n.add(lo),
                cohesion: self.cohesion.add(lo),
                rn: self.rn.add(lo),
                rt: self.rt.add(lo),
                len: hi - lo,
            }
        }
    }
}

/// A slot of the solver bodies that holds no world body (a zero body that
/// keeps two bands' bodies off each other's cache lines).
pub const PADDING: u32 = u32::MAX;

/// Padding slots between two threads' bodies: four 32-byte slots, a pair
/// of cache lines, which is what adjacent-line prefetch shares.
pub const PADDING_SLOTS: usize = 4;

/// Raw access to the solver bodies during a sweep.
///
/// SAFETY contract: `solve` checks once that every row's indices are in
/// bounds; rows never name the same body twice. In the sequential sweep the
/// view comes from an exclusive borrow. In the parallel sweep, the bands
/// swept at once (all even, or all odd) touch disjoint sets of movable
/// bodies (band b's rows touch bands b and b + 1 only), each thread's
/// rows name its own copy of the immovable bodies ([`private_immovables`]),
/// and the seam is swept by one thread while the others wait at a barrier,
/// so no two threads touch the same memory at once.
#[derive(Clone, Copy)]
pub(super) struct BodyView {
    pub(super) ptr: *mut SolverBody,
}

unsafe impl Send for BodyView {}
unsafe impl Sync for BodyView {}

impl BodyView {
    #[inline(always)]
    pub(super) fn get(self, i: u32) -> SolverBody {
        unsafe { *self.ptr.add(i as usize) }
    }

    #[inline(always)]
    pub(super) fn at(self, i: u32) -> *mut SolverBody {
        unsafe { self.ptr.add(i as usize) }
    }

    /// Writes a body's new velocity.
    #[inline(always)]
    pub(super) fn set(self, i: u32, v: [f64; 3]) {
        let b = unsafe { &mut *self.ptr.add(i as usize) };
        b.vx = v[0];
        b.vy = v[1];
        b.rim = v[2];
    }
}

/// A solver body as the update reads it: vx, vy, rim velocity, 1/m.
impl SolverBody {
    #[inline(always)]
    pub(super) fn as_array(&self) -> [f64; 4] {
        [self.vx, self.vy, self.rim, self.inv_mass]
    }
}

/// Marks the rows that may be updated together with the next one:
/// `pairs[k]` when rows `k` and `k + 1` share no body slot. Read from the
/// rows' slot arrays (`bi`, `bj` of [`RowArrays`]: 8 bytes a row, still in
/// cache after the load, where a [`SolverContact`] is a cache line).
pub(super) fn mark_pairs(slots: Slots, pairs: &mut Vec<bool>, pool: Option<&rayon::ThreadPool>) {
    let n = slots.len();
    pairs.resize(n, false);
    let per = fork::part_len(pool, n);
    fork::for_each_part(pool, pairs.chunks_mut(per), |t, part| {
        let first = t * per;
        // Rows first.. against rows first + 1.., as slices (vectorised);
        // the last row has no next one.
        let end = (first + part.len()).min(n - 1);
        let (bi, bj) = (&slots.bi[first..=end], &slots.bj[first..=end]);
        let next = bi[1..].iter().zip(&bj[1..]);
        for ((pair, (&ai, &aj)), (&ci, &cj)) in part.iter_mut().zip(bi.iter().zip(bj)).zip(next) {
            *pair = (ai != ci) & (ai != cj) & (aj != ci) & (aj != cj);
        }
        if first + part.len() == n {
            part[part.len() - 1] = false;
        }
    });
}

/// The body slots of the rows in sweep order (`bi[k]`, `bj[k]` of row `k`).
#[derive(Clone, Copy)]
pub(super) struct Slots<'a> {
    pub(super) bi: &'a [u32],
    pub(super) bj: &'a [u32],
}

impl<'a> Slots<'a> {
    pub(super) fn of(arrays: &'a RowArrays) -> Self {
        assert_eq!(arrays.bi.len(), arrays.bj.len());
        Slots {
            bi: &arrays.bi,
            bj: &arrays.bj,
        }
    }

    pub(super) fn len(&self) -> usize {
        self.bi.len()
    }

    /// Whether rows `k` and `l` name four different body slots.
    #[inline]
    pub(super) fn share_no_body(&self, k: usize, l: usize) -> bool {
        let (a, b) = ((self.bi[k], self.bj[k]), (self.bi[l], self.bj[l]));
        // `&`, not `&&`: no branch, so that loops over rows vectorise.
        (a.0 != b.0) & (a.0 != b.1) & (a.1 != b.0) & (a.1 != b.1)
    }
}
