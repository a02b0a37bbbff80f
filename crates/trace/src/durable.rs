//! Output files that survive a crash, a full disk or a read-only directory: what every writer of
//! the stack uses for the files it leaves behind.
//!
//! Two kinds of file, two rules:
//! - [`AppendFile`]: a file that grows while a process runs (`runs.csv`, a recording, a daemon
//!   trace). Bytes are staged in memory and handed to the file only as whole rows (lines, MCAP
//!   chunks): one positioned write per commit, at the length the file had after the last commit.
//!   A commit that fails (a full disk, an I/O error) cuts the file back to that length and drops
//!   the staged bytes, so the file never ends in part of a row and nothing is written twice when
//!   space returns (a `csv::Writer` keeps a partly written buffer and writes it again).
//!   [`StagedFile`] is the same for a writer that seeks back into what it has not committed
//!   (MCAP's chunk headers).
//! - [`AtomicFile`]: a file written whole (`model.toml`, a summary, a figure): written to a
//!   temporary file beside it, fsynced, renamed over the old one, the directory fsynced; a failure
//!   removes the temporary file and leaves the old file as it was.
//!
//! Every error is a [`FileError`]: the file that was not written, the OS error, and what is left.
//! Also [`csv_row`] (one CSV row, quoted where needed) and [`one_line`] (text from a user made
//! safe inside one line of a generated file). Never on the real-time thread: everything here does
//! I/O or allocates.

use std::fs::File;
use std::io::{self, Read, Seek, SeekFrom, Write};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

/// A file that was not (entirely) written: which, doing what, the OS error, and what is left.
#[derive(Debug, thiserror::Error)]
#[error("cannot {action} {}: {cause}{left}", path.display())]
pub struct FileError {
    pub path: PathBuf,
    /// "create", "write", "fsync", "rename into place", "read"…
    pub action: &'static str,
    pub cause: io::Error,
    /// What the file holds now (empty, or starting with "; ").
    pub left: String,
}

impl FileError {
    fn new(path: &Path, action: &'static str, cause: io::Error) -> Self {
        Self { path: path.to_owned(), action, cause, left: String::new() }
    }

    fn left(mut self, left: String) -> Self {
        self.left = left;
        self
    }

    /// As an `io::Error` of the same kind (for writers behind an `io::Write`), this message kept.
    pub fn into_io(self) -> io::Error {
        io::Error::new(self.cause.kind(), self)
    }
}

/// The directory of `path` ("." for a bare file name).
fn parent_of(path: &Path) -> &Path {
    path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."))
}

/// Fsync the directory `dir` (a rename or a new file is durable only then).
pub fn sync_dir(dir: &Path) -> Result<(), FileError> {
    File::open(dir).and_then(|d| d.sync_all()).map_err(|e| FileError::new(dir, "fsync the directory", e))
}

/// A file that grows by whole rows (see the module's comment).
pub struct AppendFile {
    file: File,
    path: PathBuf,
    /// What the file's records are called in messages ("row", "line").
    unit: &'static str,
    /// The file's length after the last commit: its last whole row ends here.
    committed_bytes: u64,
    /// Staged bytes, handed to the file by [`AppendFile::commit`].
    pending: Vec<u8>,
}

impl AppendFile {
    /// Create `path` (emptied if it exists); `unit` names its records in messages.
    pub fn create(path: &Path, unit: &'static str) -> Result<Self, FileError> {
        let file = File::create(path).map_err(|e| FileError::new(path, "create", e))?;
        Ok(Self { file, path: path.to_owned(), unit, committed_bytes: 0, pending: Vec::new() })
    }

    /// Open `path` to append to it (created if missing). A file that does not end with a newline
    /// (a power cut in a write) is cut back to its last whole line first: returns how many bytes
    /// were cut, for the log.
    pub fn open_append(path: &Path, unit: &'static str) -> Result<(Self, u64), FileError> {
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(path)
            .map_err(|e| FileError::new(path, "open", e))?;
        let len = file.metadata().map_err(|e| FileError::new(path, "read", e))?.len();
        let whole = last_line_end(&mut file, len).map_err(|e| FileError::new(path, "read", e))?;
        if whole < len {
            file.set_len(whole).map_err(|e| FileError::new(path, "cut back the torn last line of", e))?;
        }
        Ok((Self { file, path: path.to_owned(), unit, committed_bytes: whole, pending: Vec::new() }, len - whole))
    }

