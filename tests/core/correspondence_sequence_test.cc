// Correspondence on simulated sequences at the detection level (2050 frame
// sets in all): the truth is projected with the true poses, centroid noise
// added, 5% of the detections dropped, distractors added, targets occluded
// in some cameras for stretches of frames; a part moves; new targets (not
// in the cell's list) appear mid-sequence; one camera is bumped by 0.5 deg
// (or, in one sequence, its interior orientation changes: fx by 0.2 %, a
// change its matches survive but its residuals show).
// The truth label of every detection is kept, and checked against the
// pipeline's labels (MeasurementPipeline::labels) in every frame set:
//   - no known id on a detection of another truth target, no new id whose
//     detections come from two truth targets, no truth target with two ids
//     (a glint taking the label of a target whose own blob is missing is
//     counted and bounded by its expected rate; glint pairs given a
//     tentative id must never be reported);
//   - a new target has an id within one frame set of being visible in two
//     cameras that contribute;
//   - the bumped camera is taken out at once, re-oriented and contributes
//     again within a few frame sets, at its true (bumped) pose; the camera
//     whose interior changed is taken out at once from its residuals and
//     never rejoins (no pose fits it); no other camera is ever taken out;
//   - measured coordinates agree with the truth within their covariance.
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <map>
#include <numeric>
#include <set>
#include <thread>
#include <vector>

#include "core/geometry/rotation.h"
#include "core/match/multiview_matcher.h"
#include "core/pipeline/measurement_pipeline.h"
#include "core/sim/rng.h"
#include "tests/support/allocation_counter.h"
#include "tests/support/draws.h"
#include "tests/support/rendered_cell.h"

