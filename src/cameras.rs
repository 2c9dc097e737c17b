//! The camera table: a focal length per `camera_id`, so trackers need not
//! send `intrinsics` with every frame.
//!
//! `[cameras.<camera_id>]` in the config gives either `fx` (and optionally
//! `fy`, `cx`, `cy`) in pixels, or `hfov_deg` (and optionally `vfov_deg`)
//! with the frame size `width` × `height` it applies to. [`CameraTable::new`]
//! checks every entry once at start-up (naming the bad key) and turns it
//! into pinhole intrinsics; validation looks a request's camera up in it
//! when the request has no intrinsics of its own and the model needs them.
//!
//! A request whose frame size differs from the entry's `width` × `height`
//! gets the entry's intrinsics scaled to its size when it is a uniform
//! resize of that size (the two scale factors agree within
//! [`ASPECT_TOLERANCE`]: a camera streaming a downscaled copy), and is
//! refused otherwise (another aspect ratio is a sensor crop or another mode,
//! whose focal length the table cannot know). An `fx` entry without a size
//! applies to every frame size unchanged.

use std::collections::{BTreeMap, HashMap};

use dronedar_core::geometry::{FrameSize, Intrinsics};
use serde::Deserialize;

use crate::error::ServerError;
use crate::limits::Limits;

/// How far apart the x and y scale factors between the configured and the
/// request's frame size may be for the frame to count as a uniform resize:
/// 1 % (1920×1080 → 854×480 is 0.1 %).
pub const ASPECT_TOLERANCE: f64 = 0.01;

/// One `[cameras.<camera_id>]` entry as written in the config.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Focal length along x, pixels of the `width` × `height` frame (or of
    /// any frame, when no size is given).
    pub fx: Option<f64>,
    /// Focal length along y, pixels; defaults to `fx` (square pixels).
    pub fy: Option<f64>,
    /// Principal point x, pixels; defaults to the frame's centre.
    pub cx: Option<f64>,
    /// Principal point y, pixels; defaults to the frame's centre.
    pub cy: Option<f64>,
    /// Horizontal field of view, degrees, in (0, 180); needs `width` and
    /// `height`. Excludes `fx`/`fy`.
    pub hfov_deg: Option<f64>,
    /// Vertical field of view, degrees, in (0, 180); only with `hfov_deg`.
    /// Without it `fy = fx` (square pixels).
    pub vfov_deg: Option<f64>,
    /// Frame width the entry describes, pixels.
    pub width: Option<u32>,
    /// Frame height the entry describes, pixels.
    pub height: Option<u32>,
}

/// A checked entry: intrinsics in pixels of `size` (of any frame if None).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub fx: f64,
    pub fy: f64,
    pub cx: Option<f64>,
    pub cy: Option<f64>,
    pub size: Option<FrameSize>,
}

/// Every configured camera, checked; built once at start-up.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CameraTable {
    cameras: HashMap<String, Camera>,
}

/// `id` as a TOML key: bare when TOML allows it, else a quoted string.
pub fn toml_key(id: &str) -> String {
    let bare = !id.is_empty()
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
    if bare {
        id.to_owned()
    } else {
        format!("{id:?}")
    }
}

/// Focal length in pixels of a `side`-pixel frame whose field of view
/// across that side is `fov_deg`: (side / 2) / tan(fov / 2).
pub fn focal_from_fov(side: u32, fov_deg: f64) -> f64 {
    (f64::from(side) / 2.0) / (fov_deg.to_radians() / 2.0).tan()
}

fn bad(id: &str, field: &str, reason: impl Into<String>) -> ServerError {
    let key = if field.is_empty() {
        format!("cameras.{}", toml_key(id))
    } else {
        format!("cameras.{}.{field}", toml_key(id))
    };
    ServerError::Config {
        key,
        reason: reason.into(),
    }
}

fn positive(id: &str, field: &str, v: f64) -> Result<f64, ServerError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(bad(id, field, format!("must be finite and > 0 (got {v})")))
    }
}

fn finite(id: &str, field: &str, v: Option<f64>) -> Result<Option<f64>, ServerError> {
    match v {
        Some(v) if !v.is_finite() => Err(bad(id, field, format!("must be finite (got {v})"))),
        v => Ok(v),
    }
}

fn fov(id: &str, field: &str, v: f64) -> Result<f64, ServerError> {
    if v.is_finite() && v > 0.0 && v < 180.0 {
        Ok(v)
    } else {
        Err(bad(id, field, format!("must be in (0, 180) (got {v})")))
    }
}

