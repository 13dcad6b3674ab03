//! Damped-least-squares differential inverse kinematics with joint limits.

use nalgebra::{Matrix6, Matrix6xX, Vector6};

use crate::chain::Chain;

/// Settings of the differential IK.
#[derive(Debug, Clone, Copy)]
pub struct DiffIk {
    /// Damping `lambda` of `qdot = J^T (J J^T + lambda^2 I)^-1 v`.
    pub damping: f64,
    /// Distance to a position limit (rad or m) at which a joint moving towards it is locked.
    pub limit_margin: f64,
    /// Gain (1/s) of the null-space motion towards the nominal posture.
    pub posture_gain: f64,
}

impl Default for DiffIk {
    fn default() -> Self {
        Self {
            damping: 0.01,
            limit_margin: 0.02,
            posture_gain: 1.0,
        }
    }
}

/// Most joints a chain may have for [`DiffIk::solve`] (the lock mask is a fixed array).
pub const MAX_DOF: usize = 16;

impl DiffIk {
    /// Joint velocities `qdot` that realise the base-frame twist `twist` (linear, angular)
    /// as well as the Jacobian `jac` (from [`Chain::jacobian`] at `q`) allows.
    ///
    /// A joint that would come within `limit_margin` of a position limit during the next `dt`
    /// is locked and the rest re-solved; a null-space term pulls towards `nominal`; finally
    /// all velocities are scaled by one common factor so each stays within its velocity limit.
    /// Allocation-free.
    pub fn solve(
        &self,
        chain: &Chain,
        jac: &Matrix6xX<f64>,
        q: &[f64],
        nominal: &[f64],
        twist: &Vector6<f64>,
        dt: f64,
        qdot: &mut [f64],
    ) {
        let n = chain.dof();
        assert!(n <= MAX_DOF, "DiffIk supports at most {MAX_DOF} joints");
        assert!(q.len() == n && nominal.len() == n && qdot.len() == n && jac.ncols() == n);
        let mut active = [true; MAX_DOF];
        for _ in 0..=n {
            let Some(inv) = self.damped_inverse(jac, &active[..n]) else {
                qdot.fill(0.0);
                return;
            };
            let y = inv * twist;
            // Null-space posture term: v - J^+ J v, with J^+ = J^T (J J^T + l^2 I)^-1.
            let mut jv = Vector6::zeros();
            for i in (0..n).filter(|&i| active[i]) {
                jv += jac.column(i) * (self.posture_gain * (nominal[i] - q[i]));
            }
            let u = inv * jv;
            for i in 0..n {
                qdot[i] = if active[i] {
                    let v = self.posture_gain * (nominal[i] - q[i]);
                    jac.column(i).dot(&y) + v - jac.column(i).dot(&u)
                } else {
                    0.0
                };
            }
            let mut locked_any = false;
            for (i, joint) in chain.joints.iter().enumerate() {
                let next = q[i] + qdot[i] * dt;
                let towards_upper = qdot[i] > 0.0 && next > joint.upper - self.limit_margin;
                let towards_lower = qdot[i] < 0.0 && next < joint.lower + self.limit_margin;
                if active[i] && (towards_upper || towards_lower) {
                    active[i] = false;
                    locked_any = true;
                }
            }
            if !locked_any {
                break;
            }
        }
        let scale = chain
            .joints
            .iter()
            .zip(qdot.iter())
            .map(|(joint, v)| v.abs() / joint.velocity)
            .fold(1.0, f64::max);
        qdot.iter_mut().for_each(|v| *v /= scale);
    }

    fn damped_inverse(&self, jac: &Matrix6xX<f64>, active: &[bool]) -> Option<Matrix6<f64>> {
        let mut a = Matrix6::identity() * (self.damping * self.damping);
        for (i, _) in active.iter().enumerate().filter(|(_, a)| **a) {
            let c = jac.column(i);
            a += c * c.transpose();
        }
        a.cholesky().map(|c| c.inverse())
    }
}

impl DiffIk {
    /// Joint positions that put the chain's tip at `target`, found by iterating the
    /// differential IK from `seed` (which is also the null-space posture). `None` if the
    /// error is still above `tolerance` (m, and rad) after `iterations` steps.
    pub fn solve_pose(
        &self,
        chain: &Chain,
        target: &nalgebra::Isometry3<f64>,
        seed: &[f64],
        iterations: usize,
        tolerance: f64,
    ) -> Option<Vec<f64>> {
        let n = chain.dof();
        let mut q = seed.to_vec();
        let mut jac = Matrix6xX::zeros(n);
        let mut qdot = vec![0.0; n];
        let coarse = DiffIk {
            posture_gain: self.posture_gain * 0.1,
            ..*self
        };
        // Near the target the posture term is switched off: with damping it would leak into
        // the task space and hold the tip a few microns off.
        let fine = DiffIk {
            posture_gain: 0.0,
            ..*self
        };
        for _ in 0..iterations {
            let pose = chain.jacobian(&q, &mut jac);
            let dp = target.translation.vector - pose.translation.vector;
            let dr = (target.rotation * pose.rotation.inverse()).scaled_axis();
            if dp.norm() < tolerance && dr.norm() < tolerance {
                return Some(q);
            }
            let twist = Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z);
            // dt = 0.5: half the error per iteration, and velocity limits scaled to match.
            let step = if dp.norm() > 1e-3 { &coarse } else { &fine };
            step.solve(chain, &jac, &q, seed, &(twist * 2.0), 0.5, &mut qdot);
            for (qi, vi) in q.iter_mut().zip(&qdot) {
                *qi += vi * 0.5;
            }
        }
        None
    }
}
