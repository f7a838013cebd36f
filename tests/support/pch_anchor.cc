// The anchor of a test group's precompiled header (tests/CMakeLists.txt):
// the header is built with this target's flags and reused by the group's
// test programs. Nothing to compile of its own.
