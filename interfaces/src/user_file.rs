//! Files a user names (a manifest and its includes, a world, a URDF, a
//! parameter file): read through one door, so that none of them can hang or
//! exhaust a process. `/dev/zero` would be read until memory runs out, a FIFO
//! blocks `open(2)` until a writer comes, `/dev/stdin` reads the terminal; so a
//! user file must be a regular file of at most [`MAX_USER_FILE_BYTES`], checked
//! on its metadata before it is opened (which never opens a FIFO), opened
//! non-blocking and checked again on the open descriptor (the path may have
//! changed in between), and read with a bound.

use std::fs::{File, Metadata};
use std::io::Read;
use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
use std::path::{Path, PathBuf};

/// The largest user file read: far above any manifest, world or URDF (the
/// repository's largest is a few KB), far below what hurts.
pub const MAX_USER_FILE_BYTES: u64 = 16 * 1024 * 1024;

/// Why a user file was not read. `Display` is "PATH: REASON"; [`Self::reason`]
/// is the reason alone, for callers that name the file themselves.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{}: {}", .path.display(), self.reason())]
pub struct UserFileError {
    pub path: PathBuf,
    pub kind: UserFileErrorKind,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum UserFileErrorKind {
    NotFound,
    /// It exists but is no regular file: "a directory", "a FIFO", …
    NotRegular(&'static str),
    /// Larger than the cap (`size` as the metadata said, if it said).
    TooLarge {
        size: Option<u64>,
        cap: u64,
    },
    /// Text that is not UTF-8, at this 1-based line and column (bytes).
    NotUtf8 {
        line: usize,
        column: usize,
    },
    /// Any other failure, as the OS said it.
    Io(String),
}

impl UserFileError {
    fn new(path: &Path, kind: UserFileErrorKind) -> Self {
        UserFileError {
            path: path.to_path_buf(),
            kind,
        }
    }

    fn io(path: &Path, error: &std::io::Error) -> Self {
        let kind = match error.kind() {
            std::io::ErrorKind::NotFound => UserFileErrorKind::NotFound,
            _ => UserFileErrorKind::Io(error.to_string()),
        };
        Self::new(path, kind)
    }

    /// What is wrong, without the path.
    pub fn reason(&self) -> String {
        match &self.kind {
            UserFileErrorKind::NotFound => "does not exist".to_owned(),
            UserFileErrorKind::NotRegular(what) => format!("is {what}, not a regular file"),
            UserFileErrorKind::TooLarge {
                size: Some(size),
                cap,
            } => format!("is {size} bytes, more than the {cap} bytes a file may have here"),
            UserFileErrorKind::TooLarge { size: None, cap } => {
                format!("is more than the {cap} bytes a file may have here")
            }
            UserFileErrorKind::NotUtf8 { line, column } => {
                format!("is not UTF-8 text (invalid byte at line {line}, column {column})")
            }
            UserFileErrorKind::Io(message) => format!("cannot be read: {message}"),
        }
    }

    /// The 1-based line of an encoding error, if that is what it is.
    pub fn line(&self) -> Option<usize> {
        match self.kind {
            UserFileErrorKind::NotUtf8 { line, .. } => Some(line),
            _ => None,
        }
    }
}

/// What a file that is not a regular file is, in words.
fn describe(metadata: &Metadata) -> Option<&'static str> {
    let kind = metadata.file_type();
    if kind.is_file() {
        None
    } else if kind.is_dir() {
        Some("a directory")
    } else if kind.is_fifo() {
        Some("a FIFO")
    } else if kind.is_char_device() {
        Some("a character device")
    } else if kind.is_block_device() {
        Some("a block device")
    } else if kind.is_socket() {
        Some("a socket")
    } else {
        Some("not a regular file")
    }
}

fn check_metadata(path: &Path, metadata: &Metadata, cap: u64) -> Result<u64, UserFileError> {
    if let Some(what) = describe(metadata) {
        return Err(UserFileError::new(
            path,
            UserFileErrorKind::NotRegular(what),
        ));
    }
    if metadata.len() > cap {
        return Err(UserFileError::new(
            path,
            UserFileErrorKind::TooLarge {
                size: Some(metadata.len()),
                cap,
            },
        ));
    }
    Ok(metadata.len())
}

/// Checks, without opening it, that `path` is a regular file of at most `cap`
/// bytes (following symbolic links); its size.
pub fn check(path: &Path, cap: u64) -> Result<u64, UserFileError> {
    let metadata = std::fs::metadata(path).map_err(|e| UserFileError::io(path, &e))?;
    check_metadata(path, &metadata, cap)
}

/// The bytes of the regular file `path`, at most `cap` of them (see the module
/// docs for how a FIFO or a device is kept from being opened or read).
pub fn read_bytes(path: &Path, cap: u64) -> Result<Vec<u8>, UserFileError> {
    check(path, cap)?;
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY)
        .open(path)
        .map_err(|e| UserFileError::io(path, &e))?;
    let size = file
        .metadata()
        .map_err(|e| UserFileError::io(path, &e))
        .and_then(|metadata| check_metadata(path, &metadata, cap))?;
    read_capped(path, file, size, cap)
}

