//! `export`: a finished run's best checkpoint as the ONNX file the server
//! loads.

use std::path::{Path, PathBuf};

use clap::Args;
use dronedar_trainer::cache::CropCache;
use dronedar_trainer::dataset::Split;
use dronedar_trainer::export::TestMetrics;
use dronedar_trainer::metrics;
use dronedar_trainer::train::{CacheSource, Subset, TrainConfig, checkpoint};
use dronedar_trainer::{Error, Result};

#[derive(Args)]
pub(crate) struct ExportArgs {
    /// A finished run directory.
    #[arg(long)]
    run: PathBuf,
    /// Output ONNX file.
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value = "dronedar")]
    name: String,
    #[arg(long, default_value = "0.1.0")]
    version: String,
    /// Dataset description stored in the model's training summary.
    #[arg(long, default_value = "synthetic")]
    dataset: String,
    /// The run's crop cache: evaluate on its test split and record the
    /// test MAE/RMSE in the model's training summary.
    #[arg(long)]
    cache: Option<PathBuf>,
}

/// Full-split test figures of a run's best checkpoint, for the metadata.
fn test_metrics(run: &Path, cache: &Path) -> Result<TestMetrics> {
    let config = TrainConfig::load(&run.join("config.toml"))?;
    let cache = CropCache::open(cache)?;
    if cache.input_size() != config.input_size {
        return Err(Error::Argument(format!(
            "--cache holds {}² crops but the run was trained at {}²",
            cache.input_size(),
            config.input_size
        )));
    }
    let all = CacheSource { cache: &cache };
    let test = Subset {
        source: &all,
        indices: cache.indices(Split::Test),
    };
    let spec = config.model_spec(cache.feature_dim());
    let model = checkpoint::load_weights(
        spec,
        &run.join("best.safetensors"),
        &dronedar_trainer::model::device(),
    )?;
    let p = dronedar_trainer::eval::predict_split("test", &model, &test, config.batch_size)?;
    let full = p.regimes()?.into_iter().next();
    match full {
        Some(metrics::RegimeMetrics {
            count,
            mae_ft: Some(mae_ft),
            rmse_ft: Some(rmse_ft),
            ..
        }) => Ok(TestMetrics {
            samples: count,
            mae_ft,
            rmse_ft,
        }),
        _ => Err(Error::Argument("the cache has no test samples".into())),
    }
}

pub(crate) fn run(a: &ExportArgs) -> Result<()> {
    // Before the test-split evaluation, which can take minutes.
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let test = a
        .cache
        .as_deref()
        .map(|c| test_metrics(&a.run, c))
        .transpose()?;
    if let Some(t) = test {
        println!(
            "test split: {} samples, MAE {:.2} ft, RMSE {:.2} ft",
            t.samples, t.mae_ft, t.rmse_ft
        );
    }
    let c = dronedar_trainer::export::export_run(
        &a.run, &a.name, &a.version, &a.dataset, test, &a.out,
    )?;
    println!(
        "wrote {} ({} {}, {}², {})",
        a.out.display(),
        c.name,
        c.version,
        c.input_size,
        c.architecture
    );
    Ok(())
}
