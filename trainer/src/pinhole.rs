//! The pinhole baseline: range = focal length (px) × mean drone span / box
//! width (px). It knows the camera and the average drone size and nothing
//! else, so it is the geometric reference a learned model must beat: the
//! gap measures what appearance adds over box size.

use std::path::Path;

use dronedar_core::units::METRES_PER_FOOT;

use crate::dataset::LabelledBox;
use crate::error::{Error, Result};
use crate::scoring::{self, RegimeMetrics};

/// What the baseline assumes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pinhole {
    /// The prior drone span, metres.
    pub mean_span_m: f64,
    /// Focal length in pixels for samples whose metadata lacks one.
    pub focal_px: Option<f64>,
}

impl Pinhole {
    /// Fits the span prior as the mean `span_m` truth over `train`; `None`
    /// when no training sample records a span (real data: pass one in).
    pub fn mean_span_of(train: &[LabelledBox]) -> Option<f64> {
        let spans: Vec<f64> = train.iter().filter_map(|s| s.span_m).collect();
        (!spans.is_empty()).then(|| spans.iter().sum::<f64>() / spans.len() as f64)
    }

    /// The range in feet, or an error naming the image when the focal length
    /// is unknown.
    pub fn predict_ft(&self, s: &LabelledBox) -> Result<f32> {
        let f = s.focal_px.or(self.focal_px).ok_or_else(|| {
            Error::Argument(format!(
                "{}: no focal_px in metadata; pass --focal-px or --hfov-deg",
                s.image.display()
            ))
        })?;
        let range_m = f * self.mean_span_m / f64::from(s.bbox.width);
        Ok((range_m / METRES_PER_FOOT) as f32)
    }

    /// MAE/RMSE per regime over `samples`.
    pub fn evaluate(&self, samples: &[LabelledBox]) -> Result<Vec<RegimeMetrics>> {
        let truth: Vec<f32> = samples.iter().map(|s| s.range_ft).collect();
        let pred = samples
            .iter()
            .map(|s| self.predict_ft(s))
            .collect::<Result<Vec<_>>>()?;
        Ok(scoring::evaluate(&truth, &pred)?)
    }
}

/// The pinhole's assumptions as the commands take them (`--span-m`,
/// `--focal-px`, `--hfov-deg`), for data whose metadata lacks the truths
/// (LRDDv3 records neither `span_m` nor `focal_px`).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PinholeOptions {
    /// The span prior; default: the mean `span_m` of the train split.
    pub span_m: Option<f64>,
    /// Focal length for samples without `focal_px`.
    pub focal_px: Option<f64>,
    /// Field of view giving the focal length of samples without
    /// `focal_px`, from each frame's own width.
    pub hfov_deg: Option<f64>,
}

impl PinholeOptions {
    /// Refuses values no camera or drone has, before any data is read.
    pub fn check(&self) -> Result<()> {
        for (flag, v) in [("--span-m", self.span_m), ("--focal-px", self.focal_px)] {
            if let Some(x) = v
                && !(x.is_finite() && x > 0.0)
            {
                return Err(Error::Argument(format!(
                    "{flag} {x}: must be a positive number"
                )));
            }
        }
        if let Some(h) = self.hfov_deg
            && !(h > 0.0 && h < 180.0)
        {
            return Err(Error::Argument(format!(
                "--hfov-deg {h}: must be within (0, 180)"
            )));
        }
        Ok(())
    }

    /// `--span-m`, else the mean `span_m` of `train` (of dataset `root`);
    /// without either the error names the flag.
    pub fn span_of(&self, root: &Path, train: &[LabelledBox]) -> Result<f64> {
        self.span_m
            .or_else(|| Pinhole::mean_span_of(train))
            .ok_or_else(|| {
                Error::Argument(format!(
                    "{}: the train split records no span_m for the pinhole; \
                     pass --span-m METRES (the prior drone span)",
                    root.display()
                ))
            })
    }

    /// The focal length for a frame of `frame_width` pixels whose metadata
    /// has none: `--focal-px`, else from `--hfov-deg`.
    pub fn fallback_focal_px(&self, frame_width: u32) -> Option<f64> {
        self.focal_px
            .or_else(|| self.hfov_deg.map(|h| focal_from_hfov(frame_width, h)))
    }

    /// The pinhole's range for each sample, with span `span_m`.
    pub fn predict_ft(&self, span_m: f64, samples: &[LabelledBox]) -> Result<Vec<f32>> {
        samples
            .iter()
            .map(|s| {
                Pinhole {
                    mean_span_m: span_m,
                    focal_px: self.fallback_focal_px(s.frame.width),
                }
                .predict_ft(s)
            })
            .collect()
    }

