//! The accelerations of the NLGS: Anderson mixing (`anderson.rs`, on by
//! default) and the energy step (`energy/`). Each keeps the momentum
//! balance of every grain exactly, converges to the same tolerance in
//! fewer sweeps, stays near the plain solve's answer, and is bit-identical
//! for a fixed thread count whatever the number of threads executing it;
//! the analytic cases hold with each, and with the plain NLGS.

use std::sync::OnceLock;

use cdsolver::contacts::split_key;
use cdsolver::scenario::{CollapseRun, DepositInfo, DepositRun, StepConfig};
use cdsolver::{Parameters, SweepOrder, World, WorldState};

mod common;
use common::{G, R};

fn small_step() -> StepConfig {
    StepConfig {
        grains: 400,
        width: 0.12,
        ..StepConfig::paper()
    }
}

/// One plain deposit, made once.
fn deposit() -> &'static (WorldState, DepositInfo) {
    static DEPOSIT: OnceLock<(WorldState, DepositInfo)> = OnceLock::new();
    DEPOSIT.get_or_init(|| {
        let mut dep = DepositRun::new(&small_step(), 9).unwrap();
        dep.run(|_, _, _| Ok(())).unwrap();
        (dep.world.state().clone(), dep.info)
    })
}

/// Its collapse at Bond number 5 with Anderson mixing (depth 0: the plain
/// NLGS).
fn collapse(depth: u32, interval: u32, threads: u32, cap: Option<u32>) -> CollapseRun {
    collapse_in(depth, interval, threads, cap, SweepOrder::Interleaved)
}

/// The same collapse with the energy step every `interval` sweeps.
fn collapse_energy(interval: u32, threads: u32, cap: Option<u32>) -> CollapseRun {
    collapse_with(0, 2, interval, threads, cap, SweepOrder::Interleaved)
}

fn collapse_in(
    depth: u32,
    interval: u32,
    threads: u32,
    cap: Option<u32>,
    order: SweepOrder,
) -> CollapseRun {
    collapse_with(depth, interval, 0, threads, cap, order)
}

fn collapse_with(
    depth: u32,
    interval: u32,
    energy_interval: u32,
    threads: u32,
    cap: Option<u32>,
    order: SweepOrder,
) -> CollapseRun {
    // The stages around the sweeps in parts even for these small systems
    // (the same bits; the cap test below compares them).
    cdsolver::fork::set_min_part(1);
    let (state, info) = deposit();
    let mut state = state.clone();
    state.params.sweep_order = order;
    state.params.anderson_depth = depth;
    state.params.anderson_interval = interval;
    state.params.energy_interval = energy_interval;
    state.params.threads = threads;
    let mut cfg = small_step();
    cfg.solver = state.params.clone();
    let mut world = World::from_state(state);
    world.set_max_threads(cap).unwrap();
    CollapseRun::new(world, cfg, info.clone(), 5.0, 0.04).unwrap()
}

/// Largest momentum imbalance of a step over the grains, relative to the
/// impulses at stake: m (v+ - v-) - m g h - sum of the contact impulses.
fn worst_imbalance(w: &World, vx0: &[f64], vy0: &[f64]) -> f64 {
    let (b, c, p) = (w.bodies(), w.contacts(), w.params());
    let n = b.len();
    let (mut fx, mut fy, mut scale) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    for k in 0..c.len() {
        let (i, j, wall) = split_key(c.key[k]);
        let (nx, ny) = (c.nx[k], c.ny[k]);
        let (rn, rt) = (c.normal_impulse[k], c.tangent_impulse[k]);
        // P = R_n n + R_t t on i, -P on j, with t = n turned by +90 degrees.
        let (px, py) = (rn * nx - rt * ny, rn * ny + rt * nx);
        let size = rn.abs() + rt.abs();
        fx[i as usize] += px;
        fy[i as usize] += py;
        scale[i as usize] += size;
        if !wall {
            fx[j as usize] -= px;
            fy[j as usize] -= py;
            scale[j as usize] += size;
        }
    }
    let h = p.dt;
    (0..n)
        .filter(|&i| !b.fixed[i])
        .map(|i| {
            let m = b.mass[i];
            let ex = m * (b.vx[i] - vx0[i]) - m * p.gravity[0] * h - fx[i];
            let ey = m * (b.vy[i] - vy0[i]) - m * p.gravity[1] * h - fy[i];
            let at_stake = scale[i] + m * G * h;
            ex.abs().max(ey.abs()) / at_stake
        })
        .fold(0.0, f64::max)
}

