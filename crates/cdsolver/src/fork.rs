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
//!
//! A fork is cheap only while the pool's threads are awake: after each
//! one they spin until the next (at most [`WARM`]), and the calling
//! thread spins for the other parts before the scope can put it to sleep
//! (at most [`AWAIT`]); the banded solve (`nlgs/parallel.rs`) forks the
//! same way. The plans ([`StagePlan`]) choose by timing whether a step
//! forks at all.

use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// How long a pool's threads stay awake, spinning, after a fork (see
/// `keep_warm`).
pub const WARM: Duration = Duration::from_micros(200);

/// How long the calling thread spins for the other parts of a fork before
/// it lets the scope put it to sleep (see `WarmFork::await_parts`).
pub const AWAIT: Duration = Duration::from_micros(50);

static WARM_FORKS: AtomicBool = AtomicBool::new(true);

/// Keeps the pool's threads awake between forks and the calling thread
/// spinning for the parts (true, the default; `keep_warm`,
/// `WarmFork`) or lets rayon put them to sleep, as before session 24:
/// the same bits either way, an A/B switch for measuring it
/// (`probe_nlgs`). Process-wide.
pub fn set_warm_forks(on: bool) {
    WARM_FORKS.store(on, Ordering::Relaxed);
}

/// Forks begun in this process: a warm pool thread spins until the next.
static FORKS: AtomicU64 = AtomicU64::new(0);

/// Spins while `busy()` holds, at most `limit`.
fn spin_while(mut busy: impl FnMut() -> bool, limit: Duration) {
    let start = Instant::now();
    let mut spins = 0u32;
    while busy() {
        spins += 1;
        if spins.is_multiple_of(64) && start.elapsed() > limit {
            return;
        }
        std::hint::spin_loop();
    }
}

/// Keeps every thread of `pool` awake for [`WARM`], or until the next fork
/// begins. A rayon thread without work falls asleep within tens of
/// microseconds, and waking it took 33-40 us on session 24's machine (a
/// fork-join of nothing: 1.3 us with the thread awake, 33-40 us after
/// 50-300 us without a fork), while the serial work between two forks of
/// a step is mostly under 200 us: a 2-thread step forks up to eight times.
/// The spin gives up the core after [`WARM`]; a machine short of cores
/// makes the plans choose the ways that do not fork.
pub(crate) fn keep_warm(pool: &rayon::ThreadPool) {
    let fork = FORKS.load(Ordering::Relaxed);
    pool.spawn_broadcast(move |_| spin_while(|| FORKS.load(Ordering::Relaxed) == fork, WARM));
}

/// One fork on a pool (the parts of a stage, the band threads of a solve):
/// it counts the tasks it spawns, lets the calling thread spin for them
/// before the scope's end ([`WarmFork::await_parts`]) and keeps the pool
/// awake after it ([`WarmFork::end`]); with [`set_warm_forks`] off, rayon's
/// way: neither.
pub(crate) struct WarmFork {
    pending: AtomicUsize,
    spawned: Cell<bool>,
    warm: bool,
}

impl WarmFork {
    /// Begins a fork: the pool threads kept warm by the last one let go of
    /// their spin and take the new tasks at once.
    pub(crate) fn begin() -> Self {
        Self::begin_with(WARM_FORKS.load(Ordering::Relaxed))
    }

    fn begin_with(warm: bool) -> Self {
        FORKS.fetch_add(1, Ordering::Relaxed);
        WarmFork {
            pending: AtomicUsize::new(0),
            spawned: Cell::new(false),
            warm,
        }
    }

    /// A task about to be spawned: the guard, moved into it, counts it out
    /// when dropped, at its end or when it unwinds from a panic (which the
    /// scope then carries to the caller).
    pub(crate) fn part(&self) -> PartDone<'_> {
        self.pending.fetch_add(1, Ordering::Relaxed);
        self.spawned.set(true);
        PartDone(&self.pending)
    }

    /// On the calling thread, after its own part: spins until the spawned
    /// tasks are done, at most [`AWAIT`]. The calling thread of an in-place
    /// scope that reaches its end before them sleeps on a latch, and its
    /// wake-up cost 20-35 us on session 24's machine.
    pub(crate) fn await_parts(&self) {
        if self.warm {
            spin_while(|| self.pending.load(Ordering::Acquire) != 0, AWAIT);
        }
    }

    /// After the scope: keeps `pool` awake for the next fork, if this one
    /// woke it (a stage too small for a second part spawned nothing).
    pub(crate) fn end(self, pool: &rayon::ThreadPool) {
        if self.warm && self.spawned.get() {
            keep_warm(pool);
        }
    }
}

