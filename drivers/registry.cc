#include "drivers/registry.h"

#include <algorithm>
#include <map>
#include <mutex>

#include "drivers/aravis/aravis_source.h"
#include "drivers/libcamera/libcamera_source.h"
#include "drivers/player/player_source.h"
#include "drivers/synthetic/synthetic_address.h"

namespace sepadj::drivers {
namespace {

struct Registry {
  std::mutex mutex;
  std::map<std::string, SourceFactory, std::less<>> factories;
};

Registry& GetRegistry() {
  static Registry registry;
  return registry;
}

std::once_flag g_builtins_once;

}  // namespace

Status RegisterBackend(std::string name, SourceFactory factory) {
  Registry& r = GetRegistry();
  std::lock_guard lock(r.mutex);
  if (r.factories.contains(name)) {
    return Error{"frame source backend \"" + name + "\" is already registered"};
  }
  r.factories.emplace(std::move(name), std::move(factory));
  return Status::Ok();
}

std::vector<std::string> BackendNames() {
  std::call_once(g_builtins_once, RegisterBuiltinBackends);
  Registry& r = GetRegistry();
  std::lock_guard lock(r.mutex);
  std::vector<std::string> names;
  for (const auto& [name, factory] : r.factories) names.push_back(name);
  return names;
}

void RegisterBuiltinBackends() {
  // Names already taken (a test registered its own first) are kept.
  (void)RegisterBackend(
      "aravis", [](std::string_view address) { return CreateAravisSource(std::string(address)); });
  (void)RegisterBackend("libcamera", [](std::string_view address) {
    return CreateLibcameraSource(std::string(address));
  });
  (void)RegisterBackend(
      "player", [](std::string_view address) { return CreatePlayerSource(std::string(address)); });
  (void)RegisterBackend("synthetic", [](std::string_view address) {
    return CreateSyntheticSourceFromAddress(std::string(address));
  });
}

Result<std::unique_ptr<FrameSource>> CreateSource(std::string_view spec) {
  std::call_once(g_builtins_once, RegisterBuiltinBackends);
  const std::size_t colon = spec.find(':');
  const std::string_view name = spec.substr(0, colon);
  SourceFactory factory;
  {
    Registry& r = GetRegistry();
    std::lock_guard lock(r.mutex);
    auto it = r.factories.find(name);
    if (it != r.factories.end()) factory = it->second;
  }
  if (!factory || colon == std::string_view::npos) {
    std::string known;
    for (const std::string& n : BackendNames()) known += (known.empty() ? "" : ", ") + n;
    return Error{"frame source \"" + std::string(spec) +
                 "\": expected BACKEND:ADDRESS with BACKEND one of " + known};
  }
  return factory(spec.substr(colon + 1));
}

}  // namespace sepadj::drivers
