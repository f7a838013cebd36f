#include "core/detect/centroid_detector.h"

#include <immintrin.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <numbers>
#include <string>
#include <type_traits>

namespace sepadj {
namespace {

constexpr int kBlock = 64;           // pixels of one bit mask in the scan
constexpr int kHistogramBins = 256;  // of a tile's background samples, above their minimum

std::string Num(double x) {
  char buffer[32];
  std::snprintf(buffer, sizeof buffer, "%g", x);
  return buffer;
}

// The scan compares each pixel with a threshold row (the tile thresholds of
// the current row of tiles, one per pixel): no per-tile bookkeeping in the
// inner loop, and tiles do not cut runs.
//
// Bit i of the result: p[i] > t[i], for 64 pixels.
template <class Pixel>
inline uint64_t AboveMask(const Pixel* p, const Pixel* t) {
#if defined(__AVX2__)
  auto load = [](const Pixel* q) {
    return _mm256_loadu_si256(reinterpret_cast<const __m256i*>(q));
  };
  const __m256i zero = _mm256_setzero_si256();
  if constexpr (sizeof(Pixel) == 1) {
    // p > t <=> the saturating difference p - t is not 0.
    const __m256i a = _mm256_subs_epu8(load(p), load(t));
    const __m256i b = _mm256_subs_epu8(load(p + 32), load(t + 32));
    const uint32_t low = ~static_cast<uint32_t>(_mm256_movemask_epi8(_mm256_cmpeq_epi8(a, zero)));
    const uint32_t high = ~static_cast<uint32_t>(_mm256_movemask_epi8(_mm256_cmpeq_epi8(b, zero)));
    return static_cast<uint64_t>(low) | (static_cast<uint64_t>(high) << 32);
  } else {
    auto half = [&](const Pixel* q, const Pixel* r) {  // 32 pixels
      const __m256i a = _mm256_cmpeq_epi16(_mm256_subs_epu16(load(q), load(r)), zero);
      const __m256i b = _mm256_cmpeq_epi16(_mm256_subs_epu16(load(q + 16), load(r + 16)), zero);
      // Words to bytes (in-lane pack), then the 64-bit quarters back in order.
      const __m256i packed = _mm256_permute4x64_epi64(_mm256_packs_epi16(a, b), 0xD8);
      return ~static_cast<uint32_t>(_mm256_movemask_epi8(packed));
    };
    return static_cast<uint64_t>(half(p, t)) | (static_cast<uint64_t>(half(p + 32, t + 32)) << 32);
  }
#else
  uint64_t mask = 0;
  for (int i = 0; i < 64; ++i) mask |= static_cast<uint64_t>(p[i] > t[i]) << i;
  return mask;
#endif
}

// Whether any of 256 pixels is above its threshold (dark spans skipped at
// once).
template <class Pixel>
inline bool AnyAbove256(const Pixel* p, const Pixel* t) {
#if defined(__AVX2__)
  auto load = [](const Pixel* q) {
    return _mm256_loadu_si256(reinterpret_cast<const __m256i*>(q));
  };
  constexpr int kLanes = 32 / sizeof(Pixel);
  __m256i any = _mm256_setzero_si256();
  for (int i = 0; i < 256; i += 2 * kLanes) {
    const __m256i a = sizeof(Pixel) == 1 ? _mm256_subs_epu8(load(p + i), load(t + i))
                                         : _mm256_subs_epu16(load(p + i), load(t + i));
    const __m256i b = sizeof(Pixel) == 1
                          ? _mm256_subs_epu8(load(p + i + kLanes), load(t + i + kLanes))
                          : _mm256_subs_epu16(load(p + i + kLanes), load(t + i + kLanes));
    any = _mm256_or_si256(any, _mm256_or_si256(a, b));
  }
  return !_mm256_testz_si256(any, any);
#else
  bool any = false;
  for (int i = 0; i < 256; ++i) any |= p[i] > t[i];
  return any;
#endif
}

#if defined(__AVX2__)
// Bytes of 32 pixels as 0xFF where bit i of `bits` is set.
inline __m256i ExpandBits32(uint32_t bits) {
  const __m256i index = _mm256_setr_epi8(0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1, 2, 2, 2, 2,
                                         2, 2, 2, 2, 3, 3, 3, 3, 3, 3, 3, 3);
  const __m256i bit = _mm256_set1_epi64x(static_cast<int64_t>(0x8040201008040201ull));
  const __m256i spread = _mm256_shuffle_epi8(_mm256_set1_epi32(static_cast<int32_t>(bits)), index);
  return _mm256_cmpeq_epi8(_mm256_and_si256(spread, bit), bit);
}

// Largest of the 64 Mono8 pixels p[i] whose bit i of `segment` is set (0
// if none): one run's part of a scan block, without a loop over its pixels
// (whose varying lengths cost mispredicted branches).
inline int SegmentPeak8(const uint8_t* p, uint64_t segment) {
  const __m256i a = _mm256_and_si256(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(p)),
                                     ExpandBits32(static_cast<uint32_t>(segment)));
  const __m256i b = _mm256_and_si256(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(p + 32)),
                                     ExpandBits32(static_cast<uint32_t>(segment >> 32)));
  const __m256i m = _mm256_max_epu8(a, b);
  __m128i x = _mm_max_epu8(_mm256_castsi256_si128(m), _mm256_extracti128_si256(m, 1));
  x = _mm_max_epu8(x, _mm_srli_si128(x, 8));
  x = _mm_max_epu8(x, _mm_srli_si128(x, 4));
  x = _mm_max_epu8(x, _mm_srli_si128(x, 2));
  x = _mm_max_epu8(x, _mm_srli_si128(x, 1));
  return _mm_cvtsi128_si32(x) & 0xFF;
}

// Bit i: p[i] >= max_value, for 64 Mono8 pixels.
inline uint64_t AtLeastMask8(const uint8_t* p, uint8_t max_value) {
  const __m256i t = _mm256_set1_epi8(static_cast<char>(max_value));
  auto half = [&](const uint8_t* q) {
    const __m256i x = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(q));
    return static_cast<uint32_t>(_mm256_movemask_epi8(_mm256_cmpeq_epi8(_mm256_max_epu8(x, t), x)));
  };
  return static_cast<uint64_t>(half(p)) | (static_cast<uint64_t>(half(p + 32)) << 32);
}
#endif

// sum_{x=0}^{n} x^k for k = 1, 2 (polynomial identities, valid for any
// integer n; exact).
inline int64_t Sum1(int64_t n) { return n * (n + 1) / 2; }
inline int64_t Sum2(int64_t n) { return n * (n + 1) * (2 * n + 1) / 6; }

// Median of 9 by the exchange network of Paeth (Graphics Gems), for floats
// or 8 float lanes at once (branch-free: minps, maxps).
using MedianF8 = float __attribute__((vector_size(32)));
template <class T>
T Median9(T* p) {
  auto sort2 = [](T& a, T& b) {
    const T lo = b < a ? b : a, hi = a < b ? b : a;
    a = lo;
    b = hi;
  };
  sort2(p[1], p[2]);
  sort2(p[4], p[5]);
  sort2(p[7], p[8]);
  sort2(p[0], p[1]);
  sort2(p[3], p[4]);
  sort2(p[6], p[7]);
  sort2(p[1], p[2]);
  sort2(p[4], p[5]);
  sort2(p[7], p[8]);
  sort2(p[0], p[3]);
  sort2(p[5], p[8]);
  sort2(p[4], p[7]);
  sort2(p[3], p[6]);
  sort2(p[1], p[4]);
  sort2(p[2], p[5]);
  sort2(p[4], p[7]);
  sort2(p[4], p[2]);
  sort2(p[6], p[4]);
  sort2(p[4], p[2]);
  return p[4];
}

// Median of n floats: the network for 9, else nth_element.
float Median(float* begin, float* end) {
  if (end - begin == 9) return Median9(begin);
  float* mid = begin + (end - begin) / 2;
  std::nth_element(begin, mid, end);
  return *mid;
}

}  // namespace

