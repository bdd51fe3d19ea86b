//! `records.jsonl`, one [`EpisodeRecord`] per finished episode: appended and synced as each
//! episode ends (a failed write is cut back, so the file never holds a torn line this process
//! wrote), read back with a torn last line from a crash dropped, and turned into the
//! trajectories scoring reads; the gt file beside an episodes file.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use adanav_eval::{EpisodeRecord, Trajectories, TrajectoryEntry};

use crate::error::{file_err, EvalRunError};

/// The default gt path of an episodes file: `X.json.gz` -> `X_gt.json.gz`.
pub fn default_gt_path(episodes: &Path) -> PathBuf {
    let name = episodes
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let (stem, ext) = match name.find(".json") {
        Some(i) => (&name[..i], &name[i..]),
        None => (name.as_str(), ""),
    };
    episodes.with_file_name(format!("{stem}_gt{ext}"))
}

/// Reads records.jsonl; a torn last line (no trailing newline, from a crash mid-write) is
/// dropped and the file rewritten without it; any other bad line is an error.
pub fn read_records(path: &Path) -> Result<Vec<EpisodeRecord>, EvalRunError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(file_err(path, e)),
    };
    let mut out = Vec::new();
    let lines: Vec<&str> = text.split_inclusive('\n').collect();
    for (i, line) in lines.iter().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        match serde_json::from_str::<EpisodeRecord>(line) {
            Ok(r) => out.push(r),
            Err(_) if i + 1 == lines.len() && !line.ends_with('\n') => {
                let keep: String = lines[..i].concat();
                adanav_sim::write_atomic(path, keep.as_bytes()).map_err(|e| file_err(path, e))?;
            }
            Err(e) => {
                return Err(file_err(
                    path,
                    format!(
                        "line {}: not an episode record ({e}); move the file away or fix the line",
                        i + 1
                    ),
                ))
            }
        }
    }
    Ok(out)
}

pub(crate) fn append_record(path: &Path, r: &EpisodeRecord) -> Result<(), EvalRunError> {
    let mut line = serde_json::to_string(r).map_err(|e| file_err(path, e))?;
    line.push('\n');
    let write_err = |source| EvalRunError::Write {
        path: path.to_path_buf(),
        source,
    };
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(write_err)?;
    let before = f.metadata().map_err(write_err)?.len();
    // One write per record, then sync: a finished episode survives a crash.
    let written = f.write_all(line.as_bytes()).and_then(|()| f.sync_data());
    if let Err(e) = written {
        // A partial line (the disk filled mid-write) would be a corrupt last record: cut it
        // off, so a resume once space is freed continues from whole records.
        let _ = f.set_len(before);
        return Err(write_err(e));
    }
    Ok(())
}

/// The trajectories of episode records (entry 0 the start, then one per env step), as the
/// VLN-CE scorer reads them.
pub fn record_trajectories(records: &[EpisodeRecord]) -> Trajectories {
    records
        .iter()
        .map(|r| {
            let mut t = vec![TrajectoryEntry::new(
                r.start_position,
                r.start_heading,
                false,
            )];
            t.extend(
                r.steps
                    .iter()
                    .map(|s| TrajectoryEntry::new(s.position, s.heading, s.stop)),
            );
            (r.episode_id.clone(), t)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gt_paths() {
        assert_eq!(
            default_gt_path(Path::new("/d/val_unseen.json.gz")),
            PathBuf::from("/d/val_unseen_gt.json.gz")
        );
    }

    #[test]
    fn torn_last_line_is_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("records.jsonl");
        let r = EpisodeRecord {
            episode_id: "1".into(),
            ..EpisodeRecord::default()
        };
        append_record(&p, &r).unwrap();
        let mut text = std::fs::read_to_string(&p).unwrap();
        text.push_str("{\"episode_id\": \"2\", \"ste");
        std::fs::write(&p, &text).unwrap();
        let got = read_records(&p).unwrap();
        assert_eq!(got.len(), 1);
        assert!(std::fs::read_to_string(&p).unwrap().ends_with("}\n"));
        std::fs::write(&p, "garbage\n{}\n").unwrap();
        assert!(read_records(&p).unwrap_err().to_string().contains("line 1"));
    }
}
