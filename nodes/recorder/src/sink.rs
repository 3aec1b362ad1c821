//! The file a recording is written to: buffered, and knowing its own position.
//!
//! The mcap writer asks for the stream position after every record of a
//! chunk's message index (one per channel per chunk), and `BufWriter`'s
//! `stream_position` flushes its buffer and calls `lseek`: in Table 5.1 that
//! was some 28 000 small `write`s and 30 000 `lseek`s per run. [`FileSink`]
//! counts the bytes itself and answers `SeekFrom::Current(0)` from the count;
//! every other seek flushes and seeks the file as `BufWriter` does.

use std::fs::File;
use std::io::{self, BufWriter, Seek, SeekFrom, Write};

/// A buffered [`File`] whose position is tracked, not asked of the kernel.
#[derive(Debug)]
pub struct FileSink {
    inner: BufWriter<File>,
    /// Where the next byte written will land in the file.
    position: u64,
}

impl FileSink {
    /// Writes to `file` from its current position, through a buffer of
    /// `capacity` bytes.
    pub fn new(capacity: usize, mut file: File) -> io::Result<Self> {
        let position = file.stream_position()?;
        Ok(FileSink {
            inner: BufWriter::with_capacity(capacity, file),
            position,
        })
    }

    /// Flushes the buffer and hands back the file.
    pub fn into_file(self) -> io::Result<File> {
        self.inner.into_inner().map_err(|e| e.into_error())
    }
}

impl Write for FileSink {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.position += n as u64;
        Ok(n)
    }

    fn write_all(&mut self, buf: &[u8]) -> io::Result<()> {
        self.inner.write_all(buf)?;
        self.position += buf.len() as u64;
        Ok(())
    }

    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

impl Seek for FileSink {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        if pos == SeekFrom::Current(0) {
            return Ok(self.position);
        }
        self.position = self.inner.seek(pos)?;
        Ok(self.position)
    }

    fn stream_position(&mut self) -> io::Result<u64> {
        Ok(self.position)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Read;

    fn temp_file(name: &str) -> (std::path::PathBuf, File) {
        let path = std::env::temp_dir().join(format!("echelon-sink-{}-{name}", std::process::id()));
        let file = File::options()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(&path)
            .unwrap();
        (path, file)
    }

    /// The position it reports is the one the file has after a flush, through
    /// writes, a seek back to patch a header, and a seek to the end.
    #[test]
    fn the_tracked_position_is_the_files_through_writes_and_seeks() {
        let (path, file) = temp_file("position");
        let mut sink = FileSink::new(64, file).unwrap();
        sink.write_all(b"header--").unwrap();
        assert_eq!(sink.stream_position().unwrap(), 8);
        // Larger than the buffer, then small writes that stay buffered.
        sink.write_all(&[7u8; 100]).unwrap();
        for _ in 0..10 {
            sink.write_all(b"abc").unwrap();
        }
        assert_eq!(sink.stream_position().unwrap(), 138);
        // The generic spelling of the same question, which `Seek` users write too.
        #[allow(clippy::seek_from_current)]
        let current = sink.seek(SeekFrom::Current(0)).unwrap();
        assert_eq!(current, 138);
        // Patch the header, as the mcap writer does at the end of a chunk.
        assert_eq!(sink.seek(SeekFrom::Start(0)).unwrap(), 0);
        sink.write_all(b"HEADER").unwrap();
        assert_eq!(sink.stream_position().unwrap(), 6);
        assert_eq!(sink.seek(SeekFrom::End(0)).unwrap(), 138);
        sink.write_all(b"!").unwrap();
        let mut file = sink.into_file().unwrap();
        assert_eq!(file.stream_position().unwrap(), 139);
        let mut bytes = Vec::new();
        file.seek(SeekFrom::Start(0)).unwrap();
        file.read_to_end(&mut bytes).unwrap();
        std::fs::remove_file(&path).unwrap();
        assert_eq!(bytes.len(), 139);
        assert_eq!(&bytes[..8], b"HEADER--");
        assert_eq!(&bytes[108..111], b"abc");
        assert_eq!(bytes[138], b'!');
    }

    /// Asking for the position neither flushes nor touches the file: the bytes
    /// are still in the buffer afterwards.
    #[test]
    fn asking_for_the_position_does_not_flush() {
        let (path, file) = temp_file("noflush");
        let mut sink = FileSink::new(1024, file).unwrap();
        sink.write_all(b"0123456789").unwrap();
        assert_eq!(sink.stream_position().unwrap(), 10);
        let on_disk = std::fs::metadata(&path).unwrap().len();
        let file = sink.into_file().unwrap();
        let flushed = file.metadata().unwrap().len();
        std::fs::remove_file(&path).unwrap();
        assert_eq!((on_disk, flushed), (0, 10));
    }
}