std::string_view RejectReasonName(RejectReason reason) {
  switch (reason) {
    case RejectReason::kTooSmall:
      return "too_small";
    case RejectReason::kTooLarge:
      return "too_large";
    case RejectReason::kBorder:
      return "border";
    case RejectReason::kSaturated:
      return "saturated";
    case RejectReason::kElongated:
      return "elongated";
    case RejectReason::kLowFill:
      return "low_fill";
    case RejectReason::kAsymmetric:
      return "asymmetric";
    case RejectReason::kLowContrast:
      return "low_contrast";
    case RejectReason::kCount:
      break;
  }
  return "unknown";
}

Status DetectorOptions::Validate() const {
  auto bad = [](const std::string& what) { return Status(Error{"detector options: " + what}); };
  if (tile_px < 16 || tile_px > 1024) {
    return bad("tile_px " + std::to_string(tile_px) + ": must be 16..1024");
  }
  if (background_step < 1 || background_step > tile_px / 2) {
    return bad("background_step " + std::to_string(background_step) + ": must be 1..tile_px/2");
  }
  if (!(threshold_sigmas > 0))
    return bad("threshold_sigmas " + Num(threshold_sigmas) + ": must be > 0");
  if (!(min_threshold_dn >= 0))
    return bad("min_threshold_dn " + Num(min_threshold_dn) + ": must be >= 0");
  if (min_area_px < 1) return bad("min_area_px " + std::to_string(min_area_px) + ": must be >= 1");
  if (max_area_px < min_area_px) {
    return bad("max_area_px " + std::to_string(max_area_px) + ": must be >= min_area_px");
  }
  if (!(max_aspect >= 1)) return bad("max_aspect " + Num(max_aspect) + ": must be >= 1");
  if (!(min_fill >= 0 && min_fill <= 1))
    return bad("min_fill " + Num(min_fill) + ": must be in [0, 1]");
  if (!(max_asymmetry >= 0)) return bad("max_asymmetry " + Num(max_asymmetry) + ": must be >= 0");
  if (max_saturated_px < 0) return bad("max_saturated_px: must be >= 0");
  if (!(min_contrast_dn >= 0))
    return bad("min_contrast_dn " + Num(min_contrast_dn) + ": must be >= 0");
  if (!(aperture_margin_px >= 0 && aperture_margin_px <= 20)) {
    return bad("aperture_margin_px " + Num(aperture_margin_px) + ": must be in [0, 20]");
  }
  if (centroid_iterations < 1 || centroid_iterations > 20) {
    return bad("centroid_iterations " + std::to_string(centroid_iterations) + ": must be 1..20");
  }
  if (!(electrons_per_dn >= 0))
    return bad("electrons_per_dn " + Num(electrons_per_dn) + ": must be >= 0");
  if (!(search_px > 0)) return bad("search_px " + Num(search_px) + ": must be > 0");
  if (full_frame_interval < 1) return bad("full_frame_interval: must be >= 1");
  if (max_runs < 1 || max_blobs < 1 || max_detections < 1) return bad("capacities must be >= 1");
  return Status::Ok();
}

Result<CentroidDetector> CentroidDetector::Create(const DetectorOptions& options, int width,
                                                  int height) {
  if (Status s = options.Validate(); !s.ok()) return Error{s.message()};
  if (width < 1 || height < 1 || width > 65535 || height > 65535) {
    return Error{"detector: frame size " + std::to_string(width) + " x " + std::to_string(height) +
                 ": must be 1..65535 px each"};
  }
  return CentroidDetector(options, width, height);
}

CentroidDetector::CentroidDetector(const DetectorOptions& options, int width, int height)
    : options_(options), width_(width), height_(height) {
  tiles_x_ = (width + options.tile_px - 1) / options.tile_px;
  tiles_y_ = (height + options.tile_px - 1) / options.tile_px;
  const size_t tiles = static_cast<size_t>(tiles_x_) * tiles_y_;
  tile_level_.resize(tiles);
  tile_noise_.resize(tiles);
  tile_threshold_.resize(tiles);
  tile_threshold_int_.resize(tiles);
  tile_scratch_.resize(2 * tiles + 32);
  const int per_side = (options.tile_px + options.background_step - 1) / options.background_step;
  samples_.resize(static_cast<size_t>(per_side) * per_side + 1);
  threshold_row_.resize(2 * (static_cast<size_t>(width) + kBlock));
  runs_.resize(options.max_runs);
  run_blob_.resize(options.max_runs);
  run_next_.resize(options.max_runs);
  // A blob's box grown by 2 holds at most this many pixels above the step.
  blobs_.resize(options.max_blobs);
  detections_.resize(options.max_detections);
  tile_detections_.assign(tiles, -1);
  next_detection_.resize(options.max_detections);
}

Status CentroidDetector::CheckFrame(const ImageView& frame) const {
  if (!frame.IsConsistent()) {
    return Error{"detector: inconsistent frame view (null data, size, stride or bit depth)"};
  }
  if (frame.width != width_ || frame.height != height_) {
    return Error{"detector: frame is " + std::to_string(frame.width) + " x " +
                 std::to_string(frame.height) + ", the detector was sized for " +
                 std::to_string(width_) + " x " + std::to_string(height_)};
  }
  return Status::Ok();
}

double CentroidDetector::ThresholdAt(int u, int v) const {
  const int tx = std::clamp(u / options_.tile_px, 0, tiles_x_ - 1);
  const int ty = std::clamp(v / options_.tile_px, 0, tiles_y_ - 1);
  return tile_threshold_[static_cast<size_t>(ty) * tiles_x_ + tx];
}

double CentroidDetector::BackgroundAt(int u, int v) const {
  const int tx = std::clamp(u / options_.tile_px, 0, tiles_x_ - 1);
  const int ty = std::clamp(v / options_.tile_px, 0, tiles_y_ - 1);
  return tile_level_[static_cast<size_t>(ty) * tiles_x_ + tx];
}

