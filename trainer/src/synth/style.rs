//! Style families: the named ways a frame can look, on five axes (airframe,
//! background, lighting, sensor, camera). A flight draws one family per
//! axis. Whole families can be held out of training and reserved for a
//! *shifted* validation and test split, so that a model is judged on
//! airframes, scenery, exposure, optics/compression and cameras that no
//! training frame had: the test a real camera puts a model trained on a
//! renderer through.
//!
//! The families differ in kind, not only in colour (arm counts, fixed wing
//! against multirotor, textured bodies, ground and buildings behind the
//! drone, clipped highlights, shake and JPEG encoders), because that is how
//! a real camera differs from a renderer. `docs/datasets.md` lists them.

use std::fmt;

use rand::Rng;
use serde::Serialize;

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
pub const FAMILIES: [Family; 19] = [
    fam(
        Axis::Airframe,
        "quad",
        "4-arm X quadcopters (mini, folding, racer, white with legs), plain bodies, span 0.22–0.55 m (0.256–0.474 m models × 0.85–1.15)",
        false,
    ),
    fam(
        Axis::Airframe,
        "hexa-octo",
        "6- and 8-arm heavy lifters, plain dark bodies, span 0.51–0.74 m",
        false,
    ),
    fam(
        Axis::Airframe,
        "fixed-wing",
        "small fixed-wing aircraft (fuselage, wing, tailplane, fin), striped or camouflage skin, span 0.51–0.86 m",
        true,
    ),
    fam(
        Axis::Airframe,
        "tricopter",
        "3-arm Y tricopters with textured (striped or camouflage) bodies, span 0.31–0.58 m",
        true,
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

/// Every family name on `axis`, catalogue order.
pub fn families_of(axis: Axis) -> Vec<&'static str> {
    FAMILIES
        .iter()
        .filter(|f| f.axis == axis)
        .map(|f| f.name)
        .collect()
}

/// Which families of each axis training may use; the rest are held out.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StylePlan {
    /// Per axis (in [`Axis::ALL`] order), the held-out family names.
    held_out: [Vec<&'static str>; 5],
}

impl Default for StylePlan {
    /// The documented default hold-out: one or two families on every axis.
    fn default() -> Self {
        let mut held_out: [Vec<&'static str>; 5] = Default::default();
        for f in FAMILIES.iter().filter(|f| f.held_out_by_default) {
            held_out[f.axis.index()].push(f.name);
        }
        Self { held_out }
    }
}

impl StylePlan {
    /// From `AXIS=FAMILY[,FAMILY…]` specs; an axis not named keeps the
    /// default hold-out, `AXIS=none` holds nothing out on it. Every axis
    /// must keep at least one training family.
    pub fn from_specs(specs: &[String]) -> Result<Self> {
        let mut plan = Self::default();
        for spec in specs {
            let (axis, names) = spec.split_once('=').ok_or_else(|| {
                Error::Argument(format!(
                    "--hold-out {spec:?}: expected AXIS=FAMILY[,FAMILY…] (axes: airframe, background, lighting, sensor, camera)"
                ))
            })?;
            let axis = Axis::from_name(axis.trim()).ok_or_else(|| {
                Error::Argument(format!(
                    "--hold-out {spec:?}: unknown axis {axis:?} (airframe, background, lighting, sensor, camera)"
                ))
            })?;
            let known = families_of(axis);
            let mut held = Vec::new();
            for name in names.split(',').map(str::trim).filter(|n| *n != "none") {
                let Some(&n) = known.iter().find(|k| **k == name) else {
                    return Err(Error::Argument(format!(
                        "--hold-out {spec:?}: no {axis} family {name:?} (known: {})",
                        known.join(", ")
                    )));
                };
                if !held.contains(&n) {
                    held.push(n);
                }
            }
            if held.len() == known.len() {
                return Err(Error::Argument(format!(
                    "--hold-out {spec:?} leaves no {axis} family for training"
                )));
            }
            plan.held_out[axis.index()] = held;
        }
        Ok(plan)
    }

    pub fn held_out(&self, axis: Axis) -> &[&'static str] {
        &self.held_out[axis.index()]
    }

    pub fn training(&self, axis: Axis) -> Vec<&'static str> {
        families_of(axis)
            .into_iter()
            .filter(|f| !self.held_out(axis).contains(f))
            .collect()
    }

    /// Draws a flight's families: from the training families, or for a
    /// shifted flight from the held-out ones (axes with nothing held out
    /// fall back to their training families).
    pub fn draw(&self, shifted: bool, rng: &mut impl Rng) -> FlightStyle {
        let mut pick = |axis: Axis| {
            let held = self.held_out(axis);
            let pool = if shifted && !held.is_empty() {
                held.to_vec()
            } else {
                self.training(axis)
            };
            pool[rng.random_range(0..pool.len())]
        };
        FlightStyle {
            airframe: pick(Axis::Airframe),
            background: pick(Axis::Background),
            lighting: pick(Axis::Lighting),
            sensor: pick(Axis::Sensor),
            camera: pick(Axis::Camera),
        }
    }
}

/// The families one flight was drawn from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct FlightStyle {
    pub airframe: &'static str,
    pub background: &'static str,
    pub lighting: &'static str,
    pub sensor: &'static str,
    pub camera: &'static str,
}

impl FlightStyle {
    /// The original generator's look, recorded for sets made without
    /// `--families`.
    pub const CLASSIC: FlightStyle = FlightStyle {
        airframe: "classic",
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
    }

    #[test]
    fn shifted_flights_never_draw_a_training_family() {
        let plan = StylePlan::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..200 {
            let s = plan.draw(true, &mut rng);
            let t = plan.draw(false, &mut rng);
            for (axis, shifted, train) in [
                (Axis::Airframe, s.airframe, t.airframe),
                (Axis::Background, s.background, t.background),
                (Axis::Lighting, s.lighting, t.lighting),
                (Axis::Sensor, s.sensor, t.sensor),
                (Axis::Camera, s.camera, t.camera),
            ] {
                assert!(plan.held_out(axis).contains(&shifted), "{axis} {shifted}");
                assert!(plan.training(axis).contains(&train), "{axis} {train}");
            }
        }
    }

    #[test]
    fn hold_out_specs_are_checked_and_named() {
        let plan = StylePlan::from_specs(&["background=terrain,urban".into()]).unwrap();
        assert_eq!(plan.training(Axis::Background), ["sky"]);
        let plan = StylePlan::from_specs(&["camera=none".into()]).unwrap();
        assert!(plan.held_out(Axis::Camera).is_empty());
        for (spec, needle) in [
            ("sensor", "AXIS=FAMILY"),
            ("colour=red", "unknown axis"),
            ("airframe=blimp", "no airframe family \"blimp\""),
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
}
