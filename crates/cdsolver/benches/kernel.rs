//! Kernel benchmarks (issue 6): the broad phase alone, bare NLGS sweeps,
//! one quasi-static step (from the state, and stepped on as a run steps),
//! one collapse step, and that step's solve at 1 and
//! 2 threads, all restarted from the same
//! settled deposit with `World::from_state(state.clone())` so every sample
//! sees the same contact problem.
//!
//! ```text
//! cargo bench -p cdsolver --bench kernel                       # reduced step (600 grains)
//! GRANSTEP_BENCH_FULL=1 cargo bench -p cdsolver --bench kernel # the paper's 5572 grains
//! ```
//!
//! The deposits are built once and cached as checkpoints under
//! `target/bench-cache/` (the reference deposit takes minutes). Timed
//! sections use `iter_custom`, so that cloning the state is not measured;
//! the NLGS throughput is the StepReport's `solve_seconds` with a fixed
//! sweep count, reported by criterion as elements (contact updates) per
//! second. Each group prints its context (grains, contacts, iterations)
//! once on stderr, so that the timings can be read as per-update costs.

use std::hint::black_box;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use cdsolver::broad_phase::BroadPhase;
use cdsolver::checkpoint::{self, Checkpoint};
use cdsolver::scenario::{CollapseRun, DepositInfo, DepositRun, StepConfig};
use cdsolver::{BroadPhaseKind, World, WorldState};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

/// Sweeps of the fixed-count NLGS benchmark.
const FIXED_SWEEPS: u32 = 100;
/// Collapse steps taken before the collapse-step benchmark, so that the
/// step is measured while the grains flow (not in the first, quasi-static
/// step after the wall goes).
const COLLAPSE_WARMUP_STEPS: u64 = 150;
/// Steps of the settled deposit before its steady quasi-static step is
/// timed (the contact set and the broad phase settle into reuse).
const STEADY_WARMUP_STEPS: u64 = 20;

/// A settled deposit and what built it.
struct Fixture {
    label: &'static str,
    config: StepConfig,
    info: DepositInfo,
    state: WorldState,
    /// The state `COLLAPSE_WARMUP_STEPS` into a collapse at B = 0.
    flowing: WorldState,
}

fn full() -> bool {
    std::env::var("GRANSTEP_BENCH_FULL").is_ok_and(|v| v == "1")
}

fn cache_dir() -> PathBuf {
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../target")));
    target.join("bench-cache")
}

/// The reduced step of the default bench: the demo step's grains and laws
/// (600 grains, 40 d wide), which deposits in seconds.
fn reduced_config() -> StepConfig {
    StepConfig::demo()
}

/// Loads the cached deposit of `config` (seed 1), or builds and caches it.
/// A cache written by another config or checkpoint version is rebuilt.
fn settled(config: &StepConfig) -> (WorldState, DepositInfo) {
    let dir = cache_dir();
    let path = dir.join(format!("deposit-{}-seed1.ckpt", config.grains));
    let tag = serde_json::to_string(&config.to_json()).unwrap();
    if let Ok(ck) = checkpoint::load(&path) {
        if let Ok((cached_tag, info)) = serde_json::from_str::<(String, DepositInfo)>(&ck.scenario)
        {
            if cached_tag == tag {
                return (ck.world, info);
            }
        }
    }
    eprintln!(
        "bench: building the {}-grain deposit (cached in {})",
        config.grains,
        path.display()
    );
    let t = Instant::now();
    let mut dep = DepositRun::new(config, 1).expect("deposit config");
    dep.run(|_, _, _| Ok(())).expect("deposit to rest");
    eprintln!(
        "bench: deposit at rest after {} steps in {:.1} s",
        dep.progress.steps,
        t.elapsed().as_secs_f64()
    );
    std::fs::create_dir_all(&dir).expect("create target/bench-cache");
    let scenario = serde_json::to_string(&(tag, dep.info.clone())).unwrap();
    checkpoint::save(
        &path,
        &Checkpoint {
            world: dep.world.state().clone(),
            scenario,
        },
    )
    .expect("write the deposit cache");
    (dep.world.state().clone(), dep.info)
}

