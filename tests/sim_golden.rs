//! Golden data of `fxtrack sim --preset paper` for afxdo-adp, adpfrl and pid: the metrics of
//! the paper's scenario must not drift. Tolerance: 1e-9 relative (1e-12 absolute) on every
//! metric; the run is deterministic, and only a different libm (exp, powf) on another
//! platform could move the last digits. Regenerate deliberately with `FXTRACK_BLESS=1` after
//! a change that is meant to alter the numbers, and say why in the commit.

use std::path::PathBuf;

use fxtrack::control::config::Scheme;
use fxtrack::sim::{SimSpec, simulate};
use serde_json::{Value, json};

fn golden_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden/sim_paper.json")
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 + 1e-9 * a.abs().max(b.abs())
}

fn compare(path: &str, got: &Value, want: &Value, errors: &mut Vec<String>) {
    match (got, want) {
        (Value::Number(g), Value::Number(w)) => {
            let (g, w) = (
                g.as_f64().unwrap_or(f64::NAN),
                w.as_f64().unwrap_or(f64::NAN),
            );
            if !close(g, w) {
                errors.push(format!("{path}: {g} != golden {w}"));
            }
        }
        (Value::Array(g), Value::Array(w)) if g.len() == w.len() => {
            for (i, (g, w)) in g.iter().zip(w).enumerate() {
                compare(&format!("{path}[{i}]"), g, w, errors);
            }
        }
        (Value::Object(g), Value::Object(w)) => {
            for (k, w) in w {
                match g.get(k) {
                    Some(g) => compare(&format!("{path}.{k}"), g, w, errors),
                    None => errors.push(format!("{path}.{k} missing")),
                }
            }
        }
        (g, w) if g == w => {}
        (g, w) => errors.push(format!("{path}: {g} != golden {w}")),
    }
}

#[test]
fn paper_preset_metrics_match_the_golden_data() {
    let spec = SimSpec::paper();
    let mut got = serde_json::Map::new();
    for scheme in [Scheme::AfxdoAdp, Scheme::Adpfrl, Scheme::Pid] {
        let m = simulate(&spec, scheme, |_| {}).expect("sim");
        got.insert(scheme.name().to_string(), json!(m));
    }
    let got = Value::Object(got);
    if std::env::var_os("FXTRACK_BLESS").is_some() {
        std::fs::write(
            golden_path(),
            serde_json::to_string_pretty(&got).expect("json") + "\n",
        )
        .expect("write golden");
    }
    let want: Value =
        serde_json::from_str(&std::fs::read_to_string(golden_path()).expect("golden file"))
            .expect("golden json");
    let mut errors = Vec::new();
    compare("", &got, &want, &mut errors);
    assert!(
        errors.is_empty(),
        "differs from tests/golden/sim_paper.json:\n{}",
        errors.join("\n")
    );
}
