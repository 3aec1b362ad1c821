//! Stack domains: one isolated iceoryx2 instance per launch.
//!
//! A domain is an iceoryx2 `global.prefix` (docs/architecture.md §12.2): every
//! shared-memory object and file of the stack starts with it, so two stacks on
//! one machine (two launches, or parallel tests) never meet.

use std::fmt;
use std::time::{SystemTime, UNIX_EPOCH};

use iceoryx2::config::Config;
use iceoryx2::prelude::*;

use super::RuntimeError;

/// The longest domain name we accept; iceoryx2 builds file names from it.
pub const MAX_DOMAIN_LEN: usize = 40;

/// The environment variable through which the launcher hands its domain to
/// children, and which `echelon node`, `topics` and `echo` read by default.
pub const DOMAIN_ENV: &str = "ECHELON_DOMAIN";

/// The domain used when nothing else is given (a process started by hand).
pub const DEFAULT_DOMAIN: &str = "echelon";

/// Where iceoryx2 keeps its node and service files (its `global.root-path`):
/// on the tmpfs that holds the shared memory itself, not iceoryx2's default
/// `/tmp/iceoryx2/`. The files describe live processes and mean nothing after
/// a reboot, and iceoryx2 `fsync`s each one it creates: on a disk that is one
/// cache flush per service and port (some 150 for the recorder, 40 ms of its
/// start-up on this VM's disk); on tmpfs none. Every process of a stack takes
/// its configuration from [`Domain::iceoryx_config`], so all of them agree.
pub const ICEORYX_ROOT: &str = "/dev/shm/iceoryx2/";

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Domain {
    name: String,
}

impl Domain {
    /// A domain by name: ASCII letters, digits and `-`, at most
    /// [`MAX_DOMAIN_LEN`] characters.
    pub fn new(name: &str) -> Result<Domain, RuntimeError> {
        let valid = !name.is_empty()
            && name.len() <= MAX_DOMAIN_LEN
            && name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-');
        if valid {
            Ok(Domain {
                name: name.to_owned(),
            })
        } else {
            Err(RuntimeError::InvalidDomain(name.to_owned()))
        }
    }

    /// A fresh domain for one launch, unique on this machine: the launcher's pid
    /// and the wall-clock nanoseconds (the domain name never reaches a
    /// recording, so this does not disturb determinism).
    pub fn generate(stack_name: &str) -> Domain {
        let nanos = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
        let stem: String = stack_name
            .chars()
            .filter(|c| c.is_ascii_alphanumeric())
            .take(12)
            .collect();
        let name = format!("{stem}-{:x}-{:x}", std::process::id(), nanos & 0xffff_ffff);
        Domain { name }
    }

