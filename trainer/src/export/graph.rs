//! The eval graph of a model as ONNX bytes, and the file written from them.

use std::path::Path;

use dronedar_core::contract::{
    INPUT_BBOX, INPUT_CROP, ModelContract, OUTPUT_LOG_VAR, OUTPUT_RANGE,
};
use dronedar_core::onnx::{Dim, GraphBuilder, attr_int, to_bytes};

use super::efficientnet;
use super::emit::{self, Emitter};
use crate::error::{Error, Result};
use crate::model::RangeModel;
use crate::model::head::{Anchor, BoxNorm};

/// `producer_name` of exported files.
pub const PRODUCER: &str = "dronedar-trainer";

/// Serialises `model`'s eval graph with `contract`'s metadata. The contract
/// must agree with the model's input size and box feature count.
pub fn export_onnx(model: &RangeModel, contract: &ModelContract) -> Result<Vec<u8>> {
    let spec = model.spec;
    if contract.input_size != spec.input_size {
        return Err(Error::Config(format!(
            "contract input size {} differs from the model's {}",
            contract.input_size, spec.input_size
        )));
    }
    let f = contract.box_features.dim();
    if spec.anchored && f < 2 {
        return Err(Error::Config(
            "an anchored head needs box width and height as its first two features".into(),
        ));
    }
    if f != spec.box_features {
        return Err(Error::Config(format!(
            "contract box feature set {} has {f} features, the model takes {}",
            contract.box_features.name(),
            spec.box_features
        )));
    }
    let s = i64::from(spec.input_size);
    let n = || Dim::Dynamic("N".into());
    let mut g = GraphBuilder::new(&spec.architecture());
    g.input(
        INPUT_CROP,
        &[n(), Dim::Fixed(3), Dim::Fixed(s), Dim::Fixed(s)],
    );
    g.input(INPUT_BBOX, &[n(), Dim::Fixed(f as i64)]);
    g.output(OUTPUT_RANGE, &[n(), Dim::Fixed(1)]);
    if model.head.log_var.is_some() {
        g.output(OUTPUT_LOG_VAR, &[n(), Dim::Fixed(1)]);
    }

    let mut e = Emitter::new(g);
    let features = match (&model.backbone, &model.backbone_effnet, &model.ranger) {
        (Some(b), _, _) => e.resnet(b, INPUT_CROP)?,
        (None, Some(net), _) => efficientnet::efficientnet(&mut e, net, INPUT_CROP)?,
        (None, None, Some(r)) => e.ranger(r, INPUT_CROP)?,
        (None, None, None) => return Err(Error::Config("the model has no backbone".into())),
    };
    let head = &model.head;
    let bbox = match &head.box_norm {
        Some(norm) => {
            let floor = e.g.weight("head.box_norm.floor", &[1], &[BoxNorm::FLOOR]);
            let clamped = e.binary("Max", INPUT_BBOX, &floor);
            let logged = e.unary("Log", &clamped);
            let mean = emit::values(norm.mean.value())?;
            let inv = emit::values(norm.inv_std.value())?;
            let mean = e.g.weight("head.box_norm.mean", &[f as i64], &mean);
            let inv = e.g.weight("head.box_norm.inv_std", &[f as i64], &inv);
            let centred = e.binary("Sub", &logged, &mean);
            e.binary("Mul", &centred, &inv)
        }
        None => INPUT_BBOX.to_owned(),
    };
    let bbox = match &head.box_mask {
        Some(mask) => {
            let mask = emit::values(mask.value())?;
            let mask = e.g.weight("head.box_mask", &[f as i64], &mask);
            e.binary("Mul", &bbox, &mask)
        }
        None => bbox,
    };
    let gated = match &head.gate {
        Some(gate) => {
            let logits = e.linear(&bbox, gate, "head.gate")?;
            let g = e.unary("Sigmoid", &logits);
            e.binary("Mul", &features, &g)
        }
        None => features,
    };
    let joined = e.g.fresh("joined");
    e.g.node(
        "Concat",
        &[&gated, &bbox],
        &[&joined],
        vec![attr_int("axis", 1)],
    );
    let h = e.linear(&joined, &head.fc1, "head.fc1")?;
    let h = e.unary("Relu", &h);
    match &head.anchor {
        None => {
            e.linear_to(&h, &head.fc2, "head.fc2", OUTPUT_RANGE)?;
            if let Some(lv) = &head.log_var {
                e.linear_to(&h, lv, "head.log_var", OUTPUT_LOG_VAR)?;
            }
        }
        Some(anchor) => {
            let ln_r = anchored_log_range(&mut e, anchor, &h, &head.fc2, f)?;
            e.g.node("Exp", &[&ln_r], &[OUTPUT_RANGE], vec![]);
            if let Some(lv) = &head.log_var {
                let rel = e.linear(&h, lv, "head.log_var")?;
                let two = e.g.weight("head.anchor.two", &[1], &[2.0]);
                let scaled = e.binary("Mul", &ln_r, &two);
                e.g.node("Add", &[&rel, &scaled], &[OUTPUT_LOG_VAR], vec![]);
            }
        }
    }
    let model_proto = e.g.finish(PRODUCER, &contract.to_metadata());
    Ok(to_bytes(&model_proto))
}

