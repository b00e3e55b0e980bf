//! The low-level Scene API: one [`cdsolver::World`] seen from Python.
//!
//! A scene is built disk by disk and wall by wall, stepped, and read back
//! as numpy arrays (one bulk copy per array, no per-grain Python objects).
//! `granstep.scene.Scene` subclasses this class and adds `contacts()` as a
//! polars DataFrame built from [`Scene::contacts_arrays`].
//!
//! `step(n)` releases the GIL while the kernel works and takes it back
//! about every [`SIGNAL_INTERVAL`] of wall time to let Python handle
//! signals, so Ctrl-C interrupts a long run between two steps. While a step
//! runs without the GIL the scene is mutably borrowed: another Python
//! thread touching it gets pyo3's "already borrowed" error, never a race.
//!
//! Every argument goes through the helpers of [`crate::errors`], so a wrong
//! type is a `TypeError` and a wrong value a `ValueError`, each naming the
//! argument; nothing the user passes can make the kernel panic.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::time::{Duration, Instant};

use cdsolver::checkpoint::{self, Checkpoint};
use cdsolver::{
    BroadPhaseKind, CdError, CohesionModel, FrictionCone, Parameters, StepReport, SweepOrder, World,
};
use numpy::ndarray::Array2;
use numpy::{PyArray1, PyArray2};
use pyo3::exceptions::{PyRuntimeError, PyTypeError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple, PyType};

use crate::errors::{self, choice, flag, index, integer, real, real_pair, OrRaise};

/// Wall time between two signal checks during `step(n)`.
pub const SIGNAL_INTERVAL: Duration = Duration::from_millis(200);

/// Constructor arguments that may be given by position, in order.
const POSITIONAL: [&str; 9] = [
    "dt",
    "gravity",
    "friction",
    "restitution",
    "bond",
    "density",
    "theta",
    "tolerance",
    "max_iterations",
];

/// Keyword-only constructor arguments.
const KEYWORD_ONLY: [&str; 17] = [
    "cohesion",
    "cone",
    "keep_distance",
    "cohesion_range",
    "alert_distance",
    "verlet_margin",
    "check_interval",
    "sweep_order",
    "relaxation",
    "warm_start",
    "anderson_depth",
    "anderson_interval",
    "energy_interval",
    "broad_phase",
    "max_initial_overlap",
    "seed",
    "threads",
];

const COHESION: [&str; 3] = ["bond", "range", "irreversible"];
const CONE: [&str; 2] = ["shifted", "unshifted"];
const SWEEP: [&str; 5] = [
    "natural",
    "interleaved",
    "random",
    "forward_backward",
    "banded",
];
const SWEEP_ORDERS: [SweepOrder; 5] = [
    SweepOrder::Natural,
    SweepOrder::Interleaved,
    SweepOrder::Random,
    SweepOrder::ForwardBackward,
    SweepOrder::Banded,
];
const BROAD: [&str; 2] = ["bvh", "grid"];

/// The Scene's defaults: the kernel's, with the tighter solver settings of
/// the API (tolerance 1e-4, at most 1000 iterations).
fn scene_defaults() -> Parameters {
    Parameters {
        tolerance: 1e-4,
        max_iterations: 1000,
        ..Parameters::default()
    }
}

