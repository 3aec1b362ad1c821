//! The merged document: every manifest file of the include chain and every `--set` argument,
//! parsed with spans and deep-merged into one spanned TOML tree.
//!
//! Each source gets its own range of one shared byte-offset space (its `base`), and every span
//! of its tree is shifted by that base before the merge. So after the merge any span — of a
//! key, a value, or a serde error — still says which source it came from and where, and a
//! value taken from an included file is reported in, and resolved relative to, that file.

use std::borrow::Cow;
use std::collections::BTreeSet;
use std::ops::Range;
use std::path::{Path, PathBuf};

use toml::Spanned;
use toml::de::{DeString, DeTable, DeValue};

use super::error::{ErrorKind, ManifestError, Origin};

/// What a source is: a manifest file (as its path was given or resolved), or a `--set` argument.
#[derive(Debug, Clone)]
pub(super) enum SourceLabel {
    File(PathBuf),
    Set(String),
}

#[derive(Debug)]
pub(super) struct Source {
    pub label: SourceLabel,
    pub text: String,
    /// Where this source's offsets start in the shared offset space.
    pub base: usize,
    /// For an included file: the including source and the (local) offset of its `include`.
    pub included_from: Option<(usize, usize)>,
    /// The offset of each line's first byte, so that locating many offsets (every key of
    /// the document, for [`super::Locations`]) stays linear in the text.
    line_starts: Vec<usize>,
}

impl Source {
    /// The 1-based line of a local offset.
    fn line_of(&self, offset: usize) -> usize {
        self.line_starts
            .partition_point(|&start| start <= offset)
            .max(1)
    }
}

/// All the texts of one load, in order: the root file, its includes (outermost first), then
/// the `--set` arguments. Filled completely before anything is parsed for the merge, so the
/// parsed trees can borrow the texts.
#[derive(Debug, Default)]
pub(super) struct Sources {
    list: Vec<Source>,
    next_base: usize,
}

impl Sources {
    pub fn push(
        &mut self,
        label: SourceLabel,
        text: String,
        included_from: Option<(usize, usize)>,
    ) -> usize {
        let base = self.next_base;
        // One spare offset between sources, so an end-of-text span stays in its own source.
        self.next_base = base + text.len() + 1;
        let line_starts = std::iter::once(0)
            .chain(text.match_indices('\n').map(|(at, _)| at + 1))
            .collect();
        self.list.push(Source {
            label,
            text,
            base,
            included_from,
            line_starts,
        });
        self.list.len() - 1
    }

    pub fn get(&self, index: usize) -> Option<&Source> {
        self.list.get(index)
    }

    pub fn iter(&self) -> impl DoubleEndedIterator<Item = (usize, &Source)> {
        self.list.iter().enumerate()
    }

    /// The source a shared offset belongs to.
    fn index_of(&self, offset: usize) -> usize {
        self.list
            .iter()
            .rposition(|source| source.base <= offset)
            .unwrap_or(0)
    }

    /// Where a shared offset is, for a message.
    fn origin_of(&self, offset: usize) -> (Origin, Option<(PathBuf, usize)>) {
        let index = self.index_of(offset);
        match self.list.get(index) {
            Some(source) => self.origin_in(index, offset.saturating_sub(source.base)),
            None => (Origin::Set(String::new()), None),
        }
    }

    /// Where a local offset of source `index` is, and which `include` line brought it in.
    fn origin_in(&self, index: usize, local: usize) -> (Origin, Option<(PathBuf, usize)>) {
        let Some(source) = self.list.get(index) else {
            return (Origin::Set(String::new()), None);
        };
        let origin = match &source.label {
            SourceLabel::File(file) => Origin::Line {
                file: file.clone(),
                line: source.line_of(local),
            },
            SourceLabel::Set(arg) => Origin::Set(arg.clone()),
        };
        let included_from = source.included_from.and_then(|(from, from_local)| {
            match self.file_line(from, from_local) {
                (Some(file), line) => Some((file, line)),
                (None, _) => None,
            }
        });
        (origin, included_from)
    }

