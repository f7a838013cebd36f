// A vector of N random draws, each from draw(), the last coordinate drawn
// first. The order of a call's arguments is unspecified, and
// `Eigen::Vector3d(draw(), draw(), draw())` gave GCC's order (last argument
// first) where Clang gives the opposite: the tests' data depended on the
// compiler. This keeps the order their recorded figures were made with
// (core/sim/rng.h).
#pragma once

#include <Eigen/Core>

namespace sepadj::test {

template <int N, class Draw>
Eigen::Matrix<double, N, 1> Draws(Draw&& draw) {
  Eigen::Matrix<double, N, 1> v;
  for (int k = N - 1; k >= 0; --k) v[k] = draw();
  return v;
}

}  // namespace sepadj::test
