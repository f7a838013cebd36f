#include "daemon/config/yaml_checker.h"

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <sstream>

namespace sepadj::config {
namespace {

std::string FormatNumber(double v) {
  std::ostringstream s;
  s << v;
  return s.str();
}

std::string RuleText(const NumberRule& rule) {
  switch (rule.kind) {
    case NumberRule::kAny:
      return "a number";
    case NumberRule::kPositive:
      return "a positive number";
    case NumberRule::kNonNegative:
      return "a number >= 0";
    case NumberRule::kRange:
      return "a number in " + std::string(rule.lo_open ? "(" : "[") + FormatNumber(rule.lo) + ", " +
             FormatNumber(rule.hi) + (rule.hi_open ? ")" : "]");
  }
  return "a number";
}

bool Satisfies(const NumberRule& rule, double v) {
  switch (rule.kind) {
    case NumberRule::kAny:
      return true;
    case NumberRule::kPositive:
      return v > 0;
    case NumberRule::kNonNegative:
      return v >= 0;
    case NumberRule::kRange:
      return (rule.lo_open ? v > rule.lo : v >= rule.lo) &&
             (rule.hi_open ? v < rule.hi : v <= rule.hi);
  }
  return false;
}

std::optional<double> ParseDouble(const std::string& text) {
  if (text.empty()) return std::nullopt;
  char* end = nullptr;
  errno = 0;
  const double v = std::strtod(text.c_str(), &end);
  if (end != text.c_str() + text.size() || errno == ERANGE || !std::isfinite(v)) {
    return std::nullopt;
  }
  return v;
}

std::optional<int64_t> ParseInteger(const std::string& text) {
  if (text.empty()) return std::nullopt;
  char* end = nullptr;
  errno = 0;
  const long long v = std::strtoll(text.c_str(), &end, 10);
  if (end != text.c_str() + text.size() || errno == ERANGE) return std::nullopt;
  return v;
}

std::string JoinWords(std::initializer_list<std::string_view> words) {
  std::string out;
  for (std::string_view w : words) {
    if (!out.empty()) out += ", ";
    out += w;
  }
  return out;
}

}  // namespace

std::string KeyPath(const std::string& path, std::string_view key) {
  return path.empty() ? std::string(key) : path + "." + std::string(key);
}
std::string IndexPath(const std::string& path, size_t index) {
  return path + "[" + std::to_string(index) + "]";
}

std::string YamlChecker::Message() const {
  std::vector<Problem> sorted = problems_;
  std::stable_sort(sorted.begin(), sorted.end(), [](const Problem& a, const Problem& b) {
    return a.line != b.line ? a.line < b.line : a.column < b.column;
  });
  std::string out;
  for (const Problem& p : sorted) {
    if (!out.empty()) out += "\n";
    out += p.text;
  }
  return out;
}

void YamlChecker::Report(const YAML::Mark& mark, const std::string& path,
                         const std::string& message) {
  std::string line = source_;
  if (!mark.is_null()) {
    // (Appended piece by piece: GCC 12 at -O3 warns falsely, -Wstringop-overflow,
    // on `":" + std::to_string(...)`.)
    line.append(":").append(std::to_string(mark.line + 1));
    line.append(":").append(std::to_string(mark.column + 1));
  }
  line += ": ";
  if (!path.empty()) line += path + ": ";
  problems_.push_back(
      {mark.is_null() ? -1 : mark.line, mark.is_null() ? -1 : mark.column, line + message});
}

std::string YamlChecker::Describe(const YAML::Node& node) {
  if (!node.IsDefined() || node.IsNull()) return "nothing";
  if (node.IsMap()) return "a mapping";
  if (node.IsSequence()) return "a sequence";
  return "'" + node.Scalar() + "'";
}

bool YamlChecker::Mapping(const YAML::Node& node, const std::string& path,
                          std::initializer_list<std::string_view> allowed) {
  if (!node.IsMap()) {
    Report(node.Mark(), path, "expected a mapping, got " + Describe(node));
    return false;
  }
  std::vector<std::string> seen;
  for (const auto& entry : node) {
    const YAML::Node& key_node = entry.first;
    if (!key_node.IsScalar()) {
      Report(key_node.Mark(), path, "keys must be plain words, got " + Describe(key_node));
      continue;
    }
    const std::string key = key_node.Scalar();
    bool known = false;
    for (std::string_view a : allowed) known = known || a == key;
    if (!known) {
      Report(key_node.Mark(), KeyPath(path, key),
             "unknown key (allowed here: " + JoinWords(allowed) + ")");
      continue;
    }
    for (const std::string& s : seen) {
      if (s == key) {
        Report(key_node.Mark(), KeyPath(path, key), "duplicate key");
        break;
      }
    }
    seen.push_back(key);
  }
  return true;
}

bool YamlChecker::Has(const YAML::Node& mapping, std::string_view key) const {
  if (!mapping.IsMap()) return false;
  for (const auto& entry : mapping) {
    if (entry.first.IsScalar() && entry.first.Scalar() == key) return true;
  }
  return false;
}

YAML::Node YamlChecker::Get(const YAML::Node& mapping, const std::string& path,
                            std::string_view key, bool required) {
  if (mapping.IsMap()) {
    for (const auto& entry : mapping) {
      if (entry.first.IsScalar() && entry.first.Scalar() == key) return entry.second;
    }
    if (required) Report(mapping.Mark(), path, "missing required key '" + std::string(key) + "'");
  }
  // Not a zombie node from operator[] (whose Mark() throws): a valid node
  // of type Undefined, IsDefined() false, null Mark.
  return YAML::Node(YAML::NodeType::Undefined);
}

std::optional<double> YamlChecker::Number(const YAML::Node& node, const std::string& path,
                                          NumberRule rule) {
  if (!node.IsDefined()) return std::nullopt;
  std::optional<double> v;
  if (node.IsScalar()) v = ParseDouble(node.Scalar());
  if (!v || !Satisfies(rule, *v)) {
    Report(node.Mark(), path, "expected " + RuleText(rule) + ", got " + Describe(node));
    return std::nullopt;
  }
  return v;
}

std::optional<int64_t> YamlChecker::Integer(const YAML::Node& node, const std::string& path,
                                            int64_t lo, int64_t hi) {
  if (!node.IsDefined()) return std::nullopt;
  std::optional<int64_t> v;
  if (node.IsScalar()) v = ParseInteger(node.Scalar());
  if (!v || *v < lo || *v > hi) {
    Report(node.Mark(), path,
           "expected an integer in [" + std::to_string(lo) + ", " + std::to_string(hi) + "], got " +
               Describe(node));
    return std::nullopt;
  }
  return v;
}

std::optional<bool> YamlChecker::Bool(const YAML::Node& node, const std::string& path) {
  if (!node.IsDefined()) return std::nullopt;
  if (node.IsScalar() && (node.Scalar() == "true" || node.Scalar() == "false")) {
    return node.Scalar() == "true";
  }
  Report(node.Mark(), path, "expected true or false, got " + Describe(node));
  return std::nullopt;
}

std::optional<std::string> YamlChecker::String(const YAML::Node& node, const std::string& path) {
  if (!node.IsDefined()) return std::nullopt;
  if (!node.IsScalar() || node.Scalar().empty()) {
    Report(node.Mark(), path, "expected a non-empty string, got " + Describe(node));
    return std::nullopt;
  }
  return node.Scalar();
}

std::optional<std::string> YamlChecker::Word(const YAML::Node& node, const std::string& path,
                                             std::initializer_list<std::string_view> words) {
  if (!node.IsDefined()) return std::nullopt;
  if (node.IsScalar()) {
    for (std::string_view w : words) {
      if (node.Scalar() == w) return node.Scalar();
    }
  }
  Report(node.Mark(), path, "expected one of " + JoinWords(words) + "; got " + Describe(node));
  return std::nullopt;
}

std::optional<std::vector<double>> YamlChecker::Numbers(const YAML::Node& node,
                                                        const std::string& path, size_t n,
                                                        NumberRule rule) {
  if (!node.IsDefined()) return std::nullopt;
  if (!node.IsSequence() || node.size() != n) {
    Report(
        node.Mark(), path,
        "expected a sequence of " + std::to_string(n) + " numbers, got " +
            (node.IsSequence() ? "a sequence of " + std::to_string(node.size()) : Describe(node)));
    return std::nullopt;
  }
  std::vector<double> out;
  bool good = true;
  for (size_t i = 0; i < n; ++i) {
    const std::optional<double> v = Number(node[i], IndexPath(path, i), rule);
    good = good && v.has_value();
    out.push_back(v.value_or(0));
  }
  if (!good) return std::nullopt;
  return out;
}

}  // namespace sepadj::config
