//! Motor rotors: J_j ω̇_j = τ_j − τ_dis,j, each motor on its own.

use fbc_contract::{Column, MotorState};

/// The rotors of M motors.
#[derive(Debug, Clone)]
pub struct Rotors<const M: usize> {
    /// Rotor inertia per motor [kg·m²].
    pub inertia: [f64; M],
    /// Angles \[rad\].
    pub theta: [f64; M],
    /// Speeds [rad/s].
    pub omega: [f64; M],
    /// Time \[s\].
    pub time: f64,
    /// Ticks taken.
    pub tick: u64,
}

impl<const M: usize> Rotors<M> {
    /// Rotors at rest at `theta`.
    pub fn at_rest(inertia: [f64; M], theta: &[f64]) -> Self {
        let mut t = [0.0; M];
        t.copy_from_slice(theta);
        Rotors {
            inertia,
            theta: t,
            omega: [0.0; M],
            time: 0.0,
            tick: 0,
        }
    }

    /// The state a drive would report now.
    pub fn state(&self) -> MotorState<M> {
        MotorState {
            tick: self.tick,
            stamp_ns: (self.time * 1e9) as u64,
            drives_off: 0,
            reserved: 0,
            theta: Column(self.theta),
            omega: Column(self.omega),
        }
    }

    /// Advances by `dt` with the torque `tau` held constant and a disturbance `disturbance` (τ_dis, the torque that
    /// opposes τ). Exact for constant inputs: ω += a dt, θ += ω dt + a dt²/2.
    pub fn step(&mut self, tau: &[f64; M], disturbance: &[f64; M], dt: f64) {
        for j in 0..M {
            let a = (tau[j] - disturbance[j]) / self.inertia[j];
            self.theta[j] += self.omega[j] * dt + 0.5 * a * dt * dt;
            self.omega[j] += a * dt;
        }
        self.time += dt;
        self.tick += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_torque_is_exact_parabola() {
        let mut r = Rotors::<2>::at_rest([2e-5, 4e-5], &[1.0, -1.0]);
        let dt = 1e-4;
        for _ in 0..1000 {
            r.step(&[2e-5, 1e-5], &[0.0, 3e-5], dt);
        }
        let t = 0.1;
        assert!((r.omega[0] - 1.0 * t).abs() < 1e-12);
        assert!((r.theta[0] - (1.0 + 0.5 * t * t)).abs() < 1e-12);
        assert!((r.omega[1] - (-0.5 * t)).abs() < 1e-12);
        assert_eq!(r.tick, 1000);
    }
}
