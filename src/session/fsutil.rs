//! File helpers: atomic writes, so a crash mid-save never leaves a half-written session or export.

use std::fs::{self, File};
use std::io::{self, Write};
use std::path::Path;

/// Writes `bytes` to `path` atomically: a temporary file in the same directory, fsync, rename, then
/// fsync of the directory (so the rename itself survives a power cut).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_atomic_in_chunks(path, bytes, usize::MAX)
}

/// [`write_atomic`] that hands the data to the disk `chunk` bytes at a time (`fdatasync` after
/// each). For a large file written beside a journal that must stay fast: on ext4 an fsync of the
/// journal can wait for every dirty page of the filesystem, so the large file never holds more than
/// one chunk of them.
pub fn write_atomic_in_chunks(path: &Path, bytes: &[u8], chunk: usize) -> io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let name = path
        .file_name()
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "path has no file name"))?;
    let tmp = dir.join(format!(
        ".{}.tmp-{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| {
        let mut f = File::create(&tmp)?;
        for part in bytes.chunks(chunk.max(1)) {
            f.write_all(part)?;
            if part.len() < bytes.len() {
                f.sync_data()?;
            }
        }
        f.sync_all()?;
        drop(f);
        fs::rename(&tmp, path)?;
        if let Ok(d) = File::open(dir) {
            // Directory fsync is best effort: some filesystems refuse it.
            let _ = d.sync_all();
        }
        Ok(())
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_whole_file_and_leaves_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.json");
        write_atomic(&p, b"first").unwrap();
        write_atomic(&p, b"second").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"second");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);
        assert!(write_atomic(&dir.path().join("missing/x"), b"x").is_err());
    }

    #[test]
    fn chunked_writes_give_the_same_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("maps.json");
        let bytes: Vec<u8> = (0..2500u32).map(|k| (k % 251) as u8).collect();
        write_atomic_in_chunks(&p, &bytes, 1000).unwrap();
        assert_eq!(fs::read(&p).unwrap(), bytes);
        write_atomic_in_chunks(&p, b"", 1000).unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
