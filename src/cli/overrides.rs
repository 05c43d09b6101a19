//! `--set KEY=VALUE` overrides: any parameter by id (`FXT_ADP_C`), configuration key
//! (`critic.c`) or unambiguous short name (`c`, `dhat0`), checked like a PARAM_SET.

use crate::params::Settings;
use crate::params::table::{self, PARAMS, ParamDef};

/// A rejected override.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum OverrideError {
    /// Not of the form KEY=VALUE.
    #[error("--set {0:?}: expected KEY=VALUE")]
    Syntax(String),
    /// No parameter has that name.
    #[error(
        "--set {key}: no such parameter (use an id like FXT_ADP_C, a key like critic.c, or a short name like c)"
    )]
    Unknown {
        /// The name given.
        key: String,
    },
    /// The short name fits several parameters.
    #[error("--set {key}: ambiguous, could be {candidates}")]
    Ambiguous {
        /// The name given.
        key: String,
        /// The keys it matches.
        candidates: String,
    },
    /// The value is not valid for the parameter.
    #[error("--set {key}={value}: {reason}")]
    Value {
        /// The parameter key.
        key: String,
        /// The value given.
        value: String,
        /// Why.
        reason: String,
    },
}

/// Finds the parameter a name refers to.
pub fn resolve_key(name: &str) -> Result<(usize, &'static ParamDef), OverrideError> {
    if let Some(found) = table::lookup(name) {
        return Ok(found);
    }
    let suffix = format!(".{name}");
    let matches: Vec<(usize, &'static ParamDef)> = PARAMS
        .iter()
        .enumerate()
        .filter(|(_, d)| d.key.ends_with(&suffix))
        .collect();
    match matches.as_slice() {
        [one] => Ok(*one),
        [] => Err(OverrideError::Unknown {
            key: name.to_string(),
        }),
        many => Err(OverrideError::Ambiguous {
            key: name.to_string(),
            candidates: many
                .iter()
                .map(|(_, d)| d.key)
                .collect::<Vec<_>>()
                .join(", "),
        }),
    }
}

/// The table indices `KEY=VALUE` overrides name (the ones whose key resolves; the rest are
/// [`apply_overrides`]'s to refuse).
pub fn override_indices(overrides: &[String]) -> Vec<usize> {
    overrides
        .iter()
        .filter_map(|item| item.split_once('='))
        .filter_map(|(key, _)| resolve_key(key.trim()).ok())
        .map(|(index, _)| index)
        .collect()
}

/// Applies `KEY=VALUE` overrides in order, validating the result.
pub fn apply_overrides(settings: &mut Settings, overrides: &[String]) -> Result<(), OverrideError> {
    for item in overrides {
        let (key, value) = item
            .split_once('=')
            .ok_or_else(|| OverrideError::Syntax(item.clone()))?;
        let (index, def) = resolve_key(key.trim())?;
        let invalid = |reason: String| OverrideError::Value {
            key: def.key.to_string(),
            value: value.to_string(),
            reason,
        };
        let v = def
            .parse_text(value)
            .ok_or_else(|| invalid(format!("not a valid value (allowed: {})", def.allowed())))?;
        settings.set(index, v).map_err(|e| invalid(e.reason()))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_names_ids_and_keys() {
        assert_eq!(resolve_key("c").expect("c").1.key, "critic.c");
        assert_eq!(resolve_key("dhat0").expect("dhat0").1.key, "observer.dhat0");
        assert_eq!(resolve_key("FXT_OBS_K1").expect("id").1.key, "observer.k1");
        assert_eq!(resolve_key("observer.k1").expect("key").1.id, "FXT_OBS_K1");
        assert!(matches!(
            resolve_key("nonsense"),
            Err(OverrideError::Unknown { .. })
        ));
        // Every last key segment is unique today, so no short name is ambiguous yet.
    }

    #[test]
    fn values_are_validated() {
        let mut s = Settings::paper();
        apply_overrides(
            &mut s,
            &["c=5".into(), "dhat0=20".into(), "basis=quadratic".into()],
        )
        .expect("valid");
        assert_eq!(s.controller.critic.c, 5.0);
        assert_eq!(s.controller.observer.dhat0, 20.0);
        assert!(apply_overrides(&mut s, &["c=-1".into()]).is_err());
        assert!(apply_overrides(&mut s, &["c".into()]).is_err());
        assert!(apply_overrides(&mut s, &["basis=cubic".into()]).is_err());
    }
}
