//! The airframe classes and their models, and one flight's drone: the
//! original catalogue entry as it is, or a model of a class with a skin and
//! a size drawn per flight.
//!
//! A class (quadcopters, heavy multirotors, fixed wings, flying wings,
//! tricopters) is what a size prior can know about a target; its models are
//! the airframes a camera actually meets, each with its own shape, span and
//! colours. Some models of every trained class are held out of training for
//! the shifted split, so that split tests a known class in an unseen
//! airframe; one whole class ([`UNSEEN_CLASS`]) is never drawn by training
//! or shifted flights and has a diagnostic split of its own.

use rand::Rng;

use super::airframe::{AIRFRAMES, Airframe, Skin, Tri};
use super::wing::{FixedWing, FlyingWing, Layout};

/// The 8-arm heavy lifter of the `hexa-octo` class (with heavy-hex).
pub const OCTO: Airframe = Airframe {
    name: "octo",
    arms: 8,
    arm_m: 0.25,
    rotor_radius_m: 0.07,
    body_m: [0.24, 0.24, 0.12],
    arm_thickness_m: 0.022,
    legs: true,
    coaxial: false,
    body_colour: [0.16, 0.17, 0.2],
    arm_colour: [0.1, 0.1, 0.1],
};

/// A coaxial X8 (four arms, two rotors each) of the `hexa-octo` class: a
/// larger lifter with a pale body and carbon arms.
pub const COAX_X8: Airframe = Airframe {
    name: "coax-x8",
    arms: 4,
    arm_m: 0.36,
    rotor_radius_m: 0.14,
    body_m: [0.3, 0.26, 0.14],
    arm_thickness_m: 0.032,
    legs: true,
    coaxial: true,
    body_colour: [0.58, 0.58, 0.6],
    arm_colour: [0.1, 0.1, 0.11],
};

/// A large inspection quadcopter of the `quad` class: a dark grey body with
/// landing gear, twice a mini-quad's size.
pub const INDUSTRIAL_QUAD: Airframe = Airframe {
    name: "industrial-quad",
    arms: 4,
    arm_m: 0.3,
    rotor_radius_m: 0.13,
    body_m: [0.3, 0.22, 0.12],
    arm_thickness_m: 0.035,
    legs: true,
    coaxial: false,
    body_colour: [0.26, 0.27, 0.29],
    arm_colour: [0.2, 0.2, 0.21],
};

/// Held-out models added so that the shifted split's airframes spread over
/// each class as the class table says its airframes do: with the class's
/// own held-out model near its span, these sit near the 1/6 and 5/6
/// quantiles of its lognormal (`ln span_m ± 0.967·span_spread` of
/// models/synthetic-classes.toml), an equal-weight draw of three. With one
/// held-out model per class, all within 0.2 of their class's ln span, the
/// shifted split tested a class table's spread on airframes narrower than
/// it (±1σ held 94 % there with the class spans given).
///
/// A small green racer of the `quad` class (0.28 m).
pub const MICRO_QUAD: Airframe = Airframe {
    name: "micro-quad",
    arms: 4,
    arm_m: 0.095,
    rotor_radius_m: 0.046,
    body_m: [0.09, 0.07, 0.045],
    arm_thickness_m: 0.012,
    legs: false,
    coaxial: false,
    body_colour: [0.2, 0.45, 0.25],
    arm_colour: [0.12, 0.14, 0.12],
};

/// A cinema lifter of the `quad` class (0.67 m): orange body, legs.
pub const CINE_QUAD: Airframe = Airframe {
    name: "cine-quad",
    arms: 4,
    arm_m: 0.235,
    rotor_radius_m: 0.099,
    body_m: [0.26, 0.18, 0.12],
    arm_thickness_m: 0.03,
    legs: true,
    coaxial: false,
    body_colour: [0.85, 0.45, 0.1],
    arm_colour: [0.15, 0.15, 0.16],
};

/// A compact red hexacopter of the `hexa-octo` class (0.59 m).
pub const COMPACT_HEX: Airframe = Airframe {
    name: "compact-hex",
    arms: 6,
    arm_m: 0.225,
    rotor_radius_m: 0.072,
    body_m: [0.2, 0.2, 0.1],
    arm_thickness_m: 0.022,
    legs: false,
    coaxial: false,
    body_colour: [0.6, 0.12, 0.1],
    arm_colour: [0.45, 0.45, 0.47],
};