namespace sepadj {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kNoise = 0.03;  // px, centroid noise (and the reported sigma)

struct Spec {
  int cameras = 4;
  int control = 20;
  int part = 60;
  int fresh = 20;  // new targets, appearing mid-sequence
  int frames = 300;
  int bump_camera = -1;  // bumped at frames / 2
  double bump_deg = 0.5;
  double fx_change = 0;  // instead of the bump: its fx x (1 + fx_change)
  uint64_t seed = 1;
};

struct Scene {
  Spec spec;
  std::vector<Camera> cameras;  // true poses before the bump
  Rigid3 bumped_pose;
  // Truth targets: control, then part targets, then new ones; part and new
  // ones in part coordinates.
  std::vector<Eigen::Vector3d> xyz;
  std::vector<int> appears;  // frame from which a target exists
  // Occlusions: per target x camera, hidden in [from, to).
  std::vector<int> hidden_from, hidden_to;
  int n_cell() const { return spec.control + spec.part; }
  int n() const { return static_cast<int>(xyz.size()); }
};

// The scenes' cameras: x = z x Z (testing::LookAt with up = -Z).
Rigid3 LookAt(const Eigen::Vector3d& center, const Eigen::Vector3d& at) {
  return testing::LookAt(center, at, -Eigen::Vector3d::UnitZ());
}

Scene MakeScene(const Spec& spec) {
  Scene s;
  s.spec = spec;
  Rng rng(spec.seed);
  for (int j = 0; j < spec.cameras; ++j) {
    Camera c;
    c.id = "cam" + std::to_string(j);
    c.width = 2048;
    c.height = 1536;
    c.intrinsics.model = CameraModel::kOpenCv;
    const double f = 1500 + 1000.0 * j / std::max(1, spec.cameras - 1);  // 1500..2500 px
    c.intrinsics[opencv_index::kFx] = f;
    c.intrinsics[opencv_index::kFy] = f;
    c.intrinsics[opencv_index::kCx] = 1023.5 + 3 * j;
    c.intrinsics[opencv_index::kCy] = 767.5 - 2 * j;
    c.intrinsics[opencv_index::kK1] = -0.04;
    c.intrinsics[opencv_index::kK2] = 0.01;
    const double a = 2 * kPi * j / spec.cameras;
    const double r = 2200 + 800.0 * j / std::max(1, spec.cameras - 1);
    const Eigen::Vector2d aim = test::Draws<2>([&] { return rng.Uniform(-50, 50); });
    c.cam_from_world =
        LookAt(Eigen::Vector3d(r * std::cos(a), r * std::sin(a), 900 + 150 * (j % 2)),
               Eigen::Vector3d(aim.x(), aim.y(), 0));
    s.cameras.push_back(c);
  }
  if (spec.bump_camera >= 0) {
    const Eigen::Vector3d axis = rng.Normal3(1.0).normalized();
    const Eigen::Matrix3d d = RotationFromVector(axis * (spec.bump_deg * kPi / 180));
    const Rigid3& p = s.cameras[spec.bump_camera].cam_from_world;
    s.bumped_pose = {d * p.rotation, d * p.translation};  // turned about its centre
  }
  for (int i = 0; i < spec.control; ++i) {
    const double z = rng.Uniform(-300, 300), y = rng.Uniform(-700, 700), x = rng.Uniform(-700, 700);
    s.xyz.emplace_back(x, y, z);  // (z first: tests/support/draws.h)
    s.appears.push_back(0);
  }
  const int total = spec.control + spec.part + spec.fresh;
  for (int i = spec.control; i < total; ++i) {
    const double z = rng.Uniform(-250, 250), y = rng.Uniform(-450, 450), x = rng.Uniform(-450, 450);
    s.xyz.emplace_back(x, y, z);
    // New targets appear from a tenth of the sequence on, spread over it.
    s.appears.push_back(i < s.n_cell() ? 0
                                       : spec.frames / 10 +
                                             static_cast<int>(rng.Uniform() * spec.frames * 0.7));
  }
  s.hidden_from.assign(static_cast<size_t>(total) * spec.cameras, 0);
  s.hidden_to.assign(static_cast<size_t>(total) * spec.cameras, 0);
  for (size_t k = 0; k < s.hidden_from.size(); ++k) {
    if (!rng.Bernoulli(0.2)) continue;  // a fifth of the pairs are occluded once
    const int from = static_cast<int>(rng.Uniform() * spec.frames);
    s.hidden_from[k] = from;
    s.hidden_to[k] = from + 5 + static_cast<int>(rng.Uniform() * 40);
  }
  return s;
}

// The part's motion: a slow swing (< 1 px per frame set in the images).
Rigid3 PartPose(int k) {
  const double phase = 2 * kPi * k / 400.0;
  Rigid3 m;
  m.rotation = RotationFromVector(Eigen::Vector3d(0, 0, 0.01 * std::sin(phase)));
  m.translation =
      Eigen::Vector3d(30 * std::sin(phase), 20 * std::cos(phase) - 20, 5 * std::sin(phase));
  return m;
}

Eigen::Vector3d TruthAt(const Scene& s, int i, int k) {
  return i < s.spec.control ? s.xyz[i] : PartPose(k) * s.xyz[i];
}

bool Changed(const Scene& s, int j, int k) {
  return j == s.spec.bump_camera && k >= s.spec.frames / 2;
}

const Rigid3& TruePose(const Scene& s, int j, int k) {
  return Changed(s, j, k) && s.spec.fx_change == 0 ? s.bumped_pose : s.cameras[j].cam_from_world;
}

Intrinsics TrueIntrinsics(const Scene& s, int j, int k) {
  Intrinsics in = s.cameras[j].intrinsics;
  if (Changed(s, j, k)) in[opencv_index::kFx] *= 1 + s.spec.fx_change;
  return in;
}

struct FrameDets {
  std::vector<std::vector<Detection>> detections;  // per camera, shuffled
  std::vector<std::vector<int>> truth;             // per detection: target or -1
};

FrameDets Simulate(const Scene& s, int k, Rng& rng) {
  FrameDets f;
  const int nc = s.spec.cameras;
  f.detections.resize(nc);
  f.truth.resize(nc);
  for (int j = 0; j < nc; ++j) {
    const Camera& c = s.cameras[j];
    const Intrinsics intrinsics = TrueIntrinsics(s, j, k);
    std::vector<Detection> d;
    std::vector<int> t;
    for (int i = 0; i < s.n(); ++i) {
      if (k < s.appears[i]) continue;
      const size_t h = static_cast<size_t>(i) * nc + j;
      if (k >= s.hidden_from[h] && k < s.hidden_to[h]) continue;
      if (rng.Bernoulli(0.05)) continue;  // dropped
      const std::optional<Eigen::Vector2d> uv =
          Project(intrinsics, TruePose(s, j, k) * TruthAt(s, i, k));
      if (!uv || uv->x() < 2 || uv->y() < 2 || uv->x() > c.width - 3 || uv->y() > c.height - 3) {
        continue;
      }
      Detection det;
      det.uv = *uv + test::Draws<2>([&] { return rng.Normal(); }) * kNoise;
      det.sigma_px = Eigen::Vector2d::Constant(kNoise);
      d.push_back(det);
      t.push_back(i);
    }
    for (int x = 0; x < 10; ++x) {  // distractors: glints anywhere
      Detection det;
      const double v = rng.Uniform(2, c.height - 3), u = rng.Uniform(2, c.width - 3);
      det.uv = Eigen::Vector2d(u, v);
      det.sigma_px = Eigen::Vector2d::Constant(kNoise);
      d.push_back(det);
      t.push_back(-1);
    }
    std::vector<int> order(d.size());
    std::iota(order.begin(), order.end(), 0);
    for (size_t a = order.size(); a > 1; --a) {
      std::swap(order[a - 1], order[static_cast<size_t>(rng.Uniform() * a)]);
    }
    for (int o : order) {
      f.detections[j].push_back(d[o]);
      f.truth[j].push_back(t[o]);
    }
  }
  return f;
}

PipelineOptions Options() {
  PipelineOptions o;
  o.adjustment.method = Method::kAccelerated;
  o.adjustment.max_iterations = 30;
  o.adjustment.phi_tolerance = 1e-7;  // warm from the last frame set: a few sweeps
  o.match.gate_px = 2;
  o.multiview.epipolar_gate_px = 0.5;  // ~10 sigma of the pair's epipolar distance
  o.multiview.reprojection_gate_px = 0.5;
  o.max_new_targets = 96;
  o.threads = 1;
  return o;
}

std::unique_ptr<MeasurementPipeline> MakePipeline(const Scene& s, const PipelineOptions& o) {
  std::vector<CellTarget> targets;
  for (int i = 0; i < s.n_cell(); ++i) {
    CellTarget t;
    t.id = 1000 + i;
    t.control = i < s.spec.control;
    t.xyz =
        TruthAt(s, i, 0) + (t.control ? Eigen::Vector3d::Zero() : Eigen::Vector3d(0.2, -0.1, 0.1));
    targets.push_back(t);
  }
  auto p = MeasurementPipeline::Create(s.cameras, targets, o);
  EXPECT_TRUE(p.ok()) << (p.ok() ? "" : p.error().message);
  return std::move(p).value();
}

double AngleDeg(const Eigen::Matrix3d& a, const Eigen::Matrix3d& b) {
  return VectorFromRotation(a * b.transpose()).norm() * 180 / kPi;
}

struct Figures {
  long labels = 0, wrong = 0, distractor_labels = 0, junk_ids = 0, junk_emitted = 0, duplicates = 0;
  int new_acquired = 0, worst_latency = -1, worst_output_latency = -1, bump_detected_after = -1,
      rejoined_after = -1, false_bumps = 0, reorientations = 0;
  double pose_error_deg = -1;
  double worst_healthy_ratio = 0;
  double chi2 = 0;
  long coordinates = 0, big = 0;
  long withdrawn = 0;  // labels whose rays missed their targets
};

Figures RunSequence(const Spec& spec) {
  const Scene s = MakeScene(spec);
  auto pipeline = MakePipeline(s, Options());
  Rng rng(spec.seed * 7919 + 1);
  Figures fig;
  std::map<int64_t, int> new_truth;  // new id -> truth target (-1: distractor)
  std::vector<int> visible_since(s.n(), -1), labelled_at(s.n(), -1), reported_at(s.n(), -1);
  std::set<int64_t> emitted_junk;
  const int kb = spec.frames / 2;
  for (int k = 0; k < spec.frames; ++k) {
    const FrameDets f = Simulate(s, k, rng);
    std::vector<CameraDetections> in(spec.cameras);
    for (int j = 0; j < spec.cameras; ++j) in[j] = {true, f.detections[j]};
    const output::FrameOutput& out = pipeline->ProcessDetections(in, k, 0);
    // Labels against the truth.
    std::vector<int64_t> id_of_truth(s.n(), kNoTarget);  // this frame: duplicates
    std::vector<int> cams_seen(s.n(), 0);
    for (int j = 0; j < spec.cameras; ++j) {
      const std::span<const int64_t> labels = pipeline->labels(j);
      EXPECT_EQ(labels.size(), f.truth[j].size());
      for (size_t d = 0; d < labels.size() && d < f.truth[j].size(); ++d) {
        const int truth = f.truth[j][d];
        const bool contributes = !(j == spec.bump_camera && pipeline->camera_bumped(j)) &&
                                 !(j == spec.bump_camera && k == kb);
        if (truth >= 0 && contributes) ++cams_seen[truth];
        const int64_t id = labels[d];
        if (id == kNoTarget) continue;
        ++fig.labels;
        if (id < 1000 + s.n_cell()) {
          if (truth < 0) ++fig.distractor_labels;
          if (truth >= 0 && truth != id - 1000) {
            ++fig.wrong;
            std::printf("frame %d camera %d: id %lld on truth %d\n", k, j,
                        static_cast<long long>(id), truth);
          }
        } else {
          auto [it, first] = new_truth.emplace(id, truth);
          if (it->second < 0 && truth >= 0) it->second = truth;  // so far on glints only
          if (truth < 0 && it->second >= 0) ++fig.distractor_labels;
          const bool known_anew = truth >= 0 && truth < s.n_cell();
          if (known_anew || (truth >= 0 && it->second != truth)) {
            ++fig.wrong;
            std::printf("frame %d camera %d: new id %lld on truth %d, before on %d\n", k, j,
                        static_cast<long long>(id), truth, it->second);
          }
          if (truth >= 0 && labelled_at[truth] < 0) labelled_at[truth] = k;
        }
        if (truth >= 0) {
          if (id_of_truth[truth] != kNoTarget && id_of_truth[truth] != id) ++fig.duplicates;
          id_of_truth[truth] = id;
        }
      }
    }
    for (int i = s.n_cell(); i < s.n(); ++i) {
      if (visible_since[i] < 0 && cams_seen[i] >= 2) visible_since[i] = k;
    }
    // The bump. While the camera is out, frame sets come at 50 Hz (the
    // re-orientation runs on the pipeline's own thread, in wall time; the
    // simulation is otherwise much faster than the cameras).
    if (spec.bump_camera >= 0 && pipeline->camera_bumped(spec.bump_camera)) {
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    for (int j = 0; j < spec.cameras; ++j) {
      if (pipeline->camera_bumped(j) && !(j == spec.bump_camera && k >= kb)) {
        ++fig.false_bumps;
        std::printf("frame %d: camera %d taken out (residual median %.2f, reference %.2f)\n", k, j,
                    pipeline->residual_median(j), pipeline->residual_reference());
      }
    }
    // The residual medians of the cameras that were not changed, against
    // the median of the others' (the pipeline's test: a margin figure).
    for (int j = 0; j < spec.cameras; ++j) {
      if (j == spec.bump_camera && k >= kb) continue;
      const double mine = pipeline->residual_median(j);
      std::vector<double> others;
      for (int q = 0; q < spec.cameras; ++q) {
        if (q != j && pipeline->residual_median(q) >= 0)
          others.push_back(pipeline->residual_median(q));
      }
      if (mine < 0 || others.size() < 2) continue;
      std::sort(others.begin(), others.end());
      const size_t h = others.size() / 2;
      const double med = others.size() % 2 ? others[h] : 0.5 * (others[h - 1] + others[h]);
      fig.worst_healthy_ratio = std::max(fig.worst_healthy_ratio, mine / std::max(med, 1.0));
    }
    if (spec.bump_camera >= 0 && k >= kb) {
      if (fig.bump_detected_after < 0 && pipeline->camera_bumped(spec.bump_camera)) {
        fig.bump_detected_after = k - kb;
      }
      if (fig.bump_detected_after >= 0 && fig.rejoined_after < 0 &&
          pipeline->camera_used(spec.bump_camera)) {
        fig.rejoined_after = k - kb;
      }
    }
    // Coordinates against the truth.
    for (const output::TargetOutput& t : out.targets) {
      if (!(t.flags & output::kTargetMeasured)) continue;
      int truth = -1;
      if (t.id < 1000 + s.n_cell()) {
        truth = static_cast<int>(t.id - 1000);
      } else if (auto it = new_truth.find(t.id); it != new_truth.end()) {
        truth = it->second;
        if (truth < 0 && emitted_junk.insert(t.id).second) ++fig.junk_emitted;
        if (truth >= 0 && reported_at[truth] < 0) reported_at[truth] = k;
      }
      if (truth < 0) continue;
      const Eigen::Vector3d e = t.xyz - TruthAt(s, truth, k);
      const double q = e.dot(t.covariance.inverse() * e);
      fig.chi2 += q;
      fig.coordinates += 3;
      if (q > 30) ++fig.big;
    }
  }
  for (const auto& [id, truth] : new_truth) {
    fig.junk_ids += truth < 0 ? 1 : 0;
  }
  for (int i = s.n_cell(); i < s.n(); ++i) {
    if (visible_since[i] < 0) continue;
    ++fig.new_acquired;
    const int latency = labelled_at[i] < 0 ? 1 << 20 : labelled_at[i] - visible_since[i];
    fig.worst_latency = std::max(fig.worst_latency, latency);
    const int reported = reported_at[i] < 0 ? 1 << 20 : reported_at[i] - visible_since[i];
    fig.worst_output_latency = std::max(fig.worst_output_latency, reported);
  }
  fig.reorientations = pipeline->reorientations();
  fig.withdrawn = pipeline->withdrawn_labels();
  if (spec.bump_camera >= 0) {
    fig.pose_error_deg =
        AngleDeg(pipeline->network().cameras[spec.bump_camera].cam_from_world.rotation,
                 s.bumped_pose.rotation);
  }
  std::printf(
      "%d cameras, %d control + %d part + %d new targets, %d frame sets: %ld labels, %ld wrong, "
      "%ld of tracked ids on glints, %ld duplicates, %ld withdrawn (rays off their targets); %d "
      "new targets, worst latency %d frame sets "
      "(labels), "
      "%d (output); %ld tentative ids on glints only, %ld of them reported; bump detected after "
      "%d, rejoined after %d frame sets, %d re-orientations, pose error %.5f deg, %d cameras "
      "taken out wrongly, worst residual ratio of the others %.2f; chi^2 per coordinate %.2f (%ld "
      "coordinates, %ld targets above 30)\n",
      spec.cameras, spec.control, spec.part, spec.fresh, spec.frames, fig.labels, fig.wrong,
      fig.distractor_labels, fig.duplicates, fig.withdrawn, fig.new_acquired, fig.worst_latency,
      fig.worst_output_latency, fig.junk_ids, fig.junk_emitted, fig.bump_detected_after,
      fig.rejoined_after, fig.reorientations, fig.pose_error_deg, fig.false_bumps,
      fig.worst_healthy_ratio, fig.coordinates ? fig.chi2 / fig.coordinates : 0.0, fig.coordinates,
      fig.big);
  return fig;
}

void Check(const Spec& spec, const Figures& fig) {
  EXPECT_EQ(fig.wrong, 0);
  EXPECT_EQ(fig.duplicates, 0);
  EXPECT_GT(fig.labels, 0);
  // A glint (or a new target) within the gate of a known target whose own
  // detection is missing (dropped or occluded) takes its label in that
  // view: expected about P(missing) x glints x pi gate^2 / image area ~
  // 0.1 x 10 x 12.6 / 3.1e6 = 4e-6 per projected target. Its ray misses the
  // target, and the label is withdrawn after the solve (a glint within a
  // few sigma of the projection would keep it; none was seen).
  EXPECT_LE(fig.distractor_labels, fig.labels / 50000 + 1);
  // Withdrawn: those, and the odd tentative pair of glints; not sound rays
  // in bulk (4-20 in 400 frame sets, seeds 11-104).
  EXPECT_LE(fig.withdrawn, fig.labels / 10000 + 10);
  EXPECT_EQ(fig.new_acquired, spec.fresh);
  EXPECT_LE(fig.worst_latency, 1);
  EXPECT_LE(fig.worst_output_latency, 1);
  EXPECT_EQ(fig.junk_emitted, 0);
  EXPECT_EQ(fig.false_bumps, 0);
  if (spec.bump_camera >= 0 && spec.fx_change != 0) {
    // Matched, but no pose fits it: out at once from its residuals, for good.
    EXPECT_EQ(fig.bump_detected_after, 0);
    EXPECT_EQ(fig.rejoined_after, -1);
    EXPECT_EQ(fig.reorientations, 0);
  } else if (spec.bump_camera >= 0 && spec.bump_deg < 0.1) {
    // Within the gate: the network re-orients it every frame set anyway.
    EXPECT_EQ(fig.bump_detected_after, -1);
    EXPECT_LT(fig.pose_error_deg, 0.01);
  } else if (spec.bump_camera >= 0) {
    EXPECT_EQ(fig.bump_detected_after, 0);
    EXPECT_GE(fig.rejoined_after, 1);
    EXPECT_LE(fig.rejoined_after, 5);
    EXPECT_LT(fig.pose_error_deg, 0.01);
  }
  ASSERT_GT(fig.coordinates, 0);
  // The block covariance omits the correlations with the cameras: a little
  // optimistic; by a factor 3 in variance would be a bug.
  EXPECT_LT(fig.chi2 / fig.coordinates, 3.0);
  EXPECT_GT(fig.chi2 / fig.coordinates, 0.2);
  EXPECT_LT(fig.big, fig.coordinates / 3 / 200 + 1);  // chi^2(3) > 30: p ~ 1e-6
}

TEST(CorrespondenceSequence, FourCamerasSmallCell) {
  Spec spec;
  spec.cameras = 4;
  spec.control = 16;
  spec.part = 40;
  spec.fresh = 20;
  spec.frames = 1100;
  spec.bump_camera = 2;
  spec.seed = 11;
  Check(spec, RunSequence(spec));
}

TEST(CorrespondenceSequence, SixCamerasBumped) {
  Spec spec;
  spec.cameras = 6;
  spec.control = 24;
  spec.part = 160;
  spec.fresh = 40;
  spec.frames = 400;
  spec.bump_camera = 4;
  spec.seed = 23;
  Check(spec, RunSequence(spec));
}

TEST(CorrespondenceSequence, EightCamerasLargeCell) {
  Spec spec;
  spec.cameras = 8;
  spec.control = 30;
  spec.part = 440;
  spec.fresh = 30;
  spec.frames = 150;
  spec.bump_camera = 7;
  spec.seed = 37;
  Check(spec, RunSequence(spec));
}

// A small bump (0.03 deg: ~1 px, inside the gate) is not a lost pose: the
// camera keeps matching and the adjustment re-orients it.
TEST(CorrespondenceSequence, SmallBumpIsAbsorbed) {
  Spec spec;
  spec.cameras = 5;
  spec.control = 16;
  spec.part = 60;
  spec.fresh = 10;
  spec.frames = 400;
  spec.bump_camera = 1;
  spec.bump_deg = 0.03;
  spec.seed = 41;
  Check(spec, RunSequence(spec));
}

// A changed interior orientation (fx by 0.2 %: up to ~2 px at the image's
// edge, ~0.5 px after the adjustment re-orients the camera, 15-20 sigma):
// most of its targets still match, so only the residuals can show it.
TEST(CorrespondenceSequence, ChangedInteriorIsTakenOutByItsResiduals) {
  Spec spec;
  spec.cameras = 5;
  spec.control = 16;
  spec.part = 60;
  spec.fresh = 10;
  spec.frames = 200;
  spec.bump_camera = 3;
  spec.fx_change = 0.002;
  spec.seed = 43;
  Check(spec, RunSequence(spec));
}

TEST(CorrespondenceSequence, UndistortInvertsProject) {
  const Scene s = MakeScene(Spec{});
  for (const Camera& c : s.cameras) {
    for (double u = 0; u < c.width; u += 511) {
      for (double v = 0; v < c.height; v += 383) {
        const std::optional<Eigen::Vector2d> x = Undistort(c.intrinsics, Eigen::Vector2d(u, v));
        ASSERT_TRUE(x);
        const std::optional<Eigen::Vector2d> back =
            Project(c.intrinsics, Eigen::Vector3d(x->x(), x->y(), 1));
        ASSERT_TRUE(back);
        EXPECT_LT((*back - Eigen::Vector2d(u, v)).norm(), 1e-6);
      }
    }
  }
}

// Steady state from detections, new targets acquired in the measured
// frames, allocates nothing. No camera is bumped here, so the
// re-orientation thread sleeps (the counter counts every thread: a job
// would be counted; it may allocate on its own thread by design).
TEST(CorrespondenceSequence, ProcessDetectionsAllocatesNothing) {
  Spec spec;
  spec.cameras = 4;
  spec.control = 16;
  spec.part = 40;
  spec.fresh = 30;
  spec.frames = 40;
  spec.seed = 5;
  const Scene s = MakeScene(spec);
  auto pipeline = MakePipeline(s, Options());
  Rng rng(99);
  std::vector<FrameDets> frames;
  for (int k = 0; k < spec.frames; ++k) frames.push_back(Simulate(s, k, rng));
  std::vector<std::vector<CameraDetections>> in(spec.frames);
  for (int k = 0; k < spec.frames; ++k) {
    for (int j = 0; j < spec.cameras; ++j) in[k].push_back({true, frames[k].detections[j]});
  }
  for (int k = 0; k < 3; ++k) pipeline->ProcessDetections(in[k], k, 0);  // warm-up
  const int before = pipeline->live_new_targets();
  for (int k = 3; k < spec.frames; ++k) {
    test_support::AllocationScope allocations;
    pipeline->ProcessDetections(in[k], k, 0);
    EXPECT_EQ(allocations.count(), 0) << "frame set " << k;
  }
  std::printf("new targets acquired in the measured frame sets: %d\n",
              pipeline->live_new_targets() - before);
  EXPECT_GE(pipeline->live_new_targets() - before, spec.fresh / 2);
}

}  // namespace
}  // namespace sepadj
