//! The simulator's realism models (NOISE_SPEC.md): estimate noise (white, Gauss-Markov,
//! random-walk drift), estimate delay, actuation lag, link latency and loss, mass/thrust
//! mismatch, constant wind and Dryden gusts. Every model is off by default, and with every
//! model off `fxtrack sim` computes exactly what it computed before they existed.
//!
//! The options have one spelling for `fxtrack sim` (`--pos-noise 0.02`) and for sweep
//! scenarios (`pos-noise=0.02`): [`Realism::set`] parses both.

use crate::control::types::Vec3;

use super::rng::Stream;

/// Every realism option of one run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Realism {
    /// White position-estimate noise, std per axis, m.
    pub pos_noise: f64,
    /// White velocity-estimate noise, std per axis, m/s.
    pub vel_noise: f64,
    /// Gauss-Markov position-estimate error `(sigma m, tau s)`.
    pub pos_gm: Option<(f64, f64)>,
    /// Gauss-Markov velocity-estimate error `(sigma m/s, tau s)`.
    pub vel_gm: Option<(f64, f64)>,
    /// Random-walk position drift, m per sqrt(s).
    pub pos_drift: f64,
    /// Estimate output delay, s.
    pub est_delay: f64,
    /// Time constant of the first-order lag of the applied acceleration, s (0 = none).
    pub lag: f64,
    /// One-way link latency, ms (estimates and setpoints alike).
    pub latency_ms: f64,
    /// Probability that a datagram (estimate or setpoint) is lost.
    pub drop: f64,
    /// True mass over nominal mass.
    pub mass_scale: f64,
    /// Mean wind velocity, m/s, north-east-down.
    pub wind: Vec3,
    /// Dryden vertical gust intensity, m/s (0 = no gusts).
    pub gust: f64,
    /// Wind drag coefficient, N per m/s.
    pub wind_drag: f64,
    /// Estimate rate, Hz (`None`: one estimate per integration step).
    pub rate: Option<f64>,
    /// The plant's linear drag `Pi` per axis, 1/s (`None`: the scenario's own, 0.01; PX4 SIH
    /// flies with about 1, measured on its recorded step and chirp responses).
    pub drag: Option<f64>,
    /// Whether the paper's external force acts (off: only drag and wind disturb the vehicle,
    /// as in an autopilot's SITL).
    pub force: bool,
    /// Horizontal actuation dead time, s: the x and y of a setpoint act this long after it
    /// reaches the vehicle, z at once (PX4 SIH: 0.12 s; the stub's PX4 personality).
    pub dead_time_xy: f64,
}

impl Default for Realism {
    fn default() -> Self {
        Self {
            pos_noise: 0.0,
            vel_noise: 0.0,
            pos_gm: None,
            vel_gm: None,
            pos_drift: 0.0,
            est_delay: 0.0,
            lag: 0.0,
            latency_ms: 0.0,
            drop: 0.0,
            mass_scale: 1.0,
            wind: Vec3::zeros(),
            gust: 0.0,
            wind_drag: 0.5,
            rate: None,
            drag: None,
            force: true,
            dead_time_xy: 0.0,
        }
    }
}

/// A realism option that could not be parsed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{key}={value}: {reason}")]
pub struct RealismError {
    /// The option.
    pub key: String,
    /// The value given.
    pub value: String,
    /// Why it was refused.
    pub reason: String,
}

/// The option names [`Realism::set`] knows, in help order.
pub const KEYS: [&str; 17] = [
    "pos-noise",
    "vel-noise",
    "pos-gm",
    "vel-gm",
    "pos-drift",
    "est-delay",
    "lag",
    "latency-ms",
    "drop",
    "mass-scale",
    "wind",
    "gust",
    "wind-drag",
    "rate",
    "drag",
    "force",
    "dead-time-xy",
];

fn numbers(value: &str, n: usize) -> Result<Vec<f64>, String> {
    let parts: Vec<&str> = value.split(',').map(str::trim).collect();
    if parts.len() != n {
        return Err(format!(
            "expected {n} comma-separated number{}",
            if n == 1 { "" } else { "s" }
        ));
    }
    parts
        .iter()
        .map(|p| match p.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(format!("{p:?} is not a finite number")),
        })
        .collect()
}