    /// The staged bytes: append whole rows here, then [`AppendFile::commit`].
    pub fn staged(&mut self) -> &mut Vec<u8> {
        &mut self.pending
    }

    /// Stage one CSV row (see [`csv_row`]).
    pub fn stage_row<S: AsRef<str>>(&mut self, fields: impl IntoIterator<Item = S>) {
        csv_row(&mut self.pending, fields);
    }

    /// Bytes staged and not yet committed.
    pub fn staged_bytes(&self) -> usize {
        self.pending.len()
    }

    /// The file's length after the last commit.
    pub fn committed_bytes(&self) -> u64 {
        self.committed_bytes
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Hand the staged bytes to the file in one positioned write. On failure the file is cut
    /// back to its last whole row, the staged bytes are dropped, and the error says both.
    pub fn commit(&mut self) -> Result<(), FileError> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let result = self.file.write_all_at(&self.pending, self.committed_bytes);
        let staged = self.pending.len();
        self.pending.clear();
        match result {
            Ok(()) => {
                self.committed_bytes += staged as u64;
                Ok(())
            }
            Err(cause) => {
                let left = match self.file.set_len(self.committed_bytes) {
                    Ok(()) => format!(
                        "; {staged} bytes not written, the file cut back to its last whole {} ({} bytes)",
                        self.unit, self.committed_bytes
                    ),
                    Err(e) => format!(
                        "; {staged} bytes not written, and cutting the file back to its last whole {} ({} bytes) failed too ({e}): it may end in part of one",
                        self.unit, self.committed_bytes
                    ),
                };
                Err(FileError::new(&self.path, "write", cause).left(left))
            }
        }
    }

    /// Commit, then fsync the file's data (what was committed survives a power cut).
    pub fn commit_and_sync(&mut self) -> Result<(), FileError> {
        self.commit()?;
        self.file.sync_data().map_err(|e| FileError::new(&self.path, "fsync", e))
    }
}

/// The length of `file` (of length `len`) up to and including its last newline (0 if none).
fn last_line_end(file: &mut File, len: u64) -> io::Result<u64> {
    const BLOCK: u64 = 64 * 1024;
    let mut end = len;
    let mut buf = vec![0u8; BLOCK as usize];
    while end > 0 {
        let start = end.saturating_sub(BLOCK);
        let n = (end - start) as usize;
        file.seek(SeekFrom::Start(start))?;
        file.read_exact(&mut buf[..n])?;
        if let Some(i) = buf[..n].iter().rposition(|&b| b == b'\n') {
            return Ok(start + i as u64 + 1);
        }
        end = start;
    }
    Ok(0)
}

/// An [`AppendFile`] behind `io::Write` that commits each time a line is complete: the file
/// only ever holds whole lines (the `.hlog` of a recording). `flush` commits the whole lines
/// staged; a line in progress stays staged.
pub struct LineFile(pub AppendFile);

impl Write for LineFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.0.staged().extend_from_slice(buf);
        if buf.contains(&b'\n') {
            // A failed commit drops everything staged (the line in progress too).
            self.commit_lines().map_err(FileError::into_io)?;
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        self.commit_lines().map_err(FileError::into_io)
    }
}

impl LineFile {
    /// Commit the staged bytes up to their last newline.
    fn commit_lines(&mut self) -> Result<(), FileError> {
        let staged = self.0.staged();
        let Some(i) = staged.iter().rposition(|&b| b == b'\n') else { return Ok(()) };
        let rest = staged.split_off(i + 1);
        let result = self.0.commit();
        if result.is_ok() {
            *self.0.staged() = rest;
        }
        result
    }

    /// Commit every whole line and fsync; a line never completed (after a failed write) is not
    /// written.
    pub fn finish(mut self) -> Result<(), FileError> {
        self.commit_lines()?;
        self.0.staged().clear();
        self.0.commit_and_sync()
    }
}

/// A file whose writer seeks back into what it has not committed yet (MCAP writes a chunk, then
/// its header before it): the bytes after the last commit live in memory, and `flush` hands them
/// to the file in one positioned write. A failed commit cuts the file back to the last commit and
/// refuses every later write (a chunk index written after a lost chunk would point at nothing).
pub struct StagedFile {
    file: File,
    path: PathBuf,
    committed_bytes: u64,
    tail: Vec<u8>,
    /// Absolute position of the next write.
    position: u64,
    failed: Option<String>,
}

