//! Numbers in the CSV tables with a fixed number of decimals (the precision each column has
//! always had), for `#[serde(serialize_with = ...)]`, and [`Precision`], the same for tables
//! written cell by cell (`metrics.csv`). Reading parses them as plain numbers.

use serde::Serializer;

macro_rules! decimals {
    ($($name:ident, $opt:ident => $digits:literal;)*) => {$(
        pub fn $name<S: Serializer>(value: &f64, serializer: S) -> Result<S::Ok, S::Error> {
            serializer.collect_str(&format_args!(concat!("{:.", $digits, "}"), value))
        }

        #[allow(dead_code)]
        pub fn $opt<S: Serializer>(value: &Option<f64>, serializer: S) -> Result<S::Ok, S::Error> {
            match value {
                Some(value) => $name(value, serializer),
                None => serializer.serialize_none(),
            }
        }
    )*};
}

decimals! {
    d0, opt_d0 => 0;
    d1, opt_d1 => 1;
    d2, opt_d2 => 2;
    d3, opt_d3 => 3;
    d4, opt_d4 => 4;
}

/// How a table writes a figure's number: a fixed number of decimals (a count has 0), or
/// significant digits for figures whose scale is not known in advance (losses, gradient norms,
/// returns).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Precision {
    Decimals(usize),
    /// Plain between 0.001 and 1e6, with an exponent outside (`7.000e-4`); 0 is `0`.
    Significant(usize),
}

impl Precision {
    pub fn format(self, value: f64) -> String {
        match self {
            Precision::Decimals(decimals) => format!("{value:.decimals$}"),
            Precision::Significant(_) if value == 0.0 || !value.is_finite() => value.to_string(),
            Precision::Significant(digits) if (1e-3..1e6).contains(&value.abs()) => {
                let decimals = significant_decimals(value, digits as i32);
                format!("{value:.decimals$}")
            }
            Precision::Significant(digits) => {
                let decimals = digits.saturating_sub(1);
                format!("{value:.decimals$e}")
            }
        }
    }
}

/// Decimals that show `digits` significant digits of `value` (none for large values; values
/// below 0.001 are taken as 0.001).
fn significant_decimals(value: f64, digits: i32) -> usize {
    (digits - 1 - value.abs().max(1e-3).log10().floor() as i32).max(0) as usize
}

#[cfg(test)]
mod tests {
    use super::Precision;

    #[test]
    fn significant_digits_are_plain_in_range_and_exponents_outside() {
        let sig4 = Precision::Significant(4);
        let written: Vec<String> = [-0.0123456, 1234.4, 0.0, 7e-4, 2.5e7, f64::NAN]
            .map(|v| sig4.format(v))
            .into();
        assert_eq!(
            written,
            ["-0.01235", "1234", "0", "7.000e-4", "2.500e7", "NaN"]
        );
        assert_eq!(Precision::Decimals(2).format(12.346), "12.35");
        assert_eq!(Precision::Decimals(0).format(15.0), "15");
    }
}
