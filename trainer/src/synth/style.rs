//! Style families: the named ways a frame can look, on five axes (airframe,
//! background, lighting, sensor, camera). A flight draws one family per
//! axis. Whole families can be held out of training and reserved for a
//! *shifted* validation and test split, so that a model is judged on
//! scenery, exposure, optics/compression and cameras that no training frame
//! had: the test a real camera puts a model trained on a renderer through.
//!
//! On the airframe axis the families are airframe *classes* (quad,
//! hexa-octo, fixed-wing, flying-wing, tricopter) with several models each
//! ([`super::drone::CLASSES`]). What is held out there is models within
//! every trained class, so the shifted split meets known classes in unseen
//! airframes; the tricopter class is drawn only by the unseen-class split.
//!
//! The families differ in kind, not only in colour (arm counts, fixed and
//! flying wings against multirotors, textured bodies, ground and buildings
//! behind the drone, clipped highlights, shake and JPEG encoders), because
//! that is how a real camera differs from a renderer. `docs/datasets.md`
//! lists them.

use std::fmt;

use rand::Rng;
use serde::Serialize;

use super::drone::{CLASSES, Class, Model, UNSEEN_CLASS};
use crate::error::{Error, Result};

/// One axis of variation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    Airframe,
    Background,
    Lighting,
    Sensor,
    Camera,
}

impl Axis {
    pub const ALL: [Axis; 5] = [
        Axis::Airframe,
        Axis::Background,
        Axis::Lighting,
        Axis::Sensor,
        Axis::Camera,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Axis::Airframe => "airframe",
            Axis::Background => "background",
            Axis::Lighting => "lighting",
            Axis::Sensor => "sensor",
            Axis::Camera => "camera",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|a| a.name() == name)
    }

    fn index(self) -> usize {
        self as usize
    }
}

impl fmt::Display for Axis {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A family: its axis, name and what it draws, for `docs/datasets.md` and
/// `synth.json`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Family {
    pub axis: Axis,
    pub name: &'static str,
    pub what: &'static str,
    /// Held out of training by default (`--families` without `--hold-out`).
    pub held_out_by_default: bool,
}

const fn fam(axis: Axis, name: &'static str, what: &'static str, held: bool) -> Family {
    Family {
        axis,
        name,
        what,
        held_out_by_default: held,
    }
}

