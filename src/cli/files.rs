//! Output files: every path checked before any work, and a command's outputs appearing together
//! or not at all (docs/guide.md, Outputs: the rules).
//!
//! Each output is written to a temporary file in its target's folder while the command runs
//! (streamed, so a 10⁹-row CSV costs no memory), and renamed onto its target only when every
//! output and stdout have been written; on any error, and on any terminating signal that can be
//! caught, the temporary files (and the folders the command made) are removed. A symlink is
//! written through (the temporary file and the rename in its target's folder); a device or FIFO
//! is written in place, as the data is made, and so is an inherited descriptor (`/dev/stdout`,
//! `/dev/fd/N`, `/proc/self/fd/N`, `>(cmd)`), through a duplicate of it, so that its offset and
//! append mode hold. A replaced file keeps its mode; one this user could not write in place, or
//! with other hard links (which a rename would split from it), is refused before any work. Each
//! target is locked while the command runs, so two commands never mix their files.

use std::fs::{File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::os::unix::ffi::OsStrExt;
use std::os::unix::fs::{FileTypeExt, MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicI32, AtomicU64, Ordering};
use std::sync::Mutex;

/// Why an output cannot be written, naming the flag and the path.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    #[error("{flag} {path}: {message}")]
    Path { flag: String, path: String, message: String },
    #[error("{flag} {path} and {other_flag} {other_path} are the same file; give each output its own path")]
    Collision { flag: String, path: String, other_flag: String, other_path: String },
    #[error("{flag} {path}")]
    Io {
        flag: String,
        path: String,
        #[source]
        source: io::Error,
    },
    #[error("stdout")]
    Stdout(#[source] io::Error),
}

impl FileError {
    /// The message with its causes, `a: b: c` (for errors carried on as text).
    pub fn describe(&self) -> String {
        let mut text = self.to_string();
        let mut cause = std::error::Error::source(self);
        while let Some(c) = cause {
            text.push_str(&format!(": {c}"));
            cause = c.source();
        }
        text
    }
}

/// What a signal must clean up: temporary files and locks to remove, folders made to remove
/// (when empty). The commit holds this lock while it renames, so a signal then waits for the
/// renames to finish: the outputs are all new or all old, never some of each.
struct Leftovers {
    files: Vec<PathBuf>,
    folders: Vec<PathBuf>,
}

static LEFTOVERS: Mutex<Leftovers> = Mutex::new(Leftovers { files: Vec::new(), folders: Vec::new() });

fn leftovers() -> std::sync::MutexGuard<'static, Leftovers> {
    LEFTOVERS.lock().unwrap_or_else(|e| e.into_inner())
}

fn register(path: &Path) {
    leftovers().files.push(path.to_path_buf());
}

fn unregister(path: &Path) {
    leftovers().files.retain(|p| p != path);
}

/// The write end of the pipe the signal handler writes the signal's number to.
static SIGNAL_PIPE: AtomicI32 = AtomicI32::new(-1);

/// The signals whose default action ends the process and that a process can catch.
const TERMINATING: [libc::c_int; 11] = [
    libc::SIGINT,
    libc::SIGTERM,
    libc::SIGHUP,
    libc::SIGQUIT,
    libc::SIGUSR1,
    libc::SIGUSR2,
    libc::SIGALRM,
    libc::SIGVTALRM,
    libc::SIGPROF,
    libc::SIGXCPU,
    libc::SIGXFSZ,
];

extern "C" fn on_signal(signal: libc::c_int) {
    let byte = signal as u8;
    // SAFETY: write(2) is async-signal-safe; the pipe's write end lives as long as the process.
    unsafe { libc::write(SIGNAL_PIPE.load(Ordering::Relaxed), (&byte as *const u8).cast(), 1) };
}

