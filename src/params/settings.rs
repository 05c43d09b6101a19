//! The validated settings snapshot the parameters describe: controller gains plus flight
//! behaviour, built from the table's defaults or a preset, and checked as a whole.

use crate::control::config::{ConfigError, ControllerConfig, PlantModel};
use crate::flight_settings::FlightSettings;

use super::table::{PARAMS, ParamDef, ValueError};

/// Flight settings before the table's defaults are written: every value one no default
/// has (NaN, zero counts, the non-default variants), so [`Settings::flight`] shows any field
/// the table fails to cover.
fn unset_flight() -> FlightSettings {
    let nan = f64::NAN;
    FlightSettings {
        stale_timeout: nan,
        invalid_limit: 0,
        max_position: nan,
        max_speed: nan,
        max_jump: nan,
        prestream: nan,
        retry_initial: nan,
        retry_max: nan,
        retry_attempts: 0,
        arm: true,
        takeoff_altitude: nan,
        blend_time: nan,
        end_action: crate::flight_settings::EndAction::Land,
        estimate_rate: nan,
        telemetry_rate: nan,
        dt_min: nan,
        dt_max: nan,
        divergence_error: nan,
        divergence_time: nan,
        divergence_floor: nan,
        divergence_action: crate::flight_settings::DivergenceAction::Pid,
        configure_autopilot: true,
    }
}

/// Everything a parameter can change: the controller's configuration and the flight
/// session's settings. Frame and model fields (`controller.model`, `controller.dt_max`) are
/// not parameters; they come from the preset.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    /// Control-law configuration.
    pub controller: ControllerConfig,
    /// Flight-session behaviour.
    pub flight: FlightSettings,
}

/// The built-in bases a configuration starts from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Preset {
    /// MAVLink flight: local NED, hardening on; the parameter table's defaults.
    #[default]
    Flight,
    /// The paper's simulation: z-up, gravity in the drift, every value of Case 1.
    Paper,
}

impl Preset {
    /// Every preset.
    pub const ALL: [Preset; 2] = [Preset::Flight, Preset::Paper];

    /// The configuration-file name, `flight` or `paper`.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Flight => "flight",
            Preset::Paper => "paper",
        }
    }

    /// Parses a configuration-file name.
    pub fn from_name(name: &str) -> Option<Preset> {
        Preset::ALL.into_iter().find(|p| p.name() == name)
    }

    /// The settings of this preset.
    pub fn settings(self) -> Settings {
        match self {
            Preset::Flight => Settings::flight(),
            Preset::Paper => Settings::paper(),
        }
    }
}

/// Why settings are not usable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SettingsError {
    /// One parameter's value is outside its type or range.
    #[error("{}: {error}; allowed {}", describe(*index), PARAMS.get(*index).map(ParamDef::allowed).unwrap_or_default())]
    Value {
        /// Table index of the parameter.
        index: usize,
        /// What is wrong.
        error: ValueError,
    },
    /// The controller refuses the combination.
    #[error("{0}")]
    Controller(ConfigError),
    /// A table index past the table (a caller's mistake).
    #[error("no parameter with index {0}")]
    NoSuchParam(usize),
    /// The flight settings contradict each other or the controller.
    #[error("{key}: {reason}")]
    Flight {
        /// The configuration key at fault.
        key: &'static str,
        /// Why.
        reason: &'static str,
    },
}

/// `ID (key)` of a table index, for messages.
fn describe(index: usize) -> String {
    PARAMS.get(index).map_or_else(
        || format!("parameter #{index}"),
        |d| format!("{} ({})", d.id, d.key),
    )
}

impl SettingsError {
    /// The table index of the parameter at fault, when there is one (a controller field such
    /// as `feedforward.kp` maps to its first parameter, `feedforward.kp_xy`; frame and model
    /// fields have none).
    pub fn index(&self) -> Option<usize> {
        let field = match self {
            SettingsError::Value { index, .. } => return Some(*index),
            SettingsError::NoSuchParam(_) => return None,
            SettingsError::Controller(e) => e.field,
            SettingsError::Flight { key, .. } => key,
        };
        PARAMS
            .iter()
            .position(|d| d.key == field)
            .or_else(|| PARAMS.iter().position(|d| d.key.starts_with(field)))
    }

    /// The parameter at fault, see [`SettingsError::index`].
    pub fn param(&self) -> Option<&'static ParamDef> {
        self.index().map(|i| &PARAMS[i])
    }

    /// A short reason without the parameter's name, for a STATUSTEXT.
    pub fn reason(&self) -> String {
        match self {
            SettingsError::Value { error, .. } => error.to_string(),
            SettingsError::NoSuchParam(_) => self.to_string(),
            SettingsError::Controller(e) => e.reason.to_owned(),
            SettingsError::Flight { reason, .. } => (*reason).to_owned(),
        }
    }
}

