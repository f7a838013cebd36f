#include "core/adjust/symmetric_eigen.h"

#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>
#include <Eigen/QR>
#include <algorithm>
#include <cmath>
#include <limits>
#include <random>
#include <vector>

#include "tests/support/allocation_counter.h"

namespace sepadj {
namespace {

constexpr double kEps = std::numeric_limits<double>::epsilon();

// A = Q diag(lambda) Q^T with a random orthogonal Q.
struct TestMatrix {
  Eigen::MatrixXd a;
  Eigen::VectorXd lambda;  // A's spectrum
};

TestMatrix RandomSymmetric(int n, const Eigen::VectorXd& lambda, std::mt19937_64& rng) {
  std::normal_distribution<double> normal;
  Eigen::MatrixXd g(n, n);
  for (int i = 0; i < n * n; ++i) g.data()[i] = normal(rng);
  const Eigen::MatrixXd q = Eigen::HouseholderQR<Eigen::MatrixXd>(g).householderQ();
  TestMatrix t;
  t.a = q * lambda.asDiagonal() * q.transpose();
  t.a = (0.5 * (t.a + t.a.transpose())).eval();
  t.lambda = lambda;
  return t;
}

// Spectra: condition 1 to 1e16, and exact rank deficiency (zeros), in
// random order.
Eigen::VectorXd Spectrum(int n, int kind, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(0, 1);
  Eigen::VectorXd l(n);
  for (int i = 0; i < n; ++i) {
    const double log_cond = kind == 0 ? 0.0 : kind == 1 ? 6.0 : 16.0;
    l[i] = std::pow(10.0, -log_cond * u(rng)) * (kind == 3 && i % 3 == 0 ? 0.0 : 1.0);
  }
  if (kind == 4) l[0] = -l[0];  // indefinite
  return l;
}

std::vector<double> Sorted(const Eigen::VectorXd& v) {
  std::vector<double> s(v.data(), v.data() + v.size());
  std::sort(s.begin(), s.end());
  return s;
}

TEST(SymmetricEigen, DecomposesAgainstEigenAndTheConstructedSpectrum) {
  std::mt19937_64 rng(11);
  int cases = 0;
  for (int n : {1, 2, 3, 7, 14, 21, 40}) {
    for (int kind = 0; kind < 5; ++kind) {
      for (int trial = 0; trial < 6; ++trial) {
        const TestMatrix t = RandomSymmetric(n, Spectrum(n, kind, rng), rng);
        SymmetricEigen eig;
        eig.Resize(n);
        ASSERT_TRUE(eig.Compute(t.a)) << n << " " << kind;
        const Eigen::MatrixXd& v = eig.vectors();
        const double norm = t.a.norm();
        const double tol = 20 * n * kEps * norm;
        // Orthonormal vectors, and A = V diag V^T.
        EXPECT_LE((v.transpose() * v - Eigen::MatrixXd::Identity(n, n)).cwiseAbs().maxCoeff(),
                  20 * n * kEps)
            << n << " " << kind;
        EXPECT_LE((v * eig.values().asDiagonal() * v.transpose() - t.a).norm(), tol)
            << n << " " << kind;
        // The same eigenvalues as Eigen's QR method and as the spectrum A
        // was made from (sorted: Jacobi leaves them in no order).
        const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> ref(t.a);
        const std::vector<double> mine = Sorted(eig.values()), theirs = Sorted(ref.eigenvalues()),
                                  truth = Sorted(t.lambda);
        for (int i = 0; i < n; ++i) {
          EXPECT_NEAR(mine[i], theirs[i], tol) << n << " " << kind << " " << i;
          EXPECT_NEAR(mine[i], truth[i], tol) << n << " " << kind << " " << i;
        }
        ++cases;
      }
    }
  }
  EXPECT_EQ(cases, 7 * 5 * 6);
}

// The use in the separate adjustment: x = A^+ b over the eigenvalues above
// 1e-10 of the largest, on systems whose spectrum is clearly on either side
// of the cutoff (kept ones within 1e-6 of the largest, dropped ones zero or
// below 1e-14 of it), against the same pseudo-inverse from Eigen's solver.
TEST(SymmetricEigen, PseudoSolveDropsTheNearNullSpace) {
  std::mt19937_64 rng(12);
  std::uniform_real_distribution<double> u(0, 1);
  std::normal_distribution<double> normal;
  for (int n : {7, 14, 21}) {
    for (int trial = 0; trial < 20; ++trial) {
      Eigen::VectorXd l(n);
      int dropped = 0;
      for (int i = 0; i < n; ++i) {
        const bool drop = i % 4 == 1;
        l[i] = drop ? (trial % 2 ? 0.0 : 1e-15 * u(rng)) : std::pow(10.0, -6 * u(rng));
        dropped += drop;
      }
      const TestMatrix t = RandomSymmetric(n, l, rng);
      Eigen::VectorXd b(n);
      for (int i = 0; i < n; ++i) b[i] = normal(rng);
      SymmetricEigen eig;
      eig.Resize(n);
      ASSERT_TRUE(eig.Compute(t.a));
      Eigen::VectorXd x(n);
      eig.PseudoSolve(b, 1e-10, x);

      const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> ref(t.a);
      const double cutoff = 1e-10 * ref.eigenvalues().maxCoeff();
      Eigen::VectorXd c = ref.eigenvectors().transpose() * b;
      int kept = 0;
      for (int i = 0; i < n; ++i) {
        kept += ref.eigenvalues()[i] > cutoff;
        c[i] = ref.eigenvalues()[i] > cutoff ? c[i] / ref.eigenvalues()[i] : 0.0;
      }
      const Eigen::VectorXd x_ref = ref.eigenvectors() * c;
      ASSERT_EQ(kept, n - dropped);
      // Kept eigenvalues within a condition of 1e6: the two agree to ~1e6
      // ulp; a dropped direction taken (1/1e-15) or a kept one dropped
      // would be off by orders of magnitude.
      EXPECT_LE((x - x_ref).norm(), 1e-8 * x_ref.norm()) << n << " " << trial;
      // x has no component in the null space the system leaves.
      for (int i = 0; i < n; ++i) {
        if (ref.eigenvalues()[i] > cutoff) continue;
        EXPECT_LE(std::abs(ref.eigenvectors().col(i).dot(x)), 1e-8 * x.norm()) << n << " " << i;
      }
    }
  }
}

TEST(SymmetricEigen, ReadsOnlyTheLowerTriangle) {
  std::mt19937_64 rng(13);
  const TestMatrix t = RandomSymmetric(7, Spectrum(7, 1, rng), rng);
  Eigen::MatrixXd lower_only = t.a;
  for (int c = 1; c < 7; ++c) {
    for (int r = 0; r < c; ++r) lower_only(r, c) = 1e6 * (r + 1);
  }
  SymmetricEigen a, b;
  a.Resize(7);
  b.Resize(7);
  ASSERT_TRUE(a.Compute(t.a));
  ASSERT_TRUE(b.Compute(lower_only));
  EXPECT_EQ(a.values(), b.values());
  EXPECT_EQ(a.vectors(), b.vectors());
}

TEST(SymmetricEigen, NonFiniteInputIsRefused) {
  for (double bad :
       {std::numeric_limits<double>::quiet_NaN(), std::numeric_limits<double>::infinity()}) {
    Eigen::MatrixXd a = Eigen::MatrixXd::Identity(7, 7);
    a(4, 2) = bad;
    SymmetricEigen eig;
    eig.Resize(7);
    EXPECT_FALSE(eig.Compute(a)) << bad;
  }
}

// In the real-time Solve: once sized, nothing is allocated, for a
// fixed-size 7x7 system (the global similarity's, as Solve passes it) as
// for a dynamic-size one.
TEST(SymmetricEigen, AllocatesNothingOnceSized) {
  std::mt19937_64 rng(14);
  const TestMatrix t = RandomSymmetric(7, Spectrum(7, 3, rng), rng);
  const Eigen::Matrix<double, 7, 7> fixed = t.a;
  const Eigen::Matrix<double, 7, 1> b = Eigen::Matrix<double, 7, 1>::Ones();
  Eigen::Matrix<double, 7, 1> x;
  Eigen::MatrixXd dynamic = t.a;
  Eigen::VectorXd bd = Eigen::VectorXd::Ones(7), xd(7);
  SymmetricEigen eig;
  eig.Resize(7);
  test_support::AllocationScope allocations;
  ASSERT_TRUE(eig.Compute(fixed));
  eig.PseudoSolve(b, 1e-10, x);
  ASSERT_TRUE(eig.Compute(dynamic));
  eig.PseudoSolve(bd, 1e-10, xd);
  EXPECT_EQ(allocations.count(), 0);
  EXPECT_LE((x - xd).norm(), 1e-12 * x.norm());
  EXPECT_GT(x.norm(), 0);
}

}  // namespace
}  // namespace sepadj
