//! Shared by the binaries' integration tests.

/// Whether ONNX Runtime is configured (`ORT_DYLIB_PATH`); without it a YOLO test skips with a
/// message, except in CI (`UWNAV_REQUIRE_SHARED=1`), where it fails.
pub fn onnx_runtime_or_skip() -> bool {
    if std::env::var_os("ORT_DYLIB_PATH").is_some() {
        return true;
    }
    assert!(
        std::env::var("UWNAV_REQUIRE_SHARED").as_deref() != Ok("1"),
        "ORT_DYLIB_PATH is not set; run the tests through `cargo xtask test`"
    );
    eprintln!("skipped: ORT_DYLIB_PATH is not set (run `cargo xtask test`)");
    false
}
