//! One track's constant-velocity Kalman filter on range.

/// One track's filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Track {
    pub(super) r: f64,
    pub(super) v: f64,
    /// Covariance [[p00, p01], [p01, p11]].
    pub(super) p00: f64,
    pub(super) p01: f64,
    pub(super) p11: f64,
    pub(super) t: f64,
    /// The target span its measurements were answered with.
    pub(super) span_m: Option<f32>,
    /// The class ratio they were answered with (`class_ratio_used`).
    pub(super) class_ratio: Option<f32>,
}

impl Track {
    pub(super) fn new(z: f64, var: f64, t: f64) -> Self {
        // Unknown initial rate: a wide prior (30 m/s σ) lets the first
        // few measurements set it.
        Self {
            r: z,
            v: 0.0,
            p00: var,
            p01: 0.0,
            p11: 900.0,
            t,
            span_m: None,
            class_ratio: None,
        }
    }

    fn predict(&mut self, dt: f64, q: f64) {
        if dt <= 0.0 {
            return;
        }
        let (dt2, dt3, dt4) = (dt * dt, dt * dt * dt, dt * dt * dt * dt);
        self.r += self.v * dt;
        let p00 = self.p00 + 2.0 * dt * self.p01 + dt2 * self.p11 + q * dt4 / 4.0;
        let p01 = self.p01 + dt * self.p11 + q * dt3 / 2.0;
        let p11 = self.p11 + q * dt2;
        (self.p00, self.p01, self.p11) = (p00, p01, p11);
    }

    fn update(&mut self, z: f64, var: f64) {
        let s = self.p00 + var;
        let (k0, k1) = (self.p00 / s, self.p01 / s);
        let innovation = z - self.r;
        self.r += k0 * innovation;
        self.v += k1 * innovation;
        let (p00, p01, p11) = (self.p00, self.p01, self.p11);
        self.p00 = (1.0 - k0) * p00;
        self.p01 = (1.0 - k0) * p01;
        self.p11 = p11 - k1 * p01;
    }
}

impl Track {
    /// This track predicted to `t` and updated with the measurement `z`
    /// (white variance `var`), or why the filter cannot go on: its
    /// prediction across the gap, or its update, has a [`Self::defect`].
    pub(super) fn measured(
        &self,
        t: f64,
        z: f64,
        var: f64,
        q: f64,
        plausible_m: (f64, f64),
    ) -> Result<Self, String> {
        let dt = t - self.t;
        let mut next = *self;
        next.predict(dt, q);
        if let Some(d) = next.defect(plausible_m) {
            return Err(format!("restarted: predicted across {dt:.3} s, {d}"));
        }
        next.update(z, var);
        next.t = self.t.max(t);
        match next.defect(plausible_m) {
            Some(d) => Err(format!("restarted: after the update, {d}")),
            None => Ok(next),
        }
    }

    /// Why this state cannot be answered, if it cannot: a range outside
    /// `plausible_m` (the same bounds a raw range must meet) or anything
    /// non-finite, or a variance that is not positive. A filter in such a
    /// state has been fed a gap or a jump its constant-velocity model
    /// cannot bridge; it is restarted rather than reported.
    fn defect(&self, plausible_m: (f64, f64)) -> Option<String> {
        let (lo, hi) = plausible_m;
        // Raw ranges are checked in feet and sent in metres as f32: a
        // measurement at an edge may round a hair outside it, by a part in
        // 10⁷ of that edge. Never to 0 or below.
        let inside = self.r > 0.0 && self.r >= lo * (1.0 - 1e-6) && self.r <= hi * (1.0 + 1e-6);
        if !(self.r.is_finite() && inside) {
            return Some(format!(
                "the filtered range {:.1} m left the plausible {lo:.1}..={hi:.1} m",
                self.r
            ));
        }
        let finite = [self.v, self.p00, self.p01, self.p11]
            .iter()
            .all(|x| x.is_finite());
        // The variance is sent as f32: it must stay finite and positive there.
        let sent = self.p00 as f32;
        if !(finite && sent.is_finite() && sent > 0.0 && self.p11 > 0.0) {
            return Some(format!(
                "the filter's state is not usable (rate {:.3e} m/s, variance {:.3e} m²)",
                self.v, self.p00
            ));
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SPAN: (f64, f64) = (1.0, 6000.0);

    #[test]
    fn a_prediction_across_a_long_gap_can_leave_the_span_and_is_named() {
        // Approaching at 60 m/s, last seen at 40 m: 4.9 s later the
        // constant-velocity prediction is far behind the camera.
        let mut t = Track::new(40.0, 4.0, 0.0);
        t.v = -60.0;
        assert_eq!(t.defect(SPAN), None);
        t.predict(4.9, 9.0);
        let why = t.defect(SPAN).expect("a negative prediction is a defect");
        assert!(why.contains("left the plausible"), "{why}");
    }

    #[test]
    fn non_finite_or_non_positive_states_are_defects() {
        let ok = Track::new(100.0, 25.0, 0.0);
        for bad in [
            Track { r: f64::NAN, ..ok },
            Track {
                v: f64::INFINITY,
                ..ok
            },
            Track { p00: 0.0, ..ok },
            Track { p00: -1.0, ..ok },
            Track { p00: 1e300, ..ok },
            Track {
                p11: f64::NAN,
                ..ok
            },
            Track { r: 7000.0, ..ok },
            Track { r: 0.5, ..ok },
        ] {
            assert!(bad.defect(SPAN).is_some(), "{bad:?}");
        }
        // At the edges, including f32 rounding of the edge itself, and
        // never at or below 0 however small the lower edge.
        assert_eq!(Track { r: 1.0, ..ok }.defect(SPAN), None);
        assert_eq!(
            Track {
                r: 1.0 * (1.0 - 1e-7),
                ..ok
            }
            .defect(SPAN),
            None
        );
        assert!(Track { r: 0.0, ..ok }.defect((0.0, 10.0)).is_some());
        assert!(Track { r: -1e-9, ..ok }.defect((1e-12, 10.0)).is_some());
        assert_eq!(
            Track {
                r: 6000.0 * (1.0 + 1e-7),
                ..ok
            }
            .defect(SPAN),
            None
        );
    }
}
