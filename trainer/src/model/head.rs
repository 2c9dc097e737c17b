//! The range head shared by DroneDAR and DroneRanger: an optional box gate
//! on the image features, concatenation with the box features, and a
//! two-layer MLP to the range in feet, and optionally a second output from
//! the same hidden layer: the log of the range variance (ft²).
//!
//! The *anchored* head (not in the paper, see [`Anchor`]) keeps that MLP but
//! reads its output as a bounded log-space correction to a pinhole prior.

use burn::module::{Module, Param, RunningState};
use burn::nn::{Dropout, DropoutConfig, Linear, LinearConfig};
use burn::tensor::activation::{relu, sigmoid, tanh};
use burn::tensor::{Device, Tensor, TensorData};

/// Hidden width of the MLP (paper).
pub const HIDDEN: usize = 256;
/// Dropout before the first linear layer (paper); removed in the export.
pub const DROPOUT: f64 = 0.2;
/// Index of the aspect ratio `w/h` in both box feature sets
/// (`[w, h, w·h, w/h]`): the one feature that says nothing about range.
pub const BOX_ASPECT: usize = 3;
/// Index of the area `w·h`: the box's size without its shape.
pub const BOX_AREA: usize = 2;

/// Whether the correction of a head blind to the box's `size` and/or
/// `aspect` sees box feature `i` of `[w, h, w·h, w/h]`. Width and height
/// each carry both (their logs' difference is the aspect), so either
/// blindness hides them; the area is the size alone, the aspect the shape
/// alone; blind to both, the correction sees no box feature.
pub fn box_visible(i: usize, size: bool, aspect: bool) -> bool {
    match i {
        BOX_AREA => !size,
        BOX_ASPECT => !aspect,
        _ => !size && !aspect,
    }
}

/// `ln(b)` standardised with the training set's mean and spread, per
/// feature. Box features are a few hundredths beside image features of
/// order one, and range goes as 1/size: raw, the head barely uses them and
/// must build 1/x from ReLU pieces; logged, a pinhole's `ln r = ln span −
/// ln α` is linear. Fixed at the start of training, saved with the weights.
#[derive(Module, Debug)]
pub struct BoxNorm {
    pub mean: RunningState<Tensor<1>>,
    pub inv_std: RunningState<Tensor<1>>,
}

impl BoxNorm {
    /// Every box feature is a positive size, area or ratio (boxes are
    /// validated > 0), so the log is defined; the floor only keeps a zero
    /// that slipped through finite.
    pub const FLOOR: f32 = 1e-12;

    pub fn forward(&self, bbox: Tensor<2>) -> Tensor<2> {
        let mean = self.mean.value().unsqueeze::<2>();
        let inv_std = self.inv_std.value().unsqueeze::<2>();
        (bbox.clamp_min(Self::FLOOR).log() - mean) * inv_std
    }
}

/// The geometric prior of the anchored head and the bound on the
/// network's say over it:
///
/// `ln r = ln S − (p·ln w + (1−p)·ln h) + b·tanh(z)`,
///
/// with `w`, `h` the first two box features (angular width and height for
/// `angular_size`, frame fractions for `wh_area_aspect`), `S = exp(log_span)`
/// the learned prior span, `p = sigmoid(mix_logit)` how much of the box
/// size is read off its width, `z` the MLP's output and `b` the bound.
///
/// Why this form: the prior's exponents sum to one, so doubling the box
/// halves the range whatever the weights are. The image branch can only
/// move the answer by a factor within `exp(±b)`, so on a drone, sky or
/// sensor it never saw the answer stays within that factor of geometry
/// instead of wherever the features happen to point, which is how the
/// paper head failed off its generator (range stuck in 85–357 ft).
#[derive(Module, Debug)]
pub struct Anchor {
    /// `ln S` in the range unit per unit of box feature (ft·rad⁻¹ … ft).
    pub log_span: Param<Tensor<1>>,
    pub mix_logit: Param<Tensor<1>>,
    /// `b`, fixed at construction and saved with the weights.
    pub bound: RunningState<Tensor<1>>,
    /// A constant added to `ln r`, 0 but in an export whose correction is
    /// scaled about a centre ([`Head::scale_correction`]). Not saved with
    /// the weights: a checkpoint is always the model as trained.
    pub shift: f32,
}