/// The catalogue. Names are what `--hold-out` takes and what the metadata
/// CSVs record per frame.
pub const FAMILIES: [Family; 20] = [
    // Airframe classes: what is held out on this axis is models within
    // each class (their `held_out_by_default` in [`drone::CLASSES`]), and
    // the tricopter class as a whole is never drawn by training or shifted
    // flights, so no class is held out here.
    fam(
        Axis::Airframe,
        "quad",
        "4-arm X quadcopters: micro-quad 0.282 m (held out), mini-quad 0.256 m, folding-quad 0.38 m, racer-red 0.43 m, white-quad 0.474 m (held out), cine-quad 0.668 m (held out, legs), industrial-quad 0.86 m; plain bodies",
        false,
    ),
    fam(
        Axis::Airframe,
        "hexa-octo",
        "heavy multirotors, plain bodies: compact-hex 0.594 m (held out), heavy-hex 0.60 m, octo 0.64 m (held out), coax-x8 1.0 m (coaxial, four arms with two rotors each), heavy-x6 1.002 m (held out)",
        false,
    ),
    fam(
        Axis::Airframe,
        "fixed-wing",
        "small fixed-wing aircraft (fuselage, wing, tail), striped or camouflage skin: trainer-wing 1.0 m, foam-wing 1.055 m (held out), recon-wing 1.4 m (high wing), pusher-wing 1.6 m (held out, twin-boom pusher), endurance-wing 1.87 m (held out), mapping-wing 2.0 m (T-tail)",
        false,
    ),
    fam(
        Axis::Airframe,
        "flying-wing",
        "swept flying wings with a blended centre body and a pusher propeller, no tailplane or fuselage, striped or camouflage skin: mini-delta 0.892 m (held out, winglets), delta-wing 0.9 m, survey-wing 1.15 m (held out, winglets), long-range-wing 1.5 m (winglets), strike-wing 1.504 m (held out)",
        false,
    ),
    fam(
        Axis::Airframe,
        "tricopter",
        "3-arm Y tricopters with striped or camouflage bodies: tri-y 0.37 m, tri-long 0.5 m; the unseen class: never drawn by training or shifted flights, only by OUT/unseen-class/",
        false,
    ),
    fam(
        Axis::Background,
        "sky",
        "sky gradient, clouds, sun glare, tree/building line; the drone above the horizon",
        false,
    ),
    fam(
        Axis::Background,
        "terrain",
        "camera on a mast or hill looking level: fields, woods and hills below the horizon, the drone often against the ground",
        false,
    ),
    fam(
        Axis::Background,
        "urban",
        "rooftop camera: tall buildings with window grids and streets; the drone against facades, sky or street",
        true,
    ),
    fam(
        Axis::Lighting,
        "daylight",
        "clear, hazy, overcast or dusk sky at normal exposure",
        false,
    ),
    fam(
        Axis::Lighting,
        "haze",
        "thick haze (visibility 0.5–1.2 km): low contrast at range",
        false,
    ),
    fam(
        Axis::Lighting,
        "overexposed",
        "exposure +1 to +2 stops: sky and clouds clip to white, the drone loses contrast",
        true,
    ),
    fam(
        Axis::Lighting,
        "underexposed",
        "exposure −1.5 to −3 stops: a dark frame, the drone near black",
        true,
    ),
    fam(
        Axis::Sensor,
        "clean",
        "mild Gaussian noise, short exposures, image-crate JPEG at quality 60–95",
        false,
    ),
    fam(
        Axis::Sensor,
        "soft",
        "optical blur (σ 0.6–1.3 px), moderate noise, jpeg-encoder 4:2:0 at quality 45–90",
        false,
    ),
    fam(
        Axis::Sensor,
        "shake",
        "mast vibration: whole-frame shake blur (2–7 px), rolling-shutter row wobble, long exposures, image-crate JPEG at quality 35–75",
        true,
    ),
    fam(
        Axis::Sensor,
        "noisy-sharpened",
        "high-gain chroma noise (σ 6–12), in-camera unsharp masking with halos, progressive jpeg-encoder 4:2:2 at quality 20–50",
        true,
    ),
    // Cameras last; their sizes and fields of view are in [`CAMERAS`].
    fam(
        Axis::Camera,
        "wide",
        "1280×720 and 1920×1080 at 60–90° HFOV",
        false,
    ),
    fam(
        Axis::Camera,
        "standard",
        "1920×1080 and 2560×1440 at 35–60° HFOV",
        false,
    ),
    fam(
        Axis::Camera,
        "tele",
        "2560×1440 and 3840×2160 at 20–35° HFOV",
        false,
    ),
    fam(
        Axis::Camera,
        "machine-vision",
        "4:3 machine-vision cameras (1280×960, 1440×1080, 2048×1536) at 25–75° HFOV",
        true,
    ),
];

/// A camera family's frame sizes and HFOV range (degrees).
pub type CameraFamily = (&'static [(u32, u32)], (f64, f64));

/// Camera families: frame sizes and the HFOV range (degrees) each draws from.
/// Together the training cameras span 20–90° and 720p–4K.
pub const CAMERAS: [(&str, CameraFamily); 4] = [
    ("wide", (&[(1280, 720), (1920, 1080)], (60.0, 90.0))),
    ("standard", (&[(1920, 1080), (2560, 1440)], (35.0, 60.0))),
    ("tele", (&[(2560, 1440), (3840, 2160)], (20.0, 35.0))),
    (
        "machine-vision",
        (&[(1280, 960), (1440, 1080), (2048, 1536)], (25.0, 75.0)),
    ),
];

/// Every family name on `axis`, catalogue order (on the airframe axis: the
/// classes).
pub fn families_of(axis: Axis) -> Vec<&'static str> {
    FAMILIES
        .iter()
        .filter(|f| f.axis == axis)
        .map(|f| f.name)
        .collect()
}

/// The classes training and shifted flights draw from (all but the unseen one).
fn trained_classes() -> impl Iterator<Item = &'static Class> {
    CLASSES.iter().filter(|c| !c.unseen())
}