impl StagedFile {
    pub fn create(path: &Path) -> Result<Self, FileError> {
        let file = File::create(path).map_err(|e| FileError::new(path, "create", e))?;
        Ok(Self { file, path: path.to_owned(), committed_bytes: 0, tail: Vec::new(), position: 0, failed: None })
    }

    /// The file's length after the last commit.
    pub fn committed_bytes(&self) -> u64 {
        self.committed_bytes
    }

    fn refused(&self) -> Option<io::Error> {
        self.failed
            .as_ref()
            .map(|why| io::Error::other(format!("{} is not written further after an earlier failure ({why})", self.path.display())))
    }

    /// Hand the bytes after the last commit to the file.
    pub fn commit(&mut self) -> Result<(), FileError> {
        if let Some(e) = self.refused() {
            return Err(FileError::new(&self.path, "write", e));
        }
        if self.tail.is_empty() {
            return Ok(());
        }
        match self.file.write_all_at(&self.tail, self.committed_bytes) {
            Ok(()) => {
                self.committed_bytes += self.tail.len() as u64;
                self.tail.clear();
                Ok(())
            }
            Err(cause) => {
                let lost = self.tail.len();
                self.tail.clear();
                let left = match self.file.set_len(self.committed_bytes) {
                    Ok(()) => {
                        format!("; {lost} bytes not written, the file cut back to its last whole chunk ({} bytes)", self.committed_bytes)
                    }
                    Err(e) => {
                        format!("; {lost} bytes not written, and cutting the file back to {} bytes failed too ({e})", self.committed_bytes)
                    }
                };
                self.failed = Some(cause.to_string());
                Err(FileError::new(&self.path, "write", cause).left(left))
            }
        }
    }

    /// Commit and fsync.
    pub fn commit_and_sync(&mut self) -> Result<(), FileError> {
        self.commit()?;
        self.file.sync_data().map_err(|e| FileError::new(&self.path, "fsync", e))
    }
}

impl Write for StagedFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        if let Some(e) = self.refused() {
            return Err(e);
        }
        let offset = self.position.checked_sub(self.committed_bytes).ok_or_else(|| {
            io::Error::other(format!(
                "{}: a write before the last commit (at {} of {})",
                self.path.display(),
                self.position,
                self.committed_bytes
            ))
        })? as usize;
        if self.tail.len() < offset + buf.len() {
            self.tail.resize(offset + buf.len(), 0);
        }
        self.tail[offset..offset + buf.len()].copy_from_slice(buf);
        self.position += buf.len() as u64;
        Ok(buf.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        self.commit().map_err(FileError::into_io)
    }
}

impl Seek for StagedFile {
    fn seek(&mut self, to: SeekFrom) -> io::Result<u64> {
        let end = self.committed_bytes + self.tail.len() as u64;
        let target = match to {
            SeekFrom::Start(n) => Some(n),
            SeekFrom::End(d) => end.checked_add_signed(d),
            SeekFrom::Current(d) => self.position.checked_add_signed(d),
        };
        match target {
            Some(t) if t >= self.committed_bytes => {
                self.position = t;
                Ok(t)
            }
            _ => Err(io::Error::new(io::ErrorKind::InvalidInput, format!("{}: a seek before the last commit", self.path.display()))),
        }
    }
}

/// A file written whole, replacing the old one only once complete (see the module's comment).
/// Dropped without [`AtomicFile::commit`], it removes its temporary file.
pub struct AtomicFile {
    path: PathBuf,
    tmp: PathBuf,
    file: Option<io::BufWriter<File>>,
}

/// The temporary file beside `path` that [`AtomicFile`] writes first: hidden, named after this
/// process, with `path`'s extension (a library that picks a format by it still does).
pub fn temp_path(path: &Path) -> PathBuf {
    let stem = path.file_stem().map_or_else(|| "output".into(), |n| n.to_string_lossy().into_owned());
    let name = match path.extension() {
        Some(ext) => format!(".{stem}.tmp-{}.{}", std::process::id(), ext.to_string_lossy()),
        None => format!(".{stem}.tmp-{}", std::process::id()),
    };
    parent_of(path).join(name)
}

