// Eigen-decomposition of a small symmetric matrix by cyclic Jacobi
// rotations, in place: once sized (Resize), Compute allocates nothing.
//
// For the pseudo-inverse of the separate adjustment's near-singular
// similarity system (7 unknowns), inside the real-time Solve. Eigen's
// SelfAdjointEigenSolver at fixed size 7x7 cost GCC -O3 a fifth or more
// of separate_adjustment.cc's compile time; at dynamic size it allocates a
// work vector on every call (HouseholderSequence::evalTo). Jacobi is
// accurate here (eigenvalues to a few ulp of the matrix's norm, like the
// QR method's; orthonormal vectors to round-off) but its cost grows as
// ~6 n^3 per sweep: 3.9 us against Eigen's 2.7 at n = 7, 92 against 16 at
// 21, 13.8 ms against 0.65 at 112 (-O3, x86-64-v3). So the groups' system
// (7 per group, up to 112) keeps Eigen's solver.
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
  // x = A^+ b (PseudoInverseSolve below with this decomposition).
  void PseudoSolve(const Eigen::Ref<const Eigen::VectorXd>& b, double cutoff_ratio,
                   Eigen::Ref<Eigen::VectorXd> x);

 private:
  Eigen::MatrixXd work_, vectors_;
  Eigen::VectorXd values_, coeff_;
};

// x = V diag(1 / lambda) V^T b over the eigenvalues lambda above
// cutoff_ratio times the largest (the other directions' components are
// dropped): the pseudo-inverse of A = V diag(lambda) V^T applied to b.
// `coeff` (sized as b) is work space; `x` may be `b`, not `coeff`.
void PseudoInverseSolve(const Eigen::Ref<const Eigen::MatrixXd>& vectors,
                        const Eigen::Ref<const Eigen::VectorXd>& values,
                        const Eigen::Ref<const Eigen::VectorXd>& b, double cutoff_ratio,
                        Eigen::Ref<Eigen::VectorXd> coeff, Eigen::Ref<Eigen::VectorXd> x);

}  // namespace sepadj

#endif  // SEPADJ_CORE_ADJUST_SYMMETRIC_EIGEN_H_
