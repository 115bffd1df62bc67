//! The per-law aggregates of a batch (`aggregate.csv` / `.md`), computed over its rows in memory
//! bounded in their number: counts, sums and maxima in one pass, and each nearest-rank quantile
//! exactly, by its value's bits.
//!
//! A quantile of `n` values is the value of rank `ceil(q n)` (clamped to `[1, n]`) in the order
//! of `f64::total_cmp`. Each value is mapped to a 64-bit key of the same order; up to
//! [`COLLECTED`] keys of a list are held and sorted, and a longer list is narrowed pass by pass
//! over the rows: a histogram of the next 16 bits of the keys that share the prefix found so
//! far locates the rank's bucket, until the candidates are few enough to hold or all 64 bits are
//! known. The rows are read once for a batch of up to [`COLLECTED`] runs per law, and at most
//! five times in all.

use super::table::RunRow;
use crate::log::{write_atomic, Metric};
use std::borrow::Borrow;
use std::io;
use std::path::Path;

/// Most keys of one quantile's list held at once (512 KB).
pub const COLLECTED: usize = 1 << 16;

/// Bits of a key each narrowing pass resolves.
const DIGIT: u32 = 16;

/// A statistic of one law's runs.
#[derive(Debug, Clone, Copy)]
enum Stat {
    /// The number of runs.
    Runs,
    /// The number of converged runs.
    Converged,
    /// Converged runs over runs.
    ConvergenceRate,
    /// The nearest-rank quantile of the converged runs' steps.
    Steps(f64),
    /// The nearest-rank quantile of a metric over the runs that have it.
    Quantile(Metric, f64),
    /// The sum of a metric over the runs.
    Sum(Metric),
    /// The largest value of a metric.
    Max(Metric),
}

/// The statistics of `aggregate.csv`, each with its column (the bounds `servo check` reads):
/// one list, so a column's name and its value cannot drift apart.
const AGGREGATES: [(&str, Stat); 15] = [
    ("runs", Stat::Runs),
    ("converged", Stat::Converged),
    ("convergence_rate", Stat::ConvergenceRate),
    ("median_steps", Stat::Steps(0.5)),
    ("p95_steps", Stat::Steps(0.95)),
    ("median_err_t", Stat::Quantile(Metric::ErrT, 0.5)),
    ("p95_err_t", Stat::Quantile(Metric::ErrT, 0.95)),
    ("median_err_r_deg", Stat::Quantile(Metric::ErrRDeg, 0.5)),
    ("p95_err_r_deg", Stat::Quantile(Metric::ErrRDeg, 0.95)),
    (
        "median_max_path_deviation",
        Stat::Quantile(Metric::MaxPathDeviation, 0.5),
    ),
    (
        "median_path_length_ratio",
        Stat::Quantile(Metric::PathLengthRatio, 0.5),
    ),
    (
        "median_image_deviation_px",
        Stat::Quantile(Metric::MeanImageDeviationPx, 0.5),
    ),
    (
        "median_reference_deviation_px",
        Stat::Quantile(Metric::MaxReferenceDeviationPx, 0.5),
    ),
    ("view_exits", Stat::Sum(Metric::ViewExits)),
    ("max_twist_jump", Stat::Max(Metric::MaxTwistJump)),
];

/// The columns of `aggregate.csv`: `law`, then one a statistic.
pub fn aggregate_header() -> [&'static str; AGGREGATES.len() + 1] {
    let mut names = std::iter::once("law").chain(AGGREGATES.iter().map(|&(name, _)| name));
    std::array::from_fn(|_| names.next().expect("one name a column"))
}

/// One law's aggregate: the [`aggregate_header`] columns after `law`.
#[derive(Debug, Clone, PartialEq)]
pub struct AggregateRow {
    /// The law, by name.
    pub law: String,
    /// The values of the columns after `law`, `None` where undefined.
    pub values: [Option<f64>; AGGREGATES.len()],
}

impl AggregateRow {
    /// The value of an aggregate column.
    pub fn get(&self, column: &str) -> Option<f64> {
        AGGREGATES
            .iter()
            .position(|&(c, _)| c == column)
            .and_then(|i| self.values[i])
    }
}

/// The value of a statistic's list in a row (`None`: the row has none), for the quantiles.
fn listed(stat: Stat, r: &RunRow) -> Option<f64> {
    match stat {
        Stat::Steps(_) => r.status.converged().then_some(r.steps as f64),
        Stat::Quantile(m, _) => r.metric(m),
        _ => None,
    }
}

