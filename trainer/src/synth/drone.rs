//! One flight's drone: the original catalogue entry as it is, or a model of
//! an airframe style family (heavy lifters, tricopters, fixed wings) with a
//! skin and a size drawn per flight.

use rand::Rng;

use super::airframe::{AIRFRAMES, Airframe, Skin, Tri, cuboid};

/// The 8-arm heavy lifter of the `hexa-octo` family (with heavy-hex).
pub const OCTO: Airframe = Airframe {
    name: "octo",
    arms: 8,
    arm_m: 0.25,
    rotor_radius_m: 0.07,
    body_m: [0.24, 0.24, 0.12],
    arm_thickness_m: 0.022,
    legs: true,
    body_colour: [0.16, 0.17, 0.2],
    arm_colour: [0.1, 0.1, 0.1],
};

/// The `tricopter` family: Y frames, textured at draw time.
pub const TRICOPTERS: [Airframe; 2] = [
    Airframe {
        name: "tri-y",
        arms: 3,
        arm_m: 0.13,
        rotor_radius_m: 0.055,
        body_m: [0.14, 0.08, 0.05],
        arm_thickness_m: 0.018,
        legs: false,
        body_colour: [0.62, 0.55, 0.32],
        arm_colour: [0.55, 0.5, 0.3],
    },
    Airframe {
        name: "tri-long",
        arms: 3,
        arm_m: 0.19,
        rotor_radius_m: 0.06,
        body_m: [0.2, 0.1, 0.06],
        arm_thickness_m: 0.022,
        legs: true,
        body_colour: [0.3, 0.42, 0.25],
        arm_colour: [0.25, 0.3, 0.22],
    },
];

/// A small fixed-wing aircraft: fuselage along x, wing along y.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixedWing {
    pub name: &'static str,
    pub span_m: f64,
    /// Fuselage length as a fraction of the span.
    pub length: f64,
    /// Wing chord as a fraction of the span.
    pub chord: f64,
    pub colour: [f32; 3],
}

pub const FIXED_WINGS: [FixedWing; 2] = [
    FixedWing {
        name: "trainer-wing",
        span_m: 0.6,
        length: 0.8,
        chord: 0.2,
        colour: [0.8, 0.8, 0.78],
    },
    FixedWing {
        name: "recon-wing",
        span_m: 0.75,
        length: 0.6,
        chord: 0.15,
        colour: [0.35, 0.38, 0.3],
    },
];

impl FixedWing {
    pub fn mesh(&self, skin: Skin) -> Vec<Tri> {
        let s = self.span_m;
        let (len, chord) = (self.length * s, self.chord * s);
        let mut tris = Vec::new();
        let c = self.colour;
        cuboid(
            &mut tris,
            [0.0, 0.0, 0.0],
            [len, 0.09 * s, 0.09 * s],
            0.0,
            c,
        );
        // The wing reaches exactly ±span/2, so the span is the mesh's reach.
        cuboid(
            &mut tris,
            [0.08 * len, 0.0, 0.03 * s],
            [chord, s, 0.015 * s],
            0.0,
            c,
        );
        cuboid(
            &mut tris,
            [-0.45 * len, 0.0, 0.02 * s],
            [0.6 * chord, 0.36 * s, 0.012 * s],
            0.0,
            c,
        );
        cuboid(
            &mut tris,
            [-0.45 * len, 0.0, 0.09 * s],
            [0.6 * chord, 0.012 * s, 0.14 * s],
            0.0,
            c,
        );
        for t in &mut tris {
            t.skin = skin;
        }
        // Motor and a spinning propeller's blur at the nose, seen edge-on
        // from the side as a dark stub.
        cuboid(
            &mut tris,
            [0.52 * len, 0.0, 0.0],
            [0.04 * len, 0.05 * s, 0.05 * s],
            0.0,
            [0.08, 0.08, 0.09],
        );
        tris
    }
}

/// One flight's airframe: its name, true span and mesh (already scaled).
#[derive(Debug, Clone)]
pub struct Drone {
    pub name: &'static str,
    pub span_m: f64,
    pub mesh: Vec<Tri>,
}

impl Drone {
    /// The original catalogue entry as it is, for sets made without families.
    pub fn classic(a: &Airframe) -> Self {
        Self {
            name: a.name,
            span_m: a.span_m(),
            mesh: a.mesh(),
        }
    }

    /// A model of airframe family `family`, scaled by 0.85–1.15 so that
    /// one model's size is not a constant of the family.
    pub fn draw(family: &str, rng: &mut impl Rng) -> Self {
        let scale = rng.random_range(0.85..1.15);
        let skin = if rng.random_bool(0.5) {
            Skin::Stripes {
                period_m: rng.random_range(0.04..0.12),
                dark: rng.random_range(0.4..0.7),
            }
        } else {
            Skin::Camo {
                scale_m: rng.random_range(0.015..0.04),
                phase: std::array::from_fn(|_| rng.random_range(0.0..std::f64::consts::TAU)),
            }
        };
        let (name, span, mesh) = match family {
            "fixed-wing" => {
                let w = FIXED_WINGS[rng.random_range(0..FIXED_WINGS.len())];
                (w.name, w.span_m, w.mesh(skin))
            }
            "tricopter" => {
                let a = TRICOPTERS[rng.random_range(0..TRICOPTERS.len())];
                (a.name, a.span_m(), a.mesh_with(skin))
            }
            "hexa-octo" => {
                let a = if rng.random_bool(0.5) {
                    AIRFRAMES[4]
                } else {
                    OCTO
                };
                (a.name, a.span_m(), a.mesh())
            }
            _ => {
                let a = AIRFRAMES[rng.random_range(0..4)];
                (a.name, a.span_m(), a.mesh())
            }
        };
        let mesh = mesh
            .into_iter()
            .map(|mut t| {
                t.v = t.v.map(|v| v.map(|c| c * scale));
                t
            })
            .collect();
        Self {
            name,
            span_m: span * scale,
            mesh,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_family_model_reaches_its_recorded_span() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for family in ["quad", "hexa-octo", "fixed-wing", "tricopter"] {
            for _ in 0..8 {
                let d = Drone::draw(family, &mut rng);
                let reach = d
                    .mesh
                    .iter()
                    .flat_map(|t| t.v)
                    .map(|v| v[1].abs().max((v[0] * v[0] + v[1] * v[1]).sqrt()))
                    .fold(0.0, f64::max);
                // Multirotors reach span/2 radially; a fixed wing's wing tip
                // is its farthest point sideways, its nose may reach further.
                let side = d
                    .mesh
                    .iter()
                    .flat_map(|t| t.v)
                    .map(|v| v[1].abs())
                    .fold(0.0, f64::max);
                if family == "fixed-wing" {
                    assert!((2.0 * side - d.span_m).abs() < 1e-9, "{}", d.name);
                } else {
                    assert!((2.0 * reach - d.span_m).abs() < 1e-9, "{}", d.name);
                }
                assert!((0.2..=0.9).contains(&d.span_m), "{} {}", d.name, d.span_m);
            }
        }
    }
}