fn read_capped(path: &Path, file: File, size: u64, cap: u64) -> Result<Vec<u8>, UserFileError> {
    let mut bytes = Vec::with_capacity(usize::try_from(size).unwrap_or(0));
    file.take(cap.saturating_add(1))
        .read_to_end(&mut bytes)
        .map_err(|e| UserFileError::io(path, &e))?;
    if bytes.len() as u64 > cap {
        // It grew after it was checked.
        return Err(UserFileError::new(
            path,
            UserFileErrorKind::TooLarge { size: None, cap },
        ));
    }
    Ok(bytes)
}

/// The UTF-8 text of the regular file `path`, at most `cap` bytes; an encoding
/// error names its line and column.
pub fn read_text(path: &Path, cap: u64) -> Result<String, UserFileError> {
    let bytes = read_bytes(path, cap)?;
    text(path, bytes)
}

/// `bytes` as UTF-8 text; an encoding error names `path` and the line and
/// column of the first invalid byte.
pub fn text(path: &Path, bytes: Vec<u8>) -> Result<String, UserFileError> {
    String::from_utf8(bytes).map_err(|error| {
        let valid = &error.as_bytes()[..error.utf8_error().valid_up_to()];
        let line = valid.iter().filter(|&&b| b == b'\n').count() + 1;
        let line_start = valid
            .iter()
            .rposition(|&b| b == b'\n')
            .map_or(0, |at| at + 1);
        UserFileError::new(
            path,
            UserFileErrorKind::NotUtf8 {
                line,
                column: valid.len() - line_start + 1,
            },
        )
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    fn temp_dir(tag: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("echelon-user-file-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_regular_file_is_read() {
        let dir = temp_dir("regular");
        let path = dir.join("a.toml");
        std::fs::write(&path, "name = \"x\"\n").unwrap();
        assert_eq!(read_text(&path, 100).unwrap(), "name = \"x\"\n");
        assert_eq!(check(&path, 100).unwrap(), 11);
    }

    #[test]
    fn devices_directories_and_fifos_are_refused_without_reading_or_blocking() {
        let dir = temp_dir("special");
        let fifo = dir.join("fifo");
        let c_path = std::ffi::CString::new(fifo.as_os_str().as_encoded_bytes()).unwrap();
        // SAFETY: mkfifo(3) on a NUL-terminated path we own.
        assert_eq!(unsafe { libc::mkfifo(c_path.as_ptr(), 0o600) }, 0);
        let cases = [
            (PathBuf::from("/dev/zero"), "a character device"),
            (PathBuf::from("/dev/urandom"), "a character device"),
            (dir.clone(), "a directory"),
            (fifo, "a FIFO"),
        ];
        for (path, what) in cases {
            let error = read_text(&path, MAX_USER_FILE_BYTES).unwrap_err();
            assert_eq!(error.kind, UserFileErrorKind::NotRegular(what), "{path:?}");
            assert!(error.to_string().contains(what), "{error}");
        }
        let missing = read_text(&dir.join("missing"), 10).unwrap_err();
        assert_eq!(missing.kind, UserFileErrorKind::NotFound);
    }

    #[test]
    fn files_above_the_cap_are_refused() {
        let dir = temp_dir("large");
        let path = dir.join("big");
        std::fs::write(&path, vec![b'a'; 101]).unwrap();
        let error = read_bytes(&path, 100).unwrap_err();
        assert_eq!(
            error.kind,
            UserFileErrorKind::TooLarge {
                size: Some(101),
                cap: 100
            }
        );
        assert_eq!(read_bytes(&path, 101).unwrap().len(), 101);
    }

    #[test]
    fn invalid_utf8_is_located() {
        let error = text(Path::new("m.toml"), b"a = 1\nb = \"\xff\"\n".to_vec()).unwrap_err();
        assert_eq!(
            error.kind,
            UserFileErrorKind::NotUtf8 { line: 2, column: 6 }
        );
        assert_eq!(error.line(), Some(2));
        assert!(error.to_string().starts_with("m.toml: "), "{error}");
    }
}
