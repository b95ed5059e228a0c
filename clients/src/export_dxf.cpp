// DXF export and outline reader (contourd/clients/export.hpp), on dxflib.

#include <dxflib/dl_creationadapter.h>
#include <dxflib/dl_dxf.h>
#include <unistd.h>

#include <cmath>
#include <cstdlib>
#include <fstream>
#include <memory>
#include <ostream>
#include <sstream>
#include <stdexcept>
#include <string>
#include <system_error>

#include "contourd/clients/export.hpp"

namespace contourd::clients {
namespace {

constexpr int kDxfClosedFlag = 1;  // group 70 bit 1 of a (LW)POLYLINE
constexpr int kInsUnitsMm = 4;     // $INSUNITS value for millimetres
constexpr const char* kLayer = "CONTOUR";

// A temporary file removed when this goes out of scope.
class TempFile {
 public:
  TempFile() {
    std::string templ = (std::filesystem::temp_directory_path() / "contourd-dxf-XXXXXX").string();
    const int fd = ::mkstemp(templ.data());
    if (fd < 0) {
      throw std::system_error(errno, std::generic_category(), "cannot create a temporary DXF file");
    }
    ::close(fd);
    path_ = templ;
  }
  TempFile(const TempFile&) = delete;
  TempFile& operator=(const TempFile&) = delete;
  ~TempFile() {
    std::error_code ec;
    std::filesystem::remove(path_, ec);
  }
  [[nodiscard]] const std::filesystem::path& path() const { return path_; }

