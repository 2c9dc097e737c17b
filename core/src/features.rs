//! Box features: the geometric half of the model's input.
//!
//! Feature sets are *named* and recorded in the model file, so a model that
//! wants other features (centre position, intrinsics-normalised angular size)
//! declares a new name and the server computes whatever the loaded model asks
//! for, with this one implementation.

use crate::error::{Error, Result};
use crate::geometry::{BoxPx, FrameSize, Intrinsics};

/// A named set of box features.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BoxFeatureSet {
    /// `[w, h, w·h, w/(h+1e-6)]`, w and h being the box size divided by the
    /// frame width and height: the paper authors' definition.
    WhAreaAspect,
    /// `[α, β, α·β, α/(β+1e-6)]` with α = w/fx and β = h/fy, the box's
    /// angular width and height in radians (small-angle). The paper's
    /// features divide by the frame size, which makes a box's value depend on
    /// the lens: the same drone at the same range is twice as wide on a lens
    /// of half the field of view. Dividing by the focal length in pixels
    /// removes both lens and resolution, so a model trained on one camera can
    /// serve another. Needs the request's intrinsics.
    AngularSize,
}

/// `[w, h, w·h, w/(h+1e-6)]` for a box size in whatever unit the set uses.
fn write_size_features(w: f64, h: f64, out: &mut [f32]) {
    let values = [w, h, w * h, w / (h + 1e-6)];
    for (o, v) in out.iter_mut().zip(values) {
        *o = v as f32;
    }
}

/// Everything about the frame that features may depend on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxContext {
    pub frame: FrameSize,
    pub intrinsics: Option<Intrinsics>,
}

impl BoxFeatureSet {
    /// Every set this build implements.
    pub const ALL: [BoxFeatureSet; 2] = [BoxFeatureSet::WhAreaAspect, BoxFeatureSet::AngularSize];

