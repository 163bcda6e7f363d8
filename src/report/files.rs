//! Output files: every path checked before any work, and a command's outputs appearing together
//! or not at all.
//!
//! Each output is written to a temporary file in its target's folder while the command runs
//! (streamed, so a 10⁹-row CSV costs no memory), and renamed onto its target only when every
//! output and stdout have been written; on any error, and on SIGINT or SIGTERM, the temporary
//! files are removed. A symlink is written through (the temporary file and the rename in its
//! target's folder); a device or FIFO is written in place, as the data is made.

use std::fs::{File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::os::unix::fs::{FileTypeExt, MetadataExt};
use std::path::{Path, PathBuf};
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

/// Temporary files alive now, removed by the signal handler.
static TEMPORARIES: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

fn register(path: &Path) {
    TEMPORARIES.lock().unwrap_or_else(|e| e.into_inner()).push(path.to_path_buf());
}

fn unregister(path: &Path) {
    TEMPORARIES.lock().unwrap_or_else(|e| e.into_inner()).retain(|p| p != path);
}

/// Installs the SIGINT/SIGTERM handler that removes the temporary files and exits with 130, so an
/// interrupted command leaves nothing behind. Call once, from `main`.
pub fn remove_temporaries_on_signal() {
    let _ = ctrlc::set_handler(|| {
        for p in TEMPORARIES.lock().unwrap_or_else(|e| e.into_inner()).drain(..) {
            let _ = std::fs::remove_file(p);
        }
        std::process::exit(130);
    });
}

/// Where an output path really leads.
#[derive(Clone, Debug)]
struct Target {
    /// The file written: symlinks followed, the folder made absolute.
    path: PathBuf,
    /// A device, FIFO or socket: written in place.
    special: bool,
    /// (device, inode) of an existing file, to catch the same file under two names.
    inode: Option<(u64, u64)>,
}

/// Follows symlinks (a dangling one leads to the file it names) and makes the folder absolute.
fn resolve(path: &Path) -> io::Result<Target> {
    let mut p = path.to_path_buf();
    for _ in 0..40 {
        match std::fs::symlink_metadata(&p) {
            Ok(m) if m.file_type().is_symlink() => {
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
    let (special, inode) = match std::fs::metadata(&path) {
        Ok(m) if m.is_dir() => return Err(io::Error::other("is a folder")),
        Ok(m) => {
            let t = m.file_type();
            (t.is_char_device() || t.is_block_device() || t.is_fifo() || t.is_socket(), Some((m.dev(), m.ino())))
        }
        Err(_) => (false, None),
    };
    Ok(Target { path, special, inode })
}

/// The temporary file beside `target`.
fn temporary(target: &Path) -> PathBuf {
    let name = target.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    target.with_file_name(format!(".{name}.psicert-{}.tmp", std::process::id()))
}

/// Checks that a file can be made in `dir`, by making and removing one.
fn probe(dir: &Path) -> io::Result<()> {
    let p = dir.join(format!(".psicert-probe-{}", std::process::id()));
    File::options().write(true).create_new(true).open(&p)?;
    std::fs::remove_file(&p)
}

/// Writes `bytes` to `path` atomically (through a symlink; in place for a device): a temporary
/// file in the target's folder, fsync, rename. For files rewritten during a run (checkpoints).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let target = resolve(path)?;
    if target.special {
        return OpenOptions::new().write(true).open(&target.path)?.write_all(bytes);
    }
    let tmp = temporary(&target.path);
    register(&tmp);
    let result = (|| {
        let mut f = File::create(&tmp)?;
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

/// The outputs of one command: added (and checked) before any work, streamed while it runs,
/// committed together at the end. Dropping the set without committing removes what it wrote.
#[derive(Default)]
pub struct OutputSet {
    outputs: Vec<Output>,
    inputs: Vec<Input>,
    /// Folders this set made (for `--out-dir`), removed again if it is dropped uncommitted.
    made: Vec<PathBuf>,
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
    /// (several character devices may be one: writing /dev/null twice clobbers nothing).
    fn clash(&self, t: &Target, with_inputs: bool) -> Option<(&str, &Path)> {
        let same = |o: &Target| {
            (o.path == t.path || (o.inode.is_some() && o.inode == t.inode))
                && !(o.special && t.special && o.inode.is_some())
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
        let dir = target.path.parent().expect("resolved paths have a folder");
        if target.special {
            let is_fifo = std::fs::metadata(&target.path).is_ok_and(|m| m.file_type().is_fifo());
            if !is_fifo {
                // A FIFO would block until read; a device must open for writing now.
                OpenOptions::new().write(true).open(&target.path).map_err(|e| Self::io_err(flag, path, e))?;
            }
        } else {
            probe(dir)
                .map_err(|e| Self::path_err(flag, path, format!("cannot write in folder {}: {e}", dir.display())))?;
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
    /// the command fails before committing.
    pub fn folder(&mut self, flag: &str, dir: &Path) -> Result<(), FileError> {
        if dir.is_dir() {
            return Ok(());
        }
        let mut missing = Vec::new();
        let mut d = dir;
        while !d.as_os_str().is_empty() && !d.exists() {
            missing.push(d.to_path_buf());
            d = d.parent().unwrap_or(Path::new(""));
        }
        std::fs::create_dir_all(dir).map_err(|e| Self::io_err(flag, dir, e))?;
        self.made.extend(missing);
        Ok(())
    }

    /// The writer of an output: its temporary file (created on first use) or, for a device or
    /// FIFO, the target itself.
    pub fn writer(&mut self, id: OutputId) -> Result<&mut BufWriter<File>, FileError> {
        let o = &mut self.outputs[id.0];
        if o.file.is_none() {
            let (path, file) = if o.target.special {
                let f = OpenOptions::new().write(true).open(&o.target.path);
                (None, f)
            } else {
                let tmp = temporary(&o.target.path);
                register(&tmp);
                (Some(tmp.clone()), File::create(&tmp))
            };
            o.temp = path;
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
    /// temporary file onto its target. A closed stdout (`| head`) is not an error; any other
    /// failure removes the temporary files and leaves the targets as they were.
    pub fn commit(mut self, stdout: &[u8]) -> Result<(), FileError> {
        for o in self.outputs.iter_mut().filter(|o| !o.live) {
            if o.file.is_none() && !o.target.special {
                // An output that received nothing is still written (empty).
                let tmp = temporary(&o.target.path);
                register(&tmp);
                o.temp = Some(tmp.clone());
                o.file = Some(BufWriter::new(File::create(&tmp).map_err(|e| Self::io_err(&o.flag, &o.given, e))?));
            }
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
        for o in &mut self.outputs {
            if let Some(tmp) = o.temp.take() {
                let renamed = std::fs::rename(&tmp, &o.target.path);
                unregister(&tmp);
                if let Err(e) = renamed {
                    let _ = std::fs::remove_file(&tmp);
                    return Err(Self::io_err(&o.flag, &o.given, e));
                }
            }
        }
        let mut dirs: Vec<&Path> = self.outputs.iter().filter_map(|o| o.target.path.parent()).collect();
        dirs.dedup();
        for d in dirs {
            // Make the renames durable (best effort: not every filesystem syncs a folder).
            let _ = File::open(d).and_then(|f| f.sync_all());
        }
        self.committed = true;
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
        if !self.committed {
            for d in &self.made {
                let _ = std::fs::remove_dir(d);
            }
        }
    }
}