/// Sets the parameter named `name` (a constructor keyword) from `value`.
fn set_parameter(p: &mut Parameters, name: &str, value: &Bound<'_, PyAny>) -> PyResult<()> {
    let count = |lo: i128| integer(value, name, lo, u32::MAX as i128).map(|v| v as u32);
    match name {
        "dt" => p.dt = real(value, name)?,
        "gravity" => p.gravity = real_pair(value, name)?,
        "friction" => p.friction = real(value, name)?,
        "restitution" => p.restitution = real(value, name)?,
        "bond" => p.bond_number = real(value, name)?,
        "density" => p.density = real(value, name)?,
        "theta" => p.theta = real(value, name)?,
        "tolerance" => p.tolerance = real(value, name)?,
        "max_iterations" => p.max_iterations = count(1)?,
        "cohesion" => {
            p.cohesion = [
                CohesionModel::Bond,
                CohesionModel::Range,
                CohesionModel::Irreversible,
            ][choice(value, name, &COHESION)?]
        }
        "cone" => {
            p.cone = [FrictionCone::Shifted, FrictionCone::Unshifted][choice(value, name, &CONE)?]
        }
        "keep_distance" => p.keep_distance = real(value, name)?,
        "cohesion_range" => p.cohesion_range = real(value, name)?,
        "alert_distance" => p.alert_distance = real(value, name)?,
        "verlet_margin" => p.verlet_margin = real(value, name)?,
        "check_interval" => p.check_interval = count(1)?,
        "sweep_order" => p.sweep_order = SWEEP_ORDERS[choice(value, name, &SWEEP)?],
        "relaxation" => p.relaxation = real(value, name)?,
        "warm_start" => p.warm_start = flag(value, name)?,
        "anderson_depth" => {
            let most = cdsolver::anderson::MAX_DEPTH as i128;
            p.anderson_depth = integer(value, name, 0, most)? as u32
        }
        "anderson_interval" => p.anderson_interval = count(1)?,
        "energy_interval" => p.energy_interval = count(0)?,
        "broad_phase" => {
            p.broad_phase =
                [BroadPhaseKind::Bvh, BroadPhaseKind::Grid][choice(value, name, &BROAD)?]
        }
        "max_initial_overlap" => p.max_initial_overlap = real(value, name)?,
        "seed" => p.seed = integer(value, name, 0, u64::MAX as i128)? as u64,
        "threads" => p.threads = integer(value, name, 1, 1024)? as u32,
        _ => {
            return Err(PyTypeError::new_err(format!(
                "Scene() got an unexpected keyword argument '{name}'"
            )))
        }
    }
    Ok(())
}

/// Applies keyword arguments to `p`, refusing unknown and repeated names.
fn apply_keywords(
    p: &mut Parameters,
    kwargs: Option<&Bound<'_, PyDict>>,
    seen: &mut Vec<String>,
) -> PyResult<()> {
    let Some(kwargs) = kwargs else {
        return Ok(());
    };
    for (key, value) in kwargs.iter() {
        let name: String = key
            .extract()
            .map_err(|_| PyTypeError::new_err("keywords must be strings"))?;
        if !POSITIONAL.contains(&name.as_str()) && !KEYWORD_ONLY.contains(&name.as_str()) {
            return Err(PyTypeError::new_err(format!(
                "Scene() got an unexpected keyword argument '{name}'"
            )));
        }
        if seen.contains(&name) {
            return Err(PyTypeError::new_err(format!(
                "Scene() got multiple values for argument '{name}'"
            )));
        }
        set_parameter(p, &name, &value)?;
        seen.push(name);
    }
    Ok(())
}

fn enum_name<T: PartialEq>(value: T, all: &[T], names: &[&'static str]) -> &'static str {
    all.iter()
        .position(|v| *v == value)
        .map_or("?", |k| names[k])
}

/// The parameters as a dict keyed by the constructor's keywords, so that
/// `Scene(**scene.params)` rebuilds the same parameters.
fn parameters_dict<'py>(py: Python<'py>, p: &Parameters) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("dt", p.dt)?;
    d.set_item("gravity", (p.gravity[0], p.gravity[1]))?;
    d.set_item("friction", p.friction)?;
    d.set_item("restitution", p.restitution)?;
    d.set_item("bond", p.bond_number)?;
    d.set_item("density", p.density)?;
    d.set_item("theta", p.theta)?;
    d.set_item("tolerance", p.tolerance)?;
    d.set_item("max_iterations", p.max_iterations)?;
    d.set_item(
        "cohesion",
        enum_name(
            p.cohesion,
            &[
                CohesionModel::Bond,
                CohesionModel::Range,
                CohesionModel::Irreversible,
            ],
            &COHESION,
        ),
    )?;
    d.set_item(
        "cone",
        enum_name(
            p.cone,
            &[FrictionCone::Shifted, FrictionCone::Unshifted],
            &CONE,
        ),
    )?;
    d.set_item("keep_distance", p.keep_distance)?;
    d.set_item("cohesion_range", p.cohesion_range)?;
    d.set_item("alert_distance", p.alert_distance)?;
    d.set_item("verlet_margin", p.verlet_margin)?;
    d.set_item("check_interval", p.check_interval)?;
    d.set_item(
        "sweep_order",
        enum_name(p.sweep_order, &SWEEP_ORDERS, &SWEEP),
    )?;
    d.set_item("relaxation", p.relaxation)?;
    d.set_item("warm_start", p.warm_start)?;
    d.set_item("anderson_depth", p.anderson_depth)?;
    d.set_item("anderson_interval", p.anderson_interval)?;
    d.set_item("energy_interval", p.energy_interval)?;
    d.set_item(
        "broad_phase",
        enum_name(
            p.broad_phase,
            &[BroadPhaseKind::Bvh, BroadPhaseKind::Grid],
            &BROAD,
        ),
    )?;
    d.set_item("max_initial_overlap", p.max_initial_overlap)?;
    d.set_item("seed", p.seed)?;
    d.set_item("threads", p.threads)?;
    Ok(d)
}

