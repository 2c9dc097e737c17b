//! The fresh-machine route to onnxruntime works: the library fetched by
//! `scripts/setup-onnxruntime.sh` loads through `ort`'s dynamic loading, and a
//! model written by the project's own ONNX writer runs with the results the
//! graph defines.

use std::collections::BTreeMap;

use dronedar_core::contract::ModelContract;
use dronedar_core::features::BoxFeatureSet;
use dronedar_core::onnx::{inspect, tiny_range_model};
use dronedar_core::units::RangeUnit;
use ort::session::Session;
use ort::value::Tensor;

/// The process's one environment (the server's loader, which reads
/// ORT_DYLIB_PATH; `make test` sets it after running the setup script).
fn environment() -> &'static ort::environment::Environment {
    assert!(
        std::env::var_os("ORT_DYLIB_PATH").is_some(),
        "ORT_DYLIB_PATH is not set: run the tests through `make test`, which runs scripts/setup-onnxruntime.sh"
    );
    dronedar_server::model::environment().expect("libonnxruntime loads")
}

#[test]
fn written_model_runs_in_onnxruntime_with_expected_values() {
    let contract = ModelContract {
        name: "tiny".into(),
        version: "1".into(),
        architecture: "linear-probe".into(),
        input_size: 32,
        box_features: BoxFeatureSet::WhAreaAspect,
        output_unit: RangeUnit::Feet,
        training: Some(r#"{"note":"test"}"#.into()),
        span: None,
        class_ratios: Default::default(),
    };
    // range = 10 + 1·mean_r + 2·mean_g + 3·mean_b + 4·f0 + 5·f1 + 6·f2 + 7·f3
    let weights = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0];
    let bytes = tiny_range_model(&contract, &weights, 10.0, Some(-1.5)).unwrap();
    let summary = inspect(&bytes).unwrap();
    assert_eq!(summary.contract().unwrap().0, contract);

    let env = environment();
    let mut session = Session::builder(env)
        .unwrap()
        .with_intra_threads(1)
        .unwrap()
        .commit_from_memory(&bytes)
        .expect("onnxruntime accepts the written model");

    // Metadata survives into onnxruntime's view of the file.
    let meta = session.metadata().unwrap();
    let mut seen = BTreeMap::new();
    for (k, _) in contract.to_metadata() {
        seen.insert(k.clone(), meta.custom(&k));
    }
    drop(meta);
    assert!(seen.values().all(Option::is_some), "{seen:?}");

    // Two samples: constant crops 0.5 and -1.0, different features.
    let s = 32usize;
    let mut crop = vec![0.5f32; 3 * s * s];
    crop.extend(std::iter::repeat_n(-1.0f32, 3 * s * s));
    let bbox = vec![0.1f32, 0.2, 0.02, 0.5, 1.0, 0.0, 0.0, 0.0];
    let outputs = session
        .run(ort::inputs![
            "crop" => Tensor::<f32>::from_array(([2usize, 3, s, s], crop)).unwrap(),
            "bbox" => Tensor::<f32>::from_array(([2usize, 4], bbox)).unwrap(),
        ])
        .expect("inference");
    let (shape, range) = outputs["range_ft"].try_extract_tensor::<f32>().unwrap();
    assert_eq!(&**shape, &[2, 1]);
    let want0 = 10.0 + 0.5 * 6.0 + 4.0 * 0.1 + 5.0 * 0.2 + 6.0 * 0.02 + 7.0 * 0.5;
    let want1 = 10.0 - 6.0 + 4.0;
    assert!((range[0] - want0).abs() < 1e-4, "{range:?}");
    assert!((range[1] - want1).abs() < 1e-4, "{range:?}");
    let (_, log_var) = outputs["log_var"].try_extract_tensor::<f32>().unwrap();
    assert_eq!(log_var, &[-1.5, -1.5]);
}

#[test]
fn pinhole_model_runs_in_onnxruntime() {
    let contract = ModelContract {
        name: "pinhole".into(),
        version: "1".into(),
        architecture: "pinhole".into(),
        input_size: 32,
        box_features: BoxFeatureSet::WhAreaAspect,
        output_unit: RangeUnit::Feet,
        training: None,
        span: None,
        class_ratios: Default::default(),
    };
    let bytes = dronedar_core::onnx::pinhole_range_model(&contract, 2.0).unwrap();
    let mut session = Session::builder(environment())
        .unwrap()
        .commit_from_memory(&bytes)
        .expect("onnxruntime accepts the pinhole model");
    let crop = vec![0.0f32; 2 * 3 * 32 * 32];
    // w = 0.01 → 200 ft; w = 0.5 → 4 ft.
    let bbox = vec![0.01f32, 0.01, 0.0001, 1.0, 0.5, 0.2, 0.1, 2.5];
    let out = session
        .run(ort::inputs![
            "crop" => Tensor::<f32>::from_array(([2usize, 3, 32, 32], crop)).unwrap(),
            "bbox" => Tensor::<f32>::from_array(([2usize, 4], bbox)).unwrap(),
        ])
        .unwrap();
    let (_, r) = out["range_ft"].try_extract_tensor::<f32>().unwrap();
    assert!(
        (r[0] - 200.0).abs() < 1e-3 && (r[1] - 4.0).abs() < 1e-5,
        "{r:?}"
    );
}
