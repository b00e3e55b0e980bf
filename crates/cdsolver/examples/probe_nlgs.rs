use cdsolver::checkpoint::{self, Checkpoint};
use cdsolver::scenario::{CollapseRun, DepositInfo, DepositRun, StepConfig};
use cdsolver::World;
use std::path::Path;
use std::time::Instant;

fn main() {
    let path = Path::new("/tmp/paper_dep.bin");
    let cfg = StepConfig::paper();
    if !path.exists() {
        let mut dep = DepositRun::new(&cfg, 1).unwrap();
        dep.run(|_, _, _| Ok(())).unwrap();
        let info = serde_json::to_string(&dep.info).unwrap();
        checkpoint::save(
            path,
            &Checkpoint {
                world: dep.world.state().clone(),
                scenario: info,
            },
        )
        .unwrap();
    }
    let mut ck = checkpoint::load(path).unwrap();
    // The current default margin (the cached deposit may have been made with an older one).
    ck.world.params.verlet_margin = cdsolver::Parameters::default().verlet_margin;
    // PROBE_RENUMBER=morton: grains renumbered in Morton order of their cells
    // first (the experiment of docs/performance.md; the default keeps the
    // deposit's ids, which follow its rows).
    if std::env::var("PROBE_RENUMBER").as_deref() == Ok("morton") {
        let mut w = World::from_state(ck.world.clone());
        let d = w.mean_diameter();
        let b = w.bodies();
        let x0 = b.x.iter().cloned().fold(f64::INFINITY, f64::min);
        let y0 = b.y.iter().cloned().fold(f64::INFINITY, f64::min);
        let morton = |i: usize| {
            let (cx, cy) = (((b.x[i] - x0) / d) as u32, ((b.y[i] - y0) / d) as u32);
            (0..16).fold(0u64, |m, k| {
                m | (((cx >> k) & 1) as u64) << (2 * k) | (((cy >> k) & 1) as u64) << (2 * k + 1)
            })
        };
        let mut order: Vec<usize> = (0..b.len()).collect();
        order.sort_by_key(|&i| (morton(i), i));
        w.renumber(&order).unwrap();
        ck.world = w.state().clone();
        println!("renumbered in Morton order");
    }
    let info: DepositInfo = serde_json::from_str(&ck.scenario).unwrap();
    // Quasi-static steps at the default tolerance.
    let mut w = World::from_state(ck.world.clone());
    let t0 = Instant::now();
    let mut it = 0;
    for _ in 0..20 {
        it += w.step().unwrap().iterations;
    }
    println!(
        "quasi-static: {:.2} ms/step, {:.1} it/step, {} contacts",
        t0.elapsed().as_secs_f64() / 20.0 * 1e3,
        it as f64 / 20.0,
        w.contacts().len()
    );
    // Bare NLGS throughput: fixed sweep count.
    let mut p = w.params().clone();
    p.tolerance = 1e-30;
    p.max_iterations = 300;
    w.set_params(p).unwrap();
    let r = w.step().unwrap();
    println!(
        "fixed 300 sweeps: solve {:.2} ms, detect {:.2} ms, {:.3e} contact updates/s",
        r.solve_seconds * 1e3,
        r.detect_seconds * 1e3,
        (r.iterations as f64 * r.contacts as f64) / r.solve_seconds
    );
    // Collapse steps, one and two threads.
    for threads in [1u32, 2] {
        let mut state = ck.world.clone();
        state.params.threads = threads;
        let mut c = CollapseRun::new(
            World::from_state(state),
            cfg.clone(),
            info.clone(),
            0.0,
            1.0,
        )
        .unwrap();
        let t0 = Instant::now();
        let (mut it, mut det, mut sol) = (0u64, 0.0, 0.0);
        let n = 100;
        for _ in 0..n {
            let (r, _) = c.step().unwrap();
            it += r.iterations as u64;
            det += r.detect_seconds;
            sol += r.solve_seconds;
        }
        println!(
            "collapse B=0: {:.2} ms/step, {:.1} it/step, detect {:.3} ms, solve {:.2} ms",
            t0.elapsed().as_secs_f64() / n as f64 * 1e3,
            it as f64 / n as f64,
            det / n as f64 * 1e3,
            sol / n as f64 * 1e3
        );
    }
}