impl Realism {
    /// Sets option `key` (a name of [`KEYS`], with or without the leading `--`) from its
    /// command-line text.
    pub fn set(&mut self, key: &str, value: &str) -> Result<(), RealismError> {
        let key = key.trim().trim_start_matches("--");
        let err = |reason: String| RealismError {
            key: key.to_string(),
            value: value.to_string(),
            reason,
        };
        let one = || numbers(value, 1).map(|v| v[0]).map_err(err);
        let nonneg = |v: f64| {
            if v >= 0.0 {
                Ok(v)
            } else {
                Err(err("must be >= 0".into()))
            }
        };
        let gm = || -> Result<Option<(f64, f64)>, RealismError> {
            let v = numbers(value, 2).map_err(|r| err(format!("{r} (SIGMA,TAU)")))?;
            if v[0] < 0.0 || v[1] <= 0.0 {
                return Err(err("needs SIGMA >= 0 and TAU > 0".into()));
            }
            Ok((v[0] > 0.0).then_some((v[0], v[1])))
        };
        match key {
            "pos-noise" => self.pos_noise = nonneg(one()?)?,
            "vel-noise" => self.vel_noise = nonneg(one()?)?,
            "pos-gm" => self.pos_gm = gm()?,
            "vel-gm" => self.vel_gm = gm()?,
            "pos-drift" => self.pos_drift = nonneg(one()?)?,
            "est-delay" => self.est_delay = nonneg(one()?)?,
            "lag" => self.lag = nonneg(one()?)?,
            "latency-ms" => self.latency_ms = nonneg(one()?)?,
            "drop" => {
                let v = one()?;
                if !(0.0..1.0).contains(&v) {
                    return Err(err("must be in [0, 1)".into()));
                }
                self.drop = v;
            }
            "mass-scale" => {
                let v = one()?;
                if v <= 0.0 {
                    return Err(err("must be > 0".into()));
                }
                self.mass_scale = v;
            }
            "wind" => {
                let v = numbers(value, 3).map_err(|r| err(format!("{r} (N,E,D m/s)")))?;
                self.wind = Vec3::new(v[0], v[1], v[2]);
            }
            "gust" => self.gust = nonneg(one()?)?,
            "wind-drag" => self.wind_drag = nonneg(one()?)?,
            "drag" => self.drag = Some(nonneg(one()?)?),
            "dead-time-xy" => self.dead_time_xy = nonneg(one()?)?,
            "force" => {
                self.force = match value.trim() {
                    "on" | "1" | "true" => true,
                    "off" | "0" | "false" => false,
                    _ => return Err(err("expected on or off".into())),
                }
            }
            "rate" => {
                let v = one()?;
                if v <= 0.0 {
                    return Err(err("must be > 0".into()));
                }
                self.rate = Some(v);
            }
            _ => {
                return Err(RealismError {
                    key: key.to_string(),
                    value: value.to_string(),
                    reason: format!("unknown option; use one of {}", KEYS.join(", ")),
                });
            }
        }
        Ok(())
    }

    /// Applies a scenario string `key=value,key=value` (values with commas, such as
    /// `wind=3,0,0` or `pos-gm=0.1,2`, keep their commas: a part without `=` continues the
    /// previous value). `;` separates options too. Empty text or `nominal` changes nothing.
    pub fn apply_scenario(&mut self, text: &str) -> Result<(), RealismError> {
        let text = text.trim();
        if text.is_empty() || text == "nominal" {
            return Ok(());
        }
        let mut pairs: Vec<(String, String)> = Vec::new();
        for part in text.split([',', ';']).map(str::trim) {
            match part.split_once('=') {
                Some((k, v)) => pairs.push((k.trim().to_string(), v.trim().to_string())),
                None => match pairs.last_mut() {
                    Some((_, v)) if !part.is_empty() => {
                        v.push(',');
                        v.push_str(part);
                    }
                    _ => {
                        return Err(RealismError {
                            key: part.to_string(),
                            value: String::new(),
                            reason: format!("scenario {text:?}: expected KEY=VALUE"),
                        });
                    }
                },
            }
        }
        for (k, v) in pairs {
            self.set(&k, &v)?;
        }
        Ok(())
    }

    /// Whether any estimate-error model is on.
    pub fn noisy_estimate(&self) -> bool {
        self.pos_noise > 0.0
            || self.vel_noise > 0.0
            || self.pos_gm.is_some()
            || self.vel_gm.is_some()
            || self.pos_drift > 0.0
    }

    /// Whether the plant differs from the paper's (lag, mass mismatch, wind, gusts).
    pub fn plant_changed(&self) -> bool {
        self.lag > 0.0
            || self.mass_scale != 1.0
            || self.wind != Vec3::zeros()
            || self.gust > 0.0
            || self.drag.is_some()
            || !self.force
            || self.dead_time_xy > 0.0
    }
}

