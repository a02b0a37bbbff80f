//! Every relative link in the documentation leads somewhere: README.md, CHANGELOG.md, every
//! `docs/*.md` and `config/README.md`. Each Markdown inline link `[text](target)` (and image) and
//! each reference definition `[label]: target` outside fenced code blocks and inline code is
//! checked: `http(s)://`, `mailto:` and other external targets are skipped; a relative target must
//! exist, relative to the file that links it; a `#anchor` must be the GitHub slug of a heading in
//! the target Markdown file (or in the same file for a bare `#anchor`). A failure lists every
//! broken link with its file and line.
//!
//! Standard library only, so that it also runs without cargo:
//! `rustc --edition 2024 --test tests/tests/doc_links.rs -o /tmp/doc_links && cd tests && /tmp/doc_links`.

use std::collections::HashMap;
use std::path::{Component, Path, PathBuf};

/// The repository root: the tests crate's parent. Under cargo the crate's manifest directory;
/// compiled by hand with rustc, the parent of the directory the binary runs in (`tests/`).
fn repo_root() -> PathBuf {
    let crate_dir = match option_env!("CARGO_MANIFEST_DIR") {
        Some(dir) => PathBuf::from(dir),
        None => std::env::current_dir().expect("current directory"),
    };
    normalize(&crate_dir.join(".."))
}

/// The documents whose links are checked, relative to the repository root.
fn documents(root: &Path) -> Vec<PathBuf> {
    let mut files = vec![PathBuf::from("README.md"), PathBuf::from("CHANGELOG.md")];
    let mut pages: Vec<PathBuf> = std::fs::read_dir(root.join("docs"))
        .unwrap_or_else(|e| panic!("{}: {e}", root.join("docs").display()))
        .map(|entry| entry.expect("docs/ entry").path())
        .filter(|path| path.extension().is_some_and(|ext| ext == "md"))
        .map(|path| PathBuf::from("docs").join(path.file_name().expect("file name")))
        .collect();
    pages.sort();
    files.extend(pages);
    files.push(PathBuf::from("config/README.md"));
    files
}

/// One link that leads nowhere.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Broken {
    /// The file that holds the link, as given to [`check`].
    file: PathBuf,
    /// 1-based line of the link.
    line: usize,
    /// The target as written.
    target: String,
    /// Why it is broken.
    reason: String,
}

impl std::fmt::Display for Broken {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}: ({}) {}", self.file.display(), self.line, self.target, self.reason)
    }
}

/// What the checker needs from the files: whether a path exists, and a Markdown file's text.
trait Files {
    fn exists(&self, path: &Path) -> bool;
    fn read(&self, path: &Path) -> Option<String>;
}

/// The real file system, paths relative to `root`.
struct Disk {
    root: PathBuf,
}

impl Files for Disk {
    fn exists(&self, path: &Path) -> bool {
        self.root.join(path).exists()
    }
    fn read(&self, path: &Path) -> Option<String> {
        std::fs::read_to_string(self.root.join(path)).ok()
    }
}

/// A link found in a document: its line and its target as written.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Link {
    line: usize,
    target: String,
}