impl Anchor {
    /// The default bound, `ln 3`: a correction of up to ×3 either way covers
    /// a 0.25–1.3 m airframe family against a ~0.5 m prior and foreshortening
    /// to a third, and no more.
    pub const DEFAULT_BOUND: f32 = 1.098_612_3;

    fn new(bound: f32, device: &Device) -> Self {
        let scalar = |v: f32| Tensor::from_data(TensorData::new(vec![v], [1]), device);
        Self {
            log_span: Param::from_tensor(scalar(0.0)),
            mix_logit: Param::from_tensor(scalar(0.0)),
            bound: RunningState::new(scalar(bound)),
            shift: 0.0,
        }
    }

    /// `[N, F]` raw box features → the prior `ln r` `[N, 1]`.
    pub fn prior(&self, bbox: Tensor<2>) -> Tensor<2> {
        self.prior_with(bbox, None)
    }

    /// [`Self::prior`] with `log_span` `[N, 1]` (each sample's own `ln S`,
    /// a constant: no gradient reaches it) in place of the learned one.
    pub fn prior_with(&self, bbox: Tensor<2>, log_span: Option<Tensor<2>>) -> Tensor<2> {
        let [n, _] = bbox.dims();
        let logs = bbox.narrow(1, 0, 2).clamp_min(BoxNorm::FLOOR).log();
        let p = sigmoid(self.mix_logit.val()).unsqueeze::<2>();
        let ones = Tensor::<2>::ones([1, 1], &p.device());
        let mix = Tensor::cat(vec![p.clone(), ones - p], 1);
        let size = (logs * mix).sum_dim(1);
        let s = match log_span {
            Some(s) => s.detach(),
            None => self.log_span.val().unsqueeze::<2>().expand([n, 1]),
        };
        if self.shift == 0.0 {
            s - size
        } else {
            (s - size).add_scalar(self.shift)
        }
    }
}

/// The least-squares pinhole fit that starts an anchored head:
/// `ln r = s − p·ln w − (1−p)·ln h` over `(w, h, range)` triples, `p`
/// limited to [0.05, 0.95] (a box whose width and height never vary apart
/// says nothing about `p`), returned with the residual variance of `ln r`.
pub fn fit_prior(rows: &[(f32, f32, f32)]) -> Option<(f64, f64, f64)> {
    let pts: Vec<(f64, f64)> = rows
        .iter()
        .filter(|(w, h, r)| *w > 0.0 && *h > 0.0 && *r > 0.0 && r.is_finite())
        .map(|&(w, h, r)| {
            let (lw, lh, lr) = (f64::from(w).ln(), f64::from(h).ln(), f64::from(r).ln());
            (lw - lh, lr + lh)
        })
        .collect();
    if pts.is_empty() {
        return None;
    }
    let n = pts.len() as f64;
    let (mx, my) = pts
        .iter()
        .fold((0.0, 0.0), |(a, b), (x, y)| (a + x / n, b + y / n));
    let (sxx, sxy) = pts.iter().fold((0.0, 0.0), |(a, b), (x, y)| {
        (a + (x - mx).powi(2), b + (x - mx) * (y - my))
    });
    let p = if sxx > 1e-9 { -sxy / sxx } else { 0.5 }.clamp(0.05, 0.95);
    let s = my + p * mx;
    let var = pts
        .iter()
        .map(|(x, y)| (y - (s - p * x)).powi(2))
        .sum::<f64>()
        / n;
    Some((p, s, var))
}

#[derive(Module, Debug)]
pub struct Head {
    /// Log-standardisation of the box features; `None` feeds them raw, as
    /// the paper does.
    pub box_norm: Option<BoxNorm>,
    /// `g = sigmoid(Linear(F → C))`; `None` is the ungated ablation.
    pub gate: Option<Linear>,
    pub dropout: Dropout,
    pub fc1: Linear,
    pub fc2: Linear,
    /// `log σ²` (ft²) from the hidden layer; `None` for range-only models.
    /// Anchored heads predict the *relative* variance, `log (σ/r)²`, and
    /// add `2·ln r`, so an uncertainty grows with the range it belongs to.
    pub log_var: Option<Linear>,
    /// The pinhole prior that `fc2` corrects; `None` is the paper's head,
    /// whose `fc2` is the range itself.
    pub anchor: Option<Anchor>,
    /// 0/1 per box feature, applied after `box_norm`: which features the
    /// gate and the MLP see. `None` = all of them.
    pub box_mask: Option<RunningState<Tensor<1>>>,
}

