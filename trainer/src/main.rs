//! `dronedar-train`: trains, evaluates and exports DroneDAR range models.
//! The subcommands arrive with the Datasets and Trainer work; until then the
//! binary only reports what the shared core provides.

use dronedar_core::contract::PREPROCESSING;
use dronedar_core::features::BoxFeatureSet;

fn main() {
    let sets: Vec<&str> = BoxFeatureSet::ALL.iter().map(|s| s.name()).collect();
    eprintln!(
        "dronedar-train {}: no subcommands yet. Preprocessing {PREPROCESSING}; box feature sets: {}",
        env!("CARGO_PKG_VERSION"),
        sets.join(", ")
    );
    std::process::exit(2);
}