/// What `--hold-out` may name on `axis`: families, or on the airframe axis
/// the models of the trained classes.
fn holdable(axis: Axis) -> Vec<&'static str> {
    if axis == Axis::Airframe {
        trained_classes()
            .flat_map(|c| c.models.iter().map(Model::name))
            .collect()
    } else {
        families_of(axis)
    }
}

/// Which flights a draw is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pool {
    /// The in-distribution root (its train, val and test splits alike).
    Training,
    /// `OUT/shifted/`: held-out families and held-out airframe models.
    Shifted,
    /// `OUT/unseen-class/`: [`UNSEEN_CLASS`] airframes, held-out families.
    UnseenClass,
}

impl Pool {
    /// The flight's ChaCha stream is `k | index << 32`: training flights
    /// keep the streams they always had, and adding shifted or unseen-class
    /// flights changes none of them.
    pub fn index(self) -> u64 {
        match self {
            Pool::Training => 0,
            Pool::Shifted => 1,
            Pool::UnseenClass => 2,
        }
    }
}

/// Index drawn with probability proportional to `weights` (uniform when
/// they are all zero).
fn weighted(weights: &[f64], rng: &mut impl Rng) -> usize {
    let total: f64 = weights.iter().sum();
    if total <= 0.0 {
        return rng.random_range(0..weights.len());
    }
    let mut r = rng.random_range(0.0..total);
    for (i, w) in weights.iter().enumerate() {
        if r < *w {
            return i;
        }
        r -= w;
    }
    // Rounding can leave r a hair above the last weight.
    weights.len() - 1
}

/// Which families of each axis (and which airframe models) training may
/// use; the rest are held out.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StylePlan {
    /// Per axis (in [`Axis::ALL`] order), the held-out family names; on the
    /// airframe axis, model names.
    held_out: [Vec<&'static str>; 5],
}

impl Default for StylePlan {
    /// The documented default hold-out: one or two families on every axis,
    /// and one model of every trained airframe class.
    fn default() -> Self {
        let mut held_out: [Vec<&'static str>; 5] = Default::default();
        for f in FAMILIES.iter().filter(|f| f.held_out_by_default) {
            held_out[f.axis.index()].push(f.name);
        }
        held_out[Axis::Airframe.index()] = trained_classes()
            .flat_map(|c| c.models.iter())
            .filter(|m| m.held_out_by_default)
            .map(Model::name)
            .collect();
        Self { held_out }
    }
}

impl StylePlan {
    /// From `AXIS=FAMILY[,FAMILY…]` specs (`airframe=MODEL[,MODEL…]`); an
    /// axis not named keeps the default hold-out, `AXIS=none` holds nothing
    /// out on it. Every axis must keep at least one training family, and
    /// every trained airframe class a training model.
    pub fn from_specs(specs: &[String]) -> Result<Self> {
        let mut plan = Self::default();
        for spec in specs {
            let (axis, names) = spec.split_once('=').ok_or_else(|| {
                Error::Argument(format!(
                    "--hold-out {spec:?}: expected AXIS=FAMILY[,FAMILY…] or airframe=MODEL[,MODEL…] (axes: airframe, background, lighting, sensor, camera)"
                ))
            })?;
            let axis = Axis::from_name(axis.trim()).ok_or_else(|| {
                Error::Argument(format!(
                    "--hold-out {spec:?}: unknown axis {axis:?} (airframe, background, lighting, sensor, camera)"
                ))
            })?;
            let known = holdable(axis);
            let mut held = Vec::new();
            for name in names.split(',').map(str::trim).filter(|n| *n != "none") {
                let Some(&n) = known.iter().find(|k| **k == name) else {
                    return Err(Error::Argument(unknown_hold_out(spec, axis, name, &known)));
                };
                if !held.contains(&n) {
                    held.push(n);
                }
            }
            if axis == Axis::Airframe {
                if let Some(c) =
                    trained_classes().find(|c| c.models.iter().all(|m| held.contains(&m.name())))
                {
                    return Err(Error::Argument(format!(
                        "--hold-out {spec:?} leaves no {} airframe model for training",
                        c.name
                    )));
                }
            } else if held.len() == known.len() {
                return Err(Error::Argument(format!(
                    "--hold-out {spec:?} leaves no {axis} family for training"
                )));
            }
            plan.held_out[axis.index()] = held;
        }
        Ok(plan)
    }

