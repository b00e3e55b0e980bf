//! The band partition of the parallel NLGS ([`BandPartition`]): the
//! grains sorted by x into bands, the solver's body slots band by band,
//! the band that sweeps a contact, and the counting sort that orders the
//! rows band by band. It runs at every step at `threads > 1`, so it is
//! written to cost little: last step's order reused, counters kept in
//! registers.

use crate::bodies::BodySet;
use crate::contacts::split_key;
use crate::nlgs::{interleave, Nlgs, PADDING, PADDING_SLOTS};

/// The band of an immovable body (in every band) and of a wall.
pub(crate) const NO_BAND: u32 = u32::MAX;

/// Sorts the movable grains (1/m > 0) by x, then id, into `keys`. When
/// `keys` holds last step's sorted order of the same grains, their new x
/// are written in place and an insertion sort restores the order: a few
/// swaps per step, where a sort from scratch took 0.09 ms for the
/// reference step. Past `4 n` swaps (a scrambled order) it sorts from
/// scratch. Either way the result is the one total order, so it never
/// depends on the cache.
pub(crate) fn sort_movable_by_x(keys: &mut Vec<(f64, u32)>, x: &[f64], inv_mass: &[f64]) {
    let by_x = |p: &(f64, u32), q: &(f64, u32)| p.0.total_cmp(&q.0).then(p.1.cmp(&q.1));
    let movable = inv_mass.iter().filter(|&&m| m > 0.0).count();
    // Ids are distinct, so all movable and as many as the movable grains
    // means the same set of grains.
    let mut same_grains = keys.len() == movable;
    if same_grains {
        for k in keys.iter_mut() {
            match inv_mass.get(k.1 as usize) {
                Some(&m) if m > 0.0 => k.0 = x[k.1 as usize],
                _ => {
                    same_grains = false;
                    break;
                }
            }
        }
    }
    if same_grains {
        let mut budget = 4 * keys.len();
        'sorted: {
            for n in 1..keys.len() {
                let mut m = n;
                while m > 0 && by_x(&keys[m - 1], &keys[m]).is_gt() {
                    if budget == 0 {
                        break 'sorted;
                    }
                    budget -= 1;
                    keys.swap(m - 1, m);
                    m -= 1;
                }
            }
            return;
        }
    }
    keys.clear();
    keys.extend(
        inv_mass
            .iter()
            .enumerate()
            .filter(|&(_, &m)| m > 0.0)
            .map(|(i, _)| (x[i], i as u32)),
    );
    keys.sort_unstable_by(by_x);
}

/// The band that sweeps a contact between bodies of bands `bi` and `bj`
/// ([`NO_BAND`] for an immovable body or a wall): the lower of two
/// neighbouring bands, or `n_bands` (the seam) for bands further apart.
pub(crate) fn owner_band(bi: u32, bj: u32, n_bands: usize) -> u32 {
    match (bi, bj) {
        (NO_BAND, NO_BAND) => 0,
        (NO_BAND, s) | (s, NO_BAND) => s,
        (s, t) if s.abs_diff(t) <= 1 => s.min(t),
        _ => n_bands as u32,
    }
}

/// The share of thread t's grains (of k) in its first band: from
/// `1 - CHAIN_SHARE` at the first thread down to `CHAIN_SHARE` at the
/// last, evenly (a half if there is one pair of bands).
///
/// Why not halves: thread t's last band and thread t + 1's first band
/// touch the same grains, so the one waits for the other, sweep after
/// sweep: a chain of the two bands through the whole solve. With halves
/// the chain is as long as a thread's sweep, and every hiccup of one
/// thread stalls the other (per collapse step at 2 threads each thread
/// waited 0.12-0.19 ms of 3.2). The chain at the boundary of t and t + 1
/// is `(1 - share(t)) + share(t + 1)` of a thread's sweep, so a share that
/// falls with t leaves each thread some slack: at 2 threads 0.9 and 0.1,
/// a chain of 0.2 sweeps, the threads' waits half what they were and a
/// sweep 3-5 % faster (BENCHMARKS.md, session 26).
pub(crate) fn first_band_share(t: usize, k: usize) -> f64 {
    if k < 2 {
        return 0.5;
    }
    let falls = (1.0 - 2.0 * CHAIN_SHARE) / (k - 1) as f64;
    1.0 - CHAIN_SHARE - t as f64 * falls
}

