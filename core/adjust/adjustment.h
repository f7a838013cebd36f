// Entry point of the adjustments: options shared by all methods, and
// Adjust(), which dispatches on the method.
//
//   separate     Wang & Clarke's alternation of 3x3 intersection and 6x6
//                (up to 16x16) resection, see separate_adjustment.h
//   accelerated  the same sweep with a global similarity correction and
//                Anderson acceleration: same fixed point, fewer sweeps
//   bundle       simultaneous Gauss-Newton / Levenberg-Marquardt on the
//                reduced camera system (reference), see bundle_adjustment.h
//
// All methods minimise the same phi (summary.h) over the same unknowns and
// report the same figures. The network is the starting value and receives
// the solution.
#pragma once

#include "core/adjust/summary.h"
#include "core/common/result.h"
#include "core/network/network.h"

namespace sepadj {

struct AdjustmentOptions {
  Method method = Method::kAccelerated;
  int max_iterations = 200;   // sweeps (separate) or Gauss-Newton steps
  double time_budget_us = 0;  // 0: none
  // Converged when the relative decrease of phi in one iteration,
  // (phi_prev - phi) / phi_prev, falls below this (and phi did not rise).
  // 0: to the minimum. Separate and accelerated: phi unchanged by an
  // iteration that moved no coordinate by more than 16 units in the last
  // place of the largest; bundle: a step below 1e-10 standard deviations
  // of every unknown, or no step that phi can tell from round-off.
  double phi_tolerance = 1e-10;
  bool compute_covariance = true;
  // separate / accelerated: the full-network covariance (bundle_adjustment.h
  // ComputeFullCovariance) instead of each block's own inverse, which is
  // cheaper but optimistic (point std devs ~0.8-0.95 of the full ones).
  // Not real-time for large networks: it forms the reduced camera system.
  bool full_covariance = false;
  // Observations whose normalised residual |r_i| / (sigma_i sqrt(q_i))
  // (approximated by |r_i| / (sigma0 sigma_i)) exceeds this are flagged.
  double outlier_threshold = 4.0;
  bool drop_outliers = false;  // drop flagged observations and re-solve
  int max_outlier_rounds = 3;
  // Accelerated method.
  int anderson_depth = 5;
  // Accelerated method, real-time use (one SeparateAdjuster, Solve() frame
  // after frame): a solve starts with the Anderson history (secant pairs)
  // of the adjuster's previous solve instead of an empty one. Between
  // frames of one cell the sweep's linear part (geometry, weights) barely
  // changes while its fixed point moves, and the differences of the history
  // see only the linear part: the slow modes are modelled from the first
  // sweep instead of being learnt again in every frame. Same fixed point;
  // discarded, as always, when an extrapolation raises phi. Not carried
  // after Prepare, a far start (separate_adjustment.h, c.), a numerical
  // failure, a camera turned by more than 0.05 rad since the last solve
  // began (re-oriented), into a solve whose active observations differ from
  // the last solve's in more than 5 % of them (a camera taken out), or with
  // weakly linked camera groups (measured slower there). Off by default,
  // so that offline solves do not depend on what the adjuster solved
  // before; the daemon's pipelines leave it off for now (NOTES.md).
  bool anderson_carry_history = false;
  bool similarity_correction = true;
  // The similarity correction holds weighted control points where they are
  // and moves the rest of the network (true), or moves them too (false).
  bool similarity_holds_control = true;
  // Accelerated method: when the cameras fall into weakly linked groups
  // (found once by Prepare: cameras joined where they share >= 20 % of the
  // smaller one's points), one similarity correction per group, all solved
  // together (7 unknowns per group), instead of one for the whole network.
  // The relative similarity of groups that only a few points tie together
  // is a slow mode of the alternation that one common similarity cannot
  // remove. Same fixed point. One group: the global correction as before.
  bool similarity_per_camera_group = true;
  // Accelerated method, start far from the solution (phi above 100 per
  // scalar observation, i.e. residuals ~10 sigma and more) in a network
  // without interior unknowns: the first sweep is a resection from the
  // starting points (then the similarity correction) when the Gauss-Newton
  // models of the two blocks at the start predict that it lowers phi more
  // than the intersection from the starting cameras would; it counts as one
  // iteration. Camera poses that are wrong by degrees otherwise bend the
  // first intersection: a point seen by 2-3 of them follows their errors
  // and holds them there (separate_adjustment.h). Same fixed point.
  bool resection_first_from_far_start = true;
  // Accelerated method, intrinsics groups: adjust the group's shared
  // interior parameters together with its cameras' poses (points held;
  // the poses are eliminated onto the shared block), instead of as a third
  // block with the poses held, which crawls where principal distance and
  // principal point are coupled with the poses. Same fixed point. The plain
  // method always runs the paper's three blocks.
  bool joint_group_step = true;
  // A point or camera whose normal block has a reciprocal condition number
  // below this is flagged and not updated.
  double min_reciprocal_condition = 1e-12;

  Status Validate() const;
};

// Solves `network` in place. Errors: invalid options, or a network whose
// structure the method cannot handle (the caller validates the file first).
Result<Solution> Adjust(Network* network, const AdjustmentOptions& options);

// --- Figures shared by all methods (see summary.h) -----------------------

// True when no camera is fixed and no point is a control point.
bool IsFreeNetwork(const Network& network);

// Number of adjusted parameters: adjusted point coordinates, 6 per adjusted
// pose, adjusted intrinsics (once per intrinsics group).
int ParameterCount(const Network& network);

// Scalar observations: 2 per used image observation, 1 per weighted control
// coordinate. `used` may be empty (all used).
int ScalarObservationCount(const Network& network, const std::vector<ObservationSolution>& used);

// redundancy = scalar observations - parameters (+7 for a free network).
int Redundancy(const Network& network, const std::vector<ObservationSolution>& used);

// phi of the current estimates; fills residual_px of `observations` (sized
// to the network) when given. Observations marked unused are skipped; a
// point behind its camera makes phi infinite.
double ComputePhi(const Network& network, std::vector<ObservationSolution>* observations);

}  // namespace sepadj
