//! The paper's law (section 4, eqs. 4-9) on the fused homography `H_res`.
//!
//! - translation as in the 3D law: `v = -lambda_v R^T t`, `t = (t/d) d_hat`, so the camera
//!   centre heads straight for the goal (the paper's `-lambda_v (t/d) d` lacks `R^T`;
//!   docs/conventions.md). The paper's `d_hat = d*_hat / det(H_res)` (eq. 7) sets the scale at the first
//!   step only; then `|t|` comes from the planes' own motions in that fixed scale (module
//!   `scale`): the fused virtual plane's distance changes with the weights and collapses when a
//!   plane seen from its other side is fused;
//! - rotation about z from the rotation matrix: `w_z = -lambda_z (theta u)_z`;
//! - rotation about x and y from one image point `x` so that it moves on the straight image
//!   line to `x*`: with `x_dot = L_v v + L_wxy w_xy + L_wz w_z` (eq. 4),
//!   `w_xy = L_wxy^-1 (-lambda_xy (x - x*) - L_v v - L_wz w_z)` (eq. 5 with the sign that makes
//!   `x_dot = -lambda_xy (x - x*)`; the paper's eq. 9 drops it). `det L_wxy = 1 + x^2 + y^2`.
//!   The point's depth: the paper's eq. (8), `Z = d_hat / (n^T p)`, holds for a point ON the
//!   plane of `H_res`, and the fused plane is virtual: the reference point is off it, and that
//!   error bends its image path (7.7 px on paper-fig4). So the depth comes from the point's own
//!   plane `i`: all planes share `t`, so `d_i = d_hat |t/d| / |t/d_i|` and
//!   `Z = d_i / (n_i^T p)`, `(t/d_i, n_i)` the solution of `H_i` that agrees with the chosen
//!   motion. Both `Z` and `v` carry the scale error `k = d*_hat / d*` of the user's `d*`, so
//!   the compensation `L_v v` is off by `1/k`: the image path is straight when `d*` is exact
//!   and bends in proportion to `|1 - 1/k|` otherwise (the paper calls `d*` a gain ratio).
//!   `v / Z` stays bounded as `t -> 0` (`-lambda_v R^T (t/|t|) |t/d_i| n_i^T p d*_hat/d*`).
//!   Without a homography of the point's plane, eq. (8) is the fallback.
//!
//! Reference point: `[control] reference_feature` when given; otherwise, at the first step, the
//! feature measured now and in the goal image whose goal pixel is nearest the principal point.
//! It is kept while it is measured, so it does not move when the fused planes change; if it is
//! lost, the measured feature nearest to its last pixel takes over.

use super::estimator::{HomographyEstimator, ReferencePoint, Step};
use super::Setup;
use super::{ControlError, Controller, Diagnostics, Lost, Observation, PlaneReconstruction, Stage};
use crate::geometry::{theta_u, Normalized, Twist};
use crate::vision::EstimatorKind;
use nalgebra::{Matrix2, Vector2, Vector3};

/// Gains of the proposed law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProposedGains {
    /// Translation gain (1/s).
    pub v: f64,
    /// Gain of the reference point's image error, the rotation about x and y (1/s).
    pub xy: f64,
    /// Gain of the rotation about z (1/s).
    pub z: f64,
}

/// The proposed law (or, in single-plane mode, the same law on one plane at a time).
#[derive(Debug)]
pub struct Proposed {
    estimator: HomographyEstimator,
    law: ProposedLaw,
}

/// The control half of the proposed law and its state across steps.
#[derive(Debug, Clone)]
struct ProposedLaw {
    reference: ReferencePoint,
    gains: ProposedGains,
    /// `[control] translation_gate`: [`gate`] in fused mode.
    gated: bool,
    /// The translation this step should measure, from the last one and the twist commanded
    /// then: [`gate`].
    predicted: Option<Vector3<f64>>,
    /// Time between two images, seconds (the prediction's horizon).
    dt: f64,
    /// [`gate`]'s least radius: [`GATE_FLOOR`] x `desired_depth`.
    gate_floor: f64,
}

/// [`gate`]'s radius as a share of the predicted translation's length.
pub const GATE_SHARE: f64 = 0.25;

/// [`gate`]'s least radius per metre of `desired_depth`.
pub const GATE_FLOOR: f64 = 1e-3;

/// `[control] translation_gate` (not in the paper): the fused law's translation `t` (goal frame,
/// `C*TC`) held to its prediction. The camera moved by the commanded twist, so this step's `t`
/// should be `t_pred = t_prev + R_prev v_prev dt`, up to the rotation during the step and the
/// estimate's noise; a measurement farther than `max(GATE_SHARE |t_pred|, floor)` from it is
/// brought back to that distance along the same direction. Far from the goal the estimate's
/// noise is a small share of `|t|` and nothing changes. Near the goal every plane's `m_i` is
/// noise-dominated, the length of `t` comes out biased upwards and jumps (one plane's scale
/// sample went from 4 to 70 mm for one step 3.7 mm from the goal on `wall-crossing`), and the
/// law commands many times the oracle's speed; the gate bounds those jumps.
pub fn gate(measured: Vector3<f64>, predicted: Option<Vector3<f64>>, floor: f64) -> Vector3<f64> {
    let Some(p) = predicted else {
        return measured;
    };
    let radius = (GATE_SHARE * p.norm()).max(floor);
    let d = measured - p;
    let len = d.norm();
    if len <= radius || !len.is_finite() {
        measured
    } else {
        p + d * (radius / len)
    }
}

