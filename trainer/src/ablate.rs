//! `ablate`: the paper's ablation grid — backbone × loss × input size ×
//! gate — as one training run per cell on the prepared caches, each
//! evaluated on the test split and gathered into one table.
//!
//! Cells live in `out/<cell>/` as ordinary run directories, so an
//! interrupted grid continues where it stopped: a finished cell
//! (`summary.json`) is only re-evaluated, an unfinished one is resumed.

use std::path::{Path, PathBuf};

use crate::cache::{self, CropCache};
use crate::dataset::Split;
use crate::error::{Error, Result};
use crate::model::{Arch, device};
use crate::scoring::{self, RegimeMetrics};
use crate::train::provenance::{self, OtherCache};
use crate::train::{self, CacheSource, Loss, Subset, TrainConfig, checkpoint};

/// The values each axis takes; a cell is one combination.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    pub archs: Vec<Arch>,
    pub losses: Vec<Loss>,
    pub sizes: Vec<u32>,
    pub gates: Vec<bool>,
}

/// One cell: its directory name and full training config.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    pub name: String,
    pub config: TrainConfig,
}

impl Grid {
    /// Every combination, on top of `base` (epochs, batch, lr, seed, …).
    pub fn cells(&self, base: &TrainConfig) -> Result<Vec<Cell>> {
        if self.archs.is_empty()
            || self.losses.is_empty()
            || self.sizes.is_empty()
            || self.gates.is_empty()
        {
            return Err(Error::Argument(
                "every ablation axis needs at least one value".into(),
            ));
        }
        let mut cells = Vec::new();
        for &arch in &self.archs {
            for &loss in &self.losses {
                for &size in &self.sizes {
                    for &gate in &self.gates {
                        let config = TrainConfig {
                            arch,
                            loss,
                            input_size: size,
                            gate,
                            ..base.clone()
                        };
                        let loss_name = match loss {
                            Loss::Huber => "huber",
                            Loss::Mse => "mse",
                            Loss::Log => "log",
                        };
                        let gate_name = if gate { "gate" } else { "nogate" };
                        cells.push(Cell {
                            name: format!("{}-{loss_name}-{size}-{gate_name}", arch.name()),
                            config,
                        });
                    }
                }
            }
        }
        Ok(cells)
    }
}

/// Trains (or resumes, or reuses) every cell of `grid` and evaluates its
/// best checkpoint on the test split; writes `out/ablation.md` and
/// `out/ablation.csv` and returns the rows.
pub fn run(
    base: &TrainConfig,
    grid: &Grid,
    caches: &[PathBuf],
    out: &Path,
    other_cache: bool,
) -> Result<Vec<(String, Vec<RegimeMetrics>)>> {
    let cells = grid.cells(base)?;
    // Fail on a missing cache before hours of training, not after.
    for size in &grid.sizes {
        cache::find_in(caches, *size)?;
    }
    // And on a cell trained earlier on another cache than this one: its
    // reuse would score it on data it may have trained on, or mix
    // datasets in one table.
    let policy = if other_cache {
        OtherCache::Allow
    } else {
        OtherCache::Refuse {
            hint: "the cell was trained on other data: give its caches, another --out, or \
                   --other-cache to re-score it on these",
        }
    };
    for cell in &cells {
        let dir = out.join(&cell.name);
        if dir.join(train::config::CONFIG_FILE).is_file() {
            let cache = CropCache::open(&cache::find_in(caches, cell.config.input_size)?)?;
            let what = format!("ablate (cell {})", cell.name);
            provenance::check_run_cache(&dir, &cache.identity(), policy, &what)?;
        }
    }
    let mut rows = Vec::with_capacity(cells.len());
    for cell in cells {
        let cache = CropCache::open(&cache::find_in(caches, cell.config.input_size)?)?;
        let all = CacheSource { cache: &cache };
        let split = |s: Split| Subset {
            source: &all,
            indices: cache.indices(s),
        };
        let (tr, va, te) = (split(Split::Train), split(Split::Val), split(Split::Test));
        let dir = out.join(&cell.name);
        if dir.join("summary.json").is_file() {
            // Finished earlier: evaluate only.
        } else if dir.join(train::config::CONFIG_FILE).is_file() {
            train::resume(&dir, &tr, &va)?;
        } else {
            train::run(&cell.config, &tr, &va, &dir)?;
        }
        let spec = cell.config.model_spec(cache.feature_dim());
        let model = checkpoint::load_weights(spec, &dir.join("best.safetensors"), &device())?;
        let regimes =
            crate::eval::evaluate(&model, &te, cell.config.batch_size, &dir.join("test"))?;
        rows.push((cell.name, regimes));
    }
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    for (name, text) in [
        ("ablation.md", scoring::markdown(&rows)),
        ("ablation.csv", scoring::csv(&rows)),
    ] {
        let path = out.join(name);
        std::fs::write(&path, text).map_err(|e| Error::io(&path, e))?;
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_is_the_full_product_with_stable_names() {
        let grid = Grid {
            archs: vec![Arch::Resnet18, Arch::Ranger],
            losses: vec![Loss::Huber, Loss::Mse],
            sizes: vec![112, 220],
            gates: vec![true, false],
        };
        let base = TrainConfig {
            epochs: 3,
            ..TrainConfig::default()
        };
        let cells = grid.cells(&base).unwrap();
        assert_eq!(cells.len(), 16);
        assert_eq!(cells[0].name, "resnet18-huber-112-gate");
        assert_eq!(cells[15].name, "ranger-mse-220-nogate");
        let last = &cells[15].config;
        assert_eq!(
            (
                last.arch,
                last.loss,
                last.input_size,
                last.gate,
                last.epochs
            ),
            (Arch::Ranger, Loss::Mse, 220, false, 3)
        );
        let empty = Grid {
            gates: vec![],
            ..grid
        };
        assert!(empty.cells(&base).is_err());
    }
}
