//! The target's size: how a known span enters a model's answer.
//!
//! Range from one camera is size ÷ angular size. A model that declares a
//! span prior ([`SpanPrior`], metadata `dronedar.span`) answers as if every
//! target were `prior_m` across, and its answer is proportional to that
//! figure: the anchored head computes `ln r = ln S − ln θ + c(image)` with a
//! correction `c` that never sees `S`, and the pinhole model is `S / θ`.
//! So a span known for this target (the caller's, or its detector class's)
//! enters exactly by [`rescale`]: range × S′/S, variance × (S′/S)², plus the
//! spread of the span itself when it is only known for the class. The
//! server and the trainer's evaluation both call it, so an evaluated model
//! is scored exactly as it is served.

/// Smallest span accepted, metres: a 5 cm micro-drone.
pub const MIN_SPAN_M: f64 = 0.05;
/// Largest span accepted, metres: a 50 m airframe is larger than any
/// unmanned aircraft flying (the largest, the RQ-4, spans 40 m).
pub const MAX_SPAN_M: f64 = 50.0;
/// Largest spread accepted, σ of ln span: a factor e ≈ 2.7 either way at
/// 1σ already says the class tells nothing about size.
pub const MAX_SPAN_SPREAD: f64 = 1.0;

/// The only way a span enters today (`dronedar.span = "proportional"`).
pub const PROPORTIONAL: &str = "proportional";

/// A model whose answer is proportional to the span it assumes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpanPrior {
    /// The span every answer assumes, metres.
    pub prior_m: f64,
}

/// Checks a span in metres; the error says the bound.
pub fn check_span(span_m: f64) -> Result<f64, String> {
    if span_m.is_finite() && (MIN_SPAN_M..=MAX_SPAN_M).contains(&span_m) {
        Ok(span_m)
    } else {
        Err(format!(
            "a span must be finite and within {MIN_SPAN_M}..={MAX_SPAN_M} m (got {span_m})"
        ))
    }
}

/// Checks a spread (σ of ln span); the error says the bound.
pub fn check_spread(spread: f64) -> Result<f64, String> {
    if spread.is_finite() && (0.0..=MAX_SPAN_SPREAD).contains(&spread) {
        Ok(spread)
    } else {
        Err(format!(
            "a span spread (σ of ln span) must be finite and within 0..={MAX_SPAN_SPREAD} (got {spread})"
        ))
    }
}

/// The span one answer used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpanUsed {
    pub span_m: f64,
    /// σ of ln span: 0 when the span is this target's own.
    pub spread: f64,
}

/// A model's answer (range and its variance, any one unit) re-expressed
/// for the span `used` instead of the prior it assumed.
///
/// `var′ = var·k² + r′²·spread²` with `k = S′/S`: the log-range variance
/// the model gives plus the log-span variance, which are independent
/// because the correction does not see the span. A missing variance stays
/// missing: the span's spread alone would understate it.
pub fn rescale(
    range: f32,
    variance: Option<f32>,
    prior: SpanPrior,
    used: SpanUsed,
) -> (f32, Option<f32>) {
    let k = used.span_m / prior.prior_m;
    let r = f64::from(range) * k;
    let var = variance.map(|v| (f64::from(v) * k * k + r * r * used.spread * used.spread) as f32);
    (r as f32, var)
}

#[cfg(test)]
mod tests {
    use super::*;

    const PRIOR: SpanPrior = SpanPrior { prior_m: 0.35 };

    #[test]
    fn doubling_the_span_doubles_the_range_and_quadruples_the_variance() {
        for (r, v) in [(123.4_f32, 55.5_f32), (15.0, 0.01), (650.0, 9.0e4)] {
            let one = rescale(r, Some(v), PRIOR, SpanUsed { span_m: 0.4, spread: 0.0 });
            let two = rescale(r, Some(v), PRIOR, SpanUsed { span_m: 0.8, spread: 0.0 });
            assert!((two.0 / one.0 - 2.0).abs() < 1e-6, "{one:?} {two:?}");
            let (v1, v2) = (one.1.unwrap(), two.1.unwrap());
            assert!((v2 / v1 - 4.0).abs() < 4e-6, "{v1} {v2}");
        }
    }

    #[test]
    fn the_prior_itself_changes_nothing() {
        let (r, v) = rescale(200.0, Some(100.0), PRIOR, SpanUsed { span_m: 0.35, spread: 0.0 });
        assert_eq!((r, v), (200.0, Some(100.0)));
        assert_eq!(rescale(200.0, None, PRIOR, SpanUsed { span_m: 0.7, spread: 0.3 }).1, None);
    }

    #[test]
    fn a_class_spread_adds_its_log_variance() {
        let (r, v) = rescale(100.0, Some(0.0), PRIOR, SpanUsed { span_m: 0.35, spread: 0.2 });
        assert_eq!(r, 100.0);
        // σ(ln r) = 0.2 → σ(r) ≈ 0.2·r.
        assert!((v.unwrap().sqrt() - 20.0).abs() < 1e-3, "{v:?}");
    }

    #[test]
    fn spans_and_spreads_are_bounded_and_the_message_says_the_bound() {
        for bad in [0.0, -1.0, 0.049, 50.01, f64::NAN, f64::INFINITY] {
            let e = check_span(bad).unwrap_err();
            assert!(e.contains("0.05..=50 m"), "{e}");
        }
        assert_eq!(check_span(0.05), Ok(0.05));
        assert_eq!(check_span(50.0), Ok(50.0));
        for bad in [-0.1, 1.01, f64::NAN] {
            assert!(check_spread(bad).unwrap_err().contains("0..=1"));
        }
        assert_eq!(check_spread(0.0), Ok(0.0));
    }
}
