// Test helper: arv-fake-gv-camera-0.8 on 127.0.0.1 as a child process
// (real GVCP/GVSP over loopback). It binds GVCP port 3956: tests using it
// hold the CTest resource lock gvcp_port_3956 (tests/CMakeLists.txt: names
// starting aravis_gv_). Killed by the destructor, and by the kernel if the
// test process dies (PR_SET_PDEATHSIG). Not for production code.
#pragma once

#include <signal.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdlib>
#include <string>

namespace sepadj::testing {

class FakeGvCamera {
 public:
  // Loses this many packets per thousand (arv-fake-gv-camera's -r).
  explicit FakeGvCamera(int lost_packets_per_thousand = 0) : loss_(lost_packets_per_thousand) {
    Start();
  }
  ~FakeGvCamera() { Kill(); }
  FakeGvCamera(const FakeGvCamera&) = delete;
  FakeGvCamera& operator=(const FakeGvCamera&) = delete;

  void Start() {
    pid_ = ::fork();
    if (pid_ == 0) {
      ::prctl(PR_SET_PDEATHSIG, SIGKILL);
      const std::string loss = std::to_string(loss_);
      if (loss_ > 0) {
        ::execlp("arv-fake-gv-camera-0.8", "arv-fake-gv-camera-0.8", "-i", "127.0.0.1", "-r",
                 loss.c_str(), static_cast<char*>(nullptr));
      } else {
        ::execlp("arv-fake-gv-camera-0.8", "arv-fake-gv-camera-0.8", "-i", "127.0.0.1",
                 static_cast<char*>(nullptr));
      }
      std::_Exit(127);
    }
  }
  void Kill() {
    if (pid_ <= 0) return;
    ::kill(pid_, SIGKILL);
    ::waitpid(pid_, nullptr, 0);
    pid_ = -1;
  }

 private:
  int loss_;
  pid_t pid_ = -1;
};

}  // namespace sepadj::testing