/// A 1 m yellow six-arm lifter of the `hexa-octo` class.
pub const HEAVY_X6: Airframe = Airframe {
    name: "heavy-x6",
    arms: 6,
    arm_m: 0.37,
    rotor_radius_m: 0.131,
    body_m: [0.32, 0.32, 0.15],
    arm_thickness_m: 0.034,
    legs: true,
    coaxial: false,
    body_colour: [0.9, 0.8, 0.2],
    arm_colour: [0.12, 0.12, 0.12],
};

/// The `tricopter` class: Y frames, textured at draw time.
pub const TRICOPTERS: [Airframe; 2] = [
    Airframe {
        name: "tri-y",
        arms: 3,
        arm_m: 0.13,
        rotor_radius_m: 0.055,
        body_m: [0.14, 0.08, 0.05],
        arm_thickness_m: 0.018,
        legs: false,
        coaxial: false,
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
        coaxial: false,
        body_colour: [0.3, 0.42, 0.25],
        arm_colour: [0.25, 0.3, 0.22],
    },
];

/// The `fixed-wing` class, 1–2 m as small fixed-wing UAS are.
pub const FIXED_WINGS: [FixedWing; 6] = [
    FixedWing {
        name: "trainer-wing",
        span_m: 1.0,
        length: 0.8,
        body: 0.09,
        chord: 0.2,
        wing_z: 0.03,
        layout: Layout::Conventional,
        colour: [0.8, 0.8, 0.78],
    },
    FixedWing {
        name: "recon-wing",
        span_m: 1.4,
        length: 0.6,
        body: 0.07,
        chord: 0.15,
        wing_z: 0.04,
        layout: Layout::Conventional,
        colour: [0.35, 0.38, 0.3],
    },
    FixedWing {
        name: "pusher-wing",
        span_m: 1.6,
        length: 0.4,
        body: 0.1,
        chord: 0.14,
        wing_z: 0.05,
        layout: Layout::TwinBoomPusher,
        colour: [0.5, 0.55, 0.62],
    },
    FixedWing {
        name: "mapping-wing",
        span_m: 2.0,
        length: 0.55,
        body: 0.06,
        chord: 0.09,
        wing_z: 0.03,
        layout: Layout::TTail,
        colour: [0.92, 0.6, 0.2],
    },
    FixedWing {
        name: "foam-wing",
        span_m: 1.055,
        length: 0.7,
        body: 0.08,
        chord: 0.18,
        wing_z: 0.02,
        layout: Layout::Conventional,
        colour: [0.3, 0.5, 0.8],
    },
    FixedWing {
        name: "endurance-wing",
        span_m: 1.87,
        length: 0.5,
        body: 0.07,
        chord: 0.11,
        wing_z: 0.035,
        layout: Layout::Conventional,
        colour: [0.7, 0.72, 0.75],
    },
];

/// The `flying-wing` class, 0.9–1.5 m.
pub const FLYING_WINGS: [FlyingWing; 5] = [
    FlyingWing {
        name: "delta-wing",
        span_m: 0.9,
        root_chord: 0.5,
        tip_chord: 0.1,
        sweep_deg: 40.0,
        centre: 0.14,
        winglet: 0.0,
        colour: [0.22, 0.23, 0.25],
    },
    FlyingWing {
        name: "survey-wing",
        span_m: 1.15,
        root_chord: 0.3,
        tip_chord: 0.16,
        sweep_deg: 18.0,
        centre: 0.22,
        winglet: 0.05,
        colour: [0.88, 0.88, 0.85],
    },
    FlyingWing {
        name: "long-range-wing",
        span_m: 1.5,
        root_chord: 0.32,
        tip_chord: 0.14,
        sweep_deg: 30.0,
        centre: 0.16,
        winglet: 0.1,
        colour: [0.5, 0.5, 0.53],
    },
    FlyingWing {
        name: "mini-delta",
        span_m: 0.892,
        root_chord: 0.45,
        tip_chord: 0.12,
        sweep_deg: 35.0,
        centre: 0.15,
        winglet: 0.06,
        colour: [0.8, 0.22, 0.2],
    },
    FlyingWing {
        name: "strike-wing",
        span_m: 1.504,
        root_chord: 0.35,
        tip_chord: 0.12,
        sweep_deg: 35.0,
        centre: 0.12,
        winglet: 0.0,
        colour: [0.35, 0.4, 0.35],
    },
];

