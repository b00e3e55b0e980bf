use cdsolver::scenario::{CollapseRun, DepositRun, StepConfig};
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let grains: usize = args.get(1).map(|s| s.parse().unwrap()).unwrap_or(600);
    let width: f64 = args.get(2).map(|s| s.parse().unwrap()).unwrap_or(0.2);
    let cfg = StepConfig {
        grains,
        width,
        ..StepConfig::paper()
    };
    let mut dep = DepositRun::new(&cfg, 1).unwrap();
    let t0 = Instant::now();
    let (mut it, mut n, mut solve, mut det) = (0u64, 0u64, 0.0, 0.0);
    let mut maxov: f64 = 0.0;
    dep.run(|w, r, frame| {
        it += r.iterations as u64;
        n += 1;
        solve += r.solve_seconds;
        det += r.detect_seconds;
        maxov = maxov.max(r.max_overlap_d);
        if frame && n % 1000 == 0 {
            println!(
                "t={:.3} contacts={} it={} res={:.2e} vmax={:.2e} ov={:.2e}",
                w.time(),
                r.contacts,
                r.iterations,
                r.residual,
                w.bodies().max_speed(),
                r.max_overlap_d
            );
        }
        Ok(())
    })
    .unwrap();
    let el = t0.elapsed().as_secs_f64();
    println!("deposit done: t={:.3}s steps={} wall={:.1}s mean it={:.1} solve={:.2}s detect={:.2}s H={:.4} H/d={:.1} maxov={:.2e}", dep.world.time(), n, el, it as f64 / n as f64, solve, det, dep.info.height, dep.info.height / dep.info.mean_diameter, maxov);
    let w = dep.world;
    let contacts = w.contacts().len();
    let mut c = CollapseRun::new(w, cfg.clone(), dep.info.clone(), 30.0, 0.1).unwrap();
    let t0 = Instant::now();
    let (mut it, mut n) = (0u64, 0u64);
    c.run(|_, r, _| {
        it += r.iterations as u64;
        n += 1;
        maxov = maxov.max(r.max_overlap_d);
        Ok(())
    })
    .unwrap();
    let el = t0.elapsed().as_secs_f64();
    println!("collapse 0.1s: steps={} wall={:.2}s mean it={:.1} per step {:.2} ms contacts0={} updates/s={:.2e} maxov={:.2e}", n, el, it as f64 / n as f64, el / n as f64 * 1e3, contacts, (it as f64 * contacts as f64) / el, maxov);
}
