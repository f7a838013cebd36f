// Selecting the Cyclone DDS configuration: Cyclone reads the environment
// variable CYCLONEDDS_URI when the first participant of the process is
// created, so a profile named by the cell file (outputs.dds.profile) is set
// there before any participant exists. config/cyclonedds-loopback.xml is the
// profile for tests, the demo and single-host cells. Not real-time.
#pragma once

#include <string>

#include "core/common/result.h"

namespace sepadj::dds {

// Sets CYCLONEDDS_URI to file://<absolute path> (replacing what the
// environment had: the configuration wins). Fails when the file is not
// readable. An empty path leaves the environment as it is.
Status UseCycloneProfile(const std::string& path);

// The loopback profile shipped in config/ of a source tree.
std::string LoopbackProfilePath(const std::string& source_dir);

}  // namespace sepadj::dds
