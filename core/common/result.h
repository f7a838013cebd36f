// Result<T>: a value or an Error, for construction and I/O that can fail
// because of what a user gave us (a bad file, a lost camera, a timeout).
// It is std::expected in spirit (C++23 is not yet available on Debian 12's
// GCC 12). An Error's message names the file, the place and what is wrong;
// it is meant to be printed as it is.
//
// Not for the real-time path when an error is returned (the message is a
// std::string); the success path does not allocate.
#pragma once

#include <cassert>
#include <string>
#include <utility>
#include <variant>

namespace sepadj {

struct Error {
  std::string message;
};

// Status: success or an Error.
class Status {
 public:
  Status() = default;
  Status(Error error) : error_(std::move(error.message)), ok_(false) {}  // NOLINT
  static Status Ok() { return Status(); }

  bool ok() const { return ok_; }
  explicit operator bool() const { return ok_; }
  const std::string& message() const { return error_; }

 private:
  std::string error_;
  bool ok_ = true;
};

template <class T>
class Result {
 public:
  Result(T value) : v_(std::move(value)) {}      // NOLINT: implicit by design
  Result(Error error) : v_(std::move(error)) {}  // NOLINT

  bool ok() const { return v_.index() == 0; }
  explicit operator bool() const { return ok(); }

  T& value() & {
    assert(ok());
    return std::get<0>(v_);
  }
  const T& value() const& {
    assert(ok());
    return std::get<0>(v_);
  }
  T&& value() && {
    assert(ok());
    return std::get<0>(std::move(v_));
  }
  T& operator*() & { return value(); }
  const T& operator*() const& { return value(); }
  T* operator->() { return &value(); }
  const T* operator->() const { return &value(); }

  const Error& error() const {
    assert(!ok());
    return std::get<1>(v_);
  }
  Status status() const { return ok() ? Status() : Status(error()); }

 private:
  std::variant<T, Error> v_;
};

}  // namespace sepadj
