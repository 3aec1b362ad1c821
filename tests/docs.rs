//! The documentation ships with the code: every relative link of the README
//! and of `docs/` (and of any other markdown file of the repository) names a
//! file that exists, and a `#fragment` names a heading of it (GitHub's
//! rules); and nothing in the README, the docs or the sources points at the
//! team's notes outside the repository, which nobody who clones it has.

use std::path::{Path, PathBuf};

use crate::support;

/// The files of the repository under `dir` whose name ends in one of
/// `extensions`, build output, fuzz corpora and hidden folders left out.
fn repository_files(dir: &Path, extensions: &[&str], out: &mut Vec<PathBuf>) {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    entries.sort();
    for path in entries {
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if path.is_dir() {
            if !matches!(name.as_str(), "target" | "corpus" | "artifacts" | "runs")
                && !name.starts_with('.')
            {
                repository_files(&path, extensions, out);
            }
        } else if extensions.iter().any(|ext| name.ends_with(ext)) {
            out.push(path);
        }
    }
}

/// The text outside fenced code blocks.
fn prose(text: &str) -> Vec<&str> {
    let mut fenced = false;
    text.lines()
        .filter(|line| {
            if line.trim_start().starts_with("```") {
                fenced = !fenced;
                return false;
            }
            !fenced
        })
        .collect()
}

/// GitHub's anchor of a heading: lower case, punctuation dropped, spaces to
/// dashes; a repeated heading gets `-1`, `-2`, ….
fn anchors(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut out: Vec<String> = Vec::new();
    for line in prose(&text) {
        let Some(heading) = line.strip_prefix('#') else {
            continue;
        };
        let heading = heading.trim_start_matches('#');
        if !heading.starts_with(' ') {
            continue;
        }
        let slug: String = heading
            .trim()
            .to_lowercase()
            .chars()
            .filter(|c| c.is_alphanumeric() || matches!(c, '-' | '_' | ' '))
            .map(|c| if c == ' ' { '-' } else { c })
            .collect();
        let repeats = out
            .iter()
            .filter(|a| **a == slug || a.starts_with(&format!("{slug}-")))
            .count();
        out.push(if repeats == 0 {
            slug
        } else {
            format!("{slug}-{repeats}")
        });
    }
    out
}

/// The targets of `[text](target)` links in `line`.
fn link_targets(line: &str) -> Vec<&str> {
    let mut out = Vec::new();
    let mut rest = line;
    while let Some(at) = rest.find("](") {
        let after = &rest[at + 2..];
        let end = after
            .find(|c: char| c == ')' || c.is_whitespace())
            .unwrap_or(after.len());
        out.push(&after[..end]);
        rest = &after[end..];
    }
    out
}

#[test]
fn every_relative_link_of_the_docs_resolves_inside_the_repository() {
    let root = support::repo();
    let mut files = Vec::new();
    repository_files(&root, &[".md"], &mut files);
    assert!(
        files.iter().any(|f| f.ends_with("docs/architecture.md")),
        "no docs/architecture.md among {files:?}"
    );
    let mut broken = Vec::new();
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap();
        for line in prose(&text) {
            for link in link_targets(line) {
                let is_url = link
                    .split_once(':')
                    .is_some_and(|(scheme, _)| scheme.chars().all(|c| c.is_ascii_lowercase()));
                if is_url || link.is_empty() {
                    continue;
                }
                let (path, fragment) = link.split_once('#').unwrap_or((link, ""));
                let target = if path.is_empty() {
                    file.clone()
                } else {
                    file.parent().unwrap().join(path)
                };
                let shown = file.strip_prefix(&root).unwrap().display();
                let Ok(target) = target.canonicalize() else {
                    broken.push(format!("{shown}: {link}: no such file"));
                    continue;
                };
                if !target.starts_with(&root) {
                    broken.push(format!("{shown}: {link}: outside the repository"));
                } else if !fragment.is_empty()
                    && target.extension().is_some_and(|e| e == "md")
                    && !anchors(&target).iter().any(|a| a == fragment)
                {
                    broken.push(format!("{shown}: {link}: no heading #{fragment}"));
                }
            }
        }
    }
    assert!(broken.is_empty(), "broken links:\n{}", broken.join("\n"));
}

#[test]
fn nothing_points_at_notes_outside_the_repository() {
    let root = support::repo();
    // Files whose text a user reads: sources, manifests, docs, the URDF.
    let mut files = Vec::new();
    repository_files(
        &root,
        &[".rs", ".md", ".toml", ".urdf", ".py", ".sh"],
        &mut files,
    );
    // The needles are spelled apart so that this file does not find itself.
    let needles = [
        format!("../{}", "shared"),
        format!("/work/{}", "shared"),
        format!("{}/", "research"),
        format!("{}.md", "ALGORITHMS"),
        format!("{}.md", "DESIGN"),
        format!("{} §", "DESIGN"),
    ];
    let mut found = Vec::new();
    for file in &files {
        let Ok(text) = std::fs::read_to_string(file) else {
            continue;
        };
        for (n, line) in text.lines().enumerate() {
            if let Some(needle) = needles.iter().find(|needle| line.contains(needle.as_str())) {
                found.push(format!(
                    "{}:{}: `{needle}`: {}",
                    file.strip_prefix(&root).unwrap().display(),
                    n + 1,
                    line.trim()
                ));
            }
        }
    }
    assert!(
        found.is_empty(),
        "references to files outside the repository:\n{}",
        found.join("\n")
    );
}
