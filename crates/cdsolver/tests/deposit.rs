//! The deposit scenario: a 1000-grain step deposited under gravity reaches
//! rest with no NaN and small overlaps, and its height is measured.

use cdsolver::scenario::{measure_height, CollapseRun, DepositRun, StepConfig};

#[test]
fn thousand_grain_deposit_reaches_rest_with_small_overlaps() {
    let cfg = StepConfig {
        grains: 1000,
        width: 0.2,
        ..StepConfig::paper()
    };
    let mut dep = DepositRun::new(&cfg, 0).unwrap();
    let d = dep.info.mean_diameter;
    let mut worst: f64 = 0.0;
    let mut unconverged = 0;
    dep.run(|w, r, _| {
        assert!(r.kinetic_energy.is_finite());
        worst = worst.max(r.max_overlap_d);
        unconverged += usize::from(!r.converged);
        assert!(w.bodies().x.iter().all(|x| x.is_finite()));
        Ok(())
    })
    .unwrap();
    assert!(dep.is_done());
    assert!(worst < 0.01, "largest overlap {worst} d");
    assert_eq!(unconverged, 0, "every step converged");
    let b = dep.world.bodies();
    let vmax = b.max_speed();
    assert!(vmax < 1e-3 * (9.81 * d).sqrt(), "largest speed {vmax}");
    // Every grain is inside the box and above the floor.
    for i in 0..b.len() {
        assert!(b.x[i] > 0.0 && b.x[i] < cfg.width + 1e-9 || b.fixed[i]);
        assert!(b.y[i] > 0.0);
    }
    // 1000 grains of mean area pi d^2/4 at a packing fraction near 0.8 over 40 d: H ~ 20 d.
    let h = dep.info.height / d;
    assert!((15.0..30.0).contains(&h), "H = {h} d");
    assert_eq!(dep.info.height, measure_height(b, cfg.width, d));

    // The collapse at B = 0 moves grains to the right of the box.
    let mut c = CollapseRun::new(dep.world, cfg.clone(), dep.info.clone(), 0.0, 0.2).unwrap();
    c.run(|_, _, _| Ok(())).unwrap();
    let b = c.world.bodies();
    let beyond = (0..b.len())
        .filter(|&i| !b.fixed[i] && b.x[i] > cfg.width)
        .count();
    assert!(
        beyond > 20,
        "cohesionless step must spread: {beyond} grains beyond R"
    );
}

#[test]
fn the_floor_and_walls_carry_the_weight_of_the_grains_at_rest() {
    // Vertical momentum balance over one step after the deposit: the forces
    // of the floor, its glued grains and the walls on the moving grains are
    // their weight plus their change of momentum over h (to rounding: the
    // velocities follow the impulses exactly, converged or not); at rest
    // that change is a small part of the weight (0.1-0.4 % here). (The
    // floor's normal forces alone were within 2 % of the weight for some
    // seeds and 3.7 % off for others: the walls' friction and the glued
    // grains' oblique contacts carry the rest.)
    let cfg = StepConfig {
        grains: 300,
        width: 0.1,
        ..StepConfig::paper()
    };
    for seed in [4, 5] {
        let mut dep = DepositRun::new(&cfg, seed).unwrap();
        dep.run(|_, _, _| Ok(())).unwrap();
        let w = &mut dep.world;
        let moving: Vec<usize> = (0..w.bodies().len())
            .filter(|&i| !w.bodies().fixed[i])
            .collect();
        let momentum = |w: &cdsolver::World| -> f64 {
            let b = w.bodies();
            moving.iter().map(|&i| b.mass[i] * b.vy[i]).sum()
        };
        let weight: f64 = moving.iter().map(|&i| w.bodies().mass[i] * 9.81).sum();
        let before = momentum(w);
        w.step().unwrap();
        let inertia = (momentum(w) - before) / w.params().dt;
        let b = w.bodies();
        let mut carried = 0.0;
        for c in w.contact_forces() {
            // The force on body i is n fn + t ft, t = (-ny, nx); body j gets
            // the opposite. Only contacts with something fixed count: the
            // others cancel in the sum.
            let fy = c.ny * c.normal_force + c.nx * c.tangent_force;
            let j_fixed = c.wall || b.fixed[c.j];
            match (b.fixed[c.i], j_fixed) {
                (false, true) => carried += fy,
                (true, false) => carried -= fy,
                _ => {}
            }
        }
        assert!(
            (carried - weight - inertia).abs() < 1e-9 * weight,
            "seed {seed}: carried {carried}, weight {weight}, inertia {inertia}"
        );
        assert!(
            inertia.abs() < 0.02 * weight,
            "seed {seed}: not at rest, inertia {inertia} against weight {weight}"
        );
    }
}

#[test]
fn bad_step_configs_name_the_field() {
    let e = StepConfig::from_toml("grains = 10\ndiameter_min = 0.007\n").unwrap_err();
    assert!(e.to_string().contains("diameter_min"), "{e}");
    let e = StepConfig::from_toml("grain = 10\n").unwrap_err();
    assert!(e.to_string().contains("grain"), "{e}");
    let e = StepConfig::from_toml("[solver]\ndt = -1.0\n").unwrap_err();
    assert!(e.to_string().contains("solver.dt"), "{e}");
    let e = StepConfig::from_json(r#"{"width": -2}"#).unwrap_err();
    assert!(e.to_string().contains("width"), "{e}");
    assert!(StepConfig::from_toml("grains = 100\n").is_ok());
}

#[test]
fn toml_config_type_errors_name_the_field_in_one_line() {
    let e = StepConfig::from_toml("grains = \"many\"\n").unwrap_err();
    assert_eq!(
        e.to_string(),
        "config: `grains`: invalid type: string \"many\", expected usize"
    );
    let e = StepConfig::from_toml("[solver]\ndt = \"x\"\n").unwrap_err();
    assert!(
        e.to_string()
            .starts_with("config: `solver.dt`: invalid type"),
        "{e}"
    );
    assert!(!e.to_string().contains('\n'), "{e}");
    // A parse error keeps the crate's caret under the place.
    let e = StepConfig::from_toml("grains = [\n").unwrap_err();
    assert!(
        e.to_string().contains("line 1, column 11") && e.to_string().contains('^'),
        "{e}"
    );
}

#[test]
fn json_config_type_errors_name_the_field() {
    let e = StepConfig::from_json(r#"{"grains": -1}"#).unwrap_err();
    assert!(e.to_string().contains("grains"), "{e}");
    let e = StepConfig::from_json(r#"{"solver": {"dt": "x"}}"#).unwrap_err();
    assert!(e.to_string().contains("solver.dt"), "{e}");
}

#[test]
fn a_solver_field_at_the_step_level_says_where_it_belongs() {
    let toml = StepConfig::from_toml("grains = 10\nfriction = 0.3\n").unwrap_err();
    let json = StepConfig::from_json(r#"{"friction": 0.3}"#).unwrap_err();
    for e in [toml, json] {
        let text = e.to_string();
        assert!(text.contains("unknown field `friction`"), "{text}");
        assert!(
            text.contains("`friction` is a solver parameter")
                && text.contains("[step.solver] in a sweep file"),
            "{text}"
        );
    }
    // A field that is nowhere gets no hint.
    let e = StepConfig::from_json(r#"{"frcition": 0.3}"#).unwrap_err();
    assert!(!e.to_string().contains("solver parameter"), "{e}");
}
