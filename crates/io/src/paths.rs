//! Paths given by the user: inputs that are not what they seem (a directory, a FIFO, a symlink
//! loop) are reported as what they are, and an output path is checked, before any work, to have
//! an existing folder and never to resolve to an input of the same run
//! ([`check_output_path`]), so that `--out` cannot overwrite a calibration file, an image or a
//! ground-truth file.

use crate::{IoError, Result};
use std::fs::File;
use std::os::unix::fs::{FileTypeExt, MetadataExt};
use std::path::{Path, PathBuf};

/// What `path` is, when it is not something a reader can read as a file: "a directory",
/// "a FIFO", "a socket", "a symlink loop", "missing" (does not exist, or a dangling symlink), or
/// another error of the system. `None` for a regular file or a character/block device.
pub fn not_a_file(path: &Path) -> Option<String> {
    match std::fs::metadata(path) {
        Ok(m) => {
            let t = m.file_type();
            if t.is_dir() {
                Some("is a directory, not a file".into())
            } else if t.is_fifo() {
                Some("is a FIFO (named pipe), not a file".into())
            } else if t.is_socket() {
                Some("is a socket, not a file".into())
            } else {
                None
            }
        }
        Err(e) => Some(describe_error(path, &e)),
    }
}

/// The reason `path` could not be opened or inspected, in words: a symlink loop and a dangling
/// symlink are named as such (the system says "too many levels of symbolic links" and "no such
/// file").
fn describe_error(path: &Path, e: &std::io::Error) -> String {
    const ELOOP: i32 = 40;
    if e.raw_os_error() == Some(ELOOP) {
        return "is a symlink loop (too many levels of symbolic links)".into();
    }
    if e.kind() == std::io::ErrorKind::NotFound {
        return match std::fs::symlink_metadata(path) {
            Ok(m) if m.file_type().is_symlink() => match std::fs::read_link(path) {
                Ok(t) => format!("is a dangling symlink (to {})", t.display()),
                Err(_) => "is a dangling symlink".into(),
            },
            _ => "does not exist".into(),
        };
    }
    e.to_string()
}

/// Opens an input file for reading; a directory, FIFO, socket, symlink loop or missing file is
/// an error naming the path and what it is (never a blocking open on a FIFO).
pub fn open_input(path: &Path) -> Result<File> {
    if let Some(what) = not_a_file(path) {
        return Err(IoError::invalid(path, None, what));
    }
    File::open(path).map_err(|e| IoError::io(path, e))
}

/// The path `p` resolves to: canonical if it exists, else its folder's canonical path joined
/// with its name (`None` if the folder does not exist either).
fn resolve(p: &Path) -> Option<PathBuf> {
    if let Ok(c) = p.canonicalize() {
        return Some(c);
    }
    let name = p.file_name()?;
    let parent = match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    Some(parent.canonicalize().ok()?.join(name))
}