template <class Pixel>
void CentroidDetector::EstimateBackground(const ImageView& frame) {
  const int tile = options_.tile_px, step = options_.background_step;
  const size_t tiles = tile_level_.size();
  float* raw_level = tile_scratch_.data();
  float* raw_noise = raw_level + tiles;
  int32_t value_part[4][kHistogramBins] = {};  // Mono8
  for (int ty = 0; ty < tiles_y_; ++ty) {
    for (int tx = 0; tx < tiles_x_; ++tx) {
      const int u0 = tx * tile, u1 = std::min(width_, u0 + tile);
      const int v0 = ty * tile, v1 = std::min(height_, v0 + tile);
      const int su = u0 + std::min(step / 2, u1 - u0 - 1),
                sv = v0 + std::min(step / 2, v1 - v0 - 1);
      // Median, a robust sigma from the lower half (median minus its 16th
      // percentile: targets and glints only ever add to the upper half),
      // then mean and std of the samples within 4 robust sigma of the median.
      //
      // The order statistics and the clipped sums come from a histogram of
      // the samples above their minimum when everything they need lies in
      // its first kHistogramBins - 1 bins (background noise always does; a
      // brighter pixel only lands in the last bin, above all of them): the
      // same figures as by selection, without sorting. Otherwise selection.
      // Mono8: the histogram holds every value (`exact`), never selection.
      //
      // Four partial histograms, so that runs of equal samples (the noise is
      // a few DN) do not wait for each other's increments; only the bins up
      // to the largest sample are used.
      int n = 0, low = std::numeric_limits<Pixel>::max(), high = 0;
      constexpr bool exact = sizeof(Pixel) == 1;
      uint16_t* smp = samples_.data();
      int32_t histogram[kHistogramBins];
      int bins = 0;
      if constexpr (exact) {
        // Straight into histograms of the values (kept zero between tiles).
        for (int v = sv; v < v1; v += step) {
          const Pixel* row = reinterpret_cast<const Pixel*>(frame.data + v * frame.stride_bytes);
          for (int u = su; u < u1; u += step, ++n) {
            const int x = row[u];
            ++value_part[n & 3][x];
            low = std::min(low, x);
            high = std::max(high, x);
          }
        }
        bins = high - low + 1;
        for (int k = 0; k < bins; ++k) {
          auto& h = value_part;
          const int x = low + k;
          histogram[k] = (h[0][x] + h[1][x]) + (h[2][x] + h[3][x]);
          h[0][x] = h[1][x] = h[2][x] = h[3][x] = 0;
        }
      } else {
        for (int v = sv; v < v1; v += step) {
          const Pixel* row = reinterpret_cast<const Pixel*>(frame.data + v * frame.stride_bytes);
          for (int u = su; u < u1; u += step) {
            const int x = row[u];
            samples_[n++] = static_cast<uint16_t>(x);
            low = std::min(low, x);
            high = std::max(high, x);
          }
        }
        bins = std::min(high - low, kHistogramBins - 1) + 1;
        int32_t part[4][kHistogramBins];
        for (auto& h : part) std::fill(h, h + bins, 0);
        int i4 = 0;
        for (; i4 + 4 <= n; i4 += 4) {
          for (int k = 0; k < 4; ++k) ++part[k][std::min(smp[i4 + k] - low, kHistogramBins - 1)];
        }
        for (; i4 < n; ++i4) ++part[0][std::min(smp[i4] - low, kHistogramBins - 1)];
        for (int k = 0; k < bins; ++k)
          histogram[k] = (part[0][k] + part[1][k]) + (part[2][k] + part[3][k]);
      }
      const int k16 = (n * 16) / 100;
      // (The order statistics below stop at the last filled bin, < bins.)
      int median = 0, p16 = 0, bin = 0, below = 0;
      while (below + histogram[bin] <= k16) below += histogram[bin++];
      p16 = low + bin;
      while (below + histogram[bin] <= n / 2) below += histogram[bin++];
      median = low + bin;
      const bool by_histogram = exact || bin < kHistogramBins - 1;
      if (!by_histogram) {
        std::nth_element(smp, smp + n / 2, smp + n);
        median = smp[n / 2];
        std::nth_element(smp, smp + k16, smp + n / 2);
        p16 = smp[k16];
      }
      const double robust = std::max(static_cast<double>(median - p16), 0.5);
      const double half_window = std::max(4 * robust, 2.0);
      const double lo = median - half_window, hi = median + half_window;
      double sum = 0, sum2 = 0;
      int count = 0;
      const int first = std::max(low, static_cast<int>(std::ceil(lo)));
      const int last = static_cast<int>(std::floor(hi));
      if (by_histogram && (exact || last - low < kHistogramBins - 1)) {
        for (int x = first, end = std::min(last, low + bins - 1); x <= end; ++x) {
          const int k = histogram[x - low];
          sum += static_cast<double>(k) * x;
          sum2 += static_cast<double>(k) * x * x;
          count += k;
        }
      } else {
        for (int i = 0; i < n; ++i) {
          const double x = smp[i];
          if (x >= lo && x <= hi) {
            sum += x;
            sum2 += x * x;
            ++count;
          }
        }
      }
      const size_t t = static_cast<size_t>(ty) * tiles_x_ + tx;
      const double mean = count > 0 ? sum / count : median;
      raw_level[t] = static_cast<float>(mean);
      raw_noise[t] = static_cast<float>(
          count > 1 ? std::sqrt(std::max(0.0, sum2 / count - mean * mean)) : robust);
    }
  }
  // 3x3 median over the tiles (a tile filled by a large target takes its
  // neighbours' values).
  // Interior tiles 8 at a time (the same exchange network in vector lanes;
  // the last group of a row overlaps the one before), the border one by one.
  const bool vector_median = tiles_x_ >= 10 && tiles_y_ >= 3;
  if (vector_median) {
    for (int which = 0; which < 2; ++which) {
      const float* raw = which == 0 ? raw_level : raw_noise;
      float* out = (which == 0 ? tile_level_ : tile_noise_).data();
      for (int ty = 1; ty + 1 < tiles_y_; ++ty) {
        for (int tx = 1;; tx = std::min(tx + 8, tiles_x_ - 9)) {
          MedianF8 w[9];
          for (int dy = -1; dy <= 1; ++dy) {
            for (int dx = -1; dx <= 1; ++dx) {
              std::memcpy(&w[(dy + 1) * 3 + dx + 1],
                          raw + static_cast<size_t>(ty + dy) * tiles_x_ + tx + dx,
                          sizeof(MedianF8));
            }
          }
          const MedianF8 m = Median9(w);
          std::memcpy(out + static_cast<size_t>(ty) * tiles_x_ + tx, &m, sizeof m);
          if (tx == tiles_x_ - 9) break;
        }
      }
    }
  }
  float window[9];
  for (int ty = 0; ty < tiles_y_; ++ty) {
    for (int tx = 0; tx < tiles_x_; ++tx) {
      if (vector_median && ty > 0 && ty + 1 < tiles_y_ && tx > 0 && tx + 1 < tiles_x_) continue;
      for (int which = 0; which < 2; ++which) {
        const float* raw = which == 0 ? raw_level : raw_noise;
        int n = 0;
        for (int dy = -1; dy <= 1; ++dy) {
          for (int dx = -1; dx <= 1; ++dx) {
            const int x = tx + dx, y = ty + dy;
            if (x >= 0 && y >= 0 && x < tiles_x_ && y < tiles_y_) {
              window[n++] = raw[static_cast<size_t>(y) * tiles_x_ + x];
            }
          }
        }
        const float m = Median(window, window + n);
        (which == 0 ? tile_level_ : tile_noise_)[static_cast<size_t>(ty) * tiles_x_ + tx] = m;
      }
    }
  }
  float* copy = tile_scratch_.data();
  std::copy(tile_level_.begin(), tile_level_.end(), copy);
  const float global_level = Median(copy, copy + tiles);
  std::copy(tile_noise_.begin(), tile_noise_.end(), copy);
  const float global_noise = Median(copy, copy + tiles);
  if (options_.threshold_mode == ThresholdMode::kGlobal) {
    std::fill(tile_level_.begin(), tile_level_.end(), global_level);
    std::fill(tile_noise_.begin(), tile_noise_.end(), global_noise);
  }
  for (size_t t = 0; t < tiles; ++t) {
    const double threshold = tile_level_[t] + std::max(options_.threshold_sigmas * tile_noise_[t],
                                                       options_.min_threshold_dn);
    tile_threshold_[t] = static_cast<float>(threshold);
    // pixel > threshold  <=>  pixel > floor(threshold) for integer pixels.
    tile_threshold_int_[t] = static_cast<int32_t>(std::floor(threshold));
  }
  std::copy(tile_threshold_.begin(), tile_threshold_.end(), copy);
  summary_.background_dn = global_level;
  summary_.noise_dn = global_noise;
  summary_.threshold_dn = Median(copy, copy + tiles);
  have_background_ = true;
}