/// A per-axis first-order Gauss-Markov process (NOISE_SPEC.md, 2).
#[derive(Debug, Clone)]
struct GaussMarkov {
    sigma: f64,
    tau: f64,
    b: Option<Vec3>,
    stream: Stream,
}

impl GaussMarkov {
    fn next(&mut self, dt: f64) -> Vec3 {
        let (s, tau) = (self.sigma, self.tau);
        let stream = &mut self.stream;
        let b = match self.b {
            // b_0 ~ N(0, sigma^2): stationary from the start.
            None => Vec3::new(stream.normal(), stream.normal(), stream.normal()) * s,
            Some(b) => {
                let phi = (-dt / tau).exp();
                let k = s * (1.0 - phi * phi).sqrt();
                Vec3::new(
                    phi * b.x + k * stream.normal(),
                    phi * b.y + k * stream.normal(),
                    phi * b.z + k * stream.normal(),
                )
            }
        };
        self.b = Some(b);
        b
    }
}

fn normal3(stream: &mut Stream, sigma: f64) -> Vec3 {
    Vec3::new(stream.normal(), stream.normal(), stream.normal()) * sigma
}

/// The estimate-error models of one run, each with its own stream.
#[derive(Debug, Clone)]
pub struct EstimateNoise {
    pos_white: Option<(f64, Stream)>,
    vel_white: Option<(f64, Stream)>,
    pos_gm: Option<GaussMarkov>,
    vel_gm: Option<GaussMarkov>,
    drift: Option<(f64, Vec3, Stream)>,
    started: bool,
}

impl EstimateNoise {
    /// The models `r` enables, seeded from `seed`.
    pub fn new(r: &Realism, seed: u64) -> Self {
        let gm = |g: Option<(f64, f64)>, name| {
            g.map(|(sigma, tau)| GaussMarkov {
                sigma,
                tau,
                b: None,
                stream: Stream::new(seed, name),
            })
        };
        Self {
            pos_white: (r.pos_noise > 0.0).then(|| (r.pos_noise, Stream::new(seed, "pos-noise"))),
            vel_white: (r.vel_noise > 0.0).then(|| (r.vel_noise, Stream::new(seed, "vel-noise"))),
            pos_gm: gm(r.pos_gm, "pos-gm"),
            vel_gm: gm(r.vel_gm, "vel-gm"),
            drift: (r.pos_drift > 0.0)
                .then(|| (r.pos_drift, Vec3::zeros(), Stream::new(seed, "pos-drift"))),
            started: false,
        }
    }

    /// The errors `(position, velocity)` of the next estimate, `dt` after the previous one.
    pub fn next(&mut self, dt: f64) -> (Vec3, Vec3) {
        let first = !self.started;
        self.started = true;
        let mut ep = Vec3::zeros();
        let mut ev = Vec3::zeros();
        if let Some((s, stream)) = &mut self.pos_white {
            ep += normal3(stream, *s);
        }
        if let Some((s, stream)) = &mut self.vel_white {
            ev += normal3(stream, *s);
        }
        if let Some(g) = &mut self.pos_gm {
            ep += g.next(dt);
        }
        if let Some(g) = &mut self.vel_gm {
            ev += g.next(dt);
        }
        if let Some((s, d, stream)) = &mut self.drift {
            // d_0 = 0, then d_k = d_{k-1} + sigma sqrt(dt_k) w_k.
            if !first {
                *d += normal3(stream, *s * dt.max(0.0).sqrt());
            }
            ep += *d;
        }
        (ep, ev)
    }
}

/// Dryden turbulence (NOISE_SPEC.md, "Wind and gusts"), discretised exactly at a fixed
/// step: the longitudinal component is an exact AR(1), the lateral and vertical ones the
/// exact discretisation of their second-order shaping filters (transition matrix of the
/// double pole, process noise from the stationary covariance), scaled so that each
/// component's stationary std is its sigma.
#[derive(Debug, Clone)]
pub struct Dryden {
    u: (f64, f64, f64),
    lateral: [SecondOrder; 2],
    /// Unit vectors of u and v in the simulator's horizontal plane (x, y).
    dir_u: (f64, f64),
    stream: Stream,
}