impl Head {
    pub fn new(
        features: usize,
        box_features: usize,
        gate: bool,
        uncertainty: bool,
        box_norm: bool,
        device: &Device,
    ) -> Self {
        Self {
            box_norm: box_norm.then(|| BoxNorm {
                mean: RunningState::new(Tensor::zeros([box_features], device)),
                inv_std: RunningState::new(Tensor::ones([box_features], device)),
            }),
            gate: gate.then(|| LinearConfig::new(box_features, features).init(device)),
            dropout: DropoutConfig::new(DROPOUT).init(),
            fc1: LinearConfig::new(features + box_features, HIDDEN).init(device),
            fc2: LinearConfig::new(HIDDEN, 1).init(device),
            log_var: uncertainty.then(|| LinearConfig::new(HIDDEN, 1).init(device)),
            anchor: None,
            box_mask: None,
        }
    }

    /// Turns the head into the anchored one with correction bound `bound`
    /// (log units). `fc2` starts at a tenth of its random scale with no
    /// bias, so training starts from the prior itself.
    pub fn anchored(mut self, bound: f32, device: &Device) -> Self {
        self.anchor = Some(Anchor::new(bound, device));
        self.fc2.weight = Param::from_tensor(self.fc2.weight.val().mul_scalar(0.1).detach());
        self.fc2.bias = Some(Param::from_tensor(Tensor::zeros([1], device)));
        self
    }

    /// Hides part of the box from the correction: the gate and the MLP see
    /// only the features [`box_visible`] allows; the prior still reads the
    /// raw width and height. Why hide the size: given it, the MLP can learn
    /// the training set's range distribution (few far samples, so small
    /// boxes are pulled nearer), a bias that is right on its generator and
    /// wrong wherever ranges are distributed otherwise. Why hide the shape:
    /// on the families set the flattest boxes are the smallest airframes
    /// (quadcopters), so the aspect becomes an airframe-size cue, and a new
    /// airframe with flat boxes (a fixed wing, which is larger) is
    /// shortened by it. Without either, the correction can only come from
    /// what the drone looks like.
    pub fn blind_to(
        mut self,
        box_features: usize,
        size: bool,
        aspect: bool,
        device: &Device,
    ) -> Self {
        let mask: Vec<f32> = (0..box_features)
            .map(|i| f32::from(u8::from(box_visible(i, size, aspect))))
            .collect();
        self.box_mask = Some(RunningState::new(Tensor::from_data(
            TensorData::new(mask, [box_features]),
            device,
        )));
        self
    }

    /// Sets the anchored head's prior to `p` and `ln S` (a no-op for the
    /// paper head).
    pub fn with_prior(mut self, p: f64, log_span: f64, device: &Device) -> Self {
        if let Some(a) = &mut self.anchor {
            let scalar = |v: f64| Tensor::from_data(TensorData::new(vec![v as f32], [1]), device);
            let logit = (p / (1.0 - p)).ln();
            a.mix_logit = Param::from_tensor(scalar(logit));
            a.log_span = Param::from_tensor(scalar(log_span));
        }
        self
    }

    /// Sets the anchored head's `ln S` alone (a no-op for the paper head):
    /// how an export fixes the span its graph assumes.
    pub fn set_log_span(&mut self, log_span: f64, device: &Device) {
        if let Some(a) = &mut self.anchor {
            a.log_span = Param::from_tensor(Tensor::from_data(
                TensorData::new(vec![log_span as f32], [1]),
                device,
            ));
        }
    }

