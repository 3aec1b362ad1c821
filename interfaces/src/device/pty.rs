//! A pseudo-terminal for a device emulator (feature `test-support`): the
//! emulator holds the master, the driver opens the slave through a stable
//! symlink, as a real device is reached through a `/dev/serial/by-id/…` link.
//! The device vanishing is the terminal closed and the link removed; its return
//! is a new terminal behind the same link.

use std::io::{Read, Write};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};

/// A raw-mode pseudo-terminal whose master is non-blocking: reads and writes
/// that cannot proceed return `WouldBlock`, and a read while no one has the
/// slave open returns `EIO` (not an end).
pub struct Pty {
    master: std::fs::File,
    /// Held open so the terminal exists (and keeps its raw settings) while no
    /// driver has it open.
    _slave: OwnedFd,
}

impl Pty {
    /// A new terminal, with `link` (re-)pointed at its slave atomically.
    pub fn open(link: &Path) -> std::io::Result<Pty> {
        let mut master: libc::c_int = -1;
        let mut slave: libc::c_int = -1;
        // SAFETY: openpty writes two fds into the valid out-pointers; the
        // name, termios and winsize pointers may be null.
        let rc = unsafe {
            libc::openpty(
                &mut master,
                &mut slave,
                std::ptr::null_mut(),
                std::ptr::null(),
                std::ptr::null(),
            )
        };
        if rc != 0 {
            return Err(std::io::Error::last_os_error());
        }
        // SAFETY: both fds were just returned by openpty and are owned here.
        let (master, slave) =
            unsafe { (OwnedFd::from_raw_fd(master), OwnedFd::from_raw_fd(slave)) };
        set_raw(slave.as_raw_fd())?;
        set_nonblocking(master.as_raw_fd())?;
        point_link(link, &slave_name(slave.as_raw_fd())?)?;
        Ok(Pty {
            master: std::fs::File::from(master),
            _slave: slave,
        })
    }
}

impl Read for Pty {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        self.master.read(buf)
    }
}

impl Write for Pty {
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<usize> {
        self.master.write(bytes)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.master.flush()
    }
}

impl AsRawFd for Pty {
    /// The master, to poll.
    fn as_raw_fd(&self) -> RawFd {
        self.master.as_raw_fd()
    }
}

/// A directory of its own under the system's temporary directory for one
/// emulated device's link, removed with everything in it when dropped.
pub struct LinkDir(PathBuf);

impl LinkDir {
    /// `{tmp}/{tag}-{pid}-{n}`, created.
    pub fn new(tag: &str) -> std::io::Result<LinkDir> {
        static NEXT: AtomicU32 = AtomicU32::new(0);
        let dir = std::env::temp_dir().join(format!(
            "{tag}-{}-{}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::Relaxed)
        ));
        std::fs::create_dir_all(&dir)?;
        Ok(LinkDir(dir))
    }

    /// The path of `name` in it.
    pub fn join(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for LinkDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn set_raw(fd: RawFd) -> std::io::Result<()> {
    // SAFETY: a zeroed termios is a valid out-buffer for tcgetattr; fd is open.
    unsafe {
        let mut t: libc::termios = std::mem::zeroed();
        if libc::tcgetattr(fd, &mut t) != 0 {
            return Err(std::io::Error::last_os_error());
        }
        libc::cfmakeraw(&mut t);
        if libc::tcsetattr(fd, libc::TCSANOW, &t) != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(())
}

fn set_nonblocking(fd: RawFd) -> std::io::Result<()> {
    // SAFETY: fcntl on an open fd with valid flags.
    unsafe {
        let flags = libc::fcntl(fd, libc::F_GETFL);
        if flags < 0 || libc::fcntl(fd, libc::F_SETFL, flags | libc::O_NONBLOCK) < 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(())
}

fn slave_name(fd: RawFd) -> std::io::Result<PathBuf> {
    let mut buf = [0 as libc::c_char; 128];
    // SAFETY: buf is writable for its length; ttyname_r NUL-terminates on success.
    let rc = unsafe { libc::ttyname_r(fd, buf.as_mut_ptr(), buf.len()) };
    if rc != 0 {
        return Err(std::io::Error::from_raw_os_error(rc));
    }
    // SAFETY: NUL-terminated by ttyname_r.
    let name = unsafe { std::ffi::CStr::from_ptr(buf.as_ptr()) };
    Ok(PathBuf::from(name.to_string_lossy().into_owned()))
}

/// Points `link` at `target`, atomically (as udev's links are).
fn point_link(link: &Path, target: &Path) -> std::io::Result<()> {
    let tmp = link.with_extension("new");
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp)?;
    std::fs::rename(&tmp, link)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn bytes_cross_the_terminal_through_its_link_and_it_can_return() {
        let dir = LinkDir::new("pty-test").unwrap();
        let link = dir.join("tty");
        let mut pty = Pty::open(&link).unwrap();
        let mut device = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(&link)
            .unwrap();
        device.write_all(b"ping").unwrap();
        let mut got = Vec::new();
        let mut buf = [0u8; 16];
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
        while got.len() < 4 && std::time::Instant::now() < deadline {
            // Wait on the master's descriptor, never a fixed sleep.
            let mut pfd = libc::pollfd {
                fd: pty.as_raw_fd(),
                events: libc::POLLIN,
                revents: 0,
            };
            // SAFETY: one valid pollfd.
            unsafe { libc::poll(&mut pfd, 1, 100) };
            if let Ok(n) = pty.read(&mut buf) {
                got.extend_from_slice(&buf[..n]);
            }
        }
        assert_eq!(got, b"ping", "raw mode: no echo, no line discipline");
        drop(device);
        drop(pty);
        std::fs::remove_file(&link).unwrap();
        let _again = Pty::open(&link).unwrap();
        assert!(link.exists(), "a new terminal behind the same link");
        let path = link.clone();
        drop(dir);
        assert!(!path.exists(), "the directory goes with its owner");
    }
}