/// One second-order Dryden component `(1 + sqrt(3) T s) / (1 + T s)^2`, `T = L / V`.
#[derive(Debug, Clone)]
struct SecondOrder {
    /// Transition matrix (row-major 2 x 2).
    a: [f64; 4],
    /// Lower Cholesky factor of the process noise (l11, l21, l22).
    l: (f64, f64, f64),
    /// Output row scaled to the component's sigma.
    c: (f64, f64),
    x: (f64, f64),
}

impl SecondOrder {
    fn new(sigma: f64, t: f64, h: f64, stream: &mut Stream) -> Self {
        // x1 = z, x2 = z', T^2 z'' + 2 T z' + z = n (unit-intensity white noise):
        // F = [0 1; -1/T^2 -2/T], G = [0; 1/T^2]. Stationary covariance (Lyapunov):
        // P11 = 1/(4 T), P12 = 0, P22 = 1/(4 T^3).
        let (p11, p22) = (1.0 / (4.0 * t), 1.0 / (4.0 * t * t * t));
        // The double pole -1/T: exp(F h) = e^(-h/T) (I + (F + I/T) h).
        let e = (-h / t).exp();
        let a = [
            e * (1.0 + h / t),
            e * h,
            e * (-h / (t * t)),
            e * (1.0 - h / t),
        ];
        // Q = P - A P A' (exact for a stationary linear process).
        let q11 = p11 - (a[0] * a[0] * p11 + a[1] * a[1] * p22);
        let q12 = -(a[0] * a[2] * p11 + a[1] * a[3] * p22);
        let q22 = p22 - (a[2] * a[2] * p11 + a[3] * a[3] * p22);
        let l11 = q11.max(0.0).sqrt();
        let l21 = if l11 > 0.0 { q12 / l11 } else { 0.0 };
        let l22 = (q22 - l21 * l21).max(0.0).sqrt();
        // y = z + sqrt(3) T z': Var = P11 + 3 T^2 P22 = 1/T.
        let scale = sigma * t.sqrt();
        let c = (scale, scale * 3f64.sqrt() * t);
        // Start in the stationary distribution.
        let x = (p11.sqrt() * stream.normal(), p22.sqrt() * stream.normal());
        Self {
            a,
            l: (l11, l21, l22),
            c,
            x,
        }
    }

    fn output(&self) -> f64 {
        self.c.0 * self.x.0 + self.c.1 * self.x.1
    }

    fn advance(&mut self, stream: &mut Stream) {
        let (w1, w2) = (stream.normal(), stream.normal());
        let (x1, x2) = self.x;
        let a = &self.a;
        self.x = (
            a[0] * x1 + a[1] * x2 + self.l.0 * w1,
            a[2] * x1 + a[3] * x2 + self.l.1 * w1 + self.l.2 * w2,
        );
    }
}

impl Dryden {
    /// Turbulence of vertical intensity `sigma_w` m/s at height `height` m (at least 3 m),
    /// mean wind `wind` (its horizontal direction sets u), stepped every `h` s.
    pub fn new(sigma_w: f64, height: f64, wind: Vec3, h: f64, seed: u64) -> Self {
        let mut stream = Stream::new(seed, "gust");
        let h_ft = height.max(3.0) / 0.3048;
        let k = 0.177 + 0.000823 * h_ft;
        let sigma_uv = sigma_w / k.powf(0.4);
        let l_w = h_ft * 0.3048;
        let l_uv = h_ft / k.powf(1.2) * 0.3048;
        let airspeed = wind.norm().max(1.0);
        let (tu, tv) = (l_uv / airspeed, l_w / airspeed);
        let phi = (-h / tu).exp();
        let u = (
            phi,
            sigma_uv * (1.0 - phi * phi).sqrt(),
            sigma_uv * stream.normal(),
        );
        let lateral = [
            SecondOrder::new(sigma_uv, tu, h, &mut stream),
            SecondOrder::new(sigma_w, tv, h, &mut stream),
        ];
        let horizontal = (wind.x * wind.x + wind.y * wind.y).sqrt();
        let dir_u = if horizontal > 0.0 {
            (wind.x / horizontal, wind.y / horizontal)
        } else {
            (1.0, 0.0)
        };
        Self {
            u,
            lateral,
            dir_u,
            stream,
        }
    }

    /// The gust velocity now, m/s, north-east-down.
    pub fn velocity(&self) -> Vec3 {
        let (gu, gv, gw) = (self.u.2, self.lateral[0].output(), self.lateral[1].output());
        let (cu, su) = self.dir_u;
        // v is horizontal, 90 degrees clockwise (seen from above) from u.
        Vec3::new(cu * gu - su * gv, su * gu + cu * gv, gw)
    }

