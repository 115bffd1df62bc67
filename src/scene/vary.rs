//! `[batch.vary]`: scene parameters drawn anew for every run of a batch, uniform in their
//! ranges, from the run's own seed (so shards, `--resume` and `--batch-run` see the same
//! values), each a column of `runs.csv`.

use super::build::Invalid;
use super::error::FieldPath;
use rand::{Rng, SeedableRng};
use std::collections::BTreeMap;

/// What values a parameter takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Domain {
    /// A relative error, above -1 (a believed focal length stays positive).
    RelativeError,
    /// Any finite number.
    Real,
    /// Zero or more.
    NonNegative,
    /// More than zero.
    Positive,
    /// A probability, in [0, 1].
    Probability,
    /// A whole number of control periods, from 0 to [`super::build::MAX_LATENCY_STEPS`],
    /// drawn uniform among the whole numbers of the range.
    Periods,
    /// As [`Domain::Periods`], from 1.
    Every,
}

/// A parameter `[batch.vary]` can draw: its key, the table it is written into, its domain.
#[derive(Debug)]
pub struct Variable {
    /// Its key, the same in `[batch.vary]`, in its table and as a column of `runs.csv`.
    pub name: &'static str,
    table: &'static str,
    domain: Domain,
}

/// Every parameter `[batch.vary]` can draw.
pub const VARIABLES: [Variable; 20] = [
    Variable {
        name: "fx_error",
        table: "calibration",
        domain: Domain::RelativeError,
    },
    Variable {
        name: "fy_error",
        table: "calibration",
        domain: Domain::RelativeError,
    },
    Variable {
        name: "cx_error",
        table: "calibration",
        domain: Domain::Real,
    },
    Variable {
        name: "cy_error",
        table: "calibration",
        domain: Domain::Real,
    },
    Variable {
        name: "k1",
        table: "camera.distortion",
        domain: Domain::Real,
    },
    Variable {
        name: "k2",
        table: "camera.distortion",
        domain: Domain::Real,
    },
    Variable {
        name: "pixel_sigma",
        table: "noise",
        domain: Domain::NonNegative,
    },
    Variable {
        name: "drift_sigma",
        table: "noise",
        domain: Domain::NonNegative,
    },
    Variable {
        name: "outlier_rate",
        table: "noise",
        domain: Domain::Probability,
    },
    Variable {
        name: "stuck_rate",
        table: "noise",
        domain: Domain::Probability,
    },
    Variable {
        name: "swap_rate",
        table: "noise",
        domain: Domain::Probability,
    },
    Variable {
        name: "outlier_radius_px",
        table: "noise",
        domain: Domain::Positive,
    },
    Variable {
        name: "gain",
        table: "control",
        domain: Domain::Positive,
    },
    Variable {
        name: "gain_v",
        table: "control",
        domain: Domain::Positive,
    },
    Variable {
        name: "gain_z",
        table: "control",
        domain: Domain::Positive,
    },
    Variable {
        name: "desired_depth",
        table: "control",
        domain: Domain::Positive,
    },
    Variable {
        name: "latency_compensation_steps",
        table: "control",
        domain: Domain::Periods,
    },
    Variable {
        name: "latency_steps",
        table: "robot",
        domain: Domain::Periods,
    },
    Variable {
        name: "camera_every",
        table: "robot",
        domain: Domain::Every,
    },
    Variable {
        name: "time_constant_s",
        table: "robot",
        domain: Domain::NonNegative,
    },
];

/// One varied parameter and its range `[lo, hi]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Varied {
    /// The parameter.
    pub variable: &'static Variable,
    /// The smallest value drawn.
    pub lo: f64,
    /// The largest value drawn.
    pub hi: f64,
}

impl PartialEq for Variable {
    fn eq(&self, other: &Self) -> bool {
        self.name == other.name
    }
}

/// The variable of column or key `name`.
pub fn variable(name: &str) -> Option<&'static Variable> {
    VARIABLES.iter().find(|v| v.name == name)
}