    /// Scales an anchored head's correction about `centre` (log units):
    /// `ln r = prior + centre + α·(b·tanh z − centre)`, its bound `b` made
    /// `α·b` and `(1 − α)·centre` added to the prior; a no-op for the paper
    /// head. How an export shrinks a correction that validation off the
    /// training distribution says is partly noise there
    /// (`crate::correction_scale`) without touching the network. The centre
    /// is what the correction does on the whole (a span-prior model's box is
    /// a steady factor larger than its span), which shrinking must keep.
    pub fn scale_correction(mut self, alpha: f32, centre: f32, device: &Device) -> Self {
        if let Some(a) = &mut self.anchor {
            let bound = a.bound.value().mul_scalar(alpha);
            a.bound = RunningState::new(bound.to_device(device));
            a.shift += (1.0 - alpha) * centre;
        }
        self
    }

    /// Starts an anchored head's correction at `offset` (log units) for
    /// every sample, through `fc2`'s bias: `b·tanh(bias) = offset`, with
    /// `|offset|` held within half the bound so the correction keeps room
    /// both ways. Returns the offset set (a no-op, 0, for the paper head).
    pub fn with_correction_offset(mut self, offset: f64, device: &Device) -> (Self, f64) {
        let Some(bound) = self
            .anchor
            .as_ref()
            .and_then(|a| a.bound.value().into_data().try_to_vec::<f32>().ok())
            .and_then(|v| v.first().copied())
        else {
            return (self, 0.0);
        };
        let half = 0.5 * f64::from(bound);
        let offset = offset.clamp(-half, half);
        let bias = (offset / f64::from(bound)).atanh() as f32;
        self.fc2.bias = Some(Param::from_tensor(Tensor::from_data(
            TensorData::new(vec![bias], [1]),
            device,
        )));
        (self, offset)
    }

    /// Starts the log-variance bias at `log_var` (the log of the spread of
    /// the training ranges), so the first NLL steps see a plausible σ rather
    /// than σ = 1 ft, whose huge residual terms would jolt the shared layers.
    pub fn with_log_var_bias(mut self, log_var: f32, device: &Device) -> Self {
        if let Some(l) = &mut self.log_var {
            l.bias = Some(Param::from_tensor(Tensor::from_data(
                TensorData::new(vec![log_var], [1]),
                device,
            )));
        }
        self
    }

    /// Starts the output bias at `range_ft`. With Huber δ = 1 ft the
    /// gradient on the output offset is at most 1, so from a zero bias Adam
    /// spends hundreds of steps just climbing to the typical range; starting
    /// at the training median lets the first epochs learn the shape instead.
    pub fn with_output_bias(mut self, range_ft: f32, device: &Device) -> Self {
        self.fc2.bias = Some(Param::from_tensor(Tensor::from_data(
            TensorData::new(vec![range_ft], [1]),
            device,
        )));
        self
    }

    /// Sets the box standardisation from the training set's features
    /// (`features` row-major, `dim` per sample); a no-op without one.
    pub fn with_box_stats(mut self, features: &[f32], dim: usize, device: &Device) -> Self {
        let Some(norm) = &mut self.box_norm else {
            return self;
        };
        let n = features.len() / dim.max(1);
        if n == 0 {
            return self;
        }
        let logs: Vec<f64> = features
            .iter()
            .map(|&v| f64::from(v.max(BoxNorm::FLOOR)).ln())
            .collect();
        let mut mean = vec![0f64; dim];
        let mut var = vec![0f64; dim];
        for row in logs.chunks_exact(dim) {
            for (m, v) in mean.iter_mut().zip(row) {
                *m += v / n as f64;
            }
        }
        for row in logs.chunks_exact(dim) {
            for ((s, v), m) in var.iter_mut().zip(row).zip(&mean) {
                *s += (v - m).powi(2) / n as f64;
            }
        }
        // A constant feature (the aspect of a fixed-shape box) gets unit
        // scale rather than a division by zero.
        let inv: Vec<f32> = var
            .iter()
            .map(|v| (1.0 / v.sqrt().max(1e-3)) as f32)
            .collect();
        let mean: Vec<f32> = mean.iter().map(|&m| m as f32).collect();
        norm.mean = RunningState::new(Tensor::from_data(TensorData::new(mean, [dim]), device));
        norm.inv_std = RunningState::new(Tensor::from_data(TensorData::new(inv, [dim]), device));
        self
    }

