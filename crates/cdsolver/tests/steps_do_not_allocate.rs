//! A step at one thread allocates nothing once its buffers have grown to
//! the run's sizes, Verlet-list rebuilds included (issue 6: "no allocation
//! per step"). Counted by a global allocator, so this file holds one test.
//!
//! At two threads and more, rayon boxes each task it is given (`Scope::spawn`,
//! about eight small allocations a step at reference size, and as many
//! broadcast tasks that keep the pool awake, `fork::keep_warm`) and the
//! parallel solve its per-band sums (two) and its threads' progress
//! counters (one): not counted here.

use cdsolver::scenario::{CollapseRun, DepositRun, StepConfig};
use cdsolver::{BroadPhaseKind, World};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, size) }
    }
}

#[global_allocator]
static COUNTING: Counting = Counting;

/// Allocations and broad-phase rebuilds over `steps` steps.
fn count(steps: usize, mut step: impl FnMut() -> u64) -> (usize, u64) {
    let (a0, r0) = (ALLOCATIONS.load(Ordering::Relaxed), step());
    for _ in 1..steps {
        step();
    }
    let r1 = step();
    (ALLOCATIONS.load(Ordering::Relaxed) - a0, r1 - r0)
}

#[test]
fn steps_at_one_thread_allocate_nothing_once_sized() {
    let cfg = StepConfig {
        grains: 600,
        width: 0.15,
        ..StepConfig::paper()
    };
    let mut dep = DepositRun::new(&cfg, 2).unwrap();
    dep.run(|_, _, _| Ok(())).unwrap();
    for kind in [BroadPhaseKind::Bvh, BroadPhaseKind::Grid] {
        let mut w = World::from_state(dep.world.state().clone());
        let mut p = w.params().clone();
        p.broad_phase = kind;
        w.set_params(p).unwrap();
        // At rest: the deposit's last state, its buffers sized by 20 steps.
        for _ in 0..20 {
            w.step().unwrap();
        }
        let (allocations, _) = count(100, || {
            w.step().unwrap();
            w.broad_phase_rebuilds()
        });
        assert_eq!(allocations, 0, "{kind:?}: allocations in 100 steps at rest");

        // The collapse: grains move, the Verlet list is rebuilt every few
        // steps (the BVH afresh every 16th time). Only the buffers that
        // grow past their largest size allocate (a handful here); one
        // allocation per step or per rebuild would be 100 or more.
        let mut c = CollapseRun::new(w, cfg.clone(), dep.info.clone(), 0.0, 0.4).unwrap();
        // Sized: past the first fresh build in place (its workspace grows once).
        let first = c.world.broad_phase_rebuilds();
        while c.world.broad_phase_rebuilds() < first + 20 {
            c.step().unwrap();
        }
        let (allocations, rebuilds) = count(300, || {
            c.step().unwrap();
            c.world.broad_phase_rebuilds()
        });
        assert!(rebuilds >= 20, "{kind:?}: {rebuilds} rebuilds in 300 steps");
        assert!(
            allocations < 10,
            "{kind:?}: {allocations} allocations in 300 collapse steps ({rebuilds} rebuilds)"
        );
    }
}
