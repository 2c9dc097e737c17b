//! One camera's calibration factor: a robust, σ-weighted running estimate
//! of ln(truth ÷ answer) over the reports it has taken, forgetting old
//! ones.
//!
//! Why these choices: a camera's answers are off by a steady factor (a
//! wrong span, a lens the model never saw), so the quantity is a mean in
//! log space, where a factor is a shift. Each report weighs by the inverse
//! of its log variance (the truth's relative σ and the answer's own), so a
//! GPS log outweighs a coarse radar gate. A bad join (a radar track on
//! another target) must not drag the factor, so once the estimate stands a
//! residual beyond `huber_k` σ is down-weighted as Huber's M-estimator
//! does. Sites change (a lens refocused, a new airframe mix), so weights
//! decay with age, half-life `horizon_s`.

/// The `[calibration]` settings the estimate uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FactorSettings {
    pub min_reports: u64,
    pub max_factor: f64,
    pub horizon_s: f64,
    pub huber_k: f64,
}

/// The smallest log variance one report may claim: a truth of 0.1 %
/// relative σ. Without a floor one report with σ → 0 would own the mean.
const MIN_LOG_VAR: f64 = 1e-6;

/// A factor as the state file keeps it: the sums, and the age of the
/// last report instead of the process clock it was taken on.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Saved {
    pub sw: f64,
    pub swx: f64,
    pub swxx: f64,
    pub sww: f64,
    pub reports: u64,
    pub seconds_since_last: f64,
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct Factor {
    sw: f64,
    swx: f64,
    swxx: f64,
    sww: f64,
    reports: u64,
    last_s: Option<f64>,
}

impl Factor {
    /// Takes one report: `x` = ln(truth ÷ answer), `var_x` its variance,
    /// at `now_s` seconds of the server's clock.
    pub fn add(&mut self, x: f64, var_x: f64, now_s: f64, s: &FactorSettings) {
        // The caller refuses these; a non-finite one would poison the sums.
        if !(x.is_finite() && var_x.is_finite()) {
            return;
        }
        let var_x = var_x.max(MIN_LOG_VAR);
        if let Some(last) = self.last_s {
            let age = (now_s - last).max(0.0);
            let keep = (-age * std::f64::consts::LN_2 / s.horizon_s).exp();
            self.sw *= keep;
            self.swx *= keep;
            self.swxx *= keep;
            self.sww *= keep * keep;
        }
        self.last_s = Some(now_s);
        let mut w = 1.0 / var_x;
        if self.applied(s) {
            let sd = (var_x + self.dispersion()).sqrt();
            let r = (x - self.mean()).abs() / sd;
            if r > s.huber_k {
                w *= s.huber_k / r;
            }
        }
        self.sw += w;
        self.swx += w * x;
        self.swxx += w * x * x;
        self.sww += w * w;
        self.reports = self.reports.saturating_add(1);
    }

    /// What the state file keeps, at `now_s`.
    pub fn saved(&self, now_s: f64) -> Saved {
        Saved {
            sw: self.sw,
            swx: self.swx,
            swxx: self.swxx,
            sww: self.sww,
            reports: self.reports,
            seconds_since_last: self.last_s.map_or(0.0, |l| (now_s - l).max(0.0)),
        }
    }

    /// A saved factor, `elapsed_s` after it was saved, on a clock now at
    /// `now_s`; refused unless every sum is one a factor could have.
    pub fn restored(s: Saved, elapsed_s: f64, now_s: f64) -> Result<Self, String> {
        let sums = [s.sw, s.swx, s.swxx, s.sww, s.seconds_since_last];
        // Weights are at least 1/var for var ≤ a report's largest (σ below
        // the truth and a bounded answer variance), so a live sum is never
        // tiny; a decade of age is far past any horizon.
        if sums.iter().any(|v| !v.is_finite())
            || s.swxx < 0.0
            || s.sww < 0.0
            || !(0.0..=3.2e8).contains(&s.seconds_since_last)
            || s.reports > 1_000_000_000_000
            || (s.reports > 0) != (s.sw >= 1e-12)
            || (s.reports == 0 && s.sw != 0.0)
            || s.sww > s.sw * s.sw * (1.0 + 1e-9)
        {
            return Err(format!("sums no factor could have: {s:?}"));
        }
        Ok(Self {
            sw: s.sw,
            swx: s.swx,
            swxx: s.swxx,
            sww: s.sww,
            reports: s.reports,
            last_s: (s.reports > 0).then(|| now_s - s.seconds_since_last - elapsed_s.max(0.0)),
        })
    }

    pub fn reports(&self) -> u64 {
        self.reports
    }

    /// Whether answers take the factor: enough reports.
    pub fn applied(&self, s: &FactorSettings) -> bool {
        self.reports >= s.min_reports && self.sw > 0.0
    }

    fn mean(&self) -> f64 {
        if self.sw > 0.0 {
            self.swx / self.sw
        } else {
            0.0
        }
    }

