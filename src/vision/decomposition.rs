//! Decomposition of a metrically normalised homography `H = R + t' n^T` (`t' = t/d`) into its
//! motion and plane, after Malis and Vargas (INRIA RR-6303, 2007),
//! with the visibility constraint and disambiguation by a second plane.
//!
//! Frames: `H` maps the current view (frame 1) to the goal view (frame 2), so `R = c*Rc`,
//! `t' = c*t_c / d` and `n` is the plane normal in the CURRENT frame.

use crate::geometry::Normalized;
use nalgebra::{Matrix3, Vector3};

/// One solution `(R, t/d, n)` of `H = R + t' n^T`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motion {
    /// The rotation, current -> goal.
    pub r: Matrix3<f64>,
    /// `t / d`: the translation divided by the plane's distance in the current frame.
    pub t_over_d: Vector3<f64>,
    /// Unit plane normal in the current frame (zero for a pure rotation).
    pub n: Vector3<f64>,
}

/// Which rule picked the solution (logged in the `source` column and on `/events`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rule {
    /// `H^T H = I`: pure rotation, a single solution.
    PureRotation,
    /// Visibility left one solution.
    Visibility,
    /// Decided by all planes at once through their shared rotation and translation
    /// (`subspace.rs`): no ambiguity to resolve.
    Subspace,
    /// The pair compatible with a second plane's homography.
    SecondPlane,
    /// Smallest epipolar residual over the points off the plane(s) (no second homography).
    Epipolar,
    /// The hypothesis whose rotation has evolved as the commanded angular velocity predicts
    /// (accumulated over the steps since the ambiguity arose).
    Temporal,
    /// No evidence yet: the normal closest to the optical axis (a plane seen from the front).
    Prior,
    /// The solution whose normal in the goal frame, `R n`, agrees with the plane's known goal
    /// normal (`goal_normal.rs`).
    GoalNormal,
}

impl Rule {
    /// The rule's name in the `source` column.
    pub fn name(self) -> &'static str {
        match self {
            Rule::PureRotation => "pure-rotation",
            Rule::Visibility => "visibility",
            Rule::Subspace => "subspace",
            Rule::SecondPlane => "second-plane",
            Rule::Epipolar => "epipolar",
            Rule::Temporal => "temporal",
            Rule::Prior => "prior",
            Rule::GoalNormal => "goal-normal",
        }
    }
}

/// Up to four solutions.
#[derive(Debug, Clone, Copy, Default)]
pub struct Solutions {
    items: [Option<Motion>; 4],
    len: usize,
}

impl Solutions {
    fn push(&mut self, m: Motion) {
        if self.len < 4 {
            self.items[self.len] = Some(m);
            self.len += 1;
        }
    }

    /// The one solution `m`.
    pub fn one(m: Motion) -> Self {
        let mut s = Self::default();
        s.push(m);
        s
    }

    /// How many solutions.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether there is none.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The solutions.
    pub fn iter(&self) -> impl Iterator<Item = &Motion> {
        self.items[..self.len].iter().flatten()
    }

    /// Keeps the solutions that see every reference point in front of the plane in both views:
    /// `n^T m > 0` in the current view (`d > 0`), and in the goal view `(R n)^T m*` with the sign
    /// of `d* = det(H) d`, i.e. of `det H` (negative when the goal sees the other side of a
    /// two-sided plane); if none passes for all, those with fewest failures.
    pub fn visible(&self, cur: &[Normalized], goal: &[Normalized]) -> Solutions {
        // Failures of `m` and of its twin `(R, -t, -n)` in one pass: the twin's products are
        // the exact negatives (so is `det H`'s sign the same), and `-x <= 0` is `x >= 0`.
        let failures = |m: &Motion| {
            let side = (m.r + m.t_over_d * m.n.transpose()).determinant().signum();
            let rn = m.r * m.n * side;
            let mut count = [0, 0];
            for (v, points) in [(&m.n, cur), (&rn, goal)] {
                for p in points {
                    let d = v.dot(&Vector3::new(p.x, p.y, 1.0));
                    count[0] += (d <= 0.0) as usize;
                    count[1] += (d >= 0.0) as usize;
                }
            }
            count
        };
        let twins = |a: &Motion, b: &Motion| a.r == b.r && a.t_over_d == -b.t_over_d && a.n == -b.n;
        // Counted once a solution (the points are the cost); decompose gives the solutions in
        // twin pairs.
        let items = &self.items[..self.len];
        let mut counts = [0; 4];
        let mut k = 0;
        while let Some(Some(a)) = items.get(k) {
            let [own, twin] = failures(a);
            counts[k] = own;
            match items.get(k + 1) {
                Some(Some(b)) if twins(a, b) => {
                    counts[k + 1] = twin;
                    k += 2;
                }
                _ => k += 1,
            }
        }
        let counts = &counts[..self.iter().count()];
        let best = counts.iter().copied().min().unwrap_or(0);
        let mut out = Solutions::default();
        for (m, &count) in self.iter().zip(counts) {
            if count == best {
                out.push(*m);
            }
        }
        out
    }
}

