//! The summary statistics of every table servo writes (`aggregate.csv`, `estimates.csv`,
//! `servo bench`): one definition of each, so that a median here is a median there.

/// The nearest-rank percentile `q` (in `[0, 1]`) of `sorted` (ascending): the smallest value
/// with at least a fraction `q` of the values at or below it, `sorted[ceil(q n) - 1]` (the
/// first value for `q = 0`). Always one of the values; `None` for no values.
pub fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    Some(sorted[rank - 1])
}

/// The arithmetic mean, `None` for no values.
pub fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// `values` sorted ascending (NaN last, by `f64::total_cmp`).
pub fn sorted(mut values: Vec<f64>) -> Vec<f64> {
    values.sort_by(f64::total_cmp);
    values
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_percentile_is_the_nearest_rank() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0];
        assert_eq!(percentile(&v, 0.5), Some(5.0));
        assert_eq!(percentile(&v, 0.9), Some(9.0));
        assert_eq!(percentile(&v, 0.95), Some(10.0));
        assert_eq!(percentile(&v, 0.0), Some(1.0));
        assert_eq!(percentile(&v, 1.0), Some(10.0));
        assert_eq!(percentile(&[3.0, 7.0, 8.0], 0.5), Some(7.0));
        assert_eq!(percentile(&[], 0.5), None);
        // At least a fraction q at or below it, and it is the smallest such value.
        for n in 1..40 {
            let v: Vec<f64> = (0..n).map(f64::from).collect();
            for q in [0.1, 0.25, 0.5, 0.9, 0.95] {
                let p = percentile(&v, q).unwrap();
                let below = v.iter().filter(|&&x| x <= p).count() as f64;
                assert!(
                    below >= q * n as f64 && (below - 1.0) < q * n as f64,
                    "{n} {q}"
                );
            }
        }
        assert_eq!(mean(&[1.0, 2.0, 6.0]), Some(3.0));
        assert_eq!(mean(&[]), None);
        assert_eq!(sorted(vec![3.0, f64::NAN, -1.0])[..2], [-1.0, 3.0]);
    }
}