template <class Pixel>
bool CentroidDetector::ScanRuns(const ImageView& frame, int u0, int v0, int u1, int v1) {
  run_count_ = 0;
  Run* runs = runs_.data();
  const int capacity = options_.max_runs;
  auto find = [runs](int32_t i) {
    while (runs[i].parent != i) {
      runs[i].parent = runs[runs[i].parent].parent;  // path halving
      i = runs[i].parent;
    }
    return i;
  };
  // The threshold row: pixel u of a row of tiles against thr[u] (its tile's
  // integer threshold: pixel > threshold <=> pixel > floor(threshold); the
  // thresholds are >= 0, the level being a mean of pixel values and the
  // step >= 0). Filled for [u0, u1 + kBlock) whenever the row of tiles
  // changes; past the frame's width it never lets a pixel through.
  Pixel* thr = reinterpret_cast<Pixel*>(threshold_row_.data());
  constexpr int kPixelMax = std::numeric_limits<Pixel>::max();
  const int tile = options_.tile_px;
  const int fill_end = std::min(u1 + kBlock, width_ + kBlock);
  int thr_tile_row = -1;
  const int max_value = frame.MaxValue();
  int prev_begin = 0, prev_end = 0;
  for (int v = v0; v <= v1; ++v) {
    const Pixel* row = reinterpret_cast<const Pixel*>(frame.data + v * frame.stride_bytes);
    if (v / tile != thr_tile_row) {
      thr_tile_row = v / tile;
      const int32_t* thresholds =
          tile_threshold_int_.data() + static_cast<size_t>(thr_tile_row) * tiles_x_;
      for (int u = u0; u < fill_end;) {
        const int tx = u / tile;
        const int end = std::min(fill_end, (tx + 1) * tile);
        const Pixel value =
            tx < tiles_x_ ? static_cast<Pixel>(std::clamp<int32_t>(thresholds[tx], 0, kPixelMax))
                          : static_cast<Pixel>(kPixelMax);
        std::fill(thr + u, thr + end, value);
        u = end;
      }
    }
    const int cur_begin = run_count_;
    int p = prev_begin;  // first previous-row run that may touch the next run
    bool open = false;
    int start = 0, peak = 0, saturated = 0;
    bool ok = true;
    auto close = [&](int end) {
      if (run_count_ == capacity) {
        ok = false;
        return;
      }
      const int32_t id = run_count_++;
      runs[id] = Run{v, start, end, id, peak, saturated};
      while (p < prev_end && runs[p].x1 + 1 < start) ++p;
      for (int q = p; q < prev_end && runs[q].x0 <= end + 1; ++q) {
        const int32_t a = find(q), b = find(id);
        if (a != b) {
          if (a < b) {
            runs[b].parent = a;
          } else {
            runs[a].parent = b;
          }
        }
      }
      open = false;
    };
    int checked = u0;  // [.., checked) was tested as one dark span and failed
    for (int b = u0; b <= u1 && ok;) {
      // Dark spans of 4 blocks, no run open: one test.
      if (!open && b >= checked) {
        while (b + 4 * kBlock - 1 <= u1 && !AnyAbove256(row + b, thr + b)) b += 4 * kBlock;
        if (b > u1) break;
        checked = b + 4 * kBlock;
      }
      const int n = std::min(kBlock, u1 - b + 1);
      uint64_t mask = 0;
      if (b + kBlock <= width_) {
        mask = AboveMask(row + b, thr + b);
        if (n < kBlock) mask &= (uint64_t{1} << n) - 1;
      } else {
        for (int i = 0; i < n; ++i) mask |= static_cast<uint64_t>(row[b + i] > thr[b + i]) << i;
      }
      if (mask == 0) {
        if (open) close(b - 1);
        b += n;
        continue;
      }
      // Runs from the block's bit mask: only the pixels of runs are read
      // one by one (Mono8 and a whole block: by masks of the block).
#if defined(__AVX2__)
      constexpr bool kVectorPeak = sizeof(Pixel) == 1;
#else
      constexpr bool kVectorPeak = false;
#endif
      const bool vector_peak = kVectorPeak && b + kBlock <= width_;
      uint64_t saturated_mask = 0;
#if defined(__AVX2__)
      if constexpr (kVectorPeak) {
        if (vector_peak) {
          saturated_mask = AtLeastMask8(reinterpret_cast<const uint8_t*>(row + b),
                                        static_cast<uint8_t>(max_value));
        }
      }
#endif
      int i = 0;
      while (i < n && ok) {
        if (open) {
          const uint64_t below = ~mask >> i;
          const int length = below == 0 ? kBlock - i : __builtin_ctzll(below);
#if defined(__AVX2__)
          if constexpr (kVectorPeak) {
            if (vector_peak) {
              const uint64_t segment =
                  (length == kBlock ? ~uint64_t{0} : (uint64_t{1} << length) - 1) << i;
              peak =
                  std::max(peak, SegmentPeak8(reinterpret_cast<const uint8_t*>(row + b), segment));
              saturated += __builtin_popcountll(saturated_mask & segment);
            }
          }
#endif
          if (!vector_peak) {
            for (int u = b + i; u < b + i + length; ++u) {
              const int x = row[u];
              peak = std::max(peak, x);
              saturated += x >= max_value;
            }
          }
          i += length;
          if (i < n) close(b + i - 1);
        } else {
          const uint64_t above = mask >> i;
          if (above == 0) break;
          i += __builtin_ctzll(above);
          open = true;
          start = b + i;
          peak = 0;
          saturated = 0;
        }
      }
      b += n;
    }
    if (open && ok) close(u1);
    if (!ok) return false;
    prev_begin = cur_begin;
    prev_end = run_count_;
  }
  return true;
}

void CentroidDetector::LabelBlobs() {
  blob_count_ = 0;
  Run* runs = runs_.data();
  for (int i = 0; i < run_count_; ++i) {
    int32_t r = i;
    while (runs[r].parent != r) r = runs[r].parent;
    runs[i].parent = r;  // full compression: roots come first in raster order
    int b;
    if (r == i) {
      if (blob_count_ == options_.max_blobs) {
        summary_.overflow = true;
        run_blob_[i] = -1;
        continue;
      }
      b = blob_count_++;
      blobs_[b] = Blob{};
      Blob& blob = blobs_[b];
      blob.x0 = runs[i].x0;
      blob.x1 = runs[i].x1;
      blob.y0 = blob.y1 = runs[i].y;
      blob.ox = runs[i].x0;
      blob.oy = runs[i].y;
    } else {
      b = run_blob_[r];
      if (b < 0) {
        run_blob_[i] = -1;
        continue;
      }
    }
    run_blob_[i] = b;
    run_next_[i] = -1;
    if (blobs_[b].last_run >= 0) run_next_[blobs_[b].last_run] = i;
    if (blobs_[b].first_run < 0) blobs_[b].first_run = i;
    blobs_[b].last_run = i;
    Blob& blob = blobs_[b];
    const Run& run = runs[i];
    const int n = run.x1 - run.x0 + 1;
    blob.area += n;
    ++blob.runs;
    blob.x0 = std::min(blob.x0, run.x0);
    blob.x1 = std::max(blob.x1, run.x1);
    blob.y1 = std::max(blob.y1, run.y);
    blob.peak = std::max(blob.peak, run.peak);
    blob.saturated += run.saturated;
    // Exact in 64-bit integers (|x|, |y| < 65536 about the blob's first pixel).
    const int64_t a = run.x0 - static_cast<int64_t>(blob.ox),
                  e = run.x1 - static_cast<int64_t>(blob.ox);
    const int64_t y = run.y - static_cast<int64_t>(blob.oy);
    const int64_t s1 = Sum1(e) - Sum1(a - 1), s2 = Sum2(e) - Sum2(a - 1);
    blob.m[0] += static_cast<double>(s1);
    blob.m[1] += static_cast<double>(n * y);
    blob.m[2] += static_cast<double>(s2);
    blob.m[3] += static_cast<double>(y * s1);
    blob.m[4] += static_cast<double>(n * y * y);
  }
}

