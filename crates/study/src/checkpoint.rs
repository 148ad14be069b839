//! Checkpoints of particle and tracer runs: one file format with a header
//! that says what the file is and proves it is whole. A run split over MPI
//! ranks writes one part per rank (its particles) and, once every part is
//! complete, an index in `checkpoint.bin` that names them.
//!
//! Layout (little endian): magic `DUCTMIXK` (8 bytes), format version (u32),
//! kind (u8: 1 particle run, 2 tracer run), dimension (u8), two zero bytes,
//! payload length (u64), FNV-1a-64 checksum (u64) over the 24 header bytes
//! before it and the payload, then the payload (postcard, bit-exact with
//! NaN). A changed byte anywhere changes the checksum (each FNV-1a step is
//! a bijection of the state), so a damaged or truncated file is refused
//! instead of resumed; a file of another format version is refused with
//! both versions named, since postcard is positional and an older layout
//! cannot be read into a newer one.

use crate::error::StudyError;
use ductmix_core::output::write_atomic;
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::path::Path;

/// The file name of a run's checkpoint in its output directory.
pub const CHECKPOINT_FILE: &str = "checkpoint.bin";

const MAGIC: &[u8; 8] = b"DUCTMIXK";

/// The checkpoint format version. Raise it whenever a serialised type
/// (`World`, the accumulators, `TracerRun`, ...) changes its fields, or
/// the meaning of the state it holds changes: 5 since the normals are the
/// ziggurat on the Philox words (a stream position of version 4 would
/// continue with other numbers than the run that wrote it); 6 since the
/// neighbour list's displacement bound counts a reflection per mirrored
/// axis (a version 5 bound would rebuild, and so reorder storage, at other
/// steps than a fresh run of this version); 7 with the collision onsets
/// and the structure; 8 since the common velocity and the onset speeds are
/// exact sums over the blocks (the same at any thread and rank count: a
/// version 7 state would go on with other round-off than the run that
/// wrote it, and its onset sums are not exact); 9 since the MSD's sums are
/// exact (they accumulate per MPI rank and add up at a checkpoint) and a
/// split run may write its checkpoint as an index and one part per rank;
/// 10 with the multi-rate plan's cap on H (`World::ratio_hint`).
pub const FORMAT_VERSION: u32 = 10;

const HEADER: usize = 8 + 4 + 1 + 1 + 2 + 8 + 8;

/// What a checkpoint holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CheckpointKind {
    /// A particle run (`ductmix run`).
    ParticleRun = 1,
    /// A free-tracer run (`ductmix tracers`).
    TracerRun = 2,
    /// The index of a particle run split over MPI ranks: the run without
    /// its particles, and the part files that hold them ([`PartEntry`]).
    ParticleRunIndex = 3,
    /// One rank's part of a split particle run (its particles and list rows).
    RankPart = 4,
}

/// A part file of a split run's checkpoint, as its index names it: the
/// index is written only once every part is complete, and a part whose
/// length or checksum differs from its entry is refused.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, serde::Deserialize)]
pub struct PartEntry {
    /// File name in the run's directory.
    pub file: String,
    /// Length [bytes] and checksum (the header's FNV-1a) of the file.
    pub len: u64,
    pub checksum: u64,
}

/// The name of rank `rank`'s part of the checkpoint at `step` of a run on
/// `ranks` ranks. Parts carry the step, so a new checkpoint never
/// overwrites the parts of the complete one its index still names.
pub fn part_name(step: u64, rank: usize, ranks: usize) -> String {
    format!("checkpoint.{step}.{rank}of{ranks}.part")
}

/// Remove the checkpoint parts in `dir` that are not in `keep` (the parts
/// of older checkpoints, or all of them); errors are ignored (a stale part
/// costs disk space, not correctness: only the index names the parts).
pub fn remove_parts(dir: &Path, keep: &[String]) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.starts_with("checkpoint.") && name.ends_with(".part") && !keep.contains(&name) {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// The checksum stored in a checkpoint's header (see [`encode`]).
pub fn stored_checksum(bytes: &[u8]) -> u64 {
    bytes
        .get(24..32)
        .map(|b| u64::from_le_bytes(b.try_into().unwrap_or_default()))
        .unwrap_or_default()
}

impl CheckpointKind {
    fn name(self) -> &'static str {
        match self {
            CheckpointKind::ParticleRun => "particle run",
            CheckpointKind::TracerRun => "tracer run",
            CheckpointKind::ParticleRunIndex => "particle run split over ranks (index)",
            CheckpointKind::RankPart => "rank's part of a split particle run",
        }
    }
    fn from_byte(b: u8) -> Option<Self> {
        match b {
            1 => Some(CheckpointKind::ParticleRun),
            2 => Some(CheckpointKind::TracerRun),
            3 => Some(CheckpointKind::ParticleRunIndex),
            4 => Some(CheckpointKind::RankPart),
            _ => None,
        }
    }
}