    /// Adds `offset` to the log-variance bias: multiplying every variance by
    /// `exp(offset)`, which is how a validation-fitted calibration scale
    /// becomes part of the exported model.
    pub fn shift_log_var(mut self, offset: f32) -> Self {
        if let Some(l) = &mut self.log_var
            && let Some(b) = l.bias.take()
        {
            l.bias = Some(Param::from_tensor(b.val().add_scalar(offset)));
        }
        self
    }

    /// `features` `[N, C]`, `bbox` `[N, F]` → range `[N, 1]` and, when the
    /// head has one, `log σ²` `[N, 1]`.
    pub fn forward(&self, features: Tensor<2>, bbox: Tensor<2>) -> (Tensor<2>, Option<Tensor<2>>) {
        self.forward_spans(features, bbox, None)
    }

    /// [`Self::forward`] with each sample's anchor span `log_span` `[N, 1]`
    /// ([`Anchor::prior_with`]); the paper head has no span and ignores it.
    pub fn forward_spans(
        &self,
        features: Tensor<2>,
        bbox: Tensor<2>,
        log_span: Option<Tensor<2>>,
    ) -> (Tensor<2>, Option<Tensor<2>>) {
        let raw = bbox.clone();
        let bbox = match &self.box_norm {
            Some(n) => n.forward(bbox),
            None => bbox,
        };
        let bbox = match &self.box_mask {
            Some(m) => bbox * m.value().unsqueeze::<2>(),
            None => bbox,
        };
        let c = match &self.gate {
            Some(g) => features * sigmoid(g.forward(bbox.clone())),
            None => features,
        };
        let x = self.dropout.forward(Tensor::cat(vec![c, bbox], 1));
        let hidden = relu(self.fc1.forward(x));
        let log_var = self.log_var.as_ref().map(|l| l.forward(hidden.clone()));
        let out = self.fc2.forward(hidden);
        match &self.anchor {
            None => (out, log_var),
            Some(a) => {
                let bound = a.bound.value().unsqueeze::<2>();
                let ln_r = a.prior_with(raw, log_span) + tanh(out) * bound;
                // Detached: the variance is trained to fit the range's
                // errors, and must not pull the range to where they are
                // cheap to excuse (as the NLL's detached mean in training).
                let log_var = log_var.map(|lv| lv + ln_r.clone().detach().mul_scalar(2.0));
                (ln_r.exp(), log_var)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    use super::*;
    use crate::model::device;

    /// `linear`'s weight and bias drawn afresh from `rng`, uniform in
    /// ±1/√fan-in as burn initialises them.
    fn redraw(linear: &mut Linear, rng: &mut StdRng, dev: &Device) {
        let [fan_in, fan_out] = linear.weight.dims();
        let bound = 1.0 / (fan_in as f32).sqrt();
        let mut draw =
            |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-bound..bound)).collect() };
        let w = draw(fan_in * fan_out);
        linear.weight = Param::from_tensor(Tensor::from_data(
            TensorData::new(w, [fan_in, fan_out]),
            dev,
        ));
        if linear.bias.is_some() {
            let b = draw(fan_out);
            linear.bias = Some(Param::from_tensor(Tensor::from_data(
                TensorData::new(b, [fan_out]),
                dev,
            )));
        }
    }

    /// The gated 8-feature head of the blindness tests, its layers drawn
    /// from a generator of its own before it is anchored (which scales fc2
    /// and zeroes its bias, as in training): what the device's shared
    /// generator hands out depends on which tests drew from it first, and
    /// a draw whose correction happens to be flat between two boxes would
    /// make the "sighted" checks fail for no fault of the head.
    fn seeded_head(dev: &Device) -> Head {
        let mut head = Head::new(8, 4, true, false, true, dev);
        let mut rng = StdRng::seed_from_u64(29);
        for linear in [head.gate.as_mut(), Some(&mut head.fc1), Some(&mut head.fc2)]
            .into_iter()
            .flatten()
        {
            redraw(linear, &mut rng, dev);
        }
        head
    }

