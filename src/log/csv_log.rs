//! The CSV tables of a run: `steps.csv` (one row a step), `features.csv` and `weights.csv`
//! (long format). Column names are a contract (docs/output.md).
//!
//! The rows are written as bytes: integers with `itoa`, floats with `zmij` (the shortest form
//! that reads back to the same `f64`, as `ryu` gives but twice as fast; `NaN`, `inf`), text
//! quoted by the `csv` crate's rules once per distinct value, and the fields of
//! `features.csv` that do not change during a run (feature, plane, goal pixel) formatted once.
//! `features.csv` is most of the log, a row a feature a step: its rows are assembled in place
//! ([`RowBlock`]) and its pixel columns have six decimals. A micro-pixel is far below any
//! image noise, and the shortest exact form of a pixel coordinate has 17 digits, whose
//! formatting would make the writer slower than the loop it logs (the MCAP keeps the exact
//! values).

use super::row_block::{micro_text, Piece, RowBlock};
use super::run_writer::{RunEnd, RunWriter};
use crate::control::TwistSource;
use crate::geometry::Pixel;
use crate::sim::StepRecord;
use crate::vision::WeightRow;
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::Path;

const STEPS_HEADER: &str = "step,t,x,y,z,qw,qx,qy,qz,vx,vy,vz,wx,wy,wz,err_t,err_r_deg,err_px,\
                            visible,source\n";
/// The columns `steps.csv` adds with `[robot]`: the commanded twist (`vx` to `wz` are then the
/// executed one).
const COMMANDED_COLUMNS: &str = ",vx_cmd,vy_cmd,vz_cmd,wx_cmd,wy_cmd,wz_cmd";
/// The columns `steps.csv` adds with `[vision] estimator = "filtered"`: the filter's pose
/// standard deviations (translation in the run's scale, m; rotation, rad; current camera
/// frame), empty at a step without a filtered pose.
const POSE_SD_COLUMNS: &str = ",sd_tx,sd_ty,sd_tz,sd_rx,sd_ry,sd_rz";
const FEATURES_HEADER: &str = "step,feature,plane,visible,u,v,u_true,v_true,u_goal,v_goal\n";

/// Writers of the three CSV tables.
pub struct CsvLog {
    steps: BufWriter<File>,
    features: RowBlock<File>,
    weights: BufWriter<File>,
    /// Each plane's name as a CSV field.
    plane_fields: Vec<Vec<u8>>,
    /// Per feature: `,FEATURE,PLANE,` (what follows the step).
    feature_prefix: Vec<Piece>,
    /// Per feature: the goal pixel last formatted and its `,U_GOAL,V_GOAL\n`.
    goal_suffix: Vec<(Option<Pixel>, Piece)>,
    /// The planes' names, for the `source` column.
    plane_names: Vec<String>,
    /// The `source` values met so far, as CSV fields.
    sources: Vec<(TwistSource, Vec<u8>)>,
    floats: zmij::Buffer,
    ints: itoa::Buffer,
    /// Whether `steps.csv` has the commanded twist's columns (`[robot]`).
    commanded: bool,
    /// Whether it has the filter's pose standard deviations (`estimator = "filtered"`).
    filtered: bool,
}

/// Creates `dir/name` for writing and writes its header (so that even an empty table has its
/// columns).
fn create_file(dir: &Path, name: &str, header: &str) -> io::Result<File> {
    let path = dir.join(name);
    let mut file = super::create_new(&path)?;
    file.write_all(header.as_bytes())?;
    Ok(file)
}

/// [`create_file`], buffered.
fn create(dir: &Path, name: &str, header: &str) -> io::Result<BufWriter<File>> {
    Ok(BufWriter::with_capacity(
        1 << 16,
        create_file(dir, name, header)?,
    ))
}

/// Writes `,VALUE` for each of `values`.
fn write_floats(out: &mut impl Write, floats: &mut zmij::Buffer, values: &[f64]) -> io::Result<()> {
    for &v in values {
        out.write_all(b",")?;
        out.write_all(floats.format(v).as_bytes())?;
    }
    Ok(())
}

/// `text` as a CSV field after the first, quoted when the `csv` crate would quote it (an empty
/// field stays empty: only a record of one empty field needs `""`).
fn text_field(text: &str) -> io::Result<Vec<u8>> {
    if text.is_empty() {
        return Ok(Vec::new());
    }
    let mut w = csv::WriterBuilder::new()
        .terminator(csv::Terminator::Any(b'\n'))
        .from_writer(Vec::new());
    w.write_record([text])?;
    let mut field = w.into_inner().map_err(|e| e.into_error())?;
    field.pop();
    Ok(field)
}

