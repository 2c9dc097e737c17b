//! Files of a run written so that an interruption (Ctrl-C, a crash, a full
//! disk) leaves either the old file or the new one, never half of one:
//! written to a temporary name beside it ([`temp_path`]), synced, then
//! renamed over it.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// The temporary name `path` is written under before the rename:
/// `.tmp` before the extension (`best.tmp.safetensors`), so that writers
/// that go by the extension write the same format.
pub fn temp_path(path: &Path) -> PathBuf {
    let stem = path.file_stem().unwrap_or_default();
    let mut name = stem.to_owned();
    name.push(".tmp");
    if let Some(ext) = path.extension() {
        name.push(".");
        name.push(ext);
    }
    path.with_file_name(name)
}

/// Writes `bytes` to `path` atomically (temp file, fsync, rename).
pub fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = temp_path(path);
    let result = (|| {
        let mut f = std::fs::File::create(&tmp).map_err(Error::io_at(&tmp))?;
        f.write_all(bytes).map_err(Error::io_at(&tmp))?;
        f.sync_all().map_err(Error::io_at(&tmp))?;
        std::fs::rename(&tmp, path).map_err(Error::io_at(path))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Produces `path` through `make`, which writes the file it is given (the
/// temporary name), then renames it over `path`; a failed `make` leaves
/// `path` as it was.
pub fn replace_with(path: &Path, make: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let tmp = temp_path(path);
    let result = make(&tmp).and_then(|()| {
        if let Ok(f) = std::fs::File::open(&tmp) {
            let _ = f.sync_all();
        }
        std::fs::rename(&tmp, path).map_err(Error::io_at(path))
    });
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn temp_names_keep_the_extension() {
        let p = Path::new("run/best.safetensors");
        assert_eq!(temp_path(p), Path::new("run/best.tmp.safetensors"));
        assert_eq!(temp_path(Path::new("state")), Path::new("state.tmp"));
    }

    #[test]
    fn a_failed_write_leaves_the_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("state.json");
        write(&p, b"one").unwrap();
        write(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let err = replace_with(&p, |tmp| {
            std::fs::write(tmp, b"half").unwrap();
            Err(Error::Data("interrupted".into()))
        });
        assert!(err.is_err());
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1, "the temp file is gone");
        replace_with(&p, |tmp| {
            std::fs::write(tmp, b"three").map_err(Error::io_at(tmp))
        })
        .unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"three");
    }
}