/// How a model is built.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    Rotor(Airframe),
    Wing(FixedWing),
    Flying(FlyingWing),
}

/// One airframe model of a class.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Model {
    pub shape: Shape,
    /// A striped or camouflage skin drawn per flight (else plain colours).
    pub skinned: bool,
    /// Reserved for the shifted split by default (`--families` without
    /// `--hold-out airframe=…`).
    pub held_out_by_default: bool,
}

const fn model(shape: Shape, skinned: bool, held_out_by_default: bool) -> Model {
    Model {
        shape,
        skinned,
        held_out_by_default,
    }
}

impl Model {
    pub fn name(&self) -> &'static str {
        match self.shape {
            Shape::Rotor(a) => a.name,
            Shape::Wing(w) => w.name,
            Shape::Flying(w) => w.name,
        }
    }

    /// Nominal tip-to-tip span, before a flight's scaling.
    pub fn span_m(&self) -> f64 {
        match self.shape {
            Shape::Rotor(a) => a.span_m(),
            Shape::Wing(w) => w.span_m,
            Shape::Flying(w) => w.span_m,
        }
    }

    /// The mesh at nominal size; `skin` applies only to skinned models.
    pub fn mesh(&self, skin: Skin) -> Vec<Tri> {
        let skin = if self.skinned { skin } else { Skin::Plain };
        match self.shape {
            Shape::Rotor(a) => a.mesh_with(skin),
            Shape::Wing(w) => w.mesh(skin),
            Shape::Flying(w) => w.mesh(skin),
        }
    }

    fn winged(&self) -> bool {
        !matches!(self.shape, Shape::Rotor(_))
    }
}

/// An airframe class: what `airframe_class` records.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Class {
    pub name: &'static str,
    /// Share of the flights drawn from trained classes (0 for
    /// [`UNSEEN_CLASS`]); shifted flights use the same shares among the
    /// classes with a held-out model.
    pub share: f64,
    pub models: &'static [Model],
}

impl Class {
    /// Mean nominal span of the models, each drawn equally often.
    pub fn mean_span_m(&self) -> f64 {
        self.models.iter().map(Model::span_m).sum::<f64>() / self.models.len() as f64
    }

    pub fn unseen(&self) -> bool {
        self.name == UNSEEN_CLASS
    }
}

/// The class no training or shifted flight draws: its own split under
/// `OUT/unseen-class/` shows how a model meets a kind of airframe it has
/// never seen.
pub const UNSEEN_CLASS: &str = "tricopter";

/// The classes in `airframe_class` order (as the style catalogue lists them).
pub static CLASSES: [Class; 5] = [
    Class {
        name: "quad",
        share: 0.4,
        models: &[
            model(Shape::Rotor(AIRFRAMES[0]), false, false),
            model(Shape::Rotor(AIRFRAMES[1]), false, false),
            model(Shape::Rotor(AIRFRAMES[2]), false, false),
            model(Shape::Rotor(AIRFRAMES[3]), false, true),
            model(Shape::Rotor(INDUSTRIAL_QUAD), false, false),
            model(Shape::Rotor(MICRO_QUAD), false, true),
            model(Shape::Rotor(CINE_QUAD), false, true),
        ],
    },
    Class {
        name: "hexa-octo",
        share: 0.2,
        models: &[
            model(Shape::Rotor(AIRFRAMES[4]), false, false),
            model(Shape::Rotor(OCTO), false, true),
            model(Shape::Rotor(COAX_X8), false, false),
            model(Shape::Rotor(COMPACT_HEX), false, true),
            model(Shape::Rotor(HEAVY_X6), false, true),
        ],
    },
    Class {
        name: "fixed-wing",
        share: 0.2,
        models: &[
            model(Shape::Wing(FIXED_WINGS[0]), true, false),
            model(Shape::Wing(FIXED_WINGS[1]), true, false),
            model(Shape::Wing(FIXED_WINGS[2]), true, true),
            model(Shape::Wing(FIXED_WINGS[3]), true, false),
            model(Shape::Wing(FIXED_WINGS[4]), true, true),
            model(Shape::Wing(FIXED_WINGS[5]), true, true),
        ],
    },
    Class {
        name: "flying-wing",
        share: 0.2,
        models: &[
            model(Shape::Flying(FLYING_WINGS[0]), true, false),
            model(Shape::Flying(FLYING_WINGS[1]), true, true),
            model(Shape::Flying(FLYING_WINGS[2]), true, false),
            model(Shape::Flying(FLYING_WINGS[3]), true, true),
            model(Shape::Flying(FLYING_WINGS[4]), true, true),
        ],
    },
    Class {
        name: "tricopter",
        share: 0.0,
        models: &[
            model(Shape::Rotor(TRICOPTERS[0]), true, false),
            model(Shape::Rotor(TRICOPTERS[1]), true, false),
        ],
    },
];

