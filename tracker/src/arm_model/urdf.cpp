// URDF -> ArmSpec. urdfdom parses the standard part (links, joints, limits, inertials); what URDF
// cannot say (joint stiffness and damping, probe tip radius and stiffness, the base pose in the
// table frame, the home pose) is carried in <contourd .../> elements, which URDF parsers ignore:
//
//   <robot>
//     <contourd base_xyz_m="x y z" base_yaw_rad="a" tip_radius_m="r"
//               probe_stiffness_n_per_m="k" home_rad="q1 q2 ..."/>      (optional, once)
//     <joint ...> ... <contourd stiffness_nm_per_rad="k" damping_nms_per_rad="c"/> </joint>
//   </robot>
//
// Those are read with TinyXML, the XML parser urdfdom itself uses. A missing attribute or element
// keeps the ArmSpec/JointSpec default; an unknown attribute is an error (it is most likely a typo).
// Fixed joints are folded away: a fixed joint before a revolute one goes into that joint's origin,
// the links it carries go into the mass of the moving link they hang from.

#include <console_bridge/console.h>
#include <tinyxml.h>
#include <urdf_parser/urdf_parser.h>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <map>
#include <mutex>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "contourd/arm_model/rigid_body.hpp"
#include "contourd/tracker/arm_model.hpp"

namespace contourd::tracker {
namespace {

using Mat3 = Eigen::Matrix3d;
using V3 = Eigen::Vector3d;

[[noreturn]] void fail(const std::string& what) { throw std::invalid_argument("URDF: " + what); }

/// Collects urdfdom's console messages during one parse (instead of printing them to stderr),
/// so an exception can say what urdfdom disliked.
class CaptureHandler : public console_bridge::OutputHandler {
 public:
  void log(const std::string& text, console_bridge::LogLevel level, const char* /*file*/,
           int /*line*/) override {
    if (level >= console_bridge::CONSOLE_BRIDGE_LOG_WARN) {
      if (!messages_.empty()) messages_ += "; ";
      messages_ += text;
    }
  }
  [[nodiscard]] const std::string& messages() const { return messages_; }

