//! Atomic file replacement: write under a temporary name beside the destination, then
//! rename into place, so a reader never sees a half-written output. The temporary names
//! of killed runs are cleaned by the next run that writes the same output.

use std::path::{Path, PathBuf};

use serde_json::Value;

/// A temporary path beside `final_path`, unique to this process. Stale temporary names of
/// the same output left by killed runs (`.NAME.tmp-PID` and `.NAME.old-PID` whose
/// process no longer exists) are removed first; other files are never touched.
pub fn temp_path(final_path: &Path) -> PathBuf {
    let name = final_path
        .file_name()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    remove_stale(final_path, &name);
    final_path.with_file_name(format!(".{name}.tmp-{}", std::process::id()))
}

/// Remove `.{name}.tmp-PID` / `.{name}.old-PID` beside `final_path` whose PID is not a
/// live process (Linux: no `/proc/PID`; elsewhere nothing is removed).
fn remove_stale(final_path: &Path, name: &str) {
    if !Path::new("/proc/self").exists() {
        return;
    }
    let dir = match final_path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return;
    };
    for e in entries.flatten() {
        let file = e.file_name().to_string_lossy().to_string();
        let Some(rest) = file.strip_prefix(&format!(".{name}.")) else {
            continue;
        };
        let pid = rest
            .strip_prefix("tmp-")
            .or_else(|| rest.strip_prefix("old-"))
            .and_then(|p| p.parse::<u32>().ok());
        let Some(pid) = pid else { continue };
        if pid == std::process::id() || Path::new(&format!("/proc/{pid}")).exists() {
            continue;
        }
        let p = e.path();
        let _ = if p.is_dir() {
            std::fs::remove_dir_all(&p)
        } else {
            std::fs::remove_file(&p)
        };
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A killed run's temporary names of the same output are removed by the next write;
    /// a live process's, other outputs' and unrelated files are kept.
    #[test]
    fn stale_temporaries_of_the_same_output_are_cleaned() {
        let d = std::env::temp_dir().join(format!("fpgait-atomic-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        let dead = 999_999_999u32;
        let stale_file = d.join(format!(".summary.json.tmp-{dead}"));
        let stale_dir = d.join(format!(".summary.json.old-{dead}"));
        let live = d.join(".summary.json.tmp-1");
        let other = d.join(format!(".solution.zarr.tmp-{dead}"));
        let unrelated = d.join(format!(".summary.json.tmp-{dead}x"));
        std::fs::write(&stale_file, "x").unwrap();
        std::fs::create_dir_all(stale_dir.join("c")).unwrap();
        for f in [&live, &other, &unrelated] {
            std::fs::write(f, "x").unwrap();
        }
        write_json_atomic(&d.join("summary.json"), &serde_json::json!({"a": 1})).unwrap();
        assert!(!stale_file.exists() && !stale_dir.exists());
        assert!(live.exists() && other.exists() && unrelated.exists());
        assert!(d.join("summary.json").exists());
        std::fs::remove_dir_all(&d).unwrap();
    }
}
