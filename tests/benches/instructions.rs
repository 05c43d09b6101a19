//! Instruction-count driver: runs one benchmark case of `cases.rs` a given number of times,
//! to be run under `valgrind --tool=callgrind`. Wall time on a shared 2-core machine is
//! noisy; instruction counts are not. The per-step cost is the difference of two runs,
//! `(Ir(n2) - Ir(n1)) / (n2 - n1)`, which cancels start-up and set-up exactly, so no
//! client requests (and no extra dependency) are needed.
//!
//! ```text
//! instructions CASE N
//!   step/<label>            N control steps of a STEP_CASES controller on the input ring
//!   learn/<basis>           N learner steps (basis, policy, critic update)
//!   law/<quadratic|gaussian> N steps of the critic's weight law alone (P = 21 or 15)
//!   sim/<paper|flight>/<scheme>  one closed-loop simulation of N ms (dt = 1 ms)
//! instructions --list       every case
//! ```
//!
//! `sitl/bench/bench_all.py` builds it with `cargo bench --bench instructions --no-run` and runs
//! it; under plain `cargo bench` (no case) it prints the list and exits.

mod cases;

use std::hint::black_box;
use std::process::ExitCode;

use fxtrack::control::config::Scheme;
use fxtrack::control::learner::{AnyLearner, FilteredCritic, LearningLaw};
use fxtrack::control::types::Engagement;
use nalgebra::SVector;

fn list() -> Vec<String> {
    let mut out: Vec<String> = cases::STEP_CASES
        .iter()
        .map(|(l, _, _)| format!("step/{l}"))
        .collect();
    out.extend(cases::BASES.iter().map(|(l, _)| format!("learn/{l}")));
    out.extend(["law/quadratic".to_string(), "law/gaussian".to_string()]);
    for preset in cases::SIM_PRESETS {
        out.extend(
            Scheme::ALL
                .iter()
                .map(|s| format!("sim/{preset}/{}", s.name())),
        );
    }
    out
}

fn run_steps(label: &str, n: u64) -> Result<f64, String> {
    let (scheme, basis) = cases::step_case(label).ok_or(format!("unknown step case {label}"))?;
    let data = cases::inputs(cases::RING);
    let mut ctl = cases::controller(scheme, basis);
    let mut acc = 0.0;
    for k in 0..n as usize {
        let out = ctl
            .step(black_box(&data[k % data.len()]))
            .map_err(|e| e.to_string())?;
        acc += out.u[0];
    }
    Ok(acc)
}

fn run_learner(label: &str, n: u64) -> Result<f64, String> {
    let (_, basis) = cases::BASES
        .iter()
        .find(|(l, _)| *l == label)
        .ok_or(format!("unknown basis {label}"))?;
    let mut cfg = cases::flight_config();
    cfg.critic.basis = *basis;
    let mut learner = AnyLearner::new(&cfg).map_err(|e| e.to_string())?;
    let errors: Vec<_> = (0..cases::RING).map(cases::learner_error).collect();
    let mut acc = 0.0;
    for k in 0..n as usize {
        let s = learner
            .step(
                black_box(&errors[k % errors.len()]),
                cases::DT,
                Engagement::Engaged,
                &cfg,
            )
            .map_err(|e| e.to_string())?;
        acc += s.v_q[0];
    }
    Ok(acc)
}

fn run_law<const P: usize>(n: u64) -> Result<f64, String> {
    let cfg = cases::flight_config();
    let data = cases::regressors::<P>(cases::RING);
    let mut law = FilteredCritic::<P>::new(SVector::zeros());
    for k in 0..n as usize {
        let (phi, e2) = &data[k % data.len()];
        let u = law
            .propose(black_box(phi), *e2, *e2, cases::DT, &cfg.critic)
            .map_err(|e| e.to_string())?;
        law.commit(&u);
    }
    Ok(law.critic_weights()[0])
}

fn run_sim(preset: &str, scheme: &str, ms: u64) -> Result<f64, String> {
    let scheme = Scheme::from_name(scheme).ok_or(format!("unknown scheme {scheme}"))?;
    let spec =
        cases::sim_spec(preset, ms as f64 / 1000.0).ok_or(format!("unknown preset {preset}"))?;
    // As `fxtrack sim` without a log, `sweep` and `tune` run it: no sink, so no log record.
    let cfg = spec.controller.with_scheme(scheme);
    let o = fxtrack::sim::run(&spec, &cfg, None).map_err(|e| e.to_string())?;
    Ok(o.metrics.j)
}

fn run(case: &str, n: u64) -> Result<f64, String> {
    let parts: Vec<&str> = case.splitn(3, '/').collect();
    match parts.as_slice() {
        ["step", rest @ ..] => run_steps(&rest.join("/"), n),
        ["learn", basis] => run_learner(basis, n),
        ["law", "quadratic"] => run_law::<21>(n),
        ["law", "gaussian"] => run_law::<15>(n),
        ["sim", preset, scheme] => run_sim(preset, scheme, n),
        _ => Err(format!("unknown case {case:?}; see --list")),
    }
}

fn main() -> ExitCode {
    // `cargo bench` passes `--bench` to every harness-less target; ignore it.
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    if args.is_empty() || args == ["--list"] {
        for case in list() {
            println!("{case}");
        }
        return ExitCode::SUCCESS;
    }
    match args.as_slice() {
        [case, n] => match n.parse::<u64>() {
            Ok(n) => match run(case, n) {
                Ok(v) => {
                    // Printing the result keeps the work observable.
                    println!("{case} {n}: {v:e}");
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("instructions: {e}");
                    ExitCode::FAILURE
                }
            },
            Err(_) => {
                eprintln!("instructions: N must be a non-negative integer, got {n:?}");
                ExitCode::from(2)
            }
        },
        _ => {
            eprintln!("usage: instructions CASE N | --list");
            ExitCode::from(2)
        }
    }
}
