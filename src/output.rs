//! Final output files (the VDB files, `mesh`'s STL, the PLY point cloud,
//! the JSON report): where they may go and how they are written.
//!
//! **Targets.** An output goes only to a regular file or to a new name
//! ([`check_target`]): a device, FIFO, socket, folder or symbolic link at
//! the output's path is an error, so nothing is ever written through a
//! link or into a device. [`prepare`] checks all outputs of a run before
//! any work: each target, the length of its name, that none is an input
//! and that no two are the same file; it creates their folders and removes
//! stale temporaries from them.
//!
//! **Writing.** The bytes go to a [`Temporary`] in the output's own folder,
//! `.NAME.medzone-PID-N.tmp` (NAME shortened so the whole name stays within
//! the file system's `NAME_MAX`), created with `O_CREAT | O_EXCL |
//! O_NOFOLLOW`, so it is always a new file of this process and never a
//! link or someone else's file. Once complete it is fsynced and renamed
//! over the output (the target checked again first); on any failure it is
//! removed, so an output's path holds either its old content or the whole
//! new file.
//!
//! **Stopping.** Every temporary alive is in a registry: a process that
//! stops on purpose (over its memory limit, on SIGINT, SIGTERM or SIGHUP
//! ([`end_on_signals`]), on a closed pipe) calls [`abandon`], which removes
//! them and refuses new ones. One killed outright (SIGKILL, a crash) leaves
//! its temporary; [`remove_stale`] removes it from the folder when a later
//! run writes there, once the process that made it is gone.

use std::ffi::{OsStr, OsString};
use std::fs::{self, File, OpenOptions};
use std::io;
use std::os::unix::ffi::{OsStrExt, OsStringExt};
use std::os::unix::fs::{FileTypeExt, MetadataExt, OpenOptionsExt};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering, Ordering::Relaxed};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, SystemTime};

/// The longest file name assumed when the file system does not say.
pub const DEFAULT_NAME_MAX: usize = 255;

/// Temporaries alive, and whether [`abandon`] was called.
struct Registry {
    live: Vec<PathBuf>,
    abandoned: bool,
}

static REGISTRY: Mutex<Registry> = Mutex::new(Registry { live: Vec::new(), abandoned: false });

/// Serial number of the next temporary of this process.
static SERIAL: AtomicU64 = AtomicU64::new(0);

fn registry() -> MutexGuard<'static, Registry> {
    REGISTRY.lock().unwrap_or_else(|e| e.into_inner())
}

fn refused(msg: String) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidInput, msg)
}

