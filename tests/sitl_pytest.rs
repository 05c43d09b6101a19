//! Runs the SITL stub's own pytest suite (`sitl/tests`) as part of `cargo test`, in the
//! project's bootstrapped Python environment. Fails, never skips, when Python or pymavlink
//! are missing.

mod common;

use std::process::Command;

use fxtrack::sitl::project_root;

#[test]
fn sitl_pytest_suite_passes() {
    let python = common::python();
    let root = project_root();
    let out = Command::new(python)
        // The ten slowest tests are listed at the end: where the suite's time goes.
        .args([
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            "--durations=10",
        ])
        .arg("sitl/tests")
        .current_dir(&root)
        .output()
        .expect("run pytest");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    println!("{stdout}");
    eprintln!("{stderr}");
    assert!(
        out.status.success(),
        "pytest failed (exit {:?})",
        out.status.code()
    );
    // A suite that collected nothing must not pass silently.
    assert!(stdout.contains(" passed"), "pytest ran no test");
}
