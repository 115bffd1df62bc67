//! Virtual parallax (Malis and Chaumette 2000): 2 1/2 D servoing on the homography of a virtual
//! plane through three feature points, estimated with the parallax of the others; the epipole
//! gives the direction of `t` and picks the decomposition's solution. When the virtual plane
//! degenerates (a triplet point lost, the triangle flat, or the camera centre nearing the
//! plane: scale-free determinant below `[control] switch_det`), another triplet is chosen: the
//! largest image triangle among the measured features whose plane is sound. That switch is the
//! jump of the paper's Fig. 3.

use super::two_half_d::two_half_d_twist;
use super::{ControlError, Controller, Diagnostics, Observation};
use crate::geometry::Twist;
use crate::vision::parallax::{virtual_plane, ParallaxError, VirtualPlane};
use crate::vision::{decompose, homography};
use nalgebra::{Point2, Vector3};

#[derive(Debug, Clone)]
pub struct VirtualParallax {
    triplet: Option<[usize; 3]>,
    gain_v: f64,
    gain_w: f64,
    desired_depth: f64,
    switch_det: f64,
    cur: Vec<Point2<f64>>,
    goal: Vec<Point2<f64>>,
    ids: Vec<usize>,
}

impl VirtualParallax {
    pub fn new(scene: &crate::scene::Scene) -> Self {
        let c = &scene.control;
        let n = scene.features.len();
        Self {
            triplet: c.triplet,
            gain_v: c.gain_v,
            gain_w: c.gain,
            desired_depth: c.desired_depth,
            switch_det: c.switch_det,
            cur: Vec::with_capacity(n),
            goal: Vec::with_capacity(n),
            ids: Vec::with_capacity(n),
        }
    }

    /// The virtual plane of `tri` from this step's correspondences (`ids`, `cur`, `goal`).
    fn plane_of(&self, tri: [usize; 3]) -> Result<VirtualPlane, ParallaxError> {
        let at = |f: usize| self.ids.iter().position(|&i| i == f);
        let (Some(a), Some(b), Some(c)) = (at(tri[0]), at(tri[1]), at(tri[2])) else {
            return Err(ParallaxError::Collinear);
        };
        let tc = [self.cur[a], self.cur[b], self.cur[c]];
        let tg = [self.goal[a], self.goal[b], self.goal[c]];
        // The parallax of every other point (those of the triplet would give zero rows).
        let (mut oc, mut og) = (
            Vec::with_capacity(self.ids.len()),
            Vec::with_capacity(self.ids.len()),
        );
        for (k, f) in self.ids.iter().enumerate() {
            if !tri.contains(f) {
                oc.push(self.cur[k]);
                og.push(self.goal[k]);
            }
        }
        virtual_plane(&tc, &tg, &oc, &og)
    }

    fn sound(&self, vp: &VirtualPlane) -> bool {
        homography::scale_free_det(&vp.h).abs() >= self.switch_det
    }

    /// The largest image triangles first; the first whose virtual plane is sound.
    fn best_triplet(
        &self,
        camera: &crate::geometry::Intrinsics,
    ) -> Result<([usize; 3], VirtualPlane), ParallaxError> {
        let n = self.ids.len();
        let px = |k: usize| camera.to_pixel(&self.cur[k]);
        let mut tris: Vec<(f64, [usize; 3])> = Vec::new();
        for a in 0..n {
            for b in a + 1..n {
                for c in b + 1..n {
                    let area = 0.5 * (px(b) - px(a)).perp(&(px(c) - px(a))).abs();
                    tris.push((area, [self.ids[a], self.ids[b], self.ids[c]]));
                }
            }
        }
        tris.sort_by(|x, y| y.0.total_cmp(&x.0));
        let mut last = ParallaxError::TooFewPoints(n.saturating_sub(3));
        for (_, tri) in tris.into_iter().take(50) {
            match self.plane_of(tri) {
                Ok(vp) if self.sound(&vp) => return Ok((tri, vp)),
                Ok(_) => {}
                Err(e) => last = e,
            }
        }
        Err(last)
    }
}

impl Controller for VirtualParallax {
    fn compute(
        &mut self,
        obs: &Observation,
        diag: &mut Diagnostics,
    ) -> Result<Twist, ControlError> {
        self.cur.clear();
        self.goal.clear();
        self.ids.clear();
        for f in 0..obs.frame.measured_px.len() {
            if let (Some(m), Some(g)) = (obs.frame.measured_px[f], obs.goal_px[f]) {
                self.cur.push(obs.camera.to_normalized(&m));
                self.goal.push(obs.camera.to_normalized(&g));
                self.ids.push(f);
            }
        }
        let current = self.triplet.map(|t| (t, self.plane_of(t)));
        let (tri, vp) = match current {
            Some((t, Ok(vp))) if self.sound(&vp) => (t, vp),
            _ => {
                let (t, vp) = self.best_triplet(obs.camera).map_err(|e| match e {
                    ParallaxError::NoParallax => ControlError::Unsupported(e.to_string()),
                    e => ControlError::Lost(e.to_string()),
                })?;
                if let Some(old) = self.triplet.filter(|&o| o != t) {
                    diag.events.push(format!(
                        "step {}: switch triplet from {old:?} to {t:?}",
                        obs.step
                    ));
                }
                self.triplet = Some(t);
                (t, vp)
            }
        };
        diag.source
            .push_str(&format!("triplet:{}-{}-{}", tri[0], tri[1], tri[2]));
        // Decomposition, and the solution whose translation the epipole shows
        // (e ~ -R^T t in the current image).
        let k = self
            .ids
            .iter()
            .position(|&i| i == tri[0])
            .expect("triplet measured");
        let tri_cur: Vec<Point2<f64>> = tri
            .iter()
            .map(|f| self.cur[self.ids.iter().position(|i| i == f).unwrap()])
            .collect();
        let candidates = decompose(&vp.h);
        let along = |m: &crate::vision::Motion| {
            let t = m.r.transpose() * m.t_over_d;
            if t.norm() < 1e-12 {
                1.0
            } else {
                (t.normalize().dot(&vp.epipole)).abs()
            }
        };
        // The current view must see the plane's front (n^T p > 0, for the depth); the goal view
        // sees its back when the camera is to cross the virtual plane.
        let front = |m: &&crate::vision::Motion| {
            tri_cur
                .iter()
                .all(|q| m.n.dot(&Vector3::new(q.x, q.y, 1.0)) > 0.0)
        };
        let motion = *candidates
            .iter()
            .filter(front)
            .max_by(|a, b| along(a).total_cmp(&along(b)))
            .ok_or_else(|| ControlError::Lost("no visible decomposition".into()))?;
        diag.motion = Some(motion);
        let det = vp.h.determinant();
        if det.abs() < 1e-6 {
            return Err(ControlError::Lost(
                "the camera is at the virtual plane".into(),
            ));
        }
        // 2 1/2 D on the first triplet point, which lies on the virtual plane.
        let (x, x_goal) = (self.cur[k], self.goal[k]);
        let p = Vector3::new(x.x, x.y, 1.0);
        let ratio = (vp.h * p).z;
        let np = motion.n.dot(&p);
        if ratio <= 1e-9 || np <= 1e-9 {
            return Err(ControlError::Lost(
                "the reference point is behind a camera".into(),
            ));
        }
        let z = self.desired_depth / det.abs() / np;
        Ok(two_half_d_twist(
            &x,
            &x_goal,
            ratio,
            z,
            &motion.r,
            self.gain_v,
            self.gain_w,
        ))
    }
}
