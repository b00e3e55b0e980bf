//! Determinism (same config and seed, same bits) and exact checkpoints
//! (N steps straight equal k steps, save, load, N - k steps).

use cdsolver::checkpoint::{self, Checkpoint};
use cdsolver::scenario::{CollapseRun, DepositRun, StepConfig};
use cdsolver::{CdError, Parameters, SweepOrder, World};

fn small_config() -> StepConfig {
    StepConfig {
        grains: 200,
        width: 0.08,
        ..StepConfig::paper()
    }
}

fn fingerprint(w: &World) -> Vec<u64> {
    let b = w.bodies();
    let mut out: Vec<u64> = Vec::new();
    for v in [&b.x, &b.y, &b.theta, &b.vx, &b.vy, &b.omega] {
        out.extend(v.iter().map(|x| x.to_bits()));
    }
    out.extend(w.contacts().normal_impulse.iter().map(|x| x.to_bits()));
    out
}

#[test]
fn same_seed_gives_the_same_deposit_bit_for_bit() {
    let cfg = small_config();
    let run = |seed| {
        let mut d = DepositRun::new(&cfg, seed).unwrap();
        d.run(|_, _, _| Ok(())).unwrap();
        (fingerprint(&d.world), d.info.height)
    };
    let (a, ha) = run(5);
    let (b, hb) = run(5);
    assert_eq!(a, b);
    assert_eq!(ha.to_bits(), hb.to_bits());
    let (c, _) = run(6);
    assert_ne!(a, c, "another seed gives another deposit");
}

