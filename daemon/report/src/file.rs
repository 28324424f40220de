//! The files ptbd makes of a run (result files, manifests, summaries): the one error of making
//! them, [`FileError`], naming the file or directory, and the steps that return it.

use std::path::{Path, PathBuf};

use crate::WriteError;

/// A result file or its directory that could not be made or read.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    /// The directory could not be created.
    #[error("cannot create {}: {source}", path.display())]
    CreateDir {
        /// The directory.
        path: PathBuf,
        /// What failed.
        #[source]
        source: std::io::Error,
    },
    /// The file could not be read.
    #[error("cannot read {}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// What failed.
        #[source]
        source: std::io::Error,
    },
    /// The value to be written to the file could not be serialised to JSON.
    #[error("{source}")]
    Json {
        /// The file that was to be written.
        path: PathBuf,
        /// What failed.
        #[source]
        source: serde_json::Error,
    },
    /// The file could not be written atomically ([`crate::summary::write_atomic`]).
    #[error(transparent)]
    Write(#[from] WriteError),
}

impl FileError {
    /// [`FileError::Read`] of `path`, for `map_err`.
    pub fn read(path: &Path) -> impl FnOnce(std::io::Error) -> Self + '_ {
        move |source| Self::Read {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// Creates the directory `path` and its parents.
pub fn create_dir(path: &Path) -> Result<(), FileError> {
    std::fs::create_dir_all(path).map_err(|source| FileError::CreateDir {
        path: path.to_path_buf(),
        source,
    })
}

/// `value` as pretty JSON with a final newline, as it is written to `path`.
pub fn json_text<T: serde::Serialize + ?Sized>(
    path: &Path,
    value: &T,
) -> Result<String, FileError> {
    serde_json::to_string_pretty(value)
        .map(|text| text + "\n")
        .map_err(|source| FileError::Json {
            path: path.to_path_buf(),
            source,
        })
}

/// Writes `text` to `path`, atomically ([`crate::summary::write_atomic`]).
pub fn write(path: &Path, text: &str) -> Result<(), FileError> {
    Ok(crate::summary::write_atomic(path, text)?)
}

/// Writes `value` as pretty JSON to `path`, atomically ([`crate::summary::write_atomic`]).
pub fn write_json<T: serde::Serialize + ?Sized>(path: &Path, value: &T) -> Result<(), FileError> {
    write(path, &json_text(path, value)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A directory under a regular file cannot be created, a file in a missing directory not
    /// written nor read, a map with non-string keys not serialised: each names its path.
    #[test]
    fn each_failure_names_its_file() {
        let dir = std::env::temp_dir().join(format!("ptbd-report-file-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        create_dir(&dir).unwrap();
        let plain = dir.join("plain");
        std::fs::write(&plain, "x").unwrap();
        let under = plain.join("sub");
        let e = create_dir(&under).unwrap_err();
        assert!(
            matches!(&e, FileError::CreateDir { path, .. } if *path == under),
            "{e:?}"
        );
        assert!(
            e.to_string()
                .starts_with(&format!("cannot create {}: ", under.display())),
            "{e}"
        );

        let missing = dir.join("nope/summary.json");
        let e = write_json(&missing, &[1, 2]).unwrap_err();
        assert!(
            matches!(&e, FileError::Write(WriteError { path, source })
                if *path == missing && source.kind() == std::io::ErrorKind::NotFound),
            "{e:?}"
        );
        let e = std::fs::read(&missing)
            .map_err(FileError::read(&missing))
            .unwrap_err();
        assert!(
            matches!(&e, FileError::Read { path, .. } if *path == missing),
            "{e:?}"
        );
        assert!(
            e.to_string()
                .starts_with(&format!("cannot read {}: ", missing.display())),
            "{e}"
        );

        let keys = std::collections::BTreeMap::from([((1, 2), 3)]);
        let json = dir.join("keys.json");
        let e = write_json(&json, &keys).unwrap_err();
        assert!(
            matches!(&e, FileError::Json { path, .. } if *path == json),
            "{e:?}"
        );
        assert_eq!(e.to_string(), "key must be a string");
        assert!(!json.exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