/// The folder an output goes to (`.` for a bare name).
pub fn folder_of(path: &Path) -> &Path {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

/// Checks that an output may be written at `path`: nothing is there, or a
/// regular file (which the output replaces). A symbolic link (to anything),
/// a folder, a device, a FIFO or a socket is an error saying what is there;
/// so is a path that does not end in a file name.
pub fn check_target(path: &Path) -> io::Result<()> {
    check_target_named(path, &path.display().to_string())
}

/// [`check_target`], naming the output `name` in its messages.
fn check_target_named(path: &Path, name: &str) -> io::Result<()> {
    let last = path.as_os_str().as_bytes().rsplit(|&c| c == b'/').next().unwrap_or_default();
    if path.file_name().is_none() || matches!(last, b"" | b"." | b"..") {
        return Err(refused(format!("{name} is not a file name")));
    }
    let t = match fs::symlink_metadata(path) {
        Ok(m) => m.file_type(),
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(io::Error::new(e.kind(), format!("{name}: {e}"))),
    };
    let what = if t.is_file() {
        return Ok(());
    } else if t.is_symlink() {
        return Err(refused(format!("{name} is a symbolic link; outputs are never written through links (give the path it points to, or remove the link)")));
    } else if t.is_dir() {
        "a folder"
    } else if t.is_char_device() {
        "a character device"
    } else if t.is_block_device() {
        "a block device"
    } else if t.is_fifo() {
        "a FIFO"
    } else if t.is_socket() {
        "a socket"
    } else {
        "not a regular file"
    };
    Err(refused(format!("{name} is {what}; outputs go only to regular files or new names")))
}

/// The longest file name the file system holding `dir` allows
/// (`pathconf(_PC_NAME_MAX)`; [`DEFAULT_NAME_MAX`] when it does not say or
/// `dir` does not exist yet).
pub fn name_max(dir: &Path) -> usize {
    let Ok(c) = std::ffi::CString::new(dir.as_os_str().as_bytes()) else { return DEFAULT_NAME_MAX };
    // SAFETY: `c` is a valid NUL-terminated string for the whole call;
    // pathconf only reads it.
    let n = unsafe { libc::pathconf(c.as_ptr(), libc::_PC_NAME_MAX) };
    if n > 0 {
        n as usize
    } else {
        DEFAULT_NAME_MAX
    }
}

/// The name of the `serial`-th temporary of process `pid` for an output
/// named `name`: `.NAME.medzone-PID-N.tmp`, NAME cut (at a character
/// boundary when it is UTF-8) so the result has at most `name_max` bytes.
pub fn temporary_name(name: &OsStr, pid: u32, serial: u64, name_max: usize) -> OsString {
    let suffix = format!(".medzone-{pid}-{serial}.tmp");
    let room = name_max.saturating_sub(1 + suffix.len()).max(1);
    let bytes = name.as_bytes();
    let mut keep = bytes.len().min(room);
    if let Ok(s) = std::str::from_utf8(bytes) {
        while !s.is_char_boundary(keep) {
            keep -= 1;
        }
    }
    let mut out = Vec::with_capacity(1 + keep + suffix.len());
    out.push(b'.');
    out.extend_from_slice(&bytes[..keep]);
    out.extend_from_slice(suffix.as_bytes());
    OsString::from_vec(out)
}

/// The process id in a file name of this scheme: an output's temporary
/// (`.NAME.medzone-PID-N.tmp`, from [`temporary_name`]) or a scratch file
/// (`.medzone-WHAT-PID-N.tmp`, [`crate::store::spill::scratch_file`]).
pub fn temporary_pid(file_name: &OsStr) -> Option<u32> {
    // Read from the right: NAME may hold anything, even a cut character.
    fn cut(b: &[u8]) -> Option<(&[u8], &[u8])> {
        let at = b.iter().rposition(|&c| c == b'-')?;
        Some((&b[..at], &b[at + 1..]))
    }
    let (rest, serial) = cut(file_name.as_bytes().strip_suffix(b".tmp")?)?;
    let (rest, pid) = cut(rest)?;
    let digits = |t: &[u8]| !t.is_empty() && t.iter().all(u8::is_ascii_digit);
    if !digits(serial) || !digits(pid) {
        return None;
    }
    let output = rest.strip_suffix(b".medzone").is_some_and(|name| name.len() > 1 && name[0] == b'.');
    let scratch = rest.strip_prefix(b".medzone-").is_some_and(|what| !what.is_empty() && !what.contains(&b'.'));
    let pid: u32 = std::str::from_utf8(pid).ok()?.parse().ok()?;
    ((output || scratch) && pid > 0 && pid <= i32::MAX as u32).then_some(pid)
}

/// A new file an output is written to before it is renamed into place;
/// removed when dropped without [`Temporary::commit`].
pub struct Temporary {
    path: PathBuf,
    target: PathBuf,
    file: Option<File>,
    placed: bool,
}

impl Temporary {
    /// Checks `target` ([`check_target`]) and creates a new temporary for
    /// it in its folder (`O_CREAT | O_EXCL | O_NOFOLLOW`, mode 0666 less
    /// the umask), registered until it is committed or dropped.
    ///
    /// # Errors
    /// The target's refusal, the file system's errors, or refusal after
    /// [`abandon`].
    pub fn create(target: &Path) -> io::Result<Temporary> {
        check_target(target)?;
        Self::create_with(target, &SERIAL)
    }

    fn create_with(target: &Path, serial: &AtomicU64) -> io::Result<Temporary> {
        let dir = folder_of(target);
        let name = target.file_name().expect("check_target: a file name");
        let max = name_max(dir);
        let pid = std::process::id();
        let mut tries = 0;
        loop {
            let path = dir.join(temporary_name(name, pid, serial.fetch_add(1, Relaxed), max));
            let mut reg = registry();
            if reg.abandoned {
                return Err(io::Error::other("the process is stopping: no new output is started"));
            }
            match OpenOptions::new().write(true).create_new(true).mode(0o666).custom_flags(libc::O_NOFOLLOW).open(&path) {
                Ok(file) => {
                    reg.live.push(path.clone());
                    return Ok(Temporary { path, target: target.to_path_buf(), file: Some(file), placed: false });
                }
                // Something (a file, a link) already has this name: never
                // touch it, take the next serial.
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists && tries < 64 => tries += 1,
                Err(e) => return Err(io::Error::new(e.kind(), format!("creating the temporary file {}: {e}", path.display()))),
            }
        }
    }

    /// The open file.
    pub fn file(&mut self) -> &mut File {
        self.file.as_mut().expect("a temporary's file is open until it is committed")
    }

    /// Where the temporary is.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Fsyncs the file, checks the target again and renames the file over
    /// it (then fsyncs the folder, best effort). On error the temporary is
    /// removed and the target is untouched.
    pub fn commit(mut self) -> io::Result<()> {
        let file = self.file.take().expect("committed once");
        file.sync_all()?;
        drop(file);
        {
            let mut reg = registry();
            if reg.abandoned {
                return Err(io::Error::other("the process is stopping: the output is not put in place"));
            }
            check_target(&self.target)?;
            fs::rename(&self.path, &self.target)
                .map_err(|e| io::Error::new(e.kind(), format!("renaming {} to {}: {e}", self.path.display(), self.target.display())))?;
            reg.live.retain(|p| p != &self.path);
            self.placed = true;
        }
        if let Ok(d) = File::open(folder_of(&self.target)) {
            let _ = d.sync_all();
        }
        Ok(())
    }
}

impl Drop for Temporary {
    fn drop(&mut self) {
        if !self.placed {
            self.file = None;
            let mut reg = registry();
            // Gone already if [`abandon`] removed it.
            let _ = fs::remove_file(&self.path);
            reg.live.retain(|p| p != &self.path);
        }
    }
}

/// Writes an output: `fill` writes its bytes into a new [`Temporary`],
/// which is then committed. On any error (`fill`'s included) the target is
/// untouched and the temporary removed.
pub fn write_with<E: From<io::Error>>(target: &Path, fill: impl FnOnce(&mut File) -> Result<(), E>) -> Result<(), E> {
    let mut tmp = Temporary::create(target)?;
    fill(tmp.file())?;
    tmp.commit()?;
    Ok(())
}

/// Removes every temporary alive and makes later [`Temporary::create`]
/// and [`Temporary::commit`] fail: for a process about to exit, so that it
/// leaves no temporary and no partial output. Outputs already in place
/// stay.
pub fn abandon() {
    let mut reg = registry();
    reg.abandoned = true;
    for p in reg.live.drain(..) {
        let _ = fs::remove_file(p);
    }
}

/// Start time of process `pid` (`/proc`), if known.
fn process_start(pid: u32) -> Option<SystemTime> {
    let stat = fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name (which may hold spaces and parentheses):
    // state is field 3, the start time in clock ticks since boot field 22.
    let ticks: u64 = stat[stat.rfind(')')? + 1..].split_whitespace().nth(19)?.parse().ok()?;
    let boot: u64 = fs::read_to_string("/proc/stat").ok()?.lines().find_map(|l| l.strip_prefix("btime ")?.trim().parse().ok())?;
    // SAFETY: sysconf takes no pointers.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if hz <= 0 {
        return None;
    }
    Some(SystemTime::UNIX_EPOCH + Duration::from_secs(boot) + Duration::from_secs_f64(ticks as f64 / hz as f64))
}