fn fixture() -> Fixture {
    let (label, config) = if full() {
        ("paper-5572", StepConfig::paper())
    } else {
        ("reduced-600", reduced_config())
    };
    let (state, info) = settled(&config);
    let mut run = CollapseRun::new(
        World::from_state(state.clone()),
        config.clone(),
        info.clone(),
        0.0,
        1.0,
    )
    .expect("collapse");
    for _ in 0..COLLAPSE_WARMUP_STEPS {
        run.step().expect("collapse step");
    }
    let flowing = run.world.state().clone();
    Fixture {
        label,
        config,
        info,
        state,
        flowing,
    }
}

/// One step from `state` with `edit` applied to its parameters; returns the report.
fn one_step(state: &WorldState, edit: impl Fn(&mut cdsolver::Parameters)) -> cdsolver::StepReport {
    let mut s = state.clone();
    edit(&mut s.params);
    World::from_state(s).step().expect("step")
}

fn bench_broad_phase(c: &mut Criterion, f: &Fixture) {
    let b = &f.state.bodies;
    let p = &f.state.params;
    let mut g = c.benchmark_group(format!("broad_phase/{}", f.label));
    g.throughput(Throughput::Elements(b.len() as u64));
    for kind in [BroadPhaseKind::Bvh, BroadPhaseKind::Grid] {
        let mut bp = BroadPhase::new(kind, p.verlet_margin);
        bp.update(&b.x, &b.y, &b.radius, &b.fixed, p.alert_distance);
        eprintln!(
            "context broad_phase/{}/{kind:?}: {} disks, {} candidate pairs",
            f.label,
            b.len(),
            bp.pair_count()
        );
        g.bench_function(BenchmarkId::new("rebuild", format!("{kind:?}")), |bench| {
            bench.iter(|| {
                bp.invalidate();
                black_box(bp.update(&b.x, &b.y, &b.radius, &b.fixed, p.alert_distance))
            })
        });
        // The common case: the Verlet list is still valid (only the margin test runs).
        g.bench_function(
            BenchmarkId::new("verlet_check", format!("{kind:?}")),
            |bench| {
                bench.iter(|| {
                    black_box(bp.update(&b.x, &b.y, &b.radius, &b.fixed, p.alert_distance))
                })
            },
        );
    }
    g.finish();
}

fn bench_nlgs_sweeps(c: &mut Criterion, f: &Fixture) {
    let fixed = |p: &mut cdsolver::Parameters| {
        p.tolerance = 1e-30;
        p.max_iterations = FIXED_SWEEPS;
    };
    for (name, state) in [("settled", &f.state), ("flowing", &f.flowing)] {
        let r = one_step(state, fixed);
        assert_eq!(r.iterations, FIXED_SWEEPS);
        let updates = r.iterations as u64 * r.contacts as u64;
        eprintln!(
            "context nlgs_sweeps/{}/{name}: {} contacts x {} sweeps = {updates} contact updates; \
             one probe: {:.3e} updates/s",
            f.label,
            r.contacts,
            r.iterations,
            updates as f64 / r.solve_seconds
        );
        let mut g = c.benchmark_group(format!("nlgs_sweeps/{}", f.label));
        g.throughput(Throughput::Elements(updates));
        g.bench_function(name, |bench| {
            bench.iter_custom(|n| {
                let mut solve = Duration::ZERO;
                for _ in 0..n {
                    let mut s = state.clone();
                    fixed(&mut s.params);
                    let mut w = World::from_state(s);
                    let r = w.step().expect("step");
                    solve += Duration::from_secs_f64(r.solve_seconds);
                    black_box(&w);
                }
                solve
            })
        });
        g.finish();
    }
}

/// What one step of a benchmark solves, once on stderr.
fn print_step_context(name: &str, r: &cdsolver::StepReport) {
    eprintln!(
        "context {name}: {} contacts, {} iterations (converged: {}), \
         detect {:.3} ms + solve {:.3} ms, max overlap {:.2e} d",
        r.contacts,
        r.iterations,
        r.converged,
        r.detect_seconds * 1e3,
        r.solve_seconds * 1e3,
        r.max_overlap_d
    );
}