/// Checks an output path before the work that produces it:
/// - its folder exists and is a folder, and the path itself is not a folder;
/// - it does not resolve (through symlinks, `.` and `..`) to any of `inputs`, nor lie inside an
///   input that is a folder (a scene: every file in it is an input), nor share device and
///   inode with an input file (a hard link).
///
/// A path that does not exist yet inside an input folder is allowed only if `inputs` holds no
/// folder it would fall in; the scene folder itself is a place results are often written to, so
/// callers list a scene's input *subfolders* (images, calibration, ground truth).
pub fn check_output_path(out: &Path, inputs: &[&Path]) -> Result<()> {
    let refuse = |m: String| Err(IoError::invalid(out, None, m));
    if out.file_name().is_none() {
        return refuse("the output path has no file name".into());
    }
    let parent = match out.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    match std::fs::metadata(parent) {
        Ok(m) if m.is_dir() => {}
        Ok(_) => return refuse(format!("{} is not a folder", parent.display())),
        Err(e) => {
            return refuse(format!(
                "the output folder {} {}",
                parent.display(),
                describe_error(parent, &e)
            ));
        }
    }
    if std::fs::metadata(out).is_ok_and(|m| m.is_dir()) {
        return refuse("is a folder; give a file name".into());
    }
    let Some(resolved) = resolve(out) else {
        return Ok(());
    };
    let out_id = std::fs::metadata(out).ok().map(|m| (m.dev(), m.ino()));
    for input in inputs {
        let Ok(meta) = std::fs::metadata(input) else {
            continue;
        };
        let Ok(canon) = input.canonicalize() else {
            continue;
        };
        let is_input = if meta.is_dir() {
            resolved.starts_with(&canon)
        } else {
            resolved == canon || out_id == Some((meta.dev(), meta.ino()))
        };
        if is_input {
            return refuse(format!(
                "the output would overwrite an input of this run ({}); choose another --out",
                input.display()
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inputs_that_are_not_files_are_named() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        assert!(not_a_file(d).expect("dir").contains("directory"));
        let fifo = d.join("fifo");
        let ok = std::process::Command::new("mkfifo").arg(&fifo).status();
        if ok.is_ok_and(|s| s.success()) {
            let err = open_input(&fifo).expect_err("a FIFO");
            assert!(err.to_string().contains("FIFO"), "{err}");
        }
        let (a, b) = (d.join("a"), d.join("b"));
        std::os::unix::fs::symlink(&b, &a).expect("link");
        std::os::unix::fs::symlink(&a, &b).expect("link");
        let err = open_input(&a).expect_err("a loop");
        assert!(err.to_string().contains("symlink loop"), "{err}");
        let c = d.join("c");
        std::os::unix::fs::symlink(d.join("nowhere"), &c).expect("link");
        assert!(not_a_file(&c).expect("dangling").contains("dangling"));
        assert_eq!(not_a_file(&d.join("x")).as_deref(), Some("does not exist"));
        std::fs::write(d.join("f"), b"x").expect("write");
        assert!(not_a_file(&d.join("f")).is_none());
        assert!(not_a_file(Path::new("/dev/null")).is_none());
    }

    #[test]
    fn an_output_never_resolves_to_an_input() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let calib = d.join("calib");
        std::fs::create_dir(&calib).expect("mkdir");
        let points = calib.join("points3D.txt");
        std::fs::write(&points, b"# keep\n").expect("write");
        let gt = d.join("gt.ply");
        std::fs::write(&gt, b"ply\n").expect("write");
        let inputs = [calib.as_path(), gt.as_path()];
        // the file itself, through `..`, through a symlink, through a hard link
        for out in [
            points.clone(),
            calib.join("../calib/./points3D.txt"),
            calib.join("new.ply"),
            gt.clone(),
        ] {
            let err = check_output_path(&out, &inputs).expect_err("refused");
            assert!(
                err.to_string().contains("overwrite an input"),
                "{out:?}: {err}"
            );
        }
        std::os::unix::fs::symlink(&gt, d.join("link.ply")).expect("link");
        assert!(check_output_path(&d.join("link.ply"), &inputs).is_err());
        std::fs::hard_link(&gt, d.join("hard.ply")).expect("link");
        assert!(check_output_path(&d.join("hard.ply"), &inputs).is_err());
        // a new file beside the inputs is fine, an existing unrelated one too
        check_output_path(&d.join("cloud.ply"), &inputs).expect("ok");
        std::fs::write(d.join("old.ply"), b"x").expect("write");
        check_output_path(&d.join("old.ply"), &inputs).expect("ok");
        // a missing folder is found before any work; a folder as output is refused
        let err = check_output_path(&d.join("no/such/out.ply"), &inputs).expect_err("missing");
        assert!(err.to_string().contains("does not exist"), "{err}");
        assert!(check_output_path(d, &inputs).is_err());
        assert_eq!(std::fs::read(&points).expect("read"), b"# keep\n");
    }
}
