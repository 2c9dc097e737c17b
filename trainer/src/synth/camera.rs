//! The generator's pinhole camera: on the ground, level, pitched up.
//!
//! World axes: x east, y north, z up; the camera sits at the origin looking
//! north, tilted up by `pitch`. Camera axes follow the image: X right, Y
//! down, Z forward, so a camera point projects to `(fx·X/Z + cx, fy·Y/Z + cy)`.

use dronedar_core::geometry::Intrinsics;

pub type Vec3 = [f64; 3];

pub fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

pub fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub fn scale(a: Vec3, s: f64) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

pub fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

pub fn normalize(a: Vec3) -> Vec3 {
    let n = dot(a, a).sqrt();
    if n > 0.0 { scale(a, 1.0 / n) } else { a }
}

/// A pinhole camera with square pixels and the principal point at the centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub width: u32,
    pub height: u32,
    pub focal_px: f64,
    /// Upward tilt of the optical axis, radians.
    pub pitch: f64,
}

impl Camera {
    /// Intrinsics from the horizontal field of view.
    pub fn from_hfov(width: u32, height: u32, hfov_deg: f64, pitch: f64) -> Self {
        let focal_px = crate::pinhole::focal_from_hfov(width, hfov_deg);
        Self {
            width,
            height,
            focal_px,
            pitch,
        }
    }

    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics {
            fx: self.focal_px,
            fy: self.focal_px,
            cx: f64::from(self.width) / 2.0,
            cy: f64::from(self.height) / 2.0,
        }
    }

    /// World → camera coordinates.
    pub fn to_camera(&self, p: Vec3) -> Vec3 {
        let (s, c) = self.pitch.sin_cos();
        let forward = [0.0, c, s];
        let down = [0.0, s, -c];
        [p[0], dot(p, down), dot(p, forward)]
    }

    /// Camera → world coordinates (the inverse rotation).
    pub fn to_world(&self, q: Vec3) -> Vec3 {
        let (s, c) = self.pitch.sin_cos();
        [q[0], q[1] * s + q[2] * c, -q[1] * c + q[2] * s]
    }

    /// Image position of a camera-space point (`None` behind the camera).
    pub fn project(&self, q: Vec3) -> Option<(f64, f64)> {
        if q[2] <= 1e-6 {
            return None;
        }
        let k = self.intrinsics();
        Some((k.fx * q[0] / q[2] + k.cx, k.fy * q[1] / q[2] + k.cy))
    }

    /// The camera-space point at distance `range` along pixel `(u, v)`'s ray.
    pub fn unproject(&self, u: f64, v: f64, range: f64) -> Vec3 {
        let k = self.intrinsics();
        let ray = normalize([(u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0]);
        scale(ray, range)
    }

    /// Elevation above the horizon of pixel row `v` on the centre column, radians.
    pub fn elevation_of_row(&self, v: f64) -> f64 {
        self.pitch - ((v - f64::from(self.height) / 2.0) / self.focal_px).atan()
    }

    /// The image row of the horizon (may lie outside the frame).
    pub fn horizon_row(&self) -> f64 {
        f64::from(self.height) / 2.0 + self.focal_px * self.pitch.tan()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_round_trips_and_horizon_is_level() {
        let cam = Camera::from_hfov(1920, 1080, 90.0, 10f64.to_radians());
        assert!((cam.focal_px - 960.0).abs() < 1e-9);
        let q = cam.unproject(300.0, 200.0, 50.0);
        let (u, v) = cam.project(q).unwrap();
        assert!((u - 300.0).abs() < 1e-9 && (v - 200.0).abs() < 1e-9);
        assert!((dot(q, q).sqrt() - 50.0).abs() < 1e-9);
        let w = cam.to_world(q);
        assert!(
            cam.to_camera(w)
                .iter()
                .zip(q)
                .all(|(a, b)| (a - b).abs() < 1e-9)
        );
        // A far point at zero height projects onto the horizon row.
        let far = cam.to_camera([0.0, 1e7, 0.0]);
        let (_, v) = cam.project(far).unwrap();
        assert!((v - cam.horizon_row()).abs() < 1e-3);
        assert!(cam.elevation_of_row(cam.horizon_row()).abs() < 1e-9);
    }
}