impl AtomicFile {
    pub fn create(path: &Path) -> Result<Self, FileError> {
        let tmp = temp_path(path);
        let file =
            File::create(&tmp).map_err(|e| FileError::new(path, "create", e).left(format!(" (its temporary file {})", tmp.display())))?;
        Ok(Self { path: path.to_owned(), tmp, file: Some(io::BufWriter::with_capacity(1 << 16, file)) })
    }

    /// Flush, fsync, rename over the old file, fsync the directory.
    /// On failure the temporary file is removed and the old file is untouched.
    pub fn commit(mut self) -> Result<(), FileError> {
        let unchanged = || format!("; {} is left as it was", self.path.display());
        let mut w = self.file.take().expect("committed once");
        let written = (|| {
            w.flush().map_err(|e| FileError::new(&self.path, "write", e).left(unchanged()))?;
            let file = w.into_inner().map_err(|e| FileError::new(&self.path, "write", e.into_error()).left(unchanged()))?;
            file.sync_all().map_err(|e| FileError::new(&self.path, "fsync", e).left(unchanged()))
        })();
        if let Err(e) = written {
            let _ = std::fs::remove_file(&self.tmp);
            return Err(e);
        }
        install(&self.tmp, &self.path)
    }
}

/// Rename `tmp` (complete and fsynced) over `path` and fsync the directory; `tmp` is removed on failure.
fn install(tmp: &Path, path: &Path) -> Result<(), FileError> {
    if let Err(e) = std::fs::rename(tmp, path) {
        let _ = std::fs::remove_file(tmp);
        return Err(FileError::new(path, "rename into place", e).left(format!("; {} is left as it was", path.display())));
    }
    sync_dir(parent_of(path))
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.file.as_mut().expect("not committed").write(buf)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.file.as_mut().expect("not committed").flush()
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if self.file.take().is_some() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Write `path` whole through `fill` (temporary file, fsync, rename, fsync of the directory). On
/// any failure the temporary file is removed, the old file is untouched, and the error names
/// `path` and the OS error.
pub fn write_atomically_with(path: &Path, fill: impl FnOnce(&mut dyn Write) -> io::Result<()>) -> Result<(), FileError> {
    let mut f = AtomicFile::create(path)?;
    fill(&mut f).map_err(|e| FileError::new(path, "write", e).left(format!("; {} is left as it was", path.display())))?;
    f.commit()
}

/// Write `bytes` to `path` atomically (see [`write_atomically_with`]).
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), FileError> {
    write_atomically_with(path, |w| w.write_all(bytes))
}

/// A file another library writes by path (a figure): `draw` writes the temporary path it is
/// given, then it is fsynced and renamed over `path`. On failure the temporary file is removed.
pub fn replace_with<E: std::fmt::Display>(path: &Path, draw: impl FnOnce(&Path) -> Result<(), E>) -> Result<(), String> {
    let tmp = temp_path(path);
    let remove = |message: String| {
        let _ = std::fs::remove_file(&tmp);
        message
    };
    draw(&tmp).map_err(|e| remove(format!("cannot write {}: {e}; it is left as it was", path.display())))?;
    File::open(&tmp)
        .and_then(|f| f.sync_all())
        .map_err(|e| remove(FileError::new(path, "fsync", e).left(format!("; {} is left as it was", path.display())).to_string()))?;
    install(&tmp, path).map_err(|e| e.to_string())
}

/// Append one CSV row (and its newline) to `out`, quoting a field only where CSV needs it (a
/// comma, a quote, a CR or LF; a quote doubled), as the `csv` crate writes it: text from a user
/// stays one field of one row.
pub fn csv_row<S: AsRef<str>>(out: &mut Vec<u8>, fields: impl IntoIterator<Item = S>) {
    let mut n = 0usize;
    let mut last_empty = false;
    for f in fields {
        let f = f.as_ref().as_bytes();
        if n > 0 {
            out.push(b',');
        }
        if f.iter().any(|&b| matches!(b, b',' | b'"' | b'\r' | b'\n')) {
            out.push(b'"');
            for &b in f {
                if b == b'"' {
                    out.push(b'"');
                }
                out.push(b);
            }
            out.push(b'"');
        } else {
            out.extend_from_slice(f);
        }
        last_empty = f.is_empty();
        n += 1;
    }
    // A row of one empty field would be an empty line, which readers skip.
    if n == 1 && last_empty {
        out.extend_from_slice(b"\"\"");
    }
    out.push(b'\n');
}

