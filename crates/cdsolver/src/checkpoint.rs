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
pub const CHECKPOINT_VERSION: u32 = 2;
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
    let mut out = Vec::with_capacity(HEADER + payload.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&CHECKPOINT_VERSION.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
    out.extend_from_slice(&payload);
    Ok(out)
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
    if version != CHECKPOINT_VERSION {
        return Err(err(
            path,
            format!("format version {version}, this build reads version {CHECKPOINT_VERSION}"),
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
    let (ckpt, used): (Checkpoint, usize) =
        bincode::serde::decode_from_slice(payload, bincode::config::standard())
            .map_err(|e| err(path, format!("undecodable payload: {e}")))?;
    if used != len {
        return Err(err(path, "trailing bytes after the payload"));
    }
    if let Some(reason) = ckpt.world.inconsistency() {
        return Err(err(path, format!("inconsistent state: {reason}")));
    }
    Ok(ckpt)
}

/// Writes `bytes` to `path` atomically: a temporary file in the same
/// directory, synced, then renamed over the target.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .ok_or_else(|| CdError::io(path, "not a file path"))?;
    let tmp = dir.join(format!(
        ".{}.tmp-{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    {
        let mut f = std::fs::File::create(&tmp).map_err(|e| CdError::io(&tmp, e))?;
        f.write_all(bytes).map_err(|e| CdError::io(&tmp, e))?;
        f.sync_all().map_err(|e| CdError::io(&tmp, e))?;
    }
    std::fs::rename(&tmp, path).map_err(|e| CdError::io(path, e))?;
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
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
