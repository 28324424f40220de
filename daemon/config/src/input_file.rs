//! Edge: reading the files a configuration names — test configurations, schedules, a previous
//! rated-power result — bounded, and for `ptbd serve`'s `load` confined to the directories its
//! configuration allows ([`Confinement`]).
//!
//! [`read_regular`] opens without blocking (`O_NONBLOCK`: a FIFO with no writer does not hang
//! the reader), then looks at what it opened: only a regular file of at most the caller's bound
//! is read, so a device (`/dev/zero`), a FIFO or a 100 MB file is refused before a byte of it
//! is. No error quotes the file's content.

use std::fs::{File, OpenOptions};
use std::io::Read;
use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
use std::path::{Path, PathBuf};

/// Why [`read_regular`] refused or failed to read a file; each names the path and the rule.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// Opening, inspecting or reading the file failed.
    #[error("cannot read {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        #[source]
        source: std::io::Error,
    },
    /// The path is a directory, FIFO, device or socket.
    #[error("{} is {kind}: only a regular file is read", path.display())]
    NotRegular {
        /// The file.
        path: PathBuf,
        /// What it is (`a FIFO`, `a directory`, …).
        kind: &'static str,
    },
    /// The file is larger than the bound (or grew past it while read).
    #[error("{} has {len} bytes: at most {max_bytes} bytes are read", path.display())]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// Its length, bytes (at least what was read).
        len: u64,
        /// The bound.
        max_bytes: u64,
    },
    /// The file is not UTF-8 text.
    #[error("{} is not UTF-8 text (invalid byte at offset {offset})", path.display())]
    NotUtf8 {
        /// The file.
        path: PathBuf,
        /// Offset of the first invalid byte.
        offset: usize,
    },
}

/// Why a path or a directory of a [`Confinement`] was refused; each names the field.
#[derive(Debug, thiserror::Error)]
pub enum ConfineError {
    /// A configured directory does not resolve to a directory.
    #[error("{field} = {:?} is not a directory", dir.display())]
    NotADirectory {
        /// The field naming it.
        field: &'static str,
        /// The directory as configured.
        dir: PathBuf,
    },
    /// The path does not resolve (it does not exist, a component is no directory, …).
    #[error("{field} = {:?}: {source}", path.display())]
    Unresolved {
        /// The field of the request.
        field: String,
        /// The path as given.
        path: PathBuf,
        /// Why it does not resolve.
        #[source]
        source: std::io::Error,
    },
    /// The path resolves outside every directory of the confinement.
    #[error(
        "{field} = {:?} resolves to {}: outside the directories a test may name, {allowed}",
        path.display(),
        resolved.display()
    )]
    Outside {
        /// The field of the request.
        field: String,
        /// The path as given.
        path: PathBuf,
        /// Where it resolves.
        resolved: PathBuf,
        /// The directories allowed, as `field (directory)`, or `none configured`.
        allowed: String,
    },
}

/// What a file is, for a refusal.
fn kind(t: std::fs::FileType) -> &'static str {
    if t.is_dir() {
        "a directory"
    } else if t.is_fifo() {
        "a FIFO"
    } else if t.is_char_device() {
        "a character device"
    } else if t.is_block_device() {
        "a block device"
    } else if t.is_socket() {
        "a socket"
    } else {
        "not a regular file"
    }
}

/// Reads the regular file `path` as UTF-8 text of at most `max_bytes`; anything else (a
/// directory, FIFO, device or socket, a larger file, a file that grows past the bound while it
/// is read, invalid UTF-8) is an error naming the path and the rule.
pub fn read_regular(path: &Path, max_bytes: u64) -> Result<String, ReadError> {
    let io = |source| ReadError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file: File = OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY)
        .open(path)
        .map_err(io)?;
    let meta = file.metadata().map_err(io)?;
    if !meta.file_type().is_file() {
        return Err(ReadError::NotRegular {
            path: path.to_path_buf(),
            kind: kind(meta.file_type()),
        });
    }
    let too_large = |len: u64| ReadError::TooLarge {
        path: path.to_path_buf(),
        len,
        max_bytes,
    };
    if meta.len() > max_bytes {
        return Err(too_large(meta.len()));
    }
    let mut bytes = Vec::new();
    file.take(max_bytes + 1)
        .read_to_end(&mut bytes)
        .map_err(io)?;
    if bytes.len() as u64 > max_bytes {
        return Err(too_large(bytes.len() as u64));
    }
    String::from_utf8(bytes).map_err(|e| ReadError::NotUtf8 {
        path: path.to_path_buf(),
        offset: e.utf8_error().valid_up_to(),
    })
}

/// The directories whose files a request may name (`ptbd serve`'s `load`): the lab's test
/// directory (`[run] tests_dir`) and the cycles (`[run] cycles_dir`), canonical. A path is
/// taken only if it resolves — symlinks and `..` followed — inside one of them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Confinement {
    /// `(canonical directory, the field that names it)`, in order; the first is where a
    /// relative path of an inline configuration is resolved.
    roots: Vec<(PathBuf, &'static str)>,
}

