//! The one way the `ceusp` tool writes and reads its files.
//!
//! - [`write_atomic`] / [`write_atomic_with`]: a temp file beside the target, flushed and
//!   `fsync`ed, then renamed over it. A failed write (disk full, the file-size limit, an
//!   encoder error) removes the temp file and leaves the old target as it was.
//! - [`replace_dir`]: a whole output directory (a sim dataset, a flight) is built in a
//!   staging directory beside it and swapped in only when complete; a non-empty target is
//!   refused unless the caller forces it, and then replaced whole, never mixed.
//! - [`refuse_output_over_inputs`] / [`check_output`]: an output path that is one of the
//!   run's inputs (by canonical path, or the same inode), or whose directory is missing or
//!   not writable, is refused before any work.
//! - [`read_table`] / [`check_model`]: regular files only (a FIFO, a device or a directory
//!   is refused without opening it), and reads bounded by a size cap and, for tables, by
//!   the size the header declares.

use std::fmt;
use std::fs::{self, File};
use std::io::{self, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use ceusp_edge::table::format;

/// The largest table file [`read_table`] reads (1 GiB; the flash tables are megabytes).
pub const MAX_TABLE_BYTES: u64 = 1 << 30;
/// The largest model file [`check_model`] lets through to the ONNX loader (1 GiB).
pub const MAX_MODEL_BYTES: u64 = 1 << 30;

/// A file the tool could not read, write or accept, with its path.
#[derive(Debug)]
pub enum FileError {
    /// An I/O error on `path` while doing `op` ("writing", "reading", …).
    Io {
        /// What was being done.
        op: &'static str,
        /// The file.
        path: PathBuf,
        /// The error.
        source: io::Error,
    },
    /// Not a regular file (a FIFO, a device, a directory, a socket).
    NotRegular {
        /// What the file is for ("table", "model").
        role: &'static str,
        /// The path.
        path: PathBuf,
        /// What it is instead.
        kind: &'static str,
    },
    /// Larger than the cap for its role.
    TooLarge {
        /// What the file is for.
        role: &'static str,
        /// The path.
        path: PathBuf,
        /// Its size, bytes.
        size: u64,
        /// The cap, bytes.
        cap: u64,
    },
    /// The output path is one of the inputs.
    OutputIsInput {
        /// The output flag's value.
        out: PathBuf,
        /// The input it would overwrite.
        input: PathBuf,
    },
    /// The output directory exists and is not empty (a dataset is replaced only with
    /// `--force`, and then whole).
    DirNotEmpty {
        /// The directory.
        path: PathBuf,
        /// Whether the command has a `--force` that would replace it.
        forceable: bool,
    },
    /// The table file is not a valid table (header, length, CRC, …).
    Table {
        /// The path.
        path: PathBuf,
        /// The parser's verdict.
        source: ceusp_edge::table::TableError,
    },
}

impl fmt::Display for FileError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FileError::Io { op, path, source } => write!(f, "{op} {}: {source}", path.display()),
            FileError::NotRegular { role, path, kind } => write!(
                f,
                "{}: the {role} must be a regular file, this is {kind}",
                path.display()
            ),
            FileError::TooLarge {
                role,
                path,
                size,
                cap,
            } => write!(
                f,
                "{}: {size} bytes, larger than any {role} this tool reads ({cap} bytes)",
                path.display()
            ),
            FileError::OutputIsInput { out, input } => write!(
                f,
                "refusing to write {}: it is the input {} (same file)",
                out.display(),
                input.display()
            ),
            FileError::Table { path, source } => write!(f, "{}: {source}", path.display()),
            FileError::DirNotEmpty { path, forceable } => write!(
                f,
                "{}: the output directory is not empty; nothing written{}",
                path.display(),
                if *forceable {
                    " (pass --force to replace it whole)"
                } else {
                    ""
                }
            ),
        }
    }
}

impl std::error::Error for FileError {}

impl FileError {
    /// The class of the error (as `ceusp_edge::Error::kind`).
    pub fn kind(&self) -> ceusp_edge::ErrorKind {
        use ceusp_edge::ErrorKind;
        match self {
            FileError::Io { .. } => ErrorKind::Other,
            FileError::TooLarge { .. } => ErrorKind::Capacity,
            FileError::Table { source, .. } => ceusp_edge::Error::kind(source),
            FileError::NotRegular { .. }
            | FileError::OutputIsInput { .. }
            | FileError::DirNotEmpty { .. } => ErrorKind::InvalidInput,
        }
    }
}

