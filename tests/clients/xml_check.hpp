#pragma once
// A small XML reader on expat for the tests: well-formedness, and each element's name,
// attributes, text and parent.

#include <expat.h>

#include <cstddef>
#include <map>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

namespace contourd::clients::test_support {

struct XmlElement {
  std::string name;
  std::map<std::string, std::string> attributes;
  std::string text;
  std::ptrdiff_t parent = -1;  ///< index of the enclosing element, -1 for the root
};

struct XmlDocument {
  bool well_formed = false;
  std::string error;
  std::string root;
  std::vector<XmlElement> elements;

  [[nodiscard]] const XmlElement* by_id(const std::string& id) const {
    for (const auto& e : elements) {
      const auto it = e.attributes.find("id");
      if (it != e.attributes.end() && it->second == id) return &e;
    }
    return nullptr;
  }
  [[nodiscard]] std::size_t count(const std::string& name) const {
    std::size_t n = 0;
    for (const auto& e : elements) n += e.name == name ? 1 : 0;
    return n;
  }
};

inline XmlDocument parse_xml(const std::string& text) {
  struct State {
    XmlDocument doc;
    std::vector<std::size_t> open;
  } state;
  XML_Parser parser = XML_ParserCreate("UTF-8");
  XML_SetUserData(parser, &state);
  XML_SetElementHandler(
      parser,
      [](void* user, const XML_Char* name, const XML_Char** attrs) {
        auto* s = static_cast<State*>(user);
        XmlElement e;
        e.name = name;
        for (int i = 0; attrs[i] != nullptr; i += 2) e.attributes[attrs[i]] = attrs[i + 1];
        if (s->doc.elements.empty()) s->doc.root = name;
        e.parent = s->open.empty() ? -1 : static_cast<std::ptrdiff_t>(s->open.back());
        s->open.push_back(s->doc.elements.size());
        s->doc.elements.push_back(std::move(e));
      },
      [](void* user, const XML_Char*) { static_cast<State*>(user)->open.pop_back(); });
  XML_SetCharacterDataHandler(parser, [](void* user, const XML_Char* s, int len) {
    auto* st = static_cast<State*>(user);
    if (!st->open.empty())
      st->doc.elements[st->open.back()].text.append(s, static_cast<std::size_t>(len));
  });
  const auto status = XML_Parse(parser, text.data(), static_cast<int>(text.size()), 1);
  state.doc.well_formed = status == XML_STATUS_OK;
  if (!state.doc.well_formed) {
    state.doc.error = std::string(XML_ErrorString(XML_GetErrorCode(parser))) + " at line " +
                      std::to_string(XML_GetCurrentLineNumber(parser));
  }
  XML_ParserFree(parser);
  return state.doc;
}

inline std::vector<std::pair<double, double>> polyline_points(const XmlElement& e) {
  std::vector<std::pair<double, double>> out;
  std::istringstream in(e.attributes.at("points"));
  std::string pair;
  while (in >> pair) {
    const auto comma = pair.find(',');
    out.emplace_back(std::stod(pair.substr(0, comma)), std::stod(pair.substr(comma + 1)));
  }
  return out;
}

}  // namespace contourd::clients::test_support