/// The smallest share of a thread's grains in a band at a boundary
/// between threads (see [`first_band_share`]). A band narrower than a
/// grain puts contacts two bands apart in the seam, swept by one thread
/// after the others: at the reference size a tenth of a thread's grains
/// is five to six columns.
pub(crate) const CHAIN_SHARE: f64 = 0.1;

/// `count[key] += 1` for each key of `keys` but [`NO_BAND`], by runs of
/// one key: the keys (bands of rows or bodies in id order) come in runs
/// along a row of grains, and a run's count stays in a register instead of
/// going through memory at every element (which chained every increment to
/// the last one: 2-3x slower here).
pub(crate) fn count_by_runs(keys: &[u32], count: &mut [usize]) {
    let mut k = 0;
    while k < keys.len() {
        let key = keys[k];
        let run = keys[k..].iter().take_while(|&&x| x == key).count();
        if key != NO_BAND {
            count[key as usize] += run;
        }
        k += run;
    }
}

/// The scatter of a stable counting sort: `out[cursor[key]] = value(k)`,
/// then `cursor[key] += 1`, for each `k` whose key is not [`NO_BAND`], in
/// order, by runs of one key (see [`count_by_runs`]).
pub(crate) fn scatter_by_runs(
    keys: &[u32],
    cursor: &mut [usize],
    out: &mut [u32],
    value: impl Fn(usize) -> u32,
) {
    let mut k = 0;
    while k < keys.len() {
        let key = keys[k];
        let run = keys[k..].iter().take_while(|&&x| x == key).count();
        if key != NO_BAND {
            let at = cursor[key as usize];
            for (slot, m) in out[at..at + run].iter_mut().zip(k..) {
                *slot = value(m);
            }
            cursor[key as usize] = at + run;
        }
        k += run;
    }
}

/// The band partition of the parallel NLGS, made at every step at
/// `threads > 1` (and for the banded order at 1 thread), with its scratch
/// kept across steps so that a step allocates nothing.
#[derive(Default)]
pub(crate) struct BandPartition {
    /// The movable grains' (x, id), sorted by x then id at the last step:
    /// a cache that makes this step's sort a short insertion sort (the
    /// grains move little between steps). The sorted order is a function
    /// of this step's positions alone, so the cache never changes a result.
    keys: Vec<(f64, u32)>,
    /// Each grain's band, each contact's owner band in key order and in
    /// sweep order, the sweep order sorted by owner, each grain's chunk of
    /// slots and the chunks' starts.
    band_of_body: Vec<u32>,
    owner_of_key: Vec<u32>,
    owner_of_row: Vec<u32>,
    sorted_order: Vec<u32>,
    chunk_of_body: Vec<u32>,
    chunk_starts: Vec<usize>,
    /// Each pair of bands' first body slot, then the first after the bands.
    pub(crate) pair_starts: Vec<usize>,
}

impl BandPartition {
    /// For the parallel NLGS on `k` threads: splits the movable grains into
    /// `2k` vertical bands (by x; each thread's pair of bands equal counts,
    /// see [`first_band_share`]), and reorders the sweep
    /// band by band: band `b` takes the contacts within it and those
    /// between it and band `b + 1`, then come the rest (the seam, empty
    /// unless bands are narrower than a grain). Immovable bodies and walls
    /// belong to every band: each thread gets its own copy of them
    /// ([`private_immovables`](crate::nlgs::private_immovables)).
    ///
    /// The solver bodies are laid out band by band, padding between
    /// bands, immovable bodies last: with all grains in their id order the
    /// bands' bodies would alternate in memory (ids follow the deposit's
    /// rows), and the cache lines and prefetches at every switch are shared
    /// by two cores, which halved the speed of each thread.
    ///
    /// The pool's threads and the caller sweep the bands (`World::keep_pool`,
    /// at most `k`); with no pool (the banded order at 1 thread, or a cap
    /// of one) the bands are swept one after the other in the same phase
    /// order: the same bits.
    pub(crate) fn partition(
        &mut self,
        k: usize,
        interleave_bands: bool,
        rows_in_key_order: bool,
        bodies: &BodySet,
        contact_keys: &[u64],
        nlgs: &mut Nlgs,
    ) {
        let n_bands = 2 * k;
        self.assign_bands(n_bands, bodies);
        self.lay_out_band_slots(n_bands, contact_keys, nlgs);
        self.order_rows_by_band(n_bands, interleave_bands, rows_in_key_order, nlgs);
    }

