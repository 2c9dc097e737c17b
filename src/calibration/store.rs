//! The calibration state on disk (`calibration.state_file`), so a restart
//! (a crash, a rollout) keeps what the reports taught. Written whole to a
//! temporary file in the same directory, fsynced, and renamed over the old
//! one, so a reader finds the old state or the new, never part of one; read
//! whole and checked before any of it is used, and a file that fails is
//! refused at start-up with its path, never half-read.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

use super::factor::{Factor, Saved};

const VERSION: u32 = 1;

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    version: u32,
    /// When it was written, seconds since the Unix epoch: how much older
    /// its reports have grown since.
    written_at_unix_s: f64,
    cameras: BTreeMap<String, Saved>,
}

fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// The state as the file holds it. A camera whose sums are not finite
/// (which a report cannot make: `take` refuses one that would) is left
/// out: JSON would write `null`, and the file could not be read back.
pub fn encode(cameras: Vec<(String, Saved)>) -> Vec<u8> {
    let file = File {
        version: VERSION,
        written_at_unix_s: unix_now(),
        cameras: cameras
            .into_iter()
            .filter(|(_, s)| Factor::restored(*s, 0.0, 0.0).is_ok())
            .collect(),
    };
    // Strings and finite numbers always serialise.
    serde_json::to_vec_pretty(&file).unwrap_or_default()
}

/// Replaces `path` with `bytes`, atomically.
pub fn write(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let mut tmp = tempfile::NamedTempFile::new_in(dir)?;
    tmp.write_all(bytes)?;
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| e.error)?;
    // The rename is durable once the directory is.
    std::fs::File::open(dir)?.sync_all()
}

/// The state in `path`; none when there is no file yet. Every entry is
/// checked, and more cameras than `max_cameras` is refused, before any is
/// used.
pub fn read(
    path: &Path,
    max_cameras: usize,
    max_id_bytes: usize,
    now_s: f64,
) -> Result<BTreeMap<String, Factor>, String> {
    // A file far larger than max_cameras entries could need is not read.
    let most = 4096 + max_cameras * (max_id_bytes + 512);
    match std::fs::metadata(path) {
        Ok(m) if m.len() > most as u64 => {
            return Err(format!(
                "{}: {} bytes, more than {max_cameras} cameras' state could be",
                path.display(),
                m.len()
            ));
        }
        _ => {}
    }
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(BTreeMap::new()),
        Err(e) => return Err(format!("{}: {e}", path.display())),
    };
    let file: File = serde_json::from_slice(&bytes)
        .map_err(|e| format!("{}: not a calibration state file: {e}", path.display()))?;
    if file.version != VERSION {
        return Err(format!(
            "{}: state file version {}, this server reads {VERSION}",
            path.display(),
            file.version
        ));
    }
    if !file.written_at_unix_s.is_finite() {
        return Err(format!(
            "{}: written_at_unix_s is not finite",
            path.display()
        ));
    }
    if file.cameras.len() > max_cameras {
        return Err(format!(
            "{}: {} cameras, over calibration.max_cameras ({max_cameras})",
            path.display(),
            file.cameras.len()
        ));
    }
    let elapsed = (unix_now() - file.written_at_unix_s).max(0.0);
    file.cameras
        .into_iter()
        .map(|(id, saved)| {
            if id.len() > max_id_bytes {
                return Err(format!(
                    "{}: camera id of {} bytes, over limits.max_id_bytes",
                    path.display(),
                    id.len()
                ));
            }
            let f = Factor::restored(saved, elapsed, now_s)
                .map_err(|e| format!("{}: camera {id:?}: {e}", path.display()))?;
            Ok((id, f))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibration::factor::FactorSettings;

    const S: FactorSettings = FactorSettings {
        min_reports: 1,
        max_factor: 3.0,
        horizon_s: 1e6,
        huber_k: 2.5,
    };

    fn saved(cams: &BTreeMap<String, Factor>) -> Vec<(String, Saved)> {
        cams.iter()
            .map(|(id, f)| (id.clone(), f.saved(1.0)))
            .collect()
    }

    #[test]
    fn the_state_round_trips_and_a_bad_file_is_refused_whole() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("calibration.json");
        assert!(
            read(&path, 8, 256, 0.0).unwrap().is_empty(),
            "no file: no state"
        );
        let mut cams = BTreeMap::new();
        let mut f = Factor::default();
        f.add(0.2, 0.01, 0.0, &S);
        cams.insert("mast".to_owned(), f.clone());
        write(&path, &encode(saved(&cams))).unwrap();
        let back = read(&path, 8, 256, 0.0).unwrap();
        assert_eq!(back["mast"].log_factor(&S), f.log_factor(&S));
        assert!(
            read(&path, 0, 256, 0.0)
                .unwrap_err()
                .contains("max_cameras")
        );
        assert!(read(&path, 8, 2, 0.0).unwrap_err().contains("max_id_bytes"));

        let text = std::fs::read_to_string(&path).unwrap();
        for (bad, says) in [
            (
                text[..text.len() / 2].to_owned(),
                "not a calibration state file",
            ),
            (
                text.replace("\"version\": 1", "\"version\": 9"),
                "version 9",
            ),
            (
                text.replace("\"reports\": 1", "\"reports\": 0"),
                "camera \"mast\"",
            ),
            ("{}".to_owned(), "not a calibration state file"),
        ] {
            std::fs::write(&path, bad).unwrap();
            let e = read(&path, 8, 256, 0.0).unwrap_err();
            assert!(e.contains(says) && e.contains("calibration.json"), "{e}");
        }
        // Only the file itself is left in its directory: no temporary.
        write(&path, &encode(saved(&cams))).unwrap();
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
