//! Where a key sits in the configuration text: key paths (`scenario[1].duration_s`) to lines and
//! back, so every error can name the file, the line and the key.
//!
//! Reads the text it is given; never changes it. Falls back to "no line" rather than failing when
//! the text does not parse.

use std::fmt;
use std::ops::Range;
use toml_edit::{Document, Item, Value};

/// One step of a key path.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Segment {
    Key(String),
    Index(usize),
}

/// A dotted key path such as `scenario[1].sine[0].frequency_hz`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct KeyPath(pub Vec<Segment>);

impl KeyPath {
    pub fn root() -> Self {
        Self(Vec::new())
    }

    /// This path extended by a key.
    pub fn key(&self, k: &str) -> Self {
        let mut v = self.0.clone();
        v.push(Segment::Key(k.to_owned()));
        Self(v)
    }

    /// This path extended by an array index.
    pub fn index(&self, i: usize) -> Self {
        let mut v = self.0.clone();
        v.push(Segment::Index(i));
        Self(v)
    }
}

impl fmt::Display for KeyPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, s) in self.0.iter().enumerate() {
            match s {
                Segment::Key(k) if i == 0 => write!(f, "{k}")?,
                Segment::Key(k) => write!(f, ".{k}")?,
                Segment::Index(n) => write!(f, "[{n}]")?,
            }
        }
        Ok(())
    }
}

/// A 1-based line and column.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LineCol {
    pub line: usize,
    pub column: usize,
}

/// The configuration text with its parsed layout.
pub struct SourceMap {
    text: String,
    doc: Option<Document<String>>,
}

