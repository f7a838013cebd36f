// Strict reading of YAML documents with every problem collected: the
// helpers the cell file (cell_config.h) is read with. Each problem becomes
// one line "SOURCE:LINE:COLUMN: PATH: message" (1-based, from yaml-cpp's
// 0-based Mark), e.g.
//   cell.yaml:23:5: cameras[1].settings.exposure_us: expected a positive number, got 'fast'
// Values are checked and returned as std::optional: empty when the value
// is absent (and not required) or wrong (and then reported). Nothing here
// throws; not real-time (allocation).
#pragma once

#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cstdint>
#include <initializer_list>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

namespace sepadj::config {

// "a.b" / "a[3]" paths.
std::string KeyPath(const std::string& path, std::string_view key);
std::string IndexPath(const std::string& path, size_t index);

// Accepted ranges of numbers. Inclusive bounds unless *_open.
struct NumberRule {
  enum Kind { kAny, kPositive, kNonNegative, kRange } kind = kAny;
  double lo = 0, hi = 0;
  bool lo_open = false, hi_open = false;
  static NumberRule Any() { return {}; }
  static NumberRule Positive() { return {kPositive}; }
  static NumberRule NonNegative() { return {kNonNegative}; }
  static NumberRule Range(double lo, double hi, bool lo_open = false, bool hi_open = false) {
    return {kRange, lo, hi, lo_open, hi_open};
  }
};

class YamlChecker {
 public:
  explicit YamlChecker(std::string source) : source_(std::move(source)) {}

  const std::string& source() const { return source_; }
  bool ok() const { return problems_.empty(); }
  // All problems, one per line, in document order (line, then column;
  // problems without a place first).
  std::string Message() const;

  // A problem at `mark`; the path may be empty (the document itself).
  void Report(const YAML::Mark& mark, const std::string& path, const std::string& message);

  // `node` must be a mapping whose keys are all in `allowed` and appear
  // once each; reports otherwise. False when it is not a mapping.
  bool Mapping(const YAML::Node& node, const std::string& path,
               std::initializer_list<std::string_view> allowed);
  // The value of `key` in a mapping (checked by Mapping), or an undefined
  // node. Reports "missing required key" when `required` and absent.
  YAML::Node Get(const YAML::Node& mapping, const std::string& path, std::string_view key,
                 bool required = false);
  bool Has(const YAML::Node& mapping, std::string_view key) const;

  std::optional<double> Number(const YAML::Node& node, const std::string& path,
                               NumberRule rule = NumberRule::Any());
  std::optional<int64_t> Integer(const YAML::Node& node, const std::string& path, int64_t lo,
                                 int64_t hi);
  std::optional<bool> Bool(const YAML::Node& node, const std::string& path);
  // A non-empty string.
  std::optional<std::string> String(const YAML::Node& node, const std::string& path);
  // One of `words`; the message lists them.
  std::optional<std::string> Word(const YAML::Node& node, const std::string& path,
                                  std::initializer_list<std::string_view> words);
  // A sequence of exactly `n` numbers.
  std::optional<std::vector<double>> Numbers(const YAML::Node& node, const std::string& path,
                                             size_t n, NumberRule rule = NumberRule::Any());

  // How a value reads in a message: "'fast'", "a mapping", "a sequence", "nothing".
  static std::string Describe(const YAML::Node& node);

 private:
  std::string source_;
  struct Problem {
    int line = -1, column = -1;
    std::string text;
  };
  std::vector<Problem> problems_;
};

}  // namespace sepadj::config