    /// The file of source `index` (none for a `--set`) and the line of a local offset in it.
    pub fn file_line(&self, index: usize, local: usize) -> (Option<PathBuf>, usize) {
        match self.list.get(index) {
            Some(source) => match &source.label {
                SourceLabel::File(file) => (Some(file.clone()), source.line_of(local)),
                SourceLabel::Set(_) => (None, 1),
            },
            None => (None, 1),
        }
    }

    /// Where a shared offset is, and which `include` line brought its file in (for
    /// [`super::Locations`]).
    pub fn location_of(&self, offset: usize) -> (Origin, Option<(PathBuf, usize)>) {
        self.origin_of(offset)
    }

    /// An error at a shared offset.
    pub fn error_at(
        &self,
        offset: usize,
        key: impl Into<String>,
        kind: ErrorKind,
        message: impl Into<String>,
    ) -> ManifestError {
        let (origin, included_from) = self.origin_of(offset);
        ManifestError {
            origin,
            key: key.into(),
            kind,
            message: message.into(),
            included_from,
        }
    }

    /// An error at a local offset of one source (before its tree was shifted).
    pub fn error_in(
        &self,
        index: usize,
        local: usize,
        key: impl Into<String>,
        kind: ErrorKind,
        message: impl Into<String>,
    ) -> ManifestError {
        let (origin, included_from) = self.origin_in(index, local);
        ManifestError {
            origin,
            key: key.into(),
            kind,
            message: message.into(),
            included_from,
        }
    }

    /// The directory relative paths written at this shared offset are relative to: the
    /// directory of the file the value is written in, or the working directory for `--set`.
    pub fn base_dir_of(&self, offset: usize) -> PathBuf {
        match self
            .list
            .get(self.index_of(offset))
            .map(|source| &source.label)
        {
            Some(SourceLabel::File(file)) => {
                file.parent().map(Path::to_path_buf).unwrap_or_default()
            }
            Some(SourceLabel::Set(_)) | None => PathBuf::new(),
        }
    }
}

/// Parses one file source into a tree with local spans, reporting a syntax error in its file.
pub(super) fn parse_file<'a>(
    sources: &'a Sources,
    index: usize,
) -> Result<Spanned<DeTable<'a>>, ManifestError> {
    let Some(source) = sources.get(index) else {
        return Err(sources.error_in(index, 0, "", ErrorKind::Io, "internal: no such source"));
    };
    DeTable::parse(&source.text).map_err(|error| {
        let span = error.span().unwrap_or(0..0);
        let message = one_line(error.message());
        if message == "duplicate key" {
            let key = duplicate_key_path(&source.text, span.clone());
            let message = duplicate_message(&key);
            sources.error_in(index, span.start, key, ErrorKind::DuplicateKey, message)
        } else {
            sources.error_in(
                index,
                span.start,
                "",
                ErrorKind::Syntax,
                format!("invalid TOML: {message}"),
            )
        }
    })
}

fn one_line(message: &str) -> String {
    message.trim().replace('\n', "; ")
}

fn duplicate_message(key: &str) -> String {
    let segments: Vec<&str> = key.split('.').collect();
    match segments.as_slice() {
        ["process", name] => {
            format!(
                "duplicate process name `{name}`: a [process.{name}] table is already defined above in this file"
            )
        }
        ["robots", name] => {
            format!(
                "duplicate robot name `{name}`: a [robots.{name}] table is already defined above in this file"
            )
        }
        _ => "duplicate key: it is already defined above in this file".to_owned(),
    }
}

