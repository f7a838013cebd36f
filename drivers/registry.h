// Registry of FrameSource backends by name. A source is named by a spec
// "BACKEND:ADDRESS" ("aravis:127.0.0.1", "player:/data/rec1"); the part
// after the first ':' is the backend's to interpret. The built-in
// backends ("aravis", "libcamera", "player", "synthetic": a quick-look
// rendered camera, drivers/synthetic/synthetic_address.h) are registered
// by RegisterBuiltinBackends(), which CreateSource() calls on first use;
// others register with RegisterBackend().
// Not for the real-time path (start-up only). Thread-safe.
#pragma once

#include <functional>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "core/common/result.h"
#include "drivers/frame_source.h"

namespace sepadj::drivers {

using SourceFactory = std::function<Result<std::unique_ptr<FrameSource>>(std::string_view address)>;

// Fails if the name is taken.
Status RegisterBackend(std::string name, SourceFactory factory);
std::vector<std::string> BackendNames();

// A Closed source for "BACKEND:ADDRESS"; call Open() on it.
Result<std::unique_ptr<FrameSource>> CreateSource(std::string_view spec);

void RegisterBuiltinBackends();

}  // namespace sepadj::drivers
