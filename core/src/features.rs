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
}

/// Everything about the frame that features may depend on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxContext {
    pub frame: FrameSize,
    pub intrinsics: Option<Intrinsics>,
}

impl BoxFeatureSet {
    /// Every set this build implements.
    pub const ALL: [BoxFeatureSet; 1] = [BoxFeatureSet::WhAreaAspect];

    /// The name stored in model metadata.
    pub const fn name(self) -> &'static str {
        match self {
            BoxFeatureSet::WhAreaAspect => "wh_area_aspect",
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
            BoxFeatureSet::WhAreaAspect => 4,
        }
    }

    /// Whether the set needs camera intrinsics in the request.
    pub const fn needs_intrinsics(self) -> bool {
        match self {
            BoxFeatureSet::WhAreaAspect => false,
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
                let values = [w, h, w * h, w / (h + 1e-6)];
                for (o, v) in out.iter_mut().zip(values) {
                    *o = v as f32;
                }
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
