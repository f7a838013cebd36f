// The reference simultaneous bundle adjustment (method "bundle"): all
// unknowns of a network corrected together by Gauss-Newton on the reduced
// camera system, with Levenberg-Marquardt damping as a safeguard and inner
// constraints for a free network. It is the yardstick of the separate
// adjustment (separate_adjustment.h): same phi, same unknowns, same
// residuals, full-network covariance. For validation and offline use: it
// allocates (dense reduced system), so it is not for the real-time path.
//
// Unknowns and perturbations (shared by every method, adjustment.h):
//   point i      dX_i (3), only the coordinates with IsAdjusted(axis);
//                a weighted control coordinate adds (x - x_c)^2 / sigma^2
//   camera j     (dw_j, dt_j): R' = Exp(dw) R, t' = Exp(dw) t + dt, so that
//                d X_cam / d dw = -[X_cam]_x, d X_cam / d dt = I,
//                d X_cam / d X = R; fixed cameras have none
//   interior k   the adjust_intrinsics of a camera, or one set per
//                intrinsics group (copied to every member after each step)
// Residuals r = obs - model (camera_model.h), J = d r / d unknowns,
// W = diag(1/su^2, 1/sv^2). Each Gauss-Newton step solves N h = b with
// N = J^T W J, b = -J^T W r. Ordered cameras-and-interior first (y), points
// last (x), N is
//
//                 y (6 per camera, k per interior block)   x (3 per point)
//             +-------------------------------------+---------------------+
//             |                                     |                     |
//        y    |        U  (dense, small)            |         W           |
//             |                                     |                     |
//             +-------------------------------------+---------------------+
//             |                                     | V_1                 |
//        x    |        W^T                          |     V_2             |
//             |                                     |         ...   V_n   |
//             +-------------------------------------+---------------------+
//
// V is block diagonal (3x3 per point, a point is tied only to the cameras
// that see it), so the points are eliminated (Schur complement):
//
//   S dy = b_y - W V^-1 b_x,        S = U - W V^-1 W^T   (reduced camera system)
//   dx_i = V_i^-1 (b_x,i - W_i^T dy)                     (back-substitution)
//
// S is dense (6 m + interior unknowns), solved by Cholesky after Jacobi
// scaling (diag(S) = 1), which makes its condition estimate (Hager's, as
// LLT::rcond computes it) free of units; below min_reciprocal_condition the
// step is refused. LM damping adds mu * diag to U and to every V_i (Marquardt);
// mu starts at 0 (pure Gauss-Newton) and is raised only when a step does not
// decrease phi, lowered again by the gain ratio. Converged when the relative
// decrease of phi is below options.phi_tolerance, or the step is below
// 1e-10 of each unknown's own standard deviation (a step can no longer
// change phi).
//
// Full-network covariance: the inverse of N by blocks,
//   Q_yy = S^-1,
//   Q_x_i x_i = V_i^-1 + V_i^-1 W_i^T S^-1 W_i V_i^-1
// (W_i: the columns of W of point i), scaled by sigma0^2. Camera centre
// C = -R^T t moves by dC = -R^T dt (dw drops out, pose_covariance.h), the
// angles by the numerical Jacobian of omega-phi-kappa w.r.t. dw.
//
// Free network: N has the 7-dimensional null space G of the similarity
// transforms (with scaled parameters a = (dT, L dtheta, L ds) about the
// centroid c of the starting points and centres, L their RMS spread):
//   point        dX = dT + dtheta x (X - c) + ds (X - c)
//   pose         dw = -R dtheta,  dt = -R dT - [q]_x R dtheta + ds q,
//                q = R c + t   (the image of the centroid in the camera)
//   interior     0
// (derived from R' X' + t' = (1 + ds)(R X + t) for the mapped world X').
// The datum is fixed by the inner constraints over all points and camera
// centres, referred to the starting values x0 (the approximate values):
//
//   G_sel^T (x - x0) = 0,  G_sel^T dx = sum_i G_X(X0_i)^T dX_i + sum_j G_X(C0_j)^T dC_j
//
// i.e. the total correction has no translation, rotation or scale
// component (minimum-norm correction, the classical free-network datum).
// Method, chosen so that the Schur structure survives:
//  1. Regularise only the camera block: U + B B^T with B = the camera rows
//     of G, orthonormalised in the Jacobi-scaled space. range(B) meets
//     range(N) = G^perp only in 0 (B^T G = G_c^T G_c is regular for two or
//     more cameras), so (N + B B^T)^-1 is a generalised inverse of N and V
//     stays block diagonal. Its solution satisfies B^T h = 0 — a valid but
//     arbitrary datum.
//  2. Move it to the inner-constraint datum by the S-transformation
//       h <- h - G a,   a = (G_sel^T G)^-1 (G_sel^T h + G_sel^T (x - x0))
//     (G a is in the null space, so phi's model is unchanged; the second
//     term also removes the drift that the linearisation of earlier steps
//     left, so the final x satisfies the constraint exactly).
//  3. Covariance of the inner-constraint datum: with P = I - G (G_sel^T G)^-1 G_sel^T
//       Q = P Q0 P^T,   Q0 = (N + B B^T)^-1
//     (P G = 0, so any generalised inverse gives the same Q; it is the
//     covariance of the solution in exactly the datum the solution has, and
//     the minimum-trace covariance over points and centres). P Q0 P^T is
//     formed by blocks from X = Q0 G_sel (7 solves of the Schur system):
//       Q_ii = Q0_ii - H_i X_i^T - X_i H_i^T + H_i (G_sel^T X) H_i^T,
//       H = G (G_sel^T G)^-1.
//     ComputeFullCovariance (below) forms the same Q by the same code with
//     x0 = the current values, i.e. G_sel = G over points and centres: the
//     minimum-trace covariance of a solution obtained by any method.
//     (BundleAdjust's x0 is its start, a slightly different datum; the two
//     agree to first order in |x - x0| / spread.)
//
// Singular blocks: a point whose own 3x3 block V_i, or a camera whose own
// block (pose and interior, from its observations alone), has a Jacobi-
// scaled reciprocal condition (LDLT pivot ratio, as the separate
// adjustment measures it) below options.min_reciprocal_condition is
// flagged: its observations leave the normal equations (a frozen point
// would act as a control point), it is not updated and gets zero
// covariance. An undamped reduced system that is singular at the start is a
// datum defect: an Error naming the free similarity component (e.g. one
// fixed camera leaves the scale free) or the camera involved, before any
// value changes.
//
// Observations: all are used at the start except the invalid (non-finite
// uv, sigma_px not positive, point behind the camera at the start: used =
// false). After convergence an observation is an outlier when
// max(|r_u|/s_u, |r_v|/s_v) / sigma0 > options.outlier_threshold; with
// drop_outliers they are set unused and the network re-solved (at most
// max_outlier_rounds times; max_iterations applies per round, the time
// budget to the whole call). summary.outliers counts all outliers, dropped
// or not.
//
// Never writes a non-finite value (or a non-positive fx, fy, c_mm) to the
// network: such a step is rejected like one that raises phi; when no step
// is possible the solve ends with Termination::kNumericalFailure and the
// network holds the last good values.
#pragma once