 private:
  std::string messages_;
};

double parse_number(const std::string& text, const std::string& where) {
  const char* begin = text.c_str();
  char* end = nullptr;
  errno = 0;
  const double v = std::strtod(begin, &end);
  while (end != nullptr && (*end == ' ' || *end == '\t' || *end == '\n')) ++end;
  if (end == begin || end == nullptr || *end != '\0' || errno == ERANGE || !std::isfinite(v)) {
    fail(where + ": '" + text + "' is not a finite number");
  }
  return v;
}

std::vector<double> parse_numbers(const std::string& text, const std::string& where) {
  std::istringstream in(text);
  std::vector<double> out;
  std::string token;
  while (in >> token) out.push_back(parse_number(token, where));
  return out;
}

/// The attributes of a <contourd> element, checked against the allowed names.
std::map<std::string, std::string> contourd_attributes(const TiXmlElement& e,
                                                       const std::vector<std::string>& allowed,
                                                       const std::string& where) {
  std::map<std::string, std::string> out;
  for (const TiXmlAttribute* a = e.FirstAttribute(); a != nullptr; a = a->Next()) {
    const std::string name = a->Name();
    bool known = false;
    for (const auto& k : allowed) known = known || k == name;
    if (!known) {
      std::string list;
      for (const auto& k : allowed) list += (list.empty() ? "" : ", ") + k;
      fail(where + ": unknown attribute '" + name + "' (allowed: " + list + ")");
    }
    out[name] = a->Value();
  }
  return out;
}

struct JointExtras {
  bool has_stiffness = false, has_damping = false;
  double stiffness_nm_per_rad = 0.0, damping_nms_per_rad = 0.0;
};

struct TopExtras {
  bool has_base_xyz = false, has_home = false;
  Vec3 base_xyz_m;
  double base_yaw_rad = 0.0;
  bool has_tip_radius = false, has_probe_stiffness = false;
  double tip_radius_m = 0.0, probe_stiffness_n_per_m = 0.0;
  std::vector<double> home_rad;
};

/// Structural checks urdfdom would only report as "failed to parse", and the <contourd> extras.
void read_with_tinyxml(const std::string& text, TopExtras& top,
                       std::map<std::string, JointExtras>& joints) {
  TiXmlDocument doc;
  doc.Parse(text.c_str());
  if (doc.Error()) {
    fail("not well-formed XML at line " + std::to_string(doc.ErrorRow()) + ", column " +
         std::to_string(doc.ErrorCol()) + ": " + doc.ErrorDesc());
  }
  const TiXmlElement* robot = doc.FirstChildElement("robot");
  if (robot == nullptr) fail("no <robot> element at the top of the document");

  int top_count = 0;
  for (const TiXmlElement* e = robot->FirstChildElement("contourd"); e != nullptr;
       e = e->NextSiblingElement("contourd")) {
    if (++top_count > 1) fail("<robot> has more than one <contourd> element");
    const std::string where = "<contourd> (top level)";
    const auto attrs = contourd_attributes(
        *e, {"base_xyz_m", "base_yaw_rad", "tip_radius_m", "probe_stiffness_n_per_m", "home_rad"},
        where);
    if (auto it = attrs.find("base_xyz_m"); it != attrs.end()) {
      const auto v = parse_numbers(it->second, where + " base_xyz_m");
      if (v.size() != 3)
        fail(where + " base_xyz_m: expected 3 numbers \"x y z\", got " + std::to_string(v.size()));
      top.has_base_xyz = true;
      top.base_xyz_m = {v[0], v[1], v[2]};
    }
    if (auto it = attrs.find("base_yaw_rad"); it != attrs.end()) {
      top.base_yaw_rad = parse_number(it->second, where + " base_yaw_rad");
    }
    if (auto it = attrs.find("tip_radius_m"); it != attrs.end()) {
      top.has_tip_radius = true;
      top.tip_radius_m = parse_number(it->second, where + " tip_radius_m");
      if (!(top.tip_radius_m > 0.0)) fail(where + " tip_radius_m must be > 0");
    }
    if (auto it = attrs.find("probe_stiffness_n_per_m"); it != attrs.end()) {
      top.has_probe_stiffness = true;
      top.probe_stiffness_n_per_m = parse_number(it->second, where + " probe_stiffness_n_per_m");
      if (!(top.probe_stiffness_n_per_m > 0.0))
        fail(where + " probe_stiffness_n_per_m must be > 0");
    }
    if (auto it = attrs.find("home_rad"); it != attrs.end()) {
      top.has_home = true;
      top.home_rad = parse_numbers(it->second, where + " home_rad");
    }
  }

  for (const TiXmlElement* j = robot->FirstChildElement("joint"); j != nullptr;
       j = j->NextSiblingElement("joint")) {
    const char* name_c = j->Attribute("name");
    const std::string name = name_c != nullptr ? name_c : "";
    const std::string where = "<joint name=\"" + name + "\">";
    if (name.empty()) fail("a <joint> has no name attribute");
    const char* type_c = j->Attribute("type");
    const std::string type = type_c != nullptr ? type_c : "";
    if (type != "revolute" && type != "fixed") {
      fail(where + " has type '" + type +
           "': contourd supports only revolute and fixed joints (give a continuous joint "
           "type=\"revolute\" and limits)");
    }
    if (type == "revolute" && j->FirstChildElement("limit") == nullptr) {
      fail(where + " is revolute but has no <limit> element (lower, upper, effort, velocity)");
    }
    int count = 0;
    for (const TiXmlElement* e = j->FirstChildElement("contourd"); e != nullptr;
         e = e->NextSiblingElement("contourd")) {
      if (++count > 1) fail(where + " has more than one <contourd> element");
      const std::string cwhere = where + " <contourd>";
      const auto attrs =
          contourd_attributes(*e, {"stiffness_nm_per_rad", "damping_nms_per_rad"}, cwhere);
      JointExtras x;
      if (auto it = attrs.find("stiffness_nm_per_rad"); it != attrs.end()) {
        x.has_stiffness = true;
        x.stiffness_nm_per_rad = parse_number(it->second, cwhere + " stiffness_nm_per_rad");
        if (!(x.stiffness_nm_per_rad > 0.0)) fail(cwhere + " stiffness_nm_per_rad must be > 0");
      }
      if (auto it = attrs.find("damping_nms_per_rad"); it != attrs.end()) {
        x.has_damping = true;
        x.damping_nms_per_rad = parse_number(it->second, cwhere + " damping_nms_per_rad");
        if (!(x.damping_nms_per_rad >= 0.0)) fail(cwhere + " damping_nms_per_rad must be >= 0");
      }
      if (type == "fixed") fail(cwhere + ": a fixed joint has no stiffness to give");
      joints[name] = x;
    }
  }
}

using rigid_body::Frame;

Frame to_frame(const urdf::Pose& p) {
  const Eigen::Quaterniond q(p.rotation.w, p.rotation.x, p.rotation.y, p.rotation.z);
  return rigid_body::frame(q.normalized().toRotationMatrix(),
                           V3(p.position.x, p.position.y, p.position.z));
}

/// Mass properties summed in one moving link's frame: inertia about that frame's origin.
struct MassSum {
  double m_kg = 0.0;
  V3 first_moment = V3::Zero();  // sum m c
  Mat3 inertia_origin = Mat3::Zero();

