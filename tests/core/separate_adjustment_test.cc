#include "core/adjust/separate_adjustment.h"

#include <gtest/gtest.h>

#include <cstdio>

#include "core/adjust/adjustment.h"
#include "core/sim/network_sim.h"

namespace sepadj {
namespace {

SimulatedNetwork Make(SimOptions o) {
  auto sim = SimulateNetwork(o);
  EXPECT_TRUE(sim.ok()) << (sim.ok() ? "" : sim.error().message);
  return std::move(sim).value();
}

TEST(SeparateAdjustment, Scratch) {
  for (SimDatum datum : {SimDatum::kFree, SimDatum::kFixedControl, SimDatum::kWeightedControl,
                         SimDatum::kFixedCameras}) {
    for (int cams : {4, 8}) {
      SimOptions o;
      o.cameras = cams;
      o.points = 100;
      o.datum = datum;
      ApplyStartPreset("cold", &o);
      SimulatedNetwork sim = Make(o);
      for (Method m : {Method::kSeparate, Method::kAccelerated}) {
        Network net = sim.network;
        AdjustmentOptions opt;
        opt.method = m;
        opt.max_iterations = 5000;
        Solution sol;
        ASSERT_TRUE(SeparateAdjust(&net, opt, &sol).ok());
        std::printf("%-16s cams %2d %-12s it %5d phi %.10g sigma0 %.4f %s %.0f us\n",
                    std::string(DatumName(datum)).c_str(), cams,
                    std::string(MethodName(m)).c_str(), sol.summary.iterations, sol.summary.phi,
                    sol.summary.sigma0, std::string(TerminationName(sol.summary.termination)).c_str(),
                    sol.summary.time_us);
      }
    }
  }
}

}  // namespace
}  // namespace sepadj
