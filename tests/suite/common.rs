//! Helpers shared by the tests that drive the `psicert` binary.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The binary under test.
pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_psicert"))
}

/// Runs psicert with `args` and collects its output.
pub fn psicert(args: &[&str]) -> Output {
    bin().args(args).output().expect("run psicert")
}

/// A fresh, empty temporary folder for one test, removed when the test passes (kept, for a
/// look at what was written, when it fails).
/// `psicert run --backend cpu -q` with each of `sets` as a `--set`.
pub fn cpu_run(sets: &[&str]) -> Vec<String> {
    let mut a: Vec<String> = ["run", "--backend", "cpu", "-q"].map(String::from).to_vec();
    for s in sets {
        a.extend(["--set".to_string(), s.to_string()]);
    }
    a
}

pub fn tmpdir(name: &str) -> TempDir {
    let d = std::env::temp_dir().join(format!("psicert-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    TempDir(d)
}

/// See `tmpdir`.
pub struct TempDir(PathBuf);

impl std::ops::Deref for TempDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for TempDir {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// Asserts success, showing stderr otherwise.
pub fn ok(o: &Output) {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// `psicert adapters` (with `extra`, e.g. `--check`), or None when there is no adapter: then the
/// calling GPU test says loudly that it is skipped, and fails when PSICERT_REQUIRE_GPU=1.
pub fn adapter_listing(extra: &[&str]) -> Option<String> {
    let mut args = vec!["adapters"];
    args.extend(extra);
    let listing = String::from_utf8(psicert(&args).stdout).unwrap();
    if listing.contains("no wgpu adapter") {
        assert_ne!(std::env::var("PSICERT_REQUIRE_GPU").as_deref(), Ok("1"), "PSICERT_REQUIRE_GPU=1 but no adapter");
        eprintln!("SKIPPED: no wgpu adapter on this machine (set PSICERT_REQUIRE_GPU=1 to make this a failure)");
        return None;
    }
    Some(listing)
}