static SEQ: AtomicU64 = AtomicU64::new(0);

/// `.NAME.WHAT-PID-SEQ` beside `path`: a hidden name no other run picks.
fn sibling(path: &Path, what: &str) -> Result<PathBuf, FileError> {
    let name = path.file_name().ok_or_else(|| FileError::Io {
        op: "writing",
        path: path.to_path_buf(),
        source: io::Error::new(io::ErrorKind::InvalidInput, "not a file name"),
    })?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(
        ".{what}-{}-{}",
        std::process::id(),
        SEQ.fetch_add(1, Ordering::Relaxed)
    ));
    Ok(parent_of(path).join(tmp_name))
}

fn parent_of(path: &Path) -> &Path {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

/// `fs::create_dir_all` whose error names the directory.
pub fn create_dir_all(dir: &Path) -> Result<(), FileError> {
    fs::create_dir_all(dir).map_err(io_err("creating", dir))
}

/// Checks, before any work, that `out` can be written: its directory exists, is a
/// directory and takes a new file (probed with a temp file, removed at once), and `out`
/// itself is not a directory. The error names the path.
pub fn check_output(out: &Path) -> Result<(), FileError> {
    if out.is_dir() {
        return Err(FileError::NotRegular {
            role: "output",
            path: out.to_path_buf(),
            kind: "a directory",
        });
    }
    let dir = parent_of(out);
    let probe = sibling(out, "probe")?;
    let dir_err = |source| FileError::Io {
        op: "writing into",
        path: dir.to_path_buf(),
        source,
    };
    fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&probe)
        .map_err(dir_err)?;
    let _ = fs::remove_file(&probe);
    Ok(())
}

/// Builds a whole output directory atomically: `fill` writes into a fresh staging
/// directory beside `out`; every file in it is `fsync`ed, and only then is it renamed to
/// `out`. If `fill` fails, the staging directory is removed and `out` is untouched.
///
/// An existing non-empty `out` is refused ([`FileError::DirNotEmpty`]) unless
/// `force == Some(true)` (`None`: the command has no `--force`); when forced, the old
/// directory is moved aside, the new one renamed in, and the old one deleted, so the
/// result never mixes old and new files. Refused before `fill` runs.
pub fn replace_dir<T, E>(
    out: &Path,
    force: Option<bool>,
    fill: impl FnOnce(&Path) -> Result<T, E>,
) -> Result<T, Box<dyn std::error::Error>>
where
    E: Into<Box<dyn std::error::Error>>,
{
    let existing = match fs::symlink_metadata(out) {
        Ok(md) if md.is_dir() => {
            let empty = fs::read_dir(out)
                .map_err(io_err("reading", out))?
                .next()
                .is_none();
            if !empty && force != Some(true) {
                return Err(FileError::DirNotEmpty {
                    path: out.to_path_buf(),
                    forceable: force.is_some(),
                }
                .into());
            }
            true
        }
        Ok(md) => {
            return Err(FileError::NotRegular {
                role: "output directory",
                path: out.to_path_buf(),
                kind: if md.is_file() {
                    "a file"
                } else {
                    kind_of(md.file_type())
                },
            }
            .into())
        }
        Err(e) if e.kind() == io::ErrorKind::NotFound => false,
        Err(e) => return Err(io_err("reading", out)(e).into()),
    };
    // The parent may not exist yet (`--out new/dir`): created, as the writers used to.
    create_dir_all(parent_of(out))?;
    let staging = sibling(out, "staging")?;
    fs::create_dir(&staging).map_err(io_err("writing", &staging))?;
    let value = match fill(&staging) {
        Ok(v) => v,
        Err(e) => {
            let _ = fs::remove_dir_all(&staging);
            return Err(e.into());
        }
    };
    if let Err(e) = sync_tree(&staging) {
        let _ = fs::remove_dir_all(&staging);
        return Err(io_err("writing", out)(e).into());
    }
    let old = if existing {
        let old = sibling(out, "old")?;
        fs::rename(out, &old).map_err(io_err("replacing", out))?;
        Some(old)
    } else {
        None
    };
    if let Err(e) = fs::rename(&staging, out) {
        // Put the old dataset back; the new one is dropped.
        if let Some(old) = &old {
            let _ = fs::rename(old, out);
        }
        let _ = fs::remove_dir_all(&staging);
        return Err(io_err("replacing", out)(e).into());
    }
    if let Ok(d) = File::open(parent_of(out)) {
        let _ = d.sync_all();
    }
    if let Some(old) = old {
        fs::remove_dir_all(&old).map_err(io_err("removing the old copy", &old))?;
    }
    Ok(value)
}