/// Whether a temporary of process `pid`, last modified at `modified`, is
/// left over: that process is gone, or the process with that id now
/// started after the file was last written (the id was reused; two
/// seconds' margin for the coarse boot time).
fn is_stale(pid: u32, modified: SystemTime) -> bool {
    // SAFETY: kill with signal 0 only checks that the process exists; the
    // id is positive (checked by `temporary_pid`), so it names one process.
    let gone = unsafe { libc::kill(pid as libc::pid_t, 0) } != 0 && io::Error::last_os_error().raw_os_error() == Some(libc::ESRCH);
    gone || process_start(pid).is_some_and(|start| modified + Duration::from_secs(2) < start)
}

/// Removes from `dir` the temporaries of this naming scheme (an output's,
/// or a scratch file's) left by processes that are gone
/// ([`temporary_pid`], `is_stale`); gives the paths removed. Only
/// regular files are removed; a file of a running process is kept.
pub fn remove_stale(dir: &Path) -> io::Result<Vec<PathBuf>> {
    let mut removed = Vec::new();
    for entry in fs::read_dir(dir)? {
        let Ok(entry) = entry else { continue };
        let name = entry.file_name();
        let Some(pid) = temporary_pid(&name) else { continue };
        let path = entry.path();
        let Ok(m) = fs::symlink_metadata(&path) else { continue };
        if !m.file_type().is_file() || registry().live.contains(&path) {
            continue;
        }
        let modified = m.modified().unwrap_or(SystemTime::UNIX_EPOCH);
        if is_stale(pid, modified) && fs::remove_file(&path).is_ok() {
            removed.push(path);
        }
    }
    Ok(removed)
}

