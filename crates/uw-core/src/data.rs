//! Where data-driven tests and evaluations find their datasets.
//!
//! Nothing here points into a checkout: the shared datasets are wherever `UWNAV_SHARED_DIR`
//! says (`$UWNAV_SHARED_DIR/datasets/<name>`). Inside the uwnav repository, its
//! `.cargo/config.toml` sets that variable to `../shared` beside the checkout for everything
//! cargo runs. A dataset or fixture that is absent is skipped with a message, unless
//! `UWNAV_REQUIRE_SHARED=1` (set by `.ci/run`), which makes absence an error.

use std::path::{Path, PathBuf};

/// The variable that makes a missing dataset an error.
pub const REQUIRE_SHARED_VAR: &str = "UWNAV_REQUIRE_SHARED";

/// The variable naming the `shared/` directory (the one holding `datasets/`).
pub const SHARED_DIR_VAR: &str = "UWNAV_SHARED_DIR";

/// The `shared/` directory, `$UWNAV_SHARED_DIR`; `None` when the variable is not set.
pub fn shared_dir() -> Option<PathBuf> {
    std::env::var_os(SHARED_DIR_VAR).map(PathBuf::from)
}

/// `$UWNAV_SHARED_DIR/datasets/<name>` if present; `Ok(None)` (with a message on stderr) when
/// absent and not required; `Err` naming the path when absent and required.
pub fn shared_dataset(name: &str) -> Result<Option<PathBuf>, String> {
    match shared_dir() {
        Some(shared) => optional_dir(&shared.join("datasets").join(name)),
        None => absent(&format!("dataset {name} ({SHARED_DIR_VAR} is not set)")),
    }
}

/// `path` if it exists (canonical, so reports show it without `..` detours); otherwise as
/// [`shared_dataset`] treats a missing dataset. For test fixtures that live beside a crate in
/// its repository but not in its published package.
pub fn optional_dir(path: &Path) -> Result<Option<PathBuf>, String> {
    if path.exists() {
        return Ok(Some(
            path.canonicalize().unwrap_or_else(|_| path.to_path_buf()),
        ));
    }
    absent(&path.display().to_string())
}

fn absent(what: &str) -> Result<Option<PathBuf>, String> {
    if std::env::var(REQUIRE_SHARED_VAR).is_ok_and(|v| v == "1") {
        return Err(format!("{what} is missing and {REQUIRE_SHARED_VAR}=1"));
    }
    eprintln!("skipping: {what} not present");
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