impl Settings {
    /// The flight preset, built from the parameter table's defaults (the single declaration
    /// of them). The fields that are not parameters are the flight frame
    /// ([`PlantModel::flight`]) and the paper preset's largest step; the table writes every
    /// other field over [`ControllerConfig::paper`] and `unset_flight` (a flight setting the
    /// table missed stays NaN and fails [`Settings::validate`]; the tests prove every field
    /// is covered).
    pub fn flight() -> Self {
        Self::with_table_defaults(Settings {
            controller: ControllerConfig {
                model: PlantModel::flight(),
                ..ControllerConfig::paper()
            },
            flight: unset_flight(),
        })
    }

    /// The paper preset: [`ControllerConfig::paper`] (z-up, gravity in the drift, literal
    /// feedforward, gaussian basis, exact sign, no bounds, no output limits) with the default
    /// flight settings (the table's).
    pub fn paper() -> Self {
        Settings {
            controller: ControllerConfig::paper(),
            flight: Settings::flight().flight,
        }
    }

    /// Every table default written over `base` (whose frame and model fields are kept).
    pub(crate) fn with_table_defaults(mut base: Settings) -> Settings {
        for def in &PARAMS {
            (def.write)(&mut base, def.default);
        }
        base
    }

    /// The value of parameter `index` (table order), in its unit; `None` past the table.
    pub fn value(&self, index: usize) -> Option<f64> {
        PARAMS.get(index).map(|d| (d.read)(self))
    }

    /// Checks every parameter's type and range, then [`ControllerConfig::validate`], then
    /// the flight settings against each other.
    pub fn validate(&self) -> Result<(), SettingsError> {
        for (index, def) in PARAMS.iter().enumerate() {
            def.check((def.read)(self))
                .map_err(|error| SettingsError::Value { index, error })?;
        }
        self.controller
            .validate()
            .map_err(SettingsError::Controller)?;
        let f = &self.flight;
        let flight = |ok: bool, key, reason| {
            if ok {
                Ok(())
            } else {
                Err(SettingsError::Flight { key, reason })
            }
        };
        flight(
            f.dt_min <= f.dt_max,
            "flight.dt_min",
            "must be <= flight.dt_max",
        )?;
        flight(
            f.dt_max <= self.controller.dt_max,
            "flight.dt_max",
            "must not exceed the controller's largest step",
        )?;
        flight(
            f.retry_initial <= f.retry_max,
            "flight.retry_initial",
            "must be <= flight.retry_max",
        )?;
        // A timeout shorter than the sample period would call every estimate stale.
        flight(
            f.stale_timeout * f.estimate_rate > 1.0,
            "flight.stale_timeout",
            "must exceed one estimate period",
        )?;
        // The growth watch starts below the bound that trips at once, or it never acts.
        flight(
            f.divergence_floor < f.divergence_error,
            "flight.divergence_floor",
            "must be < flight.divergence_error",
        )?;
        Ok(())
    }

    /// Writes one parameter after checking its type and range, then validates the result;
    /// `self` is unchanged on error.
    pub fn set(&mut self, index: usize, value: f64) -> Result<(), SettingsError> {
        let def = PARAMS.get(index).ok_or(SettingsError::NoSuchParam(index))?;
        def.check(value)
            .map_err(|error| SettingsError::Value { index, error })?;
        let mut next = *self;
        (def.write)(&mut next, value);
        next.validate()?;
        *self = next;
        Ok(())
    }

    /// The indices of the parameters whose values differ between `self` and `other`.
    pub fn differences<'a>(&'a self, other: &'a Settings) -> impl Iterator<Item = usize> + 'a {
        PARAMS
            .iter()
            .enumerate()
            .filter(|(_, d)| (d.read)(self) != (d.read)(other))
            .map(|(i, _)| i)
    }
}

impl Default for Settings {
    /// The flight preset.
    fn default() -> Self {
        Settings::flight()
    }
}

#[cfg(test)]
mod tests {
    use crate::control::config::{
        BasisKind, CriticGains, Feedforward, FeedforwardGains, LawKind, LearnerKind, Limits,
        ObserverGains, ObserverKind, PidGains,
    };
    use crate::control::types::{Vec3, Vec6};
    use crate::params::table;

    use super::*;