/// The dotted path of the key a "duplicate key" parse error points at.
///
/// The parser does not say it, so it is read back from the text: a table header line names the
/// whole path; a `key = value` line is under the last header above it. Good enough for
/// messages (a header-like line inside a multi-line string could mislead it).
fn duplicate_key_path(text: &str, span: Range<usize>) -> String {
    let start = span.start.min(text.len());
    let line_start = text[..start].rfind('\n').map_or(0, |i| i + 1);
    let line_end = text[start..].find('\n').map_or(text.len(), |i| start + i);
    let line = text[line_start..line_end].trim();
    if let Some(header) = table_header(line) {
        return header;
    }
    let key = line.split('=').next().unwrap_or("").trim();
    let key = if key.is_empty() {
        text.get(span).unwrap_or("").trim()
    } else {
        key
    };
    let parent = text[..line_start]
        .lines()
        .rev()
        .find_map(|l| table_header(l.trim()))
        .unwrap_or_default();
    let key = normalize_dotted(key);
    if parent.is_empty() {
        key
    } else {
        format!("{parent}.{key}")
    }
}

/// The path of a `[a.b]` or `[[a.b]]` header line.
fn table_header(line: &str) -> Option<String> {
    let inner = line.strip_prefix('[')?;
    let inner = inner.strip_prefix('[').unwrap_or(inner);
    let end = inner.find(']')?;
    Some(normalize_dotted(&inner[..end]))
}

fn normalize_dotted(key: &str) -> String {
    key.split('.')
        .map(|segment| segment.trim().trim_matches('"').trim_matches('\''))
        .collect::<Vec<_>>()
        .join(".")
}

/// The `include` of a parsed (unshifted) file: its path text and local span.
pub(super) fn take_include<'a>(
    sources: &Sources,
    index: usize,
    tree: &mut DeTable<'a>,
) -> Result<Option<(String, Range<usize>)>, ManifestError> {
    let Some((_key, value)) = tree.remove_entry("include") else {
        return Ok(None);
    };
    let span = value.span();
    match value.into_inner() {
        DeValue::String(path) => Ok(Some((path.into_owned(), span))),
        other => Err(sources.error_in(
            index,
            span.start,
            "include",
            ErrorKind::WrongType,
            format!(
                "wrong type: found {}, expected a string (a path relative to this file)",
                other.type_str()
            ),
        )),
    }
}

/// Moves every span of a tree into the shared offset space.
pub(super) fn shift_table<'a>(table: DeTable<'a>, base: usize) -> DeTable<'a> {
    let mut shifted = DeTable::new();
    for (key, value) in table {
        let key_span = shift_span(key.span(), base);
        shifted.insert(
            Spanned::new(key_span, key.into_inner()),
            shift_value(value, base),
        );
    }
    shifted
}

fn shift_value<'a>(value: Spanned<DeValue<'a>>, base: usize) -> Spanned<DeValue<'a>> {
    let span = shift_span(value.span(), base);
    let inner = match value.into_inner() {
        DeValue::Table(table) => DeValue::Table(shift_table(table, base)),
        DeValue::Array(array) => DeValue::Array(
            array
                .into_iter()
                .map(|item| shift_value(item, base))
                .collect(),
        ),
        scalar => scalar,
    };
    Spanned::new(span, inner)
}

fn shift_span(span: Range<usize>, base: usize) -> Range<usize> {
    span.start + base..span.end + base
}

/// Deep merge: tables merge key by key; anything else in `overlay` (scalars, arrays, or a value
/// that replaces a table or is replaced by one) wins whole. A merged table keeps the spans of
/// where it was first defined; keys the overlay sets carry the overlay's spans.
pub(super) fn merge_into<'a>(base: &mut DeTable<'a>, overlay: DeTable<'a>) {
    for (key, value) in overlay {
        let both_tables = matches!(
            (
                base.get(key.get_ref().as_ref()).map(Spanned::get_ref),
                value.get_ref()
            ),
            (Some(DeValue::Table(_)), DeValue::Table(_))
        );
        if both_tables {
            if let (Some(existing), DeValue::Table(overlay_table)) =
                (base.get_mut(key.get_ref().as_ref()), value.into_inner())
                && let DeValue::Table(existing_table) = existing.get_mut()
            {
                merge_into(existing_table, overlay_table);
            }
        } else {
            // Remove first: inserting over an existing key would keep the old key's span.
            base.remove(key.get_ref().as_ref());
            base.insert(key, value);
        }
    }
}