 private:
  std::filesystem::path path_;
};

std::string slurp(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error("cannot read " + path.string());
  std::ostringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

// Collects the first polyline of a file.
class OutlineCollector : public DL_CreationAdapter {
 public:
  void addPolyline(const DL_PolylineData& data) override {
    ++outline_.polyline_count;
    collecting_ = outline_.polyline_count == 1;
    if (collecting_) {
      outline_.closed = (data.flags & kDxfClosedFlag) != 0;
      outline_.layer = getAttributes().getLayer();
      outline_.vertices.reserve(data.number);
    }
  }
  void addVertex(const DL_VertexData& data) override {
    if (collecting_) outline_.vertices.push_back({data.x, data.y});
  }
  // A POLYLINE ends with SEQEND; an LWPOLYLINE simply with the next entity, which is not a
  // vertex, so nothing needs doing for it.
  void endSequence() override { collecting_ = false; }

  DxfOutline& outline() { return outline_; }

 private:
  DxfOutline outline_;
  bool collecting_ = false;
};

}  // namespace

void write_dxf(const std::filesystem::path& path, const ExportContour& contour) {
  if (contour.points.size() < 2) {
    throw std::invalid_argument("contour " + std::to_string(contour.meta.id) + " has " +
                                std::to_string(contour.points.size()) +
                                " point(s): a DXF polyline needs at least 2");
  }
  DL_Dxf dxf;
  const DL_Codes::version version = DL_Codes::AC1015;
  std::unique_ptr<DL_WriterA> dw(dxf.out(path.c_str(), version));
  if (!dw || dw->openFailed()) {
    throw std::runtime_error("cannot write DXF file " + path.string());
  }
  // HEADER: the version written by writeHeader(), then units.
  dxf.writeHeader(*dw);
  dw->dxfString(9, "$INSUNITS");
  dw->dxfInt(70, kInsUnitsMm);
  dw->dxfString(9, "$MEASUREMENT");
  dw->dxfInt(70, 1);  // metric
  dw->sectionEnd();

  // TABLES: what R2000 readers expect to find.
  dw->sectionTables();
  dxf.writeVPort(*dw);
  dw->tableLinetypes(3);
  dxf.writeLinetype(*dw, DL_LinetypeData("BYBLOCK", "", 0, 0, 0.0));
  dxf.writeLinetype(*dw, DL_LinetypeData("BYLAYER", "", 0, 0, 0.0));
  dxf.writeLinetype(*dw, DL_LinetypeData("CONTINUOUS", "Solid line", 0, 0, 0.0));
  dw->tableEnd();
  dw->tableLayers(2);
  dxf.writeLayer(*dw, DL_LayerData("0", 0),
                 DL_Attributes("", DL_Codes::black, 100, "CONTINUOUS", 1.0));
  dxf.writeLayer(*dw, DL_LayerData(kLayer, 0),
                 DL_Attributes("", DL_Codes::red, 100, "CONTINUOUS", 1.0));
  dw->tableEnd();
  dw->tableStyle(1);
  dxf.writeStyle(*dw, DL_StyleData("standard", 0, 2.5, 1.0, 0.0, 0, 2.5, "txt", ""));
  dw->tableEnd();
  dxf.writeView(*dw);
  dxf.writeUcs(*dw);
  dw->tableAppid(1);
  dxf.writeAppid(*dw, "ACAD");
  dw->tableEnd();
  dxf.writeDimStyle(*dw, 2.5, 0.625, 0.625, 0.625, 2.5);
  dxf.writeBlockRecord(*dw);
  dw->tableEnd();
  dw->sectionEnd();

  // BLOCKS: the two spaces every drawing has.
  dw->sectionBlocks();
  dxf.writeBlock(*dw, DL_BlockData("*Model_Space", 0, 0.0, 0.0, 0.0));
  dxf.writeEndBlock(*dw, "*Model_Space");
  dxf.writeBlock(*dw, DL_BlockData("*Paper_Space", 0, 0.0, 0.0, 0.0));
  dxf.writeEndBlock(*dw, "*Paper_Space");
  dxf.writeBlock(*dw, DL_BlockData("*Paper_Space0", 0, 0.0, 0.0, 0.0));
  dxf.writeEndBlock(*dw, "*Paper_Space0");
  dw->sectionEnd();

  // ENTITIES: the outline.
  dw->sectionEntities();
  const int flags = contour.meta.closed ? kDxfClosedFlag : 0;
  const DL_Attributes attributes(kLayer, 256 /* BYLAYER */, -1, "BYLAYER", 1.0);
  dxf.writePolyline(*dw, DL_PolylineData(static_cast<int>(contour.points.size()), 0, 0, flags),
                    attributes);
  for (const auto& p : contour.points) {
    if (!std::isfinite(p.x_mm) || !std::isfinite(p.y_mm)) {
      throw std::invalid_argument("contour " + std::to_string(contour.meta.id) + " point " +
                                  std::to_string(p.seq) + " has a non-finite position");
    }
    dxf.writeVertex(*dw, DL_VertexData(p.x_mm, p.y_mm, 0.0, 0.0));
  }
  dxf.writePolylineEnd(*dw);
  dw->sectionEnd();

  dxf.writeObjects(*dw);
  dxf.writeObjectsEnd(*dw);
  dw->dxfEOF();
  dw->close();
}

std::string to_dxf(const ExportContour& contour) {
  const TempFile tmp;
  write_dxf(tmp.path(), contour);
  return slurp(tmp.path());
}

void write_export(std::ostream& out, const ExportContour& contour, ExportFormat format,
                  const SvgOptions& svg_options) {
  switch (format) {
    case ExportFormat::kCsv:
      write_csv(out, contour);
      break;
    case ExportFormat::kJson:
      out << to_json(contour);
      break;
    case ExportFormat::kSvg:
      out << to_svg(contour, svg_options);
      break;
    case ExportFormat::kDxf:
      out << to_dxf(contour);
      break;
  }
}

DxfOutline parse_dxf_outline(std::string_view dxf_text, std::string_view source_name) {
  std::istringstream in{std::string(dxf_text)};
  DL_Dxf dxf;
  OutlineCollector collector;
  if (!dxf.in(in, &collector)) {
    throw std::runtime_error(std::string(source_name) + ": not a readable DXF file");
  }
  DxfOutline& outline = collector.outline();
  if (outline.polyline_count == 0) {
    throw std::runtime_error(std::string(source_name) + ": no LWPOLYLINE or POLYLINE in the DXF");
  }
  return std::move(outline);
}

DxfOutline read_dxf_outline(const std::filesystem::path& path) {
  std::string text;
  try {
    text = slurp(path);
  } catch (const std::exception&) {
    throw std::runtime_error("cannot open DXF file " + path.string());
  }
  return parse_dxf_outline(text, path.string());
}

}  // namespace contourd::clients
