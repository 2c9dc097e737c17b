//! The prepared crop cache as a training source: the bridge between the
//! dataset side (`crate::cache`) and the training loop.

use dronedar_core::features::BoxFeatureSet;

use super::data::{SampleSource, TrainingSample};
use crate::cache::CropCache;
use crate::error::{Error, Result};

/// Every sample of a cache; split it with [`super::data::Subset`] and
/// [`CropCache::indices`].
pub struct CacheSource<'a> {
    pub cache: &'a CropCache,
}

impl SampleSource for CacheSource<'_> {
    fn len(&self) -> usize {
        self.cache.len()
    }
    fn input_size(&self) -> u32 {
        self.cache.input_size()
    }
    fn box_features(&self) -> BoxFeatureSet {
        self.cache.feature_set()
    }
    fn get(&self, index: usize) -> Result<TrainingSample> {
        self.check(index)?;
        let s = self.cache.get(index);
        Ok(TrainingSample {
            crop: s.crop_u8.to_vec(),
            features: s.features.to_vec(),
            range_ft: s.range_ft,
        })
    }
    fn features(&self, index: usize) -> Result<Vec<f32>> {
        self.check(index)?;
        Ok(self.cache.get(index).features.to_vec())
    }
    fn cache_identity(&self) -> Option<crate::cache::CacheIdentity> {
        Some(self.cache.identity())
    }
    fn box_px(&self, index: usize) -> Option<[f32; 2]> {
        self.check(index).ok()?;
        let b = self.cache.get(index).bbox;
        Some([b.width, b.height])
    }
    fn span_m(&self, index: usize) -> Option<f64> {
        self.check(index).ok()?;
        self.cache.get(index).span_m
    }
    fn class(&self, index: usize) -> Option<String> {
        self.check(index).ok()?;
        self.cache.get(index).class.map(str::to_owned)
    }
}

impl CacheSource<'_> {
    fn check(&self, index: usize) -> Result<()> {
        if index >= self.cache.len() {
            return Err(Error::Data(format!(
                "sample {index} of a {}-sample cache",
                self.cache.len()
            )));
        }
        Ok(())
    }
}