    /// Advances by one step.
    pub fn advance(&mut self) {
        let (phi, k, x) = self.u;
        self.u.2 = phi * x + k * self.stream.normal();
        for c in &mut self.lateral {
            c.advance(&mut self.stream);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stats(xs: &[f64]) -> (f64, f64) {
        let n = xs.len() as f64;
        let m = xs.iter().sum::<f64>() / n;
        (
            m,
            (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n).sqrt(),
        )
    }

    #[test]
    fn scenario_strings_parse_with_commas_inside_values_and_refuse_bad_input() {
        let mut r = Realism::default();
        r.apply_scenario("pos-noise=0.02,vel-gm=0.1,2,wind=3,0,-1;lag=0.15")
            .expect("parses");
        assert_eq!(r.pos_noise, 0.02);
        assert_eq!(r.vel_gm, Some((0.1, 2.0)));
        assert_eq!(r.wind, Vec3::new(3.0, 0.0, -1.0));
        assert_eq!(r.lag, 0.15);
        for bad in [
            "pos-noise=-1",
            "lag",
            "drop=1",
            "wind=1,2",
            "pos-gm=0.1,0",
            "bogus=1",
            "rate=0",
            "mass-scale=nan",
        ] {
            let e = Realism::default().apply_scenario(bad);
            assert!(e.is_err(), "{bad} accepted");
        }
        let mut r = Realism::default();
        r.apply_scenario("nominal").expect("nominal");
        assert_eq!(r, Realism::default());
    }

    #[test]
    fn gauss_markov_and_drift_follow_their_definitions() {
        let r = Realism {
            pos_gm: Some((0.3, 0.5)),
            pos_drift: 0.2,
            ..Realism::default()
        };
        // Many independent runs of 50 samples 0.1 s apart: the GM part is stationary with
        // std 0.3 and lag-1 correlation exp(-0.1/0.5); the drift has variance 0.04 t.
        let runs = 4000;
        let (mut last, mut first, mut prod, mut sq) = (Vec::new(), Vec::new(), 0.0, 0.0);
        for seed in 0..runs {
            let mut gm_only = EstimateNoise::new(
                &Realism {
                    pos_drift: 0.0,
                    ..r
                },
                seed,
            );
            let mut both = EstimateNoise::new(&r, seed);
            let mut prev = None;
            for k in 0..50 {
                let g = gm_only.next(0.1).0.x;
                let p = both.next(0.1).0.x;
                if k == 0 {
                    first.push(g);
                    assert_eq!(g, p, "drift starts at 0");
                }
                if let Some(q) = prev {
                    prod += g * q;
                    sq += q * q;
                }
                prev = Some(g);
                if k == 49 {
                    // 49 drift steps of 0.1 s.
                    last.push(p - g);
                }
            }
        }
        let (_, s0) = stats(&first);
        assert!((s0 - 0.3).abs() < 0.02, "stationary std at start {s0}");
        let rho = prod / sq;
        assert!(
            (rho - (-0.2f64).exp()).abs() < 0.02,
            "lag-1 correlation {rho}"
        );
        let (_, sd) = stats(&last);
        let want = 0.2 * 4.9f64.sqrt();
        assert!(
            (sd - want).abs() < 0.05 * want,
            "drift std {sd}, want {want}"
        );
    }

    #[test]
    fn dryden_components_have_their_sigmas() {
        // At 3 m: sigma_u = sigma_v = sigma_w / 0.18507^0.4 = 1.963 sigma_w.
        let sigma_w = 1.0;
        let mut g = Dryden::new(sigma_w, 3.0, Vec3::new(0.0, 5.0, 0.0), 0.01, 3);
        let n = 400_000;
        let (mut u, mut v, mut w) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..n {
            let x = g.velocity();
            // Wind from the east: u along +y, v along -x.
            u.push(x.y);
            v.push(-x.x);
            w.push(x.z);
            g.advance();
        }
        let k = (0.177f64 + 0.000823 * 3.0 / 0.3048).powf(0.4);
        for (name, xs, want) in [
            ("u", &u, sigma_w / k),
            ("v", &v, sigma_w / k),
            ("w", &w, sigma_w),
        ] {
            let (_, s) = stats(xs);
            // 4000 s of a process with a correlation time below 1 s: a few % of noise.
            assert!(
                (s - want).abs() < 0.08 * want,
                "{name}: std {s}, want {want}"
            );
        }
    }
}