namespace {

struct Shape {
  Eigen::Vector2d centroid;
  double aspect = 1, fill = 1, asymmetry = 0;
  double l1 = 1, l2 = 1;      // principal variances
  double cos1 = 1, sin1 = 0;  // direction of the first axis
};

// Shape of a blob from its (weighted) moment sums about an origin:
// [x, y, xx, xy, yy] and, when `third` (the asymmetry), [xxx, xxy, xyy,
// yyy]; `pixel_variance` is 1/12 for a binary blob (each pixel a unit
// square), 0 for an intensity image. No transcendental calls: the axis from
// the half-angle formulas of theta = atan2(2 cxy, cxx - cyy) / 2 (its sign
// does not matter: the asymmetry is even in each axis).
Shape MomentShape(double area, const double* m, double pixel_variance, bool third) {
  const double ia = 1.0 / area;
  const double mx = m[0] * ia, my = m[1] * ia;
  const double exx = m[2] * ia, exy = m[3] * ia, eyy = m[4] * ia;
  // Each pixel is a unit square: its own extent adds 1/12 to the variances.
  const double cxx = exx - mx * mx + pixel_variance, cyy = eyy - my * my + pixel_variance;
  const double cxy = exy - mx * my;
  const double half_trace = 0.5 * (cxx + cyy), half_difference = 0.5 * (cxx - cyy);
  const double root = std::sqrt(half_difference * half_difference + cxy * cxy);
  const double l1 = half_trace + root, l2 = std::max(half_trace - root, 1e-12);
  Shape shape;
  shape.centroid = {mx, my};
  shape.aspect = std::sqrt(l1 / l2);
  shape.l1 = l1;
  shape.l2 = l2;
  shape.fill = area / (4 * std::numbers::pi * std::sqrt(l1 * l2));
  if (root > 0) {
    const double cos2 = std::clamp(half_difference / root, -1.0, 1.0);  // cos 2 theta
    shape.cos1 = std::sqrt(0.5 * (1 + cos2));
    shape.sin1 = std::copysign(std::sqrt(0.5 * (1 - cos2)), cxy);
  }
  if (third) {
    const double m30 = m[5] * ia - 3 * mx * exx + 2 * mx * mx * mx;
    const double m21 = m[6] * ia - 2 * mx * exy - my * exx + 2 * mx * mx * my;
    const double m12 = m[7] * ia - 2 * my * exy - mx * eyy + 2 * my * my * mx;
    const double m03 = m[8] * ia - 3 * my * eyy + 2 * my * my * my;
    const double c = shape.cos1, s = shape.sin1;
    const double g1 = c * c * c * m30 + 3 * c * c * s * m21 + 3 * c * s * s * m12 + s * s * s * m03;
    const double g2 =
        -s * s * s * m30 + 3 * s * s * c * m21 - 3 * s * c * c * m12 + c * c * c * m03;
    const double a1 = g1 / (l1 * std::sqrt(l1)), a2 = g2 / (l2 * std::sqrt(l2));
    shape.asymmetry = std::sqrt(a1 * a1 + a2 * a2);
  }
  return shape;
}

Shape BlobShape(double area, const std::array<double, 5>& m, double ox, double oy) {
  Shape shape = MomentShape(area, m.data(), 1.0 / 12, false);
  shape.centroid += Eigen::Vector2d(ox, oy);
  return shape;
}

// Eight float lanes (GCC/Clang vector extensions: AVX2 on x86-64-v3, SSE
// pairs or scalar code elsewhere, one source). The per-blob passes below run
// over pixel rows eight at a time with masks instead of branches.
using F8 = float __attribute__((vector_size(32)));
using I8 = int32_t __attribute__((vector_size(32)));
constexpr F8 kLane = {0, 1, 2, 3, 4, 5, 6, 7};

inline F8 Splat(float x) { return F8{} + x; }
inline double Total(F8 v) {
  // Pairwise, in double.
#if defined(__AVX2__)
  const __m256d s = _mm256_add_pd(_mm256_cvtps_pd(_mm256_castps256_ps128(v)),
                                  _mm256_cvtps_pd(_mm256_extractf128_ps(v, 1)));
  const __m128d t = _mm_add_pd(_mm256_castpd256_pd128(s), _mm256_extractf128_pd(s, 1));
  return _mm_cvtsd_f64(_mm_add_sd(t, _mm_unpackhi_pd(t, t)));
#else
  double s[4];
  for (int i = 0; i < 4; ++i) s[i] = static_cast<double>(v[i]) + static_cast<double>(v[i + 4]);
  return (s[0] + s[2]) + (s[1] + s[3]);
#endif
}
inline F8 Select(I8 mask, F8 a) { return mask ? a : F8{}; }
// min(max(a, 0), 1) for a not NaN.
inline F8 Clamp01(F8 a) {
#if defined(__AVX__)
  return _mm256_min_ps(_mm256_max_ps(a, F8{}), F8{} + 1.0f);
#else
  a = a > 1.0f ? F8{} + 1.0f : a;
  return a < 0.0f ? F8{} : a;
#endif
}
inline F8 Sqrt(F8 x) {
#if defined(__AVX__)
  return _mm256_sqrt_ps(x);
#else
  F8 r;
  for (int i = 0; i < 8; ++i) r[i] = std::sqrt(x[i]);
  return r;
#endif
}
using U8x8 = uint8_t __attribute__((vector_size(8)));
using U16x8 = uint16_t __attribute__((vector_size(16)));
// Pixels row[u .. u + 7] as floats minus `ref`, in one load; lanes at or
// past the row's end (`width`) are not read (0). The callers mask the lanes
// past their segment.
template <class Pixel>
inline F8 Load8(const Pixel* row, int u, int width, float ref) {
#if defined(__AVX2__)
  // Straight from the row into the widening conversion (GCC 12 converts
  // 8-bit lanes to float one by one otherwise).
  __m128i q;
  if (u + 8 <= width) [[likely]] {
    q = sizeof(Pixel) == 1 ? _mm_loadl_epi64(reinterpret_cast<const __m128i*>(row + u))
                           : _mm_loadu_si128(reinterpret_cast<const __m128i*>(row + u));
  } else {
    alignas(16) Pixel p[16 / sizeof(Pixel)] = {};
    for (int i = 0; u + i < width; ++i) p[i] = row[u + i];
    q = _mm_load_si128(reinterpret_cast<const __m128i*>(p));
  }
  if constexpr (std::is_same_v<Pixel, uint8_t>) {
    return _mm256_cvtepi32_ps(_mm256_cvtepu8_epi32(q)) - ref;
  } else {
    return _mm256_cvtepi32_ps(_mm256_cvtepu16_epi32(q)) - ref;
  }
#else
  using P8 = std::conditional_t<std::is_same_v<Pixel, uint8_t>, U8x8, U16x8>;
  static_assert(sizeof(P8) == 8 * sizeof(Pixel));
  P8 p;
  if (u + 8 <= width) {
    std::memcpy(&p, row + u, sizeof p);
  } else {
    p = P8{};
    for (int i = 0; u + i < width; ++i) p[i] = row[u + i];
  }
  return __builtin_convertvector(__builtin_convertvector(p, I8), F8) - ref;
#endif
}

}  // namespace

