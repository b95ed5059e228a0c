// contour-web's outgoing frame queue (clients/web/src/send_queue.hpp): a slow reader's latest
// values replace each other, frames without a slot are all kept in order, and the backlog's
// limit is reported.

#include <gtest/gtest.h>

#include <memory>
#include <string>

#include "send_queue.hpp"

namespace {

using contourd::web::SendQueue;

SendQueue::Item item(const std::string& text, int slot = 0) {
  return {std::make_shared<const std::string>(text), false, slot};
}

TEST(WebSendQueue, KeepsOnlyTheNewestWaitingValueOfASlotAndEveryPoint) {
  SendQueue q;
  ASSERT_TRUE(q.push(item("status 1", 1), false, 1000));
  ASSERT_TRUE(q.push(item("points 0-9"), false, 1000));
  for (int i = 2; i <= 50; ++i)
    ASSERT_TRUE(q.push(item("status " + std::to_string(i), 1), false, 1000));
  ASSERT_TRUE(q.push(item("points 10-19"), false, 1000));
  ASSERT_EQ(q.size(), 3U);
  EXPECT_EQ(*q.at(0).data, "status 50");  // in the place of the first, ahead of the points
  EXPECT_EQ(*q.at(1).data, "points 0-9");
  EXPECT_EQ(*q.at(2).data, "points 10-19");
  EXPECT_EQ(q.bytes(), std::string("status 50points 0-9points 10-19").size());
}

TEST(WebSendQueue, NeverReplacesTheFrameBeingWritten) {
  SendQueue q;
  ASSERT_TRUE(q.push(item("status 1", 1), false, 1000));
  ASSERT_TRUE(q.push(item("status 2", 1), true, 1000));  // status 1 is on the wire
  ASSERT_TRUE(q.push(item("status 3", 1), true, 1000));
  ASSERT_EQ(q.size(), 2U);
  EXPECT_EQ(*q.front().data, "status 1");
  EXPECT_EQ(*q.at(1).data, "status 3");
  q.pop();
  EXPECT_EQ(*q.front().data, "status 3");
  EXPECT_EQ(q.bytes(), 8U);
}

TEST(WebSendQueue, SlotsAreIndependent) {
  SendQueue q;
  ASSERT_TRUE(q.push(item("force a", 2), false, 1000));
  ASSERT_TRUE(q.push(item("tip a", 3), false, 1000));
  ASSERT_TRUE(q.push(item("force b", 2), false, 1000));
  ASSERT_EQ(q.size(), 2U);
  EXPECT_EQ(*q.at(0).data, "force b");
  EXPECT_EQ(*q.at(1).data, "tip a");
}

TEST(WebSendQueue, SaysWhenTheKeptBacklogPassesTheLimit) {
  SendQueue q;
  const std::string chunk(400, 'p');
  EXPECT_TRUE(q.push(item(chunk), false, 1000));
  EXPECT_TRUE(q.push(item(chunk), false, 1000));
  EXPECT_FALSE(q.push(item(chunk), false, 1000));  // 1200 bytes of points kept
  q.pop();
  EXPECT_EQ(q.bytes(), 800U);
}

}  // namespace