    /// `band_of_body`: the movable grains in `n_bands` bands by x ([`NO_BAND`]
    /// for the immovable bodies): thread t's pair of bands `2t, 2t + 1`
    /// holds the grains of ranks `t n / k..(t + 1) n / k` in the total
    /// order (x, then id), equal counts per thread, split between its two
    /// bands at [`first_band_share`].
    fn assign_bands(&mut self, n_bands: usize, b: &BodySet) {
        sort_movable_by_x(&mut self.keys, &b.x, &b.inv_mass);
        let keys = &self.keys;
        let band = &mut self.band_of_body;
        band.clear();
        band.resize(b.len(), NO_BAND);
        let (k, n) = (n_bands / 2, keys.len());
        for t in 0..k {
            let (first, end) = (t * n / k, (t + 1) * n / k);
            let split = first + ((end - first) as f64 * first_band_share(t, k)).round() as usize;
            for (ranks, b) in [(first..split, 2 * t), (split..end, 2 * t + 1)] {
                for &(_, i) in &keys[ranks] {
                    band[i as usize] = b as u32;
                }
            }
        }
    }

    /// The solver's body slots, band by band, then the immovable bodies
    /// (`body_of_slot`, `first_immovable`), and the slots each band shares
    /// with another thread (`shared_slots`).
    ///
    /// The grains a thread shares with the next one (band 2t + 2's grains
    /// in contact with band 2t + 1's) get a chunk of their own before their
    /// band's other grains: among them, band 2t + 2 swept at 7.0-7.2 ms per
    /// collapse step against 6.5 with the chunk (a temporary probe; the
    /// likely cause, the prefetcher of the core writing them taking their
    /// neighbours' lines, is not proven). Chunk 2b holds band b's shared
    /// grains, chunk 2b + 1 the others, each in id order (the order of the
    /// contact keys, so that the sweep walks the bodies forward), each
    /// followed by padding.
    fn lay_out_band_slots(&mut self, n_bands: usize, contact_keys: &[u64], nlgs: &mut Nlgs) {
        let band = &self.band_of_body;
        let chunk = &mut self.chunk_of_body;
        chunk.clear();
        chunk.extend(
            band.iter()
                .map(|&b| if b == NO_BAND { NO_BAND } else { 2 * b + 1 }),
        );
        // Each contact's owner band, in key order (for order_rows_by_band),
        // in the same pass.
        let owner = &mut self.owner_of_key;
        owner.clear();
        owner.extend(contact_keys.iter().map(|&key| {
            let (i, j, wall) = split_key(key);
            let (bi, bj) = (
                band[i as usize],
                if wall { NO_BAND } else { band[j as usize] },
            );
            if bi != NO_BAND && bj != NO_BAND && bi / 2 != bj / 2 {
                let shared = if bi > bj { i } else { j };
                chunk[shared as usize] &= !1;
            }
            owner_band(bi, bj, n_bands)
        }));
        // Chunk starts: the counts, then their prefix sums with padding.
        let next = &mut self.chunk_starts;
        next.clear();
        next.resize(2 * n_bands + 1, 0);
        count_by_runs(chunk, &mut next[1..]);
        for c in 1..next.len() {
            next[c] += next[c - 1] + PADDING_SLOTS;
        }
        // Band 2t + 2's shared grains are prefetched by both threads
        // touching them: by band 2t + 1 and by band 2t + 2 itself.
        let shared = &mut nlgs.shared_slots;
        shared.clear();
        shared.extend((0..n_bands).map(|b| {
            let owner = if b % 2 == 1 { b + 1 } else { b };
            if owner == 0 || owner >= n_bands {
                (0, 0)
            } else {
                let (lo, hi) = (next[2 * owner], next[2 * owner + 1] - PADDING_SLOTS);
                (lo as u32, hi as u32)
            }
        }));
        // Each pair of bands' first slot (the scatter below moves the chunk
        // starts to their ends).
        let pairs = &mut self.pair_starts;
        pairs.clear();
        pairs.extend(next.iter().step_by(4).copied());
        let slots = &mut nlgs.body_of_slot;
        slots.clear();
        slots.resize(next[2 * n_bands], PADDING);
        scatter_by_runs(chunk, next, slots, |i| i as u32);
        nlgs.first_immovable = slots.len();
        slots.extend((0..band.len() as u32).filter(|&i| band[i as usize] == NO_BAND));
    }

