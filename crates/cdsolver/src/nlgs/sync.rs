//! How the band threads wait for each other: a spinning barrier for the
//! sweeps where all meet, and the pipeline where a thread waits for its
//! neighbours alone; both spin briefly, then sleep until woken, and a
//! panic on one thread releases the others.

use super::*;

/// How long a band thread spins at a barrier before it sleeps. Where the
/// two cores are far apart (session 24: a round trip of 110-130 ns), a
/// quarter of the waits of a 2-thread collapse step outlast a 10 us spin
/// and sleep, and each sleeper's wake-up (20-130 us) makes its partner
/// wait in turn: with 10 us, 1.07-1.11x over one thread on the banded
/// order; 30 us 1.26-1.33x, 50 us 1.33-1.37x, 100 us 1.37-1.40x, 200 us
/// 1.32-1.37x (in lockstep, three rounds; BENCHMARKS.md, "Session 24").
/// Oversubscribed, a longer spin holds the core the awaited thread needs
/// (two 2-thread runs side by side, the sweeps always on the threads:
/// 8.2 ms per step at 10 us, 13.3 at 50, 36 at 200); the sweep plan then
/// sweeps the bands in turn (no waits at all), and tries again as soon as
/// its way turns slow ([`crate::fork::WATCH_STEPS`]).
pub(super) const SPIN_LIMIT: std::time::Duration = std::time::Duration::from_micros(SPIN_US);
pub(super) const SPIN_US: u64 = 50;

/// Threads waiting for a condition that another thread makes true: they
/// spin [`SPIN_LIMIT`], then sleep until woken (the waits of
/// [`SpinBarrier`] and [`Pipeline`]).
pub(super) struct Parking {
    pub(super) sleepers: AtomicUsize,
    pub(super) lock: Mutex<()>,
    pub(super) wake: Condvar,
}

impl Parking {
    pub(super) fn new() -> Self {
        Parking {
            sleepers: AtomicUsize::new(0),
            lock: Mutex::new(()),
            wake: Condvar::new(),
        }
    }

    /// Returns once `ready()` holds. `ready` reads with SeqCst what the
    /// thread making it true stores with SeqCst before [`Parking::wake`]:
    /// a thread about to sleep then either sees the store or is seen in
    /// the sleepers' count and woken.
    pub(super) fn wait_until(&self, ready: impl Fn() -> bool) {
        let start = std::time::Instant::now();
        let mut spins = 0u32;
        while !ready() {
            spins += 1;
            if !spins.is_multiple_of(64) || start.elapsed() < SPIN_LIMIT {
                std::hint::spin_loop();
                continue;
            }
            let mut guard = self.lock.lock().unwrap_or_else(|e| e.into_inner());
            self.sleepers.fetch_add(1, Ordering::SeqCst);
            while !ready() {
                guard = self.wake.wait(guard).unwrap_or_else(|e| e.into_inner());
            }
            self.sleepers.fetch_sub(1, Ordering::SeqCst);
            break;
        }
    }

    /// Wakes the sleepers, if any: after the store that makes their
    /// condition true.
    pub(super) fn wake(&self) {
        if self.sleepers.load(Ordering::SeqCst) > 0 {
            let _guard = self.lock.lock().unwrap_or_else(|e| e.into_inner());
            self.wake.notify_all();
        }
    }
}

/// A spinning barrier: sweeps last tens of microseconds, less than waking a
/// sleeping thread costs, so the band threads wait by spinning. A thread
/// that spins long (the machine is oversubscribed: its partner is not
/// running) sleeps until the last thread arrives, so that it gives its
/// core to the thread it waits for.
///
/// A thread that panics poisons the barrier (see [`PoisonOnPanic`]): the
/// others, spinning or asleep, are let through and told so, and stop,
/// instead of waiting for ever for a thread that will not come; the panic
/// then reaches the caller of the solve.
pub(super) struct SpinBarrier {
    pub(super) n: usize,
    pub(super) count: AtomicUsize,
    pub(super) generation: AtomicUsize,
    pub(super) poisoned: AtomicBool,
    pub(super) parking: Parking,
}

/// Poisons its barrier if dropped while its thread unwinds from a panic.
pub(super) struct PoisonOnPanic<'a>(pub(super) &'a SpinBarrier);

impl Drop for PoisonOnPanic<'_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.0.poison();
        }
    }
}