/// The class of the original catalogue's entries: every 4-arm one is a
/// quadcopter, the rest heavy multirotors.
pub fn classic_class(a: &Airframe) -> &'static str {
    if a.arms == 4 { "quad" } else { "hexa-octo" }
}

/// A model by name, with its class.
pub fn find_model(name: &str) -> Option<(&'static Class, &'static Model)> {
    CLASSES
        .iter()
        .flat_map(|c| c.models.iter().map(move |m| (c, m)))
        .find(|(_, m)| m.name() == name)
}

/// One flight's airframe: its model name, class, true span and mesh
/// (already scaled).
#[derive(Debug, Clone)]
pub struct Drone {
    pub name: &'static str,
    pub class: &'static str,
    pub span_m: f64,
    pub mesh: Vec<Tri>,
}

impl Drone {
    /// The original catalogue entry as it is, for sets made without families.
    pub fn classic(a: &Airframe) -> Self {
        Self {
            name: a.name,
            class: classic_class(a),
            span_m: a.span_m(),
            mesh: a.mesh(),
        }
    }

    /// `model` of `class`, scaled by 0.85–1.15 so that one model's size is
    /// not a constant.
    pub fn draw(class: &'static str, model: &Model, rng: &mut impl Rng) -> Self {
        let scale = rng.random_range(0.85..1.15);
        // Skin patterns were sized for half-metre airframes; a 2 m wing with
        // the same 4 cm bands would read as a texture rather than paint.
        let k = if model.winged() {
            (model.span_m() / 0.7).max(1.0)
        } else {
            1.0
        };
        let skin = if rng.random_bool(0.5) {
            Skin::Stripes {
                period_m: rng.random_range(0.04..0.12) * k,
                dark: rng.random_range(0.4..0.7),
            }
        } else {
            Skin::Camo {
                scale_m: rng.random_range(0.015..0.04) * k,
                phase: std::array::from_fn(|_| rng.random_range(0.0..std::f64::consts::TAU)),
            }
        };
        let mesh = model
            .mesh(skin)
            .into_iter()
            .map(|mut t| {
                t.v = t.v.map(|v| v.map(|c| c * scale));
                t
            })
            .collect();
        Self {
            name: model.name(),
            class,
            span_m: model.span_m() * scale,
            mesh,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn reach(d: &Drone) -> (f64, f64) {
        let radial = d
            .mesh
            .iter()
            .flat_map(|t| t.v)
            .map(|v| (v[0] * v[0] + v[1] * v[1]).sqrt())
            .fold(0.0, f64::max);
        let side = d
            .mesh
            .iter()
            .flat_map(|t| t.v)
            .map(|v| v[1].abs())
            .fold(0.0, f64::max);
        (radial, side)
    }

    #[test]
    fn every_model_reaches_its_recorded_span() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for class in &CLASSES {
            for m in class.models {
                for _ in 0..4 {
                    let d = Drone::draw(class.name, m, &mut rng);
                    assert_eq!((d.name, d.class), (m.name(), class.name));
                    let ratio = d.span_m / m.span_m();
                    assert!((0.85..1.15).contains(&ratio), "{} {ratio}", d.name);
                    let (radial, side) = reach(&d);
                    // Multirotors reach span/2 radially (rotor tips); a
                    // wing's tips are its farthest points sideways, its
                    // nose may reach further.
                    if m.winged() {
                        assert!((2.0 * side - d.span_m).abs() < 1e-9, "{}", d.name);
                    } else {
                        assert!((2.0 * radial - d.span_m).abs() < 1e-9, "{}", d.name);
                    }
                    // The track keeps a drone in frame by a margin of 0.6
                    // span about its origin, so no part may reach further.
                    let far = d
                        .mesh
                        .iter()
                        .flat_map(|t| t.v)
                        .map(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt())
                        .fold(0.0, f64::max);
                    assert!(far <= 0.6 * d.span_m, "{} {far} of {}", d.name, d.span_m);
                }
            }
        }
        for a in AIRFRAMES {
            let d = Drone::classic(&a);
            assert!((2.0 * reach(&d).0 - d.span_m).abs() < 1e-9, "{}", d.name);
        }
    }

    #[test]
    fn catalogue_names_are_unique_and_every_class_keeps_a_training_model() {
        let mut names: Vec<&str> = CLASSES
            .iter()
            .flat_map(|c| c.models.iter().map(Model::name))
            .collect();
        let n = names.len();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), n, "model names are unique");
        for c in &CLASSES {
            assert!(!c.models.is_empty(), "{}", c.name);
            if c.unseen() {
                assert_eq!(c.share, 0.0);
                assert!(c.models.iter().all(|m| !m.held_out_by_default));
            } else {
                assert!(c.share > 0.0, "{}", c.name);
                assert!(c.models.iter().any(|m| m.held_out_by_default), "{}", c.name);
                assert!(
                    c.models.iter().any(|m| !m.held_out_by_default),
                    "{}",
                    c.name
                );
            }
            assert!(find_model(c.models[0].name()).is_some_and(|(k, _)| k.name == c.name));
        }
        let shares: f64 = CLASSES.iter().map(|c| c.share).sum();
        assert!((shares - 1.0).abs() < 1e-12, "{shares}");
        assert_eq!(CLASSES.iter().filter(|c| c.unseen()).count(), 1);
        assert!(find_model("blimp").is_none());
        // The original catalogue keeps its classes: four quads, one hex.
        let classic: Vec<&str> = AIRFRAMES.iter().map(classic_class).collect();
        assert_eq!(classic, ["quad", "quad", "quad", "quad", "hexa-octo"]);
    }

    /// The shifted split tests a class table's spread only if its held-out
    /// airframes spread about as the class's training airframes do (the
    /// table's figures): their ln spans centred on the training models'
    /// and as wide, give or take.
    #[test]
    fn held_out_models_spread_over_their_class_as_its_training_models_do() {
        for c in CLASSES.iter().filter(|c| !c.unseen()) {
            let ln = |held: bool| -> Vec<f64> {
                c.models
                    .iter()
                    .filter(|m| m.held_out_by_default == held)
                    .map(|m| m.span_m().ln())
                    .collect()
            };
            let (train, held) = (ln(false), ln(true));
            let centre = train.iter().sum::<f64>() / train.len() as f64;
            let rms = |v: &[f64]| {
                (v.iter().map(|x| (x - centre).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
            };
            let held_mean = held.iter().sum::<f64>() / held.len() as f64;
            assert!(held.len() >= 3, "{}", c.name);
            assert!(
                (held_mean - centre).abs() < 0.15,
                "{} {held_mean} {centre}",
                c.name
            );
            let ratio = rms(&held) / rms(&train);
            assert!((0.6..1.1).contains(&ratio), "{} {ratio}", c.name);
        }
    }

    #[test]
    fn spans_are_plausible_per_class() {
        for c in &CLASSES {
            let range = match c.name {
                "quad" => 0.2..0.9,
                "hexa-octo" => 0.5..1.1,
                "fixed-wing" => 0.8..2.01,
                "flying-wing" => 0.8..1.51,
                _ => 0.3..0.6,
            };
            for m in c.models {
                assert!(range.contains(&m.span_m()), "{} {}", m.name(), m.span_m());
            }
        }
    }
}
