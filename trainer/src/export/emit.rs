//! Layer-by-layer emission of ONNX nodes from burn modules.

use burn::nn::conv::Conv2d;
use burn::nn::{BatchNorm, Linear, PaddingConfig2d};
use burn::tensor::Tensor;
use dronedar_core::onnx::{GraphBuilder, attr_int, attr_ints};

use crate::error::{Error, Result};
use crate::model::ranger::Ranger;
use crate::model::resnet::ResNet;

pub(super) struct Emitter {
    pub g: GraphBuilder,
}

/// A tensor's values as f32, in row-major order.
pub fn values<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>> {
    t.into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .map_err(|e| Error::Tensor(format!("{e:?}")))
}

/// BatchNorm folded into the conv before it: with `k = γ/√(σ²+ε)`,
/// `W' = W·k` per output channel and `b' = (b − μ)·k + β`. Done in f64 so
/// folding adds no error beyond the final rounding to f32.
pub fn fold_bn(conv: &Conv2d, bn: Option<&BatchNorm>) -> Result<(Vec<f32>, Vec<f32>)> {
    let w = values(conv.weight.val())?;
    let cout = conv.weight.dims()[0];
    let bias = match &conv.bias {
        Some(b) => values(b.val())?,
        None => vec![0.0; cout],
    };
    let Some(bn) = bn else {
        return Ok((w, bias));
    };
    let gamma = values(bn.gamma.val())?;
    let beta = values(bn.beta.val())?;
    let mean = values(bn.running_mean.value())?;
    let var = values(bn.running_var.value())?;
    let per = w.len() / cout;
    let k: Vec<f64> = (0..cout)
        .map(|o| f64::from(gamma[o]) / (f64::from(var[o]) + bn.epsilon).sqrt())
        .collect();
    let w = w
        .iter()
        .enumerate()
        .map(|(i, &v)| (f64::from(v) * k[i / per]) as f32)
        .collect();
    let b = (0..cout)
        .map(|o| ((f64::from(bias[o]) - f64::from(mean[o])) * k[o] + f64::from(beta[o])) as f32)
        .collect();
    Ok((w, b))
}

fn pads(p: &PaddingConfig2d) -> Result<[i64; 4]> {
    match *p {
        PaddingConfig2d::Valid => Ok([0; 4]),
        // burn's order is (top, left, bottom, right); ONNX's
        // [x1_begin, x2_begin, x1_end, x2_end] is the same.
        PaddingConfig2d::Explicit(t, l, b, r) => Ok([t as i64, l as i64, b as i64, r as i64]),
        PaddingConfig2d::Same => Err(Error::Config(
            "'same' padding is not exported; the models use explicit padding".into(),
        )),
    }
}

impl Emitter {
    pub fn new(g: GraphBuilder) -> Self {
        Self { g }
    }

    pub fn unary(&mut self, op: &str, x: &str) -> String {
        let y = self.g.fresh(&op.to_lowercase());
        self.g.node(op, &[x], &[&y], vec![]);
        y
    }

    pub fn binary(&mut self, op: &str, a: &str, b: &str) -> String {
        let y = self.g.fresh(&op.to_lowercase());
        self.g.node(op, &[a, b], &[&y], vec![]);
        y
    }

    /// Conv (+ folded BN) named after the conv's parameter path.
    pub fn conv_bn(
        &mut self,
        x: &str,
        conv: &Conv2d,
        bn: Option<&BatchNorm>,
        name: &str,
    ) -> Result<String> {
        let (w, b) = fold_bn(conv, bn)?;
        let dims: Vec<i64> = conv.weight.dims().iter().map(|&d| d as i64).collect();
        let w = self.g.weight(&format!("{name}.weight"), &dims, &w);
        let b = self.g.weight(&format!("{name}.bias"), &[dims[0]], &b);
        let y = self.g.fresh(name);
        let ks = conv.kernel_size.map(|v| v as i64);
        self.g.node(
            "Conv",
            &[x, &w, &b],
            &[&y],
            vec![
                attr_ints("kernel_shape", &ks),
                attr_ints("strides", &conv.stride.map(|v| v as i64)),
                attr_ints("dilations", &conv.dilation.map(|v| v as i64)),
                attr_ints("pads", &pads(&conv.padding)?),
                attr_int("group", conv.groups as i64),
            ],
        );
        Ok(y)
    }

