//! A deposit of the reference step, traced on its way to rest, with one
//! acceleration or the other (BENCHMARKS.md, "Session 14: deposits of 23
//! seeds"): `probe_rest SEED anderson|energy [TOLERANCE]`.
//!
//! Every 500 steps: the time, the kinetic energy, the largest grain speed
//! (translation plus rim) and which grain, how many grains move faster
//! than the rest speed, the mean sweeps per step and the share of steps
//! whose first sweep passed the test; at the end the steps and sweeps to
//! rest.
use cdsolver::scenario::{DepositRun, StepConfig};
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let usage = "probe_rest SEED anderson|energy [TOLERANCE]";
    let seed: u64 = args.get(1).and_then(|s| s.parse().ok()).expect(usage);
    let variant = args.get(2).map(String::as_str).expect(usage);
    let mut cfg = StepConfig::paper();
    (cfg.solver.anderson_depth, cfg.solver.energy_interval) = match variant {
        "anderson" => (2, 0),
        "energy" => (0, 5),
        _ => panic!("{usage}"),
    };
    if let Some(t) = args.get(3) {
        cfg.solver.tolerance = t.parse().expect("TOLERANCE: a number");
    }
    let mut dep = DepositRun::new(&cfg, seed).unwrap();
    let rest = dep.rest_speed();
    let t0 = Instant::now();
    let (mut steps, mut sweeps) = (0u64, 0u64);
    let (mut window_sweeps, mut window_steps, mut first_passed) = (0u64, 0u64, 0u64);
    dep.run(|w, r, _frame| {
        steps += 1;
        sweeps += r.iterations as u64;
        window_sweeps += r.iterations as u64;
        window_steps += 1;
        first_passed += (r.iterations == 1) as u64;
        if steps.is_multiple_of(500) {
            let b = w.bodies();
            let speed = |i: usize| b.vx[i].hypot(b.vy[i]) + (b.omega[i] * b.radius[i]).abs();
            let fastest = (0..b.len()).max_by(|&i, &j| speed(i).total_cmp(&speed(j))).unwrap();
            let moving = (0..b.len()).filter(|&i| speed(i) > rest).count();
            println!(
                "t={:.3} s  kinetic {:.2e} J  fastest grain {fastest} at {:.2e} m/s  {moving} above rest  \
                 {:.1} sweeps/step  first sweep passed {:.2}",
                w.time(),
                r.kinetic_energy,
                speed(fastest),
                window_sweeps as f64 / window_steps as f64,
                first_passed as f64 / window_steps as f64,
            );
            (window_sweeps, window_steps, first_passed) = (0, 0, 0);
        }
        Ok(())
    })
    .unwrap();
    println!(
        "seed {seed} {variant}: steps {steps} t_rest {:.3} sweeps {sweeps} wall {:.1}s",
        dep.world.time(),
        t0.elapsed().as_secs_f64()
    );
}
