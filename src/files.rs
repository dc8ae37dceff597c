//! File helpers shared by every part that writes results: writes go to a temporary file
//! beside the target, are synced, then renamed over it, so a crash never leaves a
//! half-written file under the final name.

use crate::error::{Error, Result};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// The temporary name `path` is written under before the rename (for writers that
/// need a file of their own, like the EXR encoder, which seeks).
pub fn temporary_beside(path: &Path) -> PathBuf {
    path.with_file_name(format!(
        ".{}.tmp{}",
        path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
        std::process::id()
    ))
}

/// Writes `bytes` to `path` atomically (temporary file, sync, rename).
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomically_with(path, |w| w.write_all(bytes))
}

/// Streams into `path` atomically: `fill` writes through a buffered writer into a
/// temporary file beside `path`, which is synced and renamed over `path` once `fill`
/// succeeds. On any failure the temporary file is removed and `path` is untouched.
pub fn write_atomically_with(path: &Path, fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>) -> Result<()> {
    let tmp = temporary_beside(path);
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
        Error::file(path, format!("cannot write: {e}"))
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

/// Reads the text file `path` (a `what`) whole; errors as [`open`], and names the first
/// byte that is not UTF-8.
pub fn read_text(path: &Path, what: &str) -> Result<String> {
    String::from_utf8(read_bytes(path, what)?).map_err(|e| {
        let at = e.utf8_error().valid_up_to();
        let line = e.as_bytes()[..at].iter().filter(|&&b| b == b'\n').count() + 1;
        Error::file(path, format!("line {line}: not UTF-8 text (byte {at}); expected a {what} text file"))
    })
}

/// `text` quoted for an error message, cut to its first 80 characters: an error never
/// repeats a huge input line.
/// How files that ship (checkpoint metadata, tables) name a folder they were made from:
/// an absolute path by its last component, which names no machine; anything else as it is.
pub fn shipped_name(path: &str) -> String {
    let p = Path::new(path);
    match p.file_name() {
        Some(name) if p.is_absolute() => name.to_string_lossy().into_owned(),
        _ => path.to_string(),
    }
}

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
        std::fs::create_dir_all(dir).map_err(|e| Error::file(dir, format!("cannot create the output folder: {e}")))?;
        let path = dir.join(LOCK_FILE);
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| Error::file(&path, format!("cannot create the lock file: {e}")))?;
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
        std::fs::create_dir_all(&path).map_err(|e| Error::file(&path, format!("cannot create a scratch folder: {e}")))?;
        Ok(ScratchDir { path })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes `bytes` to the file `name` inside the folder and returns its path.
    pub fn write(&self, name: &str, bytes: impl AsRef<[u8]>) -> Result<PathBuf> {
        let p = self.path.join(name);
        std::fs::write(&p, bytes).map_err(|e| Error::file(&p, format!("cannot write: {e}")))?;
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
        assert_eq!(shipped_name("/work/results/table2/data/views"), "views");
        assert_eq!(shipped_name("data/views"), "data/views");
        assert_eq!(shipped_name("views"), "views");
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
