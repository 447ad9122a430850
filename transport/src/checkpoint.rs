//! Checkpoint files of `scq launch`: at a phase boundary the coordinator asks every process to
//! save what it carries from phase to phase; each writes its own sealed file
//! ([`protocol::codec::seal`]) into `ROOT/<trained episodes>/<process>.ckpt`, atomically. No
//! process writes another's state (agents keep their rules to themselves). A checkpoint is
//! complete when every process's file is there; `scq launch --resume` starts every process
//! from its file of the newest complete one.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use protocol::codec::{self, FileKind};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

/// Checkpointing as a process is told to do it (in its configuration file).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointPlan {
    /// Folder of the run's checkpoints.
    pub root: PathBuf,
    /// The CRC-32 of the experiment configuration, stamped into every file and checked on
    /// reading.
    pub config_crc: u32,
    /// Training episodes between checkpoints (the coordinator decides; 0: none).
    pub every: u64,
    /// The checkpoint folder to start from, if resuming.
    pub resume_from: Option<PathBuf>,
}

impl CheckpointPlan {
    /// Where process `name` writes the checkpoint after `trained` episodes.
    pub fn path(&self, trained: u64, name: &str) -> PathBuf {
        self.root.join(format!("{trained:012}")).join(format!("{name}.ckpt"))
    }

    /// Where process `name` resumes from, if it does.
    pub fn resume_path(&self, name: &str) -> Option<PathBuf> {
        self.resume_from.as_ref().map(|d| d.join(format!("{name}.ckpt")))
    }
}

/// Writes `bytes` to `path` so that a reader sees the old file or the new one, never a part:
/// a temporary file beside it, fsync, rename, fsync of the folder.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut tmp_name = path.file_name().unwrap_or_default().to_os_string();
    tmp_name.push(".tmp");
    let tmp = path.with_file_name(tmp_name);
    let mut f = std::fs::File::create(&tmp)?;
    f.write_all(bytes)?;
    f.sync_all()?;
    drop(f);
    std::fs::rename(&tmp, path)?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        // Makes the rename itself durable; a folder that cannot be opened for this is no error.
        if let Ok(d) = std::fs::File::open(dir) {
            let _ = d.sync_all();
        }
    }
    Ok(())
}

/// Writes a checkpoint file of `kind` holding `state`.
pub fn write<T: Serialize>(path: &Path, kind: &FileKind, config_crc: u32, state: &T) -> Result<(), String> {
    let payload = codec::encode(state, kind.name).map_err(|e| e.to_string())?;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    }
    write_atomic(path, &codec::seal(kind, config_crc, &payload))
        .map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// Reads a checkpoint file of `kind`, refusing one of another configuration.
pub fn read<T: DeserializeOwned>(path: &Path, kind: &FileKind, config_crc: u32) -> Result<T, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let sealed = codec::open(kind, &bytes).map_err(|e| format!("{}: {e}", path.display()))?;
    if sealed.config_crc != config_crc {
        return Err(format!("{}: written by a run of another configuration", path.display()));
    }
    codec::decode(sealed.payload, kind.name).map_err(|e| format!("{}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    const KIND: FileKind = FileKind { magic: *b"SCQTSTCK", version: 1, name: "test checkpoint" };

    #[test]
    fn round_trip_and_refusals() {
        let dir = std::env::temp_dir().join(format!("scq-ckpt-{}", std::process::id()));
        let plan = CheckpointPlan { root: dir.clone(), config_crc: 9, every: 10, resume_from: None };
        let path = plan.path(20, "agent-0");
        write(&path, &KIND, 9, &(vec![1.5f64, 2.0], 7u32)).unwrap();
        let back: (Vec<f64>, u32) = read(&path, &KIND, 9).unwrap();
        assert_eq!(back, (vec![1.5, 2.0], 7));
        assert!(read::<(Vec<f64>, u32)>(&path, &KIND, 8).unwrap_err().contains("another configuration"));
        let len = std::fs::metadata(&path).unwrap().len();
        std::fs::OpenOptions::new().write(true).open(&path).unwrap().set_len(len - 1).unwrap();
        assert!(read::<(Vec<f64>, u32)>(&path, &KIND, 9).unwrap_err().contains("truncated"));
        let _ = std::fs::remove_dir_all(dir);
    }
}