    /// Settings where every field a parameter should cover holds a value no table default
    /// has (NaN for reals, the other variant for enums and booleans); only the frame and
    /// model fields are real. Naming every field makes a new field fail to compile here
    /// until someone decides whether it is a parameter.
    fn poisoned() -> Settings {
        let nan = f64::NAN;
        Settings {
            controller: ControllerConfig {
                law: LawKind::Pid,
                feedforward: FeedforwardGains {
                    structure: Feedforward::Literal,
                    kp: Vec3::repeat(nan),
                    kv: Vec3::repeat(nan),
                },
                observer: ObserverGains {
                    kind: ObserverKind::Eso,
                    alpha: nan,
                    beta: nan,
                    k1: nan,
                    k2: nan,
                    l1: nan,
                    l2: nan,
                    mu1: nan,
                    mu2: nan,
                    r: nan,
                    eps: nan,
                    lambda_max: None,
                    dhat0: nan,
                    eso_w0: nan,
                    kf_pos_sd: nan,
                    kf_vel_sd: nan,
                    kf_jerk_psd: nan,
                    kf_delay: nan,
                    kf_act_lag: nan,
                    kf_act_delay: nan,
                    kf_act_delay_z: nan,
                    kf_lead: false,
                    kf_slew: nan,
                    kf_vb_sd: nan,
                    kf_vb_tau: nan,
                    kf_adapt: false,
                    kn_jerk_psd: nan,
                    kn_pos_sd: nan,
                    kn_vel_sd: nan,
                    kn_vb_sd: nan,
                    kn_vb_tau: nan,
                },
                critic: CriticGains {
                    learner: LearnerKind::Adp2,
                    basis: BasisKind::Gaussian,
                    q: Vec6::repeat(nan),
                    r: Vec3::repeat(nan),
                    y0: nan,
                    delta: nan,
                    c: nan,
                    gauss_width: nan,
                    gauss_span: nan,
                    warm_start: false,
                    adp2_ya: nan,
                    adp2_yc: nan,
                    w_max: nan,
                },
                pid: PidGains {
                    kp_pos: Vec3::repeat(nan),
                    kp_vel: Vec3::repeat(nan),
                    ki_vel: Vec3::repeat(nan),
                    kd_vel: Vec3::repeat(nan),
                    int_max: nan,
                    d_cutoff_hz: nan,
                },
                limits: Limits {
                    enabled: false,
                    a_h_max: nan,
                    a_up_max: nan,
                    a_down_max: nan,
                    tilt_max: nan,
                    jerk_max: nan,
                },
                // Not a parameter: the autopilot's, read at connect.
                actuation: crate::control::actuation::Actuation::ideal(),
                model: PlantModel::flight(),
                dt_max: ControllerConfig::paper().dt_max,
            },
            flight: unset_flight(),
        }
    }

    #[test]
    fn the_table_covers_every_field_of_the_flight_preset() {
        // The table is the only declaration of the defaults: written over values no default
        // has, it must give the flight preset exactly. PartialEq on f64 fails on any NaN left
        // over, so this proves every field is covered by some parameter. (That the values
        // themselves stay put is config/default.toml's test.)
        let built = Settings::with_table_defaults(poisoned());
        assert_eq!(built, Settings::flight());
        assert_eq!(Settings::flight().controller.model, PlantModel::flight());
        Settings::flight().validate().expect("no NaN left over");
    }

    #[test]
    fn presets_validate() {
        Settings::flight().validate().expect("flight");
        Settings::paper().validate().expect("paper");
    }

    #[test]
    fn validation_covers_ranges_controller_and_flight() {
        let mut s = Settings::flight();
        s.controller.observer.k1 = 5000.0;
        let err = s.validate().expect_err("k1 too big");
        assert_eq!(err.param().map(|d| d.id), Some("FXT_OBS_K1"));

        let mut s = Settings::flight();
        s.controller.limits.a_down_max = 9.9;
        let err = s.validate().expect_err("a_down >= gravity");
        assert!(matches!(err, SettingsError::Controller(_)));
        assert_eq!(err.param().map(|d| d.id), Some("FXT_LIM_A_DOWN"));

        let mut s = Settings::flight();
        s.controller.feedforward.kp = Vec3::zeros();
        let err = s.validate().expect_err("kp = 0 with pd");
        assert_eq!(err.param().map(|d| d.id), Some("FXT_FF_KP_XY"));

        let mut s = Settings::flight();
        s.flight.dt_min = 0.05;
        s.flight.dt_max = 0.01;
        let err = s.validate().expect_err("dt_min > dt_max");
        assert_eq!(err.param().map(|d| d.id), Some("FXT_DT_MIN"));

        let mut s = Settings::flight();
        s.flight.stale_timeout = 0.01;
        s.flight.estimate_rate = 50.0;
        assert_eq!(
            s.validate().expect_err("stale").param().map(|d| d.id),
            Some("FXT_FS_STALE_T")
        );
    }

    #[test]
    fn set_is_all_or_nothing() {
        let mut s = Settings::flight();
        let (k1, _) = table::by_id("FXT_OBS_K1").expect("k1");
        s.set(k1, 20.0).expect("in range");
        assert_eq!(s.controller.observer.k1, 20.0);
        let before = s;
        assert!(s.set(k1, 2000.0).is_err());
        let (down, _) = table::by_id("FXT_LIM_A_DOWN").expect("down");
        assert!(s.set(down, 15.0).is_err());
        assert_eq!(
            s.set(PARAMS.len(), 1.0),
            Err(SettingsError::NoSuchParam(PARAMS.len()))
        );
        assert_eq!(s, before);
        assert_eq!(s.differences(&Settings::flight()).collect::<Vec<_>>(), [k1]);
    }
}
