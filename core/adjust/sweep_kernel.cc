#include "core/adjust/sweep_kernel.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <numeric>
#if (defined(__AVX2__) || defined(__AVX512F__)) && !defined(SEPADJ_COUNT_OPS)
#include <immintrin.h>
#endif

namespace sepadj::sweep {

namespace {

#define SEPADJ_INLINE inline __attribute__((always_inline))

// --- A minimal SIMD vocabulary ------------------------------------------------
// V: kLanes doubles; M: a lane mask. Fma(a, b, c) = a * b + c, Fnma = c - a * b
// (fused: FMAs are part of the kernels' rounding, see the header), Fms = a * b - c.

#if defined(SEPADJ_COUNT_OPS)
}  // namespace
OpCounts& Ops() {
  static OpCounts counts;
  return counts;
}
namespace {
struct V {
  double v[kLanes];
};
struct M {
  bool m[kLanes];
};
template <class F>
SEPADJ_INLINE V Map(long* counter, F f) {
  ++*counter;
  V r;
  for (int l = 0; l < kLanes; ++l) r.v[l] = f(l);
  return r;
}
SEPADJ_INLINE V Load(const double* p) {
  return Map(&Ops().load, [&](int l) { return p[l]; });
}
SEPADJ_INLINE void Store(double* p, V a) {
  ++Ops().store;
  for (int l = 0; l < kLanes; ++l) p[l] = a.v[l];
}
SEPADJ_INLINE V Set(double x) {
  return Map(&Ops().broadcast, [&](int) { return x; });
}
SEPADJ_INLINE V Zero() { return Set(0.0); }
SEPADJ_INLINE V operator+(V a, V b) {
  return Map(&Ops().add, [&](int l) { return a.v[l] + b.v[l]; });
}
SEPADJ_INLINE V operator-(V a, V b) {
  return Map(&Ops().add, [&](int l) { return a.v[l] - b.v[l]; });
}
SEPADJ_INLINE V operator*(V a, V b) {
  return Map(&Ops().mul, [&](int l) { return a.v[l] * b.v[l]; });
}
SEPADJ_INLINE V operator/(V a, V b) {
  return Map(&Ops().div, [&](int l) { return a.v[l] / b.v[l]; });
}
SEPADJ_INLINE V operator-(V a) {
  return Map(&Ops().add, [&](int l) { return -a.v[l]; });
}
SEPADJ_INLINE V Fma(V a, V b, V c) {
  return Map(&Ops().fma, [&](int l) { return std::fma(a.v[l], b.v[l], c.v[l]); });
}
SEPADJ_INLINE V Fnma(V a, V b, V c) {
  return Map(&Ops().fma, [&](int l) { return std::fma(-a.v[l], b.v[l], c.v[l]); });
}
SEPADJ_INLINE V Fms(V a, V b, V c) {
  return Map(&Ops().fma, [&](int l) { return std::fma(a.v[l], b.v[l], -c.v[l]); });
}
SEPADJ_INLINE V Sqrt(V a) {
  return Map(&Ops().sqrt, [&](int l) { return std::sqrt(a.v[l]); });
}
SEPADJ_INLINE V Abs(V a) {
  return Map(&Ops().other, [&](int l) { return std::abs(a.v[l]); });
}
SEPADJ_INLINE V Max(V a, V b) {
  return Map(&Ops().other, [&](int l) { return std::max(a.v[l], b.v[l]); });
}
SEPADJ_INLINE M Compare(V a, V b, bool greater) {
  ++Ops().other;
  M r;
  for (int l = 0; l < kLanes; ++l) r.m[l] = greater ? a.v[l] > b.v[l] : a.v[l] < b.v[l];
  return r;
}
SEPADJ_INLINE M operator>(V a, V b) { return Compare(a, b, true); }
SEPADJ_INLINE M operator<(V a, V b) { return Compare(a, b, false); }
SEPADJ_INLINE M operator&(M a, M b) {
  M r;
  for (int l = 0; l < kLanes; ++l) r.m[l] = a.m[l] && b.m[l];
  return r;
}
SEPADJ_INLINE M AndNot(M a, M b) {
  M r;
  for (int l = 0; l < kLanes; ++l) r.m[l] = a.m[l] && !b.m[l];
  return r;
}
SEPADJ_INLINE M FromBits(LaneBits bits) {
  M r;
  for (int l = 0; l < kLanes; ++l) r.m[l] = (bits >> l) & 1u;
  return r;
}
SEPADJ_INLINE LaneBits ToBits(M m) {
  LaneBits bits = 0;
  for (int l = 0; l < kLanes; ++l) bits |= m.m[l] ? 1u << l : 0u;
  return bits;
}
SEPADJ_INLINE V Select(M m, V a, V b) {
  return Map(&Ops().other, [&](int l) { return m.m[l] ? a.v[l] : b.v[l]; });
}
SEPADJ_INLINE double Sum(V a) {
  ++Ops().other;
  double s = 0;
  for (int l = 0; l < kLanes; ++l) s += a.v[l];
  return s;
}
SEPADJ_INLINE double MaxLane(V a) {
  ++Ops().other;
  double s = a.v[0];
  for (int l = 1; l < kLanes; ++l) s = std::max(s, a.v[l]);
  return s;
}
#elif defined(__AVX512F__) && !defined(SEPADJ_YMM)
struct V {
  __m512d v;
};
struct M {
  __mmask8 m;
};
SEPADJ_INLINE V Load(const double* p) { return {_mm512_loadu_pd(p)}; }
SEPADJ_INLINE void Store(double* p, V a) { _mm512_storeu_pd(p, a.v); }
SEPADJ_INLINE V Set(double x) { return {_mm512_set1_pd(x)}; }
SEPADJ_INLINE V Zero() { return {_mm512_setzero_pd()}; }
SEPADJ_INLINE V operator+(V a, V b) { return {_mm512_add_pd(a.v, b.v)}; }
SEPADJ_INLINE V operator-(V a, V b) { return {_mm512_sub_pd(a.v, b.v)}; }
SEPADJ_INLINE V operator*(V a, V b) { return {_mm512_mul_pd(a.v, b.v)}; }
SEPADJ_INLINE V operator/(V a, V b) { return {_mm512_div_pd(a.v, b.v)}; }
SEPADJ_INLINE V operator-(V a) { return {_mm512_xor_pd(a.v, _mm512_set1_pd(-0.0))}; }
SEPADJ_INLINE V Fma(V a, V b, V c) { return {_mm512_fmadd_pd(a.v, b.v, c.v)}; }
SEPADJ_INLINE V Fnma(V a, V b, V c) { return {_mm512_fnmadd_pd(a.v, b.v, c.v)}; }
SEPADJ_INLINE V Fms(V a, V b, V c) { return {_mm512_fmsub_pd(a.v, b.v, c.v)}; }
SEPADJ_INLINE V Sqrt(V a) { return {_mm512_sqrt_pd(a.v)}; }
SEPADJ_INLINE V Abs(V a) { return {_mm512_abs_pd(a.v)}; }
SEPADJ_INLINE V Max(V a, V b) { return {_mm512_max_pd(a.v, b.v)}; }
SEPADJ_INLINE M operator>(V a, V b) { return {_mm512_cmp_pd_mask(a.v, b.v, _CMP_GT_OQ)}; }
SEPADJ_INLINE M operator<(V a, V b) { return {_mm512_cmp_pd_mask(a.v, b.v, _CMP_LT_OQ)}; }
SEPADJ_INLINE M operator&(M a, M b) { return {static_cast<__mmask8>(a.m & b.m)}; }
SEPADJ_INLINE M AndNot(M a, M b) { return {static_cast<__mmask8>(a.m & ~b.m)}; }  // a & ~b
SEPADJ_INLINE M FromBits(LaneBits bits) { return {static_cast<__mmask8>(bits)}; }
SEPADJ_INLINE LaneBits ToBits(M m) { return m.m; }
SEPADJ_INLINE V Select(M m, V a, V b) { return {_mm512_mask_blend_pd(m.m, b.v, a.v)}; }
SEPADJ_INLINE double Sum(V a) { return _mm512_reduce_add_pd(a.v); }
SEPADJ_INLINE double MaxLane(V a) { return _mm512_reduce_max_pd(a.v); }
#elif defined(__AVX2__) && defined(__FMA__)
struct V {
  __m256d v;
};
struct M {
  __m256d m;
};
SEPADJ_INLINE V Load(const double* p) { return {_mm256_loadu_pd(p)}; }
SEPADJ_INLINE void Store(double* p, V a) { _mm256_storeu_pd(p, a.v); }
SEPADJ_INLINE V Set(double x) { return {_mm256_set1_pd(x)}; }
SEPADJ_INLINE V Zero() { return {_mm256_setzero_pd()}; }
SEPADJ_INLINE V operator+(V a, V b) { return {_mm256_add_pd(a.v, b.v)}; }
SEPADJ_INLINE V operator-(V a, V b) { return {_mm256_sub_pd(a.v, b.v)}; }
SEPADJ_INLINE V operator*(V a, V b) { return {_mm256_mul_pd(a.v, b.v)}; }
SEPADJ_INLINE V operator/(V a, V b) { return {_mm256_div_pd(a.v, b.v)}; }
SEPADJ_INLINE V operator-(V a) { return {_mm256_xor_pd(a.v, _mm256_set1_pd(-0.0))}; }
SEPADJ_INLINE V Fma(V a, V b, V c) { return {_mm256_fmadd_pd(a.v, b.v, c.v)}; }
SEPADJ_INLINE V Fnma(V a, V b, V c) { return {_mm256_fnmadd_pd(a.v, b.v, c.v)}; }
SEPADJ_INLINE V Fms(V a, V b, V c) { return {_mm256_fmsub_pd(a.v, b.v, c.v)}; }
SEPADJ_INLINE V Sqrt(V a) { return {_mm256_sqrt_pd(a.v)}; }
SEPADJ_INLINE V Abs(V a) { return {_mm256_andnot_pd(_mm256_set1_pd(-0.0), a.v)}; }
SEPADJ_INLINE V Max(V a, V b) { return {_mm256_max_pd(a.v, b.v)}; }
SEPADJ_INLINE M operator>(V a, V b) { return {_mm256_cmp_pd(a.v, b.v, _CMP_GT_OQ)}; }
SEPADJ_INLINE M operator<(V a, V b) { return {_mm256_cmp_pd(a.v, b.v, _CMP_LT_OQ)}; }
SEPADJ_INLINE M operator&(M a, M b) { return {_mm256_and_pd(a.m, b.m)}; }
SEPADJ_INLINE M AndNot(M a, M b) { return {_mm256_andnot_pd(b.m, a.m)}; }
SEPADJ_INLINE M FromBits(LaneBits bits) {
  const __m256i sel = _mm256_setr_epi64x(1, 2, 4, 8);
  const __m256i b = _mm256_and_si256(_mm256_set1_epi64x(bits), sel);
  return {_mm256_castsi256_pd(_mm256_cmpeq_epi64(b, sel))};
}
SEPADJ_INLINE LaneBits ToBits(M m) { return static_cast<LaneBits>(_mm256_movemask_pd(m.m)); }
SEPADJ_INLINE V Select(M m, V a, V b) { return {_mm256_blendv_pd(b.v, a.v, m.m)}; }
SEPADJ_INLINE double Sum(V a) {
  const __m128d lo = _mm256_castpd256_pd128(a.v), hi = _mm256_extractf128_pd(a.v, 1);
  const __m128d s = _mm_add_pd(lo, hi);
  return _mm_cvtsd_f64(_mm_add_sd(s, _mm_unpackhi_pd(s, s)));
}
SEPADJ_INLINE double MaxLane(V a) {
  const __m128d lo = _mm256_castpd256_pd128(a.v), hi = _mm256_extractf128_pd(a.v, 1);
  const __m128d s = _mm_max_pd(lo, hi);
  return _mm_cvtsd_f64(_mm_max_sd(s, _mm_unpackhi_pd(s, s)));
}
#else
struct V {
  double v;
};
struct M {
  bool m;
};
SEPADJ_INLINE V Load(const double* p) { return {*p}; }
SEPADJ_INLINE void Store(double* p, V a) { *p = a.v; }
SEPADJ_INLINE V Set(double x) { return {x}; }
SEPADJ_INLINE V Zero() { return {0.0}; }
SEPADJ_INLINE V operator+(V a, V b) { return {a.v + b.v}; }
SEPADJ_INLINE V operator-(V a, V b) { return {a.v - b.v}; }
SEPADJ_INLINE V operator*(V a, V b) { return {a.v * b.v}; }
SEPADJ_INLINE V operator/(V a, V b) { return {a.v / b.v}; }
SEPADJ_INLINE V operator-(V a) { return {-a.v}; }
SEPADJ_INLINE V Fma(V a, V b, V c) { return {a.v * b.v + c.v}; }
SEPADJ_INLINE V Fnma(V a, V b, V c) { return {c.v - a.v * b.v}; }
SEPADJ_INLINE V Fms(V a, V b, V c) { return {a.v * b.v - c.v}; }
SEPADJ_INLINE V Sqrt(V a) { return {std::sqrt(a.v)}; }
SEPADJ_INLINE V Abs(V a) { return {std::abs(a.v)}; }
SEPADJ_INLINE V Max(V a, V b) { return {a.v > b.v ? a.v : b.v}; }
SEPADJ_INLINE M operator>(V a, V b) { return {a.v > b.v}; }
SEPADJ_INLINE M operator<(V a, V b) { return {a.v < b.v}; }
SEPADJ_INLINE M operator&(M a, M b) { return {a.m && b.m}; }
SEPADJ_INLINE M AndNot(M a, M b) { return {a.m && !b.m}; }
SEPADJ_INLINE M FromBits(LaneBits bits) { return {(bits & 1u) != 0}; }
SEPADJ_INLINE LaneBits ToBits(M m) { return m.m ? 1u : 0u; }
SEPADJ_INLINE V Select(M m, V a, V b) { return m.m ? a : b; }
SEPADJ_INLINE double Sum(V a) { return a.v; }
SEPADJ_INLINE double MaxLane(V a) { return a.v; }
#endif

constexpr int W = kLanes;

SEPADJ_INLINE V Bcast(const double* p) { return Set(*p); }

// Lane c of the result: the sum of the lanes of v[c] (kLanes vectors).
SEPADJ_INLINE V SumsOfLanes(const V* v) {
#if defined(SEPADJ_COUNT_OPS)
  Ops().add += 7;  // the AVX-512 build: 4 + 2 + 1 adds (and 14 shuffles)
  Ops().other += 14;
  V r;
  for (int c = 0; c < kLanes; ++c) {
    r.v[c] = 0;
    for (int l = 0; l < kLanes; ++l) r.v[c] += v[c].v[l];
  }
  return r;
#elif defined(__AVX512F__) && !defined(SEPADJ_YMM)
  __m512d a[4], b[2];
  for (int k = 0; k < 4; ++k) {
    a[k] = _mm512_add_pd(_mm512_unpacklo_pd(v[2 * k].v, v[2 * k + 1].v),
                         _mm512_unpackhi_pd(v[2 * k].v, v[2 * k + 1].v));
  }
  for (int k = 0; k < 2; ++k) {
    b[k] = _mm512_add_pd(_mm512_shuffle_f64x2(a[2 * k], a[2 * k + 1], _MM_SHUFFLE(2, 0, 2, 0)),
                         _mm512_shuffle_f64x2(a[2 * k], a[2 * k + 1], _MM_SHUFFLE(3, 1, 3, 1)));
  }
  return {_mm512_add_pd(_mm512_shuffle_f64x2(b[0], b[1], _MM_SHUFFLE(2, 0, 2, 0)),
                        _mm512_shuffle_f64x2(b[0], b[1], _MM_SHUFFLE(3, 1, 3, 1)))};
#elif defined(__AVX2__) && defined(__FMA__)
  const __m256d t0 = _mm256_hadd_pd(v[0].v, v[1].v), t1 = _mm256_hadd_pd(v[2].v, v[3].v);
  return {
      _mm256_add_pd(_mm256_permute2f128_pd(t0, t1, 0x20), _mm256_permute2f128_pd(t0, t1, 0x31))};
#else
  return v[0];
#endif
}
SEPADJ_INLINE M Finite(V a) { return Abs(a) < Set(std::numeric_limits<double>::infinity()); }

// --- Camera kernels -------------------------------------------------------------
// Every row of the normal equations is scaled by 1 / sigma: the kernels work
// with r' = r / sigma and d r' / d X_cam, so that no weight multiplies a
// Jacobian (phi is |r'|^2, N = J'^T J'). A slot holds (f_u, f_v, s_u, s_v),
// s = 1 / sigma and f as the kind needs it (LoadValues):
//   kPinhole          f = s o, with r = a (X/Z, Y/Z) + o
//   kOpenCv           f = s (u - c_x, v - c_y)
//   kOpenCvAdjusted   f = (u, v)
//   kPhotogrammetric  f = (u, v)
// Meaning of CameraParams::k per kind (derived factors, so that the kernel
// does no scalar arithmetic):
namespace ocv {  // opencv, as internal::OpenCvResidual
enum : int {
  kMinusFx,
  kMinusFy,
  kCx,
  kCy,
  kK1,
  kK2,
  kK3,
  kP1,
  kP2,
  k2K1,
  k4K2,
  k6K3,
  k2P1,
  k2P2,
  k4P1,
  k4P2
};
}
namespace pin {
enum : int { kAu, kAv };
}
namespace pgm {  // photogrammetric, as internal::PhotogrammetricResidual
enum : int {
  kSx,
  kSy,
  kIsx,
  kIsy,
  kC,
  kXp,
  kYp,
  kK1,
  kK2,
  kK3,
  kP1,
  kP2,
  kB1,
  kB2,
  k2P1,
  k2P2,
  kMinusC
};
}

// The scaled residual of kLanes observations and its derivative with
// respect to the point in the camera frame, in the factored form all kinds
// share:
//   d r' / d X_cam = [[a00, a01], [a10, a11]] * [[1, 0, -x], [0, 1, -y]]
// with (x, y) = (X/Z, Y/Z), the 1/Z and 1/sigma folded into a; kDiagonal
// kinds have a01 = a10 = 0.
struct Projected {
  V ru, rv, a00, a01, a10, a11, x, y;
};

template <CameraKind K>
constexpr bool kDiagonal = K == CameraKind::kPinhole || K == CameraKind::kPhotogrammetric;

template <CameraKind K>
SEPADJ_INLINE void Project(const CameraParams& c, const double* slot, V xc, V yc, V iz, V su, V sv,
                           Projected* p) {
  const double* k = c.k;
  const V x = xc * iz, y = yc * iz;
  p->x = x;
  p->y = y;
  if constexpr (K == CameraKind::kPinhole) {
    const V cu = su * Bcast(k + pin::kAu), cv = sv * Bcast(k + pin::kAv);
    p->ru = Fma(cu, x, Load(slot));
    p->rv = Fma(cv, y, Load(slot + W));
    p->a00 = cu * iz;
    p->a11 = cv * iz;
  } else if constexpr (K == CameraKind::kOpenCv || K == CameraKind::kOpenCvAdjusted) {
    using namespace ocv;
    // The reference's polynomial, refactored with t = p1 y + p2 x:
    //   xd = x (radial + 2t) + p2 r2,  yd = y (radial + 2t) + p1 r2
    //   d xd / dx = radial + 2t + 2 radial' x^2 + 4 p2 x, and so on,
    // with radial' = d radial / d r2.
    const V xx = x * x, yy = y * y, xy = x * y, r2 = xx + yy;
    const V radial =
        Fma(r2, Fma(r2, Fma(r2, Bcast(k + kK3), Bcast(k + kK2)), Bcast(k + kK1)), Set(1.0));
    const V t = Fma(Bcast(k + kP1), y, Bcast(k + kP2) * x);
    const V sr = radial + (t + t);
    const V xd = Fma(x, sr, Bcast(k + kP2) * r2);
    const V yd = Fma(y, sr, Bcast(k + kP1) * r2);
    const V ncu = su * Bcast(k + kMinusFx), ncv = sv * Bcast(k + kMinusFy);
    V fu, fv;
    if constexpr (K == CameraKind::kOpenCv) {
      fu = Load(slot), fv = Load(slot + W);
    } else {
      fu = su * (Load(slot) - Bcast(k + kCx)), fv = sv * (Load(slot + W) - Bcast(k + kCy));
    }
    p->ru = Fma(ncu, xd, fu);
    p->rv = Fma(ncv, yd, fv);
    const V q = Fma(r2, Fma(Bcast(k + k6K3), r2, Bcast(k + k4K2)), Bcast(k + k2K1));
    const V dxd_dx = Fma(q, xx, Fma(Bcast(k + k4P2), x, sr));
    const V dyd_dy = Fma(q, yy, Fma(Bcast(k + k4P1), y, sr));
    const V dxd_dy = Fma(q, xy, Fma(Bcast(k + k2P1), x, Bcast(k + k2P2) * y));
    const V nczu = ncu * iz, nczv = ncv * iz;
    p->a00 = nczu * dxd_dx;
    p->a01 = nczu * dxd_dy;
    p->a10 = nczv * dxd_dy;
    p->a11 = nczv * dyd_dy;
  } else {
    using namespace pgm;
    // Measured image coordinates (y up, relative to the principal point) and
    // the model's correction, from (u, v) only.
    const V mx = Load(slot) * Bcast(k + kSx) - Bcast(k + kXp);
    const V my = Bcast(k + kYp) - Load(slot + W) * Bcast(k + kSy);
    const V xx = mx * mx, yy = my * my, xy = mx * my, r2 = xx + yy;
    const V kr = r2 * Fma(r2, Fma(r2, Bcast(k + kK3), Bcast(k + kK2)), Bcast(k + kK1));
    const V dx = Fma(mx, kr,
                     Fma(Bcast(k + kP1), r2 + xx + xx,
                         Fma(Bcast(k + k2P2), xy, Fma(Bcast(k + kB1), mx, Bcast(k + kB2) * my))));
    const V dy = Fma(my, kr, Fma(Bcast(k + k2P1), xy, Bcast(k + kP2) * (r2 + yy + yy)));
    // -c Xi/Zi = c x and -c Yi/Zi = -c y in the OpenCV camera frame.
    const V gu = su * Bcast(k + kIsx), gv = sv * Bcast(k + kIsy);
    const V c = Bcast(k + kC);
    p->ru = gu * Fms(c, x, mx + dx);
    p->rv = -(gv * Fma(c, y, my + dy));
    p->a00 = gu * c * iz;
    p->a11 = gv * Bcast(k + kMinusC) * iz;
  }
}

// Intersection accumulators of one group (kLanes points), of the scaled rows.
struct PointSums {
  V u00, u01, u02, u11, u12, u22, b0, b1, b2, phi;
};

SEPADJ_INLINE void ToCamera(const CameraParams& c, V x, V y, V z, V* xc, V* yc, V* zc) {
  const double* r = c.r;
  *xc = Fma(Bcast(r + 0), x, Fma(Bcast(r + 1), y, Fma(Bcast(r + 2), z, Bcast(c.t + 0))));
  *yc = Fma(Bcast(r + 3), x, Fma(Bcast(r + 4), y, Fma(Bcast(r + 5), z, Bcast(c.t + 1))));
  *zc = Fma(Bcast(r + 6), x, Fma(Bcast(r + 7), y, Fma(Bcast(r + 8), z, Bcast(c.t + 2))));
}

// The camera-frame point and the row scales of a slot. Lanes outside `m`
// (no observation, dropped, behind the camera, flagged point) get zero
// scale and, when the slot has any (kSanitize), the point (0, 0, 1), so that
// every lane's arithmetic stays finite: zero times a finite number is zero.
// (Their residual, which holds a scaled offset, is zeroed by the caller.)
template <bool kSanitize>
SEPADJ_INLINE void Lanes(M m, const double* slot, V* xc, V* yc, V* zc, V* su, V* sv) {
  *su = Load(slot + 2 * W);
  *sv = Load(slot + 3 * W);
  if constexpr (kSanitize) {
    const V zero = Zero();
    *xc = Select(m, *xc, zero);
    *yc = Select(m, *yc, zero);
    *zc = Select(m, *zc, Set(1.0));
    *su = Select(m, *su, zero);
    *sv = Select(m, *sv, zero);
  }
}

// First half of a slot: residuals at the current point (phi, kept for the
// solution) and the intersection's normal equations, A' = d r' / d X_world.
template <CameraKind K, bool kSanitize>
SEPADJ_INLINE void IntersectBody(const CameraParams& c, const double* slot, double* residual, M m,
                                 V xc, V yc, V zc, PointSums* s) {
  V su, sv;
  Lanes<kSanitize>(m, slot, &xc, &yc, &zc, &su, &sv);
  const V iz = Set(1.0) / zc;
  Projected p;
  Project<K>(c, slot, xc, yc, iz, su, sv, &p);
  if constexpr (kSanitize) {  // the offsets f are scaled already: r' = f there
    p.ru = Select(m, p.ru, Zero());
    p.rv = Select(m, p.rv, Zero());
  }
  Store(residual, p.ru);
  Store(residual + W, p.rv);
  s->phi = Fma(p.ru, p.ru, Fma(p.rv, p.rv, s->phi));
  // A' = a * [R0 - x R2; R1 - y R2].
  const double* r = c.r;
  const V q00 = Fnma(p.x, Bcast(r + 6), Bcast(r + 0));
  const V q01 = Fnma(p.x, Bcast(r + 7), Bcast(r + 1));
  const V q02 = Fnma(p.x, Bcast(r + 8), Bcast(r + 2));
  const V q10 = Fnma(p.y, Bcast(r + 6), Bcast(r + 3));
  const V q11 = Fnma(p.y, Bcast(r + 7), Bcast(r + 4));
  const V q12 = Fnma(p.y, Bcast(r + 8), Bcast(r + 5));
  V au0, au1, au2, av0, av1, av2;
  if constexpr (kDiagonal<K>) {
    au0 = p.a00 * q00, au1 = p.a00 * q01, au2 = p.a00 * q02;
    av0 = p.a11 * q10, av1 = p.a11 * q11, av2 = p.a11 * q12;
  } else {
    au0 = Fma(p.a00, q00, p.a01 * q10), au1 = Fma(p.a00, q01, p.a01 * q11),
    au2 = Fma(p.a00, q02, p.a01 * q12);
    av0 = Fma(p.a10, q00, p.a11 * q10), av1 = Fma(p.a10, q01, p.a11 * q11),
    av2 = Fma(p.a10, q02, p.a11 * q12);
  }
  s->u00 = Fma(au0, au0, Fma(av0, av0, s->u00));
  s->u01 = Fma(au0, au1, Fma(av0, av1, s->u01));
  s->u02 = Fma(au0, au2, Fma(av0, av2, s->u02));
  s->u11 = Fma(au1, au1, Fma(av1, av1, s->u11));
  s->u12 = Fma(au1, au2, Fma(av1, av2, s->u12));
  s->u22 = Fma(au2, au2, Fma(av2, av2, s->u22));
  s->b0 = Fma(au0, p.ru, Fma(av0, p.rv, s->b0));
  s->b1 = Fma(au1, p.ru, Fma(av1, p.rv, s->b1));
  s->b2 = Fma(au2, p.ru, Fma(av2, p.rv, s->b2));
}

// Forces v into a register: keeps the compiler from folding an accumulator's
// load into its FMA as the addend, which costs a register copy per entry.
SEPADJ_INLINE V InRegister(V v) {
#if defined(__AVX2__) && !defined(SEPADJ_COUNT_OPS)
  asm("" : "+v"(v.v));
#endif
  return v;
}

// Adds the rank-2 update of the scaled rows ju, jv to the 6x6 accumulators
// in memory; entry kSkipU of ju and kSkipV of jv are zero (-1: none).
template <int kSkipU, int kSkipV>
SEPADJ_INLINE void AddRows(const V (&ju)[6], const V (&jv)[6], V ru, V rv, double* acc) {
  int e = 0;
#pragma GCC unroll 6
  for (int p = 0; p < 6; ++p) {
#pragma GCC unroll 6
    for (int q = p; q < 6; ++q, ++e) {
      const bool u = p != kSkipU && q != kSkipU, v = p != kSkipV && q != kSkipV;
      if (!u && !v) continue;
      V a = InRegister(Load(acc + e * W));
      if (v) a = Fma(jv[p], jv[q], a);
      if (u) a = Fma(ju[p], ju[q], a);
      Store(acc + e * W, a);
    }
  }
#pragma GCC unroll 6
  for (int p = 0; p < 6; ++p) {
    const bool u = p != kSkipU, v = p != kSkipV;
    if (!u && !v) continue;
    V a = InRegister(Load(acc + (21 + p) * W));
    if (v) a = Fma(jv[p], rv, a);
    if (u) a = Fma(ju[p], ru, a);
    Store(acc + (21 + p) * W, a);
  }
}

// Second half of a slot: the resection terms at the new point, d X_cam /
// d dw = -[X_cam]_x and d X_cam / d dt = I, so a Jacobian row is
// [X_cam x d_r, d_r] with d_r the row of d r' / d X_cam.
template <CameraKind K>
SEPADJ_INLINE void AccumulateResection(const Projected& p, V xc, V yc, V zc, double* acc) {
  if constexpr (kDiagonal<K>) {
    const V du2 = -(p.a00 * p.x), dv2 = -(p.a11 * p.y), zero = Zero();
    const V ju[6] = {yc * du2, Fnma(xc, du2, zc * p.a00), -(yc * p.a00), p.a00, zero, du2};
    const V jv[6] = {Fnma(zc, p.a11, yc * dv2), -(xc * dv2), xc * p.a11, zero, p.a11, dv2};
    AddRows<4, 3>(ju, jv, p.ru, p.rv, acc);
  } else {
    const V du2 = -Fma(p.a00, p.x, p.a01 * p.y), dv2 = -Fma(p.a10, p.x, p.a11 * p.y);
    const V ju[6] = {Fnma(zc, p.a01, yc * du2),
                     Fnma(xc, du2, zc * p.a00),
                     Fnma(yc, p.a00, xc * p.a01),
                     p.a00,
                     p.a01,
                     du2};
    const V jv[6] = {Fnma(zc, p.a11, yc * dv2),
                     Fnma(xc, dv2, zc * p.a10),
                     Fnma(yc, p.a10, xc * p.a11),
                     p.a10,
                     p.a11,
                     dv2};
    AddRows<-1, -1>(ju, jv, p.ru, p.rv, acc);
  }
}

template <CameraKind K, bool kSanitize>
SEPADJ_INLINE void ResectBody(const CameraParams& c, const double* slot, M m, V xc, V yc, V zc,
                              double* acc) {
  V su, sv;
  Lanes<kSanitize>(m, slot, &xc, &yc, &zc, &su, &sv);
  const V iz = Set(1.0) / zc;
  Projected p;
  Project<K>(c, slot, xc, yc, iz, su, sv, &p);
  if constexpr (kSanitize) {
    p.ru = Select(m, p.ru, Zero());
    p.rv = Select(m, p.rv, Zero());
  }
  AccumulateResection<K>(p, xc, yc, zc, acc);
}

// Two full slots: both projections first, so that their dependency chains
// overlap, then both accumulations.
template <CameraKind K>
SEPADJ_INLINE void ResectBodyTwo(const CameraParams& c0, const double* slot0, V xc0, V yc0, V zc0,
                                 double* acc0, const CameraParams& c1, const double* slot1, V xc1,
                                 V yc1, V zc1, double* acc1) {
  const V iz0 = Set(1.0) / zc0, iz1 = Set(1.0) / zc1;
  Projected p0, p1;
  Project<K>(c0, slot0, xc0, yc0, iz0, Load(slot0 + 2 * W), Load(slot0 + 3 * W), &p0);
  Project<K>(c1, slot1, xc1, yc1, iz1, Load(slot1 + 2 * W), Load(slot1 + 3 * W), &p1);
  AccumulateResection<K>(p0, xc0, yc0, zc0, acc0);
  AccumulateResection<K>(p1, xc1, yc1, zc1, acc1);
}

template <int N>
using Mat = Eigen::Matrix<double, N, N>;
template <int N>
using Vec = Eigen::Matrix<double, N, 1>;

// Jacobi-scaled unpivoted LDL^T of n (see the header): false when a diagonal
// entry or pivot is not positive and finite.
template <int N>
bool ScaledLdlt(const Mat<N>& n, Vec<N>* d, Mat<N>* l, Vec<N>* pivots) {
  for (int i = 0; i < N; ++i) {
    if (!(n(i, i) > 0) || !std::isfinite(n(i, i))) return false;
    (*d)[i] = 1.0 / std::sqrt(n(i, i));
  }
  Mat<N> s;
  for (int i = 0; i < N; ++i) {
    for (int j = 0; j < N; ++j) s(i, j) = ((*d)[i] * n(i, j)) * (*d)[j];
  }
  l->setIdentity();
  for (int j = 0; j < N; ++j) {
    double dj = s(j, j);
    for (int k = 0; k < j; ++k) dj -= (*l)(j, k) * (*l)(j, k) * (*pivots)[k];
    if (!(dj > 0) || !std::isfinite(dj)) return false;
    (*pivots)[j] = dj;
    for (int i = j + 1; i < N; ++i) {
      double v = s(i, j);
      for (int k = 0; k < j; ++k) v -= (*l)(i, k) * (*l)(j, k) * (*pivots)[k];
      (*l)(i, j) = v / dj;
    }
  }
  return true;
}

// L^-1 of a unit lower triangular L.
template <int N>
Mat<N> UnitLowerInverse(const Mat<N>& l) {
  Mat<N> inv = Mat<N>::Identity();
  for (int i = 1; i < N; ++i) {
    for (int k = 0; k < i; ++k) {
      double v = 0;
      for (int j = k; j < i; ++j) v -= l(i, j) * inv(j, k);
      inv(i, k) = v;
    }
  }
  return inv;
}

}  // namespace

template <int N>
bool SolveBlockFast(const Mat<N>& n, const Vec<N>& g, double min_rcond, Vec<N>* x) {
  Vec<N> d, pivots;
  Mat<N> l;
  if (!ScaledLdlt<N>(n, &d, &l, &pivots)) return false;
  const Mat<N> linv = UnitLowerInverse<N>(l);
  double trace = 0;  // trace(S^-1) = sum_k |row k of L^-1|^2 / D_k
  for (int k = 0; k < N; ++k) trace += linv.row(k).squaredNorm() / pivots[k];
  if (!(2.0 * min_rcond * trace < 1.0)) return false;
  Vec<N> y = d.cwiseProduct(g);
  for (int i = 0; i < N; ++i) {
    for (int k = 0; k < i; ++k) y[i] -= l(i, k) * y[k];
  }
  for (int i = 0; i < N; ++i) y[i] /= pivots[i];
  for (int i = N - 1; i >= 0; --i) {
    for (int k = i + 1; k < N; ++k) y[i] -= l(k, i) * y[k];
  }
  *x = -d.cwiseProduct(y);
  return x->allFinite();
}

template <int N>
bool InverseBlockFast(const Mat<N>& n, Mat<N>* inverse) {
  Vec<N> d, pivots;
  Mat<N> l;
  if (!ScaledLdlt<N>(n, &d, &l, &pivots)) return false;
  const Mat<N> linv = UnitLowerInverse<N>(l);
  // S^-1 = L^-T D^-1 L^-1, then unscale.
  const Mat<N> scaled_inverse = linv.transpose() * pivots.cwiseInverse().asDiagonal() * linv;
  *inverse = d.asDiagonal() * scaled_inverse * d.asDiagonal();
  return inverse->allFinite();
}

template bool SolveBlockFast<6>(const Mat<6>&, const Vec<6>&, double, Vec<6>*);
template bool SolveBlockFast<3>(const Mat<3>&, const Vec<3>&, double, Vec<3>*);
template bool InverseBlockFast<6>(const Mat<6>&, Mat<6>*);
template bool InverseBlockFast<3>(const Mat<3>&, Mat<3>*);

// --- Anderson ---------------------------------------------------------------------

namespace {

// AndersonSystem for a compile-time m, in passes over the state that each
// keep their accumulators and differences in registers: a pass takes the
// rows p in [kP0, kP1) of the Gram matrix (their pairs (p, q >= p) and
// rhs(p)) and needs the differences d_q, q >= kP0. One pass for all rows
// spills from m = 6 with 32 vector registers (m = 4 with 16): at m = 8 its
// 44 accumulators and 8 differences took 13 % of a carried warm frame's
// samples against 17 % for the sweep's pass. Each sum runs over the same
// lanes in the same order as in one pass: the same result to the bit.
constexpr int kVectorRegisters = W >= 8 ? 32 : 16;

constexpr int AndersonTileRegisters(int m, int p0, int p1) {
  int accumulators = 0;
  for (int p = p0; p < p1; ++p) accumulators += m - p + 1;  // pairs (p, q >= p), rhs(p)
  return accumulators + (m - p0) + 3;                       // + d_q, w, e, the next column
}

constexpr int AndersonTileEnd(int m, int p0) {
  int p1 = p0 + 1;
  while (p1 < m && AndersonTileRegisters(m, p0, p1 + 1) <= kVectorRegisters) ++p1;
  return p1;
}

template <int kM, int kP0, int kP1>
void AndersonTile(const double* const* f, const double* mu, int n, double* gram, int ld,
                  double* rhs) {
  constexpr int kPairs = [] {
    int pairs = 0;
    for (int p = kP0; p < kP1; ++p) pairs += kM - p;
    return pairs;
  }();
  constexpr int kRows = kP1 - kP0;
  constexpr int kD = kM - kP0;  // d_q for q = kP0 .. kM - 1
  V acc[kPairs + kRows];
  for (V& a : acc) a = Zero();
  const int vector_end = n - n % W;
  for (int i = 0; i < vector_end; i += W) {
    const V w = Load(mu + i);
    const V e = w * Load(f[0] + i);
    V d[kD];
    V fk = Load(f[kP0] + i);
    for (int q = 0; q < kD; ++q) {
      const V next = Load(f[kP0 + q + 1] + i);
      d[q] = w * (fk - next);
      fk = next;
    }
    int k = 0;
    for (int p = 0; p < kRows; ++p) {
      for (int q = p; q < kD; ++q, ++k) acc[k] = Fma(d[p], d[q], acc[k]);
      acc[kPairs + p] = Fma(d[p], e, acc[kPairs + p]);
    }
  }
  double sums[kPairs + kRows];
  for (int k = 0; k < kPairs + kRows; ++k) sums[k] = Sum(acc[k]);
  for (int i = vector_end; i < n; ++i) {  // the tail, scalar
    const double w = mu[i];
    const double e = w * f[0][i];
    double d[kD];
    for (int q = 0; q < kD; ++q) d[q] = w * (f[kP0 + q][i] - f[kP0 + q + 1][i]);
    int k = 0;
    for (int p = 0; p < kRows; ++p) {
      for (int q = p; q < kD; ++q, ++k) sums[k] += d[p] * d[q];
      sums[kPairs + p] += d[p] * e;
    }
  }
  int k = 0;
  for (int p = 0; p < kRows; ++p) {
    for (int q = p; q < kD; ++q, ++k) {
      gram[(kP0 + p) + (kP0 + q) * ld] = gram[(kP0 + q) + (kP0 + p) * ld] = sums[k];
    }
    rhs[kP0 + p] = sums[kPairs + p];
  }
}

template <int kM, int kP0 = 0>
void AndersonSystemFixed(const double* const* f, const double* mu, int n, double* gram, int ld,
                         double* rhs) {
  if constexpr (kP0 < kM) {
    constexpr int kP1 = AndersonTileEnd(kM, kP0);
    AndersonTile<kM, kP0, kP1>(f, mu, n, gram, ld, rhs);
    AndersonSystemFixed<kM, kP1>(f, mu, n, gram, ld, rhs);
  }
}

template <int... kM>
void AndersonSystemDispatch(std::integer_sequence<int, kM...>, const double* const* f, int m,
                            const double* mu, int n, double* gram, int ld, double* rhs) {
  ((m == kM + 1 ? AndersonSystemFixed<kM + 1>(f, mu, n, gram, ld, rhs) : void()), ...);
}

}  // namespace

void AndersonSystem(const double* const* f, int m, const double* mu, int n, double* gram, int ld,
                    double* rhs) {
  AndersonSystemDispatch(std::make_integer_sequence<int, 16>{}, f, m, mu, n, gram, ld, rhs);
}

bool AndersonCombine(const double* g, const double* const* c, const double* gamma, int m, int n,
                     double* out) {
  const int vector_end = n - n % W;
  V bad = Zero();  // 0 * x: 0 where x is finite, NaN where not
  for (int i = 0; i < vector_end; i += W) {
    V v = Load(g + i);
    for (int q = 0; q < m; ++q) v = v - Set(gamma[q]) * (Load(c[q] + i) - Load(c[q + 1] + i));
    Store(out + i, v);
    bad = bad + Zero() * v;
  }
  double check = Sum(bad);
  for (int i = vector_end; i < n; ++i) {
    double v = g[i];
    for (int q = 0; q < m; ++q) v -= gamma[q] * (c[q][i] - c[q + 1][i]);
    out[i] = v;
    check += 0.0 * v;
  }
  return check == 0.0;
}

// --- Camera parameters ------------------------------------------------------------

CameraKind ChooseKind(const Intrinsics& k, bool intrinsics_adjusted) {
  if (k.model == CameraModel::kPhotogrammetric) {
    return intrinsics_adjusted ? CameraKind::kPhotogrammetric : CameraKind::kPinhole;
  }
  if (intrinsics_adjusted) return CameraKind::kOpenCvAdjusted;
  using namespace opencv_index;
  const bool distortion = k[kK1] != 0 || k[kK2] != 0 || k[kK3] != 0 || k[kP1] != 0 || k[kP2] != 0;
  return distortion ? CameraKind::kOpenCv : CameraKind::kPinhole;
}

void MakeCameraParams(const Rigid3& pose, const Intrinsics& in, CameraKind kind, bool accumulate,
                      CameraParams* c) {
  for (int a = 0; a < 3; ++a) {
    for (int b = 0; b < 3; ++b) c->r[3 * a + b] = pose.rotation(a, b);
    c->t[a] = pose.translation[a];
  }
  c->kind = kind;
  c->accumulate = accumulate;
  double* k = c->k;
  if (in.model == CameraModel::kOpenCv) {
    using namespace opencv_index;
    if (kind == CameraKind::kPinhole) {
      k[pin::kAu] = -in[kFx];
      k[pin::kAv] = -in[kFy];
      return;
    }
    k[ocv::kMinusFx] = -in[kFx];
    k[ocv::kMinusFy] = -in[kFy];
    k[ocv::kCx] = in[kCx];
    k[ocv::kCy] = in[kCy];
    k[ocv::kK1] = in[kK1];
    k[ocv::kK2] = in[kK2];
    k[ocv::kK3] = in[kK3];
    k[ocv::kP1] = in[kP1];
    k[ocv::kP2] = in[kP2];
    k[ocv::k2K1] = 2.0 * in[kK1];
    k[ocv::k4K2] = 4.0 * in[kK2];
    k[ocv::k6K3] = 6.0 * in[kK3];
    k[ocv::k2P1] = 2.0 * in[kP1];
    k[ocv::k2P2] = 2.0 * in[kP2];
    k[ocv::k4P1] = 4.0 * in[kP1];
    k[ocv::k4P2] = 4.0 * in[kP2];
    return;
  }
  using namespace photogrammetric_index;
  const double sx = in.pixel_size_mm[0], sy = in.pixel_size_mm[1];
  const double isx = 1.0 / sx, isy = 1.0 / sy;
  if (kind == CameraKind::kPinhole) {
    k[pin::kAu] = in[kC] * isx;
    k[pin::kAv] = -in[kC] * isy;
    return;
  }
  k[pgm::kSx] = sx;
  k[pgm::kSy] = sy;
  k[pgm::kIsx] = isx;
  k[pgm::kIsy] = isy;
  k[pgm::kC] = in[kC];
  k[pgm::kXp] = in[kXp];
  k[pgm::kYp] = in[kYp];
  k[pgm::kK1] = in[kK1];
  k[pgm::kK2] = in[kK2];
  k[pgm::kK3] = in[kK3];
  k[pgm::kP1] = in[kP1];
  k[pgm::kP2] = in[kP2];
  k[pgm::kB1] = in[kB1];
  k[pgm::kB2] = in[kB2];
  k[pgm::k2P1] = 2.0 * in[kP1];
  k[pgm::k2P2] = 2.0 * in[kP2];
  k[pgm::kMinusC] = -in[kC];
}

// --- Layout -----------------------------------------------------------------------

void PackedNetwork::Build(const Network& network, std::span<const unsigned char> adjusted_mask,
                          std::span<const unsigned char> pack_first) {
  const int n_points = static_cast<int>(network.points.size());
  const int n_obs = static_cast<int>(network.observations.size());
  n_cameras_ = static_cast<int>(network.cameras.size());

  // Observations of each point, by camera (then by index).
  std::vector<int> begin(n_points + 1, 0), by_point(n_obs);
  for (const Observation& o : network.observations) ++begin[o.point + 1];
  for (int i = 0; i < n_points; ++i) begin[i + 1] += begin[i];
  {
    std::vector<int> fill(begin.begin(), begin.end() - 1);
    for (int k = 0; k < n_obs; ++k) by_point[fill[network.observations[k].point]++] = k;
  }
  for (int i = 0; i < n_points; ++i) {
    std::stable_sort(by_point.begin() + begin[i], by_point.begin() + begin[i + 1],
                     [&](int a, int b) {
                       return network.observations[a].camera < network.observations[b].camera;
                     });
  }
  // Points sorted by their camera sequence, so that groups share cameras,
  // and within one sequence the pack_first points first.
  std::vector<int> order(n_points);
  std::iota(order.begin(), order.end(), 0);
  const auto sequence_less = [&](int a, int b) {
    return std::lexicographical_compare(
        by_point.begin() + begin[a], by_point.begin() + begin[a + 1], by_point.begin() + begin[b],
        by_point.begin() + begin[b + 1], [&](int p, int q) {
          return network.observations[p].camera < network.observations[q].camera;
        });
  };
  const auto first = [&](int i) { return !pack_first.empty() && pack_first[i] != 0; };
  std::stable_sort(order.begin(), order.end(), [&](int a, int b) {
    if (sequence_less(a, b)) return true;
    if (sequence_less(b, a)) return false;
    return first(a) && !first(b);
  });

  n_groups_ = (n_points + W - 1) / W;
  const int n_pos = n_groups_ * W;
  pos_of_point_.assign(n_points, 0);
  point_of_pos_.assign(n_pos, -1);
  for (int p = 0; p < n_points; ++p) {
    pos_of_point_[order[p]] = p;
    point_of_pos_[p] = order[p];
  }

  // Slots: per group, the (camera, occurrence) pairs of its lanes, sorted.
  groups_.assign(n_groups_, Group{});
  slot_camera_.clear();
  slot_present_.clear();
  obs_pos_.assign(n_obs, 0);
  obs_point_pos_.assign(n_obs, 0);
  std::vector<std::pair<long, int>> keys;  // ((camera, occurrence), lane obs)
  int n_control = 0;
  for (int g = 0; g < n_groups_; ++g) {
    keys.clear();
    Group& group = groups_[g];
    for (int l = 0; l < W; ++l) {
      const int i = point_of_pos_[g * W + l];
      if (i < 0) continue;
      const unsigned mask = adjusted_mask[i];
      group.present |= 1u << l;
      if (mask != 0) group.update |= 1u << l;
      const Point& point = network.points[i];
      for (int a = 0; a < 3; ++a) {
        if (mask & (1u << a)) group.free[a] |= 1u << l;
        if (mask != 0 && !(mask & (1u << a))) group.fixed_coordinates = true;
        if (point.is_control && !point.control.IsFixed(a)) group.weighted[a] |= 1u << l;
      }
      if (point.is_control) group.control = 1;
      int previous_camera = -1, occurrence = 0;
      for (int k = begin[i]; k < begin[i + 1]; ++k) {
        const int o = by_point[k];
        const int cam = network.observations[o].camera;
        occurrence = cam == previous_camera ? occurrence + 1 : 0;
        previous_camera = cam;
        keys.push_back({static_cast<long>(cam) * (n_obs + 1) + occurrence, o});
      }
    }
    std::sort(keys.begin(), keys.end());
    group.slots_begin = static_cast<int>(slot_camera_.size());
    for (size_t k = 0; k < keys.size(); ++k) {
      if (k == 0 || keys[k].first != keys[k - 1].first) {
        slot_camera_.push_back(static_cast<int>(keys[k].first / (n_obs + 1)));
        slot_present_.push_back(0);
      }
      const int o = keys[k].second;
      const int l = pos_of_point_[network.observations[o].point] % W;
      const int s = static_cast<int>(slot_camera_.size()) - 1;
      slot_present_[s] |= 1u << l;
      obs_pos_[o] = s * W + l;
      obs_point_pos_[o] = pos_of_point_[network.observations[o].point];
    }
    group.slots_end = static_cast<int>(slot_camera_.size());
    if (group.control >= 0) group.control = 9 * W * n_control++;
  }
  const int n_slots = static_cast<int>(slot_camera_.size());
  slot_used_ = slot_present_;
  slot_behind_.assign(n_slots, 0);
  slot_data_.assign(static_cast<size_t>(n_slots) * 4 * W, 0.0);
  for (int o = 0; o < n_obs; ++o) {
    const int s = obs_pos_[o] / W, l = obs_pos_[o] % W;
    slot_data_[s * 4 * W + 2 * W + l] = 1.0 / network.observations[o].sigma_px[0];
    slot_data_[s * 4 * W + 3 * W + l] = 1.0 / network.observations[o].sigma_px[1];
  }
  residual_.assign(static_cast<size_t>(n_slots) * 2 * W, 0.0);
  control_.assign(static_cast<size_t>(n_control) * 9 * W, 0.0);
  for (int b = 0; b < 2; ++b) {
    xyz_[b].assign(static_cast<size_t>(n_groups_) * 3 * W, 0.0);
    flags_[b].assign(n_groups_, 0);
    rays_[b].assign(n_pos, 0.0);
  }
  rays_used_.assign(n_pos, 0.0);
  metric_.assign(static_cast<size_t>(n_groups_) * 3 * W, 1.0);
  normal_.assign(static_cast<size_t>(n_groups_) * 6 * W, 0.0);
  normal_inverse_.assign(static_cast<size_t>(n_groups_) * 6 * W, 0.0);
  inverse_ok_.assign(n_groups_, 0);
  accumulators_.assign(static_cast<size_t>(n_cameras_) * kCameraAccumulators * W, 0.0);
  current_ = 0;
}

void PackedNetwork::LoadValues(const Network& network, std::span<const CameraParams> cameras) {
  for (int g = 0; g < n_groups_; ++g) {
    const Group& group = groups_[g];
    double* xyz = xyz_[current_].data() + g * 3 * W;
    double* control = group.control >= 0 ? control_.data() + group.control : nullptr;
    for (int l = 0; l < W; ++l) {
      const int i = point_of_pos_[g * W + l];
      if (i < 0) continue;
      const Point& point = network.points[i];
      for (int a = 0; a < 3; ++a) {
        xyz[a * W + l] = point.xyz[a];
        if (control == nullptr || !point.is_control) continue;
        const bool weighted = !point.control.IsFixed(a);
        const double sigma = point.control.sigma[a];
        control[a * W + l] = weighted ? 1.0 / (sigma * sigma) : 0.0;
        control[(3 + a) * W + l] = weighted ? 1.0 / sigma : 0.0;
        control[(6 + a) * W + l] = point.control.xyz[a];
      }
    }
  }
  std::fill(flags_[current_].begin(), flags_[current_].end(), 0);
  std::fill(rays_[current_].begin(), rays_[current_].end(), 0.0);
  std::fill(rays_used_.begin(), rays_used_.end(), 0.0);
  slot_used_ = slot_present_;  // same size: no allocation
  const int n_obs = static_cast<int>(network.observations.size());
  for (int o = 0; o < n_obs; ++o) {
    const Observation& obs = network.observations[o];
    const CameraParams& c = cameras[obs.camera];
    const Intrinsics& in = network.cameras[obs.camera].intrinsics;
    const int s = obs_pos_[o] / W, l = obs_pos_[o] % W;
    double* slot = slot_data_.data() + s * 4 * W + l;
    // sigma_px is a value: refreshed with the image coordinates.
    slot[2 * W] = 1.0 / obs.sigma_px[0];
    slot[3 * W] = 1.0 / obs.sigma_px[1];
    const double su = slot[2 * W], sv = slot[3 * W];
    double u = obs.uv[0], v = obs.uv[1];
    if (c.kind == CameraKind::kOpenCv) {
      u = su * (u - in[opencv_index::kCx]);
      v = sv * (v - in[opencv_index::kCy]);
    } else if (c.kind == CameraKind::kPinhole) {
      // The offsets o of r = a (X/Z, Y/Z) + o.
      if (in.model == CameraModel::kOpenCv) {
        u -= in[opencv_index::kCx];
        v -= in[opencv_index::kCy];
      } else {
        using namespace photogrammetric_index;
        const double sx = in.pixel_size_mm[0], sy = in.pixel_size_mm[1];
        const double x = u * sx - in[kXp];
        const double y = -(v * sy - in[kYp]);
        const double xx = x * x, yy = y * y, xy = x * y, r2 = xx + yy;
        const double kr = r2 * (in[kK1] + r2 * (in[kK2] + r2 * in[kK3]));
        const double dx =
            x * kr + in[kP1] * (r2 + 2.0 * xx) + 2.0 * in[kP2] * xy + in[kB1] * x + in[kB2] * y;
        const double dy = y * kr + 2.0 * in[kP1] * xy + in[kP2] * (r2 + 2.0 * yy);
        u = -(x + dx) / sx;
        v = -(y + dy) / sy;
      }
      u *= su;
      v *= sv;
    }
    slot[0] = u;
    slot[W] = v;
    rays_used_[obs_point_pos_[o]] += 1.0;
  }
}

void PackedNetwork::SetUnused(int observation) {
  const int p = obs_pos_[observation];
  const LaneBits bit = 1u << (p % W);
  if (!(slot_used_[p / W] & bit)) return;
  slot_used_[p / W] &= ~bit;
  rays_used_[obs_point_pos_[observation]] -= 1.0;
}

void PackedNetwork::InvertPointNormals() {
  // As InverseBlock: Jacobi scaling, S^-1 = L^-T D^-1 L^-1, unscaled.
  const V zero = Zero(), one = Set(1.0), inf = Set(std::numeric_limits<double>::infinity());
  for (int g = 0; g < n_groups_; ++g) {
    const double* n = normal_.data() + g * 6 * W;
    const V u00 = Load(n), u01 = Load(n + W), u02 = Load(n + 2 * W), u11 = Load(n + 3 * W),
            u12 = Load(n + 4 * W), u22 = Load(n + 5 * W);
    M ok = (u00 > zero) & (u11 > zero) & (u22 > zero) & (u00 < inf) & (u11 < inf) & (u22 < inf);
    const V d0 = one / Sqrt(u00), d1 = one / Sqrt(u11), d2 = one / Sqrt(u22);
    const V s00 = (d0 * u00) * d0, s11 = (d1 * u11) * d1, s22 = (d2 * u22) * d2;
    const V s01 = (d0 * u01) * d1, s02 = (d0 * u02) * d2, s12 = (d1 * u12) * d2;
    const V ip0 = one / s00, l10 = s01 * ip0, l20 = s02 * ip0;
    const V p1 = Fnma(l10, s01, s11), ip1 = one / p1;
    const V t21 = Fnma(l20, s01, s12), l21 = t21 * ip1;
    const V p2 = Fnma(l21, t21, Fnma(l20, s02, s22)), ip2 = one / p2;
    ok = ok & (s00 > zero) & (p1 > zero) & (p2 > zero);
    // L^-1 = [[1, 0, 0], [-l10, 1, 0], [m20, -l21, 1]].
    const V m10 = -l10, m20 = Fnma(l20, one, l10 * l21), m21 = -l21;
    // (S^-1)_ij = sum_k (L^-1)_ki (L^-1)_kj / D_k.
    const V q00 = Fma(m20 * m20, ip2, Fma(m10 * m10, ip1, ip0));
    const V q01 = Fma(m20 * m21, ip2, m10 * ip1);
    const V q02 = m20 * ip2;
    const V q11 = Fma(m21 * m21, ip2, ip1);
    const V q12 = m21 * ip2;
    const V q22 = ip2;
    double* out = normal_inverse_.data() + g * 6 * W;
    const V r00 = (d0 * q00) * d0, r01 = (d0 * q01) * d1, r02 = (d0 * q02) * d2;
    const V r11 = (d1 * q11) * d1, r12 = (d1 * q12) * d2, r22 = (d2 * q22) * d2;
    ok = ok & Finite(r00) & Finite(r01) & Finite(r02) & Finite(r11) & Finite(r12) & Finite(r22);
    Store(out, r00), Store(out + W, r01), Store(out + 2 * W, r02);
    Store(out + 3 * W, r11), Store(out + 4 * W, r12), Store(out + 5 * W, r22);
    inverse_ok_[g] = ToBits(ok);
  }
}

bool PackedNetwork::PointNormalInverse(int point, Eigen::Matrix3d* q) const {
  const int p = pos_of_point_[point];
  if (!((inverse_ok_[p / W] >> (p % W)) & 1u)) return false;
  const double* n = normal_inverse_.data() + (p / W) * 6 * W + p % W;
  *q << n[0], n[W], n[2 * W], n[W], n[3 * W], n[4 * W], n[2 * W], n[4 * W], n[5 * W];
  return true;
}

Eigen::Matrix3d PackedNetwork::PointNormal(int point) const {
  const int p = pos_of_point_[point];
  const double* n = normal_.data() + (p / W) * 6 * W + p % W;
  Eigen::Matrix3d u;
  u << n[0], n[W], n[2 * W], n[W], n[3 * W], n[4 * W], n[2 * W], n[4 * W], n[5 * W];
  return u;
}

double PackedNetwork::StagedIntersectionDecrease() const {
  const double* current = xyz_[current_].data();
  const double* staged = xyz_[current_ ^ 1].data();
  double sum = 0;
  for (int g = 0; g < n_groups_; ++g) {
    const LaneBits update = groups_[g].update;
    if (update == 0) continue;
    const double* n = normal_.data() + g * 6 * W;
    for (int l = 0; l < W; ++l) {
      if (!((update >> l) & 1u)) continue;
      const double* a = current + g * 3 * W + l;
      const double* b = staged + g * 3 * W + l;
      const double d0 = b[0] - a[0], d1 = b[W] - a[W], d2 = b[2 * W] - a[2 * W];
      sum += n[l] * d0 * d0 + n[3 * W + l] * d1 * d1 + n[5 * W + l] * d2 * d2 +
             2.0 * (n[W + l] * d0 * d1 + n[2 * W + l] * d0 * d2 + n[4 * W + l] * d1 * d2);
    }
  }
  return sum;
}

void PackedNetwork::CameraSystem(int camera, Eigen::Matrix<double, 6, 6>* n,
                                 Eigen::Matrix<double, 6, 1>* g) const {
  const double* acc = accumulators_.data() + static_cast<size_t>(camera) * kCameraAccumulators * W;
  double sum[kCameraAccumulators];
  for (int e = 0; e < kCameraAccumulators; ++e) sum[e] = Sum(Load(acc + e * W));
  int e = 0;
  for (int p = 0; p < 6; ++p) {
    for (int q = p; q < 6; ++q, ++e) (*n)(p, q) = (*n)(q, p) = sum[e];
  }
  for (int p = 0; p < 6; ++p) (*g)[p] = sum[21 + p];
}

LaneBits PackedNetwork::SolveCameraSystems(const int* cameras, int count, double min_rcond,
                                           double (*delta)[kLanes],
                                           double (*diagonal)[kLanes]) const {
  // Transpose-reduce the accumulators: entry e of lane c is camera c's sum.
  V sys[kCameraAccumulators];
  {
    const V zero = Zero();
    for (int e = 0; e < kCameraAccumulators; ++e) {
      V v[W];
      for (int c = 0; c < W; ++c) {
        v[c] = c < count ? Load(accumulators_.data() +
                                (static_cast<size_t>(cameras[c]) * kCameraAccumulators + e) * W)
                         : zero;
      }
      sys[e] = SumsOfLanes(v);
    }
  }
  // n(p, q) for p <= q is sys[p * (11 - p) / 2 + q]; g is sys[21..26].
  const auto n = [&](int p, int q) -> V& { return sys[p * (11 - p) / 2 + q]; };
  const V zero = Zero(), one = Set(1.0), inf = Set(std::numeric_limits<double>::infinity());
  const LaneBits lanes = static_cast<LaneBits>((uint64_t{1} << count) - 1);
  M ok = FromBits(lanes);
  V d[6];
  for (int p = 0; p < 6; ++p) {
    const V nn = n(p, p);
    Store(diagonal[p], nn);
    ok = ok & (nn > zero) & (nn < inf);
    d[p] = one / Sqrt(nn);
  }
  // Scaled LDL^T, unpivoted (see the header for the acceptance test).
  V l[6][6], piv[6], ipiv[6];
  for (int j = 0; j < 6; ++j) {
    V dj = (d[j] * n(j, j)) * d[j];
    for (int k = 0; k < j; ++k) dj = Fnma(l[j][k] * l[j][k], piv[k], dj);
    ok = ok & (dj > zero) & (dj < inf);
    piv[j] = dj;
    ipiv[j] = one / dj;
    for (int i = j + 1; i < 6; ++i) {
      V v = (d[j] * n(j, i)) * d[i];
      for (int k = 0; k < j; ++k) v = Fnma(l[i][k] * l[j][k], piv[k], v);
      l[i][j] = v * ipiv[j];
    }
  }
  // trace(S^-1) = sum_k |row k of L^-1|^2 / D_k.
  V linv[6][6], trace = zero;
  for (int i = 0; i < 6; ++i) {
    V row = one;
    for (int k = 0; k < i; ++k) {
      V v = -l[i][k];
      for (int j = k + 1; j < i; ++j) v = Fnma(l[i][j], linv[j][k], v);
      linv[i][k] = v;
      row = Fma(v, v, row);
    }
    trace = Fma(row, ipiv[i], trace);
  }
  ok = ok & (Set(2.0 * min_rcond) * trace < one);
  V y[6];
  for (int i = 0; i < 6; ++i) {
    y[i] = d[i] * sys[21 + i];
    for (int k = 0; k < i; ++k) y[i] = Fnma(l[i][k], y[k], y[i]);
  }
  for (int i = 0; i < 6; ++i) y[i] = y[i] * ipiv[i];
  for (int i = 5; i >= 0; --i) {
    for (int k = i + 1; k < 6; ++k) y[i] = Fnma(l[k][i], y[k], y[i]);
  }
  for (int i = 0; i < 6; ++i) {
    const V x = -(d[i] * y[i]);
    ok = ok & Finite(x);
    Store(delta[i], x);
  }
  return ToBits(ok) & lanes;
}

// --- The pass ---------------------------------------------------------------------

namespace {

constexpr LaneBits kAllLanes = static_cast<LaneBits>((uint64_t{1} << W) - 1);

template <CameraKind K>
SEPADJ_INLINE LaneBits IntersectAs(const CameraParams& c, const double* slot, double* residual,
                                   LaneBits used, V x, V y, V z, PointSums* s) {
  V xc, yc, zc;
  ToCamera(c, x, y, z, &xc, &yc, &zc);
  const LaneBits front = ToBits(zc > Zero());
  const LaneBits m = used & front;
  if (m == kAllLanes) {
    IntersectBody<K, false>(c, slot, residual, FromBits(m), xc, yc, zc, s);
  } else {
    IntersectBody<K, true>(c, slot, residual, FromBits(m), xc, yc, zc, s);
  }
  return used & ~front;
}

// Returns the used lanes whose point is behind the camera.
SEPADJ_INLINE LaneBits Intersect(const CameraParams& c, const double* slot, double* residual,
                                 LaneBits used, V x, V y, V z, PointSums* s) {
  switch (c.kind) {
    case CameraKind::kOpenCv:
      return IntersectAs<CameraKind::kOpenCv>(c, slot, residual, used, x, y, z, s);
    case CameraKind::kPinhole:
      return IntersectAs<CameraKind::kPinhole>(c, slot, residual, used, x, y, z, s);
    case CameraKind::kOpenCvAdjusted:
      return IntersectAs<CameraKind::kOpenCvAdjusted>(c, slot, residual, used, x, y, z, s);
    case CameraKind::kPhotogrammetric:
      return IntersectAs<CameraKind::kPhotogrammetric>(c, slot, residual, used, x, y, z, s);
  }
  return 0;
}

template <CameraKind K>
SEPADJ_INLINE void ResectAs(const CameraParams& c, const double* slot, LaneBits use, V x, V y, V z,
                            double* acc) {
  V xc, yc, zc;
  ToCamera(c, x, y, z, &xc, &yc, &zc);
  const LaneBits m = use & ToBits(zc > Zero());
  if (m == kAllLanes) {
    ResectBody<K, false>(c, slot, FromBits(m), xc, yc, zc, acc);
  } else if (m != 0) {
    ResectBody<K, true>(c, slot, FromBits(m), xc, yc, zc, acc);
  }
}

// Two slots (two cameras) of the same group at once. A slot's resection is
// a long chain of dependent operations (camera frame, division, the
// distortion polynomial, the Jacobian, the 27 accumulators) that the
// out-of-order window cannot overlap with the next slot's by itself; in
// one block, the two chains run side by side.
template <CameraKind K>
SEPADJ_INLINE void ResectTwoAs(const CameraParams& c0, const double* slot0, LaneBits use0,
                               double* acc0, const CameraParams& c1, const double* slot1,
                               LaneBits use1, double* acc1, V x, V y, V z) {
  V xc0, yc0, zc0, xc1, yc1, zc1;
  ToCamera(c0, x, y, z, &xc0, &yc0, &zc0);
  ToCamera(c1, x, y, z, &xc1, &yc1, &zc1);
  const LaneBits m0 = use0 & ToBits(zc0 > Zero()), m1 = use1 & ToBits(zc1 > Zero());
  if (m0 == kAllLanes && m1 == kAllLanes) {
    ResectBodyTwo<K>(c0, slot0, xc0, yc0, zc0, acc0, c1, slot1, xc1, yc1, zc1, acc1);
    return;
  }
  if (m0 == kAllLanes) {
    ResectBody<K, false>(c0, slot0, FromBits(m0), xc0, yc0, zc0, acc0);
  } else if (m0 != 0) {
    ResectBody<K, true>(c0, slot0, FromBits(m0), xc0, yc0, zc0, acc0);
  }
  if (m1 == kAllLanes) {
    ResectBody<K, false>(c1, slot1, FromBits(m1), xc1, yc1, zc1, acc1);
  } else if (m1 != 0) {
    ResectBody<K, true>(c1, slot1, FromBits(m1), xc1, yc1, zc1, acc1);
  }
}

// Not inlined: the accumulators live in memory anyway, and the pass calls it
// from two places.
__attribute__((noinline)) void Resect(const CameraParams& c, const double* slot, LaneBits use, V x,
                                      V y, V z, double* acc) {
  switch (c.kind) {
    case CameraKind::kOpenCv:
      return ResectAs<CameraKind::kOpenCv>(c, slot, use, x, y, z, acc);
    case CameraKind::kPinhole:
      return ResectAs<CameraKind::kPinhole>(c, slot, use, x, y, z, acc);
    case CameraKind::kOpenCvAdjusted:
      return ResectAs<CameraKind::kOpenCvAdjusted>(c, slot, use, x, y, z, acc);
    case CameraKind::kPhotogrammetric:
      return ResectAs<CameraKind::kPhotogrammetric>(c, slot, use, x, y, z, acc);
  }
}

__attribute__((noinline)) void ResectTwo(const CameraParams& c0, const double* slot0, LaneBits use0,
                                         double* acc0, const CameraParams& c1, const double* slot1,
                                         LaneBits use1, double* acc1, V x, V y, V z) {
  if (c0.kind == c1.kind) {
    switch (c0.kind) {
      case CameraKind::kOpenCv:
        return ResectTwoAs<CameraKind::kOpenCv>(c0, slot0, use0, acc0, c1, slot1, use1, acc1, x, y,
                                                z);
      case CameraKind::kPinhole:
        return ResectTwoAs<CameraKind::kPinhole>(c0, slot0, use0, acc0, c1, slot1, use1, acc1, x, y,
                                                 z);
      default:
        break;  // the kinds with adjusted intrinsics: rare, one at a time
    }
  }
  Resect(c0, slot0, use0, x, y, z, acc0);
  Resect(c1, slot1, use1, x, y, z, acc1);
}

}  // namespace

void PackedNetwork::SetSimilarityMask(std::span<const unsigned char> similarity_mask) {
  similarity_moves_.assign(static_cast<size_t>(n_groups_) * 3, 0);
  similarity_any_moving_.assign(n_groups_, 0);
  similarity_any_held_.assign(n_groups_, 0);
  similarity_acc_.assign(35 * W, 0.0);
  for (int pos = 0; pos < n_groups_ * W; ++pos) {
    const int point = point_of_pos_[pos];
    if (point < 0) continue;
    const int g = pos / W;
    const LaneBits bit = LaneBits{1} << (pos % W);
    const unsigned mask = similarity_mask[point];
    for (int a = 0; a < 3; ++a) {
      if (mask & (1u << a)) similarity_moves_[3 * g + a] |= bit;
    }
    if (mask != 0) similarity_any_moving_[g] |= bit;
    if (mask != 7u) similarity_any_held_[g] |= bit;
  }
}

void PackedNetwork::SetPointState(const double* x) {
  double* xyz = xyz_[current_].data();
  for (int g = 0; g < n_groups_; ++g) {
    const Group& group = groups_[g];
    if (group.update == 0) continue;
    for (int a = 0; a < 3; ++a) {
      const int e = (3 * g + a) * W;
      Store(xyz + e, Select(FromBits(group.free[a]), Load(x + e), Load(xyz + e)));
    }
  }
}

Eigen::Vector3d PackedNetwork::PointSum() const {
  const double* xyz = xyz_[current_].data();
  V sx = Zero(), sy = Zero(), sz = Zero();
  for (int g = 0; g < n_groups_; ++g) {  // lanes without a point hold 0
    sx = sx + Load(xyz + 3 * g * W);
    sy = sy + Load(xyz + (3 * g + 1) * W);
    sz = sz + Load(xyz + (3 * g + 2) * W);
  }
  return {Sum(sx), Sum(sy), Sum(sz)};
}

double PackedNetwork::TransformSimilarityPoints(const Eigen::Matrix3d& a,
                                                const Eigen::Vector3d& t) {
  double* xyz = xyz_[current_].data();
  V change = Zero();
  for (int g = 0; g < n_groups_; ++g) {
    if (similarity_any_moving_[g] == 0) continue;
    double* b = xyz + 3 * g * W;
    const V x = Load(b), y = Load(b + W), z = Load(b + 2 * W);
    for (int r = 0; r < 3; ++r) {
      const M moves = FromBits(similarity_moves_[3 * g + r]);
      const V old = Load(b + r * W);
      const V moved = Fma(Set(a(r, 0)), x, Fma(Set(a(r, 1)), y, Fma(Set(a(r, 2)), z, Set(t[r]))));
      change = Max(change, Select(moves, Abs(moved - old), Zero()));
      Store(b + r * W, Select(moves, moved, old));
    }
  }
  return MaxLane(change);
}

void PackedNetwork::SimilaritySystem(std::span<const CameraParams> cameras,
                                     std::span<const unsigned char> camera_moves,
                                     const Eigen::Vector3d& centre, Eigen::Matrix<double, 7, 7>* n,
                                     Eigen::Matrix<double, 7, 1>* b) {
  double* acc = similarity_acc_.data();
  std::fill_n(acc, 35 * W, 0.0);
  alignas(64) double scratch[2 * W];
  const V zero = Zero(), one = Set(1.0);
  const V cx = Set(centre.x()), cy = Set(centre.y()), cz = Set(centre.z());
  for (int g = 0; g < n_groups_; ++g) {
    const LaneBits any_moving = similarity_any_moving_[g], any_held = similarity_any_held_[g];
    const Group& group = groups_[g];
    const double* xyz = xyz_[current_].data() + g * 3 * W;
    const V x = Load(xyz), y = Load(xyz + W), z = Load(xyz + 2 * W);
    // f: cameras that do not move (the point's moving coordinates count),
    // m: cameras that move (its held coordinates count).
    PointSums f{zero, zero, zero, zero, zero, zero, zero, zero, zero, zero};
    PointSums m = f;
    bool any = false;
    for (int k = group.slots_begin; k < group.slots_end; ++k) {
      const int j = slot_camera_[k];
      const bool moves = camera_moves[j] != 0;
      if ((slot_used_[k] & (moves ? any_held : any_moving)) == 0) continue;
      Intersect(cameras[j], slot_data_.data() + k * 4 * W, scratch, slot_used_[k], x, y, z,
                moves ? &m : &f);
      any = true;
    }
    if (!any) continue;
    const M mv0 = FromBits(similarity_moves_[3 * g]), mv1 = FromBits(similarity_moves_[3 * g + 1]),
            mv2 = FromBits(similarity_moves_[3 * g + 2]);
    const M present = FromBits(group.present);
    const M hd0 = AndNot(present, mv0), hd1 = AndNot(present, mv1), hd2 = AndNot(present, mv2);
    // U = D f.U D + E m.U E, g = D f.b - E m.b (D: moving rows, E: held).
    const auto pick = [&](M ma, M mb, M ha, M hb, V fv, V mv) {
      return Select(ma & mb, fv, zero) + Select(ha & hb, mv, zero);
    };
    const V u00 = pick(mv0, mv0, hd0, hd0, f.u00, m.u00);
    const V u01 = pick(mv0, mv1, hd0, hd1, f.u01, m.u01);
    const V u02 = pick(mv0, mv2, hd0, hd2, f.u02, m.u02);
    const V u11 = pick(mv1, mv1, hd1, hd1, f.u11, m.u11);
    const V u12 = pick(mv1, mv2, hd1, hd2, f.u12, m.u12);
    const V u22 = pick(mv2, mv2, hd2, hd2, f.u22, m.u22);
    const V g0 = Select(mv0, f.b0, zero) - Select(hd0, m.b0, zero);
    const V g1 = Select(mv1, f.b1, zero) - Select(hd1, m.b1, zero);
    const V g2 = Select(mv2, f.b2, zero) - Select(hd2, m.b2, zero);
    // H = [I, -[d]_x, d], column by column.
    const V dx = x - cx, dy = y - cy, dz = z - cz;
    const V h[7][3] = {{one, zero, zero}, {zero, one, zero}, {zero, zero, one}, {zero, -dz, dy},
                       {dz, zero, -dx},   {-dy, dx, zero},   {dx, dy, dz}};
    V uh[7][3];
    for (int c = 0; c < 7; ++c) {
      uh[c][0] = Fma(u00, h[c][0], Fma(u01, h[c][1], u02 * h[c][2]));
      uh[c][1] = Fma(u01, h[c][0], Fma(u11, h[c][1], u12 * h[c][2]));
      uh[c][2] = Fma(u02, h[c][0], Fma(u12, h[c][1], u22 * h[c][2]));
    }
    int e = 0;
    for (int r = 0; r < 7; ++r) {
      for (int c = r; c < 7; ++c, ++e) {
        const V a = Load(acc + e * W);
        Store(acc + e * W,
              Fma(h[r][0], uh[c][0], Fma(h[r][1], uh[c][1], Fma(h[r][2], uh[c][2], a))));
      }
    }
    for (int r = 0; r < 7; ++r) {
      const V a = Load(acc + (28 + r) * W);
      Store(acc + (28 + r) * W, Fma(h[r][0], g0, Fma(h[r][1], g1, Fma(h[r][2], g2, a))));
    }
  }
  int e = 0;
  for (int r = 0; r < 7; ++r) {
    for (int c = r; c < 7; ++c, ++e) (*n)(r, c) = (*n)(c, r) = Sum(Load(acc + e * W));
  }
  for (int r = 0; r < 7; ++r) (*b)[r] = Sum(Load(acc + (28 + r) * W));
}

PassResult PackedNetwork::Pass(std::span<const CameraParams> cameras, const PassOptions& options) {
  const int cur = current_, nxt = current_ ^ 1;
  for (int j = 0; j < n_cameras_; ++j) {
    if (!cameras[j].accumulate) continue;
    std::fill_n(accumulators_.data() + static_cast<size_t>(j) * kCameraAccumulators * W,
                kCameraAccumulators * W, 0.0);
  }
  const double min_rcond = options.min_reciprocal_condition;
  V phi = Zero(), max_correction = Zero();
  LaneBits behind_any = 0;
  // Resection terms of a group at its new points (flagged points left out).
  // They wait for the next group's intersection: the 3x3 solves are a long
  // chain of dependent divisions and square roots, and the next group's
  // independent work hides it.
  int pending = -1;
  const auto resect_pending = [&](int next) {
    if (pending >= 0 && options.stage_resection) {
      const Group& group = groups_[pending];
      const double* xyz = xyz_[nxt].data() + pending * 3 * W;
      ResectGroup(group, cameras, xyz, xyz + W, xyz + 2 * W, flags_[nxt][pending]);
    }
    pending = next;
  };
  for (int g = 0; g < n_groups_; ++g) {
    const Group& group = groups_[g];
    const double* xyz = xyz_[cur].data() + g * 3 * W;
    const V x = Load(xyz), y = Load(xyz + W), z = Load(xyz + 2 * W);
    PointSums s{Zero(), Zero(), Zero(), Zero(), Zero(), Zero(), Zero(), Zero(), Zero(), Zero()};
    LaneBits behind_group = 0;
    for (int k = group.slots_begin; k < group.slots_end; ++k) {
      const LaneBits behind = Intersect(cameras[slot_camera_[k]], slot_data_.data() + k * 4 * W,
                                        residual_.data() + k * 2 * W, slot_used_[k], x, y, z, &s);
      slot_behind_[k] = behind;
      behind_group |= behind;
    }
    behind_any |= behind_group;
    phi = phi + s.phi;
    // The rays of a point: its used observations in front of their camera.
    double* rays = rays_[nxt].data() + g * W;
    if (behind_group == 0) {
      Store(rays, Load(rays_used_.data() + g * W));
    } else {
      for (int l = 0; l < W; ++l) {
        int n = 0;
        for (int k = group.slots_begin; k < group.slots_end; ++k) {
          n += ((slot_used_[k] & ~slot_behind_[k]) >> l) & 1u;
        }
        rays[l] = n;
      }
    }
    // Control: weighted coordinates add (x - x_c)^2 / sigma^2 to phi and
    // 1 / sigma^2 to U_aa.
    if (group.control >= 0) {
      const double* c = control_.data() + group.control;
      const V p[3] = {x, y, z};
      V* diag[3] = {&s.u00, &s.u11, &s.u22};
      V* grad[3] = {&s.b0, &s.b1, &s.b2};
      for (int a = 0; a < 3; ++a) {
        const M weighted = FromBits(group.weighted[a]);
        const V w = Load(c + a * W), diff = p[a] - Load(c + (6 + a) * W);
        const V scaled = diff * Load(c + (3 + a) * W);
        phi = phi + Select(weighted, scaled * scaled, Zero());
        *diag[a] = *diag[a] + Select(weighted, w, Zero());
        *grad[a] = Select(weighted, Fma(w, diff, *grad[a]), *grad[a]);
      }
    }
    const LaneBits update = group.update;
    double* out = xyz_[nxt].data() + g * 3 * W;
    if (update == 0) {  // fully fixed points: phi and resection only
      Store(out, x), Store(out + W, y), Store(out + 2 * W, z);
      flags_[nxt][g] = 0;
      resect_pending(g);
      continue;
    }
    // Fixed coordinates: row and column of U zeroed, diagonal 1, gradient 0.
    const V zero = Zero(), one = Set(1.0);
    if (group.fixed_coordinates) {
      const M f0 = FromBits(group.free[0]), f1 = FromBits(group.free[1]),
              f2 = FromBits(group.free[2]);
      s.u00 = Select(f0, s.u00, one);
      s.u11 = Select(f1, s.u11, one);
      s.u22 = Select(f2, s.u22, one);
      s.u01 = Select(f0 & f1, s.u01, zero);
      s.u02 = Select(f0 & f2, s.u02, zero);
      s.u12 = Select(f1 & f2, s.u12, zero);
      s.b0 = Select(f0, s.b0, zero);
      s.b1 = Select(f1, s.b1, zero);
      s.b2 = Select(f2, s.b2, zero);
    }
    double* normal = normal_.data() + g * 6 * W;
    Store(normal, s.u00), Store(normal + W, s.u01), Store(normal + 2 * W, s.u02);
    Store(normal + 3 * W, s.u11), Store(normal + 4 * W, s.u12), Store(normal + 5 * W, s.u22);
    if (options.write_metric) {
      double* metric = metric_.data() + g * 3 * W;
      Store(metric, Sqrt(Max(s.u00, zero)));
      Store(metric + W, Sqrt(Max(s.u11, zero)));
      Store(metric + 2 * W, Sqrt(Max(s.u22, zero)));
    }
    // Closed-form LDL^T of the 3x3 blocks, lane-parallel. Unscaled: an
    // unpivoted LDL^T is invariant under the Jacobi scaling D U D (to
    // rounding), and the acceptance test (see the header) needs only
    // trace(S^-1) = sum_i u_ii (U^-1)_ii of S = D U D, so no square roots.
    const V inf = Set(std::numeric_limits<double>::infinity());
    M ok = (s.u00 > zero) & (s.u11 > zero) & (s.u22 > zero) & (s.u00 < inf) & (s.u11 < inf) &
           (s.u22 < inf);
    const V ip0 = one / s.u00;
    const V l10 = s.u01 * ip0, l20 = s.u02 * ip0;
    const V p1 = Fnma(l10, s.u01, s.u11), ip1 = one / p1;
    const V t21 = Fnma(l20, s.u01, s.u12);
    const V l21 = t21 * ip1;
    const V p2 = Fnma(l21, t21, Fnma(l20, s.u02, s.u22)), ip2 = one / p2;
    ok = ok & (p1 > zero) & (p2 > zero);
    // (U^-1)_ii = sum_k (L^-1)_ki^2 / D_k, L^-1 = [[1,0,0],[-l10,1,0],[m20,-l21,1]].
    const V m20 = Fnma(l20, one, l10 * l21);
    const V q22 = ip2, q11 = Fma(l21 * l21, ip2, ip1);
    const V q00 = Fma(m20 * m20, ip2, Fma(l10 * l10, ip1, ip0));
    const V trace = Fma(s.u00, q00, Fma(s.u11, q11, s.u22 * q22));
    ok = ok & (Set(2.0 * min_rcond) * trace < one);
    const V y0 = s.b0, y1 = Fnma(l10, y0, s.b1);
    const V y2 = Fnma(l21, y1, Fnma(l20, y0, s.b2));
    const V w2 = y2 * ip2;
    const V w1 = Fnma(l21, w2, y1 * ip1);
    const V w0 = Fnma(l20, w2, Fnma(l10, w1, y0 * ip0));
    V dx = -w0, dy = -w1, dz = -w2;
    ok = ok & Finite(dx) & Finite(dy) & Finite(dz);
    LaneBits accepted = ToBits(ok) & update;
    LaneBits flagged = 0;
    if (LaneBits undecided = update & ~accepted; undecided != 0) {
      // The exact reference solve decides the lanes the closed form cannot.
      double bx[W], by[W], bz[W], ddx[W], ddy[W], ddz[W];
      Store(bx, s.b0), Store(by, s.b1), Store(bz, s.b2);
      Store(ddx, dx), Store(ddy, dy), Store(ddz, dz);
      for (int l = 0; l < W; ++l) {
        if (!((undecided >> l) & 1u)) continue;
        const double* n = normal + l;
        Eigen::Matrix3d u;
        u << n[0], n[W], n[2 * W], n[W], n[3 * W], n[4 * W], n[2 * W], n[4 * W], n[5 * W];
        Eigen::Vector3d delta;
        if (SolveBlock(u, Eigen::Vector3d(bx[l], by[l], bz[l]), min_rcond, &delta)) {
          ddx[l] = delta[0], ddy[l] = delta[1], ddz[l] = delta[2];
          accepted |= 1u << l;
        } else {
          flagged |= 1u << l;
        }
      }
      dx = Load(ddx), dy = Load(ddy), dz = Load(ddz);
    }
    const M apply = FromBits(accepted);
    dx = Select(apply, dx, zero), dy = Select(apply, dy, zero), dz = Select(apply, dz, zero);
    max_correction = Max(max_correction, Max(Abs(dx), Max(Abs(dy), Abs(dz))));
    const V xn = x + dx, yn = y + dy, zn = z + dz;
    Store(out, xn), Store(out + W, yn), Store(out + 2 * W, zn);
    flags_[nxt][g] = flagged;
    resect_pending(g);
  }
  resect_pending(-1);
  PassResult result;
  result.phi = behind_any != 0 ? std::numeric_limits<double>::infinity() : Sum(phi);
  result.max_correction = MaxLane(max_correction);
  return result;
}

void PackedNetwork::AccumulateCameraSystems(std::span<const CameraParams> cameras, bool staged) {
  const int buffer = staged ? current_ ^ 1 : current_;
  for (int j = 0; j < n_cameras_; ++j) {
    if (!cameras[j].accumulate) continue;
    std::fill_n(accumulators_.data() + static_cast<size_t>(j) * kCameraAccumulators * W,
                kCameraAccumulators * W, 0.0);
  }
  for (int g = 0; g < n_groups_; ++g) {
    const Group& group = groups_[g];
    const double* xyz = xyz_[buffer].data() + g * 3 * W;
    ResectGroup(group, cameras, xyz, xyz + W, xyz + 2 * W, flags_[buffer][g]);
  }
}

void PackedNetwork::ResectGroup(const Group& group, std::span<const CameraParams> cameras,
                                const double* x, const double* y, const double* z,
                                LaneBits flagged) {
  const V vx = Load(x), vy = Load(y), vz = Load(z);
  int held = -1;  // a slot waiting for a partner
  for (int k = group.slots_begin; k < group.slots_end; ++k) {
    if (!cameras[slot_camera_[k]].accumulate) continue;
    if (held < 0) {
      held = k;
      continue;
    }
    const int j0 = slot_camera_[held], j1 = slot_camera_[k];
    ResectTwo(cameras[j0], slot_data_.data() + held * 4 * W, slot_used_[held] & ~flagged,
              accumulators_.data() + static_cast<size_t>(j0) * kCameraAccumulators * W, cameras[j1],
              slot_data_.data() + k * 4 * W, slot_used_[k] & ~flagged,
              accumulators_.data() + static_cast<size_t>(j1) * kCameraAccumulators * W, vx, vy, vz);
    held = -1;
  }
  if (held >= 0) {
    const int j = slot_camera_[held];
    Resect(cameras[j], slot_data_.data() + held * 4 * W, slot_used_[held] & ~flagged, vx, vy, vz,
           accumulators_.data() + static_cast<size_t>(j) * kCameraAccumulators * W);
  }
}

}  // namespace sepadj::sweep