    #[test]
    fn fit_prior_recovers_a_pinhole_and_limits_p() {
        // r = 1300 / (w^0.7 · h^0.3) exactly, over boxes whose aspect varies.
        let rows: Vec<(f32, f32, f32)> = (1..40)
            .map(|i| {
                let w = 0.001 * i as f32;
                let h = w * (0.4 + 0.03 * (i % 7) as f32);
                (w, h, 1300.0 / (w.powf(0.7) * h.powf(0.3)))
            })
            .collect();
        let (p, s, var) = fit_prior(&rows).unwrap();
        assert!((p - 0.7).abs() < 1e-3, "p {p}");
        assert!((s - 1300f64.ln()).abs() < 1e-3, "ln S {s}");
        assert!(var < 1e-6, "residual {var}");
        // A fixed aspect says nothing about p: the midpoint, still exact.
        let square: Vec<_> = (1..10)
            .map(|i| (0.01 * i as f32, 0.01 * i as f32, 5.0 / (0.01 * i as f32)))
            .collect();
        let (p, s, _) = fit_prior(&square).unwrap();
        assert_eq!(p, 0.5);
        assert!((s - 5f64.ln()).abs() < 1e-5);
        // Width alone explains range: p is held at 0.95, not beyond.
        let wide: Vec<_> = (1..30)
            .map(|i| {
                let w = 0.002 * i as f32;
                (w, 0.01 + 0.003 * (i % 5) as f32, 2.0 / (w * w))
            })
            .collect();
        assert_eq!(fit_prior(&wide).unwrap().0, 0.95);
        assert!(fit_prior(&[(0.0, 0.1, 10.0), (0.1, 0.1, f32::NAN)]).is_none());
    }

    #[test]
    fn anchored_head_starts_at_its_prior_and_stays_within_its_bound() {
        let dev = device();
        let head = Head::new(8, 4, true, true, true, &dev)
            .anchored(0.5, &dev)
            .with_prior(0.6, 3.0, &dev);
        let bbox = Tensor::from_data(
            TensorData::new(
                vec![0.02f32, 0.01, 0.0002, 2.0, 0.3, 0.5, 0.15, 0.6],
                [2, 4],
            ),
            &dev,
        );
        let features: Tensor<2> = Tensor::ones([2, 8], &dev);
        let want: Vec<f32> = [(0.02f32, 0.01f32), (0.3, 0.5)]
            .iter()
            .map(|(w, h)| 3f32.exp() / (w.powf(0.6) * h.powf(0.4)))
            .collect();
        let (r, lv) = head.forward(features.clone(), bbox.clone());
        let r = r.into_data().try_to_vec::<f32>().unwrap();
        for (g, w) in r.iter().zip(&want) {
            // fc2 starts at a tenth of its scale: within a few % of the prior.
            assert!((g / w - 1.0).abs() < 0.2, "{g} vs prior {w}");
        }
        assert_eq!(lv.map(|t| t.dims()), Some([2, 1]));
        // However large the network's output, the answer stays within e^±b.
        let mut loud = head;
        loud.fc2.weight = Param::from_tensor(loud.fc2.weight.val().mul_scalar(1e4));
        let (r, _) = loud.forward(features, bbox);
        for (g, w) in r.into_data().try_to_vec::<f32>().unwrap().iter().zip(&want) {
            let k = g / w;
            assert!(
                (0.5f32.exp().recip() * 0.999..=0.5f32.exp() * 1.001).contains(&k),
                "{k}"
            );
        }
    }

