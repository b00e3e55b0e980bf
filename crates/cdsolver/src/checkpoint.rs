//! Checkpoints: the exact state of a world (bodies, walls, contact impulses
//! and bonds, time, parameters, random stream) plus the scenario's own
//! state, in a versioned binary file. Loading and stepping on continues
//! bit for bit as if the run had never stopped.
//!
//! Layout: the 8-byte magic `GSTPCKPT`, the format version (u32 LE), the
//! payload length (u64 LE), the CRC-32 of the payload (u32 LE), then the
//! payload (bincode 2, standard configuration, of [`Checkpoint`]). A
//! truncated or corrupted file is refused with the reason. Files are
//! written to a temporary name, synced, and renamed.

use std::io::Write;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{CdError, Result};
use crate::world::WorldState;

const MAGIC: &[u8; 8] = b"GSTPCKPT";
/// Version of the checkpoint format; bumped on any change of [`WorldState`].
/// Version 3 added the Anderson parameters, version 4 the clock's origin,
/// version 5 the energy step's parameter; version 2, 3 and 4 files are
/// still read (see [`v2`], [`v3`] and [`v4`]).
pub const CHECKPOINT_VERSION: u32 = 5;
const HEADER: usize = 8 + 4 + 8 + 4;

/// What a checkpoint file holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// The kernel's exact state.
    pub world: WorldState,
    /// The scenario's state (a JSON document; empty when none).
    pub scenario: String,
}

fn err(path: &Path, reason: impl Into<String>) -> CdError {
    CdError::Checkpoint {
        path: path.display().to_string(),
        reason: reason.into(),
    }
}

/// Encodes a checkpoint to bytes.
pub fn encode(ckpt: &Checkpoint) -> Result<Vec<u8>> {
    let payload =
        bincode::serde::encode_to_vec(ckpt, bincode::config::standard()).map_err(|e| {
            CdError::Checkpoint {
                path: "<memory>".into(),
                reason: e.to_string(),
            }
        })?;
    Ok(frame(CHECKPOINT_VERSION, &payload))
}

/// The header (magic, version, length, checksum) followed by the payload.
fn frame(version: u32, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER + payload.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&version.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(payload).to_le_bytes());
    out.extend_from_slice(payload);
    out
}

/// Decodes a checkpoint from bytes; `path` only names the source in errors.
pub fn decode(bytes: &[u8], path: &Path) -> Result<Checkpoint> {
    if bytes.len() < HEADER {
        return Err(err(
            path,
            format!(
                "truncated: {} bytes, shorter than the {HEADER}-byte header",
                bytes.len()
            ),
        ));
    }
    if &bytes[..8] != MAGIC {
        return Err(err(path, "not a granstep checkpoint (bad magic)"));
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().unwrap());
    if !(2..=CHECKPOINT_VERSION).contains(&version) {
        return Err(err(
            path,
            format!(
                "format version {version}, this build reads versions 2 to {CHECKPOINT_VERSION}"
            ),
        ));
    }
    let len = u64::from_le_bytes(bytes[12..20].try_into().unwrap()) as usize;
    let crc = u32::from_le_bytes(bytes[20..24].try_into().unwrap());
    let payload = &bytes[HEADER..];
    if payload.len() != len {
        return Err(err(
            path,
            format!(
                "truncated or padded: payload of {} bytes, header says {len}",
                payload.len()
            ),
        ));
    }
    if crc32fast::hash(payload) != crc {
        return Err(err(path, "corrupted: checksum mismatch"));
    }
    let undecodable =
        |e: bincode::error::DecodeError| err(path, format!("undecodable payload: {e}"));
    let standard = bincode::config::standard();
    let (ckpt, used): (Checkpoint, usize) = if version == 2 {
        let (old, used): (v2::Checkpoint, usize) =
            bincode::serde::decode_from_slice(payload, standard).map_err(undecodable)?;
        (old.into(), used)
    } else if version == 3 {
        let (old, used): (v3::Checkpoint, usize) =
            bincode::serde::decode_from_slice(payload, standard).map_err(undecodable)?;
        (old.into(), used)
    } else if version == 4 {
        let (old, used): (v4::Checkpoint, usize) =
            bincode::serde::decode_from_slice(payload, standard).map_err(undecodable)?;
        (old.into(), used)
    } else {
        bincode::serde::decode_from_slice(payload, standard).map_err(undecodable)?
    };
    if used != len {
        return Err(err(path, "trailing bytes after the payload"));
    }
    if let Some(reason) = ckpt.world.inconsistency() {
        return Err(err(path, format!("inconsistent state: {reason}")));
    }
    Ok(ckpt)
}

