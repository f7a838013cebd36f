// The libcamera driver without a camera (CI has none): it is registered,
// and asking for a camera that is not there says so, listing what exists.
#include <gtest/gtest.h>

#include "drivers/registry.h"

namespace sepadj::drivers {
namespace {

TEST(Libcamera, NoCameraMatchingIsReportedWithTheCamerasFound) {
  auto source = CreateSource("libcamera:no-such-camera");
  ASSERT_TRUE(source.ok()) << source.error().message;
  Status s = (*source)->Open();
  ASSERT_FALSE(s.ok());
  EXPECT_EQ(s.message().rfind("no camera matching 'no-such-camera'; cameras found: ", 0), 0u)
      << s.message();
  EXPECT_EQ((*source)->state(), SourceState::kClosed);
}

TEST(Libcamera, ByModelToo) {
  auto source = CreateSource("libcamera:model=NoSuchModel");
  ASSERT_TRUE(source.ok());
  Status s = (*source)->Open();
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.message().find("no camera matching 'model=NoSuchModel'"), std::string::npos)
      << s.message();
}

TEST(Libcamera, EmptyAddressIsRefused) { EXPECT_FALSE(CreateSource("libcamera:").ok()); }

}  // namespace
}  // namespace sepadj::drivers
