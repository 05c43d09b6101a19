//! The feedforward `u_f` (spec "Feedforward") and the known drift `f0_v` it cancels.

use super::config::{Feedforward, FeedforwardGains, PlantModel, VerticalAxis};
use super::types::{Reference, StateEstimate, Vec3, Vec6};

/// The unit vector that points up in the model's frame.
pub fn up(model: &PlantModel) -> Vec3 {
    match model.vertical {
        VerticalAxis::ZUp => Vec3::new(0.0, 0.0, 1.0),
        VerticalAxis::ZDown => Vec3::new(0.0, 0.0, -1.0),
    }
}

/// Known drift of the velocity rows, `f0_v = -g_drift up - Pi v` (gravity only in the
/// paper's simulation; `Pi` only when drag is treated as known).
pub fn drift(model: &PlantModel, x: &StateEstimate) -> Vec3 {
    -model.gravity_in_drift * up(model) - model.known_drag.component_mul(&x.v)
}

/// The tracking error `e = [p - p_d; v - v_d]`.
pub fn error(x: &StateEstimate, r: &Reference) -> Vec6 {
    let ep = x.p - r.p;
    let ev = x.v - r.v;
    Vec6::new(ep[0], ep[1], ep[2], ev[0], ev[1], ev[2])
}

/// `u_f = a_d - f0_v - K_v e_v` (`literal`, Sec. 3.1) or `a_d - f0_v - K_p e_p - K_v e_v`
/// (`pd`).
pub fn feedforward(g: &FeedforwardGains, f0_v: &Vec3, r: &Reference, e: &Vec6) -> Vec3 {
    let ep = e.fixed_rows::<3>(0);
    let ev = e.fixed_rows::<3>(3);
    let mut u = r.a - f0_v - g.kv.component_mul(&ev);
    if g.structure == Feedforward::Pd {
        u -= g.kp.component_mul(&ep);
    }
    u
}