/// Writes `bytes` to `path` atomically: the run format's own writer
/// ([`crate::recording::write_atomic`]: a temp file beside it, fsynced,
/// renamed over it, the directory fsynced; on an error the temp file is
/// removed and `path` left as it was).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    Ok(crate::recording::write_atomic(path, |f| {
        f.write_all(bytes)
    })?)
}

/// Saves a checkpoint atomically.
pub fn save(path: &Path, ckpt: &Checkpoint) -> Result<()> {
    write_atomic(path, &encode(ckpt)?)
}

/// Loads a checkpoint, refusing truncated or corrupted files.
pub fn load(path: &Path) -> Result<Checkpoint> {
    let bytes = std::fs::read(path).map_err(|e| err(path, e.to_string()))?;
    decode(&bytes, path)
}

/// An old version's [`Parameters`](crate::Parameters): its fields in that version's order (the
/// order bincode wrote them in), read into the current parameters with the
/// fields it lacked set to what that version ran, and back (`of`, the
/// fields it had; the caller checks that the dropped ones were at those
/// values).
macro_rules! old_parameters {
    (
        $(#[$doc:meta])*
        $name:ident lacks { $($absent:ident: $value:expr),* $(,)? }
        $($field:ident: $ty:ty),* $(,)?
    ) => {
        $(#[$doc])*
        #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
        pub struct $name {
            $(pub $field: $ty,)*
        }

        impl From<$name> for Parameters {
            fn from(p: $name) -> Parameters {
                Parameters {
                    $($field: p.$field,)*
                    $($absent: $value,)*
                }
            }
        }

        impl $name {
            /// The fields this version had.
            pub fn of(p: &Parameters) -> $name {
                $name { $($field: p.$field,)* }
            }
        }
    };
}

/// The version 3 layout (before the clock's origin), read into the current
/// one with the clock counted from the checkpoint's time and step: the run
/// goes on bit for bit in its bodies and contacts, and its times are the
/// checkpoint's time plus whole steps (version 3 summed `dt`, so they may
/// differ from what version 3 would have printed by a few units in the last
/// place). Version 2 has the same layout with its own parameters (`P`).
pub mod v3 {
    use serde::{Deserialize, Serialize};

    use crate::bodies::BodySet;
    use crate::contacts::ContactSet;
    use crate::params::Parameters;
    use crate::walls::WallSet;
    use rand_pcg::Pcg64;

    use super::v4::ParametersV4;

    /// [`crate::world::WorldState`] as versions 2 and 3 wrote it (version
    /// 3's parameters are version 4's).
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct WorldState<P = ParametersV4> {
        pub params: P,
        pub bodies: BodySet,
        pub walls: WallSet,
        pub contacts: ContactSet,
        pub time: f64,
        pub step_index: u64,
        pub rng: Pcg64,
        pub bonds_frozen: bool,
    }

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct Checkpoint<P = ParametersV4> {
        pub world: WorldState<P>,
        pub scenario: String,
    }

    impl<P: Into<Parameters>> From<Checkpoint<P>> for super::Checkpoint {
        fn from(c: Checkpoint<P>) -> super::Checkpoint {
            let w = c.world;
            super::Checkpoint {
                world: crate::world::WorldState {
                    params: w.params.into(),
                    bodies: w.bodies,
                    walls: w.walls,
                    contacts: w.contacts,
                    time: w.time,
                    step_index: w.step_index,
                    clock_origin: w.time,
                    clock_origin_step: w.step_index,
                    rng: w.rng,
                    bonds_frozen: w.bonds_frozen,
                },
                scenario: c.scenario,
            }
        }
    }

    impl<P> Checkpoint<P> {
        /// The same checkpoint with its parameters converted.
        pub fn map_params<Q>(self, f: impl FnOnce(P) -> Q) -> Checkpoint<Q> {
            let w = self.world;
            Checkpoint {
                world: WorldState {
                    params: f(w.params),
                    bodies: w.bodies,
                    walls: w.walls,
                    contacts: w.contacts,
                    time: w.time,
                    step_index: w.step_index,
                    rng: w.rng,
                    bonds_frozen: w.bonds_frozen,
                },
                scenario: self.scenario,
            }
        }
    }

    /// The version 3 form of a current checkpoint whose parameters
    /// version 3 could hold (tests of the reader; None with the energy
    /// step on).
    pub fn downgrade(c: &super::Checkpoint) -> Option<Checkpoint> {
        let w = c.world.clone();
        Some(Checkpoint {
            world: WorldState {
                params: (w.params.energy_interval == 0).then(|| ParametersV4::of(&w.params))?,
                bodies: w.bodies,
                walls: w.walls,
                contacts: w.contacts,
                time: w.time,
                step_index: w.step_index,
                rng: w.rng,
                bonds_frozen: w.bonds_frozen,
            },
            scenario: c.scenario.clone(),
        })
    }

    /// Encodes a version 3 file (tests of the reader).
    pub fn encode(c: &Checkpoint) -> Vec<u8> {
        encode_as(3, c)
    }

    /// Encodes `c` under the header of format `version`.
    pub(super) fn encode_as<P: Serialize>(version: u32, c: &Checkpoint<P>) -> Vec<u8> {
        let payload = bincode::serde::encode_to_vec(c, bincode::config::standard()).unwrap();
        super::frame(version, &payload)
    }
}

/// The version 2 layout (before the Anderson parameters), read into the
/// current one with the plain NLGS it ran (`anderson_depth = 0`), so that a
/// run resumed from a version 2 checkpoint goes on bit for bit as it began.
pub mod v2 {
    use serde::{Deserialize, Serialize};

    use crate::params::{BroadPhaseKind, CohesionModel, FrictionCone, Parameters, SweepOrder};

    old_parameters! {
        /// [`Parameters`] as version 2 wrote them: no acceleration of the
        /// NLGS, so it reads back as the plain NLGS it ran.
        ParametersV2 lacks {
            anderson_depth: 0,
            anderson_interval: Parameters::default().anderson_interval,
            energy_interval: 0,
        }
        dt: f64,
        theta: f64,
        gravity: [f64; 2],
        friction: f64,
        restitution: f64,
        bond_number: f64,
        cohesion: CohesionModel,
        cone: FrictionCone,
        keep_distance: f64,
        cohesion_range: f64,
        alert_distance: f64,
        verlet_margin: f64,
        tolerance: f64,
        check_interval: u32,
        max_iterations: u32,
        sweep_order: SweepOrder,
        relaxation: f64,
        warm_start: bool,
        broad_phase: BroadPhaseKind,
        max_initial_overlap: f64,
        seed: u64,
        density: f64,
        threads: u32,
    }

    /// Version 3's layout with version 2's parameters.
    pub type Checkpoint = super::v3::Checkpoint<ParametersV2>;

    /// The version 2 form of a current checkpoint whose parameters version
    /// 2 could hold (for the tests of the reader; None with Anderson on).
    pub fn downgrade(c: &super::Checkpoint) -> Option<Checkpoint> {
        let v3 = super::v3::downgrade(c)?;
        (c.world.params.anderson_depth == 0)
            .then(|| v3.map_params(|_| ParametersV2::of(&c.world.params)))
    }

    /// Encodes a version 2 file (tests of the reader).
    pub fn encode(c: &Checkpoint) -> Vec<u8> {
        super::v3::encode_as(2, c)
    }
}

/// The version 4 layout (before the energy step's parameter): the current
/// state with version 4's parameters, read into the current one with the
/// energy step off (`energy_interval = 0`), as version 4 ran.
pub mod v4 {
    use serde::{Deserialize, Serialize};

    use crate::bodies::BodySet;
    use crate::contacts::ContactSet;
    use crate::params::{BroadPhaseKind, CohesionModel, FrictionCone, Parameters, SweepOrder};
    use crate::walls::WallSet;
    use rand_pcg::Pcg64;

    old_parameters! {
        /// [`Parameters`] as versions 3 and 4 wrote them: no energy step.
        ParametersV4 lacks {
            energy_interval: 0,
        }
        dt: f64,
        theta: f64,
        gravity: [f64; 2],
        friction: f64,
        restitution: f64,
        bond_number: f64,
        cohesion: CohesionModel,
        cone: FrictionCone,
        keep_distance: f64,
        cohesion_range: f64,
        alert_distance: f64,
        verlet_margin: f64,
        tolerance: f64,
        check_interval: u32,
        max_iterations: u32,
        sweep_order: SweepOrder,
        relaxation: f64,
        warm_start: bool,
        anderson_depth: u32,
        anderson_interval: u32,
        broad_phase: BroadPhaseKind,
        max_initial_overlap: f64,
        seed: u64,
        density: f64,
        threads: u32,
    }

    /// [`crate::world::WorldState`] as version 4 wrote it.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct WorldState {
        pub params: ParametersV4,
        pub bodies: BodySet,
        pub walls: WallSet,
        pub contacts: ContactSet,
        pub time: f64,
        pub step_index: u64,
        pub clock_origin: f64,
        pub clock_origin_step: u64,
        pub rng: Pcg64,
        pub bonds_frozen: bool,
    }

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct Checkpoint {
        pub world: WorldState,
        pub scenario: String,
    }

    impl From<Checkpoint> for super::Checkpoint {
        fn from(c: Checkpoint) -> super::Checkpoint {
            let w = c.world;
            super::Checkpoint {
                world: crate::world::WorldState {
                    params: w.params.into(),
                    bodies: w.bodies,
                    walls: w.walls,
                    contacts: w.contacts,
                    time: w.time,
                    step_index: w.step_index,
                    clock_origin: w.clock_origin,
                    clock_origin_step: w.clock_origin_step,
                    rng: w.rng,
                    bonds_frozen: w.bonds_frozen,
                },
                scenario: c.scenario,
            }
        }
    }

    /// The version 4 form of a current checkpoint whose parameters version
    /// 4 could hold (tests of the reader; None with the energy step on).
    pub fn downgrade(c: &super::Checkpoint) -> Option<Checkpoint> {
        let w = c.world.clone();
        Some(Checkpoint {
            world: WorldState {
                params: (w.params.energy_interval == 0).then(|| ParametersV4::of(&w.params))?,
                bodies: w.bodies,
                walls: w.walls,
                contacts: w.contacts,
                time: w.time,
                step_index: w.step_index,
                clock_origin: w.clock_origin,
                clock_origin_step: w.clock_origin_step,
                rng: w.rng,
                bonds_frozen: w.bonds_frozen,
            },
            scenario: c.scenario.clone(),
        })
    }

    /// Encodes a version 4 file (tests of the reader).
    pub fn encode(c: &Checkpoint) -> Vec<u8> {
        let payload = bincode::serde::encode_to_vec(c, bincode::config::standard()).unwrap();
        super::frame(4, &payload)
    }
}
