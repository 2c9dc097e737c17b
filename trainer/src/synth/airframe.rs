//! The drone models' building blocks: multirotors built from boxes (body,
//! arms, motors, legs) and rotor discs, so that a model's silhouette follows
//! from its 3-D geometry at any attitude, and the original generator's
//! catalogue ([`AIRFRAMES`], 0.26–0.60 m). Each model has its own shape and
//! colours, so appearance carries size information as it does in real
//! footage. The airframe classes and their models (winged ones in `wing`)
//! are in `drone`.

use super::camera::{Vec3, add, cross, normalize, sub};

/// Surface pattern of a part, evaluated at the body-frame point a sample
/// sees (so stripes stay on the body as it turns).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Skin {
    Plain,
    /// Dark bands across the body's x axis.
    Stripes {
        period_m: f64,
        dark: f32,
    },
    /// Three-tone blotches from a sum of sines.
    Camo {
        scale_m: f64,
        phase: [f64; 3],
    },
}

impl Skin {
    /// Brightness multiplier at body point `p`.
    pub fn tone(&self, p: Vec3) -> f32 {
        match *self {
            Skin::Plain => 1.0,
            Skin::Stripes { period_m, dark } => {
                if (p[0] / period_m).rem_euclid(1.0) < 0.5 {
                    1.0 - dark
                } else {
                    1.0
                }
            }
            Skin::Camo { scale_m, phase } => {
                let q = p.map(|v| v / scale_m);
                let v = (q[0] + phase[0]).sin() * (q[1] * 1.3 + phase[1]).sin()
                    + 0.6 * (q[2] * 1.7 + q[0] * 0.8 + phase[2]).sin();
                if v > 0.35 {
                    0.45
                } else if v < -0.35 {
                    1.35
                } else {
                    0.85
                }
            }
        }
    }
}

/// A triangle in the airframe's body frame (x forward, y left, z up), metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tri {
    pub v: [Vec3; 3],
    pub colour: [f32; 3],
    /// 1 for solid parts; below 1 for the blur disc of a spinning rotor.
    pub alpha: f32,
    pub skin: Skin,
}

/// One catalogue entry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Airframe {
    pub name: &'static str,
    pub arms: u32,
    /// Body centre to motor axis.
    pub arm_m: f64,
    pub rotor_radius_m: f64,
    /// Body box, length × width × height.
    pub body_m: Vec3,
    pub arm_thickness_m: f64,
    pub legs: bool,
    /// Two rotors on each arm, one above and one below (an X8 on four arms).
    pub coaxial: bool,
    pub body_colour: [f32; 3],
    pub arm_colour: [f32; 3],
}

impl Airframe {
    /// Tip-to-tip span over the rotors: what a pinhole range estimate divides by.
    pub fn span_m(&self) -> f64 {
        2.0 * (self.arm_m + self.rotor_radius_m)
    }

    /// The mesh: solid triangles first, rotor discs last (they are blended).
    pub fn mesh(&self) -> Vec<Tri> {
        self.mesh_with(Skin::Plain)
    }

    /// The mesh with `skin` on the body and arms.
    pub fn mesh_with(&self, skin: Skin) -> Vec<Tri> {
        let mut tris = Vec::new();
        let [bl, bw, bh] = self.body_m;
        cuboid(
            &mut tris,
            [0.0, 0.0, 0.0],
            [bl, bw, bh],
            0.0,
            self.body_colour,
        );
        let t = self.arm_thickness_m;
        let offset = if self.arms == 4 {
            std::f64::consts::FRAC_PI_4
        } else {
            0.0
        };
        let mut motors = Vec::new();
        for i in 0..self.arms {
            let a = offset + f64::from(i) * std::f64::consts::TAU / f64::from(self.arms);
            let (s, c) = a.sin_cos();
            let mid = [c * self.arm_m / 2.0, s * self.arm_m / 2.0, bh * 0.2];
            cuboid(&mut tris, mid, [self.arm_m, t, t], a, self.arm_colour);
            let motor = [c * self.arm_m, s * self.arm_m, bh * 0.2 + t];
            cuboid(
                &mut tris,
                motor,
                [t * 1.6, t * 1.6, t * 2.0],
                a,
                [0.08, 0.08, 0.09],
            );
            motors.push((motor, a, 1.2));
            if self.coaxial {
                let lower = [motor[0], motor[1], bh * 0.2 - t];
                cuboid(
                    &mut tris,
                    lower,
                    [t * 1.6, t * 1.6, t * 2.0],
                    a,
                    [0.08, 0.08, 0.09],
                );
                motors.push((lower, a, -1.2));
            }
        }
        if self.legs {
            for side in [-1.0, 1.0] {
                let leg = [0.0, side * bw * 0.45, -bh * 1.1];
                cuboid(
                    &mut tris,
                    leg,
                    [bl * 1.1, t * 0.6, bh * 1.2],
                    0.0,
                    [0.85, 0.85, 0.85],
                );
            }
        }
        for t in &mut tris {
            t.skin = skin;
        }
        for (m, a, above) in motors {
            disc(
                &mut tris,
                add(m, [0.0, 0.0, t * above]),
                self.rotor_radius_m,
                a,
            );
        }
        tris
    }
}

