//! The manifest loader on arbitrary bytes, as `echelon check` runs it: parse, follow the
//! includes, merge, validate against the real node kinds, then check the whole stack
//! (files, topic graph, limits, shared memory). It must never panic, hang or allocate
//! without bound, and whatever it accepts must survive the trip to the children: its
//! resolved text (`to_toml_string`) loads back to a manifest with the same text.
//!
//! The input is up to four files separated by a line `%%`: the root manifest, then
//! `a.toml`, `b.toml`, `c.toml`, written to a directory of this process, so that
//! `include = "a.toml"` (or a world or URDF named so) resolves to the fuzzer's bytes.
#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

use echelon::{manifest, registry};
use libfuzzer_sys::fuzz_target;

fn dir() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("echelon-fuzz-manifest-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("a scratch directory");
        dir
    })
}

fuzz_target!(|data: &[u8]| {
    let dir = dir();
    let mut parts = data.split(|&b| b == b'\n').peekable();
    let mut files: Vec<Vec<u8>> = vec![Vec::new()];
    while let Some(line) = parts.next() {
        if line == b"%%" && files.len() < 4 {
            files.push(Vec::new());
            continue;
        }
        let file = files.last_mut().expect("one file at least");
        file.extend_from_slice(line);
        if parts.peek().is_some() {
            file.push(b'\n');
        }
    }
    for (name, bytes) in ["a.toml", "b.toml", "c.toml"].iter().zip(files.iter().skip(1)) {
        std::fs::write(dir.join(name), bytes).expect("write an include");
    }
    for name in ["a.toml", "b.toml", "c.toml"].iter().skip(files.len() - 1) {
        let _ = std::fs::remove_file(dir.join(name));
    }
    let root = dir.join("root.toml");
    let kinds = registry::kind_specs();
    let Ok(loaded) = manifest::load_bytes(&root, files[0].clone(), &[], &kinds) else {
        return;
    };
    let _ = registry::check_stack(&loaded);
    let text = loaded.to_toml_string();
    let again = manifest::load_str(&root, text.clone(), &[], &kinds)
        .unwrap_or_else(|e| panic!("the resolved manifest does not load: {e}\n{text}"));
    // Compared as text: a NaN in params is equal to itself only there.
    assert_eq!(
        again.to_toml_string(),
        text,
        "the resolved manifest loads differently"
    );
});