/// Check every link of `documents` (paths relative to the root `files` answers for).
fn check(documents: &[PathBuf], files: &dyn Files) -> Vec<Broken> {
    let mut broken = Vec::new();
    let mut slugs_of: HashMap<PathBuf, Option<Vec<String>>> = HashMap::new();
    for document in documents {
        let Some(text) = files.read(document) else {
            broken.push(Broken { file: document.clone(), line: 0, target: String::new(), reason: "cannot read the document".into() });
            continue;
        };
        let dir = document.parent().unwrap_or(Path::new(""));
        for link in links(&text) {
            let target = link.target.trim();
            if is_external(target) {
                continue;
            }
            let (path_part, anchor) = match target.split_once('#') {
                Some((path, anchor)) => (path, Some(anchor)),
                None => (target, None),
            };
            let path_part = path_part.split_once('?').map_or(path_part, |(path, _)| path);
            let resolved = if path_part.is_empty() { document.clone() } else { normalize(&dir.join(percent_decode(path_part))) };
            let fail = |reason: String| Broken { file: document.clone(), line: link.line, target: link.target.clone(), reason };
            if resolved.components().next() == Some(Component::ParentDir) {
                broken.push(fail(format!("leads outside the repository ({})", resolved.display())));
                continue;
            }
            if !files.exists(&resolved) {
                broken.push(fail(format!("{} does not exist", resolved.display())));
                continue;
            }
            let Some(anchor) = anchor else { continue };
            if resolved.extension().is_none_or(|ext| ext != "md") {
                broken.push(fail(format!("an anchor into {}, which is not a Markdown file", resolved.display())));
                continue;
            }
            let slugs = slugs_of.entry(resolved.clone()).or_insert_with(|| files.read(&resolved).map(|text| heading_slugs(&text)));
            match slugs {
                None => broken.push(fail(format!("cannot read {}", resolved.display()))),
                Some(slugs) if !slugs.iter().any(|slug| slug == anchor) => {
                    broken.push(fail(format!("no heading of {} has the slug #{anchor}", resolved.display())))
                }
                Some(_) => {}
            }
        }
    }
    broken
}

/// A target that is not a file of the repository: a URL scheme (`https:`, `mailto:`, …) or a
/// protocol-relative `//host`.
fn is_external(target: &str) -> bool {
    if target.starts_with("//") {
        return true;
    }
    match target.split_once(':') {
        Some((scheme, _)) => {
            let mut chars = scheme.chars();
            chars.next().is_some_and(|c| c.is_ascii_alphabetic())
                && chars.all(|c| c.is_ascii_alphanumeric() || matches!(c, '+' | '-' | '.'))
        }
        None => false,
    }
}

/// `a/./b/../c` → `a/c`, lexically; a leading `..` that cannot be removed stays.
fn normalize(path: &Path) -> PathBuf {
    let mut out: Vec<Component> = Vec::new();
    for component in path.components() {
        match component {
            Component::CurDir => {}
            Component::ParentDir => match out.last() {
                Some(Component::Normal(_)) => {
                    out.pop();
                }
                Some(Component::RootDir | Component::Prefix(_)) => {}
                _ => out.push(component),
            },
            other => out.push(other),
        }
    }
    out.iter().collect()
}

