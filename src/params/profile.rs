//! Per-autopilot defaults: the parameter values fxtrack flies with on each autopilot family
//! unless the user chose a value, measured on that autopilot's own SITL (see
//! `docs/real-autopilots.md`).
//!
//! The table's defaults suit an autopilot that flies an acceleration setpoint as given, with a
//! clean estimate (the SITL stub's idealised vehicle). Real autopilots do not:
//!
//! - **ArduCopter** shapes the command at its jerk limit and then lags it. fxtrack keeps its
//!   command inside that limit (the actuation model, [`crate::control::actuation`]); within
//!   it, a lower disturbance-rate intensity (the observer changes its estimate no faster than
//!   the shaped command can follow) and stiffer horizontal feedback track the reference best.
//! - **PX4** flies the setpoint directly but on an estimate that wanders by tenths of a metre
//!   (SIH's default sensor noise): the observer must not read the wander as a disturbance.
//!
//! A parameter set in the parameter file or with `--set` keeps its value, even when it is the
//! table's default; of the others (a configuration file's values among them: the documented
//! `config/default.toml` lists every default), only a value still equal to the table's
//! default is replaced. The
//! profile is applied once, when the autopilot is identified, and never persisted.

use super::settings::Settings;
use super::table::by_id;
use crate::link::messages::AutopilotKind;

/// The defaults for ArduCopter (GUIDED, GUID_OPTIONS 48), by parameter id.
pub const ARDUPILOT: &[(&str, f64)] = &[
    ("FXT_KF_JERK_PSD", 5.0),
    ("FXT_FF_KP_XY", 2.0),
    ("FXT_FF_KV_XY", 2.0),
];

/// The defaults for PX4 (OFFBOARD): PX4 SIH answers an acceleration setpoint after a dead
/// time of about 0.12 s and then with a 0.06 s lag (fitted to the recorded step and chirp
/// responses in tests/fixtures/real-traces/px4). Modelled as a lag alone (0.15 s), the
/// missing dead time made the loop oscillate at 1.1-1.35 Hz. The vertical response has the
/// lag alone, so `FXT_KF_ACT_DLY_Z` keeps its default 0.
pub const PX4: &[(&str, f64)] = &[("FXT_KF_ACT_LAG", 0.06), ("FXT_KF_ACT_DELAY", 0.12)];

/// The profile of an autopilot family.
pub fn for_autopilot(kind: AutopilotKind) -> &'static [(&'static str, f64)] {
    match kind {
        AutopilotKind::ArduPilot => ARDUPILOT,
        AutopilotKind::Px4 => PX4,
        AutopilotKind::Invalid | AutopilotKind::Other(_) => &[],
    }
}

/// `settings` with `profile` applied to every parameter still at its table default and not
/// among `chosen` (table indices of the parameters the user set), and what was changed (id,
/// new value). A value the settings would refuse is skipped (the profile is data: its own
/// test checks every entry).
pub fn apply(
    settings: &Settings,
    profile: &[(&'static str, f64)],
    chosen: &[usize],
) -> (Settings, Vec<(&'static str, f64)>) {
    let defaults = Settings::flight();
    let mut out = *settings;
    let mut changed = Vec::new();
    for &(id, value) in profile {
        let Some((index, _)) = by_id(id) else {
            continue;
        };
        if chosen.contains(&index)
            || out.value(index) != defaults.value(index)
            || out.value(index) == Some(value)
        {
            continue;
        }
        if out.set(index, value).is_ok() {
            changed.push((id, value));
        }
    }
    (out, changed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_profile_entry_is_a_valid_parameter_value() {
        for kind in [AutopilotKind::ArduPilot, AutopilotKind::Px4] {
            for &(id, value) in for_autopilot(kind) {
                let (index, def) = by_id(id).unwrap_or_else(|| panic!("{id} is no parameter"));
                def.check(value)
                    .unwrap_or_else(|e| panic!("{id} = {value}: {e:?}"));
                let mut s = Settings::flight();
                s.set(index, value)
                    .unwrap_or_else(|e| panic!("{id} = {value}: {e:?}"));
            }
        }
    }

    #[test]
    fn the_profile_replaces_defaults_and_keeps_what_the_user_chose() {
        let profile: &[(&str, f64)] = &[("FXT_KF_JERK_PSD", 5.0), ("FXT_FF_KP_XY", 2.0)];
        let (s, changed) = apply(&Settings::flight(), profile, &[]);
        assert_eq!(
            changed,
            vec![("FXT_KF_JERK_PSD", 5.0), ("FXT_FF_KP_XY", 2.0)]
        );
        assert_eq!(s.controller.observer.kf_jerk_psd, 5.0);
        assert_eq!(s.controller.feedforward.kp.x, 2.0);
        // A user's own value stays.
        let mut mine = Settings::flight();
        let (kp, _) = by_id("FXT_FF_KP_XY").expect("parameter");
        mine.set(kp, 1.5).expect("valid");
        let (s, changed) = apply(&mine, profile, &[]);
        assert_eq!(changed, vec![("FXT_KF_JERK_PSD", 5.0)]);
        assert_eq!(s.controller.feedforward.kp.x, 1.5);
        // Applying twice changes nothing more.
        let (again, changed) = apply(&s, profile, &[]);
        assert!(changed.is_empty());
        assert_eq!(again, s);
        // A parameter the user set keeps its value even when it is the table's default.
        let (psd, _) = by_id("FXT_KF_JERK_PSD").expect("parameter");
        let (s, changed) = apply(&Settings::flight(), profile, &[psd]);
        assert_eq!(changed, vec![("FXT_FF_KP_XY", 2.0)]);
        assert_eq!(s.controller.observer.kf_jerk_psd, 30.0);
        // Unknown ids and refused values are skipped.
        let odd: &[(&str, f64)] = &[("FXT_NO_SUCH", 1.0), ("FXT_KF_JERK_PSD", -1.0)];
        let (s, changed) = apply(&Settings::flight(), odd, &[]);
        assert!(changed.is_empty());
        assert_eq!(s, Settings::flight());
    }
}
