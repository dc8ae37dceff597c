//! File helpers shared by every part that writes results: writes go to a temporary file
//! beside the target, are synced, then renamed over it, so a crash never leaves a
//! half-written file under the final name.

use crate::error::{Error, Result};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// The temporary name `path` is written under before the rename.
fn temporary_for(path: &Path) -> PathBuf {
    temporary_beside(path, "tmp")
}

/// A hidden temporary name beside `path` for this process, `tag` telling it apart from
/// others of the same target (a streamed file's parts).
pub fn temporary_beside(path: &Path, tag: &str) -> PathBuf {
    path.with_file_name(format!(
        ".{}.{tag}{}",
        path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
        std::process::id()
    ))
}

/// Whether `e` is a full disk: no space left on the device (ENOSPC) or the user's disk
/// quota used up (EDQUOT), also where another error wraps it.
fn is_full_disk(e: &std::io::Error) -> bool {
    const ENOSPC: i32 = 28;
    matches!(e.kind(), std::io::ErrorKind::StorageFull | std::io::ErrorKind::QuotaExceeded)
        || e.raw_os_error() == Some(ENOSPC)
        || e.get_ref().and_then(|inner| inner.downcast_ref::<std::io::Error>()).is_some_and(is_full_disk)
}

/// The error of a write to `path` that failed with `e`, `doing` what ("cannot write",
/// "cannot append to", "cannot create the folder"). A full disk is said in plain words,
/// with what to do: the writes are atomic, so nothing complete was lost and the command
/// goes on from there when run again. Every writer maps its I/O errors through here.
pub fn write_error(path: &Path, doing: &str, e: &std::io::Error) -> Error {
    if is_full_disk(e) {
        let quota = if e.kind() == std::io::ErrorKind::QuotaExceeded { " (the disk quota is used up)" } else { "" };
        return Error::file(
            path,
            format!("{doing}: no space left on device{quota}; the files written before are complete: free some space and run the command again to go on (a training run: `mvrefine train --resume`)"),
        );
    }
    Error::file(path, format!("{doing}: {e}"))
}

/// Creates the folder `dir` and its parents; an error names it ([`write_error`]).
pub fn create_dir_all(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| write_error(dir, "cannot create the folder", &e))
}

/// Appends `line` and a newline to `path` (which exists) in one write. If the write fails
/// part-way (a full disk), the file is cut back to its length before: it never ends in
/// half a line.
pub fn append_line(path: &Path, line: &str) -> Result<()> {
    let mut file = std::fs::OpenOptions::new().append(true).open(path).map_err(|e| write_error(path, "cannot append to", &e))?;
    let before = file.metadata().map_err(|e| write_error(path, "cannot append to", &e))?.len();
    file.write_all(format!("{line}\n").as_bytes()).map_err(|e| {
        let _ = file.set_len(before);
        write_error(path, "cannot append to", &e)
    })
}

/// Writes `bytes` to `path` atomically (temporary file, sync, rename).
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomically_with(path, |w| w.write_all(bytes))
}

/// Streams into `path` atomically: `fill` writes through a buffered writer (which seeks
/// too, for the EXR encoder) into a temporary file beside `path`, which is synced and
/// renamed over `path` once `fill` succeeds. On any failure the temporary file is
/// removed and `path` is untouched.
pub fn write_atomically_with(path: &Path, fill: impl FnOnce(&mut BufWriter<std::fs::File>) -> std::io::Result<()>) -> Result<()> {
    let tmp = temporary_for(path);
    let result = (|| -> std::io::Result<()> {
        let file = std::fs::File::create(&tmp)?;
        let mut writer = BufWriter::with_capacity(1 << 20, file);
        fill(&mut writer)?;
        let file = writer.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    result.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        write_error(path, "cannot write", &e)
    })
}

