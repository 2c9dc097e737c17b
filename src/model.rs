//! Loading the model: read the file, check it against the contract in
//! `dronedar-core` (so a bad file fails start-up with a message naming the
//! file and the problem), create onnxruntime sessions on the chosen
//! execution provider, and warm them up.
//!
//! The `[model]` section (which file, which execution provider, how many
//! sessions) and its checks live here too.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use dronedar_core::contract::{ModelContract, Signature};
use ort::environment::Environment;
use ort::ep::{self, ExecutionProvider as _};
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use serde::Deserialize;

use crate::backend::{Backend, OrtBackend};
use crate::error::ServerError;

/// Where execution happens.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum ExecutionProvider {
    Cpu,
    Cuda,
    /// CUDA when the loaded onnxruntime has it, else CPU.
    Auto,
}

/// The model and how it runs.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// ONNX file satisfying the dronedar-core contract.
    pub path: PathBuf,
    pub execution_provider: ExecutionProvider,
    /// onnxruntime sessions, each on its own thread (Triton's instance group).
    pub instances: usize,
    /// Intra-op threads per session; 0 lets onnxruntime choose.
    pub intra_threads: usize,
    /// Let onnxruntime's intra-op threads spin-wait between runs. Spinning
    /// shaves wake-up latency on dedicated cores but steals them from the
    /// gRPC, decoding and batching threads when they are shared.
    pub intra_op_spinning: bool,
    /// Run one batch through every session before reporting SERVING.
    pub warmup: bool,
    /// The target span (metres) answers assume when neither the request
    /// nor the class table gives one, instead of the model's own prior
    /// (`dronedar.span_prior_m`): what a site mostly sees. Ignored, with a
    /// warning, by a model that takes no span.
    pub prior_span_m: Option<f64>,
    /// σ of ln span of the targets answered at that prior (what a site's
    /// mix of sizes spreads about it), added to their variance as a class's
    /// spread is; instead of the model's own `dronedar.span_prior_spread`.
    pub prior_span_spread: Option<f64>,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            path: PathBuf::from("models/dronedar-default.onnx"),
            execution_provider: ExecutionProvider::Auto,
            instances: 1,
            intra_threads: 0,
            // onnxruntime's own default; `make bench` measures both.
            intra_op_spinning: true,
            warmup: true,
            prior_span_m: None,
            prior_span_spread: None,
        }
    }
}

impl ModelConfig {
    /// Checks values that parse but cannot work, naming the key.
    pub fn check(&self) -> Result<(), ServerError> {
        if self.instances == 0 || self.instances > 64 {
            return Err(ServerError::config(
                "model.instances",
                "must be within 1..=64",
            ));
        }
        if let Some(s) = self.prior_span_m {
            dronedar_core::span::check_span(s)
                .map_err(|r| ServerError::config("model.prior_span_m", r))?;
        }
        if let Some(s) = self.prior_span_spread {
            dronedar_core::span::check_spread(s)
                .map_err(|r| ServerError::config("model.prior_span_spread", r))?;
        }
        Ok(())
    }
}

/// A model file that passed the contract check.
#[derive(Debug, Clone)]
pub struct CheckedModel {
    pub path: PathBuf,
    pub bytes: Vec<u8>,
    pub contract: ModelContract,
    pub signature: Signature,
}

fn model_err(path: &Path, reason: impl Into<String>) -> ServerError {
    ServerError::Model {
        path: path.to_owned(),
        reason: reason.into(),
    }
}

/// Reads and checks the model file. Cheap; done before the server listens.
pub fn check(path: &Path) -> Result<CheckedModel, ServerError> {
    let bytes = std::fs::read(path).map_err(|e| model_err(path, format!("cannot read: {e}")))?;
    let summary =
        dronedar_core::onnx::inspect(&bytes).map_err(|e| model_err(path, e.to_string()))?;
    let (contract, signature) = summary
        .contract()
        .map_err(|e| model_err(path, e.to_string()))?;
    Ok(CheckedModel {
        path: path.to_owned(),
        bytes,
        contract,
        signature,
    })
}

static ENVIRONMENT: OnceLock<Environment> = OnceLock::new();

