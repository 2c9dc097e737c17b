//! What the training loop reads: a [`SampleSource`] of u8 crops, box
//! features and true ranges (the dataset cache implements it), turned into
//! normalised batch tensors with the core's [`normalize_into`], the same
//! function the server uses.

use burn::tensor::{Device, Tensor, TensorData};
use dronedar_core::crop::{crop_len, normalize_into};
use dronedar_core::features::{BoxContext, BoxFeatureSet};
use dronedar_core::geometry::{BoxPx, FrameSize};
use rand::Rng;

use crate::error::{Error, Result};

/// One training example.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainingSample {
    /// `S·S·3` bytes, row-major RGB (HWC), as [`dronedar_core::crop::Cropper`] writes.
    pub crop: Vec<u8>,
    /// The box features, in the source's [`BoxFeatureSet`] order.
    pub features: Vec<f32>,
    pub range_ft: f32,
}

/// Relative jitter of the box, σ as a fraction of its size.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BoxJitter {
    pub center_sigma: f32,
    pub size_sigma: f32,
}

/// A random-access set of samples.
pub trait SampleSource: Sync {
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Crop side S of every sample.
    fn input_size(&self) -> u32;
    fn box_features(&self) -> BoxFeatureSet;
    fn get(&self, index: usize) -> Result<TrainingSample>;

    /// The crop cache the samples come from, which a run records
    /// (`cache.json`) so that later commands can refuse another one; `None`
    /// for sources that are not a cache.
    fn cache_identity(&self) -> Option<crate::cache::CacheIdentity> {
        None
    }

    /// Only the box features of a sample (sources that can skip the crop
    /// override this).
    fn features(&self, index: usize) -> Result<Vec<f32>> {
        Ok(self.get(index)?.features)
    }

    /// The sample's box size in frame pixels, `[w, h]`, where the source
    /// knows it (the crop cache does): what range-scale augmentation needs
    /// to know how much detail the crop holds.
    fn box_px(&self, _index: usize) -> Option<[f32; 2]> {
        None
    }

    /// The sample's true span in metres, where the source knows it (the
    /// crop cache, from the metadata's `span_m`).
    fn span_m(&self, _index: usize) -> Option<f64> {
        None
    }

    /// The sample's class name (`airframe_class`), where the source knows it.
    fn class(&self, _index: usize) -> Option<String> {
        None
    }

    /// `ln S` (S in ft per radian) that the anchored prior takes for this
    /// sample in place of the model's learned one; `None` (every source but
    /// [`super::span::Spanned`]): the model's own.
    fn log_span(&self, _index: usize) -> Option<f32> {
        None
    }

    /// The sample with its box jittered. The default can only perturb what
    /// it has, the box features: it scales w and h by `1 + σ·ε` and
    /// recomputes the derived features, leaving the crop and the centre
    /// alone. A source that keeps frames (the dataset cache) overrides it to
    /// re-crop the moved box as well.
    fn get_jittered(
        &self,
        index: usize,
        jitter: BoxJitter,
        rng: &mut dyn rand::RngCore,
    ) -> Result<TrainingSample> {
        let mut s = self.get(index)?;
        let mut scale = || 1.0 + jitter.size_sigma * normal(rng);
        let w = (s.features[0] * scale()).max(1e-6);
        let h = (s.features[1] * scale()).max(1e-6);
        set_box_size(self.box_features(), &mut s.features, w, h)?;
        Ok(s)
    }
}

/// Gives `features` (of `set`) the box size `w`, `h` in the set's own
/// unit (frame fractions or angles), re-deriving every other feature with
/// the core's own code on a stand-in frame and lens, so that augmentation
/// cannot drift from what the server computes.
pub fn set_box_size(set: BoxFeatureSet, features: &mut [f32], w: f32, h: f32) -> Result<()> {
    match set {
        BoxFeatureSet::WhAreaAspect | BoxFeatureSet::AngularSize => {
            let side = 10_000u32;
            let ctx = BoxContext {
                frame: FrameSize::new(side, side)?,
                intrinsics: Some(dronedar_core::geometry::Intrinsics {
                    fx: f64::from(side),
                    fy: f64::from(side),
                    cx: 0.0,
                    cy: 0.0,
                }),
            };
            let bx = BoxPx {
                x_min: 0.0,
                y_min: 0.0,
                width: w * side as f32,
                height: h * side as f32,
            };
            set.compute_into(&bx, &ctx, features)?;
        }
    }
    Ok(())
}

