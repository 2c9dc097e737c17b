//! One exported model under onnxruntime, loaded and run the way the server
//! does it (`src/model.rs`, `src/backend.rs`): the contract is checked by
//! `dronedar-core` before onnxruntime sees the file, and batches are fed as
//! views of the caller's buffers.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use dronedar_core::contract::{
    INPUT_BBOX, INPUT_CROP, ModelContract, OUTPUT_LOG_VAR, OUTPUT_RANGE, Signature,
};
use ort::environment::Environment;
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::TensorRef;

use crate::error::{Error, Result};

/// The process's one onnxruntime environment. Initialisation runs once even
/// when threads race for it, and a failure is remembered: loading the
/// library again would fail the same way.
pub fn environment() -> Result<&'static Environment> {
    static ENVIRONMENT: OnceLock<std::result::Result<Environment, String>> = OnceLock::new();
    ENVIRONMENT
        .get_or_init(|| {
            let path = std::env::var("ORT_DYLIB_PATH").map_err(|_| {
                "ORT_DYLIB_PATH is not set: point it at libonnxruntime.so \
                 (scripts/setup-onnxruntime.sh fetches it; `make test` sets it)"
                    .to_owned()
            })?;
            ort::init_from(&path)
                .map_err(|e| format!("loading {path}: {e}"))?
                .with_name("dronedar-train")
                .build()
                .map_err(|e| format!("{path}: {e}"))
        })
        .as_ref()
        .map_err(|e| Error::Runtime(e.clone()))
}

/// Range (ft) and, for uncertainty models, `log_var` per row of a batch.
pub type BatchOutput = (Vec<f32>, Option<Vec<f32>>);

/// A contract-checked model with its onnxruntime session.
pub struct OnnxModel {
    pub path: PathBuf,
    pub contract: ModelContract,
    pub signature: Signature,
    session: Session,
}

impl std::fmt::Debug for OnnxModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxModel")
            .field("path", &self.path)
            .field("contract", &self.contract)
            .field("signature", &self.signature)
            .finish_non_exhaustive()
    }
}

fn model_err(path: &Path, reason: impl std::fmt::Display) -> Error {
    Error::Model {
        path: path.to_owned(),
        reason: reason.to_string(),
    }
}

/// Reads `path` and checks it against the model contract, without
/// onnxruntime: what a command validates before it reads any data.
pub fn check(path: &Path) -> Result<(Vec<u8>, ModelContract, Signature)> {
    let bytes = std::fs::read(path).map_err(Error::io_at(path))?;
    let summary = dronedar_core::onnx::inspect(&bytes).map_err(|e| Error::core(path, e))?;
    let (contract, signature) = summary.contract().map_err(|e| Error::core(path, e))?;
    Ok((bytes, contract, signature))
}

impl OnnxModel {
    /// [`check`]s the file, then creates its session (graph optimisations
    /// on, as the server runs it).
    pub fn load(path: &Path) -> Result<Self> {
        let (bytes, contract, signature) = check(path)?;
        let env = environment()?;
        let session = Session::builder(env)
            .map_err(|e| model_err(path, e))?
            .with_optimization_level(GraphOptimizationLevel::Level3)
            .map_err(|e| model_err(path, e))?
            .commit_from_memory(&bytes)
            .map_err(|e| model_err(path, format!("onnxruntime refused the model: {e}")))?;
        Ok(Self {
            path: path.to_owned(),
            contract,
            signature,
            session,
        })
    }

    /// Runs one batch of `n` rows: `crops` holds `n·3·S·S` normalised
    /// values, `features` `n·F`. A non-finite range is an error here, where
    /// the model can still be named.
    pub fn run(&mut self, n: usize, crops: &[f32], features: &[f32]) -> Result<BatchOutput> {
        let s = self.contract.input_size as usize;
        let f = self.contract.box_features.dim();
        let path = self.path.clone();
        let fail = |e: &dyn std::fmt::Display| model_err(&path, e);
        if crops.len() != n * 3 * s * s || features.len() != n * f {
            return Err(fail(&format!(
                "batch of {n} has {} crop and {} feature values",
                crops.len(),
                features.len()
            )));
        }
        let crop =
            TensorRef::<f32>::from_array_view(([n, 3, s, s], crops)).map_err(|e| fail(&e))?;
        let bbox = TensorRef::<f32>::from_array_view(([n, f], features)).map_err(|e| fail(&e))?;
        let outputs = self
            .session
            .run(ort::inputs![INPUT_CROP => crop, INPUT_BBOX => bbox])
            .map_err(|e| fail(&e))?;
        let take = |name: &str| -> Result<Vec<f32>> {
            let value = outputs
                .get(name)
                .ok_or_else(|| fail(&format!("output {name:?} missing")))?;
            let (_, data) = value.try_extract_tensor::<f32>().map_err(|e| fail(&e))?;
            if data.len() != n {
                return Err(fail(&format!(
                    "output {name:?} has {} values for a batch of {n}",
                    data.len()
                )));
            }
            Ok(data.to_vec())
        };
        let range = take(OUTPUT_RANGE)?;
        if let Some(v) = range.iter().find(|v| !v.is_finite()) {
            return Err(fail(&format!("{OUTPUT_RANGE} output {v}")));
        }
        let log_var = if self.signature.has_log_var {
            let lv = take(OUTPUT_LOG_VAR)?;
            if lv.iter().any(|v| v.is_nan()) {
                return Err(fail(&format!("{OUTPUT_LOG_VAR} output NaN")));
            }
            Some(lv)
        } else {
            None
        };
        Ok((range, log_var))
    }
}
