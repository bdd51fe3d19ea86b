//! An exclusive lock on an output directory (`<dir>/.adanav.lock`), so that two `adanav`
//! processes never write the same run: records appended by both would mix (seen: a stray
//! study process added 41 duplicate episodes to a calibration file, and tau0 moved).
//!
//! The lock is the operating system's advisory file lock (`flock` on Unix) on that file,
//! not the file's existence: the kernel releases it when the owner's file is closed, which
//! happens when the process exits however it exits (a crash, `kill -9`), before its parent
//! reaps it. A PID file judged by `/proc/<pid>` instead kept a killed process's directory
//! locked while it was a zombie (in containers, where nothing reaps it). The file holds the
//! owner's PID for the error message only, and stays in place (deleting it would let a
//! third process lock a new file while a second still holds the old one).

use std::fs::{File, TryLockError};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};

/// File name of the lock inside the directory.
pub const LOCK_FILE: &str = ".adanav.lock";

/// How long a lock whose holder is exiting is waited for before refusing. A process killed
/// with SIGKILL keeps its lock until the kernel has closed its files, a few milliseconds
/// in which a scheduler that requeues a preempted job starts the next `--resume`.
pub const EXITING_WAIT: Duration = Duration::from_secs(5);

/// Whether process `pid` is on its way out: gone, a zombie, or with SIGKILL pending
/// (Linux's `/proc/<pid>/status`). Without `/proc` it cannot be told: assumed exiting, so
/// the lock is waited for the bounded time.
fn exiting(pid: u32) -> bool {
    let Ok(status) = std::fs::read_to_string(format!("/proc/{pid}/status")) else {
        return true;
    };
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .map(str::trim)
            .unwrap_or("")
    };
    let state = field("State:");
    if state.starts_with('Z') || state.starts_with('X') {
        return true;
    }
    // Signal 9's bit in the pending masks (thread and process).
    let kill_pending = |mask: &str| u64::from_str_radix(mask, 16).is_ok_and(|m| m & (1 << 8) != 0);
    kill_pending(field("SigPnd:")) || kill_pending(field("ShdPnd:"))
}

/// Holds the lock until dropped (the kernel releases it with the file). A directory the
/// lock created that holds nothing but the lock file when it is dropped (a run that failed
/// before writing anything) is removed: a refused run leaves nothing behind.
#[derive(Debug)]
pub struct DirLock {
    _file: File,
    path: PathBuf,
    created: bool,
}

impl Drop for DirLock {
    fn drop(&mut self) {
        let Some(dir) = self.path.parent().filter(|_| self.created) else {
            return;
        };
        let only_lock = std::fs::read_dir(dir)
            .map(|d| d.flatten().all(|e| e.file_name() == LOCK_FILE))
            .unwrap_or(false);
        if only_lock {
            let _ = std::fs::remove_file(&self.path);
            let _ = std::fs::remove_dir(dir);
        }
    }
}

impl DirLock {
    /// Locks `dir` (created if missing) for this process; an error names the directory and
    /// the PID that holds it.
    pub fn acquire(dir: &Path) -> anyhow::Result<DirLock> {
        let created = !dir.exists();
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let path = dir.join(LOCK_FILE);
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .with_context(|| format!("opening the lock file {}", path.display()))?;
        let deadline = Instant::now() + EXITING_WAIT;
        loop {
            match file.try_lock() {
                Ok(()) => break,
                Err(TryLockError::WouldBlock) => {
                    let mut text = String::new();
                    let _ = file.rewind().and_then(|()| file.read_to_string(&mut text));
                    let pid = text.trim().parse::<u32>().ok();
                    // A live holder is refused at once; a dying one (or one that cannot be
                    // told) is waited for, a bounded time.
                    if pid.is_some_and(|p| !exiting(p)) || Instant::now() >= deadline {
                        let owner = pid.map_or(String::new(), |p| format!(" (pid {p})"));
                        bail!(
                            "{} is in use by another adanav process{owner}: wait for it or \
                             stop it, then rerun with --resume",
                            dir.display()
                        );
                    }
                    std::thread::sleep(Duration::from_millis(10));
                }
                Err(TryLockError::Error(e)) => {
                    return Err(e).with_context(|| {
                        format!(
                            "locking {} (does this file system support file locks?)",
                            path.display()
                        )
                    })
                }
            }
        }
        file.set_len(0)
            .and_then(|()| file.rewind())
            .and_then(|()| writeln!(file, "{}", std::process::id()))
            .with_context(|| format!("writing {}", path.display()))?;
        Ok(DirLock {
            _file: file,
            path,
            created,
        })
    }

    /// The lock file.
    #[cfg_attr(not(test), allow(dead_code))]
    pub fn path(&self) -> &Path {
        &self.path
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_holder_is_refused_and_a_released_lock_is_taken() {
        let dir = tempfile::tempdir().unwrap();
        let first = DirLock::acquire(dir.path()).unwrap();
        let e = DirLock::acquire(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains(&std::process::id().to_string()) && e.contains("in use"),
            "{e}"
        );
        drop(first);
        let again = DirLock::acquire(dir.path()).unwrap();
        let text = std::fs::read_to_string(again.path()).unwrap();
        assert_eq!(text.trim(), std::process::id().to_string());
        drop(again);
        // A file left by a dead process (any content) is no lock.
        std::fs::write(dir.path().join(LOCK_FILE), "4194305\n").unwrap();
        drop(DirLock::acquire(dir.path()).unwrap());
    }

    #[test]
    fn a_killed_owner_releases_the_lock_before_it_is_reaped() {
        // Another process takes the same kind of lock (util-linux flock(1) uses flock(2),
        // as std's File::lock does on Linux), then is killed and left a zombie.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(LOCK_FILE);
        std::fs::write(&path, "").unwrap();
        // `--close`: the `sleep` it runs does not inherit the lock, only flock holds it.
        let mut child = std::process::Command::new("flock")
            .arg("--close")
            .arg(&path)
            .args(["sleep", "30"])
            .spawn()
            .expect("flock(1) (util-linux) runs the lock holder");
        // Wait until it holds the lock.
        let t0 = std::time::Instant::now();
        loop {
            match DirLock::acquire(dir.path()) {
                Err(e) => {
                    assert!(e.to_string().contains("in use"), "{e}");
                    break;
                }
                Ok(l) => {
                    drop(l);
                    assert!(t0.elapsed().as_secs() < 10, "flock never took the lock");
                    std::thread::sleep(std::time::Duration::from_millis(20));
                }
            }
        }
        let pid = child.id();
        std::process::Command::new("kill")
            .args(["-9", &pid.to_string()])
            .status()
            .unwrap();
        // Not reaped yet: /proc/<pid> still exists (a zombie).
        std::thread::sleep(std::time::Duration::from_millis(100));
        assert!(Path::new(&format!("/proc/{pid}")).exists());
        let t0 = std::time::Instant::now();
        let lock = loop {
            match DirLock::acquire(dir.path()) {
                Ok(l) => break l,
                Err(e) => {
                    assert!(t0.elapsed().as_secs() < 10, "still locked: {e}");
                    std::thread::sleep(std::time::Duration::from_millis(20));
                }
            }
        };
        drop(lock);
        let _ = child.wait();
    }
}
