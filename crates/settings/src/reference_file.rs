//! Reading a `file` reference's CSV (`[scenario.reference] kind = "file"`): a header row, then one
//! row per point; the time column and the position column are picked by header name, so a
//! recorder's CSV works as it is (`column = "x_d_m"`). Lines starting with `#` are comments.
//!
//! Every refusal names the file and the line: a cell that is not a number, a time that is not
//! finite or does not increase, a position that is not finite, a gap between rows larger than the
//! limit, too few rows, a file larger than [`MAX_FILE_BYTES`] or with more than [`MAX_POINTS`]
//! rows. It reads only the file it is given, and only when the configuration is loaded or a
//! parameter set is validated (never during a run); a file whose size and modification time have
//! not changed is not read again ([`read`] keeps what it read).

use std::path::{Path, PathBuf};
use std::sync::{Mutex, PoisonError};
use std::time::SystemTime;

/// The largest reference file read, in bytes (64 MiB: over a million rows of a recorder's CSV).
pub const MAX_FILE_BYTES: u64 = 64 << 20;

/// The most rows a reference file may have (2^21: 210 s of rows at 10 kHz).
pub const MAX_POINTS: usize = 1 << 21;

/// Files kept by [`read`] (the oldest is dropped beyond this).
const CACHED_FILES: usize = 32;

/// The points of a reference file, times relative to its first row.
#[derive(Debug, Clone, PartialEq)]
pub struct Points {
    pub times_s: Vec<f64>,
    /// Positions in m (the column's unit applied).
    pub positions_m: Vec<f64>,
}

/// What to read from a reference file.
#[derive(Debug, Clone, PartialEq)]
pub struct FileSpec<'a> {
    pub time_column: &'a str,
    pub column: &'a str,
    /// m per unit of the position column.
    pub scale_m: f64,
    pub max_gap_s: f64,
    pub min_points: usize,
}

/// What identifies one read: the file, its size and modification time, and the spec's fields.
type CacheKey = (PathBuf, u64, Option<SystemTime>, String, String, u64, u64, usize);

static CACHE: Mutex<Vec<(CacheKey, Result<Points, String>)>> = Mutex::new(Vec::new());

/// Read `path` as `spec` says; the error is a sentence naming the file and the line. A file
/// read before with the same spec, size and modification time is not read again (every live
/// parameter set validates the whole configuration, scenarios included). The flag says whether
/// it was read now.
pub fn read_cached(path: &Path, spec: &FileSpec<'_>) -> (Result<Points, String>, bool) {
    let meta = match std::fs::metadata(path) {
        Ok(m) => m,
        Err(e) => return (Err(format!("cannot read {}: {e}", path.display())), true),
    };
    if meta.len() > MAX_FILE_BYTES {
        return (Err(format!("{}: {} bytes, more than the {MAX_FILE_BYTES} a reference file may have", path.display(), meta.len())), true);
    }
    let key: CacheKey = (
        path.to_path_buf(),
        meta.len(),
        meta.modified().ok(),
        spec.time_column.to_owned(),
        spec.column.to_owned(),
        spec.scale_m.to_bits(),
        spec.max_gap_s.to_bits(),
        spec.min_points,
    );
    if let Some((_, hit)) = CACHE.lock().unwrap_or_else(PoisonError::into_inner).iter().find(|(k, _)| *k == key) {
        return (hit.clone(), false);
    }
    let result = read_file(path, spec);
    let mut cache = CACHE.lock().unwrap_or_else(PoisonError::into_inner);
    cache.retain(|(k, _)| k.0 != key.0);
    if cache.len() >= CACHED_FILES {
        drop(cache.remove(0));
    }
    cache.push((key, result.clone()));
    (result, true)
}

/// [`read_cached`]'s points.
pub fn read(path: &Path, spec: &FileSpec<'_>) -> Result<Points, String> {
    read_cached(path, spec).0
}

