//! The synthetic room both evaluation benches use: a 6 × 5 × 2.8 m box room with a box object.

use retrofit_core::Vec3;

pub const ROOM: [f64; 3] = [6.0, 5.0, 2.8];
pub const BOX_LO: [f64; 3] = [3.5, 1.0, 0.0];
pub const BOX_HI: [f64; 3] = [4.5, 2.2, 0.9];

/// Distance along `d` from `o` (inside the room) to the first surface.
pub fn cast(o: &Vec3, d: &Vec3) -> f64 {
    let mut t = f64::INFINITY;
    for k in 0..3 {
        if d[k] > 1e-12 {
            t = t.min((ROOM[k] - o[k]) / d[k]);
        } else if d[k] < -1e-12 {
            t = t.min(-o[k] / d[k]);
        }
    }
    // slab test against the box object
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for k in 0..3 {
        if d[k].abs() < 1e-12 {
            if o[k] < BOX_LO[k] || o[k] > BOX_HI[k] {
                return t;
            }
            continue;
        }
        let a = (BOX_LO[k] - o[k]) / d[k];
        let b = (BOX_HI[k] - o[k]) / d[k];
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
    }
    if t0 <= t1 && t0 > 0.0 { t.min(t0) } else { t }
}