#[test]
fn accelerated_solves_balance_the_momentum_of_every_grain() {
    for (depth, energy, threads) in [(0, 0, 1), (2, 0, 1), (3, 0, 2), (0, 5, 1), (0, 4, 2)] {
        let mut c = collapse_with(depth, 2, energy, threads, None, SweepOrder::Interleaved);
        let mut worst: f64 = 0.0;
        for _ in 0..40 {
            let (vx0, vy0) = (c.world.bodies().vx.clone(), c.world.bodies().vy.clone());
            c.step().unwrap();
            worst = worst.max(worst_imbalance(&c.world, &vx0, &vy0));
        }
        // Rounding only: velocities mixed like the impulses they follow.
        assert!(
            worst < 1e-9,
            "depth {depth}, energy {energy}, {threads} threads: imbalance {worst:e}"
        );
    }
}

/// Convergence, residual and sweeps of every step.
type Reports = Vec<(bool, f64, u32)>;

/// The reports of every step, the final positions' bits and values.
fn run(mut c: CollapseRun) -> (Reports, Vec<u64>, Vec<f64>) {
    let mut reports = Vec::new();
    c.run(|_, r, _| {
        reports.push((r.converged, r.residual, r.iterations));
        Ok(())
    })
    .unwrap();
    let b = c.world.bodies();
    let bits = b.x.iter().chain(&b.y).map(|v| v.to_bits()).collect();
    let xy = b.x.iter().chain(&b.y).copied().collect();
    (reports, bits, xy)
}

/// Every step converged to the default tolerance.
fn assert_converged(reports: &Reports) {
    let tol = Parameters::default().tolerance;
    for (converged, residual, it) in reports {
        assert!(
            *converged && *residual < tol,
            "residual {residual} after {it}, {converged}"
        );
    }
}

fn mean_sweeps(r: &Reports) -> f64 {
    r.iter().map(|x| x.2 as f64).sum::<f64>() / r.len() as f64
}

/// Each step's answer is only known to the tolerance, and a failing
/// packing amplifies the difference: an accelerated run (`what`) must stay
/// as near the plain one as another plain sweep order does.
fn assert_near_the_plain_answer(plain_xy: &[f64], xy: &[f64], what: &str) {
    let (_, _, natural_xy) = run(collapse_in(0, 2, 1, None, SweepOrder::Natural));
    let far = |a: &[f64], b: &[f64]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    };
    let (run_far, order_far) = (far(plain_xy, xy), far(plain_xy, &natural_xy));
    eprintln!("largest position differences: {what} {run_far:e} m, natural order {order_far:e} m");
    assert!(
        run_far < 2.0 * order_far.max(1e-6 * R),
        "largest position difference {run_far:e} m, natural order {order_far:e} m"
    );
}

/// A 3-thread layout converges, and swept by 1 or 2 threads keeps its bits.
fn assert_converged_and_capped(three_threads: impl Fn(Option<u32>) -> CollapseRun) {
    let (three, bits, _) = run(three_threads(None));
    assert_converged(&three);
    for cap in [1, 2] {
        let (_, capped, _) = run(three_threads(Some(cap)));
        assert_eq!(bits, capped, "3-thread layout swept by {cap}");
    }
}

