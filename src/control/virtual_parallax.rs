//! Virtual parallax (Malis and Chaumette 2000): 2 1/2 D servoing on the homography of a virtual
//! plane through three feature points, estimated with the parallax of the others; the epipole
//! gives the direction of `t` and picks the decomposition's solution. When the virtual plane
//! degenerates (a triplet point lost, the triangle flat, or the camera centre nearing the
//! plane: scale-free determinant below `[control] switch_det`), another triplet is chosen: the
//! largest image triangle among the measured features whose plane is sound. That switch is the
//! jump of the paper's Fig. 3.

use super::two_half_d::two_half_d_twist;
use super::Setup;
use super::TwistSource;
use super::{ControlError, Controller, Diagnostics, Lost, Observation};
use crate::geometry::{Normalized, Twist};
use crate::vision::parallax::{virtual_plane, ParallaxError, VirtualPlane};
use crate::vision::{decompose, homography};
use nalgebra::Vector3;

/// Triangles tried, largest first, when a new triplet is needed.
const TRIPLETS_TRIED: usize = 50;

#[derive(Debug, Clone)]
/// 2 1/2 D on the virtual plane of three features (Malis and Chaumette 2000): its homography and
/// epipole from the points off that plane.
pub struct VirtualParallax {
    triplet: Option<[usize; 3]>,
    gain_v: f64,
    gain_w: f64,
    desired_depth: f64,
    switch_det: f64,
    seen: Correspondences,
    /// The largest image triangles of the last triplet search (area, triplet), largest
    /// first: the candidates of a new triplet.
    largest: Vec<(f64, [usize; 3])>,
    /// Whether a virtual plane has been estimated in this run: the scene has shown parallax,
    /// so a later step without any above the noise is a loss, not a scene the law cannot run
    /// on.
    parallax_seen: bool,
}

/// This step's correspondences (normalised coordinates) and the buffers of a virtual plane's
/// other points, kept from step to step so that a step allocates nothing.
#[derive(Debug, Clone)]
struct Correspondences {
    cur: Vec<Normalized>,
    goal: Vec<Normalized>,
    ids: Vec<usize>,
    other_cur: Vec<Normalized>,
    other_goal: Vec<Normalized>,
}

impl Correspondences {
    /// Where feature `f` is among this step's correspondences.
    fn index(&self, f: usize) -> Option<usize> {
        self.ids.iter().position(|&i| i == f)
    }

    /// The virtual plane of `tri` from this step's correspondences.
    fn plane_of(&mut self, tri: [usize; 3]) -> Result<VirtualPlane, ParallaxError> {
        let (Some(a), Some(b), Some(c)) =
            (self.index(tri[0]), self.index(tri[1]), self.index(tri[2]))
        else {
            return Err(ParallaxError::Collinear);
        };
        let tc = [self.cur[a], self.cur[b], self.cur[c]];
        let tg = [self.goal[a], self.goal[b], self.goal[c]];
        // The parallax of every other point (those of the triplet would give zero rows).
        self.other_cur.clear();
        self.other_goal.clear();
        for (k, f) in self.ids.iter().enumerate() {
            if !tri.contains(f) {
                self.other_cur.push(self.cur[k]);
                self.other_goal.push(self.goal[k]);
            }
        }
        virtual_plane(&tc, &tg, &self.other_cur, &self.other_goal)
    }
}

impl VirtualParallax {
    /// The law on `setup`'s scene.
    pub fn new(setup: &Setup) -> Self {
        let c = &setup.control;
        let n: usize = setup.planes.iter().map(|p| p.features.len()).sum();
        Self {
            triplet: c.triplet,
            gain_v: c.gain_v,
            gain_w: c.gain,
            desired_depth: c.desired_depth,
            switch_det: c.switch_det,
            seen: Correspondences {
                cur: Vec::with_capacity(n),
                goal: Vec::with_capacity(n),
                ids: Vec::with_capacity(n),
                other_cur: Vec::with_capacity(n),
                other_goal: Vec::with_capacity(n),
            },
            largest: Vec::with_capacity(TRIPLETS_TRIED + 1),
            parallax_seen: false,
        }
    }

    fn sound(&self, vp: &VirtualPlane) -> bool {
        homography::scale_free_det(&vp.h).abs() >= self.switch_det
    }

