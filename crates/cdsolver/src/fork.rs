//! Fork-join for the stages of a step around the sweeps (the narrow phase,
//! the solver rows, the row arrays and pair marks of the solve, the
//! impulses back into the store, the overlap diagnostic) on the parallel
//! sweep's threads.
//!
//! Each stage splits its work into one contiguous part per thread, works
//! every element exactly as the serial loop does and joins the parts in
//! order, so the results are the same bits for any number of parts: the
//! thread count of these stages never changes a result (tested through
//! the thread cap in `tests/parallel_nlgs.rs`, and below).

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// Runs `work(t, part)` for every part `t` of `parts`, the last on the
/// calling thread and the others on the pool's threads (one task each),
/// and returns when all are done. Without a pool the parts run in turn on
/// the calling thread.
///
/// The parts are what each task may write (disjoint slices, a scratch of
/// its own), so the split needs no allocation: `chunks_mut` zipped, or
/// `iter_mut` over per-thread scratch.
pub(crate) fn for_each_part<T, I, F>(pool: Option<&rayon::ThreadPool>, parts: I, work: F)
where
    T: Send,
    I: IntoIterator<Item = T>,
    F: Fn(usize, T) + Sync,
{
    let mut parts = parts.into_iter().enumerate().peekable();
    match pool {
        Some(pool) if PARTED.load(Ordering::Relaxed) => {
            let work = &work;
            // The caller takes the last part (an in-place scope: it does not
            // sleep while the pool works, see nlgs::solve_parallel): that is
            // the part a join copies, then in the caller's cache.
            pool.in_place_scope(|scope| {
                while let Some((t, part)) = parts.next() {
                    if parts.peek().is_none() {
                        work(t, part);
                    } else {
                        scope.spawn(move |_| work(t, part));
                    }
                }
            });
        }
        _ => {
            for (t, part) in parts {
                work(t, part);
            }
        }
    }
}

/// The parts a stage of `n` elements splits into: one per thread (the
/// pool's and the caller), fewer when a part would hold less than
/// [`set_min_part`]'s elements (waking a thread costs more than such a
/// part saves), 1 without a pool or when [`set_parted_stages`] turned the
/// parts off.
pub(crate) fn part_count(pool: Option<&rayon::ThreadPool>, n: usize) -> usize {
    match pool {
        Some(p) if PARTED.load(Ordering::Relaxed) => {
            (n / MIN_PART_NOW.load(Ordering::Relaxed).max(1)).clamp(1, p.current_num_threads() + 1)
        }
        _ => 1,
    }
}

/// The default fewest elements (disks, rows) worth a part of its own: a
/// part is tens of microseconds at reference size, as is waking a thread.
pub const MIN_PART: usize = 1000;

static MIN_PART_NOW: AtomicUsize = AtomicUsize::new(MIN_PART);

/// Sets the fewest elements worth a part (default [`MIN_PART`]; tests set
/// 1 so that small systems run the parts too). Process-wide; the parts
/// never change a result.
pub fn set_min_part(n: usize) {
    MIN_PART_NOW.store(n, Ordering::Relaxed);
}

static PARTED: AtomicBool = AtomicBool::new(true);

/// Runs the stages around the NLGS in parts on the run's threads (true,
/// the default) or on the calling thread alone: the same bits either way,
/// an A/B switch for measuring them (`probe_nlgs`). Process-wide.
pub fn set_parted_stages(on: bool) {
    PARTED.store(on, Ordering::Relaxed);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_stages_run_in_fewer_parts() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        // (The default: no unit test of this crate sets another.)
        assert_eq!(part_count(None, 1_000_000), 1);
        assert_eq!(part_count(Some(&pool), 0), 1);
        assert_eq!(part_count(Some(&pool), 2 * MIN_PART - 1), 1);
        assert_eq!(part_count(Some(&pool), 2 * MIN_PART), 2);
        assert_eq!(part_count(Some(&pool), 1_000_000), 3);
    }

    #[test]
    fn every_part_runs_once_on_a_pool_and_without() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        for pool in [None, Some(&pool)] {
            let mut parts = vec![0usize; 3];
            for_each_part(pool, parts.iter_mut(), |t, p| *p += 10 + t);
            assert_eq!(parts, vec![10, 11, 12]);
        }
    }
}