    /// MAE/RMSE per regime over `samples`, with span `span_m`.
    pub fn evaluate(&self, span_m: f64, samples: &[LabelledBox]) -> Result<Vec<RegimeMetrics>> {
        let truth: Vec<f32> = samples.iter().map(|s| s.range_ft).collect();
        Ok(scoring::evaluate(
            &truth,
            &self.predict_ft(span_m, samples)?,
        )?)
    }
}

/// Focal length in pixels from a horizontal field of view.
pub fn focal_from_hfov(frame_width: u32, hfov_deg: f64) -> f64 {
    f64::from(frame_width) / 2.0 / (hfov_deg.to_radians() / 2.0).tan()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::{Provenance, Split};
    use dronedar_core::geometry::{BoxPx, FrameSize};

    fn sample(range_ft: f32, width_px: f32, span: Option<f64>, focal: Option<f64>) -> LabelledBox {
        LabelledBox {
            split: Split::Test,
            image: "img.jpg".into(),
            frame: FrameSize::new(1920, 1080).unwrap(),
            bbox: BoxPx {
                x_min: 10.0,
                y_min: 10.0,
                width: width_px,
                height: width_px / 2.0,
            },
            range_ft,
            provenance: Provenance {
                date: "d".into(),
                flight: "f".into(),
                img_name: "img.jpg".into(),
                box_index: 0,
            },
            span_m: span,
            class: None,
            focal_px: focal,
        }
    }

    #[test]
    fn hand_computed_prediction_and_metrics() {
        // f = 1000 px, span 0.3048 m (1 ft), width 10 px → 30.48 m = 100 ft.
        let p = Pinhole {
            mean_span_m: 0.3048,
            focal_px: None,
        };
        let s = sample(90.0, 10.0, None, Some(1000.0));
        assert!((p.predict_ft(&s).unwrap() - 100.0).abs() < 1e-4);
        // Width 4 px → 250 ft, truth 250: no error in any regime it is in.
        let m = p
            .evaluate(&[s, sample(250.0, 4.0, None, Some(1000.0))])
            .unwrap();
        assert_eq!(m[0].count, 2);
        assert!((m[0].mae_ft.unwrap() - 5.0).abs() < 1e-3);
        assert!((m[3].mae_ft.unwrap() - 10.0).abs() < 1e-3);
        assert_eq!(m[3].count, 1);
    }

    #[test]
    fn span_prior_and_missing_focal() {
        let train = [
            sample(1.0, 5.0, Some(0.3), None),
            sample(1.0, 5.0, Some(0.5), None),
        ];
        assert!((Pinhole::mean_span_of(&train).unwrap() - 0.4).abs() < 1e-12);
        assert_eq!(Pinhole::mean_span_of(&[sample(1.0, 5.0, None, None)]), None);
        let p = Pinhole {
            mean_span_m: 0.4,
            focal_px: None,
        };
        let err = p.predict_ft(&train[0]).unwrap_err().to_string();
        assert!(
            err.contains("img.jpg") && err.contains("--focal-px"),
            "{err}"
        );
        let p = Pinhole {
            focal_px: Some(focal_from_hfov(1920, 90.0)),
            ..p
        };
        // 960 px × 0.4 m / 5 px = 76.8 m.
        assert!((p.predict_ft(&train[0]).unwrap() - (76.8 / 0.3048) as f32).abs() < 1e-3);
    }

    #[test]
    fn options_check_span_and_per_frame_focal() {
        let bad = [
            PinholeOptions {
                span_m: Some(0.0),
                ..Default::default()
            },
            PinholeOptions {
                focal_px: Some(f64::NAN),
                ..Default::default()
            },
            PinholeOptions {
                hfov_deg: Some(180.0),
                ..Default::default()
            },
        ];
        for (o, flag) in bad.iter().zip(["--span-m", "--focal-px", "--hfov-deg"]) {
            let err = o.check().unwrap_err().to_string();
            assert!(err.contains(flag), "{err}");
        }
        let lrdd = [sample(100.0, 10.0, None, None)];
        let none = PinholeOptions::default();
        let err = none.span_of(Path::new("root"), &lrdd).unwrap_err();
        assert!(err.to_string().contains("--span-m"), "{err}");
        let o = PinholeOptions {
            span_m: Some(0.5),
            hfov_deg: Some(90.0),
            ..Default::default()
        };
        o.check().unwrap();
        assert_eq!(o.span_of(Path::new("root"), &lrdd).unwrap(), 0.5);
        // 1920 px at 90°: f = 960 px; 960 × 0.5 / 10 = 48 m.
        let ft = o.predict_ft(0.5, &lrdd).unwrap();
        assert!((ft[0] - (48.0 / 0.3048) as f32).abs() < 1e-3, "{ft:?}");
        assert!(none.predict_ft(0.5, &lrdd).is_err());
    }
}
