//! Reading back the numbers of `summary.json`: JSON has no NaN or infinity, so serde writes an
//! undefined metric (NaN) as `null`; these read `null` back as NaN, so that a summary read
//! equals the summary written (infinities, which servo never writes, also come back as NaN).

use serde::{Deserialize, Deserializer};

/// A number, or NaN for `null`.
pub fn f64_or_nan<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// Three numbers, NaN for each `null`.
pub fn f64s_or_nan<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 3], D::Error> {
    Ok(<[Option<f64>; 3]>::deserialize(d)?.map(|x| x.unwrap_or(f64::NAN)))
}