fn read_file(path: &Path, spec: &FileSpec<'_>) -> Result<Points, String> {
    let shown = path.display();
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .comment(Some(b'#'))
        .trim(csv::Trim::All)
        .from_path(path)
        .map_err(|e| format!("cannot read {shown}: {e}"))?;
    let headers = reader.headers().map_err(|e| format!("{shown}: cannot read the header row: {e}"))?.clone();
    let find = |name: &str| {
        headers.iter().position(|h| h == name).ok_or_else(|| {
            let found: Vec<&str> = headers.iter().collect();
            format!("{shown}: no column \"{name}\" in the header row (it has: {})", found.join(", "))
        })
    };
    let (time_at, position_at) = (find(spec.time_column)?, find(spec.column)?);
    let mut points = Points { times_s: Vec::new(), positions_m: Vec::new() };
    let mut previous: Option<(f64, u64)> = None;
    let mut first_s = 0.0;
    for record in reader.records() {
        let record = record.map_err(|e| match e.position() {
            Some(p) => format!("{shown} line {}: {e}", p.line()),
            None => format!("{shown}: {e}"),
        })?;
        let line = record.position().map_or(0, csv::Position::line);
        let cell = |at: usize, name: &str| -> Result<f64, String> {
            let text = record.get(at).unwrap_or("");
            text.parse::<f64>().map_err(|_| format!("{shown} line {line}: {name} \"{text}\" is not a number"))
        };
        let t_s = cell(time_at, spec.time_column)?;
        let x = cell(position_at, spec.column)?;
        if !t_s.is_finite() {
            return Err(format!("{shown} line {line}: {} {t_s} is not a finite time", spec.time_column));
        }
        if !x.is_finite() {
            return Err(format!("{shown} line {line}: {} is {x}, not a finite position", spec.column));
        }
        match previous {
            None => first_s = t_s,
            Some((p, p_line)) if t_s <= p => {
                return Err(format!(
                    "{shown} line {line}: time {t_s} s is not after line {p_line}'s {p} s (times must increase; a recording of several runs needs one run's rows)"
                ));
            }
            Some((p, p_line)) if t_s - p > spec.max_gap_s => {
                return Err(format!(
                    "{shown} line {line}: a gap of {} s after line {p_line} is larger than max_gap_s = {} s",
                    t_s - p,
                    spec.max_gap_s
                ));
            }
            Some(_) => {}
        }
        previous = Some((t_s, line));
        if points.times_s.len() >= MAX_POINTS {
            return Err(format!("{shown} line {line}: more than the {MAX_POINTS} rows a reference file may have"));
        }
        points.times_s.push(t_s - first_s);
        points.positions_m.push(x * spec.scale_m);
    }
    if points.times_s.len() < spec.min_points {
        return Err(format!("{shown}: {} data rows, at least {} are needed", points.times_s.len(), spec.min_points));
    }
    Ok(points)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> FileSpec<'static> {
        FileSpec { time_column: "t_s", column: "x_m", scale_m: 1.0, max_gap_s: 0.01, min_points: 8 }
    }

    fn file(text: &str) -> tempfile::NamedTempFile {
        let f = tempfile::NamedTempFile::new().unwrap();
        std::fs::write(f.path(), text).unwrap();
        f
    }

    fn good_rows(n: usize) -> String {
        (0..n).map(|i| format!("{},{}\n", 0.5 + i as f64 * 1e-3, i as f64 * 1e-9)).collect()
    }

    #[test]
    fn reads_the_named_columns_relative_to_the_first_time() {
        let f = file(&format!(
            "# made by hand\nx_m,t_s\n{}",
            (0..10).map(|i| format!("{}e-9, {}\n", i, 2.0 + i as f64 * 0.001)).collect::<String>()
        ));
        let p = read(f.path(), &spec()).unwrap();
        assert_eq!(p.times_s.len(), 10);
        assert_eq!(p.times_s[0], 0.0);
        assert!((p.times_s[9] - 0.009).abs() < 1e-12 && p.positions_m[9] == 9e-9);
        let um = read(f.path(), &FileSpec { scale_m: 1e-6, ..spec() }).unwrap();
        assert!((um.positions_m[9] - 9e-15).abs() < 1e-27);
    }

    #[test]
    fn every_refusal_names_the_line() {
        let cases = [
            (format!("t_s,x_m\n{}0.6,abc\n", good_rows(8)), "line 10: x_m \"abc\" is not a number"),
            (format!("t_s,x_m\n{}0.6,NaN\n", good_rows(8)), "line 10: x_m is NaN, not a finite position"),
            (format!("t_s,x_m\n{}inf,0\n", good_rows(8)), "line 10: t_s inf is not a finite time"),
            (format!("t_s,x_m\n{}0.503,0\n", good_rows(8)), "line 10: time 0.503 s is not after line 9's 0.507 s"),
            (format!("t_s,x_m\n{}0.6,0\n", good_rows(8)), "line 10: a gap of"),
            (format!("t_s,x_m\n{}", good_rows(5)), "5 data rows, at least 8 are needed"),
            (format!("time,x_m\n{}", good_rows(9)), "no column \"t_s\" in the header row (it has: time, x_m)"),
            (format!("t_s,x_m\n{}0.6\n", good_rows(8)), "line 10"),
        ];
        for (text, want) in cases {
            let f = file(&text);
            let e = read(f.path(), &spec()).unwrap_err();
            assert!(e.contains(want) && e.contains(&f.path().display().to_string()), "{e}\n(wanted {want})");
        }
        let missing = read(Path::new("/nonexistent/ref.csv"), &spec()).unwrap_err();
        assert!(missing.contains("cannot read /nonexistent/ref.csv"), "{missing}");
    }

    #[test]
    fn a_file_is_read_once_per_content_and_again_when_it_changes() {
        let f = file(&format!("t_s,x_m\n{}", good_rows(10)));
        let (first, fresh) = read_cached(f.path(), &spec());
        assert!(first.is_ok() && fresh, "{first:?}");
        let (again, fresh) = read_cached(f.path(), &spec());
        assert!(!fresh, "the same file, unchanged, is not read again");
        assert_eq!(again, first);
        // A change of size (a row more) is read again.
        std::fs::write(f.path(), format!("t_s,x_m\n{}", good_rows(11))).unwrap();
        let (changed, fresh) = read_cached(f.path(), &spec());
        assert!(fresh);
        assert_eq!(changed.unwrap().times_s.len(), 11);
        // Another spec of the same file is its own read.
        let other = FileSpec { min_points: 9, ..spec() };
        assert!(read_cached(f.path(), &other).1);
    }

    #[test]
    fn a_file_beyond_the_size_bound_is_refused_unread() {
        let f = tempfile::NamedTempFile::new().unwrap();
        f.as_file().set_len(MAX_FILE_BYTES + 1).unwrap();
        let e = read(f.path(), &spec()).unwrap_err();
        assert!(e.contains("more than the") && e.contains(&f.path().display().to_string()), "{e}");
    }
}