impl SpinBarrier {
    pub(super) fn new(n: usize) -> Self {
        SpinBarrier {
            n,
            count: AtomicUsize::new(0),
            generation: AtomicUsize::new(0),
            poisoned: AtomicBool::new(false),
            parking: Parking::new(),
        }
    }

    /// Lets no thread through before all `n` have arrived. Returns false if
    /// the barrier was poisoned (a thread panicked): the caller must stop.
    #[must_use]
    pub(super) fn wait(&self) -> bool {
        let g = self.generation.load(Ordering::Acquire);
        if self.poisoned.load(Ordering::SeqCst) {
            return false;
        }
        if self.count.fetch_add(1, Ordering::AcqRel) + 1 == self.n {
            self.count.store(0, Ordering::Relaxed);
            self.release();
            return !self.poisoned.load(Ordering::SeqCst);
        }
        self.parking
            .wait_until(|| self.generation.load(Ordering::SeqCst) != g);
        !self.poisoned.load(Ordering::SeqCst)
    }

    /// Opens the barrier: a new generation, and the sleepers woken.
    pub(super) fn release(&self) {
        self.generation.fetch_add(1, Ordering::SeqCst);
        self.parking.wake();
    }

    /// Lets every waiting thread through, now and at every later wait.
    pub(super) fn poison(&self) {
        self.poisoned.store(true, Ordering::SeqCst);
        self.release();
    }
}

/// How far each band thread of a parallel solve has come: the last sweep
/// whose even bands, and whose odd bands, it has finished. A thread's odd
/// bands reach the bodies of the next thread's first band, and its first
/// band the bodies the previous thread's odd bands reach; so before its
/// odd bands a thread waits for the next thread's even bands of the same
/// sweep, and before its even bands for the previous thread's odd bands of
/// the sweep before, and for nothing else. Every body then sees its rows in
/// the order of the two-phase sweep (the same bits), but a thread late in
/// one band delays only its neighbour, and only when that neighbour gets
/// there: one thread's odd bands overlap the other's even bands, where two
/// barriers per sweep made both wait for the slower twice.
///
/// Waits spin, then sleep ([`Parking`]); a thread that panics
/// poisons the pipeline (see [`PoisonPipelineOnPanic`]) and every wait
/// returns false.
pub(super) struct Pipeline {
    pub(super) done: Vec<[Progress; 2]>,
    pub(super) poisoned: AtomicBool,
    pub(super) parking: Parking,
}

/// One counter on a cache line of its own (the threads write their own).
#[repr(align(128))]
pub(super) struct Progress(pub(super) AtomicU32);

/// Poisons its pipeline if dropped while its thread unwinds from a panic.
pub(super) struct PoisonPipelineOnPanic<'a>(pub(super) &'a Pipeline);

impl Drop for PoisonPipelineOnPanic<'_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.0.poison();
        }
    }
}

/// The phases of a sweep, as indices of [`Pipeline`]'s counters.
pub(super) const EVEN: usize = 0;
pub(super) const ODD: usize = 1;

impl Pipeline {
    pub(super) fn new(threads: usize) -> Self {
        Pipeline {
            done: (0..threads)
                .map(|_| [Progress(AtomicU32::new(0)), Progress(AtomicU32::new(0))])
                .collect(),
            poisoned: AtomicBool::new(false),
            parking: Parking::new(),
        }
    }

    /// Thread `t` has finished the bands of `phase` of sweep `iter`.
    pub(super) fn advance(&self, t: usize, phase: usize, iter: u32) {
        self.done[t][phase].0.store(iter, Ordering::SeqCst);
        self.parking.wake();
    }

    /// Waits until thread `t` has finished the bands of `phase` of sweep
    /// `iter`. Returns false if the pipeline was poisoned: the caller must
    /// stop.
    #[must_use]
    pub(super) fn wait(&self, t: usize, phase: usize, iter: u32) -> bool {
        let count = &self.done[t][phase].0;
        self.parking.wait_until(|| {
            count.load(Ordering::SeqCst) >= iter || self.poisoned.load(Ordering::SeqCst)
        });
        !self.poisoned.load(Ordering::SeqCst)
    }

    /// Lets every waiting thread through, now and at every later wait.
    pub(super) fn poison(&self) {
        self.poisoned.store(true, Ordering::SeqCst);
        self.parking.wake();
    }
}