template <class Pixel>
bool CentroidDetector::Measure(const ImageView& frame, const Blob& blob,
                               const Eigen::Vector2d& centroid, Detection* out) {
  const double radius = std::sqrt(blob.area / std::numbers::pi) + options_.aperture_margin_px;
  const double ring_in = radius + 1.0, ring_out = radius + 3.0;
  Eigen::Vector2d c = centroid;
  // Everything read must be inside the frame, for the first and any later
  // centre (which moves by well under a pixel).
  const double reach = ring_out + 1.5;
  if (c.x() - reach < 0 || c.y() - reach < 0 || c.x() + reach > width_ - 1 ||
      c.y() + reach > height_ - 1) {
    Reject(RejectReason::kBorder);
    return false;
  }
  auto row_at = [&frame](int v) {
    return reinterpret_cast<const Pixel*>(frame.data + v * frame.stride_bytes);
  };
  const int width = width_;
  const int tx = std::clamp(static_cast<int>(c.x()) / options_.tile_px, 0, tiles_x_ - 1);
  const int ty = std::clamp(static_cast<int>(c.y()) / options_.tile_px, 0, tiles_y_ - 1);
  const size_t tile = static_cast<size_t>(ty) * tiles_x_ + tx;
  const double noise = std::max(static_cast<double>(tile_noise_[tile]), 0.3);
  const double noise2 = noise * noise;
  // All sums are over pixel values minus the tile's level (`ref`), in float
  // lanes: no cancellation of large levels (16-bit data), and the plane
  // below is in these units (q0 = level at c0 - ref).
  const float ref = tile_level_[tile];

  // Local background: a plane (or level) fitted to the annulus
  // ring_in < r <= ring_out about the first centre, twice, the second time
  // without the pixels that the first fit leaves above 4 noise (a
  // neighbour's light). plane = (level at c0, d/du, d/dv).
  const Eigen::Vector2d c0 = c;
  double q0 = 0, p1 = 0, p2 = 0;
  {
    const int bu0 = static_cast<int>(std::floor(c0.x() - ring_out)),
              bu1 = static_cast<int>(std::ceil(c0.x() + ring_out));
    const int bv0 = static_cast<int>(std::floor(c0.y() - ring_out)),
              bv1 = static_cast<int>(std::ceil(c0.y() + ring_out));
    const double in2 = ring_in * ring_in, out2 = ring_out * ring_out;
    const float fin2 = static_cast<float>(in2), fout2 = static_cast<float>(out2);
    for (int pass = 0; pass < 2; ++pass) {
      const float cut =
          pass == 0 ? std::numeric_limits<float>::infinity() : static_cast<float>(4 * noise);
      const F8 fq0 = Splat(static_cast<float>(q0)), fp1 = Splat(static_cast<float>(p1));
      F8 n{}, sx{}, sy{}, sxx{}, sxy{}, syy{}, r0{}, rx{}, ry{}, rr{};
      // The sums of terms in dy are folded in once a row (dy is constant
      // along it): six accumulators in the loop, not ten (with ten the
      // compiler keeps some in memory, a store and a load in their chains).
      auto ring_pass = [&](auto robust_pass) {
        for (int v = bv0; v <= bv1; ++v) {
          const double dy = v - c0.y();
          if (dy * dy > out2) continue;
          const Pixel* row = row_at(v);
          // The ring's pixels of this row, ring_in^2 < r^2 <= ring_out^2: a
          // mask over the ring's bounding square (exact chords do not pay:
          // their scalar work per row costs more than the lanes they save).
          const F8 fdy = Splat(static_cast<float>(dy));
          const F8 dy2 = fdy * fdy;
          const F8 py = fq0 + static_cast<float>(p2 * dy);
          F8 dx = kLane + static_cast<float>(bu0 - c0.x());
          F8 n_row{}, sx_row{}, r0_row{};
          // Every group of the row, also those with no pixel in the ring
          // (zeros only): a test to skip them costs more in mispredicted
          // branches than their arithmetic.
          for (int u = bu0; u <= bu1; u += 8, dx += 8.0f) {
            const F8 r2 = dx * dx + dy2;
            const F8 x = Load8(row, u, width, ref);
            // (Lanes past bu1 are farther than ring_out: no count test.)
            I8 keep = (r2 > fin2) & (r2 <= fout2);
            if constexpr (decltype(robust_pass)::value) keep &= x - (py + fp1 * dx) <= cut;
            const F8 xk = Select(keep, x), dxk = Select(keep, dx);
            n_row += Select(keep, Splat(1.0f));
            sx_row += dxk;
            sxx += dxk * dx;
            r0_row += xk;
            rx += xk * dx;
            rr += xk * x;
          }
          n += n_row;
          sx += sx_row;
          r0 += r0_row;
          sy += n_row * fdy;
          syy += n_row * dy2;
          sxy += sx_row * fdy;
          ry += r0_row * fdy;
        }
      };
      if (pass == 0) {
        ring_pass(std::false_type{});  // (the first pass keeps all)
      } else {
        ring_pass(std::true_type{});
      }
      const double tn = Total(n);
      if (tn < 8) {
        Reject(RejectReason::kBorder);  // no background around it to speak of
        return false;
      }
      const double t0 = Total(r0), trx = Total(rx), tr_y = Total(ry);
      if (options_.background_plane) {
        const double tsx = Total(sx), tsy = Total(sy);
        const double tsxy = Total(sxy);
        Eigen::Matrix3d normal;
        normal << tn, tsx, tsy, tsx, Total(sxx), tsxy, tsy, tsxy, Total(syy);
        const Eigen::Vector3d plane = normal.ldlt().solve(Eigen::Vector3d(t0, trx, tr_y));
        q0 = plane[0];
        p1 = plane[1];
        p2 = plane[2];
      } else {
        q0 = t0 / tn;
        p1 = p2 = 0;
      }
      // The second, robust pass only when the ring holds more than noise
      // (a neighbour's light): residual variance above (2 noise)^2.
      const double residual2 = (Total(rr) - (q0 * t0 + p1 * trx + p2 * tr_y)) / tn;
      if (pass == 0 && !(residual2 > 4 * noise * noise)) break;
    }
  }
  const double p0 = q0 + ref;
  if (blob.peak - p0 < options_.min_contrast_dn) {
    Reject(RejectReason::kLowContrast);
    return false;
  }
  const double shot = options_.electrons_per_dn > 0 ? 1.0 / options_.electrons_per_dn : 0.0;
  const double peak_signal = blob.peak - p0;
  const double snr = peak_signal / std::sqrt(noise2 + std::max(peak_signal, 0.0) * shot);
  const F8 fq0 = Splat(static_cast<float>(q0)), fp1 = Splat(static_cast<float>(p1));
  const F8 fnoise2 = Splat(static_cast<float>(noise2));
  const float fshot = static_cast<float>(shot);
  // The aperture (see below): its first pass, about c0, runs with the
  // symmetry's moments when there is a second one.
  const bool squared = options_.weighting == CentroidWeighting::kSquared;
  const double inner = radius - 0.5, outer = radius + 0.5;
  const double inner2 = inner * inner, outer2 = outer * outer;
  const float finner2 = static_cast<float>(inner2), fouter2 = static_cast<float>(outer2);
  const float fouter = static_cast<float>(outer);
  const bool first_aperture_merged = options_.centroid_iterations > 1;
  F8 first_s0{}, first_sx{}, first_sy{};
  {
    // Symmetry: third moments of J over the blob re-thresholded against the
    // local background plane: the pixels of its bounding box (grown by 2)
    // with J above the threshold step. (An aperture of the blob's size would
    // cut an occluded disc's corners; the frame's tile threshold cuts a
    // target asymmetrically where the background slopes.) Intensity-weighted,
    // so that the pixelisation of the boundary, where J is near the
    // threshold, weighs little. A blob is asymmetric when they exceed
    // max_asymmetry by 3 of their own noise standard deviations (influence
    // of a pixel on the k-th principal third moment: t^3 - 3 l_k t, t its
    // coordinate along the axis). Two passes over the box: the moments,
    // then their noise about the image's centroid and axes.
    const float step_dn = tile_threshold_[tile] - tile_level_[tile];
    const int su0 = std::max(0, blob.x0 - 2), su1 = std::min(width_ - 1, blob.x1 + 2);
    const int sv0 = std::max(0, blob.y0 - 2), sv1 = std::min(height_ - 1, blob.y1 + 2);
    // Calls f(dx, dy, j, mask) for every 8 pixels of the box.
    const float count = static_cast<float>(su1 - su0 + 1);
    auto for_box = [&](auto&& f) {
      for (int v = sv0; v <= sv1; ++v) {
        const double dy = v - c0.y();
        const F8 fdy = Splat(static_cast<float>(dy));
        const F8 py = fq0 + static_cast<float>(p2 * dy);
        const Pixel* row = row_at(v);
        F8 dx = kLane + static_cast<float>(su0 - c0.x()), pos = kLane;
        for (int u = su0; u <= su1; u += 8, dx += 8.0f, pos += 8.0f) {
          const F8 j = Load8(row, u, width, ref) - (py + fp1 * dx);
          const I8 mask = (pos < count) & (j > step_dn);
          f(dx, fdy, j, mask);
        }
      }
    };
    F8 sj{}, m0{}, m1{}, m2{}, m3{}, m4{}, m5{}, m6{}, m7{}, m8{};
    auto moments = [&](F8 dx, F8 dy, F8 j, I8 mask) {
      const F8 jm = Select(mask, j);
      const F8 jx = jm * dx, jy = jm * dy;
      sj += jm;
      m0 += jx;
      m1 += jy;
      m2 += jx * dx;
      m3 += jx * dy;
      m4 += jy * dy;
      m5 += jx * dx * dx;
      m6 += jx * dx * dy;
      m7 += jx * dy * dy;
      m8 += jy * dy * dy;
    };
    if (first_aperture_merged) {
      // One pass over the box and the first aperture's square (both about
      // c0, nearly the same pixels): J once for both.
      const int au0 = static_cast<int>(std::floor(c0.x() - outer)),
                au1 = static_cast<int>(std::ceil(c0.x() + outer));
      const int av0 = static_cast<int>(std::floor(c0.y() - outer)),
                av1 = static_cast<int>(std::ceil(c0.y() + outer));
      const int ru0 = std::min(su0, au0), ru1 = std::max(su1, au1);
      const int rv0 = std::min(sv0, av0), rv1 = std::max(sv1, av1);
      const float box_first = static_cast<float>(su0 - ru0),
                  box_last = static_cast<float>(su1 - ru0);
      auto merged_pass = [&](auto squared_weights) {
        for (int v = rv0; v <= rv1; ++v) {
          const double dy = v - c0.y();
          const bool box_row = v >= sv0 && v <= sv1, aperture_row = dy * dy < outer2;
          if (!box_row && !aperture_row) continue;
          const F8 fdy = Splat(static_cast<float>(dy));
          const F8 dy2 = fdy * fdy;
          const F8 py = fq0 + static_cast<float>(p2 * dy);
          const Pixel* row = row_at(v);
          F8 dx = kLane + static_cast<float>(ru0 - c0.x()), pos = kLane;
          // Sums of J dx^k along the row; the terms in dy are folded in at
          // its end (as in the ring: six accumulators in the loop, not 13).
          F8 j_row{}, jx_row{}, jxx_row{}, aw_row{};
          for (int u = ru0; u <= ru1; u += 8, dx += 8.0f, pos += 8.0f) {
            const F8 j = Load8(row, u, width, ref) - (py + fp1 * dx);
            if (box_row) {
              const F8 jm = Select((pos >= box_first) & (pos <= box_last) & (j > step_dn), j);
              const F8 jx = jm * dx, jxx = jx * dx;
              j_row += jm;
              jx_row += jx;
              jxx_row += jxx;
              m5 += jxx * dx;
            }
            if (aperture_row) {
              // (Lanes outside the aperture's square are outside its circle.)
              const F8 r2 = dx * dx + dy2;
              const F8 a = Select(r2 < fouter2, Clamp01(fouter - Sqrt(r2)));
              F8 w = j;
              if constexpr (decltype(squared_weights)::value) w = Select(j > 0.0f, j * j);
              const F8 aw = a * w;
              aw_row += aw;
              first_sx += aw * dx;
            }
          }
          if (box_row) {
            sj += j_row;
            m0 += jx_row;
            m1 += j_row * fdy;
            m2 += jxx_row;
            m3 += jx_row * fdy;
            m4 += j_row * dy2;
            m6 += jxx_row * fdy;
            m7 += jx_row * dy2;
            m8 += j_row * dy2 * fdy;
          }
          first_s0 += aw_row;
          first_sy += aw_row * fdy;
        }
      };
      if (squared) {
        merged_pass(std::true_type{});
      } else {
        merged_pass(std::false_type{});
      }
    } else {
      for_box(moments);
    }
    const double tsj = Total(sj);
    if (!(tsj > 0)) {
      Reject(RejectReason::kLowContrast);
      return false;
    }
    const std::array<double, 9> m = {Total(m0), Total(m1), Total(m2), Total(m3), Total(m4),
                                     Total(m5), Total(m6), Total(m7), Total(m8)};
    const Shape image = MomentShape(tsj, m.data(), 0.0, true);
    // Below max_asymmetry it passes whatever its noise: the second pass only
    // for the others.
    if (image.asymmetry > options_.max_asymmetry) {
      const float ca = static_cast<float>(image.cos1), sa = static_cast<float>(image.sin1);
      const float icx = static_cast<float>(image.centroid.x()),
                  icy = static_cast<float>(image.centroid.y());
      const float l1x3 = static_cast<float>(3 * image.l1), l2x3 = static_cast<float>(3 * image.l2);
      F8 n1{}, n2{};
      for_box([&](F8 dx, F8 dy, F8 j, I8 mask) {
        const F8 ex = dx - icx, ey = dy - icy;
        const F8 var = Select(mask, fnoise2 + j * fshot);
        const F8 t1 = ca * ex + sa * ey, t2 = ca * ey - sa * ex;
        const F8 h1 = t1 * (t1 * t1 - l1x3), h2 = t2 * (t2 * t2 - l2x3);
        n1 += var * h1 * h1;
        n2 += var * h2 * h2;
      });
      const double sigma1 = std::sqrt(Total(n1)) / tsj / (image.l1 * std::sqrt(image.l1));
      const double sigma2 = std::sqrt(Total(n2)) / tsj / (image.l2 * std::sqrt(image.l2));
      const double noise_asymmetry = std::sqrt(0.5 * (sigma1 * sigma1 + sigma2 * sigma2));
      if (image.asymmetry > options_.max_asymmetry + 3 * noise_asymmetry) {
        Reject(RejectReason::kAsymmetric);
        return false;
      }
    }
  }

  // The aperture centroid, re-centred on itself; the uncertainty sums on the
  // last pass only.
  double flux = 0;
  Eigen::Vector2d var_sum = Eigen::Vector2d::Zero(), slope = Eigen::Vector2d::Ones();
  for (int it = 0; it < options_.centroid_iterations; ++it) {
    const bool last = it + 1 == options_.centroid_iterations;
    const int u0 = static_cast<int>(std::floor(c.x() - outer)),
              u1 = static_cast<int>(std::ceil(c.x() + outer));
    const int v0 = static_cast<int>(std::floor(c.y() - outer)),
              v1 = static_cast<int>(std::ceil(c.y() + outer));
    F8 s0{}, sj{}, sx{}, sy{}, vx{}, vy{}, dfx{}, dfy{};
    auto pass = [&](auto last_pass, auto squared_weights) {
      constexpr bool squared = decltype(squared_weights)::value;
      for (int v = v0; v <= v1; ++v) {
        const double dy = v - c.y();
        if (dy * dy >= outer2) continue;
        const Pixel* row = row_at(v);
        // The aperture's pixels of this row: a mask over its bounding square.
        const int ua = u0, ub = u1;
        const F8 fdy = Splat(static_cast<float>(dy));
        const F8 dy2 = fdy * fdy;
        const F8 py = fq0 + static_cast<float>(p2 * (v - c0.y()));
        F8 dx = kLane + static_cast<float>(ua - c.x());
        F8 plane = py + fp1 * (kLane + static_cast<float>(ua - c0.x()));
        const F8 plane_step = fp1 * 8.0f;
        // (Every group of the row: as in the ring, no test to skip those
        // outside the aperture's chord.)
        for (int u = ua; u <= ub; u += 8, dx += 8.0f, plane += plane_step) {
          const F8 j = Load8(row, u, width, ref) - plane;
          const F8 r2 = dx * dx + dy2;
          const I8 in = r2 < fouter2;  // (lanes past ub are outside the circle)
          const F8 r = Sqrt(r2);
          F8 a = fouter - r;
          a = Clamp01(a);
          a = Select(in, a);
          F8 w = j;
          if constexpr (squared) w = Select(j > 0.0f, j * j);
          const F8 aw = a * w;
          s0 += aw;
          sx += aw * dx;
          sy += aw * fdy;
          if constexpr (decltype(last_pass)::value) {
            sj += a * j;
            const F8 var = fnoise2 + Select(j > 0.0f, j) * fshot;
            F8 adw = a;
            if constexpr (squared) adw = a * Select(j > 0.0f, j + j);
            const F8 g2 = adw * adw * var;
            vx += g2 * dx * dx;
            vy += g2 * dy2;
            const F8 ramp = Select(in & (r2 > finner2), 1.0f / r);
            const F8 wr = w * ramp;
            dfx += wr * dx * dx;
            dfy += wr * dy2;
          }
        }
      }
    };
    if (it == 0 && first_aperture_merged) {
      s0 = first_s0;
      sx = first_sx;
      sy = first_sy;
    } else if (squared) {
      last ? pass(std::true_type{}, std::true_type{}) : pass(std::false_type{}, std::true_type{});
    } else {
      last ? pass(std::true_type{}, std::false_type{}) : pass(std::false_type{}, std::false_type{});
    }
    const double ts0 = Total(s0);
    if (!(ts0 > 0)) {
      Reject(RejectReason::kLowContrast);
      return false;
    }
    const Eigen::Vector2d step(Total(sx) / ts0, Total(sy) / ts0);
    if (!(step.norm() < 2.0)) {  // a centroid that runs away: not a compact blob
      Reject(RejectReason::kAsymmetric);
      return false;
    }
    c += step;
    if (last) {
      var_sum = {Total(vx), Total(vy)};
      slope = {ts0 - Total(dfx), ts0 - Total(dfy)};
      flux = Total(sj);
    }
  }
  out->uv = c;
  out->sigma_px = {std::sqrt(var_sum.x()) / std::abs(slope.x()),
                   std::sqrt(var_sum.y()) / std::abs(slope.y())};
  out->diameter_px = 2 * std::sqrt(blob.area / std::numbers::pi);
  out->peak = blob.peak;
  out->background = p0 + p1 * (c.x() - c0.x()) + p2 * (c.y() - c0.y());
  out->area_px = blob.area;
  out->snr = snr;
  out->flux = flux;
  return true;
}

