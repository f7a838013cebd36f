#include "daemon/output/cell_sinks.h"

#include "daemon/dds/cyclone_profile.h"

namespace sepadj::output {

std::vector<FrameSink*> CellSinks::sinks() const {
  std::vector<FrameSink*> out;
  if (publisher) out.push_back(publisher.get());
  if (results) out.push_back(results.get());
  return out;
}

Result<CellSinks> MakeCellSinks(const config::CellConfig& cell, bool dds,
                                const std::string& results_path,
                                const std::vector<std::string>& camera_ids, size_t max_targets) {
  CellSinks s;
  if (dds) {
    if (Status st = dds::UseCycloneProfile(cell.outputs.dds.profile); !st.ok()) {
      return Error{st.message()};
    }
    Result<std::unique_ptr<dds::DdsPublisher>> p =
        dds::DdsPublisher::Create(cell.outputs.dds, cell.system_id, camera_ids, max_targets);
    if (!p.ok()) return p.error();
    s.publisher = std::move(p.value());
  }
  if (!results_path.empty()) {
    Result<std::unique_ptr<ResultsFile>> r = ResultsFile::Create(results_path, cell.system_id);
    if (!r.ok()) return r.error();
    s.results = std::move(r.value());
  }
  return s;
}

}  // namespace sepadj::output
