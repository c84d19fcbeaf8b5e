//! The Python package (`python/`), as a user meets it: built by maturin, installed into a
//! fresh virtual environment, its pytest suite run from outside the source tree against this
//! build's `servo-server` and `servo` (python/tests/run.sh says how).

use std::path::Path;
use std::process::Command;

#[test]
fn the_python_package_passes_its_tests() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let status = Command::new("sh")
        .arg(repo.join("python/tests/run.sh"))
        .env("SERVO_SERVER", servo_e2e::binary("servo-server"))
        .env("SERVO_CLI", servo_e2e::binary("servo"))
        .env("SERVO_README", repo.join("README.md"))
        .status()
        .expect("sh runs");
    assert!(
        status.success(),
        "the Python package's tests failed (above)"
    );
}