impl Camera {
    /// Checks one entry and turns it into intrinsics.
    pub fn new(id: &str, c: &CameraConfig, limits: &Limits) -> Result<Self, ServerError> {
        if id.is_empty() {
            return Err(bad(
                id,
                "",
                "a camera id must not be empty (requests without a camera_id are not looked up)",
            ));
        }
        if id.len() > limits.max_id_bytes {
            return Err(bad(
                id,
                "",
                format!(
                    "the camera id is {} bytes, above limits.max_id_bytes ({}): no request can name it",
                    id.len(),
                    limits.max_id_bytes
                ),
            ));
        }
        let size = match (c.width, c.height) {
            (None, None) => None,
            (Some(w), Some(h)) => Some(FrameSize::new(w, h).map_err(|_| {
                let field = if w == 0 { "width" } else { "height" };
                bad(id, field, "must be ≥ 1")
            })?),
            (Some(_), None) => return Err(bad(id, "height", "must be given with width")),
            (None, Some(_)) => return Err(bad(id, "width", "must be given with height")),
        };
        let cx = finite(id, "cx", c.cx)?;
        let cy = finite(id, "cy", c.cy)?;
        let (fx, fy) = match (c.fx, c.hfov_deg) {
            (Some(_), Some(_)) => {
                return Err(bad(
                    id,
                    "hfov_deg",
                    "given together with fx: give fx (and fy) or hfov_deg, not both",
                ));
            }
            (None, None) => {
                let reason = if c.fy.is_some() || c.vfov_deg.is_some() {
                    "needs fx (fy alone is not enough) or hfov_deg (vfov_deg alone is not enough)"
                } else {
                    "needs a focal length: fx (and optionally fy) in pixels, or hfov_deg with width and height"
                };
                return Err(bad(id, "", reason));
            }
            (Some(fx), None) => {
                if c.vfov_deg.is_some() {
                    return Err(bad(
                        id,
                        "vfov_deg",
                        "only goes with hfov_deg; with fx give fy",
                    ));
                }
                let fx = positive(id, "fx", fx)?;
                let fy = positive(id, "fy", c.fy.unwrap_or(fx))?;
                (fx, fy)
            }
            (None, Some(hfov)) => {
                if c.fy.is_some() {
                    return Err(bad(
                        id,
                        "fy",
                        "only goes with fx; with hfov_deg give vfov_deg",
                    ));
                }
                let hfov = fov(id, "hfov_deg", hfov)?;
                let Some(size) = size else {
                    return Err(bad(
                        id,
                        "hfov_deg",
                        "needs width and height (the frame size the field of view spans)",
                    ));
                };
                let fx = focal_from_fov(size.width, hfov);
                let fy = match c.vfov_deg {
                    Some(v) => focal_from_fov(size.height, fov(id, "vfov_deg", v)?),
                    None => fx,
                };
                let fx = positive(id, "hfov_deg", fx)?;
                let fy = positive(id, "vfov_deg", fy)?;
                (fx, fy)
            }
        };
        Ok(Camera {
            fx,
            fy,
            cx,
            cy,
            size,
        })
    }

    /// Intrinsics for a frame of `frame`'s size, or why there are none.
    pub fn intrinsics(&self, id: &str, frame: FrameSize) -> Result<Intrinsics, ServerError> {
        let (fw, fh) = (f64::from(frame.width), f64::from(frame.height));
        let (sx, sy) = match self.size {
            None => (1.0, 1.0),
            Some(s) if s == frame => (1.0, 1.0),
            Some(s) => {
                let (sx, sy) = (fw / f64::from(s.width), fh / f64::from(s.height));
                if (sx / sy - 1.0).abs() > ASPECT_TOLERANCE {
                    return Err(ServerError::InvalidArgument(format!(
                        "camera {id:?} is configured for {}×{} frames ([cameras.{}] width, height) \
                         and this {}×{} frame is not a uniform resize of that: send intrinsics \
                         in the request or configure the camera at this size",
                        s.width,
                        s.height,
                        toml_key(id),
                        frame.width,
                        frame.height
                    )));
                }
                (sx, sy)
            }
        };
        let k = Intrinsics {
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: self.cx.map_or(fw / 2.0, |c| c * sx),
            cy: self.cy.map_or(fh / 2.0, |c| c * sy),
        };
        let ok = [k.fx, k.fy, k.cx, k.cy].iter().all(|v| v.is_finite());
        if !ok {
            return Err(ServerError::InvalidArgument(format!(
                "camera {id:?}: [cameras.{}] scaled to the {}×{} frame gives non-finite intrinsics",
                toml_key(id),
                frame.width,
                frame.height
            )));
        }
        Ok(k)
    }
}

impl CameraTable {
    /// Checks every entry; the error names the first bad key.
    pub fn new(
        entries: &BTreeMap<String, CameraConfig>,
        limits: &Limits,
    ) -> Result<Self, ServerError> {
        let cameras = entries
            .iter()
            .map(|(id, c)| Camera::new(id, c, limits).map(|cam| (id.clone(), cam)))
            .collect::<Result<_, _>>()?;
        Ok(Self { cameras })
    }

