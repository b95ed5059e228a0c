// The CANopen side of the emulated cell: one CiA 301 node per joint of the ODE arm (object
// dictionary, NMT, boot-up, heartbeat producer and consumer, SDO server, PDOs, SYNC, EMCY), each
// carrying the CiA 402 drive of emulate_cia402.cpp.
// Choices the standards leave open follow docs/canopen-bring-up.md; sim/README.md summarises them.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <numbers>

#include "contourd/drivers/bytes.hpp"
#include "emulate_canopen_node.hpp"

namespace contourd::sim::detail {

namespace bytes = drivers::bytes;

std::int32_t drive_counts_from_rad(const EmulatedDrive& d, double rad) noexcept {
  const double c =
      std::round(rad * d.gear_ratio * d.counts_per_revolution / (2.0 * std::numbers::pi));
  return static_cast<std::int32_t>(d.zero_offset_counts +
                                   d.direction * static_cast<std::int64_t>(c));
}

double drive_rad_from_counts(const EmulatedDrive& d, double counts) noexcept {
  return (counts - d.zero_offset_counts) * d.direction * 2.0 * std::numbers::pi /
         (d.gear_ratio * d.counts_per_revolution);
}

CanopenServer::CanopenServer(std::vector<EmulatedDrive> drives,
                             std::span<const tracker::JointSpec> joints) {
  nodes_.resize(drives.size());
  for (std::size_t i = 0; i < drives.size(); ++i) {
    Node& n = nodes_[i];
    n.cfg = drives[i];
    if (!co::valid_node_id(n.cfg.node_id)) {
      throw std::invalid_argument("CAN emulator: node ID " + std::to_string(n.cfg.node_id) +
                                  " is not 1..127");
    }
    if (n.cfg.counts_per_revolution <= 0 || !(n.cfg.gear_ratio > 0.0) ||
        (n.cfg.direction != 1 && n.cfg.direction != -1)) {
      throw std::invalid_argument(
          "CAN emulator: node " + std::to_string(n.cfg.node_id) +
          ": counts_per_revolution and gear_ratio must be > 0, direction +1 or -1");
    }
    for (std::size_t j = 0; j < i; ++j) {
      if (nodes_[j].cfg.node_id == n.cfg.node_id) {
        throw std::invalid_argument("CAN emulator: node ID " + std::to_string(n.cfg.node_id) +
                                    " used twice");
      }
    }
    if (i < joints.size()) {
      n.lower_rad = joints[i].lower_rad;
      n.upper_rad = joints[i].upper_rad;
    }
    const std::int32_t a = drive_counts_from_rad(n.cfg, n.lower_rad);
    const std::int32_t b = drive_counts_from_rad(n.cfg, n.upper_rad);
    n.build(std::min(a, b), std::max(a, b));
  }
}

CanopenServer::~CanopenServer() = default;

CanopenServer::Node* CanopenServer::find(std::uint8_t node) noexcept {
  for (auto& n : nodes_) {
    if (n.cfg.node_id == node) return &n;
  }
  return nullptr;
}
const CanopenServer::Node* CanopenServer::find(std::uint8_t node) const noexcept {
  for (const auto& n : nodes_) {
    if (n.cfg.node_id == node) return &n;
  }
  return nullptr;
}
bool CanopenServer::has_node(std::uint8_t node) const noexcept { return find(node) != nullptr; }
std::size_t CanopenServer::size() const noexcept { return nodes_.size(); }

void emcy(CanopenServer& s, CanopenServer::Node& n, std::uint16_t code, std::vector<Frame>& out) {
  if (n.nmt == NmtState::kStopped || n.silent || n.booting) return;
  co::Emcy e;
  e.node = n.cfg.node_id;
  e.error_code = code;
  e.error_register = code == 0 ? 0 : n.error_register;
  out.push_back(co::emcy_frame(e));
  ++s.emcys;
}

void reset_node(CanopenServer& s, CanopenServer::Node& n, bool communication_only, double now_s,
                std::vector<Frame>& out) {
  n.reset_od(communication_only);
  n.nmt = NmtState::kPreOperational;
  n.sdo.reset();
  for (auto& r : n.rpdo) r = {};
  for (auto& t : n.tpdo) t = {};
  n.master_seen = n.master_lost = false;
  n.state = State::kSwitchOnDisabled;
  n.cw = 0;
  n.error_code = 0;
  n.error_register = 0;
  n.limit = false;
  hold_here(n);
  if (n.boot_late_s >= 0.0) {
    n.booting = true;
    n.boot_at_s = now_s + n.boot_late_s;
    n.boot_late_s = -1.0;
    return;
  }
  n.booting = false;
  n.next_heartbeat_s = now_s + n.u32(0x1017) * 1e-3;
  if (!n.silent) {
    out.push_back(co::heartbeat_frame(n.cfg.node_id, NmtState::kBootUp));
    ++s.boot_ups;
  }
}

// ---- SDO ---------------------------------------------------------------------------------------

std::uint32_t check_map_entry(CanopenServer::Node& n, std::uint32_t value, bool receive) noexcept {
  const auto m = co::decode_pdo_mapping_entry(value);
  const OdEntry* e = n.entry(m.index, m.sub);
  if (e == nullptr || !e->mappable || e->size * 8 != m.bits) return abort_code(A::kNotMappable);
  if (receive && e->access != Access::kRw) return abort_code(A::kNotMappable);
  return 0;
}

/// Validates and stores a write, with its side effects; returns the abort code (0: done).
std::uint32_t write_entry(CanopenServer& s, CanopenServer::Node& n, OdEntry& e, std::uint32_t v,
                          double now_s, std::vector<Frame>& out) {
  const std::uint16_t idx = e.index;
  const bool rpdo_comm = idx >= 0x1400 && idx < 0x1400 + kPdos;
  const bool tpdo_comm = idx >= 0x1800 && idx < 0x1800 + kPdos;
  const bool rpdo_map = idx >= 0x1600 && idx < 0x1600 + kPdos;
  const bool tpdo_map = idx >= 0x1A00 && idx < 0x1A00 + kPdos;
  if (idx == 0x1019 && (v == 1 || v > 240)) return abort_code(A::kInvalidValue);
  if (rpdo_comm || tpdo_comm) {
    const bool valid_now = (n.u32(idx, 1) & co::kPdoCobIdInvalid) == 0;
    if (e.sub == 1) {
      if (v & co::kPdoCobIdInvalid) {
        // disabling is always allowed
      } else if ((v & 0x20000000U) || (v & 0x1FFFF800U)) {
        return abort_code(A::kInvalidValue);  // 29-bit identifiers are not supported
      } else if (valid_now && (v & 0x7FF) != (e.value & 0x7FF)) {
        return abort_code(A::kInvalidValue);  // the COB-ID of a valid PDO cannot change
      }
    } else if (e.sub == 2) {
      const bool ok = v <= 240 || (tpdo_comm ? v >= 252 : v >= 254);
      if (!ok) return abort_code(A::kInvalidValue);
    } else if (e.sub == 3 && valid_now) {
      return abort_code(A::kInvalidValue);  // inhibit time only while the PDO is disabled
    }
  }
  if (rpdo_map || tpdo_map) {
    const auto comm = static_cast<std::uint16_t>((rpdo_map ? 0x1400 : 0x1800) + (idx & 0xFF));
    if (n.pdo_valid(comm)) return abort_code(A::kParameterIncompatible);
    if (e.sub == 0) {
      if (v > 8) return abort_code(A::kValueTooHigh);
      unsigned bits = 0;
      for (std::uint8_t i = 1; i <= v; ++i) {
        const std::uint32_t m = n.u32(idx, i);
        if (const auto code = check_map_entry(n, m, rpdo_map)) return code;
        bits += m & 0xFF;
      }
      if (bits > 64) return abort_code(A::kPdoTooLong);
    } else {
      if (n.u32(idx, 0) != 0) return abort_code(A::kParameterIncompatible);
      if (const auto code = check_map_entry(n, v, rpdo_map)) return code;
    }
  }
  if (idx == ds::kModesOfOperation) {
    const auto m = static_cast<std::int8_t>(v);
    if (m != 0 && m != 1 && m != 8) return abort_code(A::kInvalidValue);
  }
  if (idx == ds::kControlword) {
    apply_controlword(s, n, static_cast<std::uint16_t>(v), out);
    return 0;
  }
  const std::uint32_t old = e.value;
  e.value = v;
  if (idx == 0x1017) n.next_heartbeat_s = now_s + v * 1e-3;
  if (idx == 0x1016) n.master_seen = n.master_lost = false;
  if ((rpdo_comm || tpdo_comm) && e.sub == 1 && (old & co::kPdoCobIdInvalid) &&
      !(v & co::kPdoCobIdInvalid)) {
    if (tpdo_comm)
      n.tpdo[idx & 0xFF] = {};
    else
      n.rpdo[idx & 0xFF] = {};
  }
  if (idx == ds::kModesOfOperation &&
      static_cast<std::int8_t>(old) != static_cast<std::int8_t>(v) &&
      n.state == State::kOperationEnabled) {
    n.pp_pos = n.pp_goal = n.demand_counts;
    n.pp_vel = 0.0;
    n.pp_has_next = false;
  }
  return 0;
}

void sdo_server(CanopenServer& s, CanopenServer::Node& n, const Frame& f, double now_s,
                std::vector<Frame>& out) {
  co::SdoServer::Hooks hooks;
  hooks.refresh = [&] { n.refresh(); };
  hooks.write = [&](OdEntry& e, std::uint32_t v) { return write_entry(s, n, e, v, now_s, out); };
  const auto outcome = n.sdo.serve(n.cfg.node_id, n.od, f, out, hooks);
  if (outcome == co::SdoServer::Outcome::kIgnored) return;
  ++s.sdo_requests;
  if (outcome == co::SdoServer::Outcome::kAborted) ++s.sdo_aborts;
}

// ---- PDOs --------------------------------------------------------------------------------------

void apply_rpdo(CanopenServer& s, CanopenServer::Node& n, int k,
                const std::array<std::uint8_t, 8>& data, double now_s, std::vector<Frame>& out) {
  const auto map = static_cast<std::uint16_t>(0x1600 + k);
  const std::uint32_t count = n.u32(map, 0);
  std::size_t off = 0;
  bool have_cw = false;
  std::uint16_t cw = 0;
  for (std::uint8_t i = 1; i <= count; ++i) {
    const auto m = co::decode_pdo_mapping_entry(n.u32(map, i));
    const std::size_t len = m.bits / 8;
    std::array<std::uint8_t, 4> b{};
    std::copy_n(data.begin() + static_cast<std::ptrdiff_t>(off), len, b.begin());
    off += len;
    const std::uint32_t v = bytes::get_u32_le(b);
    if (m.index == ds::kControlword && m.sub == 0) {
      have_cw = true;  // applied last, so a new set-point sees the target of the same PDO
      cw = static_cast<std::uint16_t>(v);
      continue;
    }
    if (OdEntry* e = n.entry(m.index, m.sub)) (void)write_entry(s, n, *e, v, now_s, out);
  }
  if (have_cw) apply_controlword(s, n, cw, out);
}

std::size_t rpdo_bytes(CanopenServer::Node& n, int k) noexcept {
  const auto map = static_cast<std::uint16_t>(0x1600 + k);
  std::size_t bits = 0;
  for (std::uint8_t i = 1; i <= n.u32(map, 0); ++i) bits += n.u32(map, i) & 0xFF;
  return bits / 8;
}

Frame build_tpdo(CanopenServer::Node& n, int k) noexcept {
  const auto map = static_cast<std::uint16_t>(0x1A00 + k);
  Frame f;
  f.id = n.u32(static_cast<std::uint16_t>(0x1800 + k), 1) & 0x7FF;
  std::size_t off = 0;
  for (std::uint8_t i = 1; i <= n.u32(map, 0); ++i) {
    const auto m = co::decode_pdo_mapping_entry(n.u32(map, i));
    const OdEntry* e = n.entry(m.index, m.sub);
    const std::size_t len = m.bits / 8;
    const std::uint32_t v = e ? e->value : 0;
    for (std::size_t j = 0; j < len && off < 8; ++j)
      f.data[off++] = static_cast<std::uint8_t>(v >> (8 * j));
  }
  f.len = static_cast<std::uint8_t>(off);
  return f;
}

void send_tpdo(CanopenServer& s, CanopenServer::Node& n, int k, const Frame& f, double now_s,
               std::vector<Frame>& out) {
  auto& t = n.tpdo[k];
  t.last = f.data;
  t.last_len = f.len;
  t.sent = true;
  t.last_sent_s = now_s;
  out.push_back(f);
  ++s.tpdos;
}

// ---- the server --------------------------------------------------------------------------------

void CanopenServer::power_up(double now_s, std::vector<Frame>& out) {
  for (auto& n : nodes_) reset_node(*this, n, false, now_s, out);
}

void CanopenServer::receive(const Frame& f, double now_s, std::vector<Frame>& out) {
  if (f.is_error() || f.is_extended()) return;
  const std::uint32_t id = f.id & drivers::can::kSffMask;
  if (f.is_remote()) return;  // RTR is not allowed on our PDOs (bit 30)
  if (id == 0x000) {
    const auto req = co::decode_nmt(f);
    if (!req) return;
    for (auto& n : nodes_) {
      if ((req->node != 0 && req->node != n.cfg.node_id) || n.silent || n.booting) continue;
      switch (req->command) {
        case co::NmtCommand::kStart:
          n.nmt = NmtState::kOperational;
          break;
        case co::NmtCommand::kStop:
          n.nmt = NmtState::kStopped;
          n.sdo.reset();
          break;
        case co::NmtCommand::kEnterPreOperational:
          n.nmt = NmtState::kPreOperational;
          break;
        case co::NmtCommand::kResetNode:
          reset_node(*this, n, false, now_s, out);
          break;
        case co::NmtCommand::kResetCommunication:
          reset_node(*this, n, true, now_s, out);
          break;
      }
    }
    return;
  }
  if (id == 0x080) {
    if (f.len > 1) return;
    ++syncs;
    for (auto& n : nodes_) {
      if (n.silent || n.booting || n.nmt != NmtState::kOperational) continue;
      for (int k = 0; k < kPdos; ++k) {
        if (n.rpdo[k].pending) {
          n.rpdo[k].pending = false;
          apply_rpdo(*this, n, k, n.rpdo[k].data, now_s, out);
        }
      }
      n.refresh();
      for (int k = 0; k < kPdos; ++k) {
        const auto comm = static_cast<std::uint16_t>(0x1800 + k);
        if (!n.pdo_valid(comm)) continue;
        const std::uint32_t type = n.u32(comm, 2);
        if (type > 240) continue;
        const Frame t = build_tpdo(n, k);
        if (type == 0) {
          if (!n.tpdo[k].sent || t.len != n.tpdo[k].last_len || t.data != n.tpdo[k].last)
            send_tpdo(*this, n, k, t, now_s, out);
        } else if (++n.tpdo[k].syncs >= type) {
          n.tpdo[k].syncs = 0;
          send_tpdo(*this, n, k, t, now_s, out);
        }
      }
    }
    return;
  }
  for (auto& n : nodes_) {
    if (n.silent || n.booting) continue;
    const std::uint32_t consumer = n.u32(0x1016, 1);
    const std::uint32_t master = (consumer >> 16) & 0x7F;
    if (master != 0 && id == 0x700 + master && f.len >= 1) {
      n.master_seen = true;
      n.master_lost = false;
      n.master_heartbeat_s = now_s;
    }
    if (n.nmt == NmtState::kStopped) continue;
    if (id == 0x600U + n.cfg.node_id) {
      sdo_server(*this, n, f, now_s, out);
      continue;
    }
    if (n.nmt != NmtState::kOperational) continue;
    for (int k = 0; k < kPdos; ++k) {
      const std::uint32_t cob = n.u32(static_cast<std::uint16_t>(0x1400 + k), 1);
      if ((cob & co::kPdoCobIdInvalid) || (cob & 0x7FF) != id) continue;
      ++rpdos;
      if (f.len < rpdo_bytes(n, k)) {
        const std::uint8_t reg = n.error_register;
        n.error_register = reg | co::kErrRegGeneric | co::kErrRegCommunication;
        emcy(*this, n, kEmcyPdoLength, out);
        n.error_register = reg;
        continue;
      }
      const std::uint32_t type = n.u32(static_cast<std::uint16_t>(0x1400 + k), 2);
      if (type <= 240) {
        n.rpdo[k].data = f.data;
        n.rpdo[k].pending = true;
      } else {
        apply_rpdo(*this, n, k, f.data, now_s, out);
      }
    }
  }
}

void CanopenServer::tick(double now_s, std::vector<Frame>& out) {
  for (auto& n : nodes_) {
    if (n.booting) {
      if (now_s < n.boot_at_s) continue;
      n.booting = false;
      n.next_heartbeat_s = now_s + n.u32(0x1017) * 1e-3;
      if (!n.silent) {
        out.push_back(co::heartbeat_frame(n.cfg.node_id, NmtState::kBootUp));
        ++boot_ups;
      }
      continue;
    }
    // Heartbeat producer.
    const std::uint32_t period_ms = n.u32(0x1017);
    if (period_ms > 0 && now_s >= n.next_heartbeat_s) {
      n.next_heartbeat_s += period_ms * 1e-3;
      if (n.next_heartbeat_s < now_s) n.next_heartbeat_s = now_s + period_ms * 1e-3;
      if (!n.silent && !n.heartbeat_stopped) {
        out.push_back(co::heartbeat_frame(n.cfg.node_id, n.nmt));
        ++heartbeats;
      }
    }
    // Heartbeat consumer: the master's.
    const std::uint32_t consumer = n.u32(0x1016, 1);
    const double timeout_s = (consumer & 0xFFFF) * 1e-3;
    if (((consumer >> 16) & 0x7F) != 0 && timeout_s > 0.0 && n.master_seen && !n.master_lost &&
        n.nmt != NmtState::kStopped && now_s - n.master_heartbeat_s > timeout_s) {
      n.master_lost = true;
      enter_fault(*this, n, kEmcyHeartbeat, out);
    }
    // Event-driven TPDOs (transmission type 254/255): on change, inhibit time and event timer.
    if (n.nmt != NmtState::kOperational || n.silent) continue;
    bool refreshed = false;
    for (int k = 0; k < kPdos; ++k) {
      const auto comm = static_cast<std::uint16_t>(0x1800 + k);
      if (!n.pdo_valid(comm) || n.u32(comm, 2) < 254) continue;
      if (!refreshed) {
        n.refresh();
        refreshed = true;
      }
      const Frame t = build_tpdo(n, k);
      auto& st = n.tpdo[k];
      const double inhibit_s = n.u32(comm, 3) * 1e-4;
      const double event_s = n.u32(comm, 5) * 1e-3;
      if (now_s - st.last_sent_s < inhibit_s) continue;
      const bool changed = !st.sent || t.len != st.last_len || t.data != st.last;
      if (changed || (event_s > 0.0 && now_s - st.last_sent_s >= event_s))
        send_tpdo(*this, n, k, t, now_s, out);
    }
  }
}

void CanopenServer::update_present(const drivers::JointState& js) noexcept {
  for (std::size_t i = 0; i < nodes_.size() && i < js.count; ++i) {
    Node& n = nodes_[i];
    n.present_rad = js.position_rad[i];
    n.velocity_rad_s = js.velocity_rad_s[i];
    n.actual = drive_counts_from_rad(n.cfg, n.present_rad);
    n.velocity_counts = static_cast<std::int32_t>(
        std::lround(n.cfg.direction * n.velocity_rad_s * n.cfg.gear_ratio *
                    n.cfg.counts_per_revolution / (2.0 * std::numbers::pi)));
    if (!n.have_present) {
      n.have_present = true;
      hold_here(n);
    }
  }
}

bool CanopenServer::set_heartbeat_stopped(std::uint8_t node, bool on) noexcept {
  Node* n = find(node);
  if (n) n->heartbeat_stopped = on;
  return n != nullptr;
}

bool CanopenServer::raise_fault(std::uint8_t node, std::uint16_t code, double /*now_s*/,
                                std::vector<Frame>& out) {
  Node* n = find(node);
  if (n) enter_fault(*this, *n, code, out);
  return n != nullptr;
}

bool CanopenServer::set_silent(std::uint8_t node, bool on) noexcept {
  Node* n = find(node);
  if (n) n->silent = on;
  return n != nullptr;
}

void CanopenServer::set_all_silent(bool on) noexcept {
  for (auto& n : nodes_) n.silent = on;
}

bool CanopenServer::set_boot_late(std::uint8_t node, double delay_s) noexcept {
  Node* n = find(node);
  if (n) n->boot_late_s = delay_s;
  return n != nullptr;
}

void CanopenServer::clear_switches() noexcept {
  for (auto& n : nodes_) {
    n.silent = false;
    n.heartbeat_stopped = false;
    n.boot_late_s = -1.0;
  }
}

ds::State CanopenServer::drive_state(std::uint8_t node) const noexcept {
  const Node* n = find(node);
  return n ? n->state : State::kUnknown;
}

co::NmtState CanopenServer::nmt_state(std::uint8_t node) const noexcept {
  const Node* n = find(node);
  return n ? n->nmt : NmtState::kBootUp;
}

std::uint16_t CanopenServer::statusword(std::uint8_t node) const noexcept {
  Node* n = const_cast<CanopenServer*>(this)->find(node);
  return n ? n->statusword() : 0;
}

}  // namespace contourd::sim::detail