/// FNV-1a, 64 bit.
pub(crate) fn fnv1a(h0: u64, bytes: &[u8]) -> u64 {
    let mut h = h0;
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

pub(crate) const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

/// The bytes of a checkpoint of `state`.
pub fn encode<T: Serialize>(
    kind: CheckpointKind,
    dimension: usize,
    state: &T,
) -> Result<Vec<u8>, StudyError> {
    let payload =
        postcard::to_stdvec(state).map_err(|e| StudyError::Io(format!("checkpoint: {e}")))?;
    let mut bytes = Vec::with_capacity(HEADER + payload.len());
    bytes.extend_from_slice(MAGIC);
    bytes.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    bytes.push(kind as u8);
    bytes.push(dimension as u8);
    bytes.extend_from_slice(&[0, 0]);
    bytes.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    let sum = fnv1a(fnv1a(FNV_OFFSET, &bytes), &payload);
    bytes.extend_from_slice(&sum.to_le_bytes());
    bytes.extend_from_slice(&payload);
    Ok(bytes)
}

/// Write a checkpoint atomically (temporary name, sync, rename: the previous
/// one stays until the new one is complete).
pub fn write<T: Serialize>(
    path: &Path,
    kind: CheckpointKind,
    dimension: usize,
    state: &T,
) -> Result<(), StudyError> {
    let bytes = encode(kind, dimension, state)?;
    write_atomic(path, &bytes)?;
    Ok(())
}

/// The verified header of a checkpoint: its kind, dimension and payload.
#[derive(Debug)]
pub struct Verified<'a> {
    pub kind: CheckpointKind,
    pub dimension: usize,
    pub payload: &'a [u8],
}

/// Check a checkpoint's header and checksum; `what` names the file in the
/// messages (e.g. "`--resume` = out/run").
pub fn verify<'a>(bytes: &'a [u8], what: &str) -> Result<Verified<'a>, StudyError> {
    let bad = |why: String| StudyError::Input(format!("invalid value for {what}: {why}"));
    if bytes.len() < HEADER || &bytes[..8] != MAGIC {
        if matches!(bytes.first(), Some(2 | 3)) {
            return Err(bad(
                "a checkpoint of an older ductmix (before checkpoint format version 1, without a header); it cannot be read by this version: rerun the case".into(),
            ));
        }
        return Err(bad("not a ductmix checkpoint".into()));
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().unwrap_or_default());
    if version != FORMAT_VERSION {
        return Err(bad(format!(
            "checkpoint format version {version}, this ductmix reads version {FORMAT_VERSION}; resume it with the ductmix that wrote it, or rerun the case"
        )));
    }
    let kind = CheckpointKind::from_byte(bytes[12])
        .ok_or_else(|| bad(format!("unknown checkpoint kind {}", bytes[12])))?;
    let dimension = bytes[13] as usize;
    let len = u64::from_le_bytes(bytes[16..24].try_into().unwrap_or_default());
    let stored = u64::from_le_bytes(bytes[24..32].try_into().unwrap_or_default());
    let payload = &bytes[HEADER..];
    if payload.len() as u64 != len {
        return Err(bad(format!(
            "the checkpoint is truncated or padded ({} payload bytes, the header says {len})",
            payload.len()
        )));
    }
    let sum = fnv1a(fnv1a(FNV_OFFSET, &bytes[..24]), payload);
    if sum != stored || !(dimension == 2 || dimension == 3) {
        return Err(bad(
            "the checkpoint is damaged (its checksum does not match); it cannot be resumed".into(),
        ));
    }
    Ok(Verified {
        kind,
        dimension,
        payload,
    })
}

/// Decode the payload of a verified checkpoint of the expected kind.
pub fn decode<T: DeserializeOwned>(
    v: &Verified<'_>,
    kind: CheckpointKind,
    what: &str,
) -> Result<T, StudyError> {
    if v.kind != kind {
        return Err(StudyError::Input(format!(
            "invalid value for {what}: the checkpoint is of a {}, not of a {}",
            v.kind.name(),
            kind.name()
        )));
    }
    postcard::from_bytes(v.payload).map_err(|e| {
        StudyError::Input(format!(
            "invalid value for {what}: unreadable checkpoint: {e}"
        ))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_single_byte_flip_is_refused() {
        let state: (u64, Vec<f64>, String) = (7, vec![1.5, f64::NAN, -0.0], "scene".into());
        let bytes = encode(CheckpointKind::ParticleRun, 2, &state).unwrap();
        let v = verify(&bytes, "test").unwrap();
        let back: (u64, Vec<f64>, String) = decode(&v, CheckpointKind::ParticleRun, "t").unwrap();
        assert_eq!(back.0, 7);
        assert!(back.1[1].is_nan() && back.1[2].is_sign_negative());
        for i in 0..bytes.len() {
            for flip in [1u8, 0x80] {
                let mut b = bytes.clone();
                b[i] ^= flip;
                assert!(verify(&b, "test").is_err(), "flip of byte {i} accepted");
            }
        }
        assert!(verify(&bytes[..bytes.len() - 1], "test").is_err());
        // The kind is checked on decoding.
        assert!(decode::<(u64, Vec<f64>, String)>(&v, CheckpointKind::TracerRun, "t").is_err());
    }

    #[test]
    fn other_format_versions_are_refused_by_name() {
        let mut bytes = encode(CheckpointKind::TracerRun, 3, &1u8).unwrap();
        bytes[8..12].copy_from_slice(&(FORMAT_VERSION + 1).to_le_bytes());
        let e = verify(&bytes, "x").unwrap_err().to_string();
        assert!(
            e.contains(&format!("version {}", FORMAT_VERSION + 1)),
            "{e}"
        );
        // The pre-header format began with the dimension byte.
        let e = verify(&[2, 0, 0, 0], "x").unwrap_err().to_string();
        assert!(e.contains("older ductmix"), "{e}");
    }
}
