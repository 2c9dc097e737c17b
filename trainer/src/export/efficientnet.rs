//! ONNX emission of the EfficientNet-Lite0 backbone: each conv with its
//! BatchNorm folded in ([`Emitter::conv_bn`], depthwise convs with
//! `group` = channels and TensorFlow-"same" `pads` as built), ReLU6 as
//! `Clip` with scalar bounds, the shortcut `Add`s, `GlobalAveragePool` and
//! `Flatten` to `[N, 1280]`.

use super::emit::Emitter;
use crate::error::Result;
use crate::model::efficientnet::EfficientNet;

/// Prefix of the initializer names (cosmetic: the graph runs the same
/// whatever they are called).
pub const PREFIX: &str = "backbone_effnet";

/// Emits `net` on input `x` (`[N, 3, S, S]`, S the side it was built for);
/// returns the name of the `[N, 1280]` feature output.
pub fn efficientnet(e: &mut Emitter, net: &EfficientNet, x: &str) -> Result<String> {
    let lo = e.scalar(&format!("{PREFIX}.relu6.min"), 0.0);
    let hi = e.scalar(&format!("{PREFIX}.relu6.max"), 6.0);
    let y = e.conv_bn(
        x,
        &net.conv_stem,
        Some(&net.bn0),
        &format!("{PREFIX}.conv_stem"),
    )?;
    let mut x = e.clip(&y, &lo, &hi);
    for (i, block) in net.blocks.iter().enumerate() {
        let p = format!("{PREFIX}.blocks.{i}");
        let mut y = x.clone();
        if let Some(c) = &block.expand_conv {
            let t = e.conv_bn(&y, c, block.bn0.as_ref(), &format!("{p}.expand_conv"))?;
            y = e.clip(&t, &lo, &hi);
        }
        let t = e.conv_bn(
            &y,
            &block.depthwise_conv,
            Some(&block.bn1),
            &format!("{p}.depthwise_conv"),
        )?;
        let y = e.clip(&t, &lo, &hi);
        let y = e.conv_bn(
            &y,
            &block.project_conv,
            Some(&block.bn2),
            &format!("{p}.project_conv"),
        )?;
        x = if block.has_shortcut() {
            e.binary("Add", &y, &x)
        } else {
            y
        };
    }
    let y = e.conv_bn(
        &x,
        &net.conv_head,
        Some(&net.bn1),
        &format!("{PREFIX}.conv_head"),
    )?;
    let y = e.clip(&y, &lo, &hi);
    let pooled = e.unary("GlobalAveragePool", &y);
    Ok(e.flatten(&pooled))
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use burn::module::{Module, Param, RunningState};
    use burn::tensor::{Distribution, Tensor, TensorData};
    use dronedar_core::onnx::{Dim, GraphBuilder, to_bytes};
    use ort::session::Session;
    use ort::value::Tensor as OrtTensor;

    use super::*;
    use crate::model::device;
    use crate::model::efficientnet::FEATURE_DIM;

    fn uniform(c: usize, lo: f64, hi: f64) -> Tensor<1> {
        Tensor::random([c], Distribution::Uniform(lo, hi), &device())
    }

    /// The backbone alone as a graph: `x` `[N,3,S,S]` → `features` `[N,1280]`.
    fn backbone_graph(net: &EfficientNet, s: usize) -> Vec<u8> {
        let mut g = GraphBuilder::new("efficientnet-lite0");
        let n = || Dim::Dynamic("N".into());
        let s = s as i64;
        g.input("x", &[n(), Dim::Fixed(3), Dim::Fixed(s), Dim::Fixed(s)]);
        g.output("features", &[n(), Dim::Fixed(FEATURE_DIM as i64)]);
        let mut e = Emitter::new(g);
        let y = efficientnet(&mut e, net, "x").unwrap();
        e.g.node("Identity", &[&y], &["features"], vec![]);
        to_bytes(&e.g.finish(super::super::PRODUCER, &BTreeMap::new()))
    }

    /// burn's eval forward vs onnxruntime on the exported backbone graph,
    /// random weights with random BatchNorm statistics and affine so that
    /// the folding is exercised; at a side where every stride-2 conv pads
    /// asymmetrically (96) and at one where some pad symmetrically (220:
    /// 55 → 28). Returns (max |diff|, max |feature|).
    fn parity(s: usize, seed: u64) -> (f64, f64) {
        let dev = device();
        dev.seed(seed);
        let mut net = EfficientNet::lite0(s, &dev);
        for bn in net.batch_norms_mut() {
            let [c] = bn.gamma.dims();
            bn.gamma = Param::from_tensor(uniform(c, 0.5, 1.5));
            bn.beta = Param::from_tensor(uniform(c, -0.5, 0.5));
            bn.running_mean = RunningState::new(uniform(c, -0.5, 0.5));
            bn.running_var = RunningState::new(uniform(c, 0.5, 2.0));
        }
        let net = net.valid();
        let n = 2;
        let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        let x: Vec<f32> = (0..n * 3 * s * s)
            .map(|_| (next() + next() + next() + next() - 2.0) * 1.73)
            .collect();
        let want = net
            .forward(Tensor::from_data(
                TensorData::new(x.clone(), [n, 3, s, s]),
                &dev,
            ))
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let bytes = backbone_graph(&net, s);
        let env = crate::onnx_eval::environment().expect("ORT_DYLIB_PATH");
        let mut session = Session::builder(env)
            .unwrap()
            .commit_from_memory(&bytes)
            .unwrap();
        let outputs = session
            .run(ort::inputs!["x" => OrtTensor::<f32>::from_array(([n, 3, s, s], x)).unwrap()])
            .unwrap();
        let (shape, got) = outputs["features"].try_extract_tensor::<f32>().unwrap();
        assert_eq!(&shape[..], &[n as i64, FEATURE_DIM as i64]);
        assert_eq!(got.len(), want.len());
        let mut max_abs = 0f64;
        let mut scale = 0f64;
        for (&g, &w) in got.iter().zip(&want) {
            assert!(g.is_finite() && w.is_finite(), "{g} vs {w}");
            max_abs = max_abs.max(f64::from((g - w).abs()));
            scale = scale.max(f64::from(w.abs()));
        }
        // Features that do not vary would make the comparison vacuous.
        let spread = want.iter().fold(0f32, |m, &v| m.max((v - want[0]).abs()));
        assert!(spread > 0.1, "features barely vary: spread {spread}");
        (max_abs, scale)
    }

    #[test]
    fn efficientnet_export_matches_burn_at_96_and_220() {
        for (s, seed) in [(96, 7), (220, 8)] {
            let (max_abs, scale) = parity(s, seed);
            println!(
                "efficientnet-lite0 export parity at {s}²: max |onnx − burn| = {max_abs:.3e} \
                 (max |feature| {scale:.3})"
            );
            assert!(
                max_abs <= 1e-4 * scale.max(1.0),
                "{s}: max diff {max_abs} at feature scale {scale}"
            );
        }
    }

    /// The reference checker (`onnx.checker.check_model`, full check with
    /// strict shape inference) accepts the backbone graph.
    #[test]
    fn efficientnet_graph_passes_the_onnx_checker() {
        let dir = tempfile::tempdir().unwrap();
        let dev = device();
        let mut paths = Vec::new();
        for s in [96, 220] {
            let net = EfficientNet::lite0(s, &dev).valid();
            let path = dir.path().join(format!("efficientnet-lite0-{s}.onnx"));
            std::fs::write(&path, backbone_graph(&net, s)).unwrap();
            paths.push(path);
        }
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../scripts/check-onnx.sh");
        let out = std::process::Command::new("bash")
            .arg(script)
            .args(&paths)
            .output()
            .unwrap();
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        println!("{text}");
        assert!(out.status.success(), "{text}");
        assert_eq!(text.matches(": ok").count(), paths.len(), "{text}");
    }
}