    /// The largest image triangles first ([`TRIPLETS_TRIED`] of them, ties in the order of
    /// their points); the first whose virtual plane is sound.
    fn best_triplet(
        &mut self,
        camera: &crate::geometry::Intrinsics,
    ) -> Result<([usize; 3], VirtualPlane), ParallaxError> {
        let seen = &self.seen;
        let n = seen.ids.len();
        let px = |k: usize| camera.to_pixel(&seen.cur[k]);
        self.largest.clear();
        for a in 0..n {
            for b in a + 1..n {
                for c in b + 1..n {
                    let area = 0.5 * (px(b) - px(a)).perp(&(px(c) - px(a))).abs();
                    keep_largest(
                        &mut self.largest,
                        area,
                        [seen.ids[a], seen.ids[b], seen.ids[c]],
                    );
                }
            }
        }
        let mut last = ParallaxError::TooFewPoints(n.saturating_sub(3));
        for k in 0..self.largest.len() {
            let tri = self.largest[k].1;
            match self.seen.plane_of(tri) {
                Ok(vp) if self.sound(&vp) => return Ok((tri, vp)),
                Ok(_) => {}
                Err(e) => last = e,
            }
        }
        Err(last)
    }
}

/// Inserts `(area, tri)` into `largest` (largest first, at most [`TRIPLETS_TRIED`] entries)
/// after every entry at least as large: the list stays the start of a stable sort of every
/// triangle offered so far by decreasing area, without holding them all.
fn keep_largest(largest: &mut Vec<(f64, [usize; 3])>, area: f64, tri: [usize; 3]) {
    let at = largest.partition_point(|(larger, _)| larger.total_cmp(&area).is_ge());
    if at < TRIPLETS_TRIED {
        largest.insert(at, (area, tri));
        largest.truncate(TRIPLETS_TRIED);
    }
}

impl Controller for VirtualParallax {
    fn compute(
        &mut self,
        obs: &Observation,
        diag: &mut Diagnostics,
    ) -> Result<Twist, ControlError> {
        let seen = &mut self.seen;
        seen.cur.clear();
        seen.goal.clear();
        seen.ids.clear();
        for f in 0..obs.measured.px.len() {
            if let (Some(m), Some(g)) = (obs.measured.px[f], obs.goal_px[f]) {
                seen.cur.push(obs.camera.to_normalized(&m));
                seen.goal.push(obs.camera.to_normalized(&g));
                seen.ids.push(f);
            }
        }
        let current = self.triplet.map(|t| (t, self.seen.plane_of(t)));
        let (tri, vp) = match current {
            Some((t, Ok(vp))) if self.sound(&vp) => (t, vp),
            _ => {
                let seen = self.parallax_seen;
                let (t, vp) = self.best_triplet(obs.camera).map_err(|e| match e {
                    ParallaxError::NoParallax if !seen => ControlError::Unsupported(e),
                    ParallaxError::NoParallax => Lost::ParallaxFaded { step: obs.step }.into(),
                    e => Lost::Parallax(e).into(),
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
        self.parallax_seen = true;
        diag.source = TwistSource::Triplet(tri);
        // Decomposition, and the solution whose translation the epipole shows
        // (e ~ -R^T t in the current image).
        let seen = &self.seen;
        let at = tri.map(|f| seen.index(f).expect("triplet measured"));
        let k = at[0];
        let tri_cur = at.map(|i| seen.cur[i]);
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
            .ok_or_else(|| ControlError::from(Lost::NoVisibleDecomposition))?;
        diag.motion = Some(motion);
        let det = vp.h.determinant();
        if det.abs() < 1e-6 {
            return Err(Lost::AtVirtualPlane.into());
        }
        // 2 1/2 D on the first triplet point, which lies on the virtual plane.
        let (x, x_goal) = (seen.cur[k], seen.goal[k]);
        let p = Vector3::new(x.x, x.y, 1.0);
        let ratio = (vp.h.matrix() * p).z;
        let np = motion.n.dot(&p);
        if ratio <= 1e-9 || np <= 1e-9 {
            return Err(Lost::ReferenceBehindCamera.into());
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The list is the first [`TRIPLETS_TRIED`] of a stable sort by decreasing area, with
    /// many ties (areas from a few values) and fewer triangles than the list holds.
    #[test]
    fn the_largest_triangles_in_a_stable_sort_order() {
        let mut state = 0x853C_49E6_748F_EA9B_u64;
        for count in [0usize, 1, 7, 49, 50, 51, 300, 3000] {
            let offered: Vec<(f64, [usize; 3])> = (0..count)
                .map(|k| {
                    state ^= state << 13;
                    state ^= state >> 7;
                    state ^= state << 17;
                    ((state % 20) as f64 * 0.5, [k, k + 1, k + 2])
                })
                .collect();
            let mut largest = Vec::with_capacity(TRIPLETS_TRIED + 1);
            for &(area, tri) in &offered {
                keep_largest(&mut largest, area, tri);
            }
            let mut sorted = offered.clone();
            sorted.sort_by(|x, y| y.0.total_cmp(&x.0));
            sorted.truncate(TRIPLETS_TRIED);
            assert_eq!(largest, sorted, "{count} triangles");
        }
    }
}