/// Opens the input file `path` (a `what`, e.g. "mesh"), with an error that says what is
/// wrong: missing, a folder, or unreadable.
pub fn open(path: &Path, what: &str) -> Result<std::fs::File> {
    if path.is_dir() {
        return Err(Error::file(path, format!("is a folder; expected a {what} file")));
    }
    std::fs::File::open(path).map_err(|e| Error::file(path, format!("cannot read the {what}: {e}")))
}

/// Reads the input file `path` (a `what`) whole; errors as [`open`].
pub fn read_bytes(path: &Path, what: &str) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    std::io::Read::read_to_end(&mut open(path, what)?, &mut bytes).map_err(|e| Error::file(path, format!("cannot read the {what}: {e}")))?;
    Ok(bytes)
}

/// Reads the file `path` (a `what`) that another file names (a material library, a
/// dataset's view): only a regular file, and no more than its size, so that a name that
/// leads to a device or a pipe (`/dev/zero`, through a link) neither hangs nor exhausts
/// memory. Errors as [`open`].
pub fn read_regular(path: &Path, what: &str) -> Result<Vec<u8>> {
    let file = open(path, what)?;
    let size = file.metadata().map_err(|e| Error::file(path, format!("cannot read the {what}: {e}")))?;
    if !size.is_file() {
        return Err(Error::file(path, format!("is not a regular file (a device, a pipe or a socket); expected a {what} file")));
    }
    let mut bytes = Vec::new();
    std::io::Read::read_to_end(&mut std::io::Read::take(file, size.len()), &mut bytes).map_err(|e| Error::file(path, format!("cannot read the {what}: {e}")))?;
    Ok(bytes)
}

/// Whether `name`, a path that a file gives for another beside it (a material library,
/// a dataset's view file, a golden case's array), stays inside that file's folder:
/// relative, without `..`. A file from elsewhere must not point mvrefine at other files
/// of the machine.
pub fn is_inside(name: &str) -> bool {
    use std::path::Component;
    let components = || Path::new(name).components();
    components().all(|c| matches!(c, Component::Normal(_) | Component::CurDir)) && components().any(|c| matches!(c, Component::Normal(_)))
}

/// Reads the text file `path` (a `what`) whole; errors as [`open`], and names the first
/// byte that is not UTF-8.
pub fn read_text(path: &Path, what: &str) -> Result<String> {
    String::from_utf8(read_bytes(path, what)?).map_err(|e| {
        let at = e.utf8_error().valid_up_to();
        let line = e.as_bytes()[..at].iter().filter(|&&b| b == b'\n').count() + 1;
        Error::file(path, format!("line {line}: not UTF-8 text (byte {at}); expected a {what} text file"))
    })
}

/// How files that ship (checkpoint metadata, tables) name a folder they were made from:
/// an absolute path by its last component, which names no machine; anything else as it is.
pub fn shipped_name(path: &str) -> String {
    let p = Path::new(path);
    match p.file_name() {
        Some(name) if p.is_absolute() => name.to_string_lossy().into_owned(),
        _ => path.to_string(),
    }
}

/// `path` as a file written into `dir` names it: relative to `dir` (both made absolute
/// against the working folder first), so that the file names no path of the machine and
/// moves with its folder; `path` as it is where no relative path exists.
pub fn relative_to(dir: &Path, path: &Path) -> PathBuf {
    let (Ok(dir), Ok(absolute)) = (std::path::absolute(dir), std::path::absolute(path)) else { return path.to_path_buf() };
    pathdiff::diff_paths(absolute, dir).unwrap_or_else(|| path.to_path_buf())
}

/// `text` quoted for an error message, cut to its first 80 characters: an error never
/// repeats a huge input line.
pub fn excerpt(text: &str) -> String {
    const MAX: usize = 80;
    match text.char_indices().nth(MAX) {
        None => format!("{text:?}"),
        Some((cut, _)) => format!("{:?}… ({} bytes in all)", &text[..cut], text.len()),
    }
}

