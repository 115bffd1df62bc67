//! The CSV tables of a run or a batch as named columns, a long run read every k-th step.

use super::Result;
use std::collections::BTreeMap;
use std::path::Path;

/// Most steps a figure of one run draws: a longer run is read every `k`-th step (and its last),
/// so that `plot` holds a bounded table whatever the run's length.
pub const MAX_PLOTTED_STEPS: u64 = 4000;

/// Numeric columns of a CSV file by name (empty cells: NaN), plus the text columns asked for.
pub struct Table {
    columns: BTreeMap<String, Vec<f64>>,
    text: BTreeMap<String, Vec<String>>,
}

/// Which rows [`Table::read`] keeps: all, or those of every `stride`-th value of the `step`
/// column and of the last step.
#[derive(Clone, Copy)]
pub struct Rows {
    stride: u64,
    last: u64,
}

impl Rows {
    pub const ALL: Rows = Rows { stride: 1, last: 0 };

    /// The rows of a run of `steps` rows, thinned to [`MAX_PLOTTED_STEPS`].
    pub fn thinned(steps: u64) -> Self {
        Rows {
            stride: steps.div_ceil(MAX_PLOTTED_STEPS).max(1),
            last: steps.saturating_sub(1),
        }
    }

    pub fn keeps(&self, step: u64) -> bool {
        self.stride == 1 || step.is_multiple_of(self.stride) || step == self.last
    }
}

impl Table {
    pub fn read(path: &Path, text_columns: &[&str], rows: Rows) -> Result<Self> {
        let failed =
            |e: &dyn std::fmt::Display| super::PlotError::Table(format!("{}: {e}", path.display()));
        let mut rd = csv::Reader::from_path(path).map_err(|e| failed(&e))?;
        let names: Vec<String> = rd
            .headers()
            .map_err(|e| failed(&e))?
            .iter()
            .map(String::from)
            .collect();
        for c in text_columns {
            if !names.iter().any(|n| n == c) {
                return Err(failed(&format!("no column `{c}`")));
            }
        }
        let step_column = names.iter().position(|n| n == "step");
        let mut columns: BTreeMap<String, Vec<f64>> =
            names.iter().map(|n| (n.clone(), Vec::new())).collect();
        let mut text: BTreeMap<String, Vec<String>> = text_columns
            .iter()
            .map(|n| (n.to_string(), Vec::new()))
            .collect();
        let mut rec = csv::StringRecord::new();
        while rd.read_record(&mut rec).map_err(|e| failed(&e))? {
            if let Some(k) = step_column {
                let step = rec.get(k).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
                if !rows.keeps(step) {
                    continue;
                }
            }
            for (n, v) in names.iter().zip(rec.iter()) {
                columns
                    .get_mut(n)
                    .expect("column")
                    .push(v.parse().unwrap_or(f64::NAN));
                if let Some(t) = text.get_mut(n) {
                    t.push(v.to_string());
                }
            }
        }
        Ok(Self { columns, text })
    }

    /// The numeric column `name` (empty when absent).
    pub fn col(&self, name: &str) -> &[f64] {
        self.columns.get(name).map_or(&[], |v| v.as_slice())
    }

    /// The text column `name`, one of those [`Table::read`] was asked for.
    pub fn text(&self, name: &str) -> &[String] {
        self.text.get(name).map_or(&[], |v| v.as_slice())
    }

    /// Rows read.
    pub fn len(&self) -> usize {
        self.columns.values().next().map_or(0, Vec::len)
    }
}

#[cfg(test)]
mod tests {
    use super::{Rows, MAX_PLOTTED_STEPS};

    /// A run of any length is drawn from at most MAX_PLOTTED_STEPS + 1 steps, its first and
    /// last included; a short one from all of them.
    #[test]
    fn long_runs_are_thinned_to_a_bounded_number_of_steps_with_their_ends() {
        for steps in [1u64, 10, 3999, 4000, 4001, 60_000, 300_000, 10_000_000] {
            let rows = Rows::thinned(steps);
            let kept = (0..steps).filter(|&s| rows.keeps(s)).count() as u64;
            assert!(kept <= MAX_PLOTTED_STEPS + 1, "{steps}: {kept} kept");
            assert!(
                rows.keeps(0) && rows.keeps(steps - 1),
                "{steps}: an end dropped"
            );
            if steps <= MAX_PLOTTED_STEPS {
                assert_eq!(kept, steps);
            } else {
                assert!(kept >= MAX_PLOTTED_STEPS / 2, "{steps}: only {kept} kept");
            }
        }
    }
}