  void add(const urdf::Link& link, const Frame& link_in_frame) {
    if (!link.inertial) return;
    const urdf::Inertial& in = *link.inertial;
    const Frame com = link_in_frame * to_frame(in.origin);
    Mat3 i_c;
    i_c << in.ixx, in.ixy, in.ixz, in.ixy, in.iyy, in.iyz, in.ixz, in.iyz, in.izz;
    const Mat3 i_rot = com.linear() * i_c * com.linear().transpose();
    const V3 c = com.translation();
    inertia_origin += i_rot + in.mass * (c.squaredNorm() * Mat3::Identity() - c * c.transpose());
    m_kg += in.mass;
    first_moment += in.mass * c;
  }

  void store(JointSpec& j) const {
    if (m_kg <= 0.0) return;  // no <inertial> anywhere on this body: keep the defaults
    const V3 c = first_moment / m_kg;
    const Mat3 i_com =
        inertia_origin - m_kg * (c.squaredNorm() * Mat3::Identity() - c * c.transpose());
    j.child_mass_kg = m_kg;
    j.child_com_m = {c.x(), c.y(), c.z()};
    // JointSpec keeps the diagonal only (the simulator's boxes are axis-aligned).
    j.child_inertia_kgm2 = {i_com(0, 0), i_com(1, 1), i_com(2, 2)};
  }
};

ArmSpec from_model(const urdf::ModelInterface& model, const std::string& tool_link,
                   const TopExtras& top, const std::map<std::string, JointExtras>& extras) {
  ArmSpec arm;
  arm.name = model.getName();
  if (!model.getLink(tool_link)) fail("no link named '" + tool_link + "' (the tool link)");
  urdf::LinkConstSharedPtr link = model.getRoot();
  if (!link) fail("no root link");

  // The current link in the frame of the last moving link (or the root).
  Frame pending = Frame::Identity();
  MassSum mass;  // of the body carried by the last revolute joint
  bool pending_fixed = false;
  bool reached_tool = link->name == tool_link;
  while (!reached_tool) {
    if (link->child_joints.size() > 1) {
      std::string names;
      for (const auto& j : link->child_joints) names += (names.empty() ? "" : ", ") + j->name;
      fail("<link name=\"" + link->name + "\"> has " + std::to_string(link->child_joints.size()) +
           " child joints (" + names + "): contourd needs a serial chain, not a branching tree");
    }
    if (link->child_joints.empty()) {
      fail("the chain ends at <link name=\"" + link->name + "\"> without reaching the tool link '" +
           tool_link + "'");
    }
    const urdf::Joint& joint = *link->child_joints.front();
    const Frame origin = to_frame(joint.parent_to_joint_origin_transform);
    urdf::LinkConstSharedPtr child = model.getLink(joint.child_link_name);
    if (!child) fail("<joint name=\"" + joint.name + "\"> has no child link");
    if (joint.type == urdf::Joint::FIXED) {
      pending = pending * origin;
      pending_fixed = true;
      if (!arm.joints.empty()) mass.add(*child, pending);
    } else if (joint.type == urdf::Joint::REVOLUTE) {
      if (!arm.joints.empty()) mass.store(arm.joints.back());
      if (arm.joints.size() == kMaxJoints) {
        fail("more than " + std::to_string(kMaxJoints) +
             " revolute joints in the chain (at <joint name=\"" + joint.name + "\">)");
      }
      JointSpec js;
      js.name = joint.name;
      if (pending_fixed) {
        const Frame total = pending * origin;
        js.origin_xyz_m = rigid_body::to_vec3(total.translation());
        js.origin_rpy_rad = rigid_body::rotation_rpy(total.linear());
      } else {
        const auto& p = joint.parent_to_joint_origin_transform;
        js.origin_xyz_m = {p.position.x, p.position.y, p.position.z};
        p.rotation.getRPY(js.origin_rpy_rad.x, js.origin_rpy_rad.y, js.origin_rpy_rad.z);
      }
      const V3 axis(joint.axis.x, joint.axis.y, joint.axis.z);
      if (!(axis.norm() > 1e-9)) fail("<joint name=\"" + joint.name + "\"> has a zero axis");
      const V3 unit = axis.normalized();
      js.axis = {unit.x(), unit.y(), unit.z()};
      if (!joint.limits) fail("<joint name=\"" + joint.name + "\"> has no <limit>");
      js.lower_rad = joint.limits->lower;
      js.upper_rad = joint.limits->upper;
      if (!(js.lower_rad < js.upper_rad)) {
        fail("<joint name=\"" + joint.name + "\"> <limit>: lower must be below upper");
      }
      if (joint.limits->velocity > 0.0) js.velocity_limit_rad_s = joint.limits->velocity;
      if (joint.limits->effort > 0.0) js.effort_limit_nm = joint.limits->effort;
      if (auto it = extras.find(joint.name); it != extras.end()) {
        if (it->second.has_stiffness) js.stiffness_nm_per_rad = it->second.stiffness_nm_per_rad;
        if (it->second.has_damping) js.damping_nms_per_rad = it->second.damping_nms_per_rad;
      }
      arm.joints.push_back(js);
      pending = Frame::Identity();
      pending_fixed = false;
      mass = MassSum{};
      mass.add(*child, pending);
    } else {
      fail("<joint name=\"" + joint.name + "\"> is neither revolute nor fixed");
    }
    link = child;
    reached_tool = link->name == tool_link;
  }
  if (!link->child_joints.empty()) {
    fail("<joint name=\"" + link->child_joints.front()->name + "\"> follows the tool link '" +
         tool_link + "': the tool link must end the chain");
  }
  if (arm.joints.empty()) fail("no revolute joint between the root and the tool link");
  mass.store(arm.joints.back());
  arm.tool_offset_m = rigid_body::to_vec3(pending.translation());

  if (top.has_base_xyz) arm.base_xyz_m = top.base_xyz_m;
  arm.base_yaw_rad = top.base_yaw_rad;
  if (top.has_tip_radius) arm.tip_radius_m = top.tip_radius_m;
  if (top.has_probe_stiffness) arm.probe_stiffness_n_per_m = top.probe_stiffness_n_per_m;
  const std::size_t n = arm.joints.size();
  arm.home_rad.n = n;
  for (std::size_t i = 0; i < n; ++i) {
    const JointSpec& j = arm.joints[i];
    arm.home_rad[i] = top.has_home ? top.home_rad.size() > i ? top.home_rad[i] : 0.0
                                   : std::fmin(std::fmax(0.0, j.lower_rad), j.upper_rad);
  }
  if (top.has_home) {
    if (top.home_rad.size() != n) {
      fail("<contourd> home_rad has " + std::to_string(top.home_rad.size()) +
           " values but the chain has " + std::to_string(n) + " revolute joints");
    }
    for (std::size_t i = 0; i < n; ++i) {
      const JointSpec& j = arm.joints[i];
      if (arm.home_rad[i] < j.lower_rad || arm.home_rad[i] > j.upper_rad) {
        fail("<contourd> home_rad[" + std::to_string(i) + "] = " + std::to_string(arm.home_rad[i]) +
             " is outside the limits of joint '" + j.name + "'");
      }
    }
  }
  for (const auto& [name, x] : extras) {
    bool used = false;
    for (const auto& j : arm.joints) used = used || j.name == name;
    if (!used)
      fail("<joint name=\"" + name + "\"> has a <contourd> element but is not in the chain");
  }
  return arm;
}

std::mutex& console_mutex() {
  static std::mutex m;
  return m;
}

}  // namespace

ArmSpec parse_urdf(std::string_view urdf_xml, std::string_view tool_link) {
  const std::string text(urdf_xml);
  TopExtras top;
  std::map<std::string, JointExtras> extras;
  read_with_tinyxml(text, top, extras);

  urdf::ModelInterfaceSharedPtr model;
  CaptureHandler capture;
  {
    // console_bridge's output handler is process-global: one parse at a time.
    const std::lock_guard<std::mutex> lock(console_mutex());
    console_bridge::useOutputHandler(&capture);
    try {
      model = urdf::parseURDF(text);
    } catch (const std::exception& e) {
      console_bridge::restorePreviousOutputHandler();
      fail(std::string("urdfdom failed: ") + e.what());
    }
    console_bridge::restorePreviousOutputHandler();
  }
  if (!model) {
    fail("urdfdom rejected the document: " +
         (capture.messages().empty() ? std::string("(no message)") : capture.messages()));
  }
  return from_model(*model, std::string(tool_link), top, extras);
}

ArmSpec default_arm() {
  static const ArmSpec arm = parse_urdf(default_arm_urdf());
  return arm;
}

}  // namespace contourd::tracker
