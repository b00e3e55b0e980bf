//! Helpers of the band partition of the parallel NLGS
//! (`World::partition_into_bands`): the grains sorted by x, the band that
//! sweeps a contact, and the counting sort that orders grains and rows band
//! by band. They run at every step at `threads > 1`, so they are written to
//! cost little: last step's order reused, counters kept in registers.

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

    #[test]
    fn a_contact_belongs_to_the_lower_of_two_neighbouring_bands() {
        assert_eq!(owner_band(2, 3, 4), 2);
        assert_eq!(owner_band(3, 2, 4), 2);
        assert_eq!(owner_band(NO_BAND, 1, 4), 1);
        assert_eq!(owner_band(NO_BAND, NO_BAND, 4), 0);
        assert_eq!(owner_band(0, 2, 4), 4, "the seam");
    }
}
