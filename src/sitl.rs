//! Finds or bootstraps the Python environment of the SITL stub (`sitl/`) and launches it.
//!
//! The environment is a virtual environment at `target/sitl-venv` built from
//! `sitl/requirements.txt` (the stub) and `sitl/requirements-bench.txt` (numpy, for the
//! Python baseline of the benchmarks) the first time it is needed (by `fxtrack demo` or a test), so a
//! fresh clone needs nothing installed beyond Rust and Python 3 with pip. A stamp file
//! records the requirements it was built from; editing them rebuilds it. Concurrent users
//! (parallel tests) serialise on a lock file. Set `FXTRACK_PYTHON` to use another
//! interpreter that already has the requirements.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde::Deserialize;
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::process::{Child, ChildStdout};

/// Why the stub could not be prepared or started.
#[derive(Debug, thiserror::Error)]
pub enum SitlError {
    /// No usable `python3`.
    #[error("cannot run {python} (install Python 3 with pip, or set FXTRACK_PYTHON)")]
    NoPython {
        /// The interpreter tried.
        python: String,
        /// Cause.
        source: std::io::Error,
    },
    /// Creating the virtual environment or installing the requirements failed.
    #[error("setting up the SITL Python environment failed: {step}: {detail}")]
    Setup {
        /// Which step.
        step: &'static str,
        /// Its output (tail).
        detail: String,
    },
    /// The interpreter lacks the requirements.
    #[error("{python} cannot import pymavlink: {detail}")]
    MissingPymavlink {
        /// Interpreter.
        python: String,
        /// Import error.
        detail: String,
    },
    /// Starting or talking to the stub failed.
    #[error("SITL stub: {0}")]
    Stub(String),
    /// Filesystem error.
    #[error("{path}")]
    Io {
        /// Path involved.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
}

/// The repository root (where `sitl/` lives), as built.
pub fn project_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn tail(bytes: &[u8]) -> String {
    let s = String::from_utf8_lossy(bytes);
    let lines: Vec<&str> = s.lines().collect();
    lines[lines.len().saturating_sub(15)..].join("\n")
}

fn check_import(python: &Path) -> Result<(), String> {
    let out = Command::new(python)
        .args([
            "-c",
            "import pymavlink, pytest; from pymavlink import mavutil",
        ])
        .output()
        .map_err(|e| e.to_string())?;
    if out.status.success() {
        Ok(())
    } else {
        Err(tail(&out.stderr))
    }
}

/// A lock held while the environment is built (removed on drop).
struct BuildLock(PathBuf);

impl Drop for BuildLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

fn take_lock(path: &Path) -> Result<BuildLock, SitlError> {
    let start = Instant::now();
    loop {
        match std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(path)
        {
            Ok(_) => return Ok(BuildLock(path.to_path_buf())),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                // A lock older than 15 minutes belongs to a build that died.
                let stale = std::fs::metadata(path)
                    .and_then(|m| m.modified())
                    .map(|t| t.elapsed().unwrap_or_default() > Duration::from_secs(900))
                    .unwrap_or(false);
                if stale || start.elapsed() > Duration::from_secs(900) {
                    let _ = std::fs::remove_file(path);
                }
                std::thread::sleep(Duration::from_millis(200));
            }
            Err(source) => {
                return Err(SitlError::Io {
                    path: path.display().to_string(),
                    source,
                });
            }
        }
    }
}

/// A Python interpreter with the stub's requirements, building `target/sitl-venv` if needed.
pub fn ensure_python(root: &Path) -> Result<PathBuf, SitlError> {
    if let Some(p) = std::env::var_os("FXTRACK_PYTHON") {
        let python = PathBuf::from(p);
        check_import(&python).map_err(|detail| SitlError::MissingPymavlink {
            python: python.display().to_string(),
            detail,
        })?;
        return Ok(python);
    }
    // requirements-bench.txt includes requirements.txt and adds numpy for the Python
    // baseline the benchmarks (and their tests) compare against; the stamp covers both.
    let requirements_path = root.join("sitl/requirements-bench.txt");
    let mut requirements = String::new();
    for file in ["sitl/requirements.txt", "sitl/requirements-bench.txt"] {
        let path = root.join(file);
        requirements += &std::fs::read_to_string(&path).map_err(|source| SitlError::Io {
            path: path.display().to_string(),
            source,
        })?;
    }
    let target = root.join("target");
    std::fs::create_dir_all(&target).map_err(|source| SitlError::Io {
        path: target.display().to_string(),
        source,
    })?;
    let venv = target.join("sitl-venv");
    let python = venv.join("bin/python");
    let stamp = venv.join("fxtrack-requirements.txt");
    let ready = || {
        python.exists()
            && std::fs::read_to_string(&stamp).ok().as_deref() == Some(requirements.as_str())
    };
    if ready() && check_import(&python).is_ok() {
        return Ok(python);
    }
    let _lock = take_lock(&target.join("sitl-venv.lock"))?;
    if ready() && check_import(&python).is_ok() {
        return Ok(python); // built by someone else meanwhile
    }
    let system_python = std::env::var("PYTHON3").unwrap_or_else(|_| "python3".to_string());
    eprintln!(
        "fxtrack: setting up the SITL Python environment in {} (once)...",
        venv.display()
    );
    let out = Command::new(&system_python)
        .args(["-m", "venv", "--clear"])
        .arg(&venv)
        .output()
        .map_err(|source| SitlError::NoPython {
            python: system_python.clone(),
            source,
        })?;
    if !out.status.success() {
        return Err(SitlError::Setup {
            step: "python3 -m venv",
            detail: tail(&out.stderr),
        });
    }
    let out = Command::new(&python)
        .args([
            "-m",
            "pip",
            "install",
            "--disable-pip-version-check",
            "-q",
            "-r",
        ])
        .arg(&requirements_path)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .output()
        .map_err(|source| SitlError::NoPython {
            python: python.display().to_string(),
            source,
        })?;
    if !out.status.success() {
        return Err(SitlError::Setup {
            step: "pip install -r sitl/requirements-bench.txt",
            detail: tail(&out.stderr),
        });
    }
    check_import(&python).map_err(|detail| SitlError::MissingPymavlink {
        python: python.display().to_string(),
        detail,
    })?;
    std::fs::write(&stamp, &requirements).map_err(|source| SitlError::Io {
        path: stamp.display().to_string(),
        source,
    })?;
    Ok(python)
}