/// The catalogue, small to large.
pub const AIRFRAMES: [Airframe; 5] = [
    Airframe {
        name: "mini-quad",
        arms: 4,
        arm_m: 0.085,
        rotor_radius_m: 0.043,
        body_m: [0.09, 0.05, 0.04],
        arm_thickness_m: 0.012,
        legs: false,
        coaxial: false,
        body_colour: [0.12, 0.12, 0.13],
        arm_colour: [0.15, 0.15, 0.16],
    },
    Airframe {
        name: "folding-quad",
        arms: 4,
        arm_m: 0.13,
        rotor_radius_m: 0.06,
        body_m: [0.2, 0.09, 0.08],
        arm_thickness_m: 0.016,
        legs: false,
        coaxial: false,
        body_colour: [0.45, 0.46, 0.47],
        arm_colour: [0.35, 0.36, 0.37],
    },
    Airframe {
        name: "racer-red",
        arms: 4,
        arm_m: 0.15,
        rotor_radius_m: 0.065,
        body_m: [0.16, 0.1, 0.06],
        arm_thickness_m: 0.02,
        legs: false,
        coaxial: false,
        body_colour: [0.75, 0.1, 0.08],
        arm_colour: [0.9, 0.9, 0.9],
    },
    Airframe {
        name: "white-quad",
        arms: 4,
        arm_m: 0.175,
        rotor_radius_m: 0.062,
        body_m: [0.2, 0.2, 0.11],
        arm_thickness_m: 0.03,
        legs: true,
        coaxial: false,
        body_colour: [0.92, 0.92, 0.9],
        arm_colour: [0.9, 0.9, 0.88],
    },
    Airframe {
        name: "heavy-hex",
        arms: 6,
        arm_m: 0.235,
        rotor_radius_m: 0.065,
        body_m: [0.22, 0.22, 0.1],
        arm_thickness_m: 0.025,
        legs: true,
        coaxial: false,
        body_colour: [0.1, 0.1, 0.1],
        arm_colour: [0.2, 0.2, 0.2],
    },
];

/// Mean span of the catalogue (drawn uniformly): the pinhole baseline's prior.
pub fn mean_span_m() -> f64 {
    AIRFRAMES.iter().map(Airframe::span_m).sum::<f64>() / AIRFRAMES.len() as f64
}

/// An axis-aligned box rotated by `yaw` about z, as 12 triangles wound so
/// that normals point outwards.
pub(super) fn cuboid(out: &mut Vec<Tri>, centre: Vec3, size: Vec3, yaw: f64, colour: [f32; 3]) {
    let (s, c) = yaw.sin_cos();
    let h = [size[0] / 2.0, size[1] / 2.0, size[2] / 2.0];
    let corner = |i: usize| {
        let x = if i & 1 == 0 { -h[0] } else { h[0] };
        let y = if i & 2 == 0 { -h[1] } else { h[1] };
        let z = if i & 4 == 0 { -h[2] } else { h[2] };
        add(centre, [c * x - s * y, s * x + c * y, z])
    };
    // Faces as corner quads (counter-clockwise seen from outside).
    const FACES: [[usize; 4]; 6] = [
        [0, 2, 3, 1],
        [4, 5, 7, 6],
        [0, 1, 5, 4],
        [2, 6, 7, 3],
        [0, 4, 6, 2],
        [1, 3, 7, 5],
    ];
    for f in FACES {
        let q = f.map(corner);
        out.push(Tri {
            v: [q[0], q[1], q[2]],
            colour,
            alpha: 1.0,
            skin: Skin::Plain,
        });
        out.push(Tri {
            v: [q[0], q[2], q[3]],
            colour,
            alpha: 1.0,
            skin: Skin::Plain,
        });
    }
}

/// A horizontal rotor blur disc as a triangle fan, with a vertex on the arm's
/// direction so that the mesh reaches exactly the advertised span.
fn disc(out: &mut Vec<Tri>, centre: Vec3, r: f64, phase: f64) {
    const SEGMENTS: u32 = 16;
    let colour = [0.2, 0.2, 0.22];
    for i in 0..SEGMENTS {
        let a0 = phase + f64::from(i) * std::f64::consts::TAU / f64::from(SEGMENTS);
        let a1 = phase + f64::from(i + 1) * std::f64::consts::TAU / f64::from(SEGMENTS);
        let p0 = add(centre, [r * a0.cos(), r * a0.sin(), 0.0]);
        let p1 = add(centre, [r * a1.cos(), r * a1.sin(), 0.0]);
        out.push(Tri {
            v: [centre, p0, p1],
            colour,
            alpha: 0.4,
            skin: Skin::Plain,
        });
    }
}

/// Outward unit normal of a triangle.
pub fn normal(t: &Tri) -> Vec3 {
    normalize(cross(sub(t.v[1], t.v[0]), sub(t.v[2], t.v[0])))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn catalogue_spans_cover_common_drones() {
        let spans: Vec<f64> = AIRFRAMES.iter().map(Airframe::span_m).collect();
        assert!(spans.iter().all(|s| (0.25..=0.60).contains(s)), "{spans:?}");
        assert!(spans.windows(2).all(|w| w[0] < w[1]));
        // The mesh reaches exactly the rotor tips and no further.
        for a in AIRFRAMES {
            let reach = a
                .mesh()
                .iter()
                .flat_map(|t| t.v)
                .map(|v| (v[0] * v[0] + v[1] * v[1]).sqrt())
                .fold(0.0, f64::max);
            assert!((2.0 * reach - a.span_m()).abs() < 1e-9, "{}", a.name);
        }
    }
}
