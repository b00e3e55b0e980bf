//! Where the time of a collapse step goes outside the NLGS (for callgrind):
//! `valgrind --tool=callgrind target/release/examples/probe_detect`, or
//! `probe_detect STEPS bvh|grid [full] [THREADS]`.
use cdsolver::checkpoint;
use cdsolver::scenario::{CollapseRun, DepositInfo, StepConfig};
use cdsolver::World;

fn main() {
    let ck = checkpoint::load(std::path::Path::new("/tmp/paper_dep.bin"))
        .expect("run the probe_nlgs example first: it caches the reference deposit");
    let info: DepositInfo = serde_json::from_str(&ck.scenario).unwrap();
    let mut state = ck.world;
    // The current default margin (the cached deposit may have been made with an older one).
    state.params.verlet_margin = cdsolver::Parameters::default().verlet_margin;
    // The solve is not what is looked at here: 20 sweeps unless a third argument says "full".
    if std::env::args().nth(3).as_deref() != Some("full") {
        state.params.max_iterations = 20;
    }
    if let Some(kind) = std::env::args().nth(2) {
        state.params.broad_phase = match kind.as_str() {
            "grid" => cdsolver::BroadPhaseKind::Grid,
            _ => cdsolver::BroadPhaseKind::Bvh,
        };
    }
    // A fourth argument: the `threads` parameter (default 1).
    if let Some(t) = std::env::args().nth(4) {
        state.params.threads = t.parse().expect("threads: an integer >= 1");
    }
    let mut c = CollapseRun::new(
        World::from_state(state),
        StepConfig::paper(),
        info,
        0.0,
        1.0,
    )
    .unwrap();
    let steps: usize = std::env::args().nth(1).map_or(30, |s| s.parse().unwrap());
    let mut det = 0.0;
    for _ in 0..steps {
        let (r, _) = c.step().unwrap();
        det += r.detect_seconds;
    }
    println!(
        "{:.3} ms per step outside the NLGS, {} broad-phase rebuilds in {steps} steps ({:?})",
        det / steps as f64 * 1e3,
        c.world.broad_phase_rebuilds(),
        c.world.params().broad_phase
    );
}
