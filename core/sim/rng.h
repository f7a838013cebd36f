// Random variates for the simulators: uniform and normal variates made from
// the raw std::mt19937_64 output by code of our own (not the std
// distributions, whose output the standard leaves to the library), so a seed
// gives the same sequence on any platform.
//
// And with any compiler, if the draws are sequenced: one per statement or
// declarator, never two in one argument list (whose order the standard
// leaves open: GCC evaluates the arguments right to left, Clang left to
// right). Where the code once drew inside an argument list, the draws now
// keep the order GCC gave them (last argument first), so that every seed
// gives the data, and the figures recorded with them, that it gave before.
//
// Not thread-safe (one generator per thread); allocation-free.
#pragma once

#include <Eigen/Core>
#include <cmath>
#include <cstdint>
#include <limits>
#include <random>
#include <utility>
#include <vector>

namespace sepadj {

class Rng {
 public:
  explicit Rng(uint64_t seed) : engine_(seed) {}

  double Uniform() { return static_cast<double>(engine_() >> 11) * 0x1.0p-53; }
  double Uniform(double lo, double hi) { return lo + (hi - lo) * Uniform(); }
  bool Bernoulli(double p) { return Uniform() < p; }

  // Marsaglia's polar method.
  double Normal() {
    if (has_spare_) {
      has_spare_ = false;
      return spare_;
    }
    double a, b, s;
    do {
      a = Uniform(-1.0, 1.0);
      b = Uniform(-1.0, 1.0);
      s = a * a + b * b;
    } while (s >= 1.0 || s == 0.0);
    const double f = std::sqrt(-2.0 * std::log(s) / s);
    spare_ = b * f;
    has_spare_ = true;
    return a * f;
  }
  Eigen::Vector3d Normal3(double sigma) {
    const double x = Normal(), y = Normal(), z = Normal();
    return sigma * Eigen::Vector3d(x, y, z);
  }

  // Poisson variate of mean `mean` >= 0: exact (Knuth's product of
  // uniforms) below 30, the normal approximation with continuity correction
  // above, where it is within 1% in every moment that matters for noise.
  double Poisson(double mean) {
    if (!(mean > 0)) return 0;
    if (mean < 30) {
      const double limit = std::exp(-mean);
      double product = Uniform();
      int k = 0;
      while (product > limit) {
        ++k;
        product *= Uniform();
      }
      return k;
    }
    const double x = std::floor(mean + std::sqrt(mean) * Normal() + 0.5);
    return x < 0 ? 0 : x;
  }

  // Uniform integer in [0, n), unbiased.
  uint64_t Below(uint64_t n) {
    const uint64_t limit =
        std::numeric_limits<uint64_t>::max() - std::numeric_limits<uint64_t>::max() % n;
    uint64_t r;
    do {
      r = engine_();
    } while (r >= limit);
    return r % n;
  }
  template <class T>
  void Shuffle(std::vector<T>* v) {
    for (size_t i = v->size(); i > 1; --i) std::swap((*v)[i - 1], (*v)[Below(i)]);
  }

 private:
  std::mt19937_64 engine_;
  bool has_spare_ = false;
  double spare_ = 0;
};

}  // namespace sepadj