    pub fn get(&self, camera_id: &str) -> Option<&Camera> {
        self.cameras.get(camera_id)
    }

    pub fn len(&self) -> usize {
        self.cameras.len()
    }

    pub fn is_empty(&self) -> bool {
        self.cameras.is_empty()
    }

    /// The configured camera ids, sorted.
    pub fn ids(&self) -> Vec<String> {
        let mut ids: Vec<String> = self.cameras.keys().cloned().collect();
        ids.sort();
        ids
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(f: impl FnOnce(&mut CameraConfig)) -> CameraConfig {
        let mut c = CameraConfig::default();
        f(&mut c);
        c
    }

    fn err(id: &str, c: &CameraConfig) -> String {
        Camera::new(id, c, &Limits::default())
            .unwrap_err()
            .to_string()
    }

    fn size(w: u32, h: u32) -> FrameSize {
        FrameSize::new(w, h).unwrap()
    }

    #[test]
    fn hfov_gives_the_pinhole_focal_length() {
        // 90° across 1920 px: tan 45° = 1, so fx = 960.
        assert!((focal_from_fov(1920, 90.0) - 960.0).abs() < 1e-9);
        // 60° across 1280 px: 640 / tan 30° = 640·√3.
        assert!((focal_from_fov(1280, 60.0) - 640.0 * 3f64.sqrt()).abs() < 1e-9);

        let cam = Camera::new(
            "north-mast",
            &entry(|c| {
                c.hfov_deg = Some(90.0);
                c.width = Some(1920);
                c.height = Some(1080);
            }),
            &Limits::default(),
        )
        .unwrap();
        // Square pixels: fy = fx; principal point at the centre.
        let k = cam.intrinsics("north-mast", size(1920, 1080)).unwrap();
        assert!((k.fx - 960.0).abs() < 1e-9 && (k.fy - 960.0).abs() < 1e-9);
        assert_eq!((k.cx, k.cy), (960.0, 540.0));

        let cam = Camera::new(
            "c",
            &entry(|c| {
                c.hfov_deg = Some(90.0);
                c.vfov_deg = Some(60.0);
                c.width = Some(1920);
                c.height = Some(1080);
            }),
            &Limits::default(),
        )
        .unwrap();
        assert!((cam.fy - 540.0 * 3f64.sqrt()).abs() < 1e-9, "{}", cam.fy);
    }

    #[test]
    fn other_frame_sizes_scale_when_uniform_and_are_refused_otherwise() {
        let cam = Camera::new(
            "c",
            &entry(|c| {
                c.fx = Some(1000.0);
                c.fy = Some(1100.0);
                c.cx = Some(950.0);
                c.width = Some(1920);
                c.height = Some(1080);
            }),
            &Limits::default(),
        )
        .unwrap();
        let k = cam.intrinsics("c", size(960, 540)).unwrap();
        assert_eq!((k.fx, k.fy, k.cx, k.cy), (500.0, 550.0, 475.0, 270.0));
        // 854×480 is how 16:9 is usually halved-and-a-bit: within 1 %.
        let k = cam.intrinsics("c", size(854, 480)).unwrap();
        assert!((k.fx - 1000.0 * 854.0 / 1920.0).abs() < 1e-9);
        let e = cam.intrinsics("c", size(1440, 1080)).unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        let e = e.to_string();
        assert!(
            e.contains("camera \"c\"") && e.contains("[cameras.c]") && e.contains("1440×1080"),
            "{e}"
        );

        // No size: the same focal length for any frame, centre from the frame.
        let cam = Camera::new("c", &entry(|c| c.fx = Some(800.0)), &Limits::default()).unwrap();
        let k = cam.intrinsics("c", size(640, 480)).unwrap();
        assert_eq!((k.fx, k.fy, k.cx, k.cy), (800.0, 800.0, 320.0, 240.0));
    }

    #[test]
    fn bad_entries_name_the_key() {
        type Mutation = fn(&mut CameraConfig);
        fn hfov(c: &mut CameraConfig) {
            c.hfov_deg = Some(50.0);
            c.width = Some(1920);
            c.height = Some(1080);
        }
        let cases: Vec<(Mutation, &str, &str)> = vec![
            (|_| {}, "cameras.north-mast:", "needs a focal length"),
            (
                |c| {
                    c.hfov_deg = Some(180.0);
                    c.width = Some(1920);
                    c.height = Some(1080);
                },
                "cameras.north-mast.hfov_deg:",
                "must be in (0, 180)",
            ),
            (
                |c| {
                    c.hfov_deg = Some(0.0);
                    c.width = Some(1920);
                    c.height = Some(1080);
                },
                "cameras.north-mast.hfov_deg:",
                "must be in (0, 180)",
            ),
            (
                |c| {
                    c.hfov_deg = Some(f64::NAN);
                    c.width = Some(1920);
                    c.height = Some(1080);
                },
                "cameras.north-mast.hfov_deg:",
                "must be in (0, 180)",
            ),
            (
                |c| {
                    c.hfov_deg = Some(50.0);
                    c.fx = Some(800.0);
                },
                "cameras.north-mast.hfov_deg:",
                "not both",
            ),
            (
                |c| c.hfov_deg = Some(50.0),
                "cameras.north-mast.hfov_deg:",
                "needs width and height",
            ),
            (
                |c| {
                    c.hfov_deg = Some(50.0);
                    c.width = Some(1920);
                },
                "cameras.north-mast.height:",
                "with width",
            ),
            (
                |c| {
                    c.hfov_deg = Some(50.0);
                    c.width = Some(0);
                    c.height = Some(1080);
                },
                "cameras.north-mast.width:",
                "≥ 1",
            ),
            (
                |c| {
                    c.hfov_deg = Some(50.0);
                    c.width = Some(1920);
                    c.height = Some(1080);
                    c.vfov_deg = Some(-3.0);
                },
                "cameras.north-mast.vfov_deg:",
                "(0, 180)",
            ),
            (
                |c| {
                    c.hfov_deg = Some(50.0);
                    c.width = Some(1920);
                    c.height = Some(1080);
                    c.fy = Some(800.0);
                },
                "cameras.north-mast.fy:",
                "only goes with fx",
            ),
            (
                |c| c.fx = Some(f64::INFINITY),
                "cameras.north-mast.fx:",
                "finite",
            ),
            (|c| c.fx = Some(-1.0), "cameras.north-mast.fx:", "> 0"),
            (
                |c| {
                    c.fx = Some(800.0);
                    c.fy = Some(f64::NAN);
                },
                "cameras.north-mast.fy:",
                "finite",
            ),
            (
                |c| {
                    c.fx = Some(800.0);
                    c.cx = Some(f64::NEG_INFINITY);
                },
                "cameras.north-mast.cx:",
                "finite",
            ),
            (
                |c| {
                    c.fx = Some(800.0);
                    c.vfov_deg = Some(40.0);
                },
                "cameras.north-mast.vfov_deg:",
                "only goes with hfov_deg",
            ),
            (|c| c.fy = Some(800.0), "cameras.north-mast:", "fy alone"),
            (
                |c| {
                    hfov(c);
                    c.cy = Some(f64::NAN);
                },
                "cameras.north-mast.cy:",
                "finite",
            ),
            (
                |c| {
                    c.fx = Some(800.0);
                    c.height = Some(1080);
                },
                "cameras.north-mast.width:",
                "with height",
            ),
        ];
        for (mutate, key, reason) in cases {
            let e = err("north-mast", &entry(mutate));
            assert!(
                e.contains(key) && e.contains(reason),
                "{e:?} should name {key} and say {reason}"
            );
        }
        // A sane entry of each kind passes.
        Camera::new("north-mast", &entry(hfov), &Limits::default()).unwrap();
        Camera::new("n", &entry(|c| c.fx = Some(800.0)), &Limits::default()).unwrap();
    }

    #[test]
    fn ids_that_no_request_can_send_are_refused_and_odd_ids_are_quoted() {
        let fx = entry(|c| c.fx = Some(800.0));
        let e = err("", &fx);
        assert!(e.contains("cameras.\"\"") && e.contains("empty"), "{e}");
        let long = "x".repeat(300);
        let e = err(&long, &fx);
        assert!(e.contains("limits.max_id_bytes"), "{e}");
        let e = err("mast 2.east", &entry(|c| c.fx = Some(0.0)));
        assert!(e.contains("cameras.\"mast 2.east\".fx:"), "{e}");
        assert_eq!(toml_key("cam_7-B"), "cam_7-B");
    }

    #[test]
    fn the_table_reports_the_first_bad_entry_and_lists_ids() {
        let mut entries = BTreeMap::new();
        entries.insert("b".to_owned(), entry(|c| c.fx = Some(800.0)));
        entries.insert("a".to_owned(), entry(|c| c.fx = Some(900.0)));
        let t = CameraTable::new(&entries, &Limits::default()).unwrap();
        assert_eq!(t.ids(), ["a", "b"]);
        assert_eq!(t.get("a").map(|c| c.fx), Some(900.0));
        assert!(t.get("A").is_none(), "ids are matched exactly");
        entries.insert("c".to_owned(), entry(|c| c.fx = Some(0.0)));
        let e = CameraTable::new(&entries, &Limits::default()).unwrap_err();
        assert!(e.to_string().contains("cameras.c.fx"), "{e}");
    }
}