    pub fn linear(&mut self, x: &str, lin: &Linear, name: &str) -> Result<String> {
        let y = self.g.fresh(name);
        self.linear_to(x, lin, name, &y)?;
        Ok(y)
    }

    /// Gemm with burn's `[in, out]` weight as B, so no transpose is needed.
    pub fn linear_to(&mut self, x: &str, lin: &Linear, name: &str, y: &str) -> Result<()> {
        let [din, dout] = lin.weight.dims();
        let w = values(lin.weight.val())?;
        let b = match &lin.bias {
            Some(b) => values(b.val())?,
            None => vec![0.0; dout],
        };
        let w = self
            .g
            .weight(&format!("{name}.weight"), &[din as i64, dout as i64], &w);
        let b = self.g.weight(&format!("{name}.bias"), &[dout as i64], &b);
        self.g.node("Gemm", &[x, &w, &b], &[y], vec![]);
        Ok(())
    }

    /// `Clip(x, min, max)` with the bounds as graph inputs (opset ≥ 11),
    /// e.g. ReLU6 with `min` = 0 and `max` = 6 from [`Self::scalar`].
    pub fn clip(&mut self, x: &str, min: &str, max: &str) -> String {
        let y = self.g.fresh("clip");
        self.g.node("Clip", &[x, min, max], &[&y], vec![]);
        y
    }

    /// A rank-0 f32 initializer (Clip's bounds must be scalars).
    pub fn scalar(&mut self, name: &str, v: f32) -> String {
        self.g.weight(name, &[], &[v])
    }

    pub fn resnet(&mut self, net: &ResNet, x: &str) -> Result<String> {
        let y = self.conv_bn(x, &net.conv1, Some(&net.bn1), "backbone.conv1")?;
        let y = self.unary("Relu", &y);
        let mut x = self.g.fresh("maxpool");
        self.g.node(
            "MaxPool",
            &[&y],
            &[&x],
            vec![
                attr_ints("kernel_shape", &[3, 3]),
                attr_ints("strides", &[2, 2]),
                attr_ints("pads", &[1, 1, 1, 1]),
            ],
        );
        for (i, stage) in net.stages().iter().enumerate() {
            for (j, block) in stage.iter().enumerate() {
                let p = format!("backbone.layer{}.{j}", i + 1);
                let identity = match &block.downsample {
                    Some(d) => {
                        self.conv_bn(&x, &d.conv, Some(&d.bn), &format!("{p}.downsample.0"))?
                    }
                    None => x.clone(),
                };
                let y = self.conv_bn(&x, &block.conv1, Some(&block.bn1), &format!("{p}.conv1"))?;
                let y = self.unary("Relu", &y);
                let mut y =
                    self.conv_bn(&y, &block.conv2, Some(&block.bn2), &format!("{p}.conv2"))?;
                if let Some(c3) = &block.conv3 {
                    let r = self.unary("Relu", &y);
                    y = self.conv_bn(&r, c3, block.bn3.as_ref(), &format!("{p}.conv3"))?;
                }
                let sum = self.binary("Add", &y, &identity);
                x = self.unary("Relu", &sum);
            }
        }
        let pooled = self.unary("GlobalAveragePool", &x);
        Ok(self.flatten(&pooled))
    }

    pub fn ranger(&mut self, net: &Ranger, x: &str) -> Result<String> {
        let mut x = x.to_owned();
        for (i, s) in net.stages.iter().enumerate() {
            let y = self.conv_bn(&x, &s.conv, Some(&s.bn), &format!("ranger.stages.{i}.conv"))?;
            let y = self.unary("Relu", &y);
            x = self.g.fresh("avgpool");
            self.g.node(
                "AveragePool",
                &[&y],
                &[&x],
                vec![
                    attr_ints("kernel_shape", &[2, 2]),
                    attr_ints("strides", &[2, 2]),
                ],
            );
        }
        Ok(self.flatten(&x))
    }

    pub(super) fn flatten(&mut self, x: &str) -> String {
        let y = self.g.fresh("flat");
        self.g
            .node("Flatten", &[x], &[&y], vec![attr_int("axis", 1)]);
        y
    }
}
