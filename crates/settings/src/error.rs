//! Configuration errors: each names the file, the line, the key and the reason.
//!
//! Built from serde/TOML errors (syntax, unknown key, wrong type, missing key) and from validation
//! problems; rendered like a compiler diagnostic. Never panics on odd input.

use crate::location::{KeyPath, SourceMap};
use std::fmt;
use std::path::{Path, PathBuf};

/// One thing wrong with a value, found by validation.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    /// Where, as a key path.
    pub key: KeyPath,
    /// What is wrong and what would be right.
    pub message: String,
}

/// A problem placed in the file.
#[derive(Debug, Clone, PartialEq)]
pub struct Located {
    /// The key path (`scenario[1].duration_s`), when known.
    pub key: Option<String>,
    /// 1-based line and column, when known.
    pub line: Option<usize>,
    pub column: Option<usize>,
    /// The text of that line.
    pub line_text: Option<String>,
    pub message: String,
}

/// Why a configuration cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file is missing or unreadable.
    /// (`cause` is not an error *source*: the message already says it, and chains would repeat it.)
    #[error("cannot read configuration file {}: {cause}", path.display())]
    Read { path: PathBuf, cause: std::io::Error },
    /// The file is not UTF-8 text (TOML must be): where the first bad byte is.
    #[error("{}:{line}:{column}: the configuration file is not valid UTF-8 (byte 0x{byte:02x}); save it as UTF-8", path.display())]
    NotUtf8 { path: PathBuf, line: usize, column: usize, byte: u8 },
    /// The text is not valid TOML, or does not have the expected keys and types.
    #[error("{}", render(path, std::slice::from_ref(problem.as_ref())))]
    Parse { path: PathBuf, problem: Box<Located> },
    /// Keys have values out of range or inconsistent with each other (all of them are listed).
    #[error("{}", render(path, problems))]
    Invalid { path: PathBuf, problems: Vec<Located> },
}

impl ConfigError {
    pub(crate) fn from_toml(path: &Path, map: &SourceMap, err: &toml::de::Error) -> Self {
        let mut message = err.message().trim().to_owned();
        if message.is_empty() {
            message = err.to_string();
        }
        let (line, column, line_text, key) = match err.span() {
            Some(span) => {
                let lc = map.line_col(span.start);
                // A missing field is reported at the start of the table that lacks it: name that
                // table (or the top level), not the first key that happens to start there.
                let mut path = map.path_at(span.start);
                if message.starts_with("missing field")
                    && let Some(p) = path.as_mut()
                {
                    p.0.pop();
                }
                let key = path.map(|p| p.to_string()).map(|k| if k.is_empty() { "(top level)".to_owned() } else { k });
                (Some(lc.line), Some(lc.column), map.line_text(lc.line).map(str::to_owned), key)
            }
            None => (None, None, None, None),
        };
        ConfigError::Parse { path: path.to_path_buf(), problem: Box::new(Located { key, line, column, line_text, message }) }
    }

    pub(crate) fn invalid(path: &Path, map: &SourceMap, problems: Vec<Problem>) -> Self {
        let located = problems
            .into_iter()
            .map(|p| {
                let span = map.span_of(&p.key);
                let lc = span.map(|s| map.line_col(s.start));
                Located {
                    key: Some(p.key.to_string()),
                    line: lc.map(|l| l.line),
                    column: lc.map(|l| l.column),
                    line_text: lc.and_then(|l| map.line_text(l.line)).map(str::to_owned),
                    message: p.message,
                }
            })
            .collect();
        ConfigError::Invalid { path: path.to_path_buf(), problems: located }
    }

    /// Every located problem (empty for a read error).
    pub fn problems(&self) -> &[Located] {
        match self {
            ConfigError::Read { .. } | ConfigError::NotUtf8 { .. } => &[],
            ConfigError::Parse { problem, .. } => std::slice::from_ref(problem.as_ref()),
            ConfigError::Invalid { problems, .. } => problems,
        }
    }
}

fn render(path: &Path, problems: &[Located]) -> String {
    struct R<'a>(&'a Path, &'a [Located]);
    impl fmt::Display for R<'_> {
        fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            for (i, p) in self.1.iter().enumerate() {
                if i > 0 {
                    writeln!(f)?;
                }
                write!(f, "{}", self.0.display())?;
                if let Some(line) = p.line {
                    write!(f, ":{line}")?;
                    if let Some(col) = p.column {
                        write!(f, ":{col}")?;
                    }
                }
                write!(f, ": ")?;
                if let Some(key) = &p.key {
                    write!(f, "key `{key}`: ")?;
                }
                write!(f, "{}", p.message)?;
                if let (Some(line), Some(text)) = (p.line, &p.line_text) {
                    write!(f, "\n{line:>5} | {text}")?;
                }
            }
            Ok(())
        }
    }
    R(path, problems).to_string()
}