/// The key of `x`: unsigned order of keys is `f64::total_cmp`'s order of values.
fn key(x: f64) -> u64 {
    let b = x.to_bits();
    if b >> 63 == 1 {
        !b
    } else {
        b | 1 << 63
    }
}

/// The value of key `k` ([`key`]'s inverse).
fn value(k: u64) -> f64 {
    if k >> 63 == 1 {
        f64::from_bits(k & !(1 << 63))
    } else {
        f64::from_bits(!k)
    }
}

/// One quantile of one law's list, found over passes.
#[derive(Debug)]
struct Select {
    q: f64,
    /// Values in the list (known after the first pass).
    count: u64,
    /// The high `bits` bits the rank's key is known to have, and the rank (0-based) among the
    /// keys that have them.
    prefix: u64,
    bits: u32,
    rank: u64,
    /// Keys with the prefix, while they are at most `limit`; the histogram of their next
    /// [`DIGIT`] bits otherwise.
    keys: Vec<u64>,
    histogram: Vec<u32>,
    collecting: bool,
    answer: Option<Option<f64>>,
}

impl Select {
    fn new(q: f64) -> Self {
        Self {
            q,
            count: 0,
            prefix: 0,
            bits: 0,
            rank: 0,
            keys: Vec::new(),
            histogram: Vec::new(),
            collecting: true,
            answer: None,
        }
    }

    /// Whether key `k` is a candidate of this pass.
    fn matches(&self, k: u64) -> bool {
        self.bits == 0 || k >> (64 - self.bits) == self.prefix
    }

    /// Adds a candidate key of this pass; `first` the first pass (which counts the list).
    fn add(&mut self, k: u64, first: bool, limit: usize) {
        if first {
            self.count += 1;
        }
        if self.collecting {
            if self.keys.len() < limit {
                self.keys.push(k);
                return;
            }
            // Too many to hold: from here on, a histogram of the next digit.
            self.collecting = false;
            self.histogram = vec![0; 1 << DIGIT];
            for k in std::mem::take(&mut self.keys) {
                let d = self.digit(k);
                self.histogram[d] += 1;
            }
        }
        let d = self.digit(k);
        self.histogram[d] += 1;
    }

    fn digit(&self, k: u64) -> usize {
        ((k << self.bits) >> (64 - DIGIT)) as usize
    }

    /// Ends a pass: the answer when found, or the prefix narrowed for the next pass.
    fn end_pass(&mut self, first: bool, limit: usize) {
        if first {
            if self.count == 0 {
                self.answer = Some(None);
                return;
            }
            let n = self.count;
            self.rank = ((self.q * n as f64).ceil() as u64).clamp(1, n) - 1;
        }
        if self.collecting {
            self.keys.sort_unstable();
            self.answer = Some(Some(value(self.keys[self.rank as usize])));
            self.keys = Vec::new();
            return;
        }
        let mut below = 0u64;
        let (digit, size) = self
            .histogram
            .iter()
            .enumerate()
            .find_map(|(d, &c)| {
                let found = (self.rank < below + c as u64).then_some((d as u64, c as u64));
                below += c as u64;
                found
            })
            .expect("the rank is among the counted keys");
        self.rank -= below - size;
        self.prefix = (self.prefix << DIGIT) | digit;
        self.bits += DIGIT;
        self.histogram = Vec::new();
        if self.bits == 64 {
            self.answer = Some(Some(value(self.prefix)));
        } else {
            self.collecting = size as usize <= limit;
            if !self.collecting {
                self.histogram = vec![0; 1 << DIGIT];
            }
        }
    }
}

/// One law's statistics over passes.
#[derive(Debug)]
struct LawStats {
    law: String,
    runs: u64,
    converged: u64,
    /// Per statistic of [`AGGREGATES`]: its sum or maximum so far, or its quantile.
    sums: [f64; AGGREGATES.len()],
    maxima: [Option<f64>; AGGREGATES.len()],
    selects: Vec<(usize, Select)>,
}

impl LawStats {
    fn new(law: &str) -> Self {
        Self {
            law: law.to_string(),
            runs: 0,
            converged: 0,
            // (The sum of no values as the standard library makes it: sums as `Iterator::sum`.)
            sums: [std::iter::empty::<f64>().sum(); AGGREGATES.len()],
            maxima: [None; AGGREGATES.len()],
            selects: AGGREGATES
                .iter()
                .enumerate()
                .filter_map(|(i, &(_, stat))| match stat {
                    Stat::Steps(q) | Stat::Quantile(_, q) => Some((i, Select::new(q))),
                    _ => None,
                })
                .collect(),
        }
    }

