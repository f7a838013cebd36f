// The output sinks of a cell, ready for an OutputQueue: the DDS publisher
// (with the cell's Cyclone profile) and the JSON Lines results file, each
// when asked for. Shared by sepadjd and `sepadj replay`. Start-up only.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "core/common/result.h"
#include "daemon/config/cell_config.h"
#include "daemon/dds/dds_publisher.h"
#include "daemon/output/results_file.h"

namespace sepadj::output {

struct CellSinks {
  std::unique_ptr<dds::DdsPublisher> publisher;  // null without DDS
  std::unique_ptr<ResultsFile> results;          // null without a results file
  // The sinks that exist, for the OutputQueue (borrowed from this).
  std::vector<FrameSink*> sinks() const;
};

// `dds`: publish with cell.outputs.dds; `results_path`: empty for none.
// The error says which sink could not be made and why.
Result<CellSinks> MakeCellSinks(const config::CellConfig& cell, bool dds,
                                const std::string& results_path,
                                const std::vector<std::string>& camera_ids, size_t max_targets);

}  // namespace sepadj::output