    #[test]
    fn class_spans_scale_the_answer_exactly() {
        // Two samples of one box (so one correction), anchored on class
        // spans 0.3 and 0.6 m: their prior ranges, and their answers, are
        // exactly 2× apart, and the learned S plays no part.
        use crate::train::data::{SampleSource, log_span_tensor};
        use crate::train::span::{Spanned, tests as span_tests};
        let dev = device();
        let src = span_tests::Targets::new(vec![Some("small"), Some("large")], vec![None, None]);
        let config = crate::train::TrainConfig {
            anchored: true,
            span_prior: crate::train::SpanMode::Class,
            classes: span_tests::classes(),
            ..crate::train::TrainConfig::default()
        };
        let spanned = Spanned::new(&config.span_setting().unwrap(), &src, "training").unwrap();
        let spans = log_span_tensor(&spanned, 0..2, &dev).unwrap().unwrap();
        let f = src.get(0).unwrap().features;
        let bbox = Tensor::from_data(TensorData::new([f.clone(), f].concat(), [2, 4]), &dev);
        let mut head = seeded_head(&dev)
            .anchored(1.0, &dev)
            .with_prior(0.7, 9.0, &dev);
        head.fc2.weight = Param::from_tensor(head.fc2.weight.val().mul_scalar(30.0));
        let anchor = head.anchor.as_ref().unwrap();
        let prior = anchor
            .prior_with(bbox.clone(), Some(spans.clone()))
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert!(
            (f64::from(prior[1] - prior[0]) - 2f64.ln()).abs() < 4e-6,
            "{prior:?}"
        );
        // ln(0.3 m in ft) − size: the learned ln S = 9 is not in it.
        let size = 0.7 * 0.02f64.ln() + 0.3 * 0.01f64.ln();
        let want = (0.3 / 0.3048f64).ln() - size;
        assert!((f64::from(prior[0]) - want).abs() < 1e-5, "{prior:?}");
        let features: Tensor<2> = Tensor::ones([2, 8], &dev);
        let (r, _) = head.forward_spans(features, bbox, Some(spans));
        let r = r.into_data().try_to_vec::<f32>().unwrap();
        // Exact but for f32 rounding of ln S, the prior and exp.
        assert!((f64::from(r[1] / r[0]) - 2.0).abs() < 4e-6, "{r:?}");
    }

    #[test]
    fn a_correction_offset_starts_the_answer_off_the_prior_within_half_the_bound() {
        let dev = device();
        let head = Head::new(8, 4, false, false, false, &dev)
            .anchored(1.0, &dev)
            .with_prior(0.5, 2.0, &dev);
        let (mut head, set) = head.with_correction_offset(-0.2, &dev);
        assert!((set + 0.2).abs() < 1e-12);
        head.fc2.weight = Param::from_tensor(head.fc2.weight.val().mul_scalar(0.0));
        let bbox = Tensor::from_data(
            TensorData::new(vec![0.02f32, 0.01, 2e-4, 2.0], [1, 4]),
            &dev,
        );
        let (r, _) = head.forward(Tensor::ones([1, 8], &dev), bbox.clone());
        let prior = head.anchor.as_ref().unwrap().prior(bbox).exp();
        let k = r.into_data().try_to_vec::<f32>().unwrap()[0]
            / prior.into_data().try_to_vec::<f32>().unwrap()[0];
        assert!((f64::from(k) - (-0.2f64).exp()).abs() < 1e-5, "{k}");
        assert_eq!(head.with_correction_offset(3.0, &dev).1, 0.5);
    }

    #[test]
    fn a_scaled_correction_moves_the_answer_that_share_of_the_way_off_the_prior() {
        let dev = device();
        let head = Head::new(8, 4, false, false, false, &dev)
            .anchored(1.0, &dev)
            .with_prior(0.5, 2.0, &dev);
        let (head, _) = head.with_correction_offset(-0.3, &dev);
        let bbox = Tensor::from_data(
            TensorData::new(vec![0.02f32, 0.01, 2e-4, 2.0], [1, 4]),
            &dev,
        );
        let prior = head.anchor.as_ref().unwrap().prior(bbox.clone()).exp();
        let prior = prior.into_data().try_to_vec::<f32>().unwrap()[0];
        let ln_k = |h: &Head| {
            let (r, _) = h.forward(Tensor::ones([1, 8], &dev), bbox.clone());
            f64::from((r.into_data().try_to_vec::<f32>().unwrap()[0] / prior).ln())
        };
        let full = ln_k(&head);
        assert!(full.abs() > 0.05, "{full}");
        for alpha in [0.0f32, 0.4, 1.0] {
            let scaled = ln_k(&head.clone().scale_correction(alpha, 0.0, &dev));
            assert!(
                (scaled - f64::from(alpha) * full).abs() < 1e-5,
                "{alpha}: {scaled} {full}"
            );
            // About a centre: that share of the way from the centre, and
            // the centre itself with none of the correction kept.
            let centre = -0.25f32;
            let about = ln_k(&head.clone().scale_correction(alpha, centre, &dev));
            let want = f64::from(centre) + f64::from(alpha) * (full - f64::from(centre));
            assert!((about - want).abs() < 1e-5, "{alpha}: {about} {want}");
        }
    }

