// IoExecutor: the one I/O thread the CAN drivers and the serial drivers run their I/O on.
#include "contourd/drivers/io_executor.hpp"

#include <gtest/gtest.h>

#include <atomic>
#include <thread>
#include <vector>

namespace {

using contourd::drivers::IoExecutor;

TEST(IoExecutorTest, RunExecutesOnTheIoThreadAndWaitsForIt) {
  IoExecutor io;
  io.start();
  std::thread::id where;
  bool on_io = false;
  io.run([&] {
    where = std::this_thread::get_id();
    on_io = io.on_io_thread();
  });
  EXPECT_NE(where, std::this_thread::get_id());
  EXPECT_TRUE(on_io);
  io.stop();
}

TEST(IoExecutorTest, RunExecutesInlineWhenTheThreadIsNotRunning) {
  IoExecutor io;
  std::thread::id where;
  io.run([&] { where = std::this_thread::get_id(); });
  EXPECT_EQ(where, std::this_thread::get_id());
}

TEST(IoExecutorTest, RunFromTheIoThreadDoesNotDeadlock) {
  IoExecutor io;
  io.start();
  int inner = 0;
  io.run([&] { io.run([&] { inner = 1; }); });
  EXPECT_EQ(inner, 1);
  io.stop();
}

TEST(IoExecutorTest, StopRunsTheLastHandlerAfterTheQueuedOnesAndJoins) {
  IoExecutor io;
  std::vector<int> order;
  bool on_thread_ran_first = false;
  io.start([&] { on_thread_ran_first = order.empty(); });
  io.post([&] { order.push_back(1); });
  io.post([&] { order.push_back(2); });
  io.stop([&] { order.push_back(3); });
  EXPECT_TRUE(on_thread_ran_first);
  EXPECT_EQ(order, (std::vector<int>{1, 2, 3}));
  EXPECT_FALSE(io.active());
}

TEST(IoExecutorTest, RestartsAfterAStop) {
  IoExecutor io;
  io.start();
  io.stop();
  io.start();
  EXPECT_TRUE(io.active());
  std::atomic<int> ran{0};
  io.run([&] { ran = 1; });
  EXPECT_EQ(ran.load(), 1);
  io.stop();
}

TEST(IoExecutorTest, ALongHandlerRunsUntilItsStopFlagAndThenStopCompletes) {
  IoExecutor io;
  std::atomic<bool> stop{false};
  std::atomic<int> loops{0};
  io.start();
  io.post([&] {
    while (!stop) {
      ++loops;
      std::this_thread::yield();
    }
  });
  while (loops.load() == 0) std::this_thread::yield();
  stop = true;
  io.stop();
  EXPECT_GT(loops.load(), 0);
}

}  // namespace