/// The varied parameters of `[batch.vary]` (by name), validated: a known parameter, a finite
/// range `[lo, hi]` with `lo <= hi` within its domain, no believed value of `[calibration]`
/// given for an error it varies (`set`: the keys `[calibration]` sets), and a lens's
/// coefficient varied only when `[camera]` has a lens (`lens`).
pub(super) fn parse(
    table: &BTreeMap<String, [f64; 2]>,
    at: &FieldPath,
    set: &[&str],
    lens: bool,
) -> Result<Vec<Varied>, Invalid> {
    let mut out = Vec::with_capacity(table.len());
    for (name, &[lo, hi]) in table {
        let Some(variable) = variable(name) else {
            let names: Vec<&str> = VARIABLES.iter().map(|v| v.name).collect();
            return Err((
                at.clone(),
                format!(
                    "{name:?} is not a parameter a batch varies; one of: {}",
                    names.join(", ")
                ),
            ));
        };
        let here = at.key(variable.name);
        if !(lo.is_finite() && hi.is_finite()) || lo > hi {
            return Err((
                here,
                format!("expected [lo, hi], finite, lo <= hi, got [{lo}, {hi}]"),
            ));
        }
        let ok = match variable.domain {
            Domain::RelativeError => lo > -1.0,
            Domain::Real => true,
            Domain::NonNegative => lo >= 0.0,
            Domain::Positive => lo > 0.0,
            Domain::Probability => lo >= 0.0 && hi <= 1.0,
            Domain::Periods | Domain::Every => {
                lo >= f64::from(u8::from(variable.domain == Domain::Every))
                    && hi <= super::build::MAX_LATENCY_STEPS as f64
                    && lo.fract() == 0.0
                    && hi.fract() == 0.0
            }
        };
        if !ok {
            let domain = match variable.domain {
                Domain::RelativeError => "above -1",
                Domain::Real => "finite",
                Domain::NonNegative => "zero or positive",
                Domain::Positive => "positive",
                Domain::Probability => "in [0, 1]",
                Domain::Periods => "whole numbers from 0 to 1000",
                Domain::Every => "whole numbers from 1 to 1000",
            };
            return Err((here, format!("the range [{lo}, {hi}] must be {domain}")));
        }
        if variable.table == "camera.distortion" && !lens {
            return Err((
                here,
                format!(
                    "{name} is a coefficient of [camera] distortion, which this scene does not \
                     set: give the lens (e.g. distortion = {{ model = \"brown\" }})"
                ),
            ));
        }
        if let Some(value) = name.strip_suffix("_error").filter(|v| set.contains(v)) {
            return Err((
                here,
                format!("[calibration] sets {value}: vary {name} with {value} unset"),
            ));
        }
        out.push(Varied { variable, lo, hi });
    }
    Ok(out)
}

/// The values of `vary` for the run of seed `run_seed`: uniform in each range, from a stream
/// of its own (the start and the noise of the run are drawn as without `[batch.vary]`).
pub fn draw(vary: &[Varied], run_seed: u64) -> Vec<f64> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(run_seed ^ 0x7661_7279_2062_6174);
    vary.iter()
        .map(|v| match v.variable.domain {
            Domain::Periods | Domain::Every => {
                (v.lo + ((v.hi - v.lo + 1.0) * rng.gen::<f64>()).floor()).min(v.hi)
            }
            _ => v.lo + (v.hi - v.lo) * rng.gen::<f64>(),
        })
        .collect()
}

/// The TOML that sets `values` of `vary`, table by table, for [`super::Scene::with`].
pub fn overlay(vary: &[Varied], values: &[f64]) -> String {
    let mut tables: BTreeMap<&str, String> = BTreeMap::new();
    for (v, x) in vary.iter().zip(values) {
        let text = tables.entry(v.variable.table).or_default();
        // `{:?}` writes a float TOML reads back as the same value (`0.5`, `1e-5`, `3.0`); a
        // number of periods is written whole.
        *text += &match v.variable.domain {
            Domain::Periods | Domain::Every => format!("{} = {}\n", v.variable.name, *x as u64),
            _ => format!("{} = {x:?}\n", v.variable.name),
        };
    }
    tables
        .iter()
        .map(|(t, body)| format!("[{t}]\n{body}"))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A number of periods is drawn among the whole numbers of its range, each about as
    /// often, and written whole; a real parameter anywhere in its range.
    #[test]
    fn periods_are_drawn_whole_and_reals_within_their_range() {
        let vary = [
            Varied {
                variable: variable("latency_steps").unwrap(),
                lo: 1.0,
                hi: 4.0,
            },
            Varied {
                variable: variable("pixel_sigma").unwrap(),
                lo: 0.1,
                hi: 0.2,
            },
        ];
        let mut counts = [0usize; 4];
        for seed in 0..4000 {
            let v = draw(&vary, seed);
            assert_eq!(v[0].fract(), 0.0);
            counts[v[0] as usize - 1] += 1;
            assert!((0.1..=0.2).contains(&v[1]), "{v:?}");
        }
        // 1000 expected each; 4 standard deviations of a binomial(4000, 1/4) is 110.
        assert!(
            counts.iter().all(|&c| (890..=1110).contains(&c)),
            "{counts:?}"
        );
        let text = overlay(&vary, &[3.0, 0.15]);
        assert_eq!(
            text,
            "[noise]\npixel_sigma = 0.15\n[robot]\nlatency_steps = 3\n"
        );
    }
}
