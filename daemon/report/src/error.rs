//! The errors at the report crate's boundary: writing a result file, drawing a plot, making a
//! report from a recording.

use std::path::PathBuf;

use crate::file::FileError;

/// A result file that could not be written atomically ([`crate::summary::write_atomic`]):
/// creating, writing or syncing its temporary file, renaming it or syncing the directory
/// failed.
#[derive(Debug, thiserror::Error)]
#[error("cannot write {}: {source}", path.display())]
pub struct WriteError {
    /// The file that was to be written.
    pub path: PathBuf,
    /// What failed.
    #[source]
    pub source: std::io::Error,
}

/// A plot of a page (SVG, plotters) that could not be drawn: the plotting backend's message
/// (its error types are generic over the backend, so only their text is kept).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct PlotError(String);

impl<E: std::error::Error + Send + Sync> From<plotters::drawing::DrawingAreaErrorKind<E>>
    for PlotError
{
    fn from(e: plotters::drawing::DrawingAreaErrorKind<E>) -> Self {
        Self(e.to_string())
    }
}

/// Why result files (report, rated power, family) could not be made: the recording does not
/// read, a directory cannot be created, a file cannot be written or a page not drawn.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The recording of a run that failed could not be read.
    #[error("{0}")]
    Unreadable(#[source] std::io::Error),
    /// The recording does not decode.
    #[error(transparent)]
    Recording(#[from] ptbd_record::ReadError),
    /// The recording named on the command line could not be read, the output directory not
    /// created, a result not serialised or its file not written.
    #[error(transparent)]
    File(#[from] FileError),
    /// A plot of the rated-power or family page could not be drawn.
    #[error(transparent)]
    Plot(#[from] PlotError),
    /// A plot of `report.html` could not be drawn.
    #[error("report.html: {0}")]
    ReportPage(#[source] PlotError),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unwritable_directory_and_a_missing_recording_are_told_apart() {
        let dir = std::env::temp_dir().join(format!("ptbd-report-error-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let missing = dir.join("missing.mcap");
        assert!(matches!(
            crate::report::write_for_file(&missing, &dir),
            Err(ReportError::File(FileError::Read { path, .. })) if path == missing
        ));
        assert!(matches!(
            crate::report::summary_of_failed_run(&missing, "lost"),
            Err(ReportError::Unreadable(_))
        ));
        std::fs::write(&missing, "not mcap").unwrap();
        assert!(matches!(
            crate::report::write_for_file(&missing, &dir),
            Err(ReportError::Recording(ptbd_record::ReadError::Mcap(_)))
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