/// The anchored head's `ln r` `[N, 1]`: the prior as one Gemm on the logged
/// raw box (weights `−p`, `−(1−p)`, 0… and bias `ln S`) plus the bounded
/// correction `b·tanh(fc2(h))` (and the anchor's shift, if any), so the
/// server runs it like any other graph.
fn anchored_log_range(
    e: &mut Emitter,
    anchor: &Anchor,
    hidden: &str,
    fc2: &burn::nn::Linear,
    features: usize,
) -> Result<String> {
    let first = |t: burn::tensor::Tensor<1>| -> Result<f32> {
        emit::values(t)?
            .first()
            .copied()
            .ok_or_else(|| Error::Config("an empty anchor parameter".into()))
    };
    let p = first(burn::tensor::activation::sigmoid(anchor.mix_logit.val()))?;
    let log_span = first(anchor.log_span.val())?;
    let bound = first(anchor.bound.value())?;
    let floor = e.g.weight("head.anchor.floor", &[1], &[BoxNorm::FLOOR]);
    let clamped = e.binary("Max", INPUT_BBOX, &floor);
    let logged = e.unary("Log", &clamped);
    let mut w = vec![0.0; features];
    w[0] = -p;
    w[1] = -(1.0 - p);
    let w = e.g.weight("head.anchor.mix", &[features as i64, 1], &w);
    let s = e.g.weight("head.anchor.log_span", &[1], &[log_span]);
    let prior = e.g.fresh("prior");
    e.g.node("Gemm", &[&logged, &w, &s], &[&prior], vec![]);
    let z = e.linear(hidden, fc2, "head.fc2")?;
    let t = e.unary("Tanh", &z);
    let b = e.g.weight("head.anchor.bound", &[1], &[bound]);
    let c = e.binary("Mul", &t, &b);
    // A correction scaled about a centre keeps the rest of the centre as a
    // constant; apart from `ln S`, whose initializer says the span assumed.
    let c = if anchor.shift == 0.0 {
        c
    } else {
        let shift = e.g.weight("head.anchor.shift", &[1], &[anchor.shift]);
        e.binary("Add", &c, &shift)
    };
    Ok(e.binary("Add", &prior, &c))
}

/// [`export_onnx`] to a file, then re-reads it and checks it against the
/// contract so a file that the server would refuse is never left behind
/// silently.
pub fn write_onnx(model: &RangeModel, contract: &ModelContract, path: &Path) -> Result<()> {
    let bytes = export_onnx(model, contract)?;
    dronedar_core::onnx::inspect(&bytes)?.contract()?;
    std::fs::write(path, &bytes).map_err(Error::io_at(path))
}