    fn row(&self) -> AggregateRow {
        let mut values = [None; AGGREGATES.len()];
        for (i, &(_, stat)) in AGGREGATES.iter().enumerate() {
            values[i] = match stat {
                Stat::Runs => Some(self.runs as f64),
                Stat::Converged => Some(self.converged as f64),
                Stat::ConvergenceRate => Some(self.converged as f64 / self.runs as f64),
                Stat::Sum(_) => Some(self.sums[i]),
                Stat::Max(_) => self.maxima[i],
                Stat::Steps(_) | Stat::Quantile(..) => None,
            };
        }
        for (i, s) in &self.selects {
            values[*i] = s.answer.flatten();
        }
        AggregateRow {
            law: self.law.clone(),
            values,
        }
    }
}

/// Per-law aggregates of run rows, by law name. Steps statistics are over converged runs;
/// error statistics over every run that has them; sums in the rows' order.
pub fn aggregate<R: Borrow<RunRow>>(rows: &[R]) -> Vec<AggregateRow> {
    aggregate_passes(|| Ok(rows.iter().map(|r| Ok(r.borrow()))), COLLECTED)
        .expect("rows in memory read without error")
}

/// [`aggregate`] of the rows `pass()` yields, each call a new pass over the same rows in the
/// same order, in memory bounded in their number (`limit` keys a quantile; module doc).
pub fn aggregate_passes<I, R>(
    mut pass: impl FnMut() -> io::Result<I>,
    limit: usize,
) -> io::Result<Vec<AggregateRow>>
where
    I: Iterator<Item = io::Result<R>>,
    R: Borrow<RunRow>,
{
    let mut laws: Vec<LawStats> = Vec::new();
    let mut first = true;
    loop {
        for row in pass()? {
            let row = row?;
            let row = row.borrow();
            let at = match laws.iter().position(|l| l.law == row.law.name()) {
                Some(at) => at,
                None if first => {
                    laws.push(LawStats::new(row.law.name()));
                    laws.len() - 1
                }
                None => {
                    return Err(io::Error::other(
                        "the batch's rows changed between two passes over them",
                    ))
                }
            };
            let l = &mut laws[at];
            if first {
                l.runs += 1;
                l.converged += row.status.converged() as u64;
                for (i, &(_, stat)) in AGGREGATES.iter().enumerate() {
                    match stat {
                        Stat::Sum(m) => l.sums[i] += row.metric(m).unwrap_or(0.0),
                        Stat::Max(m) => {
                            if let Some(v) = row.metric(m) {
                                let max = l.maxima[i].get_or_insert(v);
                                if v.total_cmp(max).is_gt() {
                                    *max = v;
                                }
                            }
                        }
                        _ => {}
                    }
                }
            }
            for (i, s) in &mut l.selects {
                if s.answer.is_some() {
                    continue;
                }
                if let Some(v) = listed(AGGREGATES[*i].1, row) {
                    let k = key(v);
                    if s.matches(k) {
                        s.add(k, first, limit);
                    }
                }
            }
        }
        let mut open = false;
        for l in &mut laws {
            for (_, s) in &mut l.selects {
                if s.answer.is_none() {
                    s.end_pass(first, limit);
                    open |= s.answer.is_none();
                }
            }
        }
        first = false;
        if !open {
            break;
        }
    }
    laws.sort_by(|a, b| a.law.cmp(&b.law));
    Ok(laws.iter().map(LawStats::row).collect())
}

