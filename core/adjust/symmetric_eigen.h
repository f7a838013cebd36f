// Eigen-decomposition of a small symmetric matrix by cyclic Jacobi
// rotations, in place: once sized (Resize), Compute allocates nothing.
//
// For the pseudo-inverses of the separate adjustment's near-singular
// similarity systems (7 unknowns, or 7 per weakly linked camera group),
// inside the real-time Solve. Eigen's SelfAdjointEigenSolver at dynamic
// size allocates a work vector on every call (HouseholderSequence::evalTo);
// at fixed size 7x7 it cost GCC -O3 about a seventh of
// separate_adjustment.cc's compile time. Jacobi is also the accurate choice
// here: its eigenvalues carry an absolute error of a few ulp of the
// matrix's norm, like the QR method's, and its eigenvectors are orthonormal
// to round-off.
#ifndef SEPADJ_CORE_ADJUST_SYMMETRIC_EIGEN_H_
#define SEPADJ_CORE_ADJUST_SYMMETRIC_EIGEN_H_

#include <Eigen/Core>

namespace sepadj {

class SymmetricEigen {
 public:
  // Sizes the workspace for n x n matrices.
  void Resize(int n);
  // Decomposes the symmetric matrix `a` (n x n as sized; its lower triangle
  // is read). false if `a` holds a non-finite number or the rotations did
  // not converge (neither happens to a finite symmetric matrix).
  bool Compute(const Eigen::Ref<const Eigen::MatrixXd>& a);
  // A = V diag(values) V^T; the values in no particular order, the vectors
  // (columns of V) orthonormal.
  const Eigen::VectorXd& values() const { return values_; }
  const Eigen::MatrixXd& vectors() const { return vectors_; }
  // x = A^+ b over the eigenvalues above cutoff_ratio times the largest
  // (the others' components are dropped); `x` may alias nothing.
  void PseudoSolve(const Eigen::Ref<const Eigen::VectorXd>& b, double cutoff_ratio,
                   Eigen::Ref<Eigen::VectorXd> x);

 private:
  Eigen::MatrixXd work_, vectors_;
  Eigen::VectorXd values_, coeff_;
};

}  // namespace sepadj

#endif  // SEPADJ_CORE_ADJUST_SYMMETRIC_EIGEN_H_