#[test]
fn mixing_reaches_the_tolerance_in_fewer_sweeps_near_the_plain_answer() {
    let (plain, _, plain_xy) = run(collapse(0, 2, 1, None));
    let (mixed, mixed_bits, mixed_xy) = run(collapse(2, 2, 1, None));
    assert_converged(&plain);
    assert_converged(&mixed);
    let (mp, mm) = (mean_sweeps(&plain), mean_sweeps(&mixed));
    assert!(mm < 0.75 * mp, "sweeps per step: mixed {mm}, plain {mp}");
    assert_near_the_plain_answer(&plain_xy, &mixed_xy, "mixed");
    let (_, again, _) = run(collapse(2, 2, 1, None));
    assert_eq!(mixed_bits, again, "bit-identical on a rerun");
}

#[test]
fn mixed_parallel_solves_converge_and_keep_their_bits_under_a_thread_cap() {
    assert_converged_and_capped(|cap| collapse(2, 2, 3, cap));
}

/// The analytic cases of `analytic_cases.rs` run with the default solver
/// (Anderson mixing on); these keep the plain NLGS and the energy step to
/// the same laws: a tight tolerance with the given accelerations.
fn tight(anderson_depth: u32, energy_interval: u32) -> Parameters {
    Parameters {
        tolerance: 1e-10,
        max_iterations: 2000,
        anderson_depth,
        energy_interval,
        ..Parameters::default()
    }
}

fn plain() -> Parameters {
    tight(0, 0)
}

#[test]
fn a_row_of_disks_on_an_incline_rolls_at_two_thirds_g_sin_a_without_mixing() {
    common::assert_a_row_rolls_at_two_thirds_g_sin_a(plain());
}

#[test]
fn hanging_chains_hold_or_break_at_one_bond_without_mixing() {
    common::assert_hanging_chains_hold_or_break_at_one_bond(plain(), 3);
}

#[test]
fn anderson_parameters_out_of_range_are_refused_by_name() {
    // With the energy step off: the default's energy step would have the
    // depth refused for another reason (one acceleration at a time).
    let mixing = |depth, interval| Parameters {
        anderson_depth: depth,
        anderson_interval: interval,
        energy_interval: 0,
        ..Parameters::default()
    };
    let e = refusal(mixing(9, 4));
    assert!(e.contains("anderson_depth") && e.contains("[0, 8]"), "{e}");
    let e = refusal(mixing(2, 0));
    assert!(e.contains("anderson_interval"), "{e}");
}

/// The error of a world made with `p`, which must be refused.
fn refusal(p: Parameters) -> String {
    World::new(p).err().expect("refused").to_string()
}

#[test]
fn the_energy_step_reaches_the_tolerance_in_fewer_sweeps_near_the_plain_answer() {
    let (plain, _, plain_xy) = run(collapse(0, 2, 1, None));
    let (mixed, _, _) = run(collapse(2, 4, 1, None));
    let (energy, energy_bits, energy_xy) = run(collapse_energy(5, 1, None));
    assert_converged(&energy);
    let (mp, mm, me) = (
        mean_sweeps(&plain),
        mean_sweeps(&mixed),
        mean_sweeps(&energy),
    );
    eprintln!("sweeps per step: plain {mp}, Anderson (2, 4) {mm}, energy step every 5 {me}");
    assert!(me < 0.6 * mp, "sweeps per step: energy {me}, plain {mp}");
    assert!(me < mm, "sweeps per step: energy {me}, Anderson {mm}");
    assert_near_the_plain_answer(&plain_xy, &energy_xy, "energy");
    let (_, again, _) = run(collapse_energy(5, 1, None));
    assert_eq!(energy_bits, again, "bit-identical on a rerun");
}

#[test]
fn energy_parallel_solves_converge_and_keep_their_bits_under_a_thread_cap() {
    assert_converged_and_capped(|cap| collapse_energy(4, 3, cap));
}

#[test]
fn a_row_of_disks_on_an_incline_rolls_at_two_thirds_g_sin_a_with_each_acceleration() {
    common::assert_a_row_rolls_at_two_thirds_g_sin_a(tight(2, 0));
    common::assert_a_row_rolls_at_two_thirds_g_sin_a(tight(0, 5));
}