/// Distance between two motions: `|R1 - R2|_F + (1 - |t1^ . t2^|)` (0 when they agree).
pub fn motion_distance(a: &Motion, b: &Motion) -> f64 {
    let (na, nb) = (a.t_over_d.norm(), b.t_over_d.norm());
    let dir = if na > 1e-12 && nb > 1e-12 {
        1.0 - (a.t_over_d.dot(&b.t_over_d) / (na * nb)).abs()
    } else {
        0.0
    };
    (a.r - b.r).norm() + dir
}

fn minor(s: &Matrix3<f64>, i: usize, j: usize) -> f64 {
    let (r0, r1) = match i {
        0 => (1, 2),
        1 => (0, 2),
        _ => (0, 1),
    };
    let (c0, c1) = match j {
        0 => (1, 2),
        1 => (0, 2),
        _ => (0, 1),
    };
    s[(r0, c0)] * s[(r1, c1)] - s[(r0, c1)] * s[(r1, c0)]
}

fn sign(x: f64) -> f64 {
    if x >= 0.0 {
        1.0
    } else {
        -1.0
    }
}

/// All solutions of `H = R + t' n^T` for a metrically normalised `H` (middle singular value 1):
/// one for a pure rotation, otherwise four, in two pairs `(R, t', n)`, `(R, -t', -n)`.
pub fn decompose(h: &Matrix3<f64>) -> Solutions {
    let mut out = Solutions::default();
    let s = h.transpose() * h - Matrix3::identity();
    if s.amax() < 1e-12 {
        // Pure rotation: project onto SO(3) to remove rounding.
        let svd = h.svd(true, true);
        let (u, vt) = (svd.u.unwrap(), svd.v_t.unwrap());
        let mut r = u * vt;
        if r.determinant() < 0.0 {
            r = -r;
        }
        out.push(Motion {
            r,
            t_over_d: Vector3::zeros(),
            n: Vector3::zeros(),
        });
        return out;
    }
    // M_ij = -minor_ij(S), clamped at 0 (they are >= 0 in exact arithmetic).
    let m = |i: usize, j: usize| -minor(&s, i, j);
    let sq = |i: usize| m(i, i).max(0.0).sqrt();
    let eps = |i: usize, j: usize| sign(m(i, j));
    let k = (0..3)
        .max_by(|&a, &b| s[(a, a)].abs().total_cmp(&s[(b, b)].abs()))
        .unwrap();
    let (na, nb) = match k {
        0 => (
            Vector3::new(s[(0, 0)], s[(0, 1)] + sq(2), s[(0, 2)] + eps(1, 2) * sq(1)),
            Vector3::new(s[(0, 0)], s[(0, 1)] - sq(2), s[(0, 2)] - eps(1, 2) * sq(1)),
        ),
        1 => (
            Vector3::new(s[(0, 1)] + sq(2), s[(1, 1)], s[(1, 2)] - eps(0, 2) * sq(0)),
            Vector3::new(s[(0, 1)] - sq(2), s[(1, 1)], s[(1, 2)] + eps(0, 2) * sq(0)),
        ),
        _ => (
            Vector3::new(s[(0, 2)] + eps(0, 1) * sq(1), s[(1, 2)] + sq(0), s[(2, 2)]),
            Vector3::new(s[(0, 2)] - eps(0, 1) * sq(1), s[(1, 2)] - sq(0), s[(2, 2)]),
        ),
    };
    let (na, nb) = (na.normalize(), nb.normalize());
    let tr = s.trace();
    // nu = 2 det(H) = 2 (1 + n^T t*): the square root gives its magnitude; its sign is that of
    // det H, negative when the two views see opposite sides of the plane (a two-sided plane
    // or a virtual one). Malis-Vargas state the positive case; rho = |t* + 2n| and
    // |t_e| = |t*| hold with the signed nu.
    let nu =
        2.0 * h.determinant().signum() * (1.0 + tr - m(0, 0) - m(1, 1) - m(2, 2)).max(0.0).sqrt();
    let rho = (2.0 + tr + nu).max(0.0).sqrt();
    let te = (2.0 + tr - nu).max(0.0).sqrt();
    let e = sign(s[(k, k)]);
    let ta = (na * (-te) + nb * (e * rho)) * (te / 2.0);
    let tb = (nb * (-te) + na * (e * rho)) * (te / 2.0);
    for (t_star, n) in [(ta, na), (tb, nb)] {
        let mut r = h * (Matrix3::identity() - (t_star * n.transpose()) * (2.0 / nu));
        if r.determinant() < 0.0 {
            r = -r;
        }
        let t = r * t_star;
        // A singular H (nu = 0) or degenerate minors leave no solution.
        if !r
            .iter()
            .chain(t.iter())
            .chain(n.iter())
            .all(|v| v.is_finite())
        {
            continue;
        }
        out.push(Motion { r, t_over_d: t, n });
        out.push(Motion {
            r,
            t_over_d: -t,
            n: -n,
        });
    }
    out
}