/// One output of a run, for [`prepare`]: its path and how the user named
/// it in messages (`--report r.json`, `-o part_0002.vdb (γ 0.5)`).
pub struct Planned {
    /// How the output is named in messages.
    pub label: String,
    /// Where it goes.
    pub path: PathBuf,
}

/// The identity of a file for comparisons: its canonical path (the
/// folder's canonical path and the name, for a new file) and, when it
/// exists, its device and inode.
#[derive(Clone, Debug)]
struct Identity {
    path: PathBuf,
    inode: Option<(u64, u64)>,
}

impl Identity {
    fn same(&self, other: &Identity) -> bool {
        self.path == other.path || (self.inode.is_some() && self.inode == other.inode)
    }
}

fn identity_of_output(path: &Path) -> io::Result<Identity> {
    let dir = folder_of(path);
    let canonical = fs::canonicalize(dir).map_err(|e| io::Error::new(e.kind(), format!("{}: {e}", dir.display())))?;
    let path_c = canonical.join(path.file_name().expect("check_target: a file name"));
    let inode = fs::symlink_metadata(&path_c).ok().map(|m| (m.dev(), m.ino()));
    Ok(Identity { path: path_c, inode })
}

/// Checks and prepares the outputs of a run before any work: each target
/// ([`check_target`]) and the length of its name (at most the file
/// system's `NAME_MAX`; the temporaries always fit), creates its folder,
/// then checks that no output is one of `inputs` (by canonical path or
/// device and inode) and that no two outputs are the same file, and
/// removes stale temporaries from the folders ([`remove_stale`]). Gives
/// the stale temporaries removed. Inputs that cannot be resolved (missing
/// files) are left for the reader to report.
///
/// # Errors
/// One message naming the output (by its label) and what is wrong.
pub fn prepare(outputs: &[Planned], inputs: &[&Path]) -> io::Result<Vec<PathBuf>> {
    let mut removed = Vec::new();
    for dir in &check(outputs, inputs)? {
        removed.extend(remove_stale(dir)?);
    }
    Ok(removed)
}