    /// The sweep order band by band (`order`, `band_ends`): each row goes
    /// to its owner band (the seam is band `n_bands`) by a stable counting
    /// sort; with `interleave_bands` each band (and the seam) is then
    /// interleaved like a sequential sweep. The sequential sweep's
    /// interleaved order filtered by band took 5 % more sweeps (251.8
    /// against 239.4 per collapse step), each slower.
    fn order_rows_by_band(
        &mut self,
        n_bands: usize,
        interleave_bands: bool,
        rows_in_key_order: bool,
        nlgs: &mut Nlgs,
    ) {
        // Rows in key order (the first order of every layout but the
        // random one) own what their contacts own: no gather.
        debug_assert_eq!(
            rows_in_key_order,
            nlgs.order.iter().enumerate().all(|(k, &a)| a as usize == k)
        );
        let owner = if rows_in_key_order {
            &self.owner_of_key
        } else {
            let by_key = &self.owner_of_key;
            let owner = &mut self.owner_of_row;
            owner.clear();
            owner.extend(nlgs.order.iter().map(|&a| by_key[a as usize]));
            &self.owner_of_row
        };
        let ends = &mut nlgs.band_ends;
        ends.clear();
        ends.resize(n_bands + 1, 0);
        count_by_runs(owner, ends);
        // Counts to starts; filling forward moves each start to its band's
        // end and keeps the sweep order within a band.
        let mut start = 0;
        for e in ends.iter_mut() {
            (start, *e) = (start + *e, start);
        }
        let sorted = &mut self.sorted_order;
        sorted.clear();
        sorted.resize(owner.len(), 0);
        let order = &nlgs.order;
        scatter_by_runs(owner, ends, sorted, |k| order[k]);
        if interleave_bands {
            let order = &mut nlgs.order;
            order.clear();
            let mut lo = 0;
            for &hi in ends.iter() {
                interleave(hi - lo, |idx| sorted[lo + idx], order);
                lo = hi;
            }
        } else {
            std::mem::swap(&mut nlgs.order, sorted);
        }
        ends.truncate(n_bands);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    fn from_scratch(x: &[f64], inv_mass: &[f64]) -> Vec<(f64, u32)> {
        let mut keys: Vec<(f64, u32)> = (0..x.len())
            .filter(|&i| inv_mass[i] > 0.0)
            .map(|i| (x[i], i as u32))
            .collect();
        keys.sort_by(|p, q| p.0.total_cmp(&q.0).then(p.1.cmp(&q.1)));
        keys
    }

    /// Last step's order, reused, gives the sort from scratch, whether the
    /// grains moved a little (ties included), were shuffled (the fallback),
    /// or changed (a grain fixed, another freed, one added).
    #[test]
    fn sorting_from_last_steps_order_gives_the_sort_from_scratch() {
        let mut rng = Pcg64::seed_from_u64(7);
        let n = 500;
        let mut x: Vec<f64> = (0..n).map(|i| (i % 50) as f64 * 1e-3).collect();
        let mut inv_mass: Vec<f64> = (0..n).map(|i| if i < 40 { 0.0 } else { 1.0 }).collect();
        let mut keys = Vec::new();
        for step in 0..60 {
            match step {
                20 => x.iter_mut().for_each(|v| *v = rng.random_range(0.0..0.05)),
                30 => (inv_mass[3], inv_mass[100]) = (1.0, 0.0),
                40 => {
                    x.push(0.01);
                    inv_mass.push(1.0);
                }
                _ => x
                    .iter_mut()
                    .for_each(|v| *v += rng.random_range(-2e-4..2e-4)),
            }
            sort_movable_by_x(&mut keys, &x, &inv_mass);
            assert_eq!(keys, from_scratch(&x, &inv_mass), "step {step}");
        }
    }

    /// The counting sort by runs equals one counter per element.
    #[test]
    fn counting_and_scattering_by_runs_is_a_stable_counting_sort() {
        let mut rng = Pcg64::seed_from_u64(3);
        let keys: Vec<u32> = (0..2000)
            .scan(0u32, |k, _| {
                if rng.random_range(0..8) == 0 {
                    *k = if rng.random_range(0..6) == 0 {
                        NO_BAND
                    } else {
                        rng.random_range(0..5)
                    };
                }
                Some(*k)
            })
            .collect();
        let mut count = vec![0usize; 5];
        count_by_runs(&keys, &mut count);
        for (b, &c) in count.iter().enumerate() {
            assert_eq!(c, keys.iter().filter(|&&k| k == b as u32).count());
        }
        let mut cursor: Vec<usize> = count
            .iter()
            .scan(0, |s, &c| {
                let at = *s;
                *s += c;
                Some(at)
            })
            .collect();
        let mut out = vec![u32::MAX; count.iter().sum()];
        scatter_by_runs(&keys, &mut cursor, &mut out, |k| k as u32 * 10);
        let expected: Vec<u32> = (0..5u32)
            .flat_map(|b| {
                let keys = &keys;
                (0..keys.len())
                    .filter(move |&k| keys[k] == b)
                    .map(|k| k as u32 * 10)
            })
            .collect();
        assert_eq!(out, expected);
    }

    /// Each thread's pair of bands holds an equal share of the movable
    /// grains, split at `first_band_share`, which falls from thread to
    /// thread (each boundary between threads a chain shorter than a
    /// thread's sweep); the bands follow each other in x.
    #[test]
    fn threads_hold_equal_grains_and_the_bands_at_their_boundaries_are_narrow() {
        let mut rng = Pcg64::seed_from_u64(11);
        let mut bodies = BodySet::default();
        for i in 0..1203 {
            let fixed = i % 100 == 0;
            let x = rng.random_range(0.0..1.0);
            bodies
                .add_disk(x, rng.random_range(0.0..0.3), 0.005, 1.0, fixed)
                .unwrap();
        }
        let movable = bodies.inv_mass.iter().filter(|&&m| m > 0.0).count();
        for k in [2usize, 3, 4] {
            let shares: Vec<f64> = (0..k).map(|t| first_band_share(t, k)).collect();
            assert!(
                (shares[0] - (1.0 - CHAIN_SHARE)).abs() < 1e-12,
                "{shares:?}"
            );
            assert!((shares[k - 1] - CHAIN_SHARE).abs() < 1e-12, "{shares:?}");
            // Slack at every boundary: the chain (1 - share t) + share t+1 < 1.
            assert!(shares.windows(2).all(|w| w[1] < w[0]), "{shares:?}");
            let mut p = BandPartition::default();
            p.assign_bands(2 * k, &bodies);
            let mut count = vec![0usize; 2 * k];
            count_by_runs(&p.band_of_body, &mut count);
            for t in 0..k {
                let held = count[2 * t] + count[2 * t + 1];
                assert!(
                    held.abs_diff(movable / k) <= 1,
                    "k {k} thread {t}: {count:?}"
                );
                let first = count[2 * t] as f64 / held as f64;
                assert!(
                    (first - shares[t]).abs() < 2.0 / held as f64,
                    "k {k} thread {t}: {count:?}"
                );
            }
            let band = &p.band_of_body;
            assert!((0..bodies.len()).all(|i| bodies.fixed[i] == (band[i] == NO_BAND)));
            // Band b's grains lie left of band b + 1's.
            for b in 0..2 * k - 1 {
                let (bodies, band) = (&bodies, band);
                let xs = |of: usize| {
                    (0..bodies.len())
                        .filter(move |&i| band[i] == of as u32)
                        .map(move |i| bodies.x[i])
                };
                let right_edge = xs(b).fold(f64::MIN, f64::max);
                let left_edge = xs(b + 1).fold(f64::MAX, f64::min);
                assert!(right_edge <= left_edge, "k {k} bands {b}, {}", b + 1);
            }
        }
    }

    #[test]
    fn a_contact_belongs_to_the_lower_of_two_neighbouring_bands() {
        assert_eq!(owner_band(2, 3, 4), 2);
        assert_eq!(owner_band(3, 2, 4), 2);
        assert_eq!(owner_band(NO_BAND, 1, 4), 1);
        assert_eq!(owner_band(NO_BAND, NO_BAND, 4), 0);
        assert_eq!(owner_band(0, 2, 4), 4, "the seam");
    }
}
