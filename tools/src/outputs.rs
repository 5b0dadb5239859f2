//! Where a run writes: a folder of its own, so that no run overwrites another's outputs.
//!
//! Without `--out`, every run gets a fresh folder under `out/` named for its start and mode
//! (`out/20261218-142501-realtime/`), and `out/latest` points to the newest. With `--out DIR` the run writes into
//! DIR, which must not hold an earlier run's outputs unless `--overwrite` says to replace them.

use std::path::{Path, PathBuf};

/// The files and folders a run writes; a folder holding any of them holds an earlier run.
pub const RUN_FILES: [&str; 7] = [
    "summary.json",
    "telemetry.csv",
    "telemetry.mcap",
    "logs",
    "identification.mcap",
    "identification.json",
    "role.toml",
];

/// The folder for a run: `explicit` (from `--out`, checked) or a fresh one under `base`.
pub fn run_folder(
    base: &Path,
    explicit: Option<&Path>,
    overwrite: bool,
    mode: &str,
) -> Result<PathBuf, String> {
    match explicit {
        Some(dir) => {
            if !overwrite && let Some(f) = RUN_FILES.iter().find(|f| dir.join(f).exists()) {
                return Err(format!(
                    "{} holds an earlier run's outputs ({f}); pass --overwrite to replace them, or choose another \
                     --out (without --out every run gets a folder of its own under out/)",
                    dir.display()
                ));
            }
            std::fs::create_dir_all(dir)
                .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
            Ok(dir.to_path_buf())
        }
        None => {
            std::fs::create_dir_all(base)
                .map_err(|e| format!("cannot create {}: {e}", base.display()))?;
            let stem = format!("{}-{mode}", local_stamp());
            let mut dir = base.join(&stem);
            let mut n = 2;
            // create_dir (not _all) fails on a folder that exists: two runs started in the same second each get
            // their own
            while let Err(e) = std::fs::create_dir(&dir) {
                if e.kind() != std::io::ErrorKind::AlreadyExists {
                    return Err(format!("cannot create {}: {e}", dir.display()));
                }
                dir = base.join(format!("{stem}-{n}"));
                n += 1;
            }
            point_latest(base, &dir);
            Ok(dir)
        }
    }
}

/// Points `base/latest` at `dir`, if `latest` is a link or absent (a real file or folder of that name is left).
fn point_latest(base: &Path, dir: &Path) {
    let latest = base.join("latest");
    let is_link = std::fs::symlink_metadata(&latest).is_ok_and(|m| m.file_type().is_symlink());
    if is_link {
        let _ = std::fs::remove_file(&latest);
    } else if latest.exists() {
        return;
    }
    if let Some(name) = dir.file_name() {
        let _ = std::os::unix::fs::symlink(name, &latest);
    }
}

/// The local time as `YYYYMMDD-HHMMSS`.
pub fn local_stamp() -> String {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs()) as libc::time_t;
    // SAFETY: localtime_r writes into the tm we own; the time_t is a valid value.
    let tm = unsafe {
        let mut tm: libc::tm = std::mem::zeroed();
        libc::localtime_r(&now, &mut tm);
        tm
    };
    format!(
        "{:04}{:02}{:02}-{:02}{:02}{:02}",
        tm.tm_year + 1900,
        tm.tm_mon + 1,
        tm.tm_mday,
        tm.tm_hour,
        tm.tm_min,
        tm.tm_sec
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("fbc-outputs-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn runs_without_out_get_folders_of_their_own_and_latest_points_to_the_newest() {
        let base = scratch("fresh");
        let a = run_folder(&base, None, false, "realtime").unwrap();
        std::fs::write(a.join("summary.json"), "{}").unwrap();
        let b = run_folder(&base, None, false, "realtime").unwrap();
        assert_ne!(a, b);
        assert!(
            a.join("summary.json").is_file(),
            "the first run's outputs stay"
        );
        let latest = std::fs::read_link(base.join("latest")).unwrap();
        assert_eq!(Some(latest.as_os_str()), b.file_name());
        std::fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn an_explicit_out_with_an_earlier_run_is_refused_unless_overwrite() {
        let base = scratch("explicit");
        let dir = base.join("mine");
        assert_eq!(run_folder(&base, Some(&dir), false, "x").unwrap(), dir);
        std::fs::create_dir_all(dir.join("logs")).unwrap();
        let e = run_folder(&base, Some(&dir), false, "x").unwrap_err();
        assert!(
            e.contains("earlier run") && e.contains("--overwrite"),
            "{e}"
        );
        assert!(run_folder(&base, Some(&dir), true, "x").is_ok());
        std::fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn the_stamp_is_a_date_and_a_time() {
        let s = local_stamp();
        assert_eq!(s.len(), 15, "{s}");
        assert_eq!(&s[8..9], "-");
        assert!(s.starts_with("20"), "{s}");
    }
}