fn report_dict<'py>(py: Python<'py>, r: &StepReport) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("step", r.step)?;
    d.set_item("time", r.time)?;
    d.set_item("contacts", r.contacts)?;
    d.set_item("iterations", r.iterations)?;
    d.set_item("residual", r.residual)?;
    d.set_item("converged", r.converged)?;
    d.set_item("max_overlap", r.max_overlap)?;
    d.set_item("max_overlap_d", r.max_overlap_d)?;
    d.set_item("kinetic_energy", r.kinetic_energy)?;
    d.set_item("cohesive", r.cohesive)?;
    d.set_item("bonds_broken", r.bonds_broken)?;
    d.set_item("detect_seconds", r.detect_seconds)?;
    d.set_item("solve_seconds", r.solve_seconds)?;
    d.set_item("stages_on_one_thread", r.stages_on_one_thread)?;
    d.set_item("sweeps_on_one_thread", r.sweeps_on_one_thread)?;
    Ok(d)
}

/// Why a batch of steps stopped early.
enum StepFailure {
    Kernel(CdError),
    Panic(String),
}

/// Steps `world` up to `n` times without the GIL, stopping after `budget`
/// of wall time or at the first failure. Returns the steps done, the last
/// report and the failure, if any.
fn step_batch(
    world: &mut World,
    n: u64,
    budget: Duration,
) -> (u64, Option<StepReport>, Option<StepFailure>) {
    let start = Instant::now();
    let (mut done, mut last) = (0u64, None);
    while done < n {
        match catch_unwind(AssertUnwindSafe(|| world.step())) {
            Ok(Ok(report)) => {
                last = Some(report);
                done += 1;
            }
            Ok(Err(e)) => return (done, last, Some(StepFailure::Kernel(e))),
            Err(payload) => {
                let msg = payload
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| payload.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "unknown panic".into());
                return (done, last, Some(StepFailure::Panic(msg)));
            }
        }
        if start.elapsed() >= budget {
            break;
        }
    }
    (done, last, None)
}

/// A 2D world of rigid disks and half-plane walls in contact dynamics
/// (Moreau-Jean theta scheme, NLGS, Coulomb friction, Bond-number cohesion).
#[pyclass(name = "Scene", module = "granstep._core", subclass)]
pub struct Scene {
    world: World,
    last: Option<StepReport>,
}

impl Scene {
    fn xy_array<'py>(py: Python<'py>, a: &[f64], b: &[f64]) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let mut v = Vec::with_capacity(2 * a.len());
        for (x, y) in a.iter().zip(b) {
            v.push(*x);
            v.push(*y);
        }
        let arr = Array2::from_shape_vec((a.len(), 2), v)
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        Ok(PyArray2::from_owned_array(py, arr))
    }
}