/// A standard normal draw (Box–Muller), to avoid another dependency.
pub fn normal(rng: &mut dyn rand::RngCore) -> f32 {
    let u1: f32 = rng.random_range(f32::EPSILON..1.0);
    let u2: f32 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// Samples held in memory (tests, small synthetic sets).
#[derive(Debug, Clone)]
pub struct VecSource {
    pub input_size: u32,
    pub box_features: BoxFeatureSet,
    pub samples: Vec<TrainingSample>,
}

impl SampleSource for VecSource {
    fn len(&self) -> usize {
        self.samples.len()
    }
    fn input_size(&self) -> u32 {
        self.input_size
    }
    fn box_features(&self) -> BoxFeatureSet {
        self.box_features
    }
    fn get(&self, index: usize) -> Result<TrainingSample> {
        self.samples
            .get(index)
            .cloned()
            .ok_or_else(|| Error::Data(format!("sample {index} of {}", self.samples.len())))
    }
}

/// A batch on a device.
pub struct Batch {
    pub crop: Tensor<4>,
    pub bbox: Tensor<2>,
    /// `[N, 1]` true ranges in feet.
    pub range_ft: Tensor<2>,
    pub targets: Vec<f32>,
    /// `[N, 1]` `ln S` per sample for the anchored prior
    /// ([`SampleSource::log_span`]); `None`: the model's learned one.
    pub log_span: Option<Tensor<2>>,
}

/// The anchors' `ln S` of `indices` of `source` as a `[N, 1]` tensor, or
/// `None` when the source leaves every sample the model's own; a source
/// that gives some and not others is an error, not a silent mix.
pub fn log_span_tensor(
    source: &dyn SampleSource,
    indices: impl IntoIterator<Item = usize>,
    device: &Device,
) -> Result<Option<Tensor<2>>> {
    let spans: Vec<(usize, Option<f32>)> = indices
        .into_iter()
        .map(|i| (i, source.log_span(i)))
        .collect();
    let given: Vec<f32> = spans.iter().filter_map(|s| s.1).collect();
    if given.is_empty() {
        return Ok(None);
    }
    if let Some((i, _)) = spans.iter().find(|s| s.1.is_none()) {
        return Err(Error::Data(format!(
            "sample {i} has no anchor span while others in its batch have one"
        )));
    }
    let n = given.len();
    Ok(Some(Tensor::from_data(
        TensorData::new(given, [n, 1]),
        device,
    )))
}

/// Normalises and stacks samples into tensors on `device`.
pub fn make_batch(
    samples: &[TrainingSample],
    size: u32,
    features: usize,
    device: &Device,
) -> Result<Batch> {
    let n = samples.len();
    let per = crop_len(size);
    let mut crop = vec![0f32; n * per];
    let mut bbox = Vec::with_capacity(n * features);
    let mut targets = Vec::with_capacity(n);
    for (i, s) in samples.iter().enumerate() {
        normalize_into(&s.crop, size, &mut crop[i * per..(i + 1) * per])?;
        if s.features.len() != features {
            return Err(Error::Data(format!(
                "sample has {} box features, the model takes {features}",
                s.features.len()
            )));
        }
        if !s.range_ft.is_finite() || s.features.iter().any(|v| !v.is_finite()) {
            return Err(Error::Data("non-finite range or box feature".into()));
        }
        bbox.extend_from_slice(&s.features);
        targets.push(s.range_ft);
    }
    let s = size as usize;
    Ok(Batch {
        crop: Tensor::from_data(TensorData::new(crop, [n, 3, s, s]), device),
        bbox: Tensor::from_data(TensorData::new(bbox, [n, features]), device),
        range_ft: Tensor::from_data(TensorData::new(targets.clone(), [n, 1]), device),
        targets,
        log_span: None,
    })
}

/// A view of some of another source's samples (a split of a cache that
/// holds all of them), in the given order.
pub struct Subset<'a> {
    pub source: &'a dyn SampleSource,
    pub indices: Vec<usize>,
}