/// [`prepare`] without removing stale temporaries: for a task of a plan,
/// which may share its output folders with tasks on other machines, whose
/// process ids mean nothing here. Gives the outputs' folders, canonical
/// and distinct.
///
/// # Errors
/// As [`prepare`].
pub fn check(outputs: &[Planned], inputs: &[&Path]) -> io::Result<Vec<PathBuf>> {
    for o in outputs {
        let dir = folder_of(&o.path);
        let max = name_max(dir.ancestors().find(|a| a.exists()).unwrap_or(Path::new(".")));
        if let Some(name) = o.path.file_name().filter(|n| n.len() > max) {
            return Err(refused(format!(
                "{}: the file name {} is {} bytes, longer than the {max} the file system allows",
                o.label,
                name.to_string_lossy(),
                name.len()
            )));
        }
        check_target_named(&o.path, &o.label)?;
    }
    let mut folders: Vec<PathBuf> = Vec::new();
    for o in outputs {
        let dir = folder_of(&o.path);
        fs::create_dir_all(dir).map_err(|e| io::Error::new(e.kind(), format!("{}: creating the folder {}: {e}", o.label, dir.display())))?;
        let canonical = fs::canonicalize(dir).map_err(|e| io::Error::new(e.kind(), format!("{}: {e}", dir.display())))?;
        if !folders.contains(&canonical) {
            folders.push(canonical);
        }
    }
    let ids: Vec<Identity> = outputs.iter().map(|o| identity_of_output(&o.path)).collect::<io::Result<_>>()?;
    for input in inputs {
        let Ok(path) = fs::canonicalize(input) else { continue };
        let inode = fs::metadata(&path).ok().map(|m| (m.dev(), m.ino()));
        let id = Identity { path, inode };
        if let Some((o, _)) = outputs.iter().zip(&ids).find(|(_, oid)| oid.same(&id)) {
            return Err(refused(format!("{} is the input {}; an output never replaces its input", o.label, input.display())));
        }
    }
    for (i, a) in ids.iter().enumerate() {
        if let Some(j) = ids[..i].iter().position(|b| b.same(a)) {
            return Err(refused(format!("{} and {} are the same file; each output of a run needs a path of its own", outputs[j].label, outputs[i].label)));
        }
    }
    Ok(folders)
}

/// The signals [`end_on_signals`] handles.
const STOP_SIGNALS: [(libc::c_int, &str); 3] = [(libc::SIGINT, "SIGINT"), (libc::SIGTERM, "SIGTERM"), (libc::SIGHUP, "SIGHUP")];

/// Makes SIGINT, SIGTERM and SIGHUP end the process cleanly: blocks them in
/// the calling thread (and so in every thread started after it: call this
/// first in `main`) and starts a thread that waits for them with
/// `sigwait`. On one it calls [`abandon`] (the temporaries go), then
/// `report` with the signal's name, and ends the process by that signal
/// (its default action), so the parent sees what ended it. A signal the
/// process inherited as ignored (`nohup`) stays ignored.
///
/// # Errors
/// When the mask cannot be set or the thread cannot start.
pub fn end_on_signals(report: fn(&str)) -> io::Result<()> {
    // SAFETY: sigset_t is plain data that sigemptyset initialises; the
    // calls get valid pointers to it and to a zeroed sigaction, which
    // sigaction only writes.
    let set = unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        for (sig, _) in STOP_SIGNALS {
            let mut old: libc::sigaction = std::mem::zeroed();
            if libc::sigaction(sig, std::ptr::null(), &mut old) == 0 && old.sa_sigaction == libc::SIG_IGN {
                continue;
            }
            libc::sigaddset(&mut set, sig);
        }
        let r = libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
        if r != 0 {
            return Err(io::Error::from_raw_os_error(r));
        }
        set
    };
    std::thread::Builder::new().name("medzone-signals".into()).spawn(move || {
        let mut sig: libc::c_int = 0;
        // SAFETY: `set` and `sig` are valid for the call.
        while unsafe { libc::sigwait(&set, &mut sig) } != 0 {}
        STOPPING.store(true, Ordering::SeqCst);
        abandon();
        let name = STOP_SIGNALS.iter().find(|(s, _)| *s == sig).map_or("a signal", |(_, n)| n);
        report(name);
        // SAFETY: restores the default action of `sig`, unblocks it in this
        // thread and raises it there, which ends the process; `_exit` is
        // the fallback should it return.
        unsafe {
            libc::signal(sig, libc::SIG_DFL);
            let mut one: libc::sigset_t = std::mem::zeroed();
            libc::sigemptyset(&mut one);
            libc::sigaddset(&mut one, sig);
            libc::pthread_sigmask(libc::SIG_UNBLOCK, &one, std::ptr::null_mut());
            libc::raise(sig);
            libc::_exit(128 + sig);
        }
    })?;
    HANDLED.lock().unwrap_or_else(|e| e.into_inner()).replace(set);
    Ok(())
}

