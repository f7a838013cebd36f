#include "core/adjust/symmetric_eigen.h"

#include <cmath>
#include <limits>

namespace sepadj {

void SymmetricEigen::Resize(int n) {
  work_.setZero(n, n);
  vectors_.setIdentity(n, n);
  values_.setZero(n);
  coeff_.setZero(n);
}

bool SymmetricEigen::Compute(const Eigen::Ref<const Eigen::MatrixXd>& a) {
  const int n = static_cast<int>(work_.rows());
  work_.triangularView<Eigen::Lower>() = a.triangularView<Eigen::Lower>();
  for (int q = 1; q < n; ++q) {
    for (int p = 0; p < q; ++p) work_(p, q) = work_(q, p);
  }
  vectors_.setIdentity();
  if (!work_.allFinite()) return false;
  const double norm2 = work_.squaredNorm();
  // Off-diagonal mass below (eps ||A||)^2: the diagonal is then the
  // eigenvalues to within round-off of ||A||. Cyclic Jacobi converges
  // quadratically; a 7x7 takes 5-8 sweeps.
  const double eps = std::numeric_limits<double>::epsilon();
  const double target = eps * eps * norm2;
  bool converged = false;
  for (int sweep = 0;; ++sweep) {
    double off = 0;
    for (int q = 1; q < n; ++q) {
      for (int p = 0; p < q; ++p) off += work_(p, q) * work_(p, q);
    }
    converged = off <= target;
    if (converged || sweep == 50) break;
    for (int q = 1; q < n; ++q) {
      for (int p = 0; p < q; ++p) {
        const double apq = work_(p, q);
        if (apq == 0) continue;
        // The rotation J (c at (p,p) and (q,q), s at (p,q), -s at (q,p))
        // that zeroes A(p,q) in J^T A J (Golub & Van Loan, sym.schur2),
        // with the smaller of the two angles.
        const double tau = (work_(q, q) - work_(p, p)) / (2.0 * apq);
        const double t = (tau >= 0 ? 1.0 : -1.0) / (std::abs(tau) + std::sqrt(1.0 + tau * tau));
        const double c = 1.0 / std::sqrt(1.0 + t * t), s = t * c;
        for (int k = 0; k < n; ++k) {  // A J
          const double kp = work_(k, p), kq = work_(k, q);
          work_(k, p) = c * kp - s * kq;
          work_(k, q) = s * kp + c * kq;
        }
        for (int k = 0; k < n; ++k) {  // J^T (A J)
          const double pk = work_(p, k), qk = work_(q, k);
          work_(p, k) = c * pk - s * qk;
          work_(q, k) = s * pk + c * qk;
        }
        work_(p, q) = work_(q, p) = 0.0;
        for (int k = 0; k < n; ++k) {  // V J
          const double kp = vectors_(k, p), kq = vectors_(k, q);
          vectors_(k, p) = c * kp - s * kq;
          vectors_(k, q) = s * kp + c * kq;
        }
      }
    }
  }
  values_ = work_.diagonal();
  return converged;
}

void SymmetricEigen::PseudoSolve(const Eigen::Ref<const Eigen::VectorXd>& b, double cutoff_ratio,
                                 Eigen::Ref<Eigen::VectorXd> x) {
  PseudoInverseSolve(vectors_, values_, b, cutoff_ratio, coeff_, x);
}

void PseudoInverseSolve(const Eigen::Ref<const Eigen::MatrixXd>& vectors,
                        const Eigen::Ref<const Eigen::VectorXd>& values,
                        const Eigen::Ref<const Eigen::VectorXd>& b, double cutoff_ratio,
                        Eigen::Ref<Eigen::VectorXd> coeff, Eigen::Ref<Eigen::VectorXd> x) {
  const double cutoff = cutoff_ratio * values.maxCoeff();
  coeff.noalias() = vectors.transpose() * b;
  for (int q = 0; q < coeff.size(); ++q) {
    coeff[q] = values[q] > cutoff ? coeff[q] / values[q] : 0.0;
  }
  x.noalias() = vectors * coeff;
}

}  // namespace sepadj