/// Parses a `--set KEY=VALUE` source into a one-path tree in the shared offset space.
///
/// KEY is a dotted path of bare keys; VALUE is a TOML value if it parses as one (`3`, `true`,
/// `"x"`, `[1, 2]`, `{ a = 1 }`), else it is taken as the string it is (`--set name=demo`).
pub(super) fn parse_set<'a>(
    sources: &Sources,
    index: usize,
    arg: &'a str,
    base: usize,
) -> Result<DeTable<'a>, ManifestError> {
    let bad = |message: String| sources.error_in(index, 0, "", ErrorKind::BadSet, message);
    let Some(eq) = arg.find('=') else {
        return Err(bad(
            "expected KEY=VALUE, e.g. `--set process.ticker.params.rate_hz=10`".to_owned(),
        ));
    };
    let (key, value_text) = (&arg[..eq], &arg[eq + 1..]);
    let mut segments: Vec<(&'a str, Range<usize>)> = Vec::new();
    let mut offset = 0;
    for segment in key.split('.') {
        let valid = !segment.is_empty()
            && segment
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if !valid {
            return Err(bad(format!(
                "invalid key `{key}`: expected a dotted path of bare keys (letters, digits, `_`, `-`), \
                 e.g. `process.ticker.params.rate_hz`"
            )));
        }
        segments.push((segment, base + offset..base + offset + segment.len()));
        offset += segment.len() + 1;
    }
    if segments
        .first()
        .is_some_and(|(first, _)| *first == "include")
    {
        return Err(bad("`include` cannot be set on the command line".to_owned()));
    }
    let value_base = base + eq + 1;
    let mut value = match DeValue::parse(value_text) {
        Ok(parsed) => shift_value(parsed, value_base),
        Err(_) => Spanned::new(
            value_base..value_base + value_text.len(),
            DeValue::String(Cow::Borrowed(value_text)),
        ),
    };
    let mut tree = DeTable::new();
    while let Some((segment, span)) = segments.pop() {
        let key: Spanned<DeString<'a>> = Spanned::new(span.clone(), Cow::Borrowed(segment));
        if segments.is_empty() {
            tree.insert(key, value);
            break;
        }
        let mut table = DeTable::new();
        table.insert(key, value);
        value = Spanned::new(span, DeValue::Table(table));
    }
    Ok(tree)
}

/// Drops the processes an overriding file (or `--set`) switched off with `enabled = false`,
/// and returns their names. A non-boolean `enabled` is left for the typed stage to reject.
pub(super) fn remove_disabled_processes(root: &mut DeTable<'_>) -> BTreeSet<String> {
    let mut disabled = BTreeSet::new();
    let Some(DeValue::Table(processes)) = root.get_mut("process").map(Spanned::get_mut) else {
        return disabled;
    };
    for (name, process) in processes.iter() {
        if let DeValue::Table(fields) = process.get_ref()
            && matches!(
                fields.get("enabled").map(Spanned::get_ref),
                Some(DeValue::Boolean(false))
            )
        {
            disabled.insert(name.get_ref().to_string());
        }
    }
    for name in &disabled {
        processes.remove(name.as_str());
    }
    disabled
}

/// The value at a path of keys (non-empty), if there is one.
pub(super) fn entry_at<'t, 'a>(
    root: &'t Spanned<DeTable<'a>>,
    path: &[&str],
) -> Option<&'t Spanned<DeValue<'a>>> {
    let (first, rest) = path.split_first()?;
    let mut value = root.get_ref().get(*first)?;
    for segment in rest {
        match value.get_ref() {
            DeValue::Table(table) => value = table.get(*segment)?,
            _ => return None,
        }
    }
    Some(value)
}

