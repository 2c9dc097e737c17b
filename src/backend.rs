//! Stage 5a: the model behind one trait. The server only needs "run this
//! batch"; onnxruntime is one implementation, tests use fakes.

use dronedar_core::contract::{INPUT_BBOX, INPUT_CROP, OUTPUT_LOG_VAR, OUTPUT_RANGE};
use ort::session::Session;
use ort::value::TensorRef;

use crate::error::ServerError;

/// The model's answer for one crop, with where its time went.
#[derive(Debug, Clone, PartialEq)]
pub struct Inference {
    pub range_ft: f32,
    pub log_var: Option<f32>,
    pub queue_us: u64,
    pub inference_us: u64,
    pub batch_id: u64,
    pub batch_size: usize,
}

/// Outputs for `n` rows.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchOutput {
    pub range_ft: Vec<f32>,
    pub log_var: Option<Vec<f32>>,
}

/// Something that maps a batch of crops and box features to ranges.
/// `&mut self` because onnxruntime sessions are not re-entrant.
pub trait Backend: Send + 'static {
    /// `crops` holds `n·3·S·S` values, `features` `n·F`.
    fn infer(
        &mut self,
        n: usize,
        crops: &[f32],
        features: &[f32],
    ) -> Result<BatchOutput, ServerError>;
}

/// An onnxruntime session serving a contract-checked model.
pub struct OrtBackend {
    session: Session,
    size: usize,
    feature_dim: usize,
    has_log_var: bool,
}

impl OrtBackend {
    pub fn new(session: Session, size: u32, feature_dim: usize, has_log_var: bool) -> Self {
        Self {
            session,
            size: size as usize,
            feature_dim,
            has_log_var,
        }
    }
}

impl Backend for OrtBackend {
    fn infer(
        &mut self,
        n: usize,
        crops: &[f32],
        features: &[f32],
    ) -> Result<BatchOutput, ServerError> {
        let (s, f) = (self.size, self.feature_dim);
        if crops.len() != n * 3 * s * s || features.len() != n * f {
            return Err(ServerError::Internal(format!(
                "batch of {n} has {} crop and {} feature values",
                crops.len(),
                features.len()
            )));
        }
        // Views, not copies: the batch buffers are fed to onnxruntime as they are.
        let crop = TensorRef::<f32>::from_array_view(([n, 3, s, s], crops))?;
        let bbox = TensorRef::<f32>::from_array_view(([n, f], features))?;
        let outputs = self
            .session
            .run(ort::inputs![INPUT_CROP => crop, INPUT_BBOX => bbox])?;
        let take = |name: &str| -> Result<Vec<f32>, ServerError> {
            let value = outputs
                .get(name)
                .ok_or_else(|| ServerError::Runtime(format!("output {name:?} missing")))?;
            let (_, data) = value.try_extract_tensor::<f32>()?;
            if data.len() != n {
                return Err(ServerError::Runtime(format!(
                    "output {name:?} has {} values for a batch of {n}",
                    data.len()
                )));
            }
            Ok(data.to_vec())
        };
        let range_ft = take(OUTPUT_RANGE)?;
        let log_var = if self.has_log_var {
            Some(take(OUTPUT_LOG_VAR)?)
        } else {
            None
        };
        Ok(BatchOutput { range_ft, log_var })
    }
}