    /// The held-out families of `axis` (airframe: model names).
    pub fn held_out(&self, axis: Axis) -> &[&'static str] {
        &self.held_out[axis.index()]
    }

    /// The training families of `axis` (airframe: the models of the trained
    /// classes that are not held out; never an [`UNSEEN_CLASS`] model).
    pub fn training(&self, axis: Axis) -> Vec<&'static str> {
        holdable(axis)
            .into_iter()
            .filter(|f| !self.held_out(axis).contains(f))
            .collect()
    }

    /// Draws a flight's families: from the training families, or for a
    /// shifted or unseen-class flight from the held-out ones (axes with
    /// nothing held out fall back to their training families). The airframe
    /// is a class (by [`Class::share`]) and then one of its models:
    /// training models for training flights, held-out models (of the
    /// classes that have one) for shifted flights, [`UNSEEN_CLASS`] models
    /// for unseen-class flights.
    pub fn draw(&self, pool: Pool, rng: &mut impl Rng) -> FlightStyle {
        let (airframe, model) = self.draw_airframe(pool, rng);
        let mut pick = |axis: Axis| {
            let held = self.held_out(axis);
            let from = if pool != Pool::Training && !held.is_empty() {
                held.to_vec()
            } else {
                self.training(axis)
            };
            from[rng.random_range(0..from.len())]
        };
        FlightStyle {
            airframe,
            model,
            background: pick(Axis::Background),
            lighting: pick(Axis::Lighting),
            sensor: pick(Axis::Sensor),
            camera: pick(Axis::Camera),
        }
    }

    fn draw_airframe(&self, pool: Pool, rng: &mut impl Rng) -> (&'static str, &'static str) {
        let held = self.held_out(Axis::Airframe);
        let wanted = |m: &Model| match pool {
            Pool::UnseenClass => true,
            Pool::Shifted if !held.is_empty() => held.contains(&m.name()),
            _ => !held.contains(&m.name()),
        };
        let candidates: Vec<(&'static Class, Vec<&'static str>)> = CLASSES
            .iter()
            .filter(|c| c.unseen() == (pool == Pool::UnseenClass))
            .map(|c| {
                let models = c.models.iter().filter(|&m| wanted(m)).map(Model::name);
                (c, models.collect::<Vec<_>>())
            })
            .filter(|(_, models)| !models.is_empty())
            .collect();
        let shares: Vec<f64> = candidates.iter().map(|(c, _)| c.share).collect();
        // Never empty: every trained class keeps a training model
        // (`from_specs`), the held-out list is only used when it is not
        // empty, and the unseen class has models.
        let (class, models) = &candidates[weighted(&shares, rng)];
        (class.name, models[rng.random_range(0..models.len())])
    }
}

/// Why `name` cannot be held out on `axis`, in words that say what can.
fn unknown_hold_out(spec: &str, axis: Axis, name: &str, known: &[&str]) -> String {
    if axis != Axis::Airframe {
        return format!(
            "--hold-out {spec:?}: no {axis} family {name:?} (known: {})",
            known.join(", ")
        );
    }
    if let Some(c) = CLASSES.iter().find(|c| c.name == name) {
        if c.unseen() {
            return format!(
                "--hold-out {spec:?}: {name:?} is the unseen airframe class, never drawn by training or shifted flights (its split: --unseen-class-flights)"
            );
        }
        let models: Vec<&str> = c.models.iter().map(Model::name).collect();
        return format!(
            "--hold-out {spec:?}: {name:?} is an airframe class; name some of its models instead ({})",
            models.join(", ")
        );
    }
    if CLASSES
        .iter()
        .any(|c| c.unseen() && c.models.iter().any(|m| m.name() == name))
    {
        return format!(
            "--hold-out {spec:?}: {name:?} is a model of the unseen class {UNSEEN_CLASS}, never drawn by training or shifted flights (its split: --unseen-class-flights)"
        );
    }
    format!(
        "--hold-out {spec:?}: no airframe model {name:?} (known: {})",
        known.join(", ")
    )
}

