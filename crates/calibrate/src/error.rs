//! What can go wrong in a calibration; every message says what to change.

/// Errors of board detection, pose estimation and hand-eye calibration.
#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    #[error("invalid checkerboard: {0}")]
    Board(String),
    #[error(
        "the {cols}x{rows} checkerboard was not found: {found} of its {expected} inner corners \
         were labelled (the whole board must be in view, sharp and lit)"
    )]
    BoardNotFound {
        cols: u32,
        rows: u32,
        found: usize,
        expected: usize,
    },
    #[error(
        "the board's orientation is ambiguous in this view (its corner squares could not be \
         told dark from light)"
    )]
    Orientation,
    #[error("the board's pose could not be estimated: {0}")]
    Pose(String),
    #[error(
        "{found} views with the board found; hand-eye calibration needs at least {need} (10 to \
         15 arm poses, each turning the board about a different axis, are recommended)"
    )]
    TooFewViews { found: usize, need: usize },
    #[error(
        "degenerate arm motions: {0}. Hand-eye calibration needs rotations about at least two \
         different axes; tilt the board about another axis between views"
    )]
    Degenerate(String),
    #[error("the calibration did not converge: {0}")]
    Diverged(String),
    #[error(
        "the board was found in {found} of {frames} frames; hand-eye calibration needs at \
         least {need} (10 to 15 arm poses, each turning the board about a different axis, are \
         recommended). {why}"
    )]
    TooFewBoards {
        found: usize,
        frames: usize,
        need: usize,
        /// Why the first frames left out were.
        why: String,
    },
    #[error(
        "the recording has no robot log (no control steps with tool poses); hand-eye \
         calibration pairs each view with the tool pose it was taken at"
    )]
    NoRobotLog,
    /// Reading the recording failed.
    #[error(transparent)]
    Core(#[from] dreamitate_core::CoreError),
}

pub type Result<T> = std::result::Result<T, CalibError>;
