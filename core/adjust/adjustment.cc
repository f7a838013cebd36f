#include "core/adjust/adjustment.h"

#include <cmath>
#include <limits>
#include <set>
#include <string>

#include "core/adjust/bundle_adjustment.h"
#include "core/adjust/separate_adjustment.h"

namespace sepadj {

Status AdjustmentOptions::Validate() const {
  if (max_iterations < 1) return Error{"max_iterations must be at least 1"};
  if (!(time_budget_us >= 0)) return Error{"time_budget_us must be >= 0 (0: no budget)"};
  if (!(phi_tolerance >= 0) || !(phi_tolerance < 1)) {
    return Error{"tolerance must be in [0, 1): the relative decrease of phi"};
  }
  if (!(outlier_threshold > 0)) return Error{"outlier_threshold must be positive"};
  if (anderson_depth < 0 || anderson_depth > 16) {
    return Error{"anderson_depth must be in [0, 16]"};
  }
  return Status::Ok();
}

bool IsFreeNetwork(const Network& network) {
  for (const Camera& c : network.cameras) {
    if (c.fixed) return false;
  }
  for (const Point& p : network.points) {
    if (p.is_control) return false;
  }
  return true;
}

int ParameterCount(const Network& network) {
  int n = 0;
  std::set<std::string> groups;
  for (const Camera& c : network.cameras) {
    if (!c.fixed) n += 6;
    if (c.intrinsics_group.empty() || groups.insert(c.intrinsics_group).second) {
      n += static_cast<int>(c.adjust_intrinsics.size());
    }
  }
  for (const Point& p : network.points) {
    for (int a = 0; a < 3; ++a) n += p.IsAdjusted(a) ? 1 : 0;
  }
  return n;
}

int ScalarObservationCount(const Network& network, const std::vector<ObservationSolution>& used) {
  int n = 0;
  for (size_t i = 0; i < network.observations.size(); ++i) {
    if (used.empty() || used[i].used) n += 2;
  }
  for (const Point& p : network.points) {
    if (!p.is_control) continue;
    for (int a = 0; a < 3; ++a) n += p.control.IsFixed(a) ? 0 : 1;
  }
  return n;
}

int Redundancy(const Network& network, const std::vector<ObservationSolution>& used) {
  return ScalarObservationCount(network, used) - ParameterCount(network) +
         (IsFreeNetwork(network) ? 7 : 0);
}

double ComputePhi(const Network& network, std::vector<ObservationSolution>* observations) {
  double phi = 0;
  for (size_t i = 0; i < network.observations.size(); ++i) {
    if (observations != nullptr && !(*observations)[i].used) continue;
    const Observation& o = network.observations[i];
    const Camera& cam = network.cameras[o.camera];
    Eigen::Vector2d r;
    if (!ObservationResidual(cam.intrinsics, cam.cam_from_world * network.points[o.point].xyz, o.uv,
                             &r, nullptr, nullptr)) {
      phi = std::numeric_limits<double>::infinity();
      continue;
    }
    if (observations != nullptr) (*observations)[i].residual_px = r;
    phi += (r.array() / o.sigma_px.array()).square().sum();
  }
  for (const Point& p : network.points) {
    if (p.is_control) phi += p.control.Phi(p.xyz);
  }
  return phi;
}

Result<Solution> Adjust(Network* network, const AdjustmentOptions& options) {
  if (Status s = options.Validate(); !s.ok()) return Error{s.message()};
  Solution solution;
  Status status = options.method == Method::kBundle ? BundleAdjust(network, options, &solution)
                                                    : SeparateAdjust(network, options, &solution);
  if (!status.ok()) return Error{status.message()};
  if (options.method != Method::kBundle && options.compute_covariance && options.full_covariance) {
    if (Status s = ComputeFullCovariance(*network, &solution); !s.ok()) {
      return Error{s.message()};
    }
  }
  return solution;
}

}  // namespace sepadj
