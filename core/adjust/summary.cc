#include "core/adjust/summary.h"

namespace sepadj {

std::string_view MethodName(Method method) {
  switch (method) {
    case Method::kSeparate:
      return "separate";
    case Method::kAccelerated:
      return "accelerated";
    case Method::kBundle:
      return "bundle";
  }
  return "?";
}

std::string_view TerminationName(Termination termination) {
  switch (termination) {
    case Termination::kConverged:
      return "converged";
    case Termination::kIterationBudget:
      return "iteration budget reached";
    case Termination::kTimeBudget:
      return "time budget reached";
    case Termination::kNumericalFailure:
      return "numerical failure";
  }
  return "?";
}

void Solution::Reserve(int n_cameras, int n_points, int n_observations, int max_iterations) {
  cameras.reserve(n_cameras);
  points.reserve(n_points);
  observations.reserve(n_observations);
  summary.history.reserve(max_iterations + 1);
}

}  // namespace sepadj
