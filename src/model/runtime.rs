//! The ONNX Runtime shared library, loaded at run time (`ort` with `load-dynamic`).
//!
//! The build never downloads anything: `make onnxruntime` (which `make run` and `make test` call)
//! fetches the `onnxruntime==1.31.1` wheel from PyPI and extracts
//! `onnxruntime/capi/libonnxruntime.so.1.31.1` into `.ort/`. [`environment`] looks for the
//! library, in order, at: the `onnxruntime` setting, `$ORT_DYLIB_PATH`, `.ort/` under the working
//! directory, `.ort/` two levels above the executable (`target/<profile>/scancov` → the checkout),
//! and `.ort/` in the source tree the binary was built from. The first file that exists is loaded;
//! none → an error naming every place looked at and the command to run.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ort::environment::Environment;

/// The ONNX Runtime release the project is built and tested against.
pub const ORT_VERSION: &str = "1.31.1";
/// The library's file name inside the wheel (`onnxruntime/capi/`).
pub const LIBRARY_FILE: &str = "libonnxruntime.so.1.31.1";
/// Project-local directory `make onnxruntime` extracts the library into.
pub const LOCAL_DIR: &str = ".ort";

/// The ONNX Runtime library could not be found or loaded.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{0}")]
pub struct RuntimeError(String);

/// Where [`environment`] looks, in order (see the module documentation).
pub fn library_candidates(explicit: Option<&Path>) -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Some(p) = explicit {
        out.push(p.to_path_buf());
        return out;
    }
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
        out.push(PathBuf::from(p));
        return out;
    }
    out.push(Path::new(LOCAL_DIR).join(LIBRARY_FILE));
    if let Some(root) = std::env::current_exe()
        .ok()
        .and_then(|exe| exe.parent()?.parent()?.parent().map(Path::to_path_buf))
    {
        out.push(root.join(LOCAL_DIR).join(LIBRARY_FILE));
    }
    out.push(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join(LOCAL_DIR)
            .join(LIBRARY_FILE),
    );
    out
}

static ENVIRONMENT: OnceLock<Result<(PathBuf, Environment), RuntimeError>> = OnceLock::new();

/// The process's ONNX Runtime environment, loading the library on first use. The library is
/// loaded once per process: later calls return the first result whatever `explicit` says.
pub fn environment(explicit: Option<&Path>) -> Result<&'static Environment, RuntimeError> {
    ENVIRONMENT
        .get_or_init(|| load(explicit))
        .as_ref()
        .map(|(_, env)| env)
        .map_err(Clone::clone)
}

/// The library file the environment was loaded from, once [`environment`] succeeded.
pub fn loaded_library() -> Option<&'static Path> {
    match ENVIRONMENT.get() {
        Some(Ok((path, _))) => Some(path),
        _ => None,
    }
}

fn load(explicit: Option<&Path>) -> Result<(PathBuf, Environment), RuntimeError> {
    let candidates = library_candidates(explicit);
    let Some(path) = candidates.iter().find(|p| p.is_file()) else {
        let looked: Vec<String> = candidates.iter().map(|p| p.display().to_string()).collect();
        return Err(RuntimeError(format!(
            "ONNX Runtime {ORT_VERSION} not found (looked for {}); run `make onnxruntime` in the \
             scancov checkout (it fetches the onnxruntime=={ORT_VERSION} wheel from PyPI into \
             {LOCAL_DIR}/), or point ORT_DYLIB_PATH or the `onnxruntime` setting at \
             {LIBRARY_FILE}",
            looked.join(", ")
        )));
    };
    let builder = ort::init_from(path).map_err(|e| {
        RuntimeError(format!(
            "loading ONNX Runtime from {}: {e} (expected {LIBRARY_FILE} from the \
             onnxruntime=={ORT_VERSION} wheel; `make onnxruntime` installs it)",
            path.display()
        ))
    })?;
    let env = builder
        .with_name("scancov")
        .build()
        .map_err(|e| RuntimeError(format!("creating the ONNX Runtime environment: {e}")))?;
    Ok((path.clone(), env))
}