/// Names from the input for an error message: the first 8, each an [`excerpt`], then
/// how many more there are.
pub fn excerpt_list(names: &[&str]) -> String {
    const SHOWN: usize = 8;
    let mut s: Vec<String> = names.iter().take(SHOWN).map(|n| excerpt(n)).collect();
    if names.len() > SHOWN {
        s.push(format!("and {} more", names.len() - SHOWN));
    }
    s.join(", ")
}

/// Checks that `path` can be written as an output file before any work starts: its
/// folder exists and it is not itself a folder.
pub fn check_output_file(path: &Path) -> Result<()> {
    if path.is_dir() {
        return Err(Error::file(path, "is a folder; expected the name of a file to write"));
    }
    let parent = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    if !parent.is_dir() {
        return Err(Error::file(path, format!("cannot write here: the folder {} does not exist", parent.display())));
    }
    Ok(())
}

/// Checks that `dir` can be an output folder: it is a folder or does not exist yet,
/// and its parent exists (so a typo in a path is not silently created).
pub fn check_output_dir(dir: &Path) -> Result<()> {
    if dir.exists() && !dir.is_dir() {
        return Err(Error::file(dir, "is a file; expected an output folder"));
    }
    if !dir.exists() {
        let parent = dir.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        if !parent.is_dir() {
            return Err(Error::file(dir, format!("cannot create this folder: its parent {} does not exist", parent.display())));
        }
    }
    Ok(())
}

/// The name of the lock file [`FolderLock`] leaves in a folder.
pub const LOCK_FILE: &str = ".mvrefine.lock";

/// An exclusive lock on an output folder, held while a command writes into it: a second
/// process pointed at the same folder gets an error that says so instead of mixing its
/// files with the first's. The lock is the OS's (released when the process ends, even
/// by SIGKILL); the file `.mvrefine.lock` stays behind, empty.
pub struct FolderLock {
    _file: std::fs::File,
}

impl FolderLock {
    /// Creates `dir` if missing and locks it, or fails naming the folder.
    pub fn acquire(dir: &Path) -> Result<FolderLock> {
        check_output_dir(dir)?;
        create_dir_all(dir)?;
        let path = dir.join(LOCK_FILE);
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| write_error(&path, "cannot create the lock file", &e))?;
        match fs4::fs_std::FileExt::try_lock_exclusive(&file) {
            Ok(true) => {
                // No other process writes here now: temporaries are what killed runs left.
                remove_stale_temporaries(dir);
                Ok(FolderLock { _file: file })
            }
            Ok(false) => Err(Error::file(dir, "another mvrefine process is writing into this folder (it holds .mvrefine.lock); wait for it to finish or choose another folder")),
            Err(e) => Err(Error::file(&path, format!("cannot lock: {e}"))),
        }
    }
}

