//! The CSV tables of a run: `steps.csv` (one row a step), `features.csv` and `weights.csv`
//! (long format). Column names are a contract (README, "Output reference").

use crate::sim::StepRecord;
use serde::Serialize;
use std::fs::File;
use std::io::{self, BufWriter};
use std::path::Path;

#[derive(Serialize)]
struct StepRow<'a> {
    step: u32,
    t: f64,
    x: f64,
    y: f64,
    z: f64,
    qw: f64,
    qx: f64,
    qy: f64,
    qz: f64,
    vx: f64,
    vy: f64,
    vz: f64,
    wx: f64,
    wy: f64,
    wz: f64,
    err_t: f64,
    err_r_deg: f64,
    err_px: f64,
    visible: usize,
    source: &'a str,
}

#[derive(Serialize)]
struct WeightCsvRow<'a> {
    step: u32,
    plane: &'a str,
    lambda: f64,
    w_reproj: f64,
    w_det: f64,
    w_area: f64,
    reproj_err: f64,
    det: f64,
    area_rate: f64,
    points: usize,
    selected: u8,
}

/// Writers of the three CSV tables.
pub struct CsvLog {
    steps: csv::Writer<BufWriter<File>>,
    features: csv::Writer<BufWriter<File>>,
    weights: csv::Writer<BufWriter<File>>,
    /// Plane name of each feature, and plane names.
    feature_plane: Vec<usize>,
    plane_names: Vec<String>,
}

fn writer(dir: &Path, name: &str, header: &[&str]) -> io::Result<csv::Writer<BufWriter<File>>> {
    let path = dir.join(name);
    let file = File::create(&path)
        .map_err(|e| io::Error::new(e.kind(), format!("cannot create {}: {e}", path.display())))?;
    let mut w = csv::WriterBuilder::new()
        .has_headers(false)
        .from_writer(BufWriter::with_capacity(1 << 16, file));
    w.write_record(header)?;
    Ok(w)
}

impl CsvLog {
    /// Creates the three files in `dir` and writes their headers (so that even an empty table
    /// has its columns).
    pub fn create(dir: &Path, scene: &crate::scene::Scene) -> io::Result<Self> {
        Ok(Self {
            steps: writer(
                dir,
                "steps.csv",
                &[
                    "step",
                    "t",
                    "x",
                    "y",
                    "z",
                    "qw",
                    "qx",
                    "qy",
                    "qz",
                    "vx",
                    "vy",
                    "vz",
                    "wx",
                    "wy",
                    "wz",
                    "err_t",
                    "err_r_deg",
                    "err_px",
                    "visible",
                    "source",
                ],
            )?,
            features: writer(
                dir,
                "features.csv",
                &[
                    "step", "feature", "plane", "visible", "u", "v", "u_true", "v_true", "u_goal",
                    "v_goal",
                ],
            )?,
            weights: writer(
                dir,
                "weights.csv",
                &[
                    "step",
                    "plane",
                    "lambda",
                    "w_reproj",
                    "w_det",
                    "w_area",
                    "reproj_err",
                    "det",
                    "area_rate",
                    "points",
                    "selected",
                ],
            )?,
            feature_plane: scene.features.iter().map(|f| f.plane).collect(),
            plane_names: scene.planes.iter().map(|p| p.name.clone()).collect(),
        })
    }

    pub fn record(&mut self, rec: &StepRecord) -> io::Result<()> {
        let p = rec.pose.translation.vector;
        let q = rec.pose.rotation;
        let tw = rec.twist;
        self.steps.serialize(StepRow {
            step: rec.step,
            t: rec.t,
            x: p.x,
            y: p.y,
            z: p.z,
            qw: q.w,
            qx: q.i,
            qy: q.j,
            qz: q.k,
            vx: tw[0],
            vy: tw[1],
            vz: tw[2],
            wx: tw[3],
            wy: tw[4],
            wz: tw[5],
            err_t: rec.errors.translation,
            err_r_deg: rec.errors.rotation_deg,
            err_px: rec.errors.image_px,
            visible: rec.frame.visible,
            source: rec.source,
        })?;
        // The feature table is most of the log (one row a feature a step): its fields are
        // written directly, the same bytes as serialising a row (ryu for floats, empty for
        // none), without serde's per-field dispatch.
        let (mut ints, mut floats) = (itoa::Buffer::new(), ryu::Buffer::new());
        let w = &mut self.features;
        for (f, &plane) in self.feature_plane.iter().enumerate() {
            let (m, t, g) = (
                rec.frame.measured_px[f],
                rec.frame.true_px[f],
                rec.goal_px[f],
            );
            w.write_field(ints.format(rec.step))?;
            w.write_field(ints.format(f))?;
            w.write_field(&self.plane_names[plane])?;
            w.write_field(if t.is_some() { "1" } else { "0" })?;
            for p in [m, t, g] {
                match p {
                    Some(p) => {
                        w.write_field(floats.format(p.x))?;
                        w.write_field(floats.format(p.y))?;
                    }
                    None => {
                        w.write_field([])?;
                        w.write_field([])?;
                    }
                }
            }
            w.write_record(None::<&[u8]>)?;
        }
        for w in rec.weights {
            self.weights.serialize(WeightCsvRow {
                step: rec.step,
                plane: &self.plane_names[w.plane],
                lambda: w.lambda,
                w_reproj: w.w_reproj,
                w_det: w.w_det,
                w_area: w.w_area,
                reproj_err: w.reproj_err,
                det: w.det,
                area_rate: w.area_rate,
                points: w.points,
                selected: w.selected as u8,
            })?;
        }
        Ok(())
    }

    /// Flushes and closes the three files.
    pub fn finish(mut self) -> io::Result<()> {
        self.steps.flush()?;
        self.features.flush()?;
        self.weights.flush()?;
        Ok(())
    }
}