impl Proposed {
    /// The proposed law on `setup`'s scene with the estimator `kind` (fused or joint, or on
    /// one plane at a time).
    pub fn new(setup: &Setup, gains: ProposedGains, kind: EstimatorKind) -> Self {
        Self {
            estimator: HomographyEstimator::new(setup, setup.vision, kind),
            law: ProposedLaw {
                reference: ReferencePoint::new(setup.control.reference_feature),
                gains,
                gated: setup.control.translation_gate,
                predicted: None,
                dt: setup.image_period_s,
                gate_floor: GATE_FLOOR * setup.control.desired_depth,
            },
        }
    }
}

/// The rotation about x and y that moves the normalised point `x` on a straight image line
/// to `x_goal` (eq. 5), given the translation `v`, the rotation `w_z` and the depth `z`.
pub fn point_rotation(
    x: &Normalized,
    x_goal: &Normalized,
    z: f64,
    v: &Vector3<f64>,
    w_z: f64,
    gain_xy: f64,
) -> Vector2<f64> {
    let (u, w) = (x.x, x.y);
    let l = crate::geometry::point_interaction(x, z);
    let (l_v, l_wz) = (l.fixed_view::<2, 3>(0, 0), l.column(5));
    let rhs = -(*x - *x_goal) * gain_xy - l_v * v - l_wz * w_z;
    // The rotation about x and y solves L_wxy w = rhs, L_wxy = [[u w, -(1 + u^2)],
    // [1 + w^2, -u w]]: det = 1 + u^2 + w^2 >= 1, always invertible; the closed-form inverse
    // cannot fail (a non-finite input gives a non-finite twist, which the loop reports as a
    // divergence).
    let det = 1.0 + u * u + w * w;
    let l_wxy = l.fixed_view::<2, 2>(0, 3);
    // The adjugate [[d, -b], [-c, a]] of [[a, b], [c, d]].
    Matrix2::new(l_wxy[(1, 1)], -l_wxy[(0, 1)], -l_wxy[(1, 0)], l_wxy[(0, 0)]) * rhs / det
}

impl Controller for Proposed {
    /// Section 5: every plane's goal plane `(n*_i, d*_i)` in the run's scale, from the
    /// estimator's [`GoalPlanes`](crate::vision::GoalPlanes): each step's `(t, m_i)` gives
    /// `pi*_i = n*_i / d*_i`, averaged with the weight `(|t|/d_i)^2` x weight product x points,
    /// whatever the side the plane is seen from (`pi*` does not change when a two-sided plane's
    /// current normal flips).
    fn reconstruction(&self) -> Vec<PlaneReconstruction> {
        let planes = self.estimator.goal_planes();
        (0..planes.planes())
            .filter_map(|plane| {
                let (normal, distance, baseline) = planes.goal_plane(plane)?;
                Some(PlaneReconstruction {
                    plane,
                    normal,
                    distance,
                    baseline,
                })
            })
            .collect()
    }

    fn compute(
        &mut self,
        obs: &Observation,
        diag: &mut Diagnostics,
    ) -> Result<Twist, ControlError> {
        let step = self.estimator.step(obs, diag)?;
        let twist = self.law.control(obs, &step)?;
        self.estimator.commanded(&twist);
        diag.lap(Stage::Control);
        Ok(twist)
    }

    fn applied(&mut self, twist: &Twist) {
        self.estimator.applied(twist);
    }
}

impl ProposedLaw {
    /// The control half of the law (eqs. 4-9) on this step's estimate: the twist from the
    /// motion and the reference point.
    fn control(&mut self, obs: &Observation, step: &Step) -> Result<Twist, ControlError> {
        let r = step.rotation();
        let measured = step.translation();
        let fused = self.gated && step.plane().is_none();
        let t = if fused {
            gate(measured, self.predicted, self.gate_floor)
        } else {
            measured
        };
        let v = -(r.transpose() * t) * self.gains.v;
        if fused {
            self.predicted = Some(t + r * v * self.dt);
        }
        let w_z = -self.gains.z * theta_u(&r).z;
        let (f, x, x_goal) = step.reference(&mut self.reference, obs)?;
        let (x, z) = step
            .ahead(&x, step.depth(f, &x))
            .ok_or(Lost::ReferenceBehindCamera)?;
        let w_xy = point_rotation(&x, &x_goal, z, &v, w_z, self.gains.xy);
        Ok(Twist::new(v, Vector3::new(w_xy.x, w_xy.y, w_z)))
    }
}
