//! Trajectory and relation files on disk (the formats [`crate::mapping::eval`] parses): `--poses-out`
//! / TUM trajectories and the benchmark `.relations` files.

use std::path::Path;

use crate::mapping::eval::{EvalError, Relation, parse_poses, parse_relations};
use crate::mapping::trajectory::TimedPose;

fn read_text(path: &Path) -> Result<String, EvalError> {
    std::fs::read_to_string(path).map_err(|source| EvalError::Io {
        path: path.to_owned(),
        source,
    })
}

/// Reads a `.relations` file.
pub fn read_relations(path: &Path) -> Result<Vec<Relation>, EvalError> {
    parse_relations(&read_text(path)?, &path.display().to_string())
}

/// Reads a poses file (see the module docs).
pub fn read_poses(path: &Path) -> Result<Vec<TimedPose>, EvalError> {
    parse_poses(&read_text(path)?, &path.display().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_file_is_named() {
        let err = read_poses(Path::new("/nonexistent/poses.txt")).unwrap_err();
        assert!(err.to_string().contains("/nonexistent/poses.txt"), "{err}");
    }
}