enum Node<'a> {
    Table(&'a toml_edit::Table),
    Inline(&'a toml_edit::InlineTable),
    Tables(&'a toml_edit::ArrayOfTables),
    Array(&'a toml_edit::Array),
    Scalar(&'a Value),
}

impl<'a> Node<'a> {
    fn of_item(item: &'a Item) -> Option<Self> {
        match item {
            Item::Table(t) => Some(Node::Table(t)),
            Item::ArrayOfTables(a) => Some(Node::Tables(a)),
            Item::Value(v) => Some(Self::of_value(v)),
            Item::None => None,
        }
    }

    fn of_value(v: &'a Value) -> Self {
        match v {
            Value::InlineTable(t) => Node::Inline(t),
            Value::Array(a) => Node::Array(a),
            other => Node::Scalar(other),
        }
    }

    fn span(&self) -> Option<Range<usize>> {
        match self {
            Node::Table(t) => t.span(),
            Node::Inline(t) => t.span(),
            Node::Tables(a) => a.span(),
            Node::Array(a) => a.span(),
            Node::Scalar(v) => v.span(),
        }
    }

    /// Children with their segment, the key's span (for keyed children) and the child node.
    fn children(&self) -> Vec<(Segment, Option<Range<usize>>, Node<'a>)> {
        let mut out = Vec::new();
        match self {
            Node::Table(t) => {
                for (k, _) in t.iter() {
                    if let Some((key, item)) = t.get_key_value(k)
                        && let Some(node) = Node::of_item(item)
                    {
                        out.push((Segment::Key(k.to_owned()), key.span(), node));
                    }
                }
            }
            Node::Inline(t) => {
                for (k, _) in t.iter() {
                    if let Some((key, item)) = t.get_key_value(k)
                        && let Some(node) = Node::of_item(item)
                    {
                        out.push((Segment::Key(k.to_owned()), key.span(), node));
                    }
                }
            }
            Node::Tables(a) => {
                for (i, t) in a.iter().enumerate() {
                    out.push((Segment::Index(i), t.span(), Node::Table(t)));
                }
            }
            Node::Array(a) => {
                for (i, v) in a.iter().enumerate() {
                    out.push((Segment::Index(i), v.span(), Node::of_value(v)));
                }
            }
            Node::Scalar(_) => {}
        }
        out
    }
}

fn union(a: Option<Range<usize>>, b: Option<Range<usize>>) -> Option<Range<usize>> {
    match (a, b) {
        (Some(a), Some(b)) => Some(a.start.min(b.start)..a.end.max(b.end)),
        (a, b) => a.or(b),
    }
}

/// Depth-first: every (path, span) pair, where the span covers the key and, for values, the value.
fn collect(node: &Node<'_>, path: &KeyPath, out: &mut Vec<(KeyPath, Range<usize>)>) {
    for (segment, key_span, child) in node.children() {
        let child_path = KeyPath({
            let mut v = path.0.clone();
            v.push(segment);
            v
        });
        let value_span = match child {
            Node::Table(_) | Node::Tables(_) => None,
            ref other => other.span(),
        };
        if let Some(span) = union(key_span.clone(), value_span).or_else(|| child.span()) {
            out.push((child_path.clone(), span));
        }
        collect(&child, &child_path, out);
    }
}

impl SourceMap {
    pub fn new(text: &str) -> Self {
        Self { text: text.to_owned(), doc: Document::parse(text.to_owned()).ok() }
    }

    /// 1-based line and column of a byte offset.
    pub fn line_col(&self, offset: usize) -> LineCol {
        let offset = offset.min(self.text.len());
        let before = &self.text[..offset];
        let line = before.matches('\n').count() + 1;
        let column = before.rfind('\n').map_or(offset, |nl| offset - nl - 1) + 1;
        LineCol { line, column }
    }

    /// The text of a 1-based line.
    pub fn line_text(&self, line: usize) -> Option<&str> {
        self.text.lines().nth(line.checked_sub(1)?)
    }

    fn entries(&self) -> Vec<(KeyPath, Range<usize>)> {
        let mut out = Vec::new();
        if let Some(doc) = &self.doc {
            collect(&Node::Table(doc.as_table()), &KeyPath::root(), &mut out);
        }
        out
    }

    /// The span of the deepest existing prefix of `path`: the key itself when it exists, else the
    /// entry that should hold it.
    pub fn span_of(&self, path: &KeyPath) -> Option<Range<usize>> {
        let entries = self.entries();
        (1..=path.0.len()).rev().find_map(|n| {
            let prefix = KeyPath(path.0[..n].to_vec());
            entries.iter().find(|(p, _)| *p == prefix).map(|(_, s)| s.clone())
        })
    }

    /// The deepest key path whose entry contains byte `offset`, else the last entry that starts
    /// before it.
    pub fn path_at(&self, offset: usize) -> Option<KeyPath> {
        let entries = self.entries();
        let containing =
            entries.iter().filter(|(_, s)| s.start <= offset && offset < s.end.max(s.start + 1)).max_by_key(|(p, s)| (p.0.len(), s.start));
        containing
            .or_else(|| entries.iter().filter(|(_, s)| s.start <= offset).max_by_key(|(p, s)| (s.start, p.0.len())))
            .map(|(p, _)| p.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = "family = \"lab\"\n[controller]\nsample_rate_hz = 10000.0\n[controller.dob]\nbandwidth_hz = 600.0\n\n[[scenario]]\nname = \"a\"\nerror_window_s = [1.0, 3.0]\n[[scenario.sine]]\namplitude_um = 1.5\n\n[[scenario]]\nname = \"b\"\nmode = { frequency_hz = 1800.0 }\n";

    fn path(s: &[&str]) -> KeyPath {
        KeyPath(s.iter().map(|x| x.parse::<usize>().map(Segment::Index).unwrap_or_else(|_| Segment::Key(x.to_string()))).collect())
    }

    #[test]
    fn finds_lines_of_keys() {
        let map = SourceMap::new(TEXT);
        let line = |p: &[&str]| map.span_of(&path(p)).map(|s| map.line_col(s.start).line);
        assert_eq!(line(&["family"]), Some(1));
        assert_eq!(line(&["controller", "dob", "bandwidth_hz"]), Some(5));
        assert_eq!(line(&["scenario", "0", "error_window_s"]), Some(9));
        assert_eq!(line(&["scenario", "0", "sine", "0", "amplitude_um"]), Some(11));
        assert_eq!(line(&["scenario", "1", "name"]), Some(14));
        assert_eq!(line(&["scenario", "1", "mode", "frequency_hz"]), Some(15));
        // A missing key points at the nearest existing parent.
        assert_eq!(line(&["scenario", "1", "duration_s"]), Some(13));
    }

    #[test]
    fn finds_keys_of_offsets() {
        let map = SourceMap::new(TEXT);
        let offset = TEXT.find("1800").unwrap();
        assert_eq!(map.path_at(offset).unwrap().to_string(), "scenario[1].mode.frequency_hz");
        let offset = TEXT.find("600.0").unwrap();
        assert_eq!(map.path_at(offset).unwrap().to_string(), "controller.dob.bandwidth_hz");
    }

    #[test]
    fn line_and_column_are_one_based() {
        let map = SourceMap::new("a = 1\nbb = 2\n");
        assert_eq!(map.line_col(0), LineCol { line: 1, column: 1 });
        assert_eq!(map.line_col(8), LineCol { line: 2, column: 3 });
        assert_eq!(map.line_text(2), Some("bb = 2"));
    }
}