template <class Pixel>
void CentroidDetector::MeasureBlobs(const ImageView& frame, int u0, int v0, int u1, int v1,
                                    int prediction, const Eigen::Vector2d& eccentricity_px) {
  summary_.blobs += blob_count_;
  for (int b = 0; b < blob_count_; ++b) {
    const Blob& blob = blobs_[b];
    if (blob.area < options_.min_area_px) {
      Reject(RejectReason::kTooSmall);
      continue;
    }
    if (blob.area > options_.max_area_px) {
      Reject(RejectReason::kTooLarge);
      continue;
    }
    if (blob.x0 <= u0 || blob.y0 <= v0 || blob.x1 >= u1 || blob.y1 >= v1) {
      Reject(RejectReason::kBorder);
      continue;
    }
    if (blob.saturated > options_.max_saturated_px) {
      Reject(RejectReason::kSaturated);
      continue;
    }
    const int w = blob.x1 - blob.x0 + 1, h = blob.y1 - blob.y0 + 1;
    if (std::max(w, h) > options_.max_aspect * std::min(w, h)) {
      Reject(RejectReason::kElongated);
      continue;
    }
    const Shape shape = BlobShape(blob.area, blob.m, blob.ox, blob.oy);
    if (shape.aspect > options_.max_aspect) {
      Reject(RejectReason::kElongated);
      continue;
    }
    if (shape.fill < options_.min_fill) {
      Reject(RejectReason::kLowFill);
      continue;
    }
    Detection d;
    if (!Measure<Pixel>(frame, blob, shape.centroid, &d)) continue;
    d.prediction = prediction;
    d.eccentricity_px = eccentricity_px;
    d.uv -= eccentricity_px;
    const Eigen::Vector2d measured = d.uv + eccentricity_px;  // before the correction
    if (prediction >= 0) {
      // Found before through an overlapping window: report once. The
      // earlier detections within 1 px are in the tiles that the box
      // measured +- 1 px touches (lists per tile: no search of them all).
      bool seen = false;
      const int tx0 = std::clamp(static_cast<int>(std::floor(measured.x() - 1)) / options_.tile_px,
                                 0, tiles_x_ - 1);
      const int tx1 = std::clamp(static_cast<int>(std::floor(measured.x() + 1)) / options_.tile_px,
                                 0, tiles_x_ - 1);
      const int ty0 = std::clamp(static_cast<int>(std::floor(measured.y() - 1)) / options_.tile_px,
                                 0, tiles_y_ - 1);
      const int ty1 = std::clamp(static_cast<int>(std::floor(measured.y() + 1)) / options_.tile_px,
                                 0, tiles_y_ - 1);
      for (int ty = ty0; ty <= ty1 && !seen; ++ty) {
        for (int tx = tx0; tx <= tx1 && !seen; ++tx) {
          for (int k = tile_detections_[static_cast<size_t>(ty) * tiles_x_ + tx]; k >= 0 && !seen;
               k = next_detection_[k]) {
            seen =
                (detections_[k].uv + detections_[k].eccentricity_px - measured).squaredNorm() < 1.0;
          }
        }
      }
      if (seen) continue;
    }
    if (detection_count_ == options_.max_detections) {
      summary_.overflow = true;
      return;
    }
    if (prediction >= 0) {
      const int tx = std::clamp(static_cast<int>(std::floor(measured.x())) / options_.tile_px, 0,
                                tiles_x_ - 1);
      const int ty = std::clamp(static_cast<int>(std::floor(measured.y())) / options_.tile_px, 0,
                                tiles_y_ - 1);
      int32_t& head = tile_detections_[static_cast<size_t>(ty) * tiles_x_ + tx];
      next_detection_[detection_count_] = head;
      head = detection_count_;
    }
    detections_[detection_count_++] = d;
    ++summary_.accepted;
  }
}

