//! The scene data file (kind [`FileKind::SceneData`], spec `format/scene-data.md`): the bytes of every
//! image and of the accessors skins and animations read, one blob per stream, in chunks of
//! [`CHUNK_ELEMENTS`] bytes. Blobs are written in pieces and read chunk by chunk, so an image of any size
//! passes through the store (import, export) holding one chunk at a time.

use std::path::Path;

use super::container::{ContainerReader, ContainerWriter, FileKind, CHUNK_ELEMENTS};
use crate::error::{Error, Result};

/// Writes the scene data file: blob after blob.
pub struct DataWriter {
    file: ContainerWriter,
    buf: Vec<u8>,
    /// Length of every blob finished, and of the one being written (last).
    lens: Vec<u64>,
    open: bool,
}

impl DataWriter {
    /// Start the file at `path`.
    pub fn create(path: &Path) -> Result<DataWriter> {
        Ok(DataWriter {
            file: ContainerWriter::create(path, FileKind::SceneData)?,
            buf: Vec::with_capacity(CHUNK_ELEMENTS),
            lens: Vec::new(),
            open: false,
        })
    }

    /// Start a new blob; returns its number.
    pub fn begin(&mut self) -> Result<u32> {
        self.end()?;
        self.lens.push(0);
        self.open = true;
        Ok(self.lens.len() as u32 - 1)
    }

    /// Append bytes to the blob begun last.
    pub fn push(&mut self, mut bytes: &[u8]) -> Result<()> {
        if !self.open {
            return Err(Error::internal("scene data written before a blob was begun"));
        }
        let stream = self.lens.len() as u32 - 1;
        while !bytes.is_empty() {
            let take = (CHUNK_ELEMENTS - self.buf.len()).min(bytes.len());
            self.buf.extend_from_slice(&bytes[..take]);
            bytes = &bytes[take..];
            if self.buf.len() == CHUNK_ELEMENTS {
                self.flush(stream)?;
            }
        }
        Ok(())
    }

    /// A whole blob at once; returns its number.
    pub fn blob(&mut self, bytes: &[u8]) -> Result<u32> {
        let b = self.begin()?;
        self.push(bytes)?;
        Ok(b)
    }

    fn flush(&mut self, stream: u32) -> Result<()> {
        if !self.buf.is_empty() {
            let n = self.buf.len() as u32;
            self.file.write_raw_chunk(stream, 1, n, &self.buf)?;
            if let Some(l) = self.lens.last_mut() {
                *l += n as u64;
            }
            self.buf.clear();
        }
        Ok(())
    }

    fn end(&mut self) -> Result<()> {
        if self.open {
            self.flush(self.lens.len() as u32 - 1)?;
            self.open = false;
        }
        Ok(())
    }

    /// Finish and fsync the file; returns every blob's length (the scene's `blobs`).
    pub fn finish(mut self) -> Result<Vec<u64>> {
        self.end()?;
        let lens = std::mem::take(&mut self.lens);
        self.file.finish_synced(&[])?;
        Ok(lens)
    }
}

/// The scene data file opened for reading.
pub struct DataReader {
    file: ContainerReader,
}

impl DataReader {
    /// Open `path` and check that it holds blobs of exactly the lengths `lens` (the scene's `blobs`).
    pub fn open(path: &Path, lens: &[u64]) -> Result<DataReader> {
        let file = ContainerReader::open(path, FileKind::SceneData)?;
        if let Some(e) = file.toc().iter().find(|e| e.elem_size != 1) {
            return Err(Error::corrupt(path, format!("stream {} is not bytes", e.stream)));
        }
        if file.toc().last().is_some_and(|e| e.stream as usize >= lens.len()) {
            return Err(Error::corrupt(path, "holds more blobs than the scene lists"));
        }
        for (i, &want) in lens.iter().enumerate() {
            let have = file.stream_len(i as u32);
            if have != want {
                return Err(Error::corrupt(
                    path,
                    format!("blob {i} has {have} bytes, the scene says {want}"),
                ));
            }
        }
        Ok(DataReader { file })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        self.file.path()
    }

    /// Stream blob `b` chunk by chunk: `f(offset, bytes)`; every chunk is checked as it is read.
    pub fn for_each_chunk(&self, b: u32, mut f: impl FnMut(u64, &[u8]) -> Result<()>) -> Result<()> {
        let mut raw = Vec::new();
        let mut at = 0u64;
        for i in self.file.stream_chunks(b) {
            self.file.read_chunk_into(i, &mut raw)?;
            f(at, &raw)?;
            at += raw.len() as u64;
        }
        Ok(())
    }

    /// Blob `b` whole (for the small ones: accessors, and images the tracer decodes).
    pub fn read(&self, b: u32) -> Result<Vec<u8>> {
        // Exactly its length: growing by doubling would hold up to twice the blob while it is read.
        let mut out = Vec::with_capacity(usize::try_from(self.file.stream_len(b)).unwrap_or(0));
        self.for_each_chunk(b, |_, c| {
            out.extend_from_slice(c);
            Ok(())
        })?;
        Ok(out)
    }

    /// The first bytes of blob `b`: whole chunks until at least `max` bytes (or the whole blob) are read.
    /// Enough for an image's header without holding the image.
    pub fn read_prefix(&self, b: u32, max: usize) -> Result<Vec<u8>> {
        let mut out = Vec::new();
        let mut raw = Vec::new();
        for i in self.file.stream_chunks(b) {
            if out.len() >= max {
                break;
            }
            self.file.read_chunk_into(i, &mut raw)?;
            out.extend_from_slice(&raw);
        }
        Ok(out)
    }

    /// The length of blob `b` in bytes.
    pub fn len(&self, b: u32) -> u64 {
        self.file.stream_len(b)
    }

    /// Check every chunk.
    pub fn verify(&self) -> Result<()> {
        self.file.verify()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blobs_round_trip_in_chunks_and_a_wrong_length_is_rejected() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.mls");
        let mut w = DataWriter::create(&p).unwrap();
        let big: Vec<u8> = (0..CHUNK_ELEMENTS * 2 + 7).map(|i| (i * 31 % 251) as u8).collect();
        assert_eq!(w.blob(b"first").unwrap(), 0);
        assert_eq!(w.begin().unwrap(), 1);
        for piece in big.chunks(1000) {
            w.push(piece).unwrap();
        }
        assert_eq!(w.blob(b"").unwrap(), 2);
        let lens = w.finish().unwrap();
        assert_eq!(lens, vec![5, big.len() as u64, 0]);
        let r = DataReader::open(&p, &lens).unwrap();
        assert_eq!(r.read(0).unwrap(), b"first");
        assert_eq!(r.read(1).unwrap(), big);
        assert!(r.read(2).unwrap().is_empty());
        let mut chunks = 0;
        r.for_each_chunk(1, |_, c| {
            assert!(c.len() <= CHUNK_ELEMENTS);
            chunks += 1;
            Ok(())
        })
        .unwrap();
        assert_eq!(chunks, 3);
        r.verify().unwrap();
        assert!(DataReader::open(&p, &[5, big.len() as u64 + 1, 0]).is_err());
        assert!(DataReader::open(&p, &[5]).is_err());
    }
}
