//! Atomic file replacement: write under a temporary name beside the destination, then
//! rename into place, so a reader never sees a half-written output.

use std::path::{Path, PathBuf};

use serde_json::Value;

/// A temporary path beside `final_path`, unique to this process.
pub fn temp_path(final_path: &Path) -> PathBuf {
    let name = final_path
        .file_name()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    final_path.with_file_name(format!(".{name}.tmp-{}", std::process::id()))
}

/// Move `tmp` to `dst`, replacing any previous `dst` (directory or file).
pub fn commit(tmp: &Path, dst: &Path) -> std::io::Result<()> {
    if dst.exists() {
        let old = dst.with_file_name(format!(
            ".{}.old-{}",
            dst.file_name().unwrap().to_string_lossy(),
            std::process::id()
        ));
        std::fs::rename(dst, &old)?;
        std::fs::rename(tmp, dst)?;
        if old.is_dir() {
            std::fs::remove_dir_all(&old)?;
        } else {
            std::fs::remove_file(&old)?;
        }
        Ok(())
    } else {
        std::fs::rename(tmp, dst)
    }
}

/// Write `value` as pretty JSON to `path` atomically.
pub fn write_json_atomic(path: &Path, value: &Value) -> std::io::Result<()> {
    let tmp = temp_path(path);
    std::fs::write(&tmp, serde_json::to_string_pretty(value)? + "\n")?;
    commit(&tmp, path)
}
