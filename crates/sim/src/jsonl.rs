//! The resumable JSON-lines logs of training and pretraining: one line appended per logged
//! step, and on resume only the lines of steps before the last checkpoint kept (the steps
//! after it are redone and log again), rewritten atomically.

use std::io::Write as _;
use std::path::Path;

use serde::de::DeserializeOwned;
use serde::Serialize;

/// Appends `value` as one JSON line to `path` (created with its directory when missing).
pub fn append_line<T: Serialize>(path: &Path, value: &T) -> std::io::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let mut line = serde_json::to_string(value).map_err(std::io::Error::other)?;
    line.push('\n');
    std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)?
        .write_all(line.as_bytes())
}

/// Keeps only the lines of `path` that parse as `T` and satisfy `keep`, rewriting the file
/// atomically; a missing file is left missing.
pub fn retain_lines<T: DeserializeOwned>(
    path: &Path,
    keep: impl Fn(&T) -> bool,
) -> std::io::Result<()> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(e),
    };
    let mut kept = String::new();
    for line in text.lines() {
        if serde_json::from_str::<T>(line).is_ok_and(|v| keep(&v)) {
            kept.push_str(line);
            kept.push('\n');
        }
    }
    crate::write_atomic(path, kept.as_bytes()).map_err(|e| std::io::Error::other(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(serde::Serialize, serde::Deserialize)]
    struct Line {
        step: usize,
    }

    #[test]
    fn appended_lines_are_kept_up_to_a_step() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run/log.jsonl");
        // Nothing to keep yet: no file appears.
        retain_lines::<Line>(&path, |_| true).unwrap();
        assert!(!path.exists());
        for step in 0..4 {
            append_line(&path, &Line { step }).unwrap();
        }
        std::fs::write(&path, std::fs::read_to_string(&path).unwrap() + "{\"torn\n").unwrap();
        retain_lines::<Line>(&path, |l| l.step < 2).unwrap();
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "{\"step\":0}\n{\"step\":1}\n"
        );
        retain_lines::<Line>(&path, |_| false).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "");
    }
}