/// Installs the handler of every catchable terminating signal: it removes the temporary files,
/// the locks and the folders the command made, then exits with 128 + the signal's number, so an
/// interrupted command leaves nothing behind. Call once, from `main`. (The handler only writes
/// the signal to a pipe; a thread does the work, outside the signal context.)
pub fn remove_temporaries_on_signal() {
    let mut fds = [0 as libc::c_int; 2];
    // SAFETY: pipe2 writes two descriptors into the array it is given.
    if unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC) } != 0 {
        return;
    }
    SIGNAL_PIPE.store(fds[1], Ordering::Relaxed);
    let read_end = fds[0];
    let spawned = std::thread::Builder::new().name("psicert-signals".into()).spawn(move || loop {
        let mut byte = 0u8;
        // SAFETY: reads one byte into a local from a descriptor this thread owns.
        let n = unsafe { libc::read(read_end, (&mut byte as *mut u8).cast(), 1) };
        if n == 1 {
            let mut left = leftovers();
            for p in left.files.drain(..) {
                let _ = std::fs::remove_file(p);
            }
            for d in left.folders.drain(..).rev() {
                let _ = std::fs::remove_dir(d);
            }
            std::process::exit(128 + i32::from(byte));
        }
    });
    if spawned.is_err() {
        return;
    }
    for signal in TERMINATING {
        // SAFETY: a zeroed sigaction with a handler that is an `extern "C" fn(c_int)`.
        unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_signal as *const () as libc::sighandler_t;
            action.sa_flags = libc::SA_RESTART;
            libc::sigemptyset(&mut action.sa_mask);
            libc::sigaction(signal, &action, std::ptr::null_mut());
        }
    }
}

/// How a target is written.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    /// A regular file (or a new one): a temporary file, then a rename.
    File,
    /// A device, FIFO or socket, opened by its path and written in place. `shared`: a
    /// character device (/dev/null, a terminal), which several outputs may share.
    Device { shared: bool },
    /// A descriptor this process inherited, written in place through a duplicate.
    Fd(i32),
}

/// Where an output path really leads.
#[derive(Clone, Debug)]
struct Target {
    /// The file written: symlinks followed, the folder made absolute.
    path: PathBuf,
    kind: Kind,
    /// (device, inode) of an existing file, to catch the same file under two names.
    inode: Option<(u64, u64)>,
    /// The permission bits of an existing regular file, given to its replacement.
    mode: Option<u32>,
    /// Its hard links.
    links: u64,
}

/// The descriptor a path names, if it names one of this process's: /dev/stdout, /dev/stderr,
/// /dev/fd/N, /proc/self/fd/N, /proc/thread-self/fd/N or /proc/PID/fd/N with PID this process.
fn descriptor_of(path: &Path) -> Option<i32> {
    let text = path.to_str()?;
    match text {
        "/dev/stdout" => return Some(1),
        "/dev/stderr" => return Some(2),
        "/dev/stdin" => return Some(0),
        _ => {}
    }
    let pid = std::process::id().to_string();
    let rest = ["/dev/fd/", "/proc/self/fd/", "/proc/thread-self/fd/"]
        .iter()
        .find_map(|p| text.strip_prefix(p))
        .or_else(|| text.strip_prefix("/proc/")?.strip_prefix(pid.as_str())?.strip_prefix("/fd/"))?;
    rest.parse().ok()
}

/// A descriptor as a target: it must be open, for writing.
fn descriptor_target(fd: i32) -> io::Result<Target> {
    let proc = PathBuf::from(format!("/proc/self/fd/{fd}"));
    let m = std::fs::metadata(&proc).map_err(|_| io::Error::other(format!("file descriptor {fd} is not open")))?;
    // SAFETY: F_GETFL on a descriptor only reads its flags.
    let flags = unsafe { libc::fcntl(fd, libc::F_GETFL) };
    if flags < 0 || flags & libc::O_ACCMODE == libc::O_RDONLY {
        return Err(io::Error::other(format!("file descriptor {fd} is not open for writing")));
    }
    Ok(Target { path: proc, kind: Kind::Fd(fd), inode: Some((m.dev(), m.ino())), mode: None, links: 1 })
}

