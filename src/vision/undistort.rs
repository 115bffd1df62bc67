//! The first stage of what a law reads: the sensor's pixels, in the real (distorted) image,
//! corrected with the believed lens into the pinhole image of the believed intrinsics,
//! `u_ideal = K D^-1(K^-1 u)`. Without a believed lens there is nothing to correct and no
//! undistorter is made.

use crate::geometry::{Distortion, NewtonBatch, Normalized, Pixel, TRACKED_STEP};
use crate::model::BelievedCamera;
use crate::world::Measurement;

/// Corrects a run's measurements for the believed lens. Each track's inversion starts from its
/// last solution moved by the lens's local inverse there, `x_0 = x_last + J_last^-1 (x_d -
/// x_d,last)`, and takes two Newton steps for all measured features at once
/// ([`Distortion::newton_step`]): from a start within a few pixels the second step is below
/// [`TRACKED_STEP`], the error left near 1e-16; the rare feature that is not done after them (a
/// new track, a jump) finishes with a full inversion.
#[derive(Debug, Clone)]
pub struct Undistorter {
    camera: BelievedCamera,
    lens: Distortion,
    /// Per feature, its track's last inversion: pinhole point, distorted point and `J^-1`
    /// (`None`: not measured at the last step).
    tracks: Vec<Option<Track>>,
    /// This step's measured features, their distorted points, starts (then solutions), `J^-1`
    /// and Newton steps, in feature order.
    batch: Batch,
    corrected: Measurement,
}

/// A track's last inversion.
#[derive(Debug, Clone, Copy)]
struct Track {
    ideal: Normalized,
    distorted: Normalized,
    inverse: [f64; 4],
}

#[derive(Debug, Clone)]
struct Batch {
    feature: Vec<usize>,
    newton: NewtonBatch,
}

impl Undistorter {
    /// The undistorter of `features` features seen through `camera`, `None` when the believed
    /// camera has no lens distortion (the measurements are read as they are).
    pub fn new(camera: &BelievedCamera, features: usize) -> Option<Self> {
        Some(Self {
            camera: *camera,
            lens: *camera.lens()?,
            tracks: vec![None; features],
            batch: Batch {
                feature: Vec::with_capacity(features),
                newton: NewtonBatch::new(features),
            },
            corrected: Measurement {
                px: vec![None; features],
                visible: 0,
            },
        })
    }

    /// The goal image corrected (once a run, cold-started).
    pub fn image(&self, px: &[Option<Pixel>]) -> Vec<Option<Pixel>> {
        px.iter()
            .map(|p| {
                let distorted = self.camera.to_normalized(p.as_ref()?);
                let x = self.lens.undistort(&distorted, &distorted)?;
                Some(self.camera.to_pixel(&x))
            })
            .collect()
    }

    /// The last corrected measurement (a period without a new image reads it again).
    pub fn corrected(&self) -> &Measurement {
        &self.corrected
    }

    /// This step's `measured` corrected; a measurement the believed lens cannot invert is
    /// dropped, as a lost track is (no allocation).
    pub fn correct(&mut self, measured: &Measurement) -> &Measurement {
        let (feature, b) = (&mut self.batch.feature, &mut self.batch.newton);
        feature.clear();
        let (cx, cy) = (self.camera.cx, self.camera.cy);
        let (per_fx, per_fy) = (1.0 / self.camera.fx, 1.0 / self.camera.fy);
        for (f, px) in measured.px.iter().enumerate() {
            let Some(px) = px else {
                self.tracks[f] = None;
                self.corrected.px[f] = None;
                continue;
            };
            let k = feature.len();
            // K^-1 u by the focal lengths' reciprocals (no division a feature).
            let d = Normalized::new((px.x - cx) * per_fx, (px.y - cy) * per_fy);
            let start = match &self.tracks[f] {
                Some(t) => {
                    let (ex, ey) = (d.x - t.distorted.x, d.y - t.distorted.y);
                    let m = &t.inverse;
                    Normalized::new(
                        t.ideal.x + m[0] * ex + m[1] * ey,
                        t.ideal.y + m[2] * ex + m[3] * ey,
                    )
                }
                None => d,
            };
            feature.push(f);
            (b.target_x[k], b.target_y[k], b.x[k], b.y[k]) = (d.x, d.y, start.x, start.y);
        }
        let n = feature.len();
        for _ in 0..2 {
            self.lens.newton_step(b, n);
        }
        self.corrected.visible = 0;
        for (k, &f) in feature.iter().enumerate() {
            let distorted = Normalized::new(b.target_x[k], b.target_y[k]);
            let (ideal, inverse) = if b.step[k] < TRACKED_STEP {
                (Some(Normalized::new(b.x[k], b.y[k])), Some(b.inverse[k]))
            } else {
                // Not done in two steps: the full inversion from where the step went, and the
                // lens's inverse at its solution for the next step's start.
                let from = Normalized::new(b.x[k], b.y[k]);
                let from = if from.is_finite() { from } else { distorted };
                let ideal = self.lens.undistort(&distorted, &from);
                (ideal, ideal.and_then(|x| self.lens.inverse_jacobian(&x)))
            };
            let ideal = ideal.filter(|_| inverse.is_some());
            self.tracks[f] = ideal.zip(inverse).map(|(ideal, inverse)| Track {
                ideal,
                distorted,
                inverse,
            });
            self.corrected.px[f] = ideal.map(|x| self.camera.to_pixel(&x));
            self.corrected.visible += usize::from(ideal.is_some());
        }
        &self.corrected
    }
}
