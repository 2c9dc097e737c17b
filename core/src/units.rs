//! Length units. The models are trained and output in feet (the dataset's
//! unit); the API speaks metres too. The conversion lives here only.

/// Metres per international foot (exact by definition).
pub const METRES_PER_FOOT: f64 = 0.3048;

/// Feet to metres.
pub fn ft_to_m(ft: f32) -> f32 {
    (f64::from(ft) * METRES_PER_FOOT) as f32
}

/// Metres to feet.
pub fn m_to_ft(m: f32) -> f32 {
    (f64::from(m) / METRES_PER_FOOT) as f32
}

/// A variance in ft² to m² (variances scale with the square of the unit).
pub fn variance_ft2_to_m2(var_ft2: f32) -> f32 {
    (f64::from(var_ft2) * METRES_PER_FOOT * METRES_PER_FOOT) as f32
}

/// The range unit a model declares in its metadata.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RangeUnit {
    Feet,
}

impl RangeUnit {
    /// The name used in model metadata.
    pub const fn name(self) -> &'static str {
        match self {
            RangeUnit::Feet => "ft",
        }
    }

    /// Parses a metadata unit name.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "ft" => Some(RangeUnit::Feet),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conversions_are_exact_to_f32() {
        assert_eq!(ft_to_m(100.0), 30.48);
        assert_eq!(m_to_ft(30.48), 100.0);
        assert_eq!(ft_to_m(0.0), 0.0);
        // 10 ft² = 10 × 0.09290304 m².
        assert!((variance_ft2_to_m2(10.0) - 0.929_030_4).abs() < 1e-6);
    }

    #[test]
    fn unit_names_round_trip() {
        assert_eq!(
            RangeUnit::from_name(RangeUnit::Feet.name()),
            Some(RangeUnit::Feet)
        );
        assert_eq!(RangeUnit::from_name("m"), None);
    }
}
