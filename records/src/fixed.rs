//! Numbers in the CSV tables with a fixed number of decimals (the precision each column has
//! always had), for `#[serde(serialize_with = ...)]`. Reading parses them as plain numbers.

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

/// Four significant digits, for figures whose scale is not known in advance (losses, gradient
/// norms, returns): plain between 0.001 and 1e6, with an exponent outside.
pub fn opt_sig4<S: Serializer>(value: &Option<f64>, serializer: S) -> Result<S::Ok, S::Error> {
    match value {
        Some(v) if *v == 0.0 || !v.is_finite() => serializer.collect_str(v),
        Some(v) if (1e-3..1e6).contains(&v.abs()) => {
            let decimals = significant_decimals(*v, 4);
            serializer.collect_str(&format_args!("{v:.decimals$}"))
        }
        Some(v) => serializer.collect_str(&format_args!("{v:.3e}")),
        None => serializer.serialize_none(),
    }
}

/// Decimals that show `digits` significant digits of `value` (none for large values; values
/// below 0.001 are taken as 0.001).
pub(crate) fn significant_decimals(value: f64, digits: i32) -> usize {
    (digits - 1 - value.abs().max(1e-3).log10().floor() as i32).max(0) as usize
}
