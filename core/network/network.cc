#include "core/network/network.h"

namespace sepadj {

int Network::CameraIndex(const std::string& id) const {
  for (size_t i = 0; i < cameras.size(); ++i) {
    if (cameras[i].id == id) return static_cast<int>(i);
  }
  return -1;
}

int Network::PointIndex(int64_t id) const {
  for (size_t i = 0; i < points.size(); ++i) {
    if (points[i].id == id) return static_cast<int>(i);
  }
  return -1;
}

}  // namespace sepadj
