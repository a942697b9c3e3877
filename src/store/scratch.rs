//! Scratch arrays: bytes of a fixed layout written once, then read through
//! a memory map of their own by each piece of work ([`Scratch::view`]).
//! What a piece of work touched leaves the resident set when its view is
//! dropped (the pages stay in the page cache, which is not the process's),
//! so an array of millions of records costs memory only while a pass over
//! it runs. Without a folder the same bytes live in memory.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use memmap2::Mmap;

use super::{io_err, scratch_file, StoreError};

/// Bytes in memory (8-aligned, so every part casts), or a scratch file.
pub enum Scratch {
    /// In memory.
    Memory(Vec<u64>),
    /// In an unlinked scratch file ([`scratch_file`]) of `len` bytes.
    File {
        /// The file.
        file: File,
        /// The name it had (for errors).
        path: PathBuf,
        /// Its length.
        len: usize,
    },
}

impl Scratch {
    /// `len` bytes from `fill`, in memory, or written to a new scratch file
    /// in `dir` (named after `what`). Fails when writing the file does, or
    /// when `fill` writes other than `len` bytes to it.
    pub fn write(dir: Option<&Path>, what: &str, len: usize, fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>) -> Result<Self, StoreError> {
        match dir {
            None => {
                let mut words = vec![0u64; len.div_ceil(8)];
                let mut bytes: &mut [u8] = &mut bytemuck::cast_slice_mut(&mut words)[..len];
                fill(&mut bytes).expect("the buffer is sized to the layout");
                Ok(Scratch::Memory(words))
            }
            Some(dir) => {
                let (path, file) = scratch_file(dir, what)?;
                let mut w = BufWriter::with_capacity(1 << 20, &file);
                fill(&mut w).and_then(|_| w.flush()).map_err(io_err(&path))?;
                drop(w);
                let written = file.metadata().map_err(io_err(&path))?.len();
                if written != len as u64 {
                    return Err(StoreError::Corrupt { what: format!("{written} bytes written, {len} expected"), path, offset: 0 });
                }
                Ok(Scratch::File { file, path, len })
            }
        }
    }

    /// `len` zero bytes: a scratch file in `dir` to be filled by positioned
    /// writes, or zeroed memory.
    pub fn sized(dir: Option<&Path>, what: &str, len: usize) -> Result<Self, StoreError> {
        match dir {
            None => Ok(Scratch::Memory(vec![0u64; len.div_ceil(8)])),
            Some(dir) => {
                let (path, file) = scratch_file(dir, what)?;
                file.set_len(len as u64).map_err(io_err(&path))?;
                Ok(Scratch::File { file, path, len })
            }
        }
    }

    /// The bytes, borrowed, or mapped for one piece of work. The mapping
    /// is page-aligned, so a [`bytemuck`] cast of any 8-aligned part holds.
    pub fn view(&self) -> Result<ScratchView<'_>, StoreError> {
        match self {
            Scratch::Memory(words) => Ok(ScratchView::Memory(bytemuck::cast_slice(words))),
            Scratch::File { file, path, len } => {
                // SAFETY: the file is this process's own unlinked scratch file
                // (no other process can open it); it is written in full before
                // any view is taken and never written or truncated while a view
                // lives (the views borrow `self`), so the bytes stay unchanged.
                let map = unsafe { Mmap::map(file) }.map_err(io_err(path))?;
                if map.len() != *len {
                    return Err(StoreError::Corrupt { what: format!("{} bytes mapped, {len} expected", map.len()), path: path.clone(), offset: 0 });
                }
                Ok(ScratchView::Mapped(map))
            }
        }
    }

    /// A writer of the bytes in place, for filling a [`Scratch::sized`].
    pub fn writer(&mut self) -> ScratchWriter<'_> {
        ScratchWriter(match self {
            Scratch::Memory(words) => Writer::Memory(Mutex::new(bytemuck::cast_slice_mut(words))),
            Scratch::File { file, path, .. } => Writer::File(file, path),
        })
    }

    /// Number of bytes of a view (in memory, whole 8-byte words).
    pub fn len(&self) -> usize {
        match self {
            Scratch::Memory(words) => words.len() * 8,
            Scratch::File { len, .. } => *len,
        }
    }

    /// True without bytes.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Bytes of the scratch file (0 in memory).
    pub fn scratch_bytes(&self) -> u64 {
        match self {
            Scratch::Memory(_) => 0,
            Scratch::File { len, .. } => *len as u64,
        }
    }

    /// The file's name, or `<memory>`, for errors.
    pub fn path(&self) -> PathBuf {
        match self {
            Scratch::File { path, .. } => path.clone(),
            Scratch::Memory(_) => PathBuf::from("<memory>"),
        }
    }
}

/// Positioned writes into a [`Scratch`] made by [`Scratch::sized`], from
/// any thread ([`Scratch::writer`]).
pub struct ScratchWriter<'a>(Writer<'a>);

enum Writer<'a> {
    Memory(Mutex<&'a mut [u8]>),
    File(&'a File, &'a Path),
}

impl ScratchWriter<'_> {
    /// Writes `bytes` at `offset`. Fails only when writing the file does.
    pub fn put(&self, offset: usize, bytes: &[u8]) -> Result<(), StoreError> {
        match &self.0 {
            Writer::Memory(m) => {
                m.lock().unwrap_or_else(|e| e.into_inner())[offset..offset + bytes.len()].copy_from_slice(bytes);
                Ok(())
            }
            Writer::File(file, path) => file.write_all_at(bytes, offset as u64).map_err(io_err(path)),
        }
    }
}

/// The bytes of one view: borrowed memory or a mapping of its own.
pub enum ScratchView<'a> {
    /// Borrowed from a [`Scratch::Memory`].
    Memory(&'a [u8]),
    /// A mapping of a [`Scratch::File`].
    Mapped(Mmap),
}

impl std::ops::Deref for ScratchView<'_> {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        match self {
            ScratchView::Memory(b) => b,
            ScratchView::Mapped(m) => m,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_reads_back_what_memory_holds() {
        let dir = tempfile::tempdir().unwrap();
        let bytes: Vec<u8> = (0..100_003u32).map(|i| (i * 7 % 251) as u8).collect();
        let fill = |w: &mut dyn Write| w.write_all(&bytes);
        let mem = Scratch::write(None, "t", bytes.len(), fill).unwrap();
        let file = Scratch::write(Some(dir.path()), "t", bytes.len(), fill).unwrap();
        assert_eq!((mem.scratch_bytes(), file.scratch_bytes()), (0, bytes.len() as u64));
        assert_eq!(&mem.view().unwrap()[..bytes.len()], &bytes[..]);
        assert_eq!(&file.view().unwrap()[..], &bytes[..]);
        // Nothing is left in the folder: the file is unlinked at once.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }

    #[test]
    fn a_short_fill_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let e = Scratch::write(Some(dir.path()), "t", 10, |w| w.write_all(&[1, 2, 3])).err().unwrap();
        assert!(matches!(e, StoreError::Corrupt { .. }), "{e}");
    }
}