impl Confinement {
    /// The confinement to the existing directories of `roots` (`(directory, field)`); an error
    /// names the field of a directory that cannot be resolved.
    pub fn new(roots: &[(&Path, &'static str)]) -> Result<Self, ConfineError> {
        let roots = roots
            .iter()
            .map(|(dir, field)| {
                std::fs::canonicalize(dir)
                    .ok()
                    .filter(|d| d.is_dir())
                    .map(|d| (d, *field))
                    .ok_or_else(|| ConfineError::NotADirectory {
                        field,
                        dir: dir.to_path_buf(),
                    })
            })
            .collect::<Result<_, _>>()?;
        Ok(Self { roots })
    }

    /// Where a relative path of an inline configuration is resolved: the first directory.
    pub fn base(&self) -> Option<&Path> {
        self.roots.first().map(|(d, _)| d.as_path())
    }

    /// `path` (`field` of the request, relative to `base`) canonical, if it resolves inside one
    /// of the directories; the error names the field, the path and the rule.
    pub fn confine(
        &self,
        path: &Path,
        base: Option<&Path>,
        field: &str,
    ) -> Result<PathBuf, ConfineError> {
        let joined = match base {
            Some(base) if path.is_relative() => base.join(path),
            _ => path.to_path_buf(),
        };
        let canonical =
            std::fs::canonicalize(&joined).map_err(|source| ConfineError::Unresolved {
                field: field.to_owned(),
                path: path.to_path_buf(),
                source,
            })?;
        if self
            .roots
            .iter()
            .any(|(root, _)| canonical.starts_with(root))
        {
            return Ok(canonical);
        }
        let allowed: Vec<String> = self
            .roots
            .iter()
            .map(|(root, name)| format!("{name} ({})", root.display()))
            .collect();
        Err(ConfineError::Outside {
            field: field.to_owned(),
            path: path.to_path_buf(),
            resolved: canonical,
            allowed: if allowed.is_empty() {
                "none configured".to_owned()
            } else {
                allowed.join(" and ")
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("ptbd-input-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn only_regular_files_within_the_bound_are_read() {
        let dir = scratch("regular");
        let file = dir.join("a.toml");
        std::fs::write(&file, "rated_power_kw = 200\n").unwrap();
        assert_eq!(read_regular(&file, 21).unwrap(), "rated_power_kw = 200\n");
        assert!(matches!(
            read_regular(&file, 20),
            Err(ReadError::TooLarge {
                len: 21,
                max_bytes: 20,
                ..
            })
        ));
        assert_eq!(
            read_regular(&file, 20).unwrap_err().to_string(),
            format!("{} has 21 bytes: at most 20 bytes are read", file.display())
        );
        let fifo = dir.join("fifo");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        assert_eq!(
            read_regular(&fifo, 1000).unwrap_err().to_string(),
            format!("{} is a FIFO: only a regular file is read", fifo.display())
        );
        assert!(read_regular(Path::new("/dev/zero"), 1000)
            .unwrap_err()
            .to_string()
            .ends_with("is a character device: only a regular file is read"));
        assert!(read_regular(&dir, 1000)
            .unwrap_err()
            .to_string()
            .ends_with("is a directory: only a regular file is read"));
        std::fs::write(&file, b"ok\xff").unwrap();
        assert!(matches!(
            read_regular(&file, 1000),
            Err(ReadError::NotUtf8 { offset: 2, .. })
        ));
        assert!(read_regular(&file, 1000)
            .unwrap_err()
            .to_string()
            .ends_with("is not UTF-8 text (invalid byte at offset 2)"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_path_is_confined_after_symlinks_and_dot_dot() {
        let dir = scratch("confine");
        let tests = dir.join("tests");
        std::fs::create_dir_all(tests.join("sub")).unwrap();
        std::fs::write(tests.join("sub/t.toml"), "").unwrap();
        std::fs::write(dir.join("outside.toml"), "").unwrap();
        std::os::unix::fs::symlink(dir.join("outside.toml"), tests.join("link.toml")).unwrap();
        let c = Confinement::new(&[(&tests, "run.tests_dir")]).unwrap();
        let base = c.base();
        let tests = std::fs::canonicalize(&tests).unwrap();
        assert_eq!(
            c.confine(Path::new("sub/../sub/t.toml"), base, "config")
                .unwrap(),
            tests.join("sub/t.toml")
        );
        for (path, to) in [
            ("link.toml", dir.join("outside.toml")),
            ("../outside.toml", dir.join("outside.toml")),
        ] {
            let e = c.confine(Path::new(path), base, "config").unwrap_err();
            assert!(matches!(&e, ConfineError::Outside { field, .. } if field == "config"));
            assert_eq!(
                e.to_string(),
                format!(
                    "config = {path:?} resolves to {}: outside the directories a test may name, \
                     run.tests_dir ({})",
                    std::fs::canonicalize(to).unwrap().display(),
                    tests.display()
                )
            );
        }
        assert!(c
            .confine(Path::new("/proc/self/environ"), base, "schedule")
            .unwrap_err()
            .to_string()
            .starts_with("schedule = \"/proc/self/environ\" resolves to /proc/"));
        assert_eq!(
            Confinement::new(&[(&dir.join("nope"), "run.cycles_dir")])
                .unwrap_err()
                .to_string(),
            format!(
                "run.cycles_dir = {:?} is not a directory",
                dir.join("nope").display()
            )
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