/// See [`WarmFork::part`].
pub(crate) struct PartDone<'a>(&'a AtomicUsize);

impl Drop for PartDone<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Release);
    }
}

/// Runs `work(t, part)` for every part `t` of `parts`, the last on the
/// calling thread and the others on the pool's threads (one task each),
/// and returns when all are done. Without a pool the parts run in turn on
/// the calling thread.
///
/// The parts are what each task may write (disjoint slices, a scratch of
/// its own), so the split itself needs no allocation: `chunks_mut` zipped,
/// or `iter_mut` over per-thread scratch. (rayon boxes each spawned task:
/// one small allocation per part but the caller's.)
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
            let fork = WarmFork::begin();
            // The caller takes the last part (an in-place scope: it does not
            // sleep while the pool works, see nlgs::solve_parallel): that is
            // the part a join copies, then in the caller's cache.
            pool.in_place_scope(|scope| {
                while let Some((t, part)) = parts.next() {
                    if parts.peek().is_none() {
                        work(t, part);
                        fork.await_parts();
                    } else {
                        let done = fork.part();
                        scope.spawn(move |_| {
                            let _done = done;
                            work(t, part);
                        });
                    }
                }
            });
            fork.end(pool);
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

/// The length of the parts of a stage of `n` elements cut into
/// [`part_count`] parts (at least 1, the last part shorter), as
/// `chunks(len)` takes it.
pub(crate) fn part_len(pool: Option<&rayon::ThreadPool>, n: usize) -> usize {
    n.div_ceil(part_count(pool, n)).max(1)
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

/// Steps of each kind in a trial of [`StagePlan`].
pub const STAGE_TRIAL_STEPS: usize = 8;
/// Steps between two trials of [`StagePlan`]: a host's speed and the
/// cores' distance change within minutes (BENCHMARKS.md, sessions 9-23).
pub const STAGE_RETRY_STEPS: u64 = 2000;
/// A plan tries again before [`STAGE_RETRY_STEPS`] once this many steps in
/// a row took more than [`WATCH_FACTOR`] times its way's trial median: a
/// second process that takes a core makes the band threads wait for each
/// other's time slices, and two threads that spin for their partner then
/// run 1.6x slower than they do with a short spin (session 24), several
/// times slower than one thread.
pub const WATCH_STEPS: u32 = 8;
/// See [`WATCH_STEPS`].
pub const WATCH_FACTOR: f64 = 2.0;

/// Whether the stages around the NLGS run in parts on the pool or all on
/// the calling thread, chosen by timing both: where the two cores are far
/// apart (a cache line's round trip of 115-140 ns, session 23) the parts
/// cost more in traffic than they save, and the stages of a 2-thread step
/// took 0.93-1.34 ms in parts against 0.65-1.05 on one thread; where they
/// are close the parts save a third. The parts never change a result
/// (see the module doc), so neither does the choice, only the speed.
///
/// A trial alternates the two over [`STAGE_TRIAL_STEPS`] steps each and
/// keeps the one of the lower median; a trial is made again every
/// [`STAGE_RETRY_STEPS`] steps, or sooner when the way kept slows down
/// ([`WATCH_STEPS`]). No allocation.
#[derive(Debug, Clone)]
pub struct StagePlan {
    /// The choice outside the trials: the calling thread alone.
    serial: bool,
    /// The trial's pattern: `stride` steps one way, then `stride` the
    /// other (two plans of one world, of strides 1 and 2, see every
    /// combination of their ways equally often).
    stride: usize,
    /// The trial's step times, in the order of the steps.
    trial: [f64; 2 * STAGE_TRIAL_STEPS],
    /// Trial steps done; a trial is on while it is below the trial's length.
    tried: usize,
    /// Steps since the last trial ended.
    since: u64,
    /// The trial median of the way kept.
    kept: f64,
    /// Steps in a row since then slower than [`WATCH_FACTOR`] times `kept`.
    slow: u32,
}

impl Default for StagePlan {
    fn default() -> Self {
        StagePlan {
            serial: false,
            stride: 1,
            trial: [0.0; 2 * STAGE_TRIAL_STEPS],
            tried: 0,
            since: 0,
            kept: f64::INFINITY,
            slow: 0,
        }
    }
}

static PLANNED: AtomicBool = AtomicBool::new(true);

/// Lets the worlds choose how their stages and sweeps run by timing (true,
/// the default) or keeps the stages in parts and the bands on the threads,
/// the schedule before session 23: the same bits either way, an A/B switch
/// for measuring the plans (`probe_nlgs`). Process-wide.
pub fn set_stage_plan(on: bool) {
    PLANNED.store(on, Ordering::Relaxed);
}

impl StagePlan {
    /// A plan whose trial goes `stride` steps one way, then `stride` the
    /// other (1 or 2; the default is 1).
    pub fn with_stride(stride: usize) -> Self {
        assert!(matches!(stride, 1 | 2), "a trial stride of 1 or 2");
        StagePlan {
            stride,
            ..StagePlan::default()
        }
    }

    /// Whether step `k` of a trial goes the serial way.
    fn serial_at(&self, k: usize) -> bool {
        (k / self.stride) % 2 == 1
    }

    /// Whether this step's stages run on the calling thread alone.
    pub fn serial_now(&self) -> bool {
        if !PLANNED.load(Ordering::Relaxed) {
            false
        } else if self.tried < self.trial.len() {
            self.serial_at(self.tried)
        } else {
            self.serial
        }
    }

    /// The choice outside the trials (for diagnostics).
    pub fn serial(&self) -> bool {
        self.serial
    }

    /// Records the stages' wall time of the step just done, run as
    /// [`StagePlan::serial_now`] said.
    pub fn record(&mut self, seconds: f64) {
        if self.tried < self.trial.len() {
            self.trial[self.tried] = seconds;
            self.tried += 1;
            if self.tried == self.trial.len() {
                let median = |serial: bool| {
                    let mut v = [0.0f64; STAGE_TRIAL_STEPS];
                    let steps = (0..self.trial.len()).filter(|&k| self.serial_at(k) == serial);
                    for (x, k) in v.iter_mut().zip(steps) {
                        *x = self.trial[k];
                    }
                    v.sort_unstable_by(f64::total_cmp);
                    0.5 * (v[STAGE_TRIAL_STEPS / 2 - 1] + v[STAGE_TRIAL_STEPS / 2])
                };
                let (serial, parted) = (median(true), median(false));
                self.serial = serial < parted;
                self.kept = serial.min(parted);
                (self.since, self.slow) = (0, 0);
            }
        } else {
            self.since += 1;
            self.slow = if seconds > WATCH_FACTOR * self.kept {
                self.slow + 1
            } else {
                0
            };
            if self.since >= STAGE_RETRY_STEPS || self.slow >= WATCH_STEPS {
                self.tried = 0;
            }
        }
    }
}

/// What a fork-join of nothing on a pool of one thread costs here, in
/// microseconds: the median of `samples` after 300 us without a fork (the
/// pool's thread asleep, as rayon leaves it), and the median with the
/// thread kept awake as the stages' forks keep it (`keep_warm`, 100 us
/// apart). 40 and 1.3 us on session 24's machine: what each of a
/// 2-thread step's forks cost there before and after. `None` with fewer
/// than two cores or no samples.
pub fn fork_join_us(samples: u32) -> Option<ForkJoinCost> {
    if std::thread::available_parallelism().map_or(1, |n| n.get()) < 2 || samples == 0 {
        return None;
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .ok()?;
    let median = |warm: bool| {
        let mut times: Vec<f64> = (0..samples)
            .map(|_| {
                let gap = Duration::from_micros(if warm { 100 } else { 300 });
                spin_while(|| true, gap);
                let start = Instant::now();
                let fork = WarmFork::begin_with(true);
                pool.in_place_scope(|scope| {
                    let done = fork.part();
                    scope.spawn(move |_| drop(done));
                    fork.await_parts();
                });
                let t = start.elapsed().as_secs_f64() * 1e6;
                if warm {
                    fork.end(&pool);
                }
                t
            })
            .collect();
        times.sort_by(f64::total_cmp);
        times[times.len() / 2]
    };
    let asleep_us = median(false);
    let warm_us = median(true);
    // The last sample's warm spin lets go.
    let _ = WarmFork::begin_with(false);
    Some(ForkJoinCost { asleep_us, warm_us })
}

/// See [`fork_join_us`].
#[derive(Debug, Clone, Copy)]
pub struct ForkJoinCost {
    /// After 300 us without a fork.
    pub asleep_us: f64,
    /// With the pool's thread kept awake.
    pub warm_us: f64,
}

/// The round trip of a cache line between two threads, in nanoseconds:
/// one thread writes an atomic, the other answers, `round_trips` times;
/// the best of three blocks. What a barrier or a body shared between two
/// band threads costs depends on it (30-520 ns on session 9's host,
/// changing within seconds, where two threads gave 1.1-1.6x;
/// BENCHMARKS.md), so the benchmarks record it.
/// `None` with fewer than two cores (the spinning threads would wait for
/// each other's time slices) or when a block overruns a second (the
/// machine is oversubscribed).
pub fn core_round_trip_ns(round_trips: u32) -> Option<f64> {
    use std::sync::atomic::AtomicU64;
    use std::time::{Duration, Instant};
    if std::thread::available_parallelism().map_or(1, |n| n.get()) < 2 || round_trips == 0 {
        return None;
    }
    let deadline = Duration::from_secs(1);
    let (ball, stop) = (AtomicU64::new(0), AtomicBool::new(false));
    let mut best = f64::INFINITY;
    std::thread::scope(|scope| {
        // The partner answers every odd value with the next even one.
        scope.spawn(|| {
            let mut seen = 0;
            while !stop.load(Ordering::Relaxed) {
                let v = ball.load(Ordering::Acquire);
                if v != seen && v % 2 == 1 {
                    seen = v + 1;
                    ball.store(seen, Ordering::Release);
                }
                std::hint::spin_loop();
            }
        });
        let mut v = 0u64;
        'blocks: for _ in 0..3 {
            let start = Instant::now();
            for i in 0..round_trips {
                ball.store(v + 1, Ordering::Release);
                v += 2;
                let mut spins = 0u32;
                while ball.load(Ordering::Acquire) != v {
                    std::hint::spin_loop();
                    spins = spins.wrapping_add(1);
                    if spins.is_multiple_of(1 << 16) && start.elapsed() > deadline {
                        best = f64::INFINITY;
                        break 'blocks;
                    }
                }
                if i.is_multiple_of(1024) && start.elapsed() > deadline {
                    best = f64::INFINITY;
                    break 'blocks;
                }
            }
            best = best.min(start.elapsed().as_secs_f64() * 1e9 / f64::from(round_trips));
        }
        stop.store(true, Ordering::Relaxed);
    });
    best.is_finite().then_some(best)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two cores give a finite, positive round trip (at least the time of
    /// two stores seen across cores: well above a nanosecond); none asked
    /// for, no answer.
    #[test]
    fn a_round_trip_between_two_threads_is_measured() {
        assert_eq!(core_round_trip_ns(0), None);
        if std::thread::available_parallelism().map_or(1, |n| n.get()) >= 2 {
            // On a loaded machine a block may overrun its second: no figure,
            // never a wrong one.
            if let Some(ns) = core_round_trip_ns(2_000) {
                assert!(ns.is_finite() && ns > 1.0 && ns < 1e6, "{ns} ns");
            }
        }
    }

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

    /// A trial alternates in parts and serial, keeps the faster by its
    /// median (one outlier step does not decide), and is made again after
    /// the retry interval.
    #[test]
    fn the_stage_plan_keeps_the_faster_way_and_tries_again() {
        let mut plan = StagePlan::default();
        let trial = |plan: &mut StagePlan, parted: f64, serial: f64| {
            for k in 0..2 * STAGE_TRIAL_STEPS {
                assert_eq!(plan.serial_now(), k % 2 == 1, "step {k} of the trial");
                // One step of the faster way hit by a burst of load.
                let burst = if k == 2 { 10.0 } else { 1.0 };
                plan.record(burst * if plan.serial_now() { serial } else { parted });
            }
        };
        trial(&mut plan, 1.0e-3, 0.7e-3);
        assert!(plan.serial() && plan.serial_now());
        for _ in 0..STAGE_RETRY_STEPS - 1 {
            plan.record(0.7e-3);
            assert!(plan.serial_now());
        }
        plan.record(0.7e-3);
        // A new trial, where the parts are the faster now.
        trial(&mut plan, 0.6e-3, 0.9e-3);
        assert!(!plan.serial() && !plan.serial_now());
    }

    /// A way kept that turns slow (another process took a core) is tried
    /// again after `WATCH_STEPS` slow steps in a row, not at the retry
    /// interval; slow steps with a normal one between them do not count.
    #[test]
    fn a_plan_tries_again_when_its_way_slows_down() {
        let mut plan = StagePlan::default();
        for k in 0..2 * STAGE_TRIAL_STEPS {
            plan.record(if k % 2 == 1 { 2.0 } else { 1.0 });
        }
        assert!(!plan.serial());
        // Bursts, each shorter than the watch: no trial.
        for _ in 0..10 {
            for _ in 0..WATCH_STEPS - 1 {
                plan.record(5.0);
            }
            plan.record(1.0);
        }
        assert_eq!(plan.tried, 2 * STAGE_TRIAL_STEPS, "a trial on bursts");
        // Slower by less than the factor for long: no trial.
        for _ in 0..100 {
            plan.record(0.99 * WATCH_FACTOR);
        }
        assert_eq!(
            plan.tried,
            2 * STAGE_TRIAL_STEPS,
            "a trial on a slower host"
        );
        for k in 0..WATCH_STEPS {
            assert_eq!(
                plan.tried,
                2 * STAGE_TRIAL_STEPS,
                "a trial after {k} slow steps"
            );
            plan.record(5.0);
        }
        // A new trial, at once: the threads are now the slower way.
        assert_eq!(plan.tried, 0);
        for k in 0..2 * STAGE_TRIAL_STEPS {
            plan.record(if k % 2 == 1 { 2.0 } else { 5.0 });
        }
        assert!(plan.serial());
    }

    /// A plan of stride 2 goes two steps each way, and judges each way by
    /// its own steps.
    #[test]
    fn a_plan_of_stride_two_alternates_by_pairs() {
        let mut plan = StagePlan::with_stride(2);
        for k in 0..2 * STAGE_TRIAL_STEPS {
            assert_eq!(plan.serial_now(), (k / 2) % 2 == 1, "step {k}");
            plan.record(if plan.serial_now() { 2.0 } else { 1.0 });
        }
        assert!(!plan.serial() && !plan.serial_now());
    }

    /// A pool kept warm lets its threads go at the next fork (which runs
    /// every part) or after its window (the pool takes other work), and a
    /// part that panics reaches the caller without the caller waiting for
    /// it for ever.
    #[test]
    fn a_warm_pool_lets_go_and_a_panicking_part_is_not_awaited() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        for _ in 0..50 {
            keep_warm(&pool);
            let hits: Vec<AtomicUsize> = (0..3).map(|_| AtomicUsize::new(0)).collect();
            for_each_part(Some(&pool), hits.iter(), |_, h| {
                h.fetch_add(1, Ordering::Relaxed);
            });
            assert!(hits.iter().all(|h| h.load(Ordering::Relaxed) == 1));
        }
        keep_warm(&pool);
        std::thread::sleep(2 * WARM);
        assert_eq!(pool.install(|| 7), 7, "the warm spin never ended");
        let caught = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            for_each_part(Some(&pool), 0..3, |t, _| {
                if t == 0 {
                    panic!("a part fails");
                }
            });
        }));
        assert!(caught.is_err(), "the part's panic reaches the caller");
        let fork = WarmFork::begin();
        drop(fork.part());
        assert_eq!(fork.pending.load(Ordering::Relaxed), 0);
    }

    #[test]
    fn a_fork_join_is_timed_asleep_and_warm() {
        match fork_join_us(20) {
            None => assert!(std::thread::available_parallelism().map_or(1, |n| n.get()) < 2),
            Some(c) => {
                assert!(c.asleep_us.is_finite() && c.asleep_us > 0.0, "{c:?}");
                assert!(c.warm_us.is_finite() && c.warm_us > 0.0, "{c:?}");
            }
        }
        assert!(fork_join_us(0).is_none());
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
