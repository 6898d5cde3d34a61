//! The data root: job specs name sequences by a path relative to it, and nothing outside it is
//! ever read.

use std::path::{Component, Path, PathBuf};

use super::error::ServiceError;

/// Resolves `relative` inside `root`. Refused (INVALID_ARGUMENT): absolute paths, `..` that
/// climbs out, and symbolic links that lead outside; a path that does not exist is NOT_FOUND.
pub fn resolve(root: &Path, relative: &str) -> Result<PathBuf, ServiceError> {
    if relative.trim().is_empty() {
        return Err(ServiceError::InvalidArgument(
            "sequence must not be empty".into(),
        ));
    }
    let rel = Path::new(relative);
    let outside = || {
        ServiceError::InvalidArgument(format!(
            "sequence `{relative}` is outside the data root: name it by a path relative to the \
             data root"
        ))
    };
    let mut depth = 0usize;
    for part in rel.components() {
        match part {
            Component::Normal(_) => depth += 1,
            Component::CurDir => {}
            Component::ParentDir => depth = depth.checked_sub(1).ok_or_else(outside)?,
            Component::RootDir | Component::Prefix(_) => return Err(outside()),
        }
    }
    let root = root.canonicalize().map_err(|e| {
        ServiceError::Internal(format!("data root {} is unusable: {e}", root.display()))
    })?;
    let joined = root.join(rel);
    let resolved = joined.canonicalize().map_err(|_| {
        ServiceError::NotFound(format!(
            "sequence `{relative}` not found under the data root"
        ))
    })?;
    if !resolved.starts_with(&root) {
        return Err(outside());
    }
    if !resolved.is_dir() {
        return Err(ServiceError::InvalidArgument(format!(
            "sequence `{relative}` is not a directory"
        )));
    }
    Ok(resolved)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_everything_outside_and_finds_what_is_inside() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("root");
        std::fs::create_dir_all(root.join("seq/a")).unwrap();
        std::fs::create_dir_all(dir.path().join("secret")).unwrap();
        std::os::unix::fs::symlink(dir.path().join("secret"), root.join("link")).unwrap();
        let ok = resolve(&root, "seq/a").unwrap();
        assert_eq!(ok, root.canonicalize().unwrap().join("seq/a"));
        assert!(resolve(&root, "seq/../seq/a").is_ok());
        for bad in ["../secret", "/etc", "seq/../../secret", "link"] {
            let e = resolve(&root, bad).unwrap_err();
            assert!(
                matches!(e, ServiceError::InvalidArgument(_)),
                "{bad}: {e:?}"
            );
            assert!(
                e.to_string().contains("outside the data root"),
                "{bad}: {e}"
            );
        }
        assert!(matches!(
            resolve(&root, "nope"),
            Err(ServiceError::NotFound(_))
        ));
        assert!(matches!(
            resolve(&root, ""),
            Err(ServiceError::InvalidArgument(_))
        ));
    }
}