/// The families one flight was drawn from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct FlightStyle {
    /// The airframe class.
    pub airframe: &'static str,
    /// The airframe model (of that class).
    pub model: &'static str,
    pub background: &'static str,
    pub lighting: &'static str,
    pub sensor: &'static str,
    pub camera: &'static str,
}

impl FlightStyle {
    /// The original generator's look, recorded for sets made without
    /// `--families` (its airframes come from the original catalogue).
    pub const CLASSIC: FlightStyle = FlightStyle {
        airframe: "classic",
        model: "classic",
        background: "sky",
        lighting: "daylight",
        sensor: "clean",
        camera: "fixed",
    };

    /// Frame sizes and HFOV range of this flight's camera family.
    pub fn camera_family(&self) -> Option<CameraFamily> {
        CAMERAS.iter().find(|c| c.0 == self.camera).map(|c| c.1)
    }
}

#[cfg(test)]
mod tests {
    use super::super::drone::find_model;
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn default_plan_holds_out_something_on_every_axis_and_keeps_training_families() {
        let plan = StylePlan::default();
        for axis in Axis::ALL {
            assert!(!plan.held_out(axis).is_empty(), "{axis}");
            assert!(!plan.training(axis).is_empty(), "{axis}");
        }
        // Every camera family has its sizes and field of view.
        for name in families_of(Axis::Camera) {
            let style = FlightStyle {
                camera: name,
                ..FlightStyle::CLASSIC
            };
            assert!(style.camera_family().is_some(), "{name}");
        }
        // Every trained class has a held-out and a training model; the
        // unseen class has neither.
        let (held, train) = (plan.held_out(Axis::Airframe), plan.training(Axis::Airframe));
        for c in &CLASSES {
            let names: Vec<&str> = c.models.iter().map(Model::name).collect();
            let has = |list: &[&str]| names.iter().any(|n| list.contains(n));
            assert_eq!(has(held), !c.unseen(), "{}", c.name);
            assert_eq!(has(&train), !c.unseen(), "{}", c.name);
        }
    }

    #[test]
    fn the_airframe_catalogue_matches_the_classes() {
        assert_eq!(
            families_of(Axis::Airframe),
            CLASSES.iter().map(|c| c.name).collect::<Vec<_>>()
        );
        // Each model is described as `name span m`, marked where held out.
        for f in FAMILIES.iter().filter(|f| f.axis == Axis::Airframe) {
            assert!(
                !f.held_out_by_default,
                "{}: models are held out, not classes",
                f.name
            );
            let class = CLASSES.iter().find(|c| c.name == f.name);
            for m in class.map_or(&[][..], |c| c.models) {
                let at = f.what.find(&format!("{} ", m.name()));
                let rest = at.map_or("", |i| &f.what[i..]);
                let entry = rest.split([',', ';']).next().unwrap_or(rest);
                let span = entry
                    .split_whitespace()
                    .nth(1)
                    .and_then(|s| s.parse::<f64>().ok());
                assert!(
                    span.is_some_and(|s| (s - m.span_m()).abs() < 0.005),
                    "{}: {:?} for {} {}",
                    f.name,
                    entry,
                    m.name(),
                    m.span_m()
                );
                assert_eq!(entry.contains("held out"), m.held_out_by_default, "{entry}");
            }
        }
    }

    #[test]
    fn shifted_flights_never_draw_a_training_family_or_model() {
        let plan = StylePlan::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut classes = std::collections::BTreeMap::new();
        for _ in 0..400 {
            let s = plan.draw(Pool::Shifted, &mut rng);
            let t = plan.draw(Pool::Training, &mut rng);
            for (axis, shifted, train) in [
                (Axis::Airframe, s.model, t.model),
                (Axis::Background, s.background, t.background),
                (Axis::Lighting, s.lighting, t.lighting),
                (Axis::Sensor, s.sensor, t.sensor),
                (Axis::Camera, s.camera, t.camera),
            ] {
                assert!(plan.held_out(axis).contains(&shifted), "{axis} {shifted}");
                assert!(plan.training(axis).contains(&train), "{axis} {train}");
                assert!(!plan.training(axis).contains(&shifted), "{axis} {shifted}");
            }
            for style in [s, t] {
                let (class, _) = find_model(style.model).expect("drawn from the catalogue");
                assert_eq!(class.name, style.airframe);
                assert_ne!(style.airframe, UNSEEN_CLASS);
            }
            *classes.entry((t.airframe, false)).or_insert(0u32) += 1;
            *classes.entry((s.airframe, true)).or_insert(0u32) += 1;
        }
        // Every trained class is drawn by both, training at about its share.
        for c in trained_classes() {
            assert!(classes.contains_key(&(c.name, true)), "shifted {}", c.name);
            let n = classes.get(&(c.name, false)).copied().unwrap_or(0);
            let share = f64::from(n) / 400.0;
            assert!((share - c.share).abs() < 0.08, "{} {share}", c.name);
        }
    }