    /// The name stored in model metadata.
    pub const fn name(self) -> &'static str {
        match self {
            BoxFeatureSet::WhAreaAspect => "wh_area_aspect",
            BoxFeatureSet::AngularSize => "angular_size",
        }
    }

    /// Looks a set up by its metadata name.
    pub fn from_name(name: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|s| s.name() == name)
            .ok_or_else(|| Error::UnknownFeatureSet(name.to_owned()))
    }

    /// Number of features, i.e. the model's `bbox` input width.
    pub const fn dim(self) -> usize {
        match self {
            BoxFeatureSet::WhAreaAspect | BoxFeatureSet::AngularSize => 4,
        }
    }

    /// Whether the set needs camera intrinsics in the request.
    pub const fn needs_intrinsics(self) -> bool {
        match self {
            BoxFeatureSet::WhAreaAspect => false,
            BoxFeatureSet::AngularSize => true,
        }
    }

    /// Writes this set's features for `bx` into `out` (length [`Self::dim`]).
    /// The box must already be valid ([`BoxPx::validate`]); the unclipped box
    /// size is used, as the reference implementation uses the label's size.
    pub fn compute_into(self, bx: &BoxPx, ctx: &BoxContext, out: &mut [f32]) -> Result<()> {
        if out.len() != self.dim() {
            return Err(Error::BufferSize {
                need: self.dim(),
                got: out.len(),
            });
        }
        bx.validate()?;
        match self {
            BoxFeatureSet::WhAreaAspect => {
                let w = f64::from(bx.width) / f64::from(ctx.frame.width);
                let h = f64::from(bx.height) / f64::from(ctx.frame.height);
                write_size_features(w, h, out);
            }
            BoxFeatureSet::AngularSize => {
                let k = ctx.intrinsics.ok_or(Error::Intrinsics {
                    set: self.name(),
                    reason: "none given".into(),
                })?;
                if !(k.fx.is_finite() && k.fy.is_finite() && k.fx > 0.0 && k.fy > 0.0) {
                    return Err(Error::Intrinsics {
                        set: self.name(),
                        reason: format!(
                            "fx and fy must be finite and > 0, got {} and {}",
                            k.fx, k.fy
                        ),
                    });
                }
                write_size_features(f64::from(bx.width) / k.fx, f64::from(bx.height) / k.fy, out);
            }
        }
        // A finite box can still be absurd enough (say 1e38 px on a small
        // frame) to overflow f32; the model must never see inf.
        if let Some(&value) = out.iter().find(|v| !v.is_finite()) {
            return Err(Error::NonFiniteBox {
                field: "feature",
                value,
            });
        }
        Ok(())
    }

    /// Convenience for callers that want an owned vector.
    pub fn compute(self, bx: &BoxPx, ctx: &BoxContext) -> Result<Vec<f32>> {
        let mut out = vec![0.0; self.dim()];
        self.compute_into(bx, ctx, &mut out)?;
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ctx(w: u32, h: u32) -> BoxContext {
        BoxContext {
            frame: FrameSize::new(w, h).unwrap(),
            intrinsics: None,
        }
    }

    #[test]
    fn wh_area_aspect_matches_hand_computation() {
        // 384×216 box on a 3840×2160 frame: w = 0.1, h = 0.1, area 0.01,
        // aspect 0.1 / 0.100001 = 0.999990000099999.
        let b = BoxPx {
            x_min: 100.0,
            y_min: 50.0,
            width: 384.0,
            height: 216.0,
        };
        let f = BoxFeatureSet::WhAreaAspect
            .compute(&b, &ctx(3840, 2160))
            .unwrap();
        assert_eq!(f, vec![0.1, 0.1, 0.01, 0.999_990_000_1_f64 as f32]);

        // 30×10 on 100×50: w = 0.3, h = 0.2, area 0.06, aspect 0.3/0.200001.
        let b = BoxPx {
            x_min: 0.0,
            y_min: 0.0,
            width: 30.0,
            height: 10.0,
        };
        let f = BoxFeatureSet::WhAreaAspect
            .compute(&b, &ctx(100, 50))
            .unwrap();
        assert_eq!(f[0], 0.3);
        assert_eq!(f[1], 0.2);
        assert_eq!(f[2], 0.06);
        assert_eq!(f[3], (0.3_f64 / 0.200_001) as f32);
        assert!((f[3] - 1.499_992_5).abs() < 1e-6);
    }

    #[test]
    fn angular_size_divides_by_focal_length_and_needs_intrinsics() {
        // 40×20 px at fx = 2000, fy = 1000: α = 0.02, β = 0.02.
        let b = BoxPx {
            x_min: 10.0,
            y_min: 10.0,
            width: 40.0,
            height: 20.0,
        };
        let k = Intrinsics {
            fx: 2000.0,
            fy: 1000.0,
            cx: 960.0,
            cy: 540.0,
        };
        let with = BoxContext {
            intrinsics: Some(k),
            ..ctx(1920, 1080)
        };
        let f = BoxFeatureSet::AngularSize.compute(&b, &with).unwrap();
        assert_eq!(f[0], 0.02);
        assert_eq!(f[1], 0.02);
        assert_eq!(f[2], (0.02_f64 * 0.02) as f32);
        assert_eq!(f[3], (0.02_f64 / 0.020_001) as f32);
        // The same drone on a 4K sensor with twice the focal length gives
        // the same features; the frame-normalised set does not.
        let b4k = BoxPx {
            width: 80.0,
            height: 40.0,
            ..b
        };
        let with4k = BoxContext {
            intrinsics: Some(Intrinsics {
                fx: 4000.0,
                fy: 2000.0,
                ..k
            }),
            ..ctx(3840, 2160)
        };
        assert_eq!(
            BoxFeatureSet::AngularSize.compute(&b4k, &with4k).unwrap(),
            f
        );
        assert!(BoxFeatureSet::AngularSize.needs_intrinsics());
        assert!(matches!(
            BoxFeatureSet::AngularSize.compute(&b, &ctx(1920, 1080)),
            Err(Error::Intrinsics {
                set: "angular_size",
                ..
            })
        ));
        let zero = BoxContext {
            intrinsics: Some(Intrinsics { fx: 0.0, ..k }),
            ..ctx(1920, 1080)
        };
        assert!(matches!(
            BoxFeatureSet::AngularSize.compute(&b, &zero),
            Err(Error::Intrinsics { .. })
        ));
    }

    #[test]
    fn names_round_trip_and_unknown_is_typed() {
        for s in BoxFeatureSet::ALL {
            assert_eq!(BoxFeatureSet::from_name(s.name()), Ok(s));
        }
        assert_eq!(
            BoxFeatureSet::from_name("nope"),
            Err(Error::UnknownFeatureSet("nope".into()))
        );
    }

    #[test]
    fn wrong_buffer_and_bad_box_are_errors() {
        let b = BoxPx {
            x_min: 0.0,
            y_min: 0.0,
            width: 3.0,
            height: 3.0,
        };
        let mut short = [0.0; 3];
        assert!(matches!(
            BoxFeatureSet::WhAreaAspect.compute_into(&b, &ctx(10, 10), &mut short),
            Err(Error::BufferSize { need: 4, got: 3 })
        ));
        let bad = BoxPx {
            width: f32::NAN,
            ..b
        };
        assert!(
            BoxFeatureSet::WhAreaAspect
                .compute(&bad, &ctx(10, 10))
                .is_err()
        );
    }
}