template <class Pixel>
Status CentroidDetector::Process(const ImageView& frame, std::span<const Prediction> predictions,
                                 bool full_frame) {
  if (Status s = CheckFrame(frame); !s.ok()) return s;
  const DetectionSummary previous = summary_;
  summary_ = DetectionSummary{};
  detection_count_ = 0;
  summary_.full_frame = full_frame;
  if (full_frame || !have_background_) {
    EstimateBackground<Pixel>(frame);
  } else {
    summary_.background_dn = previous.background_dn;
    summary_.noise_dn = previous.noise_dn;
    summary_.threshold_dn = previous.threshold_dn;
  }
  if (full_frame) {
    if (!ScanRuns<Pixel>(frame, 0, 0, width_ - 1, height_ - 1)) summary_.overflow = true;
    summary_.runs = run_count_;
    LabelBlobs();
    MeasureBlobs<Pixel>(frame, 0, 0, width_ - 1, height_ - 1, -1, Eigen::Vector2d::Zero());
    return Status::Ok();
  }
  std::fill(tile_detections_.begin(), tile_detections_.end(), -1);
  for (size_t k = 0; k < predictions.size(); ++k) {
    const Prediction& p = predictions[k];
    const double half = p.radius_px + options_.search_px;
    if (!p.uv.allFinite() || !(half > 0)) continue;
    const int u0 = std::max(0, static_cast<int>(std::floor(p.uv.x() - half)));
    const int u1 = std::min(width_ - 1, static_cast<int>(std::ceil(p.uv.x() + half)));
    const int v0 = std::max(0, static_cast<int>(std::floor(p.uv.y() - half)));
    const int v1 = std::min(height_ - 1, static_cast<int>(std::ceil(p.uv.y() + half)));
    if (u0 > u1 || v0 > v1) continue;
    ++summary_.windows;
    if (!ScanRuns<Pixel>(frame, u0, v0, u1, v1)) summary_.overflow = true;
    summary_.runs += run_count_;
    LabelBlobs();
    MeasureBlobs<Pixel>(frame, u0, v0, u1, v1, static_cast<int>(k), p.eccentricity_px);
  }
  return Status::Ok();
}

Status CentroidDetector::Detect(const ImageView& frame) {
  return frame.format == PixelFormat::kMono8 ? Process<uint8_t>(frame, {}, true)
                                             : Process<uint16_t>(frame, {}, true);
}

Status CentroidDetector::DetectWindows(const ImageView& frame,
                                       std::span<const Prediction> predictions) {
  return frame.format == PixelFormat::kMono8 ? Process<uint8_t>(frame, predictions, false)
                                             : Process<uint16_t>(frame, predictions, false);
}

Status CentroidDetector::Track(const ImageView& frame, std::span<const Prediction> predictions) {
  const bool full =
      predictions.empty() || !have_background_ || track_calls_ % options_.full_frame_interval == 0;
  ++track_calls_;
  return full ? Detect(frame) : DetectWindows(frame, predictions);
}

}  // namespace sepadj
