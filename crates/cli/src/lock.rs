//! An exclusive lock on an output directory (`<dir>/.adanav.lock`, holding the owner's PID),
//! so that two `adanav` processes never write the same run: records appended by both would
//! mix (seen: a stray study process added 41 duplicate episodes to a calibration file, and
//! tau0 moved). A lock left by a process that no longer runs (a crash, `kill -9`) is taken
//! over; where liveness cannot be checked (no `/proc`), the error says to delete the file.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};

/// File name of the lock inside the directory.
pub const LOCK_FILE: &str = ".adanav.lock";

/// Holds the lock until dropped.
#[derive(Debug)]
pub struct DirLock {
    path: PathBuf,
}

/// Whether process `pid` runs: `Some` where `/proc` tells, `None` where it cannot.
fn alive(pid: u32) -> Option<bool> {
    let proc = Path::new("/proc");
    if !proc.join("self").exists() {
        return None;
    }
    Some(proc.join(pid.to_string()).exists())
}

impl DirLock {
    /// Locks `dir` (created if missing) for this process; an error names the directory and
    /// the PID that holds it.
    pub fn acquire(dir: &Path) -> anyhow::Result<DirLock> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let path = dir.join(LOCK_FILE);
        for _ in 0..2 {
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(mut f) => {
                    writeln!(f, "{}", std::process::id())
                        .with_context(|| format!("writing {}", path.display()))?;
                    return Ok(DirLock { path });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let text = std::fs::read_to_string(&path).unwrap_or_default();
                    let pid = text.trim().parse::<u32>().ok();
                    match pid.map(|p| (p, alive(p))) {
                        Some((p, Some(true))) => bail!(
                            "{} is in use by another adanav process (pid {p}): wait for it or stop it, then rerun with --resume",
                            dir.display()
                        ),
                        Some((p, None)) => bail!(
                            "{} is locked by pid {p} ({}); if no adanav process runs there, delete the file",
                            dir.display(),
                            path.display()
                        ),
                        // The owner is gone (or the file is unreadable): take it over.
                        _ => std::fs::remove_file(&path)
                            .with_context(|| format!("removing the stale lock {}", path.display()))?,
                    }
                }
                Err(e) => {
                    return Err(e).with_context(|| format!("creating {}", path.display()));
                }
            }
        }
        bail!("{}: could not take the lock", path.display())
    }
}

impl Drop for DirLock {
    fn drop(&mut self) {
        // Best effort: a lock left behind is taken over by the next run.
        let _ = std::fs::remove_file(&self.path);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_holder_is_refused_and_a_stale_lock_is_taken_over() {
        let dir = tempfile::tempdir().unwrap();
        let first = DirLock::acquire(dir.path()).unwrap();
        let e = DirLock::acquire(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains(&std::process::id().to_string()) && e.contains("in use"),
            "{e}"
        );
        drop(first);
        assert!(!dir.path().join(LOCK_FILE).exists());
        let again = DirLock::acquire(dir.path()).unwrap();
        drop(again);
        // A PID no process has (above Linux's pid_max limit).
        std::fs::write(dir.path().join(LOCK_FILE), "4194305\n").unwrap();
        let taken = DirLock::acquire(dir.path()).unwrap();
        let text = std::fs::read_to_string(dir.path().join(LOCK_FILE)).unwrap();
        assert_eq!(text.trim(), std::process::id().to_string());
        drop(taken);
    }
}