impl Subset<'_> {
    /// The underlying source's index of this subset's sample `index`.
    fn source_index(&self, index: usize) -> Result<usize> {
        self.indices.get(index).copied().ok_or_else(|| {
            Error::Data(format!(
                "sample {index} of a {}-sample subset",
                self.indices.len()
            ))
        })
    }
}

impl SampleSource for Subset<'_> {
    fn len(&self) -> usize {
        self.indices.len()
    }
    fn input_size(&self) -> u32 {
        self.source.input_size()
    }
    fn box_features(&self) -> BoxFeatureSet {
        self.source.box_features()
    }
    fn get(&self, index: usize) -> Result<TrainingSample> {
        let i = self.source_index(index)?;
        self.source.get(i)
    }
    fn cache_identity(&self) -> Option<crate::cache::CacheIdentity> {
        self.source.cache_identity()
    }
    fn features(&self, index: usize) -> Result<Vec<f32>> {
        let i = self.source_index(index)?;
        self.source.features(i)
    }
    fn box_px(&self, index: usize) -> Option<[f32; 2]> {
        self.source.box_px(self.source_index(index).ok()?)
    }
    fn span_m(&self, index: usize) -> Option<f64> {
        self.source.span_m(self.source_index(index).ok()?)
    }
    fn class(&self, index: usize) -> Option<String> {
        self.source.class(self.source_index(index).ok()?)
    }
    fn log_span(&self, index: usize) -> Option<f32> {
        self.source.log_span(self.source_index(index).ok()?)
    }
    fn get_jittered(
        &self,
        index: usize,
        jitter: BoxJitter,
        rng: &mut dyn rand::RngCore,
    ) -> Result<TrainingSample> {
        let i = self.source_index(index)?;
        self.source.get_jittered(i, jitter, rng)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn source() -> VecSource {
        let samples = (0..4)
            .map(|i| TrainingSample {
                crop: vec![i as u8 * 60; 2 * 2 * 3],
                features: vec![0.2, 0.1, 0.02, 2.0],
                range_ft: 100.0 * (i + 1) as f32,
            })
            .collect();
        VecSource {
            input_size: 2,
            box_features: BoxFeatureSet::WhAreaAspect,
            samples,
        }
    }

    #[test]
    fn batches_are_normalised_nchw_with_targets() {
        let s = source();
        let samples: Vec<TrainingSample> = (0..3).map(|i| s.get(i).unwrap()).collect();
        let b = make_batch(&samples, 2, 4, &Device::flex()).unwrap();
        assert_eq!(b.crop.dims(), [3, 3, 2, 2]);
        assert_eq!(b.targets, vec![100.0, 200.0, 300.0]);
        let crop = b.crop.into_data().try_to_vec::<f32>().unwrap();
        // Sample 1 is all 60: its first (red) plane is (60/255 − 0.485)/0.229.
        let want = (60.0 / 255.0 - 0.485) / 0.229;
        assert!((crop[12] - want).abs() < 1e-5, "{}", crop[12]);
        let mut bad = samples.clone();
        bad[0].features.pop();
        assert!(make_batch(&bad, 2, 4, &Device::flex()).is_err());
        bad = samples;
        bad[1].range_ft = f32::NAN;
        assert!(make_batch(&bad, 2, 4, &Device::flex()).is_err());
    }

    #[test]
    fn subsets_and_default_jitter() {
        let s = source();
        let sub = Subset {
            source: &s,
            indices: vec![3, 1],
        };
        assert_eq!(sub.len(), 2);
        assert_eq!(sub.get(0).unwrap().range_ft, 400.0);
        assert!(sub.get(2).is_err());
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let j = BoxJitter {
            center_sigma: 0.0,
            size_sigma: 0.1,
        };
        let got = sub.get_jittered(1, j, &mut rng).unwrap();
        let f = &got.features;
        // Size moved, derived features recomputed, crop and range kept.
        assert!((f[0] - 0.2).abs() > 1e-6 || (f[1] - 0.1).abs() > 1e-6);
        assert!((f[2] - f[0] * f[1]).abs() < 1e-7);
        assert!((f[3] - f[0] / (f[1] + 1e-6)).abs() < 1e-4);
        assert_eq!(got.range_ft, 200.0);
        assert_eq!(got.crop, s.get(1).unwrap().crop);
    }
}
