//! Where a quasi-static step's time goes: N steps (default 2000) of the
//! cached reference deposit at rest (`/tmp/paper_dep.bin`, made by
//! `probe_nlgs`), one sweep each, split into detection and set-up, the
//! solve (row arrays, pair marks, the sweep, the impulses back) and the
//! rest. For `perf record` of the stages around the sweeps.
use cdsolver::checkpoint;
use cdsolver::World;
use std::path::Path;
use std::time::Instant;

fn main() {
    let ck = checkpoint::load(Path::new("/tmp/paper_dep.bin")).unwrap();
    let mut w = World::from_state(ck.world.clone());
    let n: usize = std::env::var("N").map_or(2000, |v| v.parse().unwrap());
    let (mut det, mut sol, mut it) = (0.0, 0.0, 0u64);
    let t0 = Instant::now();
    for _ in 0..n {
        let r = w.step().unwrap();
        det += r.detect_seconds;
        sol += r.solve_seconds;
        it += r.iterations as u64;
    }
    let total = t0.elapsed().as_secs_f64();
    println!(
        "{n} steps: {:.3} ms/step, detect {:.3}, solve {:.3}, rest {:.3}, {:.2} sweeps/step",
        total / n as f64 * 1e3,
        det / n as f64 * 1e3,
        sol / n as f64 * 1e3,
        (total - det - sol) / n as f64 * 1e3,
        it as f64 / n as f64
    );
}