    #[test]
    fn size_blind_correction_ignores_the_box_size() {
        // Two boxes of the same aspect, the second k times larger: through
        // a size-blind head the range is exactly the prior's 1/k apart,
        // whatever the (loud) network says; a head that sees the size
        // moves them apart by its correction too.
        let dev = device();
        let k = 7.0f32;
        let bbox = Tensor::from_data(
            TensorData::new(
                vec![
                    0.02f32,
                    0.01,
                    0.0002,
                    2.0,
                    0.02 * k,
                    0.01 * k,
                    0.0002 * k * k,
                    2.0,
                ],
                [2, 4],
            ),
            &dev,
        );
        let features: Tensor<2> = Tensor::ones([2, 8], &dev);
        let ratio = |blind: bool| {
            let mut head = seeded_head(&dev)
                .anchored(1.0, &dev)
                .with_prior(0.5, 3.0, &dev)
                .with_box_stats(&[0.01, 0.01, 1e-4, 1.0, 0.1, 0.05, 5e-3, 2.0], 4, &dev);
            if blind {
                head = head.blind_to(4, true, false, &dev);
            }
            head.fc2.weight = Param::from_tensor(head.fc2.weight.val().mul_scalar(30.0));
            let (r, _) = head.forward(features.clone(), bbox.clone());
            let r = r.into_data().try_to_vec::<f32>().unwrap();
            r[0] / r[1]
        };
        let blind = ratio(true);
        assert!((blind / k - 1.0).abs() < 1e-4, "size-blind ratio {blind}");
        let sighted = ratio(false);
        assert!((sighted / k - 1.0).abs() > 1e-2, "sighted ratio {sighted}");
    }

    #[test]
    fn aspect_blind_correction_ignores_the_box_shape() {
        // Two boxes of one area, the second a times flatter: with p = 0.5
        // the prior reads only the area, so through an aspect-blind head
        // they get the same range whatever the (loud) network says.
        let dev = device();
        let a = 3.0f32;
        let (w, h) = (0.02f32, 0.01f32);
        let bbox = Tensor::from_data(
            TensorData::new(
                vec![w, h, w * h, w / h, w * a, h / a, w * h, w * a * a / h],
                [2, 4],
            ),
            &dev,
        );
        let features: Tensor<2> = Tensor::ones([2, 8], &dev);
        let ratio = |size: bool, aspect: bool| {
            let mut head = seeded_head(&dev)
                .anchored(1.0, &dev)
                .with_prior(0.5, 3.0, &dev)
                .with_box_stats(&[0.01, 0.01, 1e-4, 1.0, 0.1, 0.05, 5e-3, 2.0], 4, &dev)
                .blind_to(4, size, aspect, &dev);
            head.fc2.weight = Param::from_tensor(head.fc2.weight.val().mul_scalar(30.0));
            let (r, _) = head.forward(features.clone(), bbox.clone());
            let r = r.into_data().try_to_vec::<f32>().unwrap();
            r[0] / r[1]
        };
        for size in [false, true] {
            let blind = ratio(size, true);
            assert!((blind - 1.0).abs() < 1e-4, "aspect-blind ratio {blind}");
        }
        let sighted = ratio(false, false);
        assert!((sighted - 1.0).abs() > 1e-2, "sighted ratio {sighted}");
        // Blind to the size only, the aspect still moves the answer.
        let size_blind = ratio(true, false);
        assert!(
            (size_blind - 1.0).abs() > 1e-2,
            "size-blind ratio {size_blind}"
        );
    }

    #[test]
    fn box_visibility_follows_the_blindness() {
        let seen = |s, a| (0..4).filter(|&i| box_visible(i, s, a)).collect::<Vec<_>>();
        assert_eq!(seen(false, false), [0, 1, 2, 3]);
        assert_eq!(seen(true, false), [BOX_ASPECT]);
        assert_eq!(seen(false, true), [BOX_AREA]);
        assert!(seen(true, true).is_empty());
    }
}