/// The dotted path of the deepest key or value whose span holds `offset` (a serde error's span).
/// Array elements are not path segments: an error in `after[1]` is reported at `after`.
pub(super) fn path_at(root: &DeTable<'_>, offset: usize) -> Vec<String> {
    let mut best = Vec::new();
    let mut path = Vec::new();
    search_table(root, offset, &mut path, &mut best);
    best
}

fn holds(span: &Range<usize>, offset: usize) -> bool {
    span.contains(&offset) || (span.start == offset && span.end == offset)
}

fn search_table(
    table: &DeTable<'_>,
    offset: usize,
    path: &mut Vec<String>,
    best: &mut Vec<String>,
) {
    for (key, value) in table.iter() {
        path.push(key.get_ref().to_string());
        if (holds(&key.span(), offset) || holds(&value.span(), offset)) && path.len() > best.len() {
            best.clone_from(path);
        }
        search_value(value.get_ref(), offset, path, best);
        path.pop();
    }
}

fn search_value(
    value: &DeValue<'_>,
    offset: usize,
    path: &mut Vec<String>,
    best: &mut Vec<String>,
) {
    match value {
        DeValue::Table(table) => search_table(table, offset, path, best),
        DeValue::Array(items) => {
            for item in items.iter() {
                if holds(&item.span(), offset) && path.len() > best.len() {
                    best.clone_from(path);
                }
                search_value(item.get_ref(), offset, path, best);
            }
        }
        _ => {}
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn lines_are_one_based() {
        let mut sources = Sources::default();
        sources.push(SourceLabel::File("m.toml".into()), "a\nb\nc".into(), None);
        let source = sources.get(0).unwrap();
        assert_eq!(source.line_of(0), 1);
        assert_eq!(source.line_of(1), 1, "the newline ends its line");
        assert_eq!(source.line_of(2), 2);
        assert_eq!(source.line_of(100), 3);
    }

    #[test]
    fn duplicate_key_paths_are_read_back_from_the_text() {
        let text = "name = \"x\"\n[process.a]\nkind = \"t\"\nkind = \"u\"\n";
        let at = text.rfind("kind").unwrap();
        assert_eq!(duplicate_key_path(text, at..at + 4), "process.a.kind");
        let text = "[process.a]\n[process . \"a\"]\n";
        let at = text.rfind('a').unwrap();
        assert_eq!(duplicate_key_path(text, at..at + 1), "process.a");
    }

    #[test]
    fn merge_overrides_scalars_and_merges_tables() {
        let base_text = "a = 1\n[t]\nx = 1\ny = [1, 2]\n";
        let over_text = "a = 2\n[t]\ny = [3]\nz = true\n";
        let mut base = DeTable::parse(base_text).unwrap().into_inner();
        let over = DeTable::parse(over_text).unwrap().into_inner();
        merge_into(&mut base, shift_table(over, 100));
        let root = Spanned::new(0..0, base);
        let a = entry_at(&root, &["a"]).unwrap();
        assert_eq!(a.get_ref().as_integer().unwrap().as_str(), "2");
        assert!(
            a.span().start >= 100,
            "an overridden value carries the overlay's span"
        );
        assert!(entry_at(&root, &["t", "x"]).is_some());
        assert_eq!(
            entry_at(&root, &["t", "y"])
                .unwrap()
                .get_ref()
                .as_array()
                .unwrap()
                .len(),
            1
        );
        assert_eq!(
            entry_at(&root, &["t", "z"]).unwrap().get_ref().as_bool(),
            Some(true)
        );
        assert!(
            entry_at(&root, &["t"]).unwrap().span().start < 100,
            "a merged table keeps its first span"
        );
    }
}
