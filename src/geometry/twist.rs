//! The camera's velocity screw.

use nalgebra::{Matrix2x6, Vector2, Vector3, Vector6};
use std::fmt;
use std::ops::{Add, Mul, Sub};

/// A twist: linear velocity `v` (m/s) then angular velocity `w` (rad/s), both in the moving
/// (current camera) frame (docs/conventions.md, "Twists and the loop").
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Twist(Vector6<f64>);

impl Twist {
    /// The twist of linear velocity `linear` and angular velocity `angular`.
    pub fn new(linear: Vector3<f64>, angular: Vector3<f64>) -> Self {
        Self(Vector6::new(
            linear.x, linear.y, linear.z, angular.x, angular.y, angular.z,
        ))
    }

    /// No motion.
    pub fn zeros() -> Self {
        Self(Vector6::zeros())
    }

    /// The twist of the six numbers `[vx, vy, vz, wx, wy, wz]`.
    pub fn from_array(c: [f64; 6]) -> Self {
        Self(Vector6::from(c))
    }

    /// A pure rotation at angular velocity `angular`.
    pub fn rotation(angular: Vector3<f64>) -> Self {
        Self::new(Vector3::zeros(), angular)
    }

    /// A pure translation at linear velocity `linear`.
    pub fn translation(linear: Vector3<f64>) -> Self {
        Self::new(linear, Vector3::zeros())
    }

    /// The linear velocity `v`, m/s.
    pub fn linear(&self) -> Vector3<f64> {
        self.0.fixed_rows::<3>(0).into_owned()
    }

    /// The angular velocity `w`, rad/s.
    pub fn angular(&self) -> Vector3<f64> {
        self.0.fixed_rows::<3>(3).into_owned()
    }

    /// The six numbers `[vx, vy, vz, wx, wy, wz]` (the order of the logs).
    pub fn to_array(&self) -> [f64; 6] {
        self.0.into()
    }

    /// Whether every component is finite.
    pub fn is_finite(&self) -> bool {
        self.0.iter().all(|x| x.is_finite())
    }

    /// The Euclidean norm of the six components (m/s and rad/s mixed: for a change of twist,
    /// as a jump's size).
    pub fn norm(&self) -> f64 {
        self.0.norm()
    }
}

impl Mul<f64> for Twist {
    type Output = Twist;

    /// The twist scaled by `k` (by a period: the screw of one step).
    fn mul(self, k: f64) -> Twist {
        Twist(self.0 * k)
    }
}

impl Add for Twist {
    type Output = Twist;

    fn add(self, other: Twist) -> Twist {
        Twist(self.0 + other.0)
    }
}

impl Sub for Twist {
    type Output = Twist;

    fn sub(self, other: Twist) -> Twist {
        Twist(self.0 - other.0)
    }
}

impl Mul<Twist> for Matrix2x6<f64> {
    type Output = Vector2<f64>;

    /// An interaction matrix times a twist: the image velocity it causes.
    fn mul(self, twist: Twist) -> Vector2<f64> {
        self * twist.0
    }
}

impl fmt::Display for Twist {
    /// `[vx, vy, vz | wx, wy, wz]`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let [a, b, c, d, e, g] = self.to_array();
        write!(f, "[{a}, {b}, {c} | {d}, {e}, {g}]")
    }
}