#[pymethods]
impl Scene {
    /// Scene(dt=2e-4, gravity=(0.0, -9.81), friction=0.2, restitution=0.0, bond=0.0,
    /// density=0.1, theta=0.5, tolerance=1e-4, max_iterations=1000, *, cohesion="bond",
    /// cone="shifted", keep_distance=1e-6, cohesion_range=0.0, alert_distance=2.5e-4,
    /// verlet_margin=5e-4, check_interval=10, sweep_order="interleaved", relaxation=1.0,
    /// warm_start=True, anderson_depth=0, anderson_interval=4, energy_interval=5,
    /// broad_phase="bvh", max_initial_overlap=1e-6, seed=0)
    ///
    /// An empty scene. Units are SI (metres, seconds, kg per m^2 for the
    /// areal density); `bond` is the Bond number B, F_c = B m_ij |g|.
    /// Naming `anderson_depth` without `energy_interval` chooses Anderson
    /// mixing (the plain NLGS at 0) and turns the default energy step off.
    #[new]
    #[pyo3(
        signature = (*args, **kwargs),
        text_signature = "(dt=0.0002, gravity=(0.0, -9.81), friction=0.2, restitution=0.0, \
                          bond=0.0, density=0.1, theta=0.5, tolerance=0.0001, \
                          max_iterations=1000, *, cohesion='bond', cone='shifted', \
                          keep_distance=1e-06, cohesion_range=0.0, alert_distance=0.00025, \
                          verlet_margin=0.0005, check_interval=10, sweep_order='interleaved', \
                          relaxation=1.0, warm_start=True, anderson_depth=0, \
                          anderson_interval=4, energy_interval=5, broad_phase='bvh', \
                          max_initial_overlap=1e-06, seed=0)"
    )]
    fn new(args: &Bound<'_, PyTuple>, kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        if args.len() > POSITIONAL.len() {
            return Err(PyTypeError::new_err(format!(
                "Scene() takes at most {} positional arguments ({} given)",
                POSITIONAL.len(),
                args.len()
            )));
        }
        let mut p = scene_defaults();
        let mut seen = Vec::new();
        for (name, value) in POSITIONAL.iter().zip(args.iter()) {
            set_parameter(&mut p, name, &value)?;
            seen.push(name.to_string());
        }
        apply_keywords(&mut p, kwargs, &mut seen)?;
        p.choose_acceleration(|k| seen.iter().any(|n| n == k));
        Ok(Scene {
            world: World::new(p).or_raise()?,
            last: None,
        })
    }

    /// Changes parameters for the next steps (same keywords as the
    /// constructor; validated as a whole). `density` applies to disks added later.
    #[pyo3(signature = (**kwargs))]
    fn set_params(&mut self, kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<()> {
        let mut p = self.world.params().clone();
        let mut seen = Vec::new();
        apply_keywords(&mut p, kwargs, &mut seen)?;
        p.choose_acceleration(|k| seen.iter().any(|n| n == k));
        self.world.set_params(p).or_raise()
    }

    /// Adds a disk of the scene's density at rest at (x, y); returns its index.
    /// A fixed ("glued") disk never moves.
    #[pyo3(signature = (x, y, radius, fixed = None))]
    fn add_disk(
        &mut self,
        x: &Bound<'_, PyAny>,
        y: &Bound<'_, PyAny>,
        radius: &Bound<'_, PyAny>,
        fixed: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<usize> {
        let (x, y, radius) = (real(x, "x")?, real(y, "y")?, real(radius, "radius")?);
        let fixed = fixed.map_or(Ok(false), |f| flag(f, "fixed"))?;
        self.world.add_disk(x, y, radius, fixed).or_raise()
    }

    /// Adds a half-plane wall through `point` whose `normal` points into the
    /// allowed side (normalised here); returns its index.
    #[pyo3(signature = (point, normal))]
    fn add_wall(&mut self, point: &Bound<'_, PyAny>, normal: &Bound<'_, PyAny>) -> PyResult<usize> {
        let point = real_pair(point, "point")?;
        let normal = real_pair(normal, "normal")?;
        self.world.add_wall(point, normal).or_raise()
    }

    /// Removes wall `w`; indices of the other walls do not change.
    #[pyo3(signature = (w))]
    fn remove_wall(&mut self, w: &Bound<'_, PyAny>) -> PyResult<()> {
        let w = index(w, "w")?;
        self.world.remove_wall(w).or_raise()
    }

    /// Sets the velocity (m/s) and angular velocity (rad/s, counter-clockwise) of disk `i`.
    #[pyo3(signature = (i, vx, vy, omega = None))]
    fn set_velocity(
        &mut self,
        i: &Bound<'_, PyAny>,
        vx: &Bound<'_, PyAny>,
        vy: &Bound<'_, PyAny>,
        omega: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<()> {
        let i = index(i, "i")?;
        let (vx, vy) = (real(vx, "vx")?, real(vy, "vy")?);
        let omega = omega.map_or(Ok(0.0), |o| real(o, "omega"))?;
        self.world.set_velocity(i, vx, vy, omega).or_raise()
    }

    /// Moves disk `i` to (x, y) (overlaps are checked again at the next step).
    #[pyo3(signature = (i, x, y))]
    fn set_position(
        &mut self,
        i: &Bound<'_, PyAny>,
        x: &Bound<'_, PyAny>,
        y: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        let i = index(i, "i")?;
        let (x, y) = (real(x, "x")?, real(y, "y")?);
        self.world.set_position(i, x, y).or_raise()
    }

    /// Advances the scene by `n` time steps, without the GIL. Ctrl-C stops
    /// it between two steps (KeyboardInterrupt); a failing step stops it
    /// and raises, the steps before it being kept.
    #[pyo3(signature = (n = None))]
    fn step(&mut self, py: Python<'_>, n: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
        let mut remaining = match n {
            Some(n) => integer(n, "n", 0, u64::MAX as i128)? as u64,
            None => 1,
        };
        while remaining > 0 {
            let world = &mut self.world;
            let (done, last, failure) =
                py.detach(move || step_batch(world, remaining, SIGNAL_INTERVAL));
            remaining -= done;
            if last.is_some() {
                self.last = last;
            }
            match failure {
                Some(StepFailure::Kernel(e)) => return Err(errors::kernel_error(e)),
                Some(StepFailure::Panic(msg)) => {
                    return Err(PyRuntimeError::new_err(format!(
                        "the granstep kernel panicked (a bug, please report it): {msg}"
                    )))
                }
                None => {}
            }
            py.check_signals()?;
        }
        Ok(())
    }

    /// Saves the exact state to `path` (the kernel's checkpoint format);
    /// `Scene.load(path)` continues bit for bit.
    #[pyo3(signature = (path))]
    fn save(&self, py: Python<'_>, path: &Bound<'_, PyAny>) -> PyResult<()> {
        let path = errors::path(path, "path")?;
        let ckpt = Checkpoint {
            world: self.world.state().clone(),
            scenario: String::new(),
        };
        py.detach(|| checkpoint::save(&path, &ckpt)).or_raise()
    }

    /// A scene restored from a checkpoint written by `save` (or by a run's
    /// checkpoints; their scenario state is ignored). Truncated, corrupted
    /// or inconsistent files raise ValueError, unreadable ones OSError.
    #[classmethod]
    #[pyo3(signature = (path))]
    fn load<'py>(
        cls: &Bound<'py, PyType>,
        path: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let py = cls.py();
        let path = errors::path(path, "path")?;
        let bytes = py
            .detach(|| std::fs::read(&path))
            .map_err(|e| errors::os_error(&path, &e))?;
        let ckpt = checkpoint::decode(&bytes, &path).or_raise()?;
        let obj = cls.call_method1("__new__", (cls,))?;
        {
            let mut scene: PyRefMut<'_, Scene> = obj.extract()?;
            scene.world = World::from_state(ckpt.world);
            scene.last = None;
        }
        Ok(obj)
    }

    /// An independent copy of the scene (same class), continuing exactly as the original would.
    fn copy<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyAny>> {
        let cls = slf.get_type();
        let obj = cls.call_method1("__new__", (&cls,))?;
        {
            let this = slf.borrow();
            let mut scene: PyRefMut<'_, Scene> = obj.extract()?;
            scene.world = World::from_state(this.world.state().clone());
            scene.last = this.last;
        }
        Ok(obj)
    }

    /// Last step's contacts as a dict of numpy arrays (the columns of
    /// `granstep.Scene.contacts()`): i, j (int64; j is a wall index when
    /// `wall`), wall, fn, ft (mean forces over the step, N; fn > 0 is
    /// compression), gap (m), nx, ny (normal from j to i), bonded.
    #[pyo3(name = "_contacts_arrays")]
    fn contacts_arrays<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let forces = self.world.contact_forces();
        let col_i: Vec<i64> = forces.iter().map(|c| c.i as i64).collect();
        let col_j: Vec<i64> = forces.iter().map(|c| c.j as i64).collect();
        let wall: Vec<bool> = forces.iter().map(|c| c.wall).collect();
        let f_n: Vec<f64> = forces.iter().map(|c| c.normal_force).collect();
        let f_t: Vec<f64> = forces.iter().map(|c| c.tangent_force).collect();
        let gap: Vec<f64> = forces.iter().map(|c| c.gap).collect();
        let nx: Vec<f64> = forces.iter().map(|c| c.nx).collect();
        let ny: Vec<f64> = forces.iter().map(|c| c.ny).collect();
        let bonded: Vec<bool> = forces.iter().map(|c| c.bonded).collect();
        let d = PyDict::new(py);
        d.set_item("i", PyArray1::from_vec(py, col_i))?;
        d.set_item("j", PyArray1::from_vec(py, col_j))?;
        d.set_item("wall", PyArray1::from_vec(py, wall))?;
        d.set_item("fn", PyArray1::from_vec(py, f_n))?;
        d.set_item("ft", PyArray1::from_vec(py, f_t))?;
        d.set_item("gap", PyArray1::from_vec(py, gap))?;
        d.set_item("nx", PyArray1::from_vec(py, nx))?;
        d.set_item("ny", PyArray1::from_vec(py, ny))?;
        d.set_item("bonded", PyArray1::from_vec(py, bonded))?;
        Ok(d)
    }

    /// Centres of the disks, (N, 2) float64, in metres (a copy).
    #[getter]
    fn positions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let b = self.world.bodies();
        Self::xy_array(py, &b.x, &b.y)
    }

    /// Velocities of the disks, (N, 2) float64, in m/s (a copy).
    #[getter]
    fn velocities<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let b = self.world.bodies();
        Self::xy_array(py, &b.vx, &b.vy)
    }

    /// Rotation angles, (N,) float64, in radians, counter-clockwise (a copy).
    #[getter]
    fn angles<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, &self.world.bodies().theta)
    }

    /// Angular velocities, (N,) float64, in rad/s, counter-clockwise (a copy).
    #[getter]
    fn angular_velocities<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, &self.world.bodies().omega)
    }

    /// Radii, (N,) float64, in metres (a copy).
    #[getter]
    fn radii<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, &self.world.bodies().radius)
    }

    /// Masses, (N,) float64, in kg per metre of depth (a copy).
    #[getter]
    fn masses<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, &self.world.bodies().mass)
    }

    /// Which disks are fixed, (N,) bool (a copy).
    #[getter]
    fn fixed<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<bool>> {
        PyArray1::from_slice(py, &self.world.bodies().fixed)
    }

    /// Which walls are still active, (n_walls,) bool (removed walls keep their index).
    #[getter]
    fn walls_active<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<bool>> {
        let active: Vec<bool> = self.world.walls().walls.iter().map(|w| w.active).collect();
        PyArray1::from_vec(py, active)
    }

    /// Number of walls ever added (removed ones included: indices are stable).
    #[getter]
    fn n_walls(&self) -> usize {
        self.world.walls().len()
    }

    /// Simulated time, in seconds.
    #[getter]
    fn time(&self) -> f64 {
        self.world.time()
    }

    #[setter(time)]
    fn set_time(&mut self, value: &Bound<'_, PyAny>) -> PyResult<()> {
        let t = real(value, "time")?;
        self.world.set_time(t).or_raise()
    }

    /// Steps done since the scene was created (a loaded scene keeps counting).
    #[getter]
    fn step_index(&self) -> u64 {
        self.world.step_index()
    }

    /// The Bond number B (settable: F_c = B m_ij |g| from the next step on).
    #[getter]
    fn bond(&self) -> f64 {
        self.world.params().bond_number
    }

    #[setter(bond)]
    fn set_bond(&mut self, value: &Bound<'_, PyAny>) -> PyResult<()> {
        let b = real(value, "bond")?;
        self.world.set_bond_number(b).or_raise()
    }

    /// Time step h, in seconds.
    #[getter]
    fn dt(&self) -> f64 {
        self.world.params().dt
    }

    /// Mean diameter of the moving disks, in metres.
    #[getter]
    fn mean_diameter(&self) -> f64 {
        self.world.mean_diameter()
    }

    /// All parameters, keyed by the constructor's keywords (a copy).
    #[getter]
    fn params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        parameters_dict(py, self.world.params())
    }

    /// The report of the last step (None before the first step in this
    /// session): contacts, iterations, residual, converged, max_overlap (m),
    /// max_overlap_d, kinetic_energy, cohesive, bonds_broken, detect_seconds,
    /// solve_seconds, step, time.
    #[getter]
    fn last_step<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        self.last.as_ref().map(|r| report_dict(py, r)).transpose()
    }

    fn __len__(&self) -> usize {
        self.world.bodies().len()
    }

    fn __repr__(slf: &Bound<'_, Self>) -> PyResult<String> {
        let name = slf.get_type().name()?.to_string();
        let this = slf.borrow();
        let w = &this.world;
        let active = w.walls().walls.iter().filter(|x| x.active).count();
        Ok(format!(
            "<{name}: {} disks, {active} walls, {} contacts, t = {} s after {} steps, \
             dt = {}, bond = {}>",
            w.bodies().len(),
            w.contacts().len(),
            w.time(),
            w.step_index(),
            w.params().dt,
            w.params().bond_number
        ))
    }
}

/// Adds the Scene class to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Scene>()
}