/// Follows symlinks (a dangling one leads to the file it names) and makes the folder absolute.
fn resolve(path: &Path) -> io::Result<Target> {
    if path.as_os_str().as_bytes().ends_with(b"/") {
        return Err(io::Error::other("ends in '/', which names a folder: give a file's path"));
    }
    let mut p = path.to_path_buf();
    let mut followed = 0;
    loop {
        if let Some(fd) = descriptor_of(&p) {
            return descriptor_target(fd);
        }
        match std::fs::symlink_metadata(&p) {
            Ok(m) if m.file_type().is_symlink() => {
                followed += 1;
                if followed > 40 {
                    return Err(io::Error::other("too many levels of symbolic links (a loop?)"));
                }
                let to = std::fs::read_link(&p)?;
                p = if to.is_absolute() { to } else { p.parent().unwrap_or(Path::new("")).join(to) };
            }
            _ => break,
        }
    }
    let name = p.file_name().ok_or_else(|| io::Error::other("not a file name"))?.to_owned();
    let dir = match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let dir =
        std::fs::canonicalize(&dir).map_err(|e| io::Error::new(e.kind(), format!("folder {}: {e}", dir.display())))?;
    if !dir.is_dir() {
        return Err(io::Error::other(format!("{} is not a folder", dir.display())));
    }
    let path = dir.join(name);
    let target = match std::fs::metadata(&path) {
        Ok(m) if m.is_dir() => return Err(io::Error::other("is a folder")),
        Ok(m) => {
            let t = m.file_type();
            let kind = if t.is_char_device() {
                Kind::Device { shared: true }
            } else if t.is_block_device() || t.is_fifo() || t.is_socket() {
                Kind::Device { shared: false }
            } else {
                Kind::File
            };
            let mode = (kind == Kind::File).then_some(m.permissions().mode() & 0o7777);
            Target { path, kind, inode: Some((m.dev(), m.ino())), mode, links: m.nlink() }
        }
        Err(_) => Target { path, kind: Kind::File, inode: None, mode: None, links: 0 },
    };
    Ok(target)
}

/// Names of temporary files, counted within the process: short, whatever the target's name, so
/// that a target of NAME_MAX bytes still has one.
static TEMPORARY: AtomicU64 = AtomicU64::new(0);

/// A fresh temporary file's path in `target`'s folder.
fn temporary(target: &Path) -> PathBuf {
    let k = TEMPORARY.fetch_add(1, Ordering::Relaxed);
    target.with_file_name(format!(".psicert-{}-{k}.tmp", std::process::id()))
}

/// Creates the temporary file of `target` (registered for removal), with the target's mode.
fn create_temporary(target: &Target) -> io::Result<(PathBuf, File)> {
    let tmp = temporary(&target.path);
    register(&tmp);
    let made = File::options().write(true).create_new(true).open(&tmp).and_then(|f| {
        if let Some(mode) = target.mode {
            f.set_permissions(std::fs::Permissions::from_mode(mode))?;
        }
        Ok(f)
    });
    match made {
        Ok(f) => Ok((tmp, f)),
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            unregister(&tmp);
            Err(e)
        }
    }
}

/// `PSICERT_COMMIT_PAUSE_MS=ms`: a pause after each rename of a commit, so that the tests can
/// send a signal while some outputs are new and others not yet.
fn commit_pause() -> Option<std::time::Duration> {
    let ms: u64 = std::env::var("PSICERT_COMMIT_PAUSE_MS").ok()?.parse().ok()?;
    Some(std::time::Duration::from_millis(ms))
}

/// Checks that a file can be made in `dir`, by making and removing one.
fn probe(dir: &Path) -> io::Result<()> {
    let p = dir.join(format!(".psicert-probe-{}", std::process::id()));
    File::options().write(true).create_new(true).open(&p)?;
    std::fs::remove_file(&p)
}

/// A duplicate of an inherited descriptor, as a file.
fn duplicate(fd: i32) -> io::Result<File> {
    use std::os::fd::FromRawFd;
    // SAFETY: F_DUPFD_CLOEXEC returns a new descriptor (or −1), which the File then owns.
    let copy = unsafe { libc::fcntl(fd, libc::F_DUPFD_CLOEXEC, 0) };
    if copy < 0 {
        return Err(io::Error::last_os_error());
    }
    // SAFETY: `copy` is a fresh descriptor owned by nothing else.
    Ok(unsafe { File::from_raw_fd(copy) })
}

/// Opens a target written in place (a device, a FIFO, a descriptor).
fn open_in_place(target: &Target) -> io::Result<File> {
    match target.kind {
        Kind::Fd(fd) => duplicate(fd),
        _ => OpenOptions::new().write(true).open(&target.path),
    }
}

