//! Training: configuration, data sources, the loop, checkpoints, and the
//! speed bench. The entry points are [`run`] and [`resume`].
//!
//! * [`config`]: [`TrainConfig`], what a run is asked to do (`config.toml`).
//! * [`data`]: [`TrainingSample`], sample sources and batches; [`cached`]
//!   the crop cache as a source.
//! * [`augment`] and [`range_scale`]: photometric and range-scale
//!   augmentation.
//! * `loss`: the range losses and the Gaussian NLL; `step`: one Adam step.
//! * `fit`: the loop ([`run`], [`resume`]); `head_start` where a fresh
//!   model's head starts.
//! * `run_dir`: the run directory's metrics, summary and resume state.
//! * [`checkpoint`]: weights and optimiser files; [`atomic`] their
//!   atomic replacement; [`provenance`] the cache a run was trained on.
//! * [`predict`]: a model's predictions over a source.
//! * [`span`]: where the anchored prior's span comes from (`--span-prior`)
//!   and the class table file.
//! * [`interrupt`]: Ctrl-C as a stop between batches.
//! * [`bench`](mod@bench): the training speed bench.

pub mod atomic;
pub mod augment;
pub mod bench;
pub mod cached;
pub mod checkpoint;
pub mod config;
pub mod data;
mod fit;
mod head_start;
pub mod interrupt;
mod loss;
pub mod predict;
pub mod provenance;
pub mod range_scale;
mod run_dir;
pub mod span;
pub(crate) mod step;

pub use augment::Photometric;
pub use cached::CacheSource;
pub use config::{Loss, TrainConfig};
pub use data::{BoxJitter, SampleSource, Subset, TrainingSample, VecSource};
pub use fit::{resume, run};
pub use range_scale::RangeScale;
pub use run_dir::{
    EpochMetrics, RunSummary, epochs_done, has_resume_state, interrupted_before_first_epoch,
};
pub use span::{SpanMode, Spanned};
