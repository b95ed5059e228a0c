// The wording of the tracker's transitions: the sentences logs and clients show.
#include <gtest/gtest.h>

#include <string>

#include "contourd/tracker/wording.hpp"

namespace contourd::tracker {
namespace {

std::string word(const Transition& t) {
  char buf[192];
  word_transition(t, buf, sizeof buf);
  return buf;
}

Transition make(TransitionCode code, std::initializer_list<double> v = {},
                std::initializer_list<std::uint32_t> n = {}) {
  Transition t;
  t.code = code;
  std::size_t i = 0;
  for (const double x : v) t.value[i++] = x;
  i = 0;
  for (const std::uint32_t x : n) t.count[i++] = x;
  return t;
}

TEST(TransitionWording, GivesTheFiguresInMillimetresAndMilliseconds) {
  EXPECT_EQ(word(make(TransitionCode::kInitialise, {-0.12, 0.0015})),
            "initialise: rising to the safe height, then to the start (-120.0, 1.5) mm");
  Transition stale = make(TransitionCode::kSensorStale, {0.0612, 0.05});
  stale.flag = false;
  EXPECT_EQ(word(stale),
            "sensor stale: no new valid force sample for 61 ms (sensor_stale_s 50 "
            "ms), backing off");
  stale.flag = true;
  EXPECT_EQ(word(stale),
            "sensor stale: no new force sample for 61 ms (sensor_stale_s 50 ms), backing off");
  // The sensor's driver in fault: stale at once, whatever the sample's age.
  Transition device = make(TransitionCode::kSensorStale, {0.0031, 0.05}, {1});
  EXPECT_EQ(word(device),
            "sensor stale: the force sensor's device is in fault (its driver reports it; last "
            "fresh sample 3 ms ago), backing off");
  EXPECT_EQ(word(make(TransitionCode::kClosed, {0.0029, 0.003, 0.2368}, {237})),
            "closed: re-entered the stop circle (2.9 mm from the start, radius 3.0 mm) after "
            "236.8 mm and 237 points");
}

TEST(TransitionWording, NamesThePhaseTheFaultTheModeAndTheDirection) {
  Transition abort = make(TransitionCode::kAbort);
  abort.phase = Phase::kTrace;
  EXPECT_EQ(word(abort), "abort: trace stopped by request, retreating");
  Transition backed = make(TransitionCode::kFaultBackedOff);
  backed.fault = FaultCode::kJam;
  EXPECT_EQ(word(backed), "fault jam: backed off and at the safe height; reset_fault() to leave");
  Transition begins = make(TransitionCode::kTraceBegins, {3.19, 1.75, 4.5, -0.0301, -0.00005}, {1});
  begins.mode = Mode::kStepwise;
  begins.direction = Direction::kCw;
  EXPECT_EQ(word(begins),
            "trace: |F| = 3.19 N in the band (1.75, 4.50) N after 1 acquire moves; first point "
            "(-30.10, -0.05) mm, stepwise cw");
  EXPECT_EQ(word(make(TransitionCode::kContactSearch, {1.67, 0.1135}, {1, 19})),
            "contact at |F| = 1.67 N after 113.5 mm (search) on line 1 of 19");
}

TEST(TransitionWording, FrozenReadingsAndAStalledSafeStopSayWhatWasDone) {
  const Transition frozen =
      make(TransitionCode::kSensorFrozen, {0.3012, 0.3, 0.0071, 0.0005, 3.69});
  EXPECT_EQ(word(frozen),
            "sensor stale: the readings have not changed for 301 ms (sensor_frozen_s 300 ms) "
            "while the arm moved 7.1 mm in contact at |F| = 3.69 N: frozen, backing off");
  Transition held = make(TransitionCode::kFaultBackedOff, {0.0032, 0.0045, 0.060, 0.060}, {0, 5});
  held.fault = FaultCode::kJam;
  held.flag = true;
  EXPECT_EQ(word(held),
            "fault jam: joint 1 of 5 held where it stalled; the others backed off 3.2 of 4.5 mm "
            "along the force and rose to the safe height (60 mm); reset_fault() to leave");
  held.value[2] = 0.025;
  EXPECT_EQ(word(held),
            "fault jam: joint 1 of 5 held where it stalled; the others backed off 3.2 of 4.5 mm "
            "along the force and rose only to 25 mm (safe 60 mm), holding; reset_fault() to leave");
  Transition timeout = make(TransitionCode::kMoveTimeout, {2.0, 0.0127, 0.00005}, {0, 5});
  timeout.flag = true;
  EXPECT_EQ(word(timeout),
            "timeout: move not completed within move_timeout_s 2.00 s (joint 1 error 0.01270 rad > "
            "0.00005 rad) during the safe stop: that joint held where it is, the others go on");
  for (const Transition& t : {frozen, held, timeout}) EXPECT_LT(word_transition(t).size(), 192u);
}

TEST(TransitionWording, TheNoiseSentenceSaysHowToMendIt) {
  EXPECT_EQ(word(make(TransitionCode::kNoise, {0.5, 5.0, 0.2})),
            "noise: f_contact_min 0.5 N is not above 5.0 x sigma = 1 N (sigma 0.2000 N); raise "
            "f_contact_min_n");
}

TEST(TransitionWording, EveryCodeHasASentenceThatFitsTheBuffer) {
  for (int c = 1; c <= static_cast<int>(TransitionCode::kFaultReset); ++c) {
    // Figures of a usual trace.
    Transition t =
        make(static_cast<TransitionCode>(c), {1.25, 0.5, -0.12, 0.05, 0.01}, {500u, 500u});
    char buf[192];
    const std::size_t len = word_transition(t, buf, sizeof buf);
    EXPECT_GT(len, 10u) << c;
    EXPECT_LT(len, sizeof buf) << c << ": " << buf;
  }
  EXPECT_EQ(word(Transition{}), "");
}

TEST(TransitionWording, TheWholeSentenceIsTheBufferedOneUntruncated) {
  const Transition t = make(TransitionCode::kStartBlocked, {0.75, 0.3, -0.12, 0.0});
  EXPECT_EQ(word_transition(t), word(t));
  char small[16];
  const std::size_t len = word_transition(t, small, sizeof small);
  EXPECT_EQ(word_transition(t).size(), len);
  EXPECT_EQ(std::string(small), word_transition(t).substr(0, sizeof small - 1));
  EXPECT_EQ(word_transition(Transition{}), "");
}

}  // namespace
}  // namespace contourd::tracker