/// Refuses a regular file this command could not replace as its user would expect: one it
/// cannot write in place (a rename would replace it anyway, where the folder allows), or one
/// with other hard links (a rename would split them from the new content).
fn check_replaceable(target: &Target) -> Result<(), String> {
    if target.kind != Kind::File || target.inode.is_none() {
        return Ok(());
    }
    if target.links > 1 {
        return Err(format!(
            "has {} hard links, which replacing it would split from the new content; write to another path",
            target.links
        ));
    }
    // Open for writing, neither truncating nor creating: whether this user may write it.
    match OpenOptions::new().write(true).open(&target.path) {
        Ok(_) => Ok(()),
        Err(e) if matches!(e.kind(), io::ErrorKind::PermissionDenied | io::ErrorKind::ReadOnlyFilesystem) => {
            Err(format!("is not writable by this user ({e}); psicert does not replace what it could not write"))
        }
        Err(e) => Err(e.to_string()),
    }
}

/// A lock on a target while a command runs: `.psicert-<hash of the name>.lock` in its folder,
/// holding the process id. A lock whose process is gone is taken over.
fn lock_path(target: &Path) -> PathBuf {
    use sha2::{Digest, Sha256};
    let name = target.file_name().map(|n| n.as_bytes().to_vec()).unwrap_or_default();
    let digest = Sha256::digest(&name);
    let hex: String = digest[..8].iter().map(|b| format!("{b:02x}")).collect();
    target.with_file_name(format!(".psicert-{hex}.lock"))
}

/// Takes the lock of `target`; Err names the process that holds it.
fn lock(target: &Path) -> io::Result<PathBuf> {
    let path = lock_path(target);
    for _ in 0..2 {
        match File::options().write(true).create_new(true).open(&path) {
            Ok(mut f) => {
                register(&path);
                f.write_all(std::process::id().to_string().as_bytes())?;
                return Ok(path);
            }
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {
                let holder = std::fs::read_to_string(&path).ok().and_then(|t| t.trim().parse::<i32>().ok());
                // SAFETY: kill with signal 0 only asks whether the process exists.
                let alive = holder.is_some_and(|pid| pid > 0 && unsafe { libc::kill(pid, 0) } == 0);
                if alive {
                    return Err(io::Error::other(format!(
                        "is being written by another psicert (process {}; its lock is {})",
                        holder.unwrap_or(0),
                        path.display()
                    )));
                }
                // Stale: its process is gone.
                let _ = std::fs::remove_file(&path);
            }
            Err(e) => return Err(e),
        }
    }
    Err(io::Error::other(format!("cannot take the lock {}", path.display())))
}

fn unlock(path: &Path) {
    let _ = std::fs::remove_file(path);
    unregister(path);
}

