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
fn grains_at_rest_carry_the_deposit_weight_on_the_floor() {
    // Vertical balance: the floor (wall and glued grains) carries the total weight.
    let cfg = StepConfig {
        grains: 300,
        width: 0.1,
        ..StepConfig::paper()
    };
    let mut dep = DepositRun::new(&cfg, 4).unwrap();
    dep.run(|_, _, _| Ok(())).unwrap();
    let w = &dep.world;
    let b = w.bodies();
    let weight: f64 = (0..b.len())
        .filter(|&i| !b.fixed[i])
        .map(|i| b.mass[i] * 9.81)
        .sum();
    let mut carried = 0.0;
    for c in w.contact_forces() {
        // Contacts of moving grains with the floor wall or with glued grains.
        let onto_fixed = c.wall || b.fixed[c.j] || b.fixed[c.i];
        if onto_fixed && !(c.wall && c.j != dep.info.floor_wall) {
            carried += c.normal_force * c.ny.abs() + c.tangent_force * c.nx.abs() * 0.0;
        }
    }
    assert!(
        (carried - weight).abs() < 0.02 * weight,
        "floor carries {carried}, weight {weight}"
    );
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
fn json_config_type_errors_name_the_field() {
    let e = StepConfig::from_json(r#"{"grains": -1}"#).unwrap_err();
    assert!(e.to_string().contains("grains"), "{e}");
    let e = StepConfig::from_json(r#"{"solver": {"dt": "x"}}"#).unwrap_err();
    assert!(e.to_string().contains("solver.dt"), "{e}");
}
