//! The one error a manifest load can end with. Its `Display` is the single line the CLI prints:
//! where (file and line, or the `--set` argument), which key, and what is wrong with it.

use std::fmt;
use std::path::{Path, PathBuf};

/// Where an error is: a line of a manifest file, a whole file (it could not be read), or one
/// `--set` argument (which has no file line).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Origin {
    /// A 1-based line of a manifest file (the root one or an included one).
    Line { file: PathBuf, line: usize },
    /// A whole file, for errors that are not about its content (it cannot be read).
    File(PathBuf),
    /// A `--set KEY=VALUE` argument, as given.
    Set(String),
}

impl fmt::Display for Origin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Origin::Line { file, line } => write!(f, "{}:{line}", file.display()),
            Origin::File(file) => write!(f, "{}", file.display()),
            Origin::Set(arg) => write!(f, "`--set {arg}`"),
        }
    }
}

/// What kind of mistake it is, for callers and tests that want to match on it rather than on
/// the message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum ErrorKind {
    /// A file could not be read.
    Io,
    /// The text is not TOML.
    Syntax,
    /// The same key or table twice in one file (e.g. two `[process.x]` tables).
    DuplicateKey,
    UnknownKey,
    WrongType,
    MissingKey,
    /// A well-typed value outside what is allowed (negative duration, priority 0, …).
    InvalidValue,
    /// An `include` that cannot be followed (not found, or a cycle).
    Include,
    /// `after` edges that form a cycle.
    DependencyCycle,
    /// `after` names a process that does not exist (or is disabled).
    UnknownProcess,
    /// `kind` names no registered node kind.
    UnknownKind,
    /// `robot` or `leader` names no robot of `[robots]`.
    UnknownRobot,
    /// The node kind rejected the process's `params`.
    InvalidParams,
    /// A `--set` argument that is not `KEY=VALUE` with a dotted key.
    BadSet,
    /// Each part is valid but the stack as a whole cannot run as written: a process's needs
    /// of the rest of the stack (its robot, its files, the formation), a lockstep stack that
    /// cannot step, an input that nothing produces.
    Stack,
    /// More than a topic, a message or the machine holds: publishers, subscribers or nodes
    /// of a topic, robots, shared memory.
    Limit,
}

impl ErrorKind {
    /// A stable kebab-case name (the fixtures' `# expect:` lines use it).
    pub fn as_str(self) -> &'static str {
        match self {
            ErrorKind::Io => "io",
            ErrorKind::Syntax => "syntax",
            ErrorKind::DuplicateKey => "duplicate-key",
            ErrorKind::UnknownKey => "unknown-key",
            ErrorKind::WrongType => "wrong-type",
            ErrorKind::MissingKey => "missing-key",
            ErrorKind::InvalidValue => "invalid-value",
            ErrorKind::Include => "include",
            ErrorKind::DependencyCycle => "dependency-cycle",
            ErrorKind::UnknownProcess => "unknown-process",
            ErrorKind::UnknownKind => "unknown-kind",
            ErrorKind::UnknownRobot => "unknown-robot",
            ErrorKind::InvalidParams => "invalid-params",
            ErrorKind::BadSet => "bad-set",
            ErrorKind::Stack => "stack",
            ErrorKind::Limit => "limit",
        }
    }
}

impl fmt::Display for ErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A manifest that was refused, e.g.
/// `launch/bad.toml:7: process.ticker: unknown key `rate` (expected one of kind, robot, …)`.
///
/// `key` is the dotted path of the offending key or table (empty for the document itself);
/// `included_from` is set when the file is an included one, and names the `include` line.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "{}: {}{}{}",
    clip(&.origin.to_string()),
    key_prefix(.key),
    clip(.message),
    included_note(.included_from)
)]
pub struct ManifestError {
    pub origin: Origin,
    pub key: String,
    pub kind: ErrorKind,
    pub message: String,
    pub included_from: Option<(PathBuf, usize)>,
}

impl ManifestError {
    /// The file the error is in, if it is in a file (not in a `--set` argument).
    pub fn file(&self) -> Option<&Path> {
        match &self.origin {
            Origin::Line { file, .. } | Origin::File(file) => Some(file),
            Origin::Set(_) => None,
        }
    }

    /// The 1-based line of the error, if it is in a file.
    pub fn line(&self) -> Option<usize> {
        match &self.origin {
            Origin::Line { line, .. } => Some(*line),
            Origin::File(_) | Origin::Set(_) => None,
        }
    }
}

fn key_prefix(key: &str) -> String {
    if key.is_empty() {
        String::new()
    } else {
        format!("{}: ", clip(key))
    }
}

/// The longest run of non-blank characters echoed whole, and the longest text.
const MAX_ECHOED_WORD: usize = 200;
const MAX_ECHOED_TEXT: usize = 2000;

/// `text` as it is echoed: what the user wrote can be a megabyte (a process name, a key), so
/// a long word keeps its first characters and says how long it was, and a long text is cut.
pub(crate) fn clip(text: &str) -> String {
    let mut out = String::with_capacity(text.len().min(MAX_ECHOED_TEXT + 64));
    let mut echoed = 0;
    for piece in text.split_inclusive(char::is_whitespace) {
        let word = piece.trim_end_matches(char::is_whitespace);
        let blank = &piece[word.len()..];
        let chars = word.chars().count();
        if chars > MAX_ECHOED_WORD {
            out.extend(word.chars().take(64));
            out.push_str(&format!("…[{} bytes in all]", word.len()));
            echoed += 64;
        } else {
            out.push_str(word);
            echoed += chars;
        }
        out.push_str(blank);
        echoed += blank.chars().count();
        if echoed > MAX_ECHOED_TEXT {
            let cut: String = out.chars().take(MAX_ECHOED_TEXT).collect();
            return format!("{cut}…[cut: {} bytes in all]", text.len());
        }
    }
    out
}

fn included_note(included_from: &Option<(PathBuf, usize)>) -> String {
    match included_from {
        Some((file, line)) => format!(" (in a file included from {}:{line})", file.display()),
        None => String::new(),
    }
}

/// An error and its causes as one line, each cause once: many errors already say their
/// cause in their own message (`cannot read x: Is a directory`) and also hand it on as
/// their source, so printing the whole chain would say it twice, or four times.
pub fn chain_text(error: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in error.chain() {
        let message = cause.to_string();
        if text.is_empty() {
            text = message;
        } else if !text.contains(&message) {
            text.push_str(": ");
            text.push_str(&message);
        }
    }
    text
}
