//! Input files opened for reading: regular files only. A device, FIFO,
//! socket or directory (also through a symlink) is refused before a byte
//! is read, so reading never blocks on a FIFO, never runs on without end
//! from `/dev/zero`, and costs what the file's size says.

use std::fs::File;
use std::io;
use std::os::unix::fs::OpenOptionsExt;
use std::path::Path;

/// Opens `path` (a symlink is followed) for reading if it is a regular
/// file.
///
/// The open does not block (`O_NONBLOCK`, which a regular file's reads
/// ignore), and the file's type is taken from the opened file itself, so
/// it cannot change between the check and the reads.
///
/// # Errors
/// The open's error, or [`io::ErrorKind::InvalidInput`] when `path` is not
/// a regular file.
pub fn open(path: &Path) -> io::Result<File> {
    let file = std::fs::OpenOptions::new().read(true).custom_flags(libc::O_NONBLOCK).open(path)?;
    let kind = file.metadata()?.file_type();
    if !kind.is_file() {
        use std::os::unix::fs::FileTypeExt;
        let what = if kind.is_dir() {
            "a directory"
        } else if kind.is_fifo() {
            "a FIFO"
        } else if kind.is_socket() {
            "a socket"
        } else {
            "a device"
        };
        return Err(io::Error::new(io::ErrorKind::InvalidInput, format!("it is {what}, not a regular file")));
    }
    Ok(file)
}

/// The whole content of the regular file `path`: [`open`], then read to
/// its end.
///
/// # Errors
/// As [`open`], and the read's error.
pub fn read(path: &Path) -> io::Result<Vec<u8>> {
    use io::Read;
    let mut file = open(path)?;
    let mut bytes = Vec::with_capacity(file.metadata().map_or(0, |m| m.len() as usize));
    file.read_to_end(&mut bytes)?;
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_regular_files_open() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("a.stl");
        std::fs::write(&file, b"abc").unwrap();
        assert_eq!(read(&file).unwrap(), b"abc");
        let link = dir.path().join("link.stl");
        std::os::unix::fs::symlink(&file, &link).unwrap();
        assert_eq!(read(&link).unwrap(), b"abc", "a symlink to a file is read");
        let fifo = dir.path().join("fifo.stl");
        let c = std::ffi::CString::new(fifo.as_os_str().as_encoded_bytes()).unwrap();
        // SAFETY: a valid C string naming a new path.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let zero = dir.path().join("zero.stl");
        std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
        for (path, what) in [(&fifo, "a FIFO"), (&zero, "a device"), (&dir.path().to_path_buf(), "a directory")] {
            let e = open(path).unwrap_err();
            assert_eq!(e.kind(), io::ErrorKind::InvalidInput, "{}", path.display());
            assert!(e.to_string().contains(what), "{e}");
        }
    }
}