/// `fsync`s every file and directory under `dir`, so a rename of `dir` publishes only
/// durable contents.
fn sync_tree(dir: &Path) -> io::Result<()> {
    for entry in fs::read_dir(dir)? {
        let entry = entry?;
        let ft = entry.file_type()?;
        if ft.is_dir() {
            sync_tree(&entry.path())?;
        } else if ft.is_file() {
            File::open(entry.path())?.sync_all()?;
        }
    }
    File::open(dir)?.sync_all()
}

fn io_err<'a>(op: &'static str, path: &'a Path) -> impl FnOnce(io::Error) -> FileError + 'a {
    move |source| FileError::Io {
        op,
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `bytes` to `path` atomically (see [`write_atomic_with`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), FileError> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// Writes `path` atomically: `fill` writes into a temp file in the same directory, which
/// is flushed, `fsync`ed and renamed over `path` (then the directory is synced, best
/// effort). If `fill`, the flush, the sync or the rename fails, the temp file is removed
/// and `path` is untouched: the old file, if any, stays whole.
pub fn write_atomic_with<F>(path: &Path, fill: F) -> Result<(), FileError>
where
    F: FnOnce(&mut BufWriter<File>) -> io::Result<()>,
{
    let dir = parent_of(path);
    let tmp = sibling(path, "tmp")?;
    let file = fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&tmp)
        .map_err(io_err("writing", path))?;
    let result = (|| {
        let mut w = BufWriter::new(file);
        fill(&mut w)?;
        let file = w.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        drop(file);
        fs::rename(&tmp, path)
    })();
    if let Err(source) = result {
        let _ = fs::remove_file(&tmp);
        return Err(FileError::Io {
            op: "writing",
            path: path.to_path_buf(),
            source,
        });
    }
    // The rename is durable once the directory is; not every platform can sync one.
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// The path with its existing part canonicalised (`out` itself need not exist yet).
fn canonical_out(out: &Path) -> Option<PathBuf> {
    if let Ok(c) = fs::canonicalize(out) {
        return Some(c);
    }
    let name = out.file_name()?;
    let dir = match out.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    Some(fs::canonicalize(dir).ok()?.join(name))
}

#[cfg(unix)]
fn same_inode(a: &Path, b: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (fs::metadata(a), fs::metadata(b)) {
        (Ok(x), Ok(y)) => x.dev() == y.dev() && x.ino() == y.ino(),
        _ => false,
    }
}

#[cfg(not(unix))]
fn same_inode(_: &Path, _: &Path) -> bool {
    false
}

/// Refuses an output path that is one of `inputs`: the same canonical path, or (unix)
/// the same file through a hard link. Call it before any work.
pub fn refuse_output_over_inputs<'a, I>(out: &Path, inputs: I) -> Result<(), FileError>
where
    I: IntoIterator<Item = &'a Path>,
{
    let Some(out_c) = canonical_out(out) else {
        return Ok(());
    };
    for input in inputs {
        let hit = fs::canonicalize(input).is_ok_and(|c| c == out_c) || same_inode(out, input);
        if hit {
            return Err(FileError::OutputIsInput {
                out: out.to_path_buf(),
                input: input.to_path_buf(),
            });
        }
    }
    Ok(())
}

fn kind_of(ft: fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if ft.is_fifo() {
            return "a FIFO";
        }
        if ft.is_char_device() {
            return "a character device";
        }
        if ft.is_block_device() {
            return "a block device";
        }
        if ft.is_socket() {
            return "a socket";
        }
    }
    if ft.is_dir() {
        "a directory"
    } else {
        "not a regular file"
    }
}

/// Checks, from metadata alone (nothing is opened, so a FIFO cannot block), that `path`
/// is a regular file of at most `cap` bytes; returns its size.
pub fn check_regular(role: &'static str, path: &Path, cap: u64) -> Result<u64, FileError> {
    let md = fs::metadata(path).map_err(io_err("reading", path))?;
    if !md.is_file() {
        return Err(FileError::NotRegular {
            role,
            path: path.to_path_buf(),
            kind: kind_of(md.file_type()),
        });
    }
    if md.len() > cap {
        return Err(FileError::TooLarge {
            role,
            path: path.to_path_buf(),
            size: md.len(),
            cap,
        });
    }
    Ok(md.len())
}

/// Checks a model file before the ONNX loader opens it: a regular file of at most
/// [`MAX_MODEL_BYTES`].
pub fn check_model(path: &Path) -> Result<u64, FileError> {
    check_regular("model", path, MAX_MODEL_BYTES)
}

/// Reads a table file with bounded memory: a regular file of at most
/// [`MAX_TABLE_BYTES`], whose size equals the size its header declares (checked after
/// reading the 96-byte header, before reading or allocating the rest). The caller still
/// parses the bytes (CRC, entries) with `TableView::parse`.
pub fn read_table(path: &Path) -> Result<Vec<u8>, FileError> {
    let size = check_regular("table", path, MAX_TABLE_BYTES)?;
    let mut file = File::open(path).map_err(io_err("reading", path))?;
    // Re-checked on the handle: the path may have been swapped since the metadata call.
    let md = file.metadata().map_err(io_err("reading", path))?;
    if !md.is_file() || md.len() != size {
        return Err(FileError::Io {
            op: "reading",
            path: path.to_path_buf(),
            source: io::Error::other("the file changed while it was opened"),
        });
    }
    let size = size as usize;
    let table_err = |source| FileError::Table {
        path: path.to_path_buf(),
        source,
    };
    let mut head = vec![0u8; size.min(format::HEADER_LEN)];
    file.read_exact(&mut head)
        .map_err(io_err("reading", path))?;
    if head.len() == format::HEADER_LEN {
        let declared = format::declared_image_len(&head).map_err(table_err)?;
        if declared != size {
            return Err(table_err(if size < declared {
                ceusp_edge::table::TableError::Truncated {
                    needed: declared,
                    found: size,
                }
            } else {
                ceusp_edge::table::TableError::TrailingBytes {
                    expected: declared,
                    found: size,
                }
            }));
        }
    }
    let mut bytes = head;
    bytes.resize(size, 0);
    file.read_exact(&mut bytes[format::HEADER_LEN.min(size)..])
        .map_err(io_err("reading", path))?;
    let mut probe = [0u8; 1];
    if file.read(&mut probe).map_err(io_err("reading", path))? != 0 {
        return Err(FileError::Io {
            op: "reading",
            path: path.to_path_buf(),
            source: io::Error::other("the file grew while it was read"),
        });
    }
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("ceusp-fsio-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        d
    }

    fn leftovers(dir: &Path) -> Vec<String> {
        fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains(".tmp-"))
            .collect()
    }

    #[test]
    fn atomic_write_replaces_and_a_failed_one_keeps_the_old_file() {
        let d = scratch("atomic");
        let p = d.join("t.bin");
        write_atomic(&p, b"old contents").unwrap();
        write_atomic(&p, b"new").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"new");
        let err = write_atomic_with(&p, |w| {
            w.write_all(&[7u8; 100_000])?;
            Err(io::Error::other("disk full (simulated)"))
        })
        .unwrap_err();
        assert!(err.to_string().contains("t.bin"), "{err}");
        assert_eq!(fs::read(&p).unwrap(), b"new");
        assert!(leftovers(&d).is_empty(), "{:?}", leftovers(&d));
        let missing = d.join("no/such/dir/t.bin");
        let err = write_atomic(&missing, b"x").unwrap_err();
        assert!(err.to_string().contains("no/such/dir"), "{err}");
        let _ = fs::remove_dir_all(&d);
    }

    #[test]
    fn output_equal_to_an_input_is_refused() {
        let d = scratch("same");
        let a = d.join("model.onnx");
        fs::write(&a, b"m").unwrap();
        let via_dots = d.join(".").join("model.onnx");
        let err = refuse_output_over_inputs(&via_dots, [a.as_path()]).unwrap_err();
        assert!(matches!(err, FileError::OutputIsInput { .. }), "{err}");
        #[cfg(unix)]
        {
            let link = d.join("hard.onnx");
            fs::hard_link(&a, &link).unwrap();
            assert!(refuse_output_over_inputs(&link, [a.as_path()]).is_err());
        }
        assert!(refuse_output_over_inputs(&d.join("table.bin"), [a.as_path()]).is_ok());
        let _ = fs::remove_dir_all(&d);
    }

    #[test]
    fn table_reads_are_bounded_by_the_declared_size() {
        use ceusp_edge::geo::GeoPoint;
        use ceusp_edge::table::{TableBuilder, TableMeta, TableView};
        let d = scratch("table");
        let here = GeoPoint::from_degrees(30.0, 120.0).unwrap();
        let mut b = TableBuilder::new(TableMeta::new(here), 8);
        b.push(1, here, &[0.5; 8]).unwrap();
        let image = b.build().unwrap();
        assert_eq!(format::declared_image_len(&image), Ok(image.len()));
        let p = d.join("t.bin");
        fs::write(&p, &image).unwrap();
        assert_eq!(read_table(&p).unwrap(), image);
        TableView::parse(&read_table(&p).unwrap()).unwrap();
        let mut long = image.clone();
        long.extend_from_slice(&[0; 4]);
        fs::write(&p, &long).unwrap();
        let e = read_table(&p).unwrap_err().to_string();
        assert!(e.contains("header accounts for"), "{e}");
        fs::write(&p, &image[..image.len() - 1]).unwrap();
        let e = read_table(&p).unwrap_err().to_string();
        assert!(e.contains("truncated"), "{e}");
        // Shorter than a header: read whole (it is tiny), and the parser says why.
        fs::write(&p, b"CEUSP").unwrap();
        assert!(TableView::parse(&read_table(&p).unwrap()).is_err());
        let e = read_table(&d).unwrap_err().to_string();
        assert!(e.contains("directory"), "{e}");
        let _ = fs::remove_dir_all(&d);
    }

    #[test]
    fn replace_dir_is_all_or_nothing() {
        let d = scratch("replace");
        let out = d.join("ds");
        let fill = |files: &'static [&'static str]| {
            move |dir: &Path| -> io::Result<usize> {
                for f in files {
                    fs::create_dir_all(dir.join(f).parent().unwrap())?;
                    fs::write(dir.join(f), f.as_bytes())?;
                }
                Ok(files.len())
            }
        };
        assert_eq!(
            replace_dir(&out, Some(false), fill(&["a/1", "b/2"])).unwrap(),
            2
        );
        // Missing parents are created.
        let deep = d.join("x/y/ds");
        replace_dir(&deep, None, fill(&["a/1"])).unwrap();
        assert!(deep.join("a/1").is_file());
        fs::remove_dir_all(d.join("x")).unwrap();
        // Non-empty: refused without force, before the fill runs.
        let e =
            replace_dir(&out, Some(false), |_| -> io::Result<()> { panic!("ran") }).unwrap_err();
        assert!(e.to_string().contains("--force"), "{e}");
        // A failing fill leaves the old dataset whole and no staging directory behind.
        let e = replace_dir(&out, Some(true), |dir| -> io::Result<()> {
            fs::write(dir.join("half"), b"x")?;
            Err(io::Error::other("disk full (simulated)"))
        })
        .unwrap_err();
        assert!(e.to_string().contains("simulated"), "{e}");
        assert_eq!(fs::read(out.join("b/2")).unwrap(), b"b/2");
        // Forced: replaced whole, the stale folder gone.
        replace_dir(&out, Some(true), fill(&["a/1"])).unwrap();
        assert!(out.join("a/1").is_file() && !out.join("b").exists());
        let hidden: Vec<_> = fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with('.'))
            .collect();
        assert!(hidden.is_empty(), "{hidden:?}");
        // A file where the directory should be is refused.
        let f = d.join("file");
        fs::write(&f, b"keep").unwrap();
        assert!(replace_dir(&f, Some(true), fill(&["x"])).is_err());
        assert_eq!(fs::read(&f).unwrap(), b"keep");
        let _ = fs::remove_dir_all(&d);
    }

    #[test]
    fn output_checks_name_the_path() {
        let d = scratch("check");
        check_output(&d.join("t.bin")).unwrap();
        let e = check_output(&d.join("missing/t.bin"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing"), "{e}");
        let e = check_output(&d).unwrap_err().to_string();
        assert!(e.contains("directory"), "{e}");
        assert!(
            fs::read_dir(&d).unwrap().next().is_none(),
            "probe left behind"
        );
        let _ = fs::remove_dir_all(&d);
    }
}