#[test]
fn checkpoint_round_trip_continues_bit_for_bit() {
    // The accelerations' scratch lives within one solve: a mixed run and
    // one with the energy step (the default) resume exactly too.
    for (order, anderson_depth, energy_interval) in [
        (SweepOrder::Interleaved, 0, 0),
        (SweepOrder::Random, 0, 0),
        (SweepOrder::Interleaved, 2, 0),
        (SweepOrder::Interleaved, 0, 5),
    ] {
        let mut cfg = small_config();
        cfg.solver.sweep_order = order;
        cfg.solver.anderson_depth = anderson_depth;
        cfg.solver.energy_interval = energy_interval;
        let mut dep = DepositRun::new(&cfg, 2).unwrap();
        for _ in 0..150 {
            dep.step().unwrap();
        }
        // Cohesion on, so bonds and the warm-start store matter.
        let world = dep.world;
        let mut straight =
            CollapseRun::new(world, cfg.clone(), dep.info.clone(), 20.0, 1.0).unwrap();
        let dir = std::env::temp_dir().join(format!(
            "cdsolver-ckpt-{}-{order:?}-{anderson_depth}",
            std::process::id()
        ));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("checkpoint.bin");
        for _ in 0..60 {
            straight.step().unwrap();
        }
        checkpoint::save(
            &path,
            &Checkpoint {
                world: straight.world.state().clone(),
                scenario: "{}".into(),
            },
        )
        .unwrap();
        let loaded = checkpoint::load(&path).unwrap();
        assert_eq!(&loaded.world, straight.world.state());
        let mut resumed = World::from_state(loaded.world);
        for _ in 0..60 {
            straight.step().unwrap();
            resumed.step().unwrap();
        }
        assert_eq!(
            fingerprint(&straight.world),
            fingerprint(&resumed),
            "{order:?}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}

/// A version 2 checkpoint (before the Anderson parameters) is read as the
/// plain NLGS it ran, and goes on bit for bit as the run it came from.
#[test]
fn version_2_checkpoints_are_read_and_resume_bit_for_bit() {
    let mut cfg = small_config();
    // Version 2 had the plain NLGS only.
    (cfg.solver.anderson_depth, cfg.solver.energy_interval) = (0, 0);
    let mut dep = DepositRun::new(&cfg, 3).unwrap();
    for _ in 0..120 {
        dep.step().unwrap();
    }
    let current = Checkpoint {
        world: dep.world.state().clone(),
        scenario: "{\"kind\": \"deposit\"}".into(),
    };
    let old = checkpoint::v2::downgrade(&current).expect("plain NLGS fits version 2");
    let bytes = checkpoint::v2::encode(&old);
    assert_eq!(u32::from_le_bytes(bytes[8..12].try_into().unwrap()), 2);
    let read = checkpoint::decode(&bytes, std::path::Path::new("v2.bin")).unwrap();
    // Version 2 had no clock origin: the clock counts from the checkpoint.
    let mut expected = current.clone();
    expected.world.clock_origin = current.world.time;
    expected.world.clock_origin_step = current.world.step_index;
    assert_eq!(read, expected);
    assert_eq!(read.world.params.anderson_depth, 0);
    let (mut a, mut b) = (World::from_state(read.world), dep.world);
    for _ in 0..30 {
        a.step().unwrap();
        b.step().unwrap();
    }
    assert_eq!(fingerprint(&a), fingerprint(&b));
    // A mixed run has no version 2 form.
    let mut mixed = current.clone();
    mixed.world.params.anderson_depth = 2;
    assert!(checkpoint::v2::downgrade(&mixed).is_none());
}

/// A version 4 checkpoint (before the energy step's parameter) is read with
/// the energy step off, as version 4 ran, and goes on bit for bit; one with
/// the energy step on has no version 4 form.
#[test]
fn version_4_checkpoints_are_read_and_resume_bit_for_bit() {
    let mut cfg = small_config();
    (cfg.solver.anderson_depth, cfg.solver.energy_interval) = (2, 0);
    let mut dep = DepositRun::new(&cfg, 4).unwrap();
    for _ in 0..120 {
        dep.step().unwrap();
    }
    let mut current = Checkpoint {
        world: dep.world.state().clone(),
        scenario: "{\"kind\": \"deposit\"}".into(),
    };
    let bytes = checkpoint::v4::encode(&checkpoint::v4::downgrade(&current).unwrap());
    assert_eq!(u32::from_le_bytes(bytes[8..12].try_into().unwrap()), 4);
    let read = checkpoint::decode(&bytes, std::path::Path::new("v4.bin")).unwrap();
    assert_eq!(read, current);
    let (mut a, mut b) = (World::from_state(read.world), dep.world);
    for _ in 0..30 {
        a.step().unwrap();
        b.step().unwrap();
    }
    assert_eq!(fingerprint(&a), fingerprint(&b));
    (
        current.world.params.energy_interval,
        current.world.params.anderson_depth,
    ) = (5, 0);
    assert!(checkpoint::v4::downgrade(&current).is_none());
    assert!(checkpoint::v3::downgrade(&current).is_none());
    assert!(checkpoint::v2::downgrade(&current).is_none());
}

/// A version 3 checkpoint (before the clock origin) is read with the clock
/// counted from its time and step, and goes on bit for bit in its bodies
/// and contacts; its times stay within a few ulps of a run that never
/// stopped.
#[test]
fn version_3_checkpoints_are_read_and_resume_bit_for_bit() {
    let mut cfg = small_config();
    // Version 3 had Anderson mixing, not the energy step.
    (cfg.solver.anderson_depth, cfg.solver.energy_interval) = (2, 0);
    let mut dep = DepositRun::new(&cfg, 4).unwrap();
    for _ in 0..120 {
        dep.step().unwrap();
    }
    let current = Checkpoint {
        world: dep.world.state().clone(),
        scenario: "{\"kind\": \"deposit\"}".into(),
    };
    let bytes = checkpoint::v3::encode(&checkpoint::v3::downgrade(&current).unwrap());
    assert_eq!(u32::from_le_bytes(bytes[8..12].try_into().unwrap()), 3);
    let read = checkpoint::decode(&bytes, std::path::Path::new("v3.bin")).unwrap();
    assert_eq!(read.world.clock_origin, current.world.time);
    assert_eq!(read.world.clock_origin_step, 120);
    assert_eq!(read.world.bodies, current.world.bodies);
    assert_eq!(read.world.params, current.world.params);
    let (mut a, mut b) = (World::from_state(read.world), dep.world);
    for _ in 0..30 {
        a.step().unwrap();
        b.step().unwrap();
    }
    assert_eq!(fingerprint(&a), fingerprint(&b));
    assert!((a.time() - b.time()).abs() <= 4.0 * f64::EPSILON * b.time());
}

/// The clock counts steps: times read as their decimals (a frame every 10
/// steps of 1e-4 s at 0.002, not 0.0020000000000000005), with no drift
/// after many steps, from any origin and across a change of dt.
#[test]
fn the_clock_counts_whole_steps_without_drift() {
    use cdsolver::world::clock_time;
    for (k, dt, t) in [
        (20, 1e-4, 0.002),
        (30, 1e-4, 0.003),
        (9900, 1e-4, 0.99),
        (5, 2e-4, 0.001),
        (123_456, 2.5e-5, 3.0864),
    ] {
        assert_eq!(clock_time(0.0, k, dt), t, "{k} steps of {dt}");
    }
    // A dt that is no whole fraction of a second: k * dt, one rounding.
    assert_eq!(clock_time(0.0, 7, 3e-4 / 7.0), 7.0 * (3e-4 / 7.0));
    assert_eq!(clock_time(0.5, 10, 1e-4), 0.501);
    let mut params = Parameters {
        dt: 1e-4,
        ..Parameters::default()
    };
    let mut w = World::new(params.clone()).unwrap();
    w.add_disk(0.0, 1.0, 0.01, false).unwrap();
    let mut summed = 0.0;
    for _ in 0..9900 {
        summed += 1e-4;
        w.step().unwrap();
    }
    assert_ne!(
        summed, 0.99,
        "a sum of dt drifts: the case the clock is for"
    );
    assert_eq!(w.time(), 0.99);
    w.set_time(0.0).unwrap();
    for _ in 0..30 {
        w.step().unwrap();
    }
    assert_eq!(w.time(), 0.003);
    params.dt = 2e-4;
    w.set_params(params).unwrap();
    for _ in 0..5 {
        w.step().unwrap();
    }
    assert_eq!(w.time(), 0.004);
}

#[test]
fn truncated_or_corrupted_checkpoints_are_refused() {
    let cfg = small_config();
    let dep = DepositRun::new(&cfg, 1).unwrap();
    let bytes = checkpoint::encode(&Checkpoint {
        world: dep.world.state().clone(),
        scenario: String::new(),
    })
    .unwrap();
    let p = std::path::Path::new("ck.bin");
    let e = checkpoint::decode(&bytes[..bytes.len() - 10], p).unwrap_err();
    assert!(
        matches!(e, CdError::Checkpoint { .. }) && e.to_string().contains("truncated"),
        "{e}"
    );
    let mut bad = bytes.clone();
    let k = bad.len() / 2;
    bad[k] ^= 0xff;
    let e = checkpoint::decode(&bad, p).unwrap_err();
    assert!(e.to_string().contains("checksum"), "{e}");
    let e = checkpoint::decode(b"hello world, not a checkpoint at all", p).unwrap_err();
    assert!(e.to_string().contains("magic"), "{e}");
    assert!(checkpoint::decode(&bytes, p).is_ok());
}

#[test]
fn checkpoints_of_inconsistent_states_are_refused_by_the_kernel() {
    // A well-formed file (magic, version, CRC) whose state would index out
    // of bounds: refused by `decode` itself, so runs, the binary and the
    // Python Scene all get the same error.
    let cfg = small_config();
    let mut dep = DepositRun::new(&cfg, 1).unwrap();
    for _ in 0..20 {
        dep.world.step().unwrap();
    }
    let good = dep.world.state().clone();
    assert!(good.inconsistency().is_none());
    assert!(good.contacts.len() > 2);
    let p = std::path::Path::new("ck.bin");
    let forge = |edit: &dyn Fn(&mut cdsolver::WorldState)| {
        let mut s = good.clone();
        edit(&mut s);
        let bytes = checkpoint::encode(&Checkpoint {
            world: s,
            scenario: String::new(),
        })
        .unwrap();
        checkpoint::decode(&bytes, p).unwrap_err().to_string()
    };
    let e = forge(&|s| {
        s.bodies.vx.pop();
    });
    assert!(e.contains("inconsistent state: body arrays"), "{e}");
    let e = forge(&|s| {
        s.contacts.gap.pop();
    });
    assert!(e.contains("contact arrays"), "{e}");
    let e = forge(&|s| s.contacts.key.swap(0, 1));
    assert!(e.contains("names no valid pair"), "{e}");
    let e = forge(&|s| s.params.dt = -1.0);
    assert!(e.contains("dt"), "{e}");
    let e = forge(&|s| s.clock_origin_step = s.step_index + 1);
    assert!(e.contains("clock origin"), "{e}");
    let e = forge(&|s| s.clock_origin = f64::NAN);
    assert!(e.contains("clock origin NaN"), "{e}");
}

/// A checkpoint that cannot be written names the file asked for (not its
/// temp file), and a refused overwrite leaves the old one and no temp file.
#[test]
fn a_checkpoint_that_cannot_be_written_names_its_path_and_leaves_no_temp() {
    let dir = std::env::temp_dir().join(format!("cdsolver-ckpt-err-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let ckpt = Checkpoint {
        world: World::new(Parameters::default()).unwrap().state().clone(),
        scenario: "{}".into(),
    };
    let missing = dir.join("no-such-dir").join("checkpoint.bin");
    let err = checkpoint::save(&missing, &ckpt).unwrap_err().to_string();
    assert!(err.contains(&missing.display().to_string()), "{err}");
    assert!(!err.contains(".tmp-"), "{err}");
    // A directory where the checkpoint should go: refused, nothing left over.
    let taken = dir.join("taken.bin");
    std::fs::create_dir_all(&taken).unwrap();
    assert!(checkpoint::save(&taken, &ckpt).is_err());
    let names: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().all(|n| !n.contains(".tmp-")), "{names:?}");
    std::fs::remove_dir_all(&dir).ok();
}
