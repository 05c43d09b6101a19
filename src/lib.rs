//! fxtrack: a MAVLink offboard flight controller that flies a quadrotor along a reference
//! trajectory with an adaptive fixed-time disturbance observer (AFXDO) and a critic-only
//! adaptive dynamic programming correction (Gao & Liu), streaming acceleration setpoints to
//! PX4 (OFFBOARD) or ArduPilot (GUIDED).
//!
//! # Layout
//!
//! - [`control`]: the pure, deterministic control core: feedforward, observers, critic
//!   bases and learners, the PX4-style PID baseline, output limits. No IO, no clock, no
//!   allocation per step.
//! - [`trajectory`]: reference trajectories (`paper`, `hover`, `circle`, `figure8`, `csv`)
//!   giving `p_d`, `v_d`, `a_d`.
//! - [`sim`]: the paper's plant (eq. 47-49) integrated with RK4, the offline closed-loop
//!   runner behind `fxtrack sim`, and the metrics every report uses.
//! - [`config`]: TOML configuration files, with errors that name the file, key and line.
//! - [`params`]: the parameter table (ids, types, ranges, units), the validated gains
//!   snapshot it produces, persistence, and the sans-IO parameter protocol server.
//! - [`link`]: the MAVLink boundary. `link::messages` holds fxtrack's own message types;
//!   `link::codec` is the only module that sees generated MAVLink types; `link::inbound`
//!   and `link::outbound` are the sans-IO receive and send pipelines (sequence numbers,
//!   signing, framing); `link::transport` joins them to the sockets and serial ports of
//!   `link::udp`, `link::tcp` and `link::serial`; `link::signing` holds the key file, the
//!   persistent timestamps and verification.
//! - [`vehicle`]: the sans-IO vehicle state machine (PX4 and ArduPilot modes, arming,
//!   offboard entry), fed with events and time, returning actions.
//! - [`supervisor`]: pure failsafe decisions (stale or invalid estimates, mode changes,
//!   controller errors).
//! - [`pilot`]: the sans-IO flight session that ties vehicle, supervisor, controller and
//!   trajectory together: `handle_*` for inbound events, `poll_*` for outbound ones.
//! - [`service`]: the thin tokio shell that moves bytes and ticks the pilot.
//! - [`session`]: the shell's bookkeeping (wait hints, latency, link summaries, the flight
//!   report) and the writer thread that saves the flight log and parameter changes.
//! - [`flightlog`]: the flight log (CSV with one schema for simulation and flight, plus a
//!   JSON sidecar).
//! - [`report`]: PNG/SVG figures and markdown/HTML summaries of a log.
//! - [`sitl`]: finds or bootstraps the Python environment of the SITL stub and launches it.
//! - [`cli`]: the command-line interface behind the `fxtrack` binary.
//! - [`flight_settings`], [`trajectory_config`]: plain settings data (timeouts, rates,
//!   failsafes, end action; the `[trajectory]` fields) on the ground floor, so the layers
//!   that read them need not import each other.
//!
//! ## Module graph
//!
//! Each layer imports only from the layers below it, never from its own layer or above, and
//! the file graph of `src/` has no cycle (`tests/module_graph.rs` checks both, with the
//! layers below, and prints the offending line).
//!
//! ```text
//! cli                                       the commands behind the binary
//! report                                    figures and summaries of logs
//! service   sim                             tokio shell; offline closed loop
//! session                                   the shell's books and writer thread
//! pilot     config                          the sans-IO flight session; settings files
//! params    vehicle   supervisor   trajectory
//! flightlog                                 flight log, .tlog (a tap on the link)
//! link                                      transport > udp, tcp, serial, inbound, outbound
//!                                             > tap, codec, frame, messages
//! control   flight_settings   trajectory_config   atomic_file   sitl
//! ```
//!
//! Where a lower layer needs something done by a higher one, it offers a hook instead of an
//! import: the link exposes [`link::tap::FrameTap`], which the flight log's `.tlog` writer
//! implements, so `link` never imports `flightlog`; the commented configuration file is
//! generated in [`params::doc`], so `params` (its `fxtrack params` command included) never
//! imports `config`.

mod atomic_file;
pub mod cli;
pub mod config;
pub mod control;
pub mod flight_settings;
pub mod flightlog;
pub mod link;
pub mod params;
pub mod pilot;
pub mod report;
pub mod service;
pub mod session;
pub mod sim;
pub mod sitl;
pub mod supervisor;
pub mod trajectory;
pub mod trajectory_config;
pub mod vehicle;

/// The first of `dir` and its ancestors that exists but is not a directory: what makes
/// `create_dir_all(dir)` fail with the unhelpful "File exists".
pub fn file_in_the_way(dir: &std::path::Path) -> Option<std::path::PathBuf> {
    dir.ancestors()
        .find(|a| !a.as_os_str().is_empty() && a.exists() && !a.is_dir())
        .map(std::path::Path::to_path_buf)
}

/// An error and its causes, each once: `what failed: why: root cause`.
///
/// fxtrack's own errors keep their cause in `source()` and out of their `Display`; some
/// libraries' errors (csv, for one) do repeat their cause in `Display`, so a cause whose text
/// the message before it already contains is left out.
pub struct Chain<'a>(pub &'a (dyn std::error::Error + 'static));

impl std::fmt::Display for Chain<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut previous = self.0.to_string();
        f.write_str(&previous)?;
        let mut cause = self.0.source();
        while let Some(e) = cause {
            let text = e.to_string();
            if !text.is_empty() && !previous.contains(&text) {
                write!(f, ": {text}")?;
            }
            previous = text;
            cause = e.source();
        }
        Ok(())
    }
}

#[cfg(test)]
mod chain_tests {
    use super::Chain;

    #[derive(Debug, thiserror::Error)]
    #[error("outer.csv")]
    struct Outer {
        source: std::io::Error,
    }

    #[derive(Debug, thiserror::Error)]
    #[error("wrapper: {source}")]
    struct Repeats {
        source: std::io::Error,
    }

    #[test]
    fn each_cause_appears_once() {
        let io = || std::io::Error::new(std::io::ErrorKind::NotFound, "gone");
        assert_eq!(
            Chain(&Outer { source: io() }).to_string(),
            "outer.csv: gone"
        );
        // A library error that already prints its cause does not get it twice.
        assert_eq!(
            Chain(&Repeats { source: io() }).to_string(),
            "wrapper: gone"
        );
    }
}
