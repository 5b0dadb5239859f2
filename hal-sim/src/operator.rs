//! The operator: pushes on the arm tips, each a force of a given direction and time course, and hands that hold a
//! robot's tip on a spring and move it along a path. The scenario runner (in-process) and hal-sim's control
//! service (real-time) evaluate the same pushes and hands here, so both modes apply the same force at the same
//! simulated time.

use fbc_model::Machine;
use nalgebra::Vector3;
use serde::Deserialize;

/// The time course of a push.
#[derive(Deserialize, Debug, Clone, Copy, PartialEq, Eq, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Profile {
    /// ½(1 − cos 2πu) over the duration: smooth onset and end.
    #[default]
    RaisedCosine,
    /// Constant over the duration.
    Constant,
}

/// An operator push on one arm's tip.
#[derive(Debug, Clone, PartialEq)]
pub struct Push {
    /// Index of the arm (robot).
    pub arm: usize,
    pub start: f64,
    pub duration: f64,
    /// Peak force \[N\].
    pub peak: f64,
    /// Unit direction: in a paper arm's (r, θ, z) frame; in the world's (x, y, z) for a URDF robot.
    pub direction: [f64; 3],
    pub profile: Profile,
}

impl Push {
    /// Force magnitude at time `t`.
    pub fn magnitude(&self, t: f64) -> f64 {
        let u = (t - self.start) / self.duration;
        if !(0.0..=1.0).contains(&u) {
            return 0.0;
        }
        match self.profile {
            Profile::RaisedCosine => self.peak * 0.5 * (1.0 - (std::f64::consts::TAU * u).cos()),
            Profile::Constant => self.peak,
        }
    }

    /// Whether the push is over at time `t`.
    pub fn is_over(&self, t: f64) -> bool {
        t > self.start + self.duration
    }
}

/// `direction` as a unit vector: divided by its length, unless it is one already to within rounding (its length
/// within 4 ε of 1), which it keeps bit for bit. So normalising twice gives what normalising once does: a scenario
/// normalises its pushes, and hal-sim normalises what it is sent, and both must push with the same bits (lockstep
/// reproduces the in-process run exactly). `None` for a vector that is not finite or has no length.
pub fn unit_direction(direction: [f64; 3]) -> Option<[f64; 3]> {
    let n = direction.iter().map(|x| x * x).sum::<f64>().sqrt();
    if !(n.is_finite() && n > 1e-9) {
        return None;
    }
    if (n - 1.0).abs() <= 4.0 * f64::EPSILON {
        return Some(direction);
    }
    Some(direction.map(|x| x / n))
}

/// The Cartesian force of `pushes` on arm `arm`'s tip at time `t` (the sum of its active pushes).
pub fn force_on<'a>(
    machine: &Machine,
    pushes: impl IntoIterator<Item = &'a Push>,
    arm: usize,
    t: f64,
) -> Vector3<f64> {
    // most arms have no push at most ticks: no frame to compute for them (48 sines and cosines a tick at 48 arms)
    let mut pushes = pushes.into_iter().filter(|p| p.arm == arm).peekable();
    if pushes.peek().is_none() {
        return Vector3::zeros();
    }
    let (er, et, ez) = match machine.arms() {
        Some(robot) => {
            let psi = robot.arm(arm).azimuth;
            let (s, c) = psi.sin_cos();
            (
                Vector3::new(c, s, 0.0),
                Vector3::new(-s, c, 0.0),
                Vector3::z(),
            )
        }
        None => (Vector3::x(), Vector3::y(), Vector3::z()),
    };
    pushes.fold(Vector3::zeros(), |acc, p| {
        let [r, th, z] = p.direction;
        acc + p.magnitude(t) * (r * er + th * et + z * ez)
    })
}