/// Set once the signal thread has taken a signal.
static STOPPING: AtomicBool = AtomicBool::new(false);

/// The signals the thread of [`end_on_signals`] waits for, once it runs.
static HANDLED: Mutex<Option<libc::sigset_t>> = Mutex::new(None);

/// Call before the process exits on its own: if a stop signal has arrived
/// (taken by the signal thread, or still pending for it), this waits for
/// that thread to end the process by the signal instead of letting the
/// process exit as though it had finished.
pub fn hold_if_stopping() {
    let Some(set) = *HANDLED.lock().unwrap_or_else(|e| e.into_inner()) else { return };
    // SAFETY: `pending` is plain data that sigpending fills; sigismember
    // reads it and `set`.
    let pending = unsafe {
        let mut pending: libc::sigset_t = std::mem::zeroed();
        libc::sigpending(&mut pending) == 0 && STOP_SIGNALS.iter().any(|&(sig, _)| libc::sigismember(&set, sig) == 1 && libc::sigismember(&pending, sig) == 1)
    };
    if STOPPING.load(Ordering::SeqCst) || pending {
        loop {
            std::thread::park();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        v.sort();
        v
    }

    #[test]
    fn targets_other_than_regular_files_or_new_names_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        check_target(&d.join("new.vdb")).unwrap();
        fs::write(d.join("old.vdb"), b"x").unwrap();
        check_target(&d.join("old.vdb")).unwrap();
        std::os::unix::fs::symlink(d.join("old.vdb"), d.join("link.vdb")).unwrap();
        std::os::unix::fs::symlink(d.join("nowhere"), d.join("dangling.vdb")).unwrap();
        fs::create_dir(d.join("sub")).unwrap();
        let fifo = std::ffi::CString::new(d.join("fifo").as_os_str().as_bytes()).unwrap();
        // SAFETY: a valid path string.
        assert_eq!(unsafe { libc::mkfifo(fifo.as_ptr(), 0o644) }, 0);
        let _sock = std::os::unix::net::UnixListener::bind(d.join("sock")).unwrap();
        for (name, what) in [("link.vdb", "symbolic link"), ("dangling.vdb", "symbolic link"), ("sub", "a folder"), ("fifo", "a FIFO"), ("sock", "a socket")] {
            let e = check_target(&d.join(name)).unwrap_err();
            assert!(e.to_string().contains(what), "{name}: {e}");
        }
        let e = check_target(Path::new("/dev/null")).unwrap_err();
        assert!(e.to_string().contains("character device"), "{e}");
        assert!(check_target(&d.join("sub/")).is_err() && check_target(Path::new("/")).is_err());
        // Writing refuses them too, and leaves them as they were.
        assert!(write_with(&d.join("link.vdb"), |f| f.write_all(b"new")).is_err());
        assert_eq!(fs::read(d.join("old.vdb")).unwrap(), b"x");
        assert!(fs::symlink_metadata(d.join("link.vdb")).unwrap().file_type().is_symlink());
        assert!(write_with(&d.join("fifo"), |f| f.write_all(b"new")).is_err());
        assert!(fs::symlink_metadata(d.join("fifo")).unwrap().file_type().is_fifo());
        assert_eq!(names(d), ["dangling.vdb", "fifo", "link.vdb", "old.vdb", "sock", "sub"]);
    }

    #[test]
    fn writes_replace_regular_files_and_failures_leave_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let out = d.join("out.vdb");
        write_with(&out, |f| f.write_all(b"first")).unwrap();
        write_with(&out, |f| f.write_all(b"second")).unwrap();
        assert_eq!(fs::read(&out).unwrap(), b"second");
        let r: io::Result<()> = write_with(&out, |f| {
            f.write_all(b"partial")?;
            Err(io::Error::other("failed half way"))
        });
        assert!(r.is_err());
        assert_eq!(fs::read(&out).unwrap(), b"second");
        assert_eq!(names(d), ["out.vdb"]);
        assert!(registry().live.iter().all(|p| !p.starts_with(d)));
    }

    #[test]
    fn temporaries_never_follow_or_replace_what_has_their_name() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        fs::write(d.join("victim.txt"), b"keep me").unwrap();
        let out = d.join("out.vdb");
        // Links at the names the next temporaries of this process would take.
        let serial = AtomicU64::new(1000);
        let max = name_max(d);
        for n in 1000..1010 {
            let name = temporary_name(OsStr::new("out.vdb"), std::process::id(), n, max);
            std::os::unix::fs::symlink(d.join("victim.txt"), d.join(&name)).unwrap();
        }
        let mut tmp = Temporary::create_with(&out, &serial).unwrap();
        tmp.file().write_all(b"output").unwrap();
        assert_eq!(tmp.path(), d.join(temporary_name(OsStr::new("out.vdb"), std::process::id(), 1010, max)));
        tmp.commit().unwrap();
        assert_eq!(fs::read(d.join("victim.txt")).unwrap(), b"keep me");
        assert_eq!(fs::read(&out).unwrap(), b"output");
        assert_eq!(names(d).len(), 12, "the ten links, the victim and the output");
    }

    #[test]
    fn a_target_turned_into_a_link_while_writing_is_not_replaced() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        fs::write(d.join("victim.txt"), b"keep me").unwrap();
        let out = d.join("out.vdb");
        let mut tmp = Temporary::create(&out).unwrap();
        tmp.file().write_all(b"output").unwrap();
        std::os::unix::fs::symlink(d.join("victim.txt"), &out).unwrap();
        assert!(tmp.commit().is_err());
        assert!(fs::symlink_metadata(&out).unwrap().file_type().is_symlink());
        assert_eq!(fs::read(d.join("victim.txt")).unwrap(), b"keep me");
        assert_eq!(names(d), ["out.vdb", "victim.txt"]);
    }

    #[test]
    fn temporary_names_fit_the_longest_output_name() {
        let dir = tempfile::tempdir().unwrap();
        let max = name_max(dir.path());
        // Two-byte characters at odd offsets: the cut falls inside one.
        let long = "a".to_string() + &"é".repeat(120) + "aaaaaaaaaa.vdb";
        let name = long.as_str();
        assert_eq!(name.len(), DEFAULT_NAME_MAX);
        let t = temporary_name(OsStr::new(name), i32::MAX as u32, u64::MAX, max);
        assert!(t.len() <= max, "{} bytes", t.len());
        assert!(t.to_str().is_some(), "cut at a character boundary");
        assert_eq!(temporary_pid(&t), Some(i32::MAX as u32));
        let t = temporary_name(OsStr::new(name), 4_194_304, 7, max);
        assert_eq!(temporary_pid(&t), Some(4_194_304));
        // A 255-byte output is written through such a temporary.
        let out = dir.path().join(name);
        write_with(&out, |f| f.write_all(b"x")).unwrap();
        assert_eq!(names(dir.path()), [name]);
    }

    #[test]
    fn temporary_names_are_recognised_and_nothing_else() {
        let pid = |s: &str| temporary_pid(OsStr::new(s));
        assert_eq!(pid(".out.vdb.medzone-123-0.tmp"), Some(123));
        assert_eq!(pid(".a.medzone-b.medzone-9-18.tmp"), Some(9));
        assert_eq!(pid(".medzone-spill-77-3.tmp"), Some(77));
        assert_eq!(pid(".medzone-ma-points-77-3.tmp"), Some(77));
        assert_eq!(pid(&temporary_name(OsStr::new("x.ply"), 5, 1, 255).to_string_lossy()), Some(5));
        for other in [
            "out.vdb.tmp",
            "out.vdb.medzone-123-0.tmp",
            ".medzone-123-0.tmp",
            "..medzone-123-0.tmp",
            ".out.vdb.medzone-12a-0.tmp",
            ".out.vdb.medzone-123-.tmp",
            ".out.vdb.medzone-0-1.tmp",
            ".out.vdb.medzone-4294967295-1.tmp",
            ".out.vdb.medzone-123-0.tmpx",
            "report.json.tmp",
        ] {
            assert_eq!(pid(other), None, "{other}");
        }
    }

    #[test]
    fn stale_temporaries_of_gone_processes_are_removed() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        let mut sleeper = std::process::Command::new("sleep").arg("30").spawn().unwrap();
        let alive = sleeper.id();
        let put = |name: &OsStr| {
            fs::write(d.join(name), b"x").unwrap();
            d.join(name)
        };
        let of_dead = put(&temporary_name(OsStr::new("out.vdb"), dead, 0, 255));
        let of_alive = put(&temporary_name(OsStr::new("out.vdb"), alive, 0, 255));
        // Older than the process now holding the id: left by an earlier one.
        let reused = put(&temporary_name(OsStr::new("old.vdb"), alive, 1, 255));
        File::options().write(true).open(&reused).unwrap().set_modified(SystemTime::now() - Duration::from_secs(3600)).unwrap();
        let scratch = put(OsStr::new(&format!(".medzone-spill-{dead}-4.tmp")));
        let users = put(OsStr::new("out.vdb.tmp"));
        let ours_live = Temporary::create(&d.join("mine.vdb")).unwrap();
        let mut removed = remove_stale(d).unwrap();
        removed.sort();
        let mut want = vec![of_dead, reused, scratch];
        want.sort();
        assert_eq!(removed, want);
        assert!(of_alive.exists() && users.exists() && ours_live.path().exists());
        sleeper.kill().unwrap();
        sleeper.wait().unwrap();
        assert_eq!(remove_stale(d).unwrap(), [of_alive]);
    }

    #[test]
    fn prepare_refuses_inputs_and_shared_paths_and_creates_folders() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        fs::write(d.join("in.stl"), b"solid").unwrap();
        fs::hard_link(d.join("in.stl"), d.join("hard.stl")).unwrap();
        fs::create_dir(d.join("sub")).unwrap();
        let plan = |v: &[(&str, PathBuf)]| -> Vec<Planned> { v.iter().map(|(l, p)| Planned { label: l.to_string(), path: p.clone() }).collect() };
        let input = d.join("in.stl");
        let err = |v: &[(&str, PathBuf)]| prepare(&plan(v), &[&input]).unwrap_err().to_string();
        let e = err(&[("-o", d.join("sub/../in.stl"))]);
        assert!(e.contains("is the input"), "{e}");
        let e = err(&[("-o", d.join("hard.stl"))]);
        assert!(e.contains("is the input"), "{e}");
        let e = err(&[("-o", d.join("a.vdb")), ("--report", d.join("sub/../a.vdb"))]);
        assert!(e.contains("-o and --report are the same file"), "{e}");
        let e = err(&[("-o", d.join("x").join("a".repeat(256)))]);
        assert!(e.contains("256 bytes"), "{e}");
        // A missing input is left to the reader; missing folders are made.
        let removed = prepare(&plan(&[("-o", d.join("new/deeper/a.vdb")), ("--report", d.join("r.json"))]), &[&d.join("missing.stl")]).unwrap();
        assert!(removed.is_empty());
        assert!(d.join("new/deeper").is_dir());
        assert!(!d.join("x").exists(), "no folder is made for a refused run");
    }
}
