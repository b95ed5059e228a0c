#pragma once
// The queue of a WebSocket client's outgoing frames, with the backpressure rule of contour-web:
// a frame with a non-zero `slot` holds a latest value (a status, a Foxglove channel's message),
// and a newer one replaces the one of its slot still waiting, so a slow reader gets fresh values
// instead of a growing backlog; frames without a slot (points, replies) are all kept, and the
// caller drops a client whose kept backlog passes a limit.

#include <cstddef>
#include <deque>
#include <memory>
#include <string>
#include <utility>

namespace contourd::web {

class SendQueue {
 public:
  struct Item {
    std::shared_ptr<const std::string> data;
    bool binary = false;
    int slot = 0;
  };
  /// Queues `item`, or puts it in the place of the waiting item of its slot. `in_flight`: the
  /// front item is being written (it is never replaced). Returns false when the queued bytes
  /// pass `max_bytes`.
  bool push(Item item, bool in_flight, std::size_t max_bytes) {
    if (item.slot != 0) {
      for (std::size_t i = in_flight ? 1 : 0; i < items_.size(); ++i) {
        if (items_[i].slot == item.slot) {
          bytes_ -= items_[i].data->size();
          bytes_ += item.data->size();
          items_[i] = std::move(item);
          return bytes_ <= max_bytes;
        }
      }
    }
    bytes_ += item.data->size();
    items_.push_back(std::move(item));
    return bytes_ <= max_bytes;
  }
  [[nodiscard]] bool empty() const { return items_.empty(); }
  [[nodiscard]] std::size_t size() const { return items_.size(); }
  [[nodiscard]] std::size_t bytes() const { return bytes_; }
  [[nodiscard]] const Item& front() const { return items_.front(); }
  [[nodiscard]] const Item& at(std::size_t i) const { return items_.at(i); }
  void pop() {
    bytes_ -= items_.front().data->size();
    items_.pop_front();
  }

 private:
  std::deque<Item> items_;
  std::size_t bytes_ = 0;
};

}  // namespace contourd::web