/// `%20` and the like in a link's path.
fn percent_decode(text: &str) -> String {
    let bytes = text.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'%'
            && i + 2 < bytes.len()
            && let (Some(hi), Some(lo)) = ((bytes[i + 1] as char).to_digit(16), (bytes[i + 2] as char).to_digit(16))
        {
            out.push((hi * 16 + lo) as u8);
            i += 3;
            continue;
        }
        out.push(bytes[i]);
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// The lines of `text` outside fenced code blocks, with their 1-based numbers.
fn prose_lines(text: &str) -> Vec<(usize, &str)> {
    let mut out = Vec::new();
    let mut fence: Option<(char, usize)> = None;
    for (index, line) in text.lines().enumerate() {
        let trimmed = line.trim_start();
        let run = |c: char| trimmed.chars().take_while(|&x| x == c).count();
        match fence {
            Some((c, len)) => {
                if run(c) >= len && trimmed.trim_start_matches(c).trim().is_empty() {
                    fence = None;
                }
            }
            None => {
                let opening = ['`', '~'].into_iter().map(|c| (c, run(c))).find(|&(_, n)| n >= 3);
                match opening {
                    Some((c, n)) if !(c == '`' && trimmed[n..].contains('`')) => fence = Some((c, n)),
                    _ => out.push((index + 1, line)),
                }
            }
        }
    }
    out
}

/// The line with backslash escapes and inline code spans blanked out (same length in chars, so
/// that nothing inside them is taken for link syntax).
fn without_code(line: &str) -> String {
    let chars: Vec<char> = line.chars().collect();
    let mut out = chars.clone();
    let mut i = 0;
    while i < chars.len() {
        if chars[i] == '\\' && i + 1 < chars.len() && chars[i + 1].is_ascii_punctuation() {
            out[i] = ' ';
            out[i + 1] = ' ';
            i += 2;
            continue;
        }
        if chars[i] == '`' {
            let open = chars[i..].iter().take_while(|&&c| c == '`').count();
            // The closing run of exactly as many backticks.
            let mut j = i + open;
            let mut close = None;
            while j < chars.len() {
                if chars[j] == '`' {
                    let run = chars[j..].iter().take_while(|&&c| c == '`').count();
                    if run == open {
                        close = Some(j);
                        break;
                    }
                    j += run;
                } else {
                    j += 1;
                }
            }
            match close {
                Some(j) => {
                    for c in &mut out[i..j + open] {
                        *c = ' ';
                    }
                    i = j + open;
                }
                None => i += open,
            }
            continue;
        }
        i += 1;
    }
    out.into_iter().collect()
}

/// Every inline link (and image) target and every reference definition of a document.
fn links(text: &str) -> Vec<Link> {
    let mut out = Vec::new();
    for (number, line) in prose_lines(text) {
        let line = without_code(line);
        if let Some(target) = reference_definition(&line) {
            out.push(Link { line: number, target });
            continue;
        }
        let chars: Vec<char> = line.chars().collect();
        let mut depth = 0usize;
        let mut i = 0;
        while i < chars.len() {
            match chars[i] {
                '[' => depth += 1,
                ']' if depth > 0 => {
                    depth -= 1;
                    if chars.get(i + 1) == Some(&'(')
                        && let Some((target, end)) = inline_target(&chars, i + 2)
                    {
                        out.push(Link { line: number, target });
                        i = end;
                    }
                }
                _ => {}
            }
            i += 1;
        }
    }
    out
}

/// The target of an inline link whose `(` is just before `start`: `<target>` or a run without
/// spaces (balanced parentheses allowed), then an optional title. Returns it and the index of the
/// closing `)`.
fn inline_target(chars: &[char], start: usize) -> Option<(String, usize)> {
    let mut i = start;
    while chars.get(i).is_some_and(|c| *c == ' ') {
        i += 1;
    }
    let mut target = String::new();
    if chars.get(i) == Some(&'<') {
        i += 1;
        while let Some(&c) = chars.get(i) {
            i += 1;
            if c == '>' {
                break;
            }
            target.push(c);
        }
    } else {
        let mut depth = 0usize;
        while let Some(&c) = chars.get(i) {
            match c {
                '(' => depth += 1,
                ')' if depth == 0 => break,
                ')' => depth -= 1,
                ' ' => break,
                _ => {}
            }
            target.push(c);
            i += 1;
        }
    }
    // An optional title, then the closing parenthesis.
    while let Some(&c) = chars.get(i) {
        if c == ')' {
            return Some((target, i));
        }
        i += 1;
    }
    None
}

/// `[label]: target` (up to 3 spaces of indentation; not a footnote `[^1]:`).
fn reference_definition(line: &str) -> Option<String> {
    let indent = line.len() - line.trim_start_matches(' ').len();
    if indent > 3 {
        return None;
    }
    let rest = line.trim_start_matches(' ').strip_prefix('[')?;
    if rest.starts_with('^') {
        return None;
    }
    let close = rest.find("]:")?;
    if close == 0 || rest[..close].contains('[') || rest[..close].contains(']') {
        return None;
    }
    let target = rest[close + 2..].split_whitespace().next()?;
    Some(target.trim_start_matches('<').trim_end_matches('>').to_string())
}

/// The GitHub anchors of every heading (ATX `#` and setext) of a document, duplicates numbered.
fn heading_slugs(text: &str) -> Vec<String> {
    let mut seen: HashMap<String, usize> = HashMap::new();
    let mut out = Vec::new();
    let lines = prose_lines(text);
    for (k, &(number, line)) in lines.iter().enumerate() {
        let trimmed = line.trim_start();
        let indent = line.len() - trimmed.len();
        let hashes = trimmed.chars().take_while(|&c| c == '#').count();
        let heading = if indent <= 3 && (1..=6).contains(&hashes) && trimmed[hashes..].chars().next().is_none_or(|c| c == ' ' || c == '\t')
        {
            let content = trimmed[hashes..].trim();
            // A closing run of #s preceded by a space is not part of the heading.
            let content = match content.trim_end_matches('#') {
                stripped if stripped.is_empty() || stripped.ends_with(' ') => stripped.trim_end(),
                _ => content,
            };
            Some(content.to_string())
        } else {
            // Setext: this line, directly followed by a line of only = or only -.
            let next = lines.get(k + 1).filter(|&&(n, _)| n == number + 1).map(|&(_, l)| l.trim());
            let underline = next.is_some_and(|l| !l.is_empty() && (l.chars().all(|c| c == '=') || l.chars().all(|c| c == '-')));
            let plain = !trimmed.is_empty()
                && indent <= 3
                && !trimmed.starts_with(['|', '-', '*', '+', '>'])
                && !trimmed.starts_with(char::is_numeric);
            let after_blank = k == 0 || lines[k - 1].0 != number - 1 || lines[k - 1].1.trim().is_empty();
            (underline && plain && after_blank).then(|| trimmed.trim_end().to_string())
        };
        let Some(heading) = heading else { continue };
        let base = slug(&heading);
        let count = seen.entry(base.clone()).or_insert(0);
        out.push(if *count == 0 { base.clone() } else { format!("{base}-{count}") });
        *count += 1;
    }
    out
}

/// GitHub's anchor for a heading: the rendered text (links reduced to their text, code spans to
/// their content), lowercased, everything but letters, digits, spaces, hyphens and underscores
/// removed, spaces made hyphens.
fn slug(heading: &str) -> String {
    let chars: Vec<char> = heading.chars().collect();
    let mut text = String::new();
    let mut i = 0;
    while i < chars.len() {
        // `[text](target)` → text.
        if chars[i] == ']'
            && chars.get(i + 1) == Some(&'(')
            && let Some((_, end)) = inline_target(&chars, i + 2)
        {
            i = end + 1;
            continue;
        }
        text.push(chars[i]);
        i += 1;
    }
    text.to_lowercase()
        .chars()
        .filter(|c| c.is_alphanumeric() || matches!(c, ' ' | '-' | '_'))
        .map(|c| if c == ' ' { '-' } else { c })
        .collect()
}

#[test]
fn every_relative_link_in_the_docs_leads_to_a_file_and_a_heading() {
    let root = repo_root();
    let docs = documents(&root);
    let broken = check(&docs, &Disk { root: root.clone() });
    let listed: Vec<String> = broken.iter().map(|b| b.to_string()).collect();
    assert!(broken.is_empty(), "{} broken link(s) in the documentation under {}:\n{}", broken.len(), root.display(), listed.join("\n"));
    let checked: usize = docs.iter().map(|d| links(&std::fs::read_to_string(root.join(d)).unwrap()).len()).sum();
    println!("{} documents, {checked} links checked", docs.len());
}

/// In-memory files for the checker's own tests.
struct Memory(HashMap<PathBuf, String>);

impl Files for Memory {
    fn exists(&self, path: &Path) -> bool {
        self.0.contains_key(path) || self.0.keys().any(|k| k.starts_with(path))
    }
    fn read(&self, path: &Path) -> Option<String> {
        self.0.get(path).cloned()
    }
}

fn memory(files: &[(&str, &str)]) -> Memory {
    Memory(files.iter().map(|(path, text)| (PathBuf::from(path), text.to_string())).collect())
}

#[test]
fn the_checker_catches_a_broken_path_and_a_broken_anchor() {
    let readme = "# Title\n\
                  \n\
                  See [the guide](docs/guide.md), [its setup](docs/guide.md#set-up) and [usage](docs/guide.md#usage).\n\
                  A [missing page](docs/missing.md) and a [wrong anchor](docs/guide.md#no-such-heading).\n\
                  [Back up](#title), [not here](#nowhere), [a site](https://example.org/x.md), [mail](mailto:a@b.c).\n\
                  \n\
                  ```sh\n\
                  [inside a fence](docs/absent.md)\n\
                  ```\n\
                  Inline code is not a link: `[x](docs/absent.md)`.\n\
                  \n\
                  [ref]: docs/gone.md\n\
                  [ok-ref]: docs/guide.md#usage-1\n";
    let guide = "# Guide\n\n## Set up\n\n## Usage\n\n### Usage\n\nBack to the [README](../README.md#title) and [up](../../outside.md).\n";
    let files = memory(&[("README.md", readme), ("docs/guide.md", guide)]);
    let broken = check(&[PathBuf::from("README.md"), PathBuf::from("docs/guide.md")], &files);
    let found: Vec<(String, usize, String)> = broken.iter().map(|b| (b.file.display().to_string(), b.line, b.target.clone())).collect();
    assert_eq!(
        found,
        vec![
            ("README.md".to_string(), 4, "docs/missing.md".to_string()),
            ("README.md".to_string(), 4, "docs/guide.md#no-such-heading".to_string()),
            ("README.md".to_string(), 5, "#nowhere".to_string()),
            ("README.md".to_string(), 12, "docs/gone.md".to_string()),
            ("docs/guide.md".to_string(), 9, "../../outside.md".to_string()),
        ],
        "{broken:#?}"
    );
    assert!(broken[0].reason.contains("does not exist"), "{}", broken[0]);
    assert!(broken[1].reason.contains("no heading"), "{}", broken[1]);
    assert_eq!(broken[0].to_string(), "README.md:4: (docs/missing.md) docs/missing.md does not exist");
}

#[test]
fn slugs_follow_github() {
    assert_eq!(slug("The two commands"), "the-two-commands");
    assert_eq!(slug("What `scripts/run` prints"), "what-scriptsrun-prints");
    assert_eq!(slug("5. Measure the running loop (`galfenol frf`)"), "5-measure-the-running-loop-galfenol-frf");
    assert_eq!(slug("Trajectories (references beyond sums of sines)"), "trajectories-references-beyond-sums-of-sines");
    assert_eq!(slug("1.1 Command clamp and resume ramp (daemon)"), "11-command-clamp-and-resume-ramp-daemon");
    assert_eq!(slug("Safety and security"), "safety-and-security");
    assert_eq!(slug("See [the page](x.md) now"), "see-the-page-now");
    assert_eq!(slug("snake_case and µm → nm"), "snake_case-and-µm--nm");
    assert_eq!(heading_slugs("# A\n\n## A\n\n### A\n\nText\n====\n"), vec!["a", "a-1", "a-2", "text"]);
    assert_eq!(heading_slugs("```\n# not a heading\n```\n# Real\n"), vec!["real"]);
}

#[test]
fn links_skip_code_and_external_targets() {
    let text = "a [x](y.md) `[z](w.md)` and ``a ` [q](r.md)`` \\[not](a.md) ![img](i.png) [t](<with space.md> \"title\")\n";
    let found: Vec<String> = links(text).into_iter().map(|l| l.target).collect();
    assert_eq!(found, vec!["y.md", "i.png", "with space.md"]);
    assert!(is_external("https://zenoh.io") && is_external("mailto:x@y") && is_external("//cdn/x") && is_external("file:///usr/x"));
    assert!(!is_external("docs/x.md") && !is_external("#anchor") && !is_external("../config/README.md"));
}
