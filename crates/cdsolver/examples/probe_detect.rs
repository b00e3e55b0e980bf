//! Where the time of a collapse step goes outside the NLGS (for callgrind):
//! `valgrind --tool=callgrind target/release/examples/probe_detect`.
use cdsolver::checkpoint;
use cdsolver::scenario::{CollapseRun, DepositInfo, StepConfig};
use cdsolver::World;

fn main() {
    let ck = checkpoint::load(std::path::Path::new("/tmp/paper_dep.bin"))
        .expect("run the probe_nlgs example first: it caches the reference deposit");
    let info: DepositInfo = serde_json::from_str(&ck.scenario).unwrap();
    let mut state = ck.world;
    state.params.max_iterations = 20; // the solve is not what is looked at here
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
        "{:.3} ms per step outside the NLGS",
        det / steps as f64 * 1e3
    );
}