/// The stub's first stdout line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub struct Ready {
    /// Local UDP port of its offboard link.
    pub link_port: Option<u16>,
    /// Local UDP port of its ground-station link.
    pub gcs_port: Option<u16>,
}

/// A running stub.
#[derive(Debug)]
pub struct Stub {
    child: Child,
    stdout: BufReader<ChildStdout>,
    /// What it reported when ready.
    pub ready: Ready,
}

/// The result of a stub run.
#[derive(Debug, Clone)]
pub struct StubExit {
    /// Process exit code (`None` if killed by a signal).
    pub code: Option<i32>,
    /// The `summary` JSON line, if printed.
    pub summary: Option<serde_json::Value>,
}

impl Stub {
    /// Starts `python -m fxsitl ARGS` in `root/sitl` and waits for its `ready` line.
    pub async fn spawn(root: &Path, python: &Path, args: &[String]) -> Result<Stub, SitlError> {
        let mut child = tokio::process::Command::new(python)
            .arg("-m")
            .arg("fxsitl")
            .args(args)
            .current_dir(root.join("sitl"))
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .kill_on_drop(true)
            .spawn()
            .map_err(|e| SitlError::Stub(format!("cannot start {}: {e}", python.display())))?;
        let stdout = child
            .stdout
            .take()
            .ok_or_else(|| SitlError::Stub("no stdout".into()))?;
        let mut stdout = BufReader::new(stdout);
        let mut line = String::new();
        let read = tokio::time::timeout(Duration::from_secs(30), stdout.read_line(&mut line)).await;
        match read {
            Ok(Ok(n)) if n > 0 => {}
            Ok(Ok(_)) => {
                let status = child.wait().await.ok().and_then(|s| s.code());
                return Err(SitlError::Stub(format!(
                    "exited before it was ready (exit code {status:?})"
                )));
            }
            Ok(Err(e)) => return Err(SitlError::Stub(format!("reading its stdout: {e}"))),
            Err(_) => return Err(SitlError::Stub("not ready within 30 s".into())),
        }
        let ready: Ready = serde_json::from_str(line.trim())
            .map_err(|e| SitlError::Stub(format!("bad ready line {line:?}: {e}")))?;
        Ok(Stub {
            child,
            stdout,
            ready,
        })
    }

    /// Waits for the stub to exit (it stops at its `--duration`), reading its summary.
    pub async fn wait(mut self) -> Result<StubExit, SitlError> {
        let mut summary = None;
        let mut line = String::new();
        loop {
            line.clear();
            match self.stdout.read_line(&mut line).await {
                Ok(0) => break,
                Ok(_) => {
                    if let Ok(v) = serde_json::from_str::<serde_json::Value>(line.trim())
                        && v.get("event").and_then(|e| e.as_str()) == Some("summary")
                    {
                        summary = Some(v);
                    }
                }
                Err(e) => return Err(SitlError::Stub(format!("reading its stdout: {e}"))),
            }
        }
        let status = self
            .child
            .wait()
            .await
            .map_err(|e| SitlError::Stub(format!("waiting: {e}")))?;
        Ok(StubExit {
            code: status.code(),
            summary,
        })
    }

    /// Asks the stub to stop (SIGTERM via kill on this platform: the stub flushes on SIGTERM;
    /// `start_kill` sends SIGKILL, so prefer letting `--duration` end it).
    pub async fn kill(mut self) {
        let _ = self.child.start_kill();
        let _ = self.child.wait().await;
    }
}
