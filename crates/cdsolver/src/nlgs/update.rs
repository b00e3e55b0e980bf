//! One contact's update: the local problem on the relative velocity
//! (the diagonal Delassus block of two disks), solved exactly, and the
//! change of impulse pushed to both bodies, for one row, two rows in an
//! SSE2 register or four in an AVX one (the same IEEE operations per lane).

use super::*;

/// The local relative velocity (u_n, u_t) of a contact with normal n
/// between bodies i and j (each vx, vy, rim velocity, 1/m).
#[inline(always)]
pub(super) fn relative_velocity<L: Lanes>(nx: L, ny: L, bi: &[L; 4], bj: &[L; 4]) -> (L, L) {
    let dvx = bi[0] - bj[0];
    let dvy = bi[1] - bj[1];
    // t = n turned by +90 degrees; a spin w at the contact point -r n moves it by -w r t.
    let un = dvx * nx + dvy * ny;
    let ut = -dvx * ny + dvy * nx - bi[2] - bj[2];
    (un, ut)
}

/// The velocities (vx, vy, rim) of bodies i and j after the impulse change
/// (dn, drt) in the frame of normal n: P = dn n + drt t on body i, -P on
/// body j; both rims change by -r^2 drt / I = -2 drt / m.
#[inline(always)]
pub(super) fn pushed<L: Lanes>(
    nx: L,
    ny: L,
    dn: L,
    drt: L,
    bi: &[L; 4],
    bj: &[L; 4],
) -> ([L; 3], [L; 3]) {
    let px = dn * nx - drt * ny;
    let py = dn * ny + drt * nx;
    let two_drt = L::splat(2.0) * drt;
    (
        [
            bi[0] + px * bi[3],
            bi[1] + py * bi[3],
            bi[2] - two_drt * bi[3],
        ],
        [
            bj[0] + -px * bj[3],
            bj[1] + -py * bj[3],
            bj[2] - two_drt * bj[3],
        ],
    )
}

/// Loop constants, hoisted out of the settings so the hot loop keeps them in registers.
#[derive(Clone, Copy)]
pub(super) struct Hot {
    pub(super) friction: f64,
    pub(super) relaxation: f64,
}

/// What one contact update reads: the contact's row and its two bodies,
/// one contact per lane.
#[derive(Clone, Copy)]
pub(super) struct UpdateIn<L> {
    pub(super) nx: L,
    pub(super) ny: L,
    pub(super) inv_nn: L,
    pub(super) shift_n: L,
    pub(super) cohesion: L,
    pub(super) rn: L,
    pub(super) rt: L,
    /// Body i: vx, vy, rim, 1/m.
    pub(super) bi: [L; 4],
    /// Body j: vx, vy, rim, 1/m.
    pub(super) bj: [L; 4],
}

/// What one contact update writes, and its terms of the convergence check.
#[derive(Clone, Copy)]
pub(super) struct UpdateOut<L> {
    pub(super) rn: L,
    pub(super) rt: L,
    /// Body i: vx, vy, rim.
    pub(super) bi: [L; 3],
    /// Body j: vx, vy, rim.
    pub(super) bj: [L; 3],
    /// |W dR|^2 (check passes only).
    pub(super) dw2: L,
    /// |W R|^2 (check passes only).
    pub(super) wr2: L,
}

/// One contact update, written once for one contact (`f64`) or two
/// independent contacts at once ([`F64x2`]): the local velocity, the exact
/// local solve, and the change of impulse pushed to both bodies.
#[inline(always)]
pub(super) fn local_update<L: Lanes, const CHECK: bool, const RELAX: bool, const SHIFTED: bool>(
    x: &UpdateIn<L>,
    s: Hot,
) -> UpdateOut<L> {
    // A compile-time cone, so the bound has no branch in the hot loop.
    let cone = if SHIFTED {
        FrictionCone::Shifted
    } else {
        FrictionCone::Unshifted
    };
    let friction = L::splat(s.friction);
    let (un, ut) = relative_velocity(x.nx, x.ny, &x.bi, &x.bj);
    let inv_nn = x.inv_nn;
    let (mut rn, mut rt) = solve_local(
        x.rn,
        x.rt,
        un + x.shift_n,
        ut,
        inv_nn,
        inv_nn * L::splat(1.0 / 3.0),
        friction,
        x.cohesion,
        cone,
    );
    if RELAX {
        let w = L::splat(s.relaxation);
        let keep = L::splat(1.0 - s.relaxation);
        rn = max(keep * x.rn + w * rn, L::splat(0.0));
        let bound = friction_bound(rn, x.cohesion, friction, cone);
        rt = min(max(keep * x.rt + w * rt, -bound), bound);
    }
    let dn = rn - x.rn;
    let drt = rt - x.rt;
    let (out_i, out_j) = pushed(x.nx, x.ny, dn, drt, &x.bi, &x.bj);
    let (mut dw2, mut wr2) = (L::splat(0.0), L::splat(0.0));
    if CHECK {
        // Local velocities W dR and W R, with W_nn = 1 / inv_nn and W_tt = 3 W_nn.
        let w_nn = L::splat(1.0) / inv_nn;
        let w_tt = L::splat(3.0) * w_nn;
        let dwn = w_nn * dn;
        let dwt = w_tt * drt;
        dw2 = dwn * dwn + dwt * dwt;
        let wrn = w_nn * (rn - x.cohesion);
        let wrt = w_tt * rt;
        wr2 = wrn * wrn + wrt * wrt;
    }
    UpdateOut {
        rn,
        rt,
        bi: out_i,
        bj: out_j,
        dw2,
        wr2,
    }
}