    #[test]
    fn unseen_class_flights_draw_only_the_unseen_class_and_held_out_families() {
        let plan = StylePlan::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let mut models = std::collections::BTreeSet::new();
        for _ in 0..100 {
            let u = plan.draw(Pool::UnseenClass, &mut rng);
            assert_eq!(u.airframe, UNSEEN_CLASS);
            assert!(find_model(u.model).is_some_and(|(c, _)| c.name == UNSEEN_CLASS));
            assert!(!plan.training(Axis::Airframe).contains(&u.model));
            assert!(!plan.held_out(Axis::Airframe).contains(&u.model));
            models.insert(u.model);
            for (axis, f) in [
                (Axis::Background, u.background),
                (Axis::Lighting, u.lighting),
                (Axis::Sensor, u.sensor),
                (Axis::Camera, u.camera),
            ] {
                assert!(plan.held_out(axis).contains(&f), "{axis} {f}");
            }
        }
        assert_eq!(models.len(), 2, "both tricopters: {models:?}");
    }

    #[test]
    fn hold_out_specs_are_checked_and_named() {
        let plan = StylePlan::from_specs(&["background=terrain,urban".into()]).unwrap();
        assert_eq!(plan.training(Axis::Background), ["sky"]);
        let plan = StylePlan::from_specs(&["camera=none".into()]).unwrap();
        assert!(plan.held_out(Axis::Camera).is_empty());
        let plan = StylePlan::from_specs(&["airframe=octo,mapping-wing".into()]).unwrap();
        assert_eq!(plan.held_out(Axis::Airframe), ["octo", "mapping-wing"]);
        assert!(plan.training(Axis::Airframe).contains(&"white-quad"));
        // Shifted flights then draw only from the classes with a held-out model.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        for _ in 0..50 {
            let s = plan.draw(Pool::Shifted, &mut rng);
            assert!(["octo", "mapping-wing"].contains(&s.model), "{}", s.model);
        }
        // Nothing held out: shifted flights fall back to the training models.
        let plan = StylePlan::from_specs(&["airframe=none".into()]).unwrap();
        let s = plan.draw(Pool::Shifted, &mut rng);
        assert!(plan.training(Axis::Airframe).contains(&s.model));
        for (spec, needle) in [
            ("sensor", "AXIS=FAMILY"),
            ("colour=red", "unknown axis"),
            ("airframe=blimp", "no airframe model \"blimp\""),
            ("airframe=fixed-wing", "is an airframe class"),
            ("airframe=tricopter", "unseen airframe class"),
            ("airframe=tri-y", "model of the unseen class tricopter"),
            (
                "airframe=heavy-hex,octo,coax-x8,compact-hex,heavy-x6",
                "leaves no hexa-octo airframe model",
            ),
            ("sensor=fuzzy", "no sensor family \"fuzzy\""),
            (
                "background=sky,terrain,urban",
                "leaves no background family",
            ),
        ] {
            let e = StylePlan::from_specs(&[spec.into()])
                .unwrap_err()
                .to_string();
            assert!(e.contains(needle), "{spec}: {e}");
        }
    }

    #[test]
    fn weighted_draws_follow_the_weights() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut n = [0u32; 3];
        for _ in 0..3000 {
            n[weighted(&[0.5, 0.0, 0.25], &mut rng)] += 1;
        }
        assert_eq!(n[1], 0);
        assert!((1800..2200).contains(&n[0]), "{n:?}");
        assert!(weighted(&[0.0, 0.0], &mut rng) < 2);
    }
}