/// The process's one onnxruntime environment, loading the shared library
/// named by `ORT_DYLIB_PATH` (set by `make run` / `make test`) on first use.
pub fn environment() -> Result<&'static Environment, ServerError> {
    if let Some(env) = ENVIRONMENT.get() {
        return Ok(env);
    }
    let path = std::env::var("ORT_DYLIB_PATH").map_err(|_| {
        ServerError::Runtime(
            "ORT_DYLIB_PATH is not set: run scripts/setup-onnxruntime.sh (make run does) and point it at libonnxruntime.so"
                .into(),
        )
    })?;
    let env = ort::init_from(&path)
        .map_err(|e| ServerError::Runtime(format!("loading {path}: {e}")))?
        .with_name("dronedar")
        .build()?;
    // A concurrent first call may have won; either environment is the same library.
    Ok(ENVIRONMENT.get_or_init(|| env))
}

/// Sessions ready to serve, and which provider runs them.
pub struct LoadedModel {
    pub backends: Vec<Box<dyn Backend>>,
    pub provider: &'static str,
}

fn session(
    cfg: &ModelConfig,
    bytes: &[u8],
    cuda: bool,
    strict: bool,
) -> Result<Session, ServerError> {
    let env = environment()?;
    let mut b = Session::builder(env)?
        .with_optimization_level(GraphOptimizationLevel::Level3)?
        .with_intra_threads(cfg.intra_threads)?
        .with_intra_op_spinning(cfg.intra_op_spinning)?;
    if cuda {
        let mut d = ep::CUDA::default().with_device_id(0).build();
        if strict {
            d = d.error_on_failure();
        }
        b = b.with_execution_providers([d])?;
    }
    Ok(b.commit_from_memory(bytes)?)
}

/// Creates `cfg.instances` sessions on the configured provider and warms
/// each up with one batch.
pub fn load(cfg: &ModelConfig, model: &CheckedModel) -> Result<LoadedModel, ServerError> {
    let cuda_available = {
        environment()?;
        ep::CUDA::is_available().unwrap_or(false)
    };
    let use_cuda = match cfg.execution_provider {
        ExecutionProvider::Cpu => {
            tracing::info!("execution provider: cpu (configured)");
            false
        }
        ExecutionProvider::Cuda => {
            if !cuda_available {
                return Err(ServerError::Runtime(
                    "execution_provider = \"cuda\" but the loaded onnxruntime has no CUDA provider; \
                     use the onnxruntime-gpu library (scripts/setup-onnxruntime.sh gpu) or choose cpu/auto"
                        .into(),
                ));
            }
            tracing::info!("execution provider: cuda (configured, strict)");
            true
        }
        ExecutionProvider::Auto => {
            if cuda_available {
                tracing::info!(
                    "execution provider: trying cuda (auto: the onnxruntime build has it)"
                );
            } else {
                tracing::info!(
                    "execution provider: cpu (auto: the loaded onnxruntime has no CUDA provider)"
                );
            }
            cuda_available
        }
    };
    let strict = cfg.execution_provider == ExecutionProvider::Cuda;
    let mut provider = if use_cuda { "cuda" } else { "cpu" };
    let mut backends: Vec<Box<dyn Backend>> = Vec::with_capacity(cfg.instances);
    for _ in 0..cfg.instances {
        let s = match session(cfg, &model.bytes, use_cuda && provider == "cuda", strict) {
            Ok(s) => s,
            Err(e) if use_cuda && !strict => {
                tracing::warn!(error = %e, "execution provider: cuda failed to initialise, falling back to cpu (auto)");
                provider = "cpu";
                session(cfg, &model.bytes, false, false)?
            }
            Err(e) => return Err(model_err(&model.path, e.to_string())),
        };
        let mut backend = OrtBackend::new(
            s,
            model.contract.input_size,
            model.contract.box_features.dim(),
            model.signature.has_log_var,
        );
        if cfg.warmup {
            let spec = dronedar_core::sample::InputSpec::from(&model.contract);
            let crops = vec![0.0; spec.crop_len()];
            let feats = vec![0.1; spec.feature_len()];
            backend
                .infer(1, &crops, &feats)
                .map_err(|e| model_err(&model.path, format!("warm-up run failed: {e}")))?;
        }
        backends.push(Box::new(backend));
    }
    Ok(LoadedModel { backends, provider })
}
