//! Training: configuration, data sources, the loop, checkpoints, and the
//! speed bench. The entry points are [`fit::run`] and [`fit::resume`].

pub mod atomic;
pub mod augment;
pub mod bench;
pub mod cached;
pub mod checkpoint;
pub mod config;
pub mod data;
pub mod fit;
pub mod interrupt;
pub mod predict;
pub mod provenance;
pub mod range_scale;

pub use augment::Photometric;
pub use cached::CacheSource;
pub use config::{Loss, TrainConfig};
pub use data::{BoxJitter, Sample, SampleSource, Subset, VecSource};
pub use fit::{
    EpochMetrics, RunSummary, epochs_done, has_resume_state, interrupted_before_first_epoch,
    resume, run,
};
pub use range_scale::RangeScale;
