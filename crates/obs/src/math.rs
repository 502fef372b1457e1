//! Small rigid-body helpers on MuJoCo's conventions (quaternions `w, x, y, z`).

/// Rotation matrix (row-major) of a unit quaternion.
pub fn quat_to_mat(q: [f64; 4]) -> [[f64; 3]; 3] {
    let [w, x, y, z] = q;
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// `Rᵀ v`: a world vector in the body frame.
pub fn to_body(r: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [
        r[0][0] * v[0] + r[1][0] * v[1] + r[2][0] * v[2],
        r[0][1] * v[0] + r[1][1] * v[1] + r[2][1] * v[2],
        r[0][2] * v[0] + r[1][2] * v[1] + r[2][2] * v[2],
    ]
}

/// `R v`: a body vector in the world frame.
pub fn to_world(r: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [
        r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
        r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
        r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2],
    ]
}

/// Roll, pitch, yaw (ZYX Euler angles) of a rotation matrix.
pub fn roll_pitch_yaw(r: &[[f64; 3]; 3]) -> [f64; 3] {
    let roll = r[2][1].atan2(r[2][2]);
    let pitch = (-r[2][0]).clamp(-1.0, 1.0).asin();
    let yaw = r[1][0].atan2(r[0][0]);
    [roll, pitch, yaw]
}

/// Quaternion of a rotation by `yaw` about world z.
pub fn yaw_quat(yaw: f64) -> [f64; 4] {
    let (s, c) = (0.5 * yaw).sin_cos();
    [c, 0.0, 0.0, s]
}

/// Rotates a planar world vector into a frame turned by `yaw`.
pub fn planar_to_yaw_frame(yaw: f64, v: [f64; 2]) -> [f64; 2] {
    let (s, c) = yaw.sin_cos();
    [c * v[0] + s * v[1], -s * v[0] + c * v[1]]
}

/// Wraps an angle into `[-π, π)`.
pub fn wrap_angle(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaw_quaternion_round_trips_through_euler() {
        let r = quat_to_mat(yaw_quat(0.7));
        let [roll, pitch, yaw] = roll_pitch_yaw(&r);
        assert!(roll.abs() < 1e-12 && pitch.abs() < 1e-12 && (yaw - 0.7).abs() < 1e-12);
        let v = to_world(&r, [1.0, 0.0, 0.0]);
        assert!((v[0] - 0.7f64.cos()).abs() < 1e-12 && (v[1] - 0.7f64.sin()).abs() < 1e-12);
        let b = to_body(&r, v);
        assert!((b[0] - 1.0).abs() < 1e-12 && b[1].abs() < 1e-12);
        let p = planar_to_yaw_frame(0.7, [v[0], v[1]]);
        assert!((p[0] - 1.0).abs() < 1e-12 && p[1].abs() < 1e-12);
        assert!((wrap_angle(3.0 * std::f64::consts::PI) + std::f64::consts::PI).abs() < 1e-12);
    }
}