#include "core/adjust/adjustment.h"
#include "core/adjust/summary.h"
#include "core/common/result.h"
#include "core/network/network.h"

namespace sepadj {

// Solves `network` in place (its values are the start). Fills `solution`
// (sized parallel to the network's cameras, points and observations;
// summary.method = kBundle). Errors: invalid options, observations that
// refer to a camera or point out of range, inconsistent intrinsics groups,
// an undefined datum (message names the free component); the network is then
// unchanged.
Status BundleAdjust(Network* network, const AdjustmentOptions& options, Solution* solution);

// Full-network covariance at the network's current values (a solved
// network, e.g. by the separate or accelerated adjustment, whose own
// covariance is each block's inverse and underestimates): fills
// solution->points[i].covariance and solution->cameras[j].sigma_center,
// sigma_omega_phi_kappa_rad and sigma_intrinsics with sigma0^2 * the blocks
// of N^-1, by the same code as BundleAdjust's covariance. For a free network
// it is the covariance of the inner-constraint datum (the minimum-trace
// covariance over points and camera centres) with the inner constraints
// taken at the current point and centre positions (x0 = the current
// values, where BundleAdjust takes its start): P Q0 P^T with G_sel = G(x).
//
// Used as they are: the observations marked used in solution->observations
// (sized to the network's; unused ones, and those whose residual cannot be
// computed or whose sigma_px is not positive, stay out) and
// solution->summary.sigma0 (finite, >= 0). Flags: a point or camera already
// flagged in the solution keeps its flag, the others are flagged as
// BundleAdjust would (own block's reciprocal condition below the default
// min_reciprocal_condition, or a camera without usable observations); a
// flagged point or camera is left out of the normal equations and gets zero
// covariance; summary.points_flagged / cameras_flagged are recounted.
// solution->points / ->cameras are resized (fresh entries) if not sized to
// the network. Nothing else in the solution changes (rays, residuals, phi).
// Does not change the network. Errors, with the solution unchanged: null
// solution, observations not sized to the network, non-finite sigma0,
// BundleAdjust's structural errors, and a singular reduced system (an
// undefined datum; the message names the free component as BundleAdjust's
// does). Allocates (dense reduced system): not for the hard real-time path.
Status ComputeFullCovariance(const Network& network, Solution* solution);

}  // namespace sepadj