/// A hand on one robot's tip: a spring–damper from the tip to a point that moves along a path, as an operator's
/// hand holds a haptic device's stylus and moves it. The force is k (p(t) − x) − c ẋ, x and ẋ the tip's position
/// and velocity; p(t) is the tip's start position plus the path's offset at t.
#[derive(Debug, Clone, PartialEq)]
pub struct Hand {
    /// Index of the robot.
    pub robot: usize,
    /// \[N/m\]
    pub stiffness: f64,
    /// \[N·s/m\]
    pub damping: f64,
    /// (t, offset from the tip's start \[m\]), t above 0 and increasing. The path starts at offset 0 at t = 0, moves
    /// between consecutive points as ½(1 − cos πu), at rest at each, and stays at the last.
    pub path: Vec<(f64, [f64; 3])>,
}

impl Hand {
    /// The path's offset at `t`.
    pub fn offset(&self, t: f64) -> Vector3<f64> {
        let mut previous = (0.0, [0.0; 3]);
        for &(tk, pk) in &self.path {
            if t < tk {
                let (t0, p0) = previous;
                let u = ((t - t0) / (tk - t0)).clamp(0.0, 1.0);
                let s = 0.5 * (1.0 - (std::f64::consts::PI * u).cos());
                return Vector3::from(p0) + (Vector3::from(pk) - Vector3::from(p0)) * s;
            }
            previous = (tk, pk);
        }
        Vector3::from(previous.1)
    }

    /// The hand's force on the tip at `t`, the tip at `x` moving at `v`, having started at `x0`.
    pub fn force(
        &self,
        t: f64,
        x0: &Vector3<f64>,
        x: &Vector3<f64>,
        v: &Vector3<f64>,
    ) -> Vector3<f64> {
        (x0 + self.offset(t) - x) * self.stiffness - v * self.damping
    }
}

#[cfg(test)]
mod tests {
    use super::{Hand, unit_direction};
    use nalgebra::Vector3;

    #[test]
    fn a_hand_starts_at_the_tip_rests_at_each_point_and_stays_at_the_last() {
        let h = Hand {
            robot: 0,
            stiffness: 300.0,
            damping: 10.0,
            path: vec![
                (0.5, [0.0, 0.0, 0.0]),
                (1.0, [0.0, 0.02, 0.0]),
                (2.0, [0.01, 0.0, 0.0]),
            ],
        };
        assert_eq!(h.offset(0.0), Vector3::zeros());
        assert_eq!(h.offset(0.3), Vector3::zeros());
        assert!((h.offset(1.0) - Vector3::new(0.0, 0.02, 0.0)).norm() < 1e-15);
        assert!((h.offset(0.75) - Vector3::new(0.0, 0.01, 0.0)).norm() < 1e-15);
        assert!((h.offset(5.0) - Vector3::new(0.01, 0.0, 0.0)).norm() < 1e-15);
        // at rest at a point: the offset's slope is zero there
        let slope = (h.offset(1.0 + 1e-6) - h.offset(1.0 - 1e-6)).norm() / 2e-6;
        assert!(slope < 1e-3, "{slope}");
        // the force: a spring to the point, a damper on the tip's speed
        let (x0, x) = (Vector3::zeros(), Vector3::new(0.0, 0.01, 0.0));
        let f = h.force(1.0, &x0, &x, &Vector3::new(0.0, 0.1, 0.0));
        assert!((f - Vector3::new(0.0, 300.0 * 0.01 - 10.0 * 0.1, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn normalising_twice_gives_the_bits_of_normalising_once() {
        for d in [
            [0.5, -0.6, 0.6],
            [0.8, 0.4, 0.45],
            [-0.8, -0.4, -0.45],
            [0.0, 0.0, 1.0],
            [3.0, 4.0, 0.0],
            [1e-3, 2e-3, -7e-3],
        ] {
            let once = unit_direction(d).unwrap();
            assert_eq!(unit_direction(once), Some(once), "{d:?}");
            let n = once.iter().map(|x| x * x).sum::<f64>().sqrt();
            assert!((n - 1.0).abs() < 1e-15);
        }
        assert_eq!(unit_direction([0.0; 3]), None);
        assert_eq!(unit_direction([f64::NAN, 1.0, 0.0]), None);
    }
}