impl CsvLog {
    /// Creates the three files in `dir` and writes their headers.
    pub fn create(dir: &Path, scene: &crate::scene::Scene) -> io::Result<Self> {
        let filtered = scene.vision().estimator == crate::vision::EstimatorKind::Filtered;
        let plane_fields: Vec<Vec<u8>> = scene
            .planes
            .iter()
            .map(|p| text_field(&p.name))
            .collect::<io::Result<_>>()?;
        let feature_prefix = scene
            .features
            .iter()
            .enumerate()
            .map(|(f, feature)| {
                let mut p = Vec::with_capacity(32);
                p.push(b',');
                p.extend_from_slice(itoa::Buffer::new().format(f).as_bytes());
                p.push(b',');
                p.extend_from_slice(&plane_fields[feature.plane]);
                p.push(b',');
                Piece::new(&p)
            })
            .collect();
        Ok(Self {
            steps: create(
                dir,
                "steps.csv",
                &STEPS_HEADER.replace(
                    '\n',
                    &format!(
                        "{}{}\n",
                        if scene.robot.is_some() {
                            COMMANDED_COLUMNS
                        } else {
                            ""
                        },
                        if filtered { POSE_SD_COLUMNS } else { "" }
                    ),
                ),
            )?,
            features: RowBlock::new(create_file(dir, "features.csv", FEATURES_HEADER)?),
            weights: create(
                dir,
                "weights.csv",
                &format!("step,{}\n", WeightRow::COLUMNS.join(",")),
            )?,
            plane_fields,
            feature_prefix,
            goal_suffix: vec![(None, Piece::new(b",,\n")); scene.features.len()],
            plane_names: scene.planes.iter().map(|p| p.name.clone()).collect(),
            sources: Vec::new(),
            floats: zmij::Buffer::new(),
            ints: itoa::Buffer::new(),
            commanded: scene.robot.is_some(),
            filtered,
        })
    }

    fn write_step(&mut self, rec: &StepRecord) -> io::Result<()> {
        self.step_row(rec)?;
        self.feature_rows(rec)?;
        self.weight_rows(rec)
    }

    fn step_row(&mut self, rec: &StepRecord) -> io::Result<()> {
        let (p, q, tw, e) = (
            rec.world_from_camera.translation.vector,
            rec.world_from_camera.rotation,
            rec.twist.to_array(),
            rec.errors,
        );
        let out = &mut self.steps;
        out.write_all(self.ints.format(rec.step).as_bytes())?;
        let values = [
            rec.t,
            p.x,
            p.y,
            p.z,
            q.w,
            q.i,
            q.j,
            q.k,
            tw[0],
            tw[1],
            tw[2],
            tw[3],
            tw[4],
            tw[5],
            e.translation,
            e.rotation_deg,
            e.image_px,
        ];
        write_floats(out, &mut self.floats, &values)?;
        out.write_all(b",")?;
        out.write_all(self.ints.format(rec.frame.measured.visible).as_bytes())?;
        out.write_all(b",")?;
        let known = self.sources.iter().position(|(s, _)| *s == rec.source);
        let at = match known {
            Some(at) => at,
            None => {
                let text = rec.source.text(&self.plane_names);
                self.sources.push((rec.source, text_field(&text)?));
                self.sources.len() - 1
            }
        };
        out.write_all(&self.sources[at].1)?;
        if self.commanded {
            write_floats(out, &mut self.floats, &rec.commanded.to_array())?;
        }
        if self.filtered {
            match &rec.pose_belief {
                Some(b) => write_floats(out, &mut self.floats, &b.sd)?,
                None => out.write_all(b",,,,,,")?,
            }
        }
        out.write_all(b"\n")
    }

    fn feature_rows(&mut self, rec: &StepRecord) -> io::Result<()> {
        let step = Piece::new(self.ints.format(rec.step).as_bytes());
        let frame = rec.frame;
        let out = &mut self.features;
        for (f, prefix) in self.feature_prefix.iter().enumerate() {
            out.start_row()?;
            out.piece(&step)?;
            out.piece(prefix)?;
            out.byte(if frame.true_px[f].is_some() {
                b'1'
            } else {
                b'0'
            });
            for p in [frame.measured.px[f], frame.true_px[f]] {
                out.byte(b',');
                if let Some(p) = p {
                    out.micro(p.x)?;
                    out.byte(b',');
                    out.micro(p.y)?;
                } else {
                    out.byte(b',');
                }
            }
            let (at, suffix) = &mut self.goal_suffix[f];
            if *at != rec.goal_px[f] {
                *at = rec.goal_px[f];
                let mut text = Vec::new();
                if let Some(g) = at {
                    text.push(b',');
                    text.extend_from_slice(&micro_text(g.x));
                    text.push(b',');
                    text.extend_from_slice(&micro_text(g.y));
                } else {
                    text.extend_from_slice(b",,");
                }
                text.push(b'\n');
                *suffix = Piece::new(&text);
            }
            out.piece(suffix)?;
        }
        Ok(())
    }

    fn weight_rows(&mut self, rec: &StepRecord) -> io::Result<()> {
        let out = &mut self.weights;
        for w in rec.weights {
            out.write_all(self.ints.format(rec.step).as_bytes())?;
            out.write_all(b",")?;
            out.write_all(&self.plane_fields[w.plane])?;
            let values = w.numbers();
            write_floats(out, &mut self.floats, &values)?;
            out.write_all(b",")?;
            out.write_all(self.ints.format(w.points).as_bytes())?;
            out.write_all(if w.selected { b",1\n" } else { b",0\n" })?;
        }
        Ok(())
    }
}

impl RunWriter for CsvLog {
    fn record(&mut self, rec: &StepRecord) -> io::Result<()> {
        self.write_step(rec)
    }

    /// Flushes and closes the three files.
    fn finish(mut self: Box<Self>, _end: &RunEnd) -> io::Result<()> {
        self.steps.flush()?;
        self.features.flush()?;
        self.weights.flush()?;
        Ok(())
    }
}
