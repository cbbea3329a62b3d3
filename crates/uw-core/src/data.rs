//! Where the project's shared datasets live.
//!
//! The datasets sit in `shared/datasets/` beside the checkout (`../shared` from the workspace
//! root), or wherever `UWNAV_SHARED_DIR` points. Data-driven tests skip with a message when a
//! dataset is absent, unless `UWNAV_REQUIRE_SHARED=1` (set by `.ci/run`), which makes absence an
//! error.

use std::path::PathBuf;

/// The variable that makes a missing dataset an error.
pub const REQUIRE_SHARED_VAR: &str = "UWNAV_REQUIRE_SHARED";

/// The `shared/` directory: `$UWNAV_SHARED_DIR`, else `../shared` from the workspace root.
pub fn shared_dir() -> PathBuf {
    std::env::var_os("UWNAV_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            // This crate sits at <root>/crates/uw-core.
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared")
        })
}

/// `shared/datasets/<name>` if present; `Ok(None)` (with a message on stderr) when absent and
/// not required; `Err` naming the path when absent and required.
pub fn shared_dataset(name: &str) -> Result<Option<PathBuf>, String> {
    let path = shared_dir().join("datasets").join(name);
    if path.is_dir() {
        // Reports show this path: without the `crates/uw-core/../../..` detour.
        return Ok(Some(path.canonicalize().unwrap_or(path)));
    }
    if std::env::var(REQUIRE_SHARED_VAR).is_ok_and(|v| v == "1") {
        return Err(format!(
            "dataset {} is missing and {REQUIRE_SHARED_VAR}=1",
            path.display()
        ));
    }
    eprintln!("skipping: dataset {} not present", path.display());
    Ok(None)
}

/// A TrueType font for plot labels: `$UWNAV_FONT` if set, else DejaVu Sans where Debian's
/// `fonts-dejavu-core` puts it. Plotting crates register it with their renderer.
pub fn find_font() -> Option<PathBuf> {
    const CANDIDATES: &[&str] = &[
        "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
        "/usr/share/fonts/dejavu/DejaVuSans.ttf",
        "/usr/share/fonts/TTF/DejaVuSans.ttf",
    ];
    std::env::var_os("UWNAV_FONT")
        .map(PathBuf::from)
        .into_iter()
        .chain(CANDIDATES.iter().map(PathBuf::from))
        .find(|p| p.is_file())
}