/// Times whole steps from `state` (default parameters), not the clone.
fn bench_step(c: &mut Criterion, group: &str, f: &Fixture, state: &WorldState) {
    print_step_context(&format!("{group}/{}", f.label), &one_step(state, |_| {}));
    let mut g = c.benchmark_group(group);
    g.bench_function(f.label, |bench| {
        bench.iter_custom(|n| {
            let mut total = Duration::ZERO;
            for _ in 0..n {
                let mut w = World::from_state(state.clone());
                let t = Instant::now();
                black_box(w.step().expect("step"));
                total += t.elapsed();
            }
            total
        })
    });
    // Detection alone (prediction, broad and narrow phase, solver set-up),
    // as the step measures it, on a fresh world (so the broad phase rebuilds).
    g.bench_function(format!("{}/detect", f.label), |bench| {
        bench.iter_custom(|n| {
            let mut total = Duration::ZERO;
            for _ in 0..n {
                let mut w = World::from_state(state.clone());
                let r = w.step().expect("step");
                total += Duration::from_secs_f64(r.detect_seconds);
            }
            total
        })
    });
    g.finish();
}

/// The quasi-static step a run takes: one world stepped on from the settled
/// deposit, so that the broad phase is reused within its Verlet margin and
/// the warm start is the last step's (`quasi_static_step` above restarts
/// from the state each time, so it pays a broad-phase rebuild and a cold
/// contact set). At rest the problem stays the same from step to step.
fn bench_steady_step(c: &mut Criterion, f: &Fixture) {
    let mut w = World::from_state(f.state.clone());
    for _ in 0..STEADY_WARMUP_STEPS {
        w.step().expect("step");
    }
    let r = w.step().expect("step");
    print_step_context(&format!("quasi_static_step/{}/steady", f.label), &r);
    let mut g = c.benchmark_group("quasi_static_step");
    g.bench_function(format!("{}/steady", f.label), |bench| {
        bench.iter(|| black_box(w.step().expect("step")))
    });
    g.finish();
}

/// The solve of one collapse step (warm start and sweeps to the default
/// tolerance, as the step reports it) at 1 and 2 threads, from the same
/// state: the parallel NLGS's speed-up. The rayon pool is made in the
/// step's set-up, outside the timed solve.
fn bench_solve_threads(c: &mut Criterion, f: &Fixture) {
    let mut g = c.benchmark_group(format!("collapse_solve_threads/{}", f.label));
    for threads in [1u32, 2] {
        let mut state = f.flowing.clone();
        state.params.threads = threads;
        let r = World::from_state(state.clone()).step().expect("step");
        eprintln!(
            "context collapse_solve_threads/{}/{threads}: {} contacts, {} iterations, solve {:.3} ms",
            f.label,
            r.contacts,
            r.iterations,
            r.solve_seconds * 1e3
        );
        g.bench_function(BenchmarkId::from_parameter(threads), |bench| {
            bench.iter_custom(|n| {
                let mut total = Duration::ZERO;
                for _ in 0..n {
                    let mut w = World::from_state(state.clone());
                    total += Duration::from_secs_f64(w.step().expect("step").solve_seconds);
                }
                total
            })
        });
    }
    g.finish();
}

fn kernel(c: &mut Criterion) {
    let f = fixture();
    eprintln!(
        "bench fixture {}: {} grains + {} glued, H = {:.4} m, {} contacts settled",
        f.label,
        f.info.grains,
        f.info.glued,
        f.info.height,
        f.state.contacts.len()
    );
    debug_assert_eq!(f.config.grains, f.info.grains);
    bench_broad_phase(c, &f);
    bench_nlgs_sweeps(c, &f);
    bench_step(c, "quasi_static_step", &f, &f.state);
    bench_steady_step(c, &f);
    bench_step(c, "collapse_step", &f, &f.flowing);
    bench_solve_threads(c, &f);
}

fn config() -> Criterion {
    // A noisy shared machine: more samples, short warm-up, bounded wall time.
    Criterion::default()
        .sample_size(30)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(if full() { 10 } else { 3 }))
}

criterion_group! {
    name = benches;
    config = config();
    targets = kernel
}
criterion_main!(benches);