    /// The domain from [`DOMAIN_ENV`], or [`DEFAULT_DOMAIN`].
    pub fn from_env() -> Result<Domain, RuntimeError> {
        match std::env::var(DOMAIN_ENV) {
            Ok(name) => Domain::new(&name),
            Err(_) => Domain::new(DEFAULT_DOMAIN),
        }
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// The domain `{self}-{label}`: one computer of a distributed stack run on
    /// one machine (its processes meet the others only through bridges).
    pub fn sub(&self, label: &str) -> Result<Domain, RuntimeError> {
        Domain::new(&format!("{}-{label}", self.name))
    }

    /// The iceoryx2 prefix: the name and a `_` that no name contains, so domain
    /// `a` never matches the files of domain `ab`.
    pub fn prefix(&self) -> String {
        format!("{}_", self.name)
    }

    /// The iceoryx2 configuration of this domain: library defaults (no config
    /// file is read, so every process of a stack agrees) with our prefix, and
    /// iceoryx2's files under [`ICEORYX_ROOT`].
    pub fn iceoryx_config(&self) -> Result<Config, RuntimeError> {
        let mut config = Config::default();
        config.global.prefix = FileName::new(self.prefix().as_bytes())
            .map_err(|_| RuntimeError::InvalidDomain(self.name.clone()))?;
        let root = Path::new(ICEORYX_ROOT.as_bytes())
            .map_err(|_| RuntimeError::InvalidDomain(self.name.clone()))?;
        config.global.set_root_path(&root);
        Ok(config)
    }

    /// Where iceoryx2's shared memory lives (POSIX shared memory on Linux): a
    /// tmpfs, whose pages are only backed when touched, so a segment larger than
    /// what is free is created fine and its process dies of SIGBUS later.
    pub const SHARED_MEMORY_DIR: &str = "/dev/shm";

    /// Overrides what [`Self::shared_memory_free_bytes`] measures, in bytes:
    /// for tests and drills of a short `/dev/shm` that must not fill the real
    /// one.
    pub const SHARED_MEMORY_FREE_ENV: &str = "ECHELON_SHM_FREE_BYTES";

    /// The bytes free for unprivileged use on [`Self::SHARED_MEMORY_DIR`]
    /// (`statvfs`), or what [`Self::SHARED_MEMORY_FREE_ENV`] says.
    pub fn shared_memory_free_bytes() -> std::io::Result<u64> {
        if let Ok(text) = std::env::var(Self::SHARED_MEMORY_FREE_ENV) {
            return text.trim().parse().map_err(|_| {
                std::io::Error::other(format!(
                    "{}={text:?} is not a number of bytes",
                    Self::SHARED_MEMORY_FREE_ENV
                ))
            });
        }
        let path = std::ffi::CString::new(Self::SHARED_MEMORY_DIR)
            .map_err(|e| std::io::Error::other(e.to_string()))?;
        // SAFETY: statvfs(3) fills the zeroed struct we own from a
        // NUL-terminated path; nothing is kept.
        let mut stat: libc::statvfs = unsafe { std::mem::zeroed() };
        if unsafe { libc::statvfs(path.as_ptr(), &mut stat) } != 0 {
            return Err(std::io::Error::last_os_error());
        }
        // The field types differ between targets (u32 on some 32-bit ones).
        #[allow(clippy::useless_conversion)]
        let free = u64::from(stat.f_bavail).saturating_mul(u64::from(stat.f_frsize));
        Ok(free)
    }

    /// Removes what the domain left on this machine once none of its processes
    /// runs: stale resources of dead nodes, then every file under `/dev/shm` and
    /// the iceoryx2 root whose name starts with the prefix (the per-prefix
    /// management segment is kept by iceoryx2 by design, docs/architecture.md §12.3). Returns how many
    /// files were removed.
    ///
    /// Call it only when no process of the domain is alive.
    pub fn remove_resources(&self) -> Result<usize, RuntimeError> {
        let config = self.iceoryx_config()?;
        let _ = Node::<ipc::Service>::list(&config, |state| {
            if let NodeState::Dead(view) = state {
                let _ = view.try_remove_stale_resources();
            }
            CallbackProgression::Continue
        });
        let prefix = self.prefix();
        let root = String::from_utf8_lossy(config.global.root_path().as_bytes()).into_owned();
        let mut removed = 0;
        for dir in ["/dev/shm".to_owned(), root] {
            removed += remove_prefixed(std::path::Path::new(&dir), &prefix);
        }
        Ok(removed)
    }
}

impl Domain {
    /// [`Domain::remove_resources`], but only if no node of the domain is
    /// alive (or being made: a node in an undefined state counts as alive).
    /// Returns whether it removed them. The last process of a domain calls it
    /// on its way out (a [`Runtime`](super::Runtime) dropping), so that a
    /// process started by hand (`echelon node`, `replay`, `topics`) or the
    /// children of a launcher that was killed leave nothing behind: iceoryx2
    /// itself keeps a domain's management segment for ever.
    pub fn remove_resources_if_unused(&self) -> Result<bool, RuntimeError> {
        let config = self.iceoryx_config()?;
        let mut in_use = false;
        let _ = Node::<ipc::Service>::list(&config, |state| match state {
            NodeState::Dead(_) => CallbackProgression::Continue,
            _ => {
                in_use = true;
                CallbackProgression::Stop
            }
        });
        if in_use {
            return Ok(false);
        }
        self.remove_resources().map(|_| true)
    }
}

/// Removes files (recursively below `dir`) whose name starts with `prefix`.
fn remove_prefixed(dir: &std::path::Path, prefix: &str) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let mut removed = 0;
    for entry in entries.flatten() {
        let path = entry.path();
        let Ok(kind) = entry.file_type() else {
            continue;
        };
        if kind.is_dir() {
            let inside = remove_prefixed(&path, prefix);
            // A directory of one of our nodes (named by its id, not our
            // prefix) goes with its files; one that was empty, or still holds
            // another domain's files, stays.
            if inside > 0 {
                let _ = std::fs::remove_dir(&path);
            }
            removed += inside;
        } else if entry.file_name().to_string_lossy().starts_with(prefix)
            && std::fs::remove_file(&path).is_ok()
        {
            removed += 1;
        }
    }
    removed
}

impl fmt::Display for Domain {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_restricted_to_portable_characters() {
        assert!(Domain::new("demo-1a2b").is_ok());
        assert!(Domain::new("").is_err());
        assert!(Domain::new("a_b").is_err(), "`_` is our prefix terminator");
        assert!(Domain::new("a/b").is_err());
        assert!(Domain::new(&"x".repeat(MAX_DOMAIN_LEN + 1)).is_err());
    }

    #[test]
    fn generated_domains_are_valid_names() {
        let a = Domain::generate("ch5 flexible!");
        let b = Domain::generate("ch5 flexible!");
        assert!(Domain::new(a.name()).is_ok(), "{a}");
        assert!(Domain::new(b.name()).is_ok(), "{b}");
        assert!(a.name().starts_with("ch5flexible-"));
    }

    #[test]
    fn sub_domains_are_distinct_domains() {
        let stack = Domain::new("table51-1").unwrap();
        let f1 = stack.sub("f1").unwrap();
        assert_eq!(f1.name(), "table51-1-f1");
        assert!(!f1.prefix().starts_with(&stack.prefix()));
        assert!(stack.sub("a_b").is_err());
        assert!(stack.sub(&"x".repeat(MAX_DOMAIN_LEN)).is_err());
    }

    #[test]
    fn prefixes_of_distinct_domains_never_overlap() {
        let a = Domain::new("ab").unwrap().prefix();
        let b = Domain::new("abc").unwrap().prefix();
        assert!(!b.starts_with(&a));
    }
}