#[test]
fn hanging_chains_hold_or_break_at_one_bond_with_each_acceleration() {
    common::assert_hanging_chains_hold_or_break_at_one_bond(tight(2, 0), 3);
    common::assert_hanging_chains_hold_or_break_at_one_bond(tight(0, 5), 3);
}

#[test]
fn an_energy_interval_of_one_is_refused_by_name() {
    let e = refusal(Parameters {
        energy_interval: 1,
        anderson_depth: 0,
        ..Parameters::default()
    });
    assert!(
        e.contains("energy_interval") && e.contains("two sweeps"),
        "{e}"
    );
}

#[test]
fn two_accelerations_at_once_are_refused_naming_the_choice() {
    let e = refusal(Parameters {
        energy_interval: 5,
        anderson_depth: 2,
        ..Parameters::default()
    });
    assert!(
        e.contains("anderson_depth") && e.contains("one acceleration at a time"),
        "{e}"
    );
}

/// The energy step is the default; a table that names `anderson_depth`
/// alone chooses mixing (or the plain NLGS at 0), as it did when mixing
/// was the default, and one that names an `energy_interval` alone turns
/// mixing off. Every way in (TOML, JSON, changes over a base, solver
/// overrides over a deposit's parameters) reads a table alike.
#[test]
fn the_fields_a_table_names_choose_one_acceleration() {
    let accel = |c: &StepConfig| (c.solver.anderson_depth, c.solver.energy_interval);
    let d = Parameters::default();
    assert_eq!((d.anderson_depth, d.energy_interval), (0, 5), "the default");
    for (solver, expected) in [
        ("", (0, 5)),
        ("anderson_depth = 2", (2, 0)),
        ("anderson_depth = 0", (0, 0)),
        ("energy_interval = 4", (0, 4)),
        ("energy_interval = 0", (0, 0)),
        ("anderson_depth = 3\nenergy_interval = 0", (3, 0)),
    ] {
        let text = format!("[solver]\n{solver}\n");
        assert_eq!(
            accel(&StepConfig::from_toml(&text).unwrap()),
            expected,
            "{solver}"
        );
        let over = StepConfig::from_toml_over(&StepConfig::demo(), &text).unwrap();
        assert_eq!(accel(&over), expected, "over the demo: {solver}");
        assert_eq!(over.grains, StepConfig::demo().grains);
        let json: Vec<String> = solver
            .lines()
            .map(|l| format!("\"{}", l.replace(" = ", "\": ")))
            .collect();
        let json = json.join(", ");
        let json = format!("{{\"solver\": {{{json}}}}}");
        assert_eq!(
            accel(&StepConfig::from_json(&json).unwrap()),
            expected,
            "{json}"
        );
    }
    // Over a deposit that ran with the energy step, and one that mixed.
    let mixed = Parameters {
        anderson_depth: 2,
        energy_interval: 0,
        ..d.clone()
    };
    let over = |p: &Parameters, v: serde_json::Value| {
        let o = cdsolver::runs::override_parameters(p, &v).unwrap();
        (o.anderson_depth, o.energy_interval)
    };
    assert_eq!(over(&d, serde_json::json!({"anderson_depth": 2})), (2, 0));
    assert_eq!(over(&d, serde_json::json!({"relaxation": 1.2})), (0, 5));
    assert_eq!(
        over(&mixed, serde_json::json!({"energy_interval": 5})),
        (0, 5)
    );
    assert_eq!(
        over(&mixed, serde_json::json!({"energy_interval": 0})),
        (2, 0)
    );
    // Naming both on is refused, naming the choice.
    let e = StepConfig::from_toml("[solver]\nanderson_depth = 2\nenergy_interval = 5\n")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("anderson_depth") && e.contains("one acceleration at a time"),
        "{e}"
    );
}
