//! The arm between a law and its camera (`[robot]`): the commanded twist delayed by whole
//! control periods, followed by a first-order lag, and held to speed and acceleration limits
//! (saturation, as an arm's controller does: not a divergence).

use crate::geometry::Twist;
use crate::model::RobotParams;

/// The arm's state: the commands in flight, the lag's output and the last executed twist.
#[derive(Debug, Clone)]
pub struct Robot {
    params: RobotParams,
    dt: f64,
    /// The last `latency_steps` commands, oldest at `next`.
    in_flight: Vec<Twist>,
    next: usize,
    /// The lag's output at the start of the period.
    lagged: Twist,
    /// The lag's factor a period, `exp(-dt / tau)`.
    keep: f64,
    last: Twist,
}

impl Robot {
    /// An arm at rest, run at the control period `dt`.
    pub fn new(params: RobotParams, dt: f64) -> Self {
        Self {
            params,
            dt,
            in_flight: vec![Twist::zeros(); params.latency_steps],
            next: 0,
            lagged: Twist::zeros(),
            keep: if params.time_constant_s > 0.0 {
                (-dt / params.time_constant_s).exp()
            } else {
                0.0
            },
            last: Twist::zeros(),
        }
    }

    /// The twist the arm executes over this period, given this step's command.
    ///
    /// Delay: the command of `latency_steps` steps ago (none before: at rest). Lag: the
    /// executed twist is the lag's output `y_k` at the start of the period, with the exact
    /// discretisation `y_k+1 = a y_k + (1 - a) u_k`, `a = exp(-dt / tau)`, so a step command
    /// is executed as `1 - exp(-t_k / tau)` at the sampling instants. Limits: the change from
    /// the last executed twist is scaled to `accel_limit dt`, then the speed to `speed_limit`,
    /// the linear and the angular parts each on its own (their directions kept).
    pub fn execute(&mut self, commanded: Twist) -> Twist {
        let delayed = if self.in_flight.is_empty() {
            commanded
        } else {
            let oldest = std::mem::replace(&mut self.in_flight[self.next], commanded);
            self.next = (self.next + 1) % self.in_flight.len();
            oldest
        };
        let lagged = if self.params.time_constant_s > 0.0 {
            let now = self.lagged;
            self.lagged = self.lagged * self.keep + delayed * (1.0 - self.keep);
            now
        } else {
            delayed
        };
        let p = &self.params;
        let clamp = |v: nalgebra::Vector3<f64>, limit: f64| {
            let n = v.norm();
            if n > limit {
                v * (limit / n)
            } else {
                v
            }
        };
        let (last_v, last_w) = (self.last.linear(), self.last.angular());
        let v = last_v + clamp(lagged.linear() - last_v, p.linear_accel_limit * self.dt);
        let w = last_w + clamp(lagged.angular() - last_w, p.angular_accel_limit * self.dt);
        let executed = Twist::new(
            clamp(v, p.linear_speed_limit),
            clamp(w, p.angular_speed_limit),
        );
        self.last = executed;
        executed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn params() -> RobotParams {
        RobotParams {
            latency_steps: 0,
            camera_every: 1,
            time_constant_s: 0.0,
            linear_speed_limit: f64::INFINITY,
            angular_speed_limit: f64::INFINITY,
            linear_accel_limit: f64::INFINITY,
            angular_accel_limit: f64::INFINITY,
        }
    }

    /// A command `d` steps late, and at rest before.
    #[test]
    fn the_latency_delays_each_command_by_whole_periods() {
        let mut r = Robot::new(
            RobotParams {
                latency_steps: 3,
                camera_every: 1,
                ..params()
            },
            0.04,
        );
        let cmd = |k: usize| Twist::translation(Vector3::new(k as f64 + 1.0, 0.0, 0.0));
        for k in 0..10 {
            let got = r.execute(cmd(k));
            let want = if k < 3 { Twist::zeros() } else { cmd(k - 3) };
            assert_eq!(got, want, "step {k}");
        }
    }

    /// The lag's step response at the sampling instants is `1 - exp(-t / tau)`.
    #[test]
    fn the_lag_follows_a_step_as_one_minus_an_exponential() {
        let (dt, tau) = (0.04, 0.3);
        let mut r = Robot::new(
            RobotParams {
                time_constant_s: tau,
                ..params()
            },
            dt,
        );
        let u = Twist::new(Vector3::new(0.2, -0.1, 0.05), Vector3::new(0.0, 0.3, -0.2));
        for k in 0..60 {
            let got = r.execute(u);
            let f = 1.0 - (-(k as f64) * dt / tau).exp();
            let err = (got - u * f).norm();
            assert!(err < 1e-14, "step {k}: {err:e}");
        }
    }

    /// Speeds are held to their limits and changes to the acceleration limits, directions kept.
    #[test]
    fn the_limits_saturate_speed_and_acceleration() {
        let dt = 0.04;
        let mut r = Robot::new(
            RobotParams {
                linear_speed_limit: 0.5,
                angular_accel_limit: 1.0,
                ..params()
            },
            dt,
        );
        let u = Twist::new(Vector3::new(3.0, 4.0, 0.0), Vector3::new(0.0, 0.0, 2.0));
        for k in 1..=60 {
            let got = r.execute(u);
            assert!((got.linear() - Vector3::new(0.3, 0.4, 0.0)).norm() < 1e-15);
            let w = (k as f64 * dt).min(2.0);
            assert!(
                (got.angular().z - w).abs() < 1e-12,
                "step {k}: {}",
                got.angular().z
            );
        }
    }
}