/// Updates row `k`.
#[inline(always)]
pub(super) fn update<const CHECK: bool, const RELAX: bool, const SHIFTED: bool>(
    r: RowsView,
    k: usize,
    b: BodyView,
    s: Hot,
    acc: &mut CheckAcc,
) {
    debug_assert!(k < r.len);
    // SAFETY: k < r.len (RowsView's contract).
    let (i, j) = unsafe { (*r.bi.add(k), *r.bj.add(k)) };
    let (bi, bj) = (b.get(i), b.get(j));
    let at = |p: *const f64| unsafe { *p.add(k) };
    let x = UpdateIn {
        nx: at(r.nx),
        ny: at(r.ny),
        inv_nn: at(r.inv_nn),
        shift_n: at(r.shift_n),
        cohesion: at(r.cohesion),
        rn: at(r.rn),
        rt: at(r.rt),
        bi: bi.as_array(),
        bj: bj.as_array(),
    };
    let y = local_update::<f64, CHECK, RELAX, SHIFTED>(&x, s);
    unsafe {
        *r.rn.add(k) = y.rn;
        *r.rt.add(k) = y.rt;
    }
    b.set(i, y.bi);
    b.set(j, y.bj);
    if CHECK {
        acc.add(y.dw2, y.wr2);
    }
}

/// The bodies of rows `k` and `k + 1` (which share none), for updates one
/// row per lane: `side[0]` the rows' bodies i, `side[1]` their bodies j.
#[derive(Clone, Copy)]
pub(super) struct PairBodies {
    pub(super) side: [[*mut SolverBody; 2]; 2],
}

impl PairBodies {
    #[inline(always)]
    pub(super) fn of(r: RowsView, k: usize, b: BodyView) -> PairBodies {
        debug_assert!(k + 1 < r.len);
        // SAFETY: k + 1 < r.len (RowsView's contract); the slots are in
        // bounds (checked once per solve) and the four distinct (mark_pairs).
        let slot = |p: *const u32, l: usize| b.at(unsafe { *p.add(k + l) });
        PairBodies {
            side: [
                [slot(r.bi, 0), slot(r.bi, 1)],
                [slot(r.bj, 0), slot(r.bj, 1)],
            ],
        }
    }

    /// Side `s`'s vx, vy, rim and 1/m, one row per lane.
    #[inline(always)]
    pub(super) fn gather(&self, s: usize) -> [F64x2; 4] {
        let [pa, pb] = self.side[s];
        // SAFETY: see `of`.
        unsafe {
            [
                F64x2::gather(&(*pa).vx, &(*pb).vx),
                F64x2::gather(&(*pa).vy, &(*pb).vy),
                F64x2::gather(&(*pa).rim, &(*pb).rim),
                F64x2::gather(&(*pa).inv_mass, &(*pb).inv_mass),
            ]
        }
    }

    /// Writes the new vx, vy, rim of bodies i and j.
    #[inline(always)]
    pub(super) fn scatter(&self, vi: [F64x2; 3], vj: [F64x2; 3]) {
        for ([pa, pb], v) in self.side.into_iter().zip([vi, vj]) {
            // SAFETY: see `of`.
            unsafe {
                v[0].scatter(&mut (*pa).vx, &mut (*pb).vx);
                v[1].scatter(&mut (*pa).vy, &mut (*pb).vy);
                v[2].scatter(&mut (*pa).rim, &mut (*pb).rim);
            }
        }
    }
}

