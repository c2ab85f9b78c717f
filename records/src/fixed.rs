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