/// Writes `bytes` to `path` atomically (through a symlink; in place for a device or a
/// descriptor): a temporary file in the target's folder with the target's mode, fsync, rename.
/// For files rewritten during a run (checkpoints), whose paths were checked when registered.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let target = resolve(path)?;
    if target.kind != Kind::File {
        return open_in_place(&target)?.write_all(bytes);
    }
    let (tmp, mut f) = create_temporary(&target)?;
    let result = (|| {
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, &target.path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    unregister(&tmp);
    result
}

/// One output of a command.
struct Output {
    flag: String,
    given: PathBuf,
    target: Target,
    /// Rewritten atomically during the run (a checkpoint): checked, not committed.
    live: bool,
    temp: Option<PathBuf>,
    file: Option<BufWriter<File>>,
}

/// An input file of a command, which no output may overwrite.
struct Input {
    flag: String,
    given: PathBuf,
    target: Target,
}

/// A handle on one output of an [`OutputSet`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct OutputId(usize);

/// The outputs of one command: added (and checked, and locked) before any work, streamed while
/// it runs, committed together at the end. Dropping the set without committing removes what it
/// wrote.
#[derive(Default)]
pub struct OutputSet {
    outputs: Vec<Output>,
    inputs: Vec<Input>,
    /// Folders this set made (for `--out-dir`), removed again if it is dropped uncommitted.
    made: Vec<PathBuf>,
    /// The locks this set holds.
    locks: Vec<PathBuf>,
    committed: bool,
}

impl OutputSet {
    pub fn new() -> Self {
        Self::default()
    }

    fn path_err(flag: &str, path: &Path, message: impl Into<String>) -> FileError {
        FileError::Path { flag: flag.into(), path: path.display().to_string(), message: message.into() }
    }

    fn io_err(flag: &str, path: &Path, source: io::Error) -> FileError {
        FileError::Io { flag: flag.into(), path: path.display().to_string(), source }
    }

    /// The earlier output (or, for an output, input) that `t` is the same file as, if any
    /// (character devices may be shared: writing /dev/null twice clobbers nothing).
    fn clash(&self, t: &Target, with_inputs: bool) -> Option<(&str, &Path)> {
        let shared = |k: Kind| matches!(k, Kind::Device { shared: true });
        let same = |o: &Target| {
            (o.path == t.path || (o.inode.is_some() && o.inode == t.inode)) && !(shared(o.kind) && shared(t.kind))
        };
        let outs = self.outputs.iter().map(|o| (o.flag.as_str(), o.given.as_path(), &o.target));
        let ins = self.inputs.iter().filter(|_| with_inputs).map(|i| (i.flag.as_str(), i.given.as_path(), &i.target));
        outs.chain(ins).find(|(_, _, o)| same(o)).map(|(f, p, _)| (f, p))
    }

    /// Resolves `path` and refuses it if it is an earlier output (or, `with_inputs`, input).
    fn resolve_distinct(&self, flag: &str, path: &Path, with_inputs: bool) -> Result<Target, FileError> {
        let target = resolve(path).map_err(|e| Self::io_err(flag, path, e))?;
        match self.clash(&target, with_inputs) {
            Some((other_flag, other)) => Err(FileError::Collision {
                flag: flag.into(),
                path: path.display().to_string(),
                other_flag: other_flag.into(),
                other_path: other.display().to_string(),
            }),
            None => Ok(target),
        }
    }

    /// Registers a file the command reads: no output may be it.
    pub fn input(&mut self, flag: &str, path: &Path) -> Result<(), FileError> {
        let target = self.resolve_distinct(flag, path, false)?;
        self.inputs.push(Input { flag: flag.into(), given: path.to_path_buf(), target });
        Ok(())
    }

    fn push(&mut self, flag: &str, path: &Path, live: bool) -> Result<OutputId, FileError> {
        let target = self.resolve_distinct(flag, path, true)?;
        match target.kind {
            Kind::Fd(_) => {}
            Kind::Device { .. } => {
                let is_fifo = std::fs::metadata(&target.path).is_ok_and(|m| m.file_type().is_fifo());
                if !is_fifo {
                    // A FIFO would block until read; a device must open for writing now.
                    open_in_place(&target).map_err(|e| Self::io_err(flag, path, e))?;
                }
            }
            Kind::File => {
                let dir = target.path.parent().expect("resolved paths have a folder");
                probe(dir).map_err(|e| {
                    Self::path_err(flag, path, format!("cannot write in folder {}: {e}", dir.display()))
                })?;
                check_replaceable(&target).map_err(|m| Self::path_err(flag, path, m))?;
                let held = lock(&target.path).map_err(|e| Self::io_err(flag, path, e))?;
                self.locks.push(held);
            }
        }
        self.outputs.push(Output {
            flag: flag.into(),
            given: path.to_path_buf(),
            target,
            live,
            temp: None,
            file: None,
        });
        Ok(OutputId(self.outputs.len() - 1))
    }

    /// Registers an output written at the end of the command (checked now).
    pub fn add(&mut self, flag: &str, path: &Path) -> Result<OutputId, FileError> {
        self.push(flag, path, false)
    }

    /// Registers a file the command rewrites with [`write_atomic`] as it runs (a checkpoint):
    /// checked now against the other outputs and the inputs, never committed.
    pub fn add_live(&mut self, flag: &str, path: &Path) -> Result<(), FileError> {
        self.push(flag, path, true).map(|_| ())
    }

    /// Makes the folder `dir` for outputs (`--out-dir`) if it is missing; it is removed again if
    /// the command fails before committing, or is stopped by a signal.
    pub fn folder(&mut self, flag: &str, dir: &Path) -> Result<(), FileError> {
        if dir.is_dir() {
            return Ok(());
        }
        if let Ok(m) = std::fs::symlink_metadata(dir) {
            let what = if m.file_type().is_symlink() {
                let to = std::fs::read_link(dir).map(|t| t.display().to_string()).unwrap_or_default();
                format!("is a symbolic link to {to}, which is not a folder (missing?)")
            } else {
                "exists and is not a folder".to_string()
            };
            return Err(Self::path_err(flag, dir, what));
        }
        let mut missing = Vec::new();
        let mut d = dir;
        while !d.as_os_str().is_empty() && !d.exists() {
            missing.push(d.to_path_buf());
            d = d.parent().unwrap_or(Path::new(""));
        }
        std::fs::create_dir_all(dir).map_err(|e| Self::io_err(flag, dir, e))?;
        // Outermost first, so that a signal removes them innermost first.
        missing.reverse();
        leftovers().folders.extend(missing.iter().cloned());
        self.made.extend(missing);
        Ok(())
    }

    /// The writer of an output: its temporary file (created on first use) or, written in
    /// place, the target itself.
    pub fn writer(&mut self, id: OutputId) -> Result<&mut BufWriter<File>, FileError> {
        let o = &mut self.outputs[id.0];
        if o.file.is_none() {
            let file = if o.target.kind == Kind::File {
                create_temporary(&o.target).map(|(tmp, f)| {
                    o.temp = Some(tmp);
                    f
                })
            } else {
                open_in_place(&o.target)
            };
            let file = file.map_err(|e| Self::io_err(&o.flag, &o.given, e))?;
            o.file = Some(BufWriter::with_capacity(1 << 16, file));
        }
        Ok(o.file.as_mut().expect("just opened"))
    }

    /// Writes `bytes` to an output (appending to what was streamed into it).
    pub fn write(&mut self, id: OutputId, bytes: &[u8]) -> Result<(), FileError> {
        let w = self.writer(id)?;
        w.write_all(bytes).map_err(|e| {
            let o = &self.outputs[id.0];
            Self::io_err(&o.flag, &o.given, e)
        })
    }

    /// Finishes the command: flushes and syncs every output, writes `stdout`, then renames every
    /// temporary file onto its target, with signals held off until the last rename. A closed
    /// stdout (`| head`) is not an error; any other failure removes the temporary files and
    /// leaves the targets as they were.
    pub fn commit(mut self, stdout: &[u8]) -> Result<(), FileError> {
        for k in 0..self.outputs.len() {
            if self.outputs[k].live {
                continue;
            }
            // An output that received nothing is still written (empty).
            if self.outputs[k].file.is_none() && self.outputs[k].target.kind == Kind::File {
                self.writer(OutputId(k))?;
            }
            let o = &mut self.outputs[k];
            if let Some(mut w) = o.file.take() {
                let synced = w.flush().and_then(|_| w.get_ref().sync_all().or(Ok(())));
                synced.map_err(|e| Self::io_err(&o.flag, &o.given, e))?;
            }
        }
        let mut out = io::stdout().lock();
        match out.write_all(stdout).and_then(|_| out.flush()) {
            Err(e) if e.kind() != io::ErrorKind::BrokenPipe => return Err(FileError::Stdout(e)),
            _ => {}
        }
        {
            let pause = commit_pause();
            let mut left = leftovers();
            for k in 0..self.outputs.len() {
                let Some(tmp) = self.outputs[k].temp.take() else { continue };
                let renamed = std::fs::rename(&tmp, &self.outputs[k].target.path);
                left.files.retain(|p| p != &tmp);
                if let Some(d) = pause {
                    std::thread::sleep(d);
                }
                if let Err(e) = renamed {
                    let _ = std::fs::remove_file(&tmp);
                    let o = &self.outputs[k];
                    return Err(Self::io_err(&o.flag, &o.given, e));
                }
            }
            // What was made now holds outputs: a later signal leaves it.
            left.folders.retain(|d| !self.made.contains(d));
            self.committed = true;
        }
        let mut dirs: Vec<&Path> = self.outputs.iter().filter_map(|o| o.target.path.parent()).collect();
        dirs.dedup();
        for d in dirs {
            // Make the renames durable (best effort: not every filesystem syncs a folder).
            let _ = File::open(d).and_then(|f| f.sync_all());
        }
        Ok(())
    }
}

impl Drop for OutputSet {
    fn drop(&mut self) {
        for o in &mut self.outputs {
            o.file = None;
            if let Some(tmp) = o.temp.take() {
                let _ = std::fs::remove_file(&tmp);
                unregister(&tmp);
            }
        }
        for l in &self.locks {
            unlock(l);
        }
        if !self.committed {
            let mut left = leftovers();
            for d in self.made.iter().rev() {
                let _ = std::fs::remove_dir(d);
                left.folders.retain(|x| x != d);
            }
        }
    }
}