/// Updates rows `k` and `k + 1`, which share no body, one per lane: the
/// same bits as updating them one after the other (`k` first, or `k + 1`
/// first with `REVERSED`, the order of the convergence sums), in about half
/// the instructions.
#[inline(always)]
pub(super) fn update_pair<
    const CHECK: bool,
    const RELAX: bool,
    const SHIFTED: bool,
    const REVERSED: bool,
>(
    r: RowsView,
    k: usize,
    b: BodyView,
    s: Hot,
    acc: &mut CheckAcc,
) {
    debug_assert!(k + 1 < r.len);
    let bodies = PairBodies::of(r, k, b);
    let l = |p: *const f64| unsafe { F64x2::load(p.add(k)) };
    let x = UpdateIn {
        nx: l(r.nx),
        ny: l(r.ny),
        inv_nn: l(r.inv_nn),
        shift_n: l(r.shift_n),
        cohesion: l(r.cohesion),
        rn: l(r.rn),
        rt: l(r.rt),
        bi: bodies.gather(0),
        bj: bodies.gather(1),
    };
    let y = local_update::<F64x2, CHECK, RELAX, SHIFTED>(&x, s);
    unsafe {
        y.rn.store(r.rn.add(k));
        y.rt.store(r.rt.add(k));
    }
    bodies.scatter(y.bi, y.bj);
    if CHECK {
        let (dw2, wr2) = (y.dw2.lanes(), y.wr2.lanes());
        let (first, second) = if REVERSED { (1, 0) } else { (0, 1) };
        acc.add(dw2[first], wr2[first]);
        acc.add(dw2[second], wr2[second]);
    }
}

/// Updates rows `k..k + 4`, which share no body, one per lane (AVX): the
/// same bits as updating them one after the other. Without AVX (not
/// x86-64), as two pairs.
#[inline(always)]
pub(super) fn update_quad<const CHECK: bool, const RELAX: bool, const SHIFTED: bool>(
    r: RowsView,
    k: usize,
    b: BodyView,
    s: Hot,
    acc: &mut CheckAcc,
) {
    #[cfg(target_arch = "x86_64")]
    {
        use crate::lanes::F64x4;
        debug_assert!(k + 3 < r.len);
        // SAFETY: k + 3 < r.len (the forward walk's contract); the slots
        // are in bounds (checked once per solve) and the eight distinct
        // (Walks::fill); only a function compiled for AVX, called once it
        // is detected, runs this (sweep_quads).
        let slot = |p: *const u32, l: usize| unsafe { *p.add(k + l) };
        // A SolverBody is vx, vy, rim, 1/m: four f64.
        const _: () = assert!(std::mem::size_of::<SolverBody>() == 32);
        let pi: [*mut f64; 4] = std::array::from_fn(|l| b.at(slot(r.bi, l)).cast::<f64>());
        let pj: [*mut f64; 4] = std::array::from_fn(|l| b.at(slot(r.bj, l)).cast::<f64>());
        unsafe {
            let bi = F64x4::load_transposed(pi.map(|p| p.cast_const()));
            let bj = F64x4::load_transposed(pj.map(|p| p.cast_const()));
            let l = |p: *const f64| F64x4::load(p.add(k));
            let x = UpdateIn {
                nx: l(r.nx),
                ny: l(r.ny),
                inv_nn: l(r.inv_nn),
                shift_n: l(r.shift_n),
                cohesion: l(r.cohesion),
                rn: l(r.rn),
                rt: l(r.rt),
                bi,
                bj,
            };
            let y = local_update::<F64x4, CHECK, RELAX, SHIFTED>(&x, s);
            y.rn.store(r.rn.add(k));
            y.rt.store(r.rt.add(k));
            // 1/m goes back unchanged with the velocities.
            F64x4::store_transposed([y.bi[0], y.bi[1], y.bi[2], bi[3]], pi);
            F64x4::store_transposed([y.bj[0], y.bj[1], y.bj[2], bj[3]], pj);
            if CHECK {
                let (dw2, wr2) = (y.dw2.lanes(), y.wr2.lanes());
                for l in 0..4 {
                    acc.add(dw2[l], wr2[l]);
                }
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        update_pair::<CHECK, RELAX, SHIFTED, false>(r, k, b, s, acc);
        update_pair::<CHECK, RELAX, SHIFTED, false>(r, k + 2, b, s, acc);
    }
}