/// Writes `aggregate.csv` (full precision) and `aggregate.md` (rounded) into `dir`.
pub fn write_aggregates(dir: &Path, agg: &[AggregateRow]) -> io::Result<()> {
    let cell = |v: Option<f64>| v.map_or_else(String::new, |x| x.to_string());
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(aggregate_header())?;
    for a in agg {
        w.write_record(std::iter::once(a.law.clone()).chain(a.values.iter().map(|&v| cell(v))))?;
    }
    write_atomic(
        &dir.join("aggregate.csv"),
        &w.into_inner()
            .map_err(|e| io::Error::other(e.to_string()))?,
    )?;
    let short = |v: Option<f64>| {
        v.map_or_else(
            || "-".to_string(),
            |x| {
                if x.fract() == 0.0 && x.abs() < 1e9 {
                    format!("{x}")
                } else {
                    format!("{x:.4}")
                }
            },
        )
    };
    let md = crate::log::markdown::table(
        &aggregate_header(),
        agg.iter()
            .map(|a| std::iter::once(a.law.clone()).chain(a.values.iter().map(|&v| short(v)))),
    );
    write_atomic(&dir.join("aggregate.md"), md.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::super::table::RunStatus;
    use super::*;
    use crate::control::LawKind;
    use crate::sim::Status;
    use rand::{Rng, SeedableRng};

    /// The statistics as they are defined: each list sorted whole (`total_cmp`), the
    /// nearest rank read off it.
    fn plain(rows: &[RunRow]) -> Vec<Vec<Option<f64>>> {
        let mut laws: Vec<&str> = rows.iter().map(|r| r.law.name()).collect();
        laws.sort();
        laws.dedup();
        laws.iter()
            .map(|&law| {
                let rs: Vec<&RunRow> = rows.iter().filter(|r| r.law.name() == law).collect();
                AGGREGATES
                    .iter()
                    .map(|&(_, stat)| {
                        let list = |f: &dyn Fn(&RunRow) -> Option<f64>| {
                            crate::stats::sorted(rs.iter().filter_map(|r| f(r)).collect())
                        };
                        let converged = rs.iter().filter(|r| r.status.converged()).count();
                        match stat {
                            Stat::Runs => Some(rs.len() as f64),
                            Stat::Converged => Some(converged as f64),
                            Stat::ConvergenceRate => Some(converged as f64 / rs.len() as f64),
                            Stat::Steps(q) | Stat::Quantile(_, q) => {
                                crate::stats::percentile(&list(&|r: &RunRow| listed(stat, r)), q)
                            }
                            Stat::Sum(m) => Some(rs.iter().filter_map(|r| r.metric(m)).sum()),
                            Stat::Max(m) => list(&|r: &RunRow| r.metric(m)).last().copied(),
                        }
                    })
                    .collect()
            })
            .collect()
    }

    /// Random rows: ties (steps, a few repeated values), signed zeros, undefined metrics,
    /// failed runs.
    fn rows(n: usize, seed: u64) -> Vec<RunRow> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        (0..n)
            .map(|i| {
                let law =
                    [LawKind::Proposed, LawKind::Pbvs, LawKind::TwoHalfD][rng.gen_range(0..3)];
                let status = match rng.gen_range(0..4) {
                    0 => RunStatus::Ended(Status::Lost),
                    1 => RunStatus::Panicked,
                    _ => RunStatus::Ended(Status::Converged),
                };
                let mut r = RunRow::failed(i as u64, law.into(), 0, None, status, String::new());
                r.steps = rng.gen_range(1..40);
                for m in r.metrics.iter_mut() {
                    *m = match rng.gen_range(0..10) {
                        0 => None,
                        1 => Some(-0.0),
                        2 => Some(0.0),
                        3 => Some(1.5),
                        4 => Some(-rng.gen::<f64>() * 1e-3),
                        _ => Some(rng.gen::<f64>().powi(3) * 10f64.powi(rng.gen_range(-8..4))),
                    };
                }
                r
            })
            .collect()
    }

    #[test]
    fn every_statistic_is_that_of_the_sorted_lists_whatever_the_memory_it_may_hold() {
        for (n, seed) in [(0, 1), (1, 2), (7, 3), (300, 4), (5000, 5)] {
            let rows = rows(n, seed);
            let want = plain(&rows);
            // From holding every key to holding one: the lists narrowed over one to four
            // passes of their bits.
            for limit in [COLLECTED, 64, 3, 1] {
                let mut passes = 0;
                let got = aggregate_passes(
                    || {
                        passes += 1;
                        Ok(rows.iter().map(|r| Ok(r.clone())))
                    },
                    limit,
                )
                .unwrap();
                let got: Vec<Vec<Option<f64>>> = got.iter().map(|a| a.values.to_vec()).collect();
                // Bit for bit: -0 and +0 told apart.
                let bits = |v: &Vec<Vec<Option<f64>>>| {
                    v.iter()
                        .map(|l| l.iter().map(|x| x.map(f64::to_bits)).collect::<Vec<_>>())
                        .collect::<Vec<_>>()
                };
                assert_eq!(bits(&got), bits(&want), "{n} rows, {limit} keys held");
                assert!(passes <= 5, "{passes} passes");
                if limit == COLLECTED {
                    assert!(passes <= 1 + (n == 0) as usize, "{passes} passes");
                }
            }
        }
    }
}