/// `text` made safe inside one line of a generated file (a TOML or shell comment, a log line):
/// every control character (a newline, CR, tab, escape, DEL…) and every Unicode line or paragraph
/// separator is written as its Rust escape (`\n`, `\u{1b}`), and a backslash is doubled, so the
/// text can neither end the line nor be mistaken for an escape it did not contain.
pub fn one_line(text: &str) -> String {
    let mut s = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '\\' => s.push_str("\\\\"),
            c if c.is_control() || matches!(c, '\u{2028}' | '\u{2029}' | '\u{85}') => s.extend(c.escape_default()),
            c => s.push(c),
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_rows_read_back_as_the_same_fields() {
        let mut out = Vec::new();
        let fields = ["plain", "a,b", "say \"hi\"", "line\nbreak\r", "", "µm"];
        csv_row(&mut out, fields);
        csv_row(&mut out, [""]);
        let mut r = csv::ReaderBuilder::new().has_headers(false).flexible(true).from_reader(out.as_slice());
        let rows: Vec<csv::StringRecord> = r.records().map(Result::unwrap).collect();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].iter().collect::<Vec<_>>(), fields);
        assert_eq!(rows[1].iter().collect::<Vec<_>>(), [""]);
        // The csv crate writes the same bytes.
        let mut w = csv::WriterBuilder::new().flexible(true).from_writer(Vec::new());
        w.write_record(fields).unwrap();
        w.write_record([""]).unwrap();
        assert_eq!(w.into_inner().unwrap(), out);
    }

    #[test]
    fn one_line_text_cannot_end_the_line() {
        let hostile = "--label \"\n[model]\nx = 1\r\u{1b}[2J\u{2028}\\n";
        let safe = one_line(hostile);
        assert!(!safe.chars().any(|c| c.is_control() || c == '\u{2028}'), "{safe}");
        assert_eq!(safe, "--label \"\\n[model]\\nx = 1\\r\\u{1b}[2J\\u{2028}\\\\n");
        assert_eq!(one_line("galfenol identify --out lab/µ-stage"), "galfenol identify --out lab/µ-stage");
    }

    #[test]
    fn an_append_file_commits_whole_rows_and_cuts_a_torn_tail() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.csv");
        let mut f = AppendFile::create(&path, "row").unwrap();
        f.stage_row(["x", "y"]);
        f.commit().unwrap();
        f.stage_row(["1", "2"]);
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "x,y\n", "staged is not written");
        f.commit_and_sync().unwrap();
        drop(f);
        // A power cut in a write leaves a torn last line: reopening cuts it.
        let mut raw = std::fs::OpenOptions::new().append(true).open(&path).unwrap();
        raw.write_all(b"3,").unwrap();
        let (mut f, cut) = AppendFile::open_append(&path, "row").unwrap();
        assert_eq!(cut, 2);
        f.stage_row(["5", "6"]);
        f.commit().unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "x,y\n1,2\n5,6\n");
    }

    #[test]
    fn a_staged_file_takes_seeks_back_into_its_uncommitted_tail() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.bin");
        let mut f = StagedFile::create(&path).unwrap();
        f.write_all(b"head").unwrap();
        f.flush().unwrap();
        f.write_all(b"....body").unwrap();
        f.seek(SeekFrom::Start(4)).unwrap();
        f.write_all(b"LEN=").unwrap();
        f.seek(SeekFrom::End(0)).unwrap();
        assert!(f.seek(SeekFrom::Start(2)).is_err(), "before the last commit");
        assert_eq!(std::fs::read(&path).unwrap(), b"head");
        f.flush().unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"headLEN=body");
    }

    #[test]
    fn an_atomic_file_replaces_the_old_one_only_when_complete() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("model.toml");
        write_atomically(&path, b"old = 1\n").unwrap();
        let e = write_atomically_with(&path, |w| {
            w.write_all(b"new = ")?;
            Err(io::Error::other("the fill failed"))
        })
        .unwrap_err();
        assert!(e.to_string().contains("model.toml") && e.to_string().contains("the fill failed"), "{e}");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "old = 1\n");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "no temporary file left");
        write_atomically(&path, b"new = 2\n").unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "new = 2\n");
    }
}
