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
    // Collapse steps: PROBE_AA="depth,interval;..." settings (0,2: plain
    // NLGS), PROBE_THREADS="1,2", PROBE_ROUNDS rounds, the settings
    // interleaved in each round so that the machine's noise hits all alike.
    // A third number sets the check interval (0: the parameter's), a fourth
    // the threads (default: each of PROBE_THREADS), so that thread counts
    // can run in lockstep too, a fifth 0 to update rows two at a time, not
    // four, a sixth 0 to run the stages around the NLGS on one thread
    // (both the same bits), a seventh 0 for mixings that give up at their
    // first stall (the rule before session 10: other bits) or 3 for forks
    // that let rayon's threads sleep (fork::set_warm_forks, the schedule
    // before session 24: the same bits), an eighth 0 for
    // parallel sweeps that meet at a barrier after each phase (the schedule
    // before session 15: the same bits), a ninth 0 for the stages around
    // the NLGS always in parts and the bands always on the threads, without
    // the timed choices of session 23 (fork::StagePlan; the same bits).
    // PROBE_TOL sets
    // the tolerance. A depth of "e" is the energy step every `interval`
    // sweeps instead of mixing ("e,4"); a leading "b" sweeps in the banded
    // order (the 2-thread layout) at any thread count ("be,5,0,1"), so that
    // 1 and 2 threads compare on one sweep order. Each line gives the time
    // of the NLGS and of the rest of the step (detection, set-up, store).
    type Setting = (
        u32,
        u32,
        Option<u32>,
        Option<u32>,
        bool,
        bool,
        u32,
        bool,
        bool,
        bool,
    );
    let settings: Vec<Setting> = std::env::var("PROBE_AA")
        .unwrap_or("0,2".into())
        .split(';')
        .map(|x| {
            let x = x.trim_start_matches('b');
            let energy = x.starts_with("e,");
            let x = if energy { &x[1..] } else { x };
            let x = if energy {
                format!("0{x}")
            } else {
                x.to_string()
            };
            let v: Vec<u32> = x.split(',').map(|y| y.parse().unwrap()).collect();
            let check = v.get(2).copied().filter(|&c| c > 0);
            (
                v[0],
                v[1],
                check,
                v.get(3).copied(),
                v.get(4) != Some(&0),
                v.get(5) != Some(&0),
                v.get(6).copied().unwrap_or(1),
                energy,
                v.get(7) != Some(&0),
                v.get(8) != Some(&0),
            )
        })
        .collect();
    let banded: Vec<bool> = std::env::var("PROBE_AA")
        .unwrap_or("0,2".into())
        .split(';')
        .map(|x| x.starts_with('b'))
        .collect();
    let threads: Vec<u32> = std::env::var("PROBE_THREADS")
        .unwrap_or("1,2".into())
        .split(',')
        .map(|y| y.parse().unwrap())
        .collect();
    let rounds: usize = std::env::var("PROBE_ROUNDS").map_or(1, |r| r.parse().unwrap());
    let bond = std::env::var("PROBE_BOND").map_or(0.0, |b| b.parse().unwrap());
    // The settings run in lockstep: chunks of 5 steps, one setting after
    // the other, so that each chunk's ratio to the first setting compares
    // runs a few milliseconds apart; the median ratio is robust to the noise.
    let steps: usize = std::env::var("PROBE_STEPS").map_or(100, |r| r.parse().unwrap());
    for &t in &threads {
        for _ in 0..rounds {
            let mut runs: Vec<CollapseRun> = settings
                .iter()
                .enumerate()
                .map(
                    |(si, &(depth, interval, check, threads, _, _, _, energy, _, _))| {
                        let mut state = ck.world.clone();
                        if banded[si] {
                            state.params.sweep_order = cdsolver::SweepOrder::Banded;
                        }
                        state.params.threads = threads.unwrap_or(t);
                        (state.params.anderson_depth, state.params.anderson_interval) =
                            (depth, interval);
                        state.params.energy_interval = if energy { interval } else { 0 };
                        if let Some(c) = check {
                            state.params.check_interval = c;
                        }
                        if let Ok(tol) = std::env::var("PROBE_TOL") {
                            state.params.tolerance = tol.parse().unwrap();
                        }
                        CollapseRun::new(
                            World::from_state(state),
                            cfg.clone(),
                            info.clone(),
                            bond,
                            1.0,
                        )
                        .unwrap()
                    },
                )
                .collect();
            let chunk = 5;
            let mut time = vec![0.0; settings.len()];
            let mut sweeps = vec![0u64; settings.len()];
            // The NLGS's share of each setting's time, and detection's.
            let mut solve = vec![0.0; settings.len()];
            let mut detect = vec![0.0; settings.len()];
            let mut ratios = vec![Vec::new(); settings.len()];
            for _ in 0..steps / chunk {
                let mut dt = vec![0.0; settings.len()];
                for (si, run) in runs.iter_mut().enumerate() {
                    cdsolver::nlgs::set_four_row_updates(settings[si].4);
                    cdsolver::fork::set_parted_stages(settings[si].5);
                    cdsolver::anderson::set_give_up_at_first_stall(settings[si].6 == 0);
                    cdsolver::nlgs::set_two_barriers_per_sweep(!settings[si].8);
                    cdsolver::fork::set_stage_plan(settings[si].9);
                    cdsolver::fork::set_warm_forks(settings[si].6 != 3);
                    let t0 = Instant::now();
                    for _ in 0..chunk {
                        let (r, _) = run.step().unwrap();
                        sweeps[si] += r.iterations as u64;
                        solve[si] += r.solve_seconds;
                        detect[si] += r.detect_seconds;
                    }
                    dt[si] = t0.elapsed().as_secs_f64();
                    time[si] += dt[si];
                }
                for si in 0..settings.len() {
                    ratios[si].push(dt[0] / dt[si]);
                }
            }
            for (
                si,
                &(depth, interval, check, threads, quads, parted, rule, energy, pipelined, planned),
            ) in settings.iter().enumerate()
            {
                let check = check.map_or(String::new(), |c| format!(" check {c}"));
                let check = if quads { check } else { check + " pairs only" };
                let check = if parted {
                    check
                } else {
                    check + " stages serial"
                };
                let t = threads.unwrap_or(t);
                let check = if pipelined {
                    check
                } else {
                    check + " two barriers per sweep"
                };
                let check = if planned {
                    check
                } else {
                    check + " stages in parts"
                };
                let check = match rule {
                    0 => check + " giving up at the first stall",
                    3 => check + " sleepy forks",
                    _ => check,
                };
                // A fingerprint of the final positions' bits (FNV-1a), to
                // check that a change keeps the answer bit for bit.
                let b = runs[si].world.bodies();
                let bits = b.x.iter().chain(&b.y).fold(0xcbf29ce484222325u64, |h, v| {
                    (h ^ v.to_bits()).wrapping_mul(0x100000001b3)
                });
                let mut r = ratios[si].clone();
                r.sort_by(f64::total_cmp);
                let accel = if energy {
                    format!("energy step every {interval}")
                } else {
                    format!("anderson {depth},{interval}")
                };
                println!(
                    "B={bond} threads {t} {accel}{check}: {:.1} sweeps/step, {:.2} ms/step (solve {:.2}, detection {:.2}), speed-up over the first: median {:.3} (quartiles {:.3}-{:.3}), bits {bits:016x}",
                    sweeps[si] as f64 / steps as f64,
                    time[si] / steps as f64 * 1e3,
                    solve[si] / steps as f64 * 1e3,
                    detect[si] / steps as f64 * 1e3,
                    r[r.len() / 2],
                    r[r.len() / 4],
                    r[3 * r.len() / 4]
                );
            }
        }
    }
}