/// Matched normalised points: (current view, goal view).
pub type Correspondences<'a> = (&'a [Normalized], &'a [Normalized]);

/// Picks one solution among `candidates` (already filtered by visibility) when the geometry
/// of one step can: the one alone; else the one compatible with `reference` (a motion two
/// planes agree on); else the one whose epipolar geometry clearly fits all the
/// correspondences `epipolar` best. `None` when two candidates remain undecided.
pub fn choose(
    candidates: &Solutions,
    reference: Option<&Motion>,
    epipolar: Option<Correspondences>,
) -> Option<(Motion, Rule)> {
    let first = *candidates.iter().next()?;
    if candidates.len() == 1 {
        let rule = if first.n == Vector3::zeros() {
            Rule::PureRotation
        } else {
            Rule::Visibility
        };
        return Some((first, rule));
    }
    if let Some(reference) = reference {
        let best = candidates.iter().min_by(|a, b| {
            motion_distance(a, reference).total_cmp(&motion_distance(b, reference))
        })?;
        return Some((*best, Rule::SecondPlane));
    }
    let (cur, goal) = epipolar?;
    // Points off the plane satisfy p*^T [t]x R p = 0 only for the true motion.
    let (mut best, mut second) = ((f64::INFINITY, first), f64::INFINITY);
    for m in candidates.iter() {
        let e = epipolar_residual(m, cur, goal);
        if e < best.0 {
            second = best.0;
            best = (e, *m);
        } else {
            second = second.min(e);
        }
    }
    (second > 10.0 * best.0 + 1e-12).then_some((best.1, Rule::Epipolar))
}

/// The motion two planes agree on: among the visible solutions of each, the compatible pair
/// (smallest [`motion_distance`]), returned with that distance and the margin to the next-best
/// pair (a small margin means the two planes cannot tell the solutions apart).
pub fn compatible_pair(a: &Solutions, b: &Solutions) -> Option<(Motion, f64, f64)> {
    let mut best: Option<(Motion, f64)> = None;
    let mut second = f64::INFINITY;
    for x in a.iter() {
        for y in b.iter() {
            let d = motion_distance(x, y);
            match best {
                Some((_, bd)) if d >= bd => second = second.min(d),
                _ => {
                    if let Some((_, bd)) = best {
                        second = second.min(bd);
                    }
                    best = Some((*x, d));
                }
            }
        }
    }
    best.map(|(m, d)| (m, d, second - d))
}

/// Mean squared epipolar residual `(p*^T [t^]x R p)^2` of the correspondences under a motion
/// (`t^` the unit translation direction; 0 for a pure rotation).
pub fn epipolar_residual(m: &Motion, cur: &[Normalized], goal: &[Normalized]) -> f64 {
    let n = m.t_over_d.norm();
    if n < 1e-12 || cur.is_empty() {
        return 0.0;
    }
    let e = crate::geometry::skew(&(m.t_over_d / n)) * m.r;
    cur.iter()
        .zip(goal)
        .map(|(p, q)| {
            Vector3::new(q.x, q.y, 1.0)
                .dot(&(e * Vector3::new(p.x, p.y, 1.0)))
                .powi(2)
        })
        .sum::<f64>()
        / cur.len() as f64
}