/// Removes the temporary files of [`write_atomically`] (`.NAME.tmpPID`) that a killed
/// process left in `dir` and its immediate subfolders.
fn remove_stale_temporaries(dir: &Path) {
    let is_temporary = |name: &str| name.starts_with('.') && name.rsplit_once(".tmp").is_some_and(|(_, pid)| pid.chars().all(|c| c.is_ascii_digit()));
    let entries = |d: &Path| std::fs::read_dir(d).into_iter().flatten().flatten().collect::<Vec<_>>();
    for entry in entries(dir) {
        let path = entry.path();
        let folders = if path.is_dir() { entries(&path) } else { vec![entry] };
        for e in folders {
            if e.path().is_file() && is_temporary(&e.file_name().to_string_lossy()) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

/// A fresh folder under the system's temporary folder, removed with its contents when
/// dropped: scratch space for tests and tools.
pub struct ScratchDir {
    path: PathBuf,
}

impl ScratchDir {
    /// Creates `mvrefine-<tag>-<process>-<n>` in the temporary folder.
    pub fn new(tag: &str) -> Result<ScratchDir> {
        static COUNT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = COUNT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let path = std::env::temp_dir().join(format!("mvrefine-{tag}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&path);
        create_dir_all(&path)?;
        Ok(ScratchDir { path })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes `bytes` to the file `name` inside the folder and returns its path.
    pub fn write(&self, name: &str, bytes: impl AsRef<[u8]>) -> Result<PathBuf> {
        let p = self.path.join(name);
        std::fs::write(&p, bytes).map_err(|e| write_error(&p, "cannot write", &e))?;
        Ok(p)
    }
}

impl Drop for ScratchDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_names_name_no_machine() {
        assert_eq!(shipped_name("/srv/runs/table2/data/views"), "views");
        assert_eq!(shipped_name("data/views"), "data/views");
        assert_eq!(shipped_name("views"), "views");
        let cwd = std::env::current_dir().unwrap();
        assert_eq!(relative_to(&cwd.join("runs/a"), &cwd.join("data/views")), Path::new("../../data/views"));
        assert_eq!(relative_to(Path::new("runs/a"), Path::new("runs/a/lq.obj")), Path::new("lq.obj"), "relative inputs against the working folder");
    }

    #[test]
    fn a_full_disk_is_said_plainly_and_names_the_file() {
        let enospc = || std::io::Error::from_raw_os_error(28);
        for e in [enospc(), std::io::Error::other(enospc()), std::io::Error::from(std::io::ErrorKind::StorageFull)] {
            let message = write_error(Path::new("run/last.safetensors"), "cannot write", &e).to_string();
            assert!(message.starts_with("run/last.safetensors: cannot write: no space left on device;"), "{message}");
        }
        let other = write_error(Path::new("a.txt"), "cannot write", &std::io::Error::from(std::io::ErrorKind::PermissionDenied)).to_string();
        assert!(other.starts_with("a.txt: cannot write: ") && !other.contains("no space"), "{other}");
        // The OS's own: /dev/full fails every write with ENOSPC.
        if Path::new("/dev/full").exists() {
            let e = append_line(Path::new("/dev/full"), "1,2,3").unwrap_err().to_string();
            assert!(e.starts_with("/dev/full: cannot append to: no space left on device"), "{e}");
        }
    }

    #[test]
    fn lines_are_appended_whole() {
        let scratch = ScratchDir::new("append").unwrap();
        let path = scratch.write("m.csv", "step,loss\n").unwrap();
        append_line(&path, "1,0.5").unwrap();
        append_line(&path, "2,0.25").unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "step,loss\n1,0.5\n2,0.25\n");
        assert!(append_line(&scratch.path().join("missing.csv"), "1").unwrap_err().to_string().contains("missing.csv: cannot append to"));
    }

    #[test]
    fn paths_inside_a_folder() {
        for inside in ["a.mtl", "./a.mtl", "sub/a.mtl", "views/000000_left_p0.lq.exr"] {
            assert!(is_inside(inside), "{inside}");
        }
        for outside in ["", ".", "/etc/passwd", "../a.mtl", "sub/../../a.mtl", "sub/..", "/dev/zero"] {
            assert!(!is_inside(outside), "{outside}");
        }
    }

    #[test]
    fn only_regular_files_are_read_as_named_files() {
        let e = read_regular(Path::new("/dev/zero"), "material library").unwrap_err().to_string();
        assert!(e.contains("/dev/zero: is not a regular file"), "{e}");
        let scratch = ScratchDir::new("regular").unwrap();
        assert_eq!(read_regular(&scratch.write("a.mtl", "newmtl a\n").unwrap(), "material library").unwrap(), b"newmtl a\n");
    }

    #[test]
    fn writes_and_replaces_atomically() {
        let scratch = ScratchDir::new("files").unwrap();
        let dir = scratch.path().to_path_buf();
        let path = dir.join("a.txt");
        write_atomically(&path, b"one").unwrap();
        write_atomically_with(&path, |w| w.write_all(b"two")).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
        // A failing fill leaves the old content and no temporary file.
        let err = write_atomically_with(&path, |_| Err(std::io::Error::other("boom"))).unwrap_err();
        assert!(err.to_string().contains("a.txt"), "{err}");
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
        drop(scratch);
        assert!(!dir.exists());
    }
}