    /// The weighted spread of the reports about their mean.
    fn dispersion(&self) -> f64 {
        if self.sw > 0.0 {
            (self.swxx / self.sw - self.mean().powi(2)).max(0.0)
        } else {
            0.0
        }
    }

    /// ln of the factor, bounded by `max_factor` either way.
    pub fn log_factor(&self, s: &FactorSettings) -> f64 {
        let b = s.max_factor.ln();
        self.mean().clamp(-b, b)
    }

    pub fn factor(&self, s: &FactorSettings) -> f64 {
        self.log_factor(s).exp()
    }

    /// Variance of ln factor: the weights' own (1 ÷ Σw, right when each
    /// report's σ is), or the scatter the reports show over their
    /// effective count, whichever is larger (reports whose σ claims too
    /// much).
    pub fn log_var(&self) -> f64 {
        if self.sw <= 0.0 {
            return 0.0;
        }
        let n_eff = self.sw * self.sw / self.sww;
        (1.0 / self.sw).max(self.dispersion() / n_eff)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: FactorSettings = FactorSettings {
        min_reports: 3,
        max_factor: 3.0,
        horizon_s: 1e9,
        huber_k: 2.5,
    };

    #[test]
    fn a_steady_bias_is_found_and_applied_after_min_reports() {
        let mut f = Factor::default();
        for (i, x) in [0.25, 0.15, 0.2].iter().enumerate() {
            assert!(!f.applied(&S), "{i}");
            f.add(*x, 0.01, i as f64, &S);
        }
        assert!(f.applied(&S));
        assert!((f.log_factor(&S) - 0.2).abs() < 1e-6);
        // Three equal weights of 100: 1/Σw = 1/300, above the scatter's.
        assert!((f.log_var() - 1.0 / 300.0).abs() < 1e-6, "{}", f.log_var());
    }

    #[test]
    fn precise_reports_outweigh_coarse_ones_and_an_outlier_is_held_down() {
        let mut f = Factor::default();
        f.add(0.1, 0.0001, 0.0, &S);
        f.add(0.5, 0.01, 1.0, &S);
        f.add(0.1, 0.0001, 2.0, &S);
        let before = f.log_factor(&S);
        assert!((before - 0.1).abs() < 0.01, "{before}");
        // A wrong join, 20 σ away: Huber gives it k/r of its weight.
        let mut robust = f.clone();
        robust.add(2.0, 0.0001, 3.0, &S);
        let mut plain = f.clone();
        plain.reports = 0; // as if not yet applied: full weight
        plain.add(2.0, 0.0001, 3.0, &S);
        assert!(robust.log_factor(&S) < plain.log_factor(&S));
        assert!(
            robust.log_factor(&S) - before < 0.35,
            "{}",
            robust.log_factor(&S)
        );
    }

    #[test]
    fn a_saved_factor_restores_to_the_same_estimate_and_ages_on() {
        let s = FactorSettings {
            horizon_s: 100.0,
            ..S
        };
        let mut f = Factor::default();
        for i in 0..4 {
            f.add(0.3, 0.01, f64::from(i), &s);
        }
        let saved = f.saved(10.0);
        assert_eq!(saved.seconds_since_last, 7.0);
        // Restored on a new process clock (now 2 s), 5 s after saving.
        let mut g = Factor::restored(saved, 5.0, 2.0).unwrap();
        assert_eq!(g.log_factor(&s), f.log_factor(&s));
        assert_eq!(g.reports(), 4);
        // The next report decays the old ones by 12 s of age on both.
        f.add(0.0, 0.01, 3.0 + 12.0, &s);
        g.add(0.0, 0.01, 2.0 + 0.0, &s);
        assert!((g.log_factor(&s) - f.log_factor(&s)).abs() < 1e-9);
        for bad in [
            Saved {
                sw: f64::NAN,
                ..saved
            },
            Saved { sww: -1.0, ..saved },
            Saved {
                reports: 0,
                ..saved
            },
            Saved {
                seconds_since_last: f64::INFINITY,
                ..saved
            },
        ] {
            assert!(Factor::restored(bad, 0.0, 0.0).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn the_factor_is_bounded_and_old_reports_fade() {
        let mut f = Factor::default();
        for i in 0..5 {
            f.add(3.0, 0.01, f64::from(i), &S);
        }
        assert!((f.factor(&S) - 3.0).abs() < 1e-9, "bounded at max_factor");
        let s = FactorSettings {
            horizon_s: 10.0,
            ..S
        };
        let mut g = Factor::default();
        for i in 0..5 {
            g.add(0.5, 0.01, f64::from(i), &s);
        }
        // 100 s later (ten half-lives) three reports of 0 outweigh them.
        for i in 0..3 {
            g.add(0.0, 0.01, 100.0 + f64::from(i), &s);
        }
        assert!(g.log_factor(&s).abs() < 0.05, "{}", g.log_factor(&s));
    }
}
