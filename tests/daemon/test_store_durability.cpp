// The store's durability: the commits that end a contour, store a location or a calibration, or
// delete, sync the WAL to disk (counted by a VFS that wraps the default one) and the point
// batches do not; a full database keeps every point in memory and writes them all once it has
// room; a damaged file is named with what to do at open, by --db-check and by --db-recover;
// the retention limit; names with control characters.
#include <gtest/gtest.h>
#include <sqlite3.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <thread>
#include <vector>

#include "contourd/daemon/store.hpp"

namespace fs = std::filesystem;
using namespace contourd::daemon;

namespace {

fs::path fresh_dir(const std::string& name) {
  const fs::path d =
      fs::temp_directory_path() / ("contourd-dur-" + name + "-" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

// ---- a VFS that counts xSync calls per file kind, forwarding everything to the default one.
std::atomic<int> g_wal_syncs{0};
std::atomic<int> g_db_syncs{0};
sqlite3_vfs* g_real = nullptr;

struct CountingFile {
  sqlite3_file base;
  sqlite3_file* real;
  bool wal;
};

sqlite3_file* real_of(sqlite3_file* f) { return reinterpret_cast<CountingFile*>(f)->real; }

int c_close(sqlite3_file* f) { return real_of(f)->pMethods->xClose(real_of(f)); }
int c_read(sqlite3_file* f, void* p, int n, sqlite3_int64 o) {
  return real_of(f)->pMethods->xRead(real_of(f), p, n, o);
}
int c_write(sqlite3_file* f, const void* p, int n, sqlite3_int64 o) {
  return real_of(f)->pMethods->xWrite(real_of(f), p, n, o);
}
int c_truncate(sqlite3_file* f, sqlite3_int64 n) {
  return real_of(f)->pMethods->xTruncate(real_of(f), n);
}
int c_sync(sqlite3_file* f, int flags) {
  (reinterpret_cast<CountingFile*>(f)->wal ? g_wal_syncs : g_db_syncs).fetch_add(1);
  return real_of(f)->pMethods->xSync(real_of(f), flags);
}
int c_size(sqlite3_file* f, sqlite3_int64* n) {
  return real_of(f)->pMethods->xFileSize(real_of(f), n);
}
int c_lock(sqlite3_file* f, int l) { return real_of(f)->pMethods->xLock(real_of(f), l); }
int c_unlock(sqlite3_file* f, int l) { return real_of(f)->pMethods->xUnlock(real_of(f), l); }
int c_check(sqlite3_file* f, int* out) {
  return real_of(f)->pMethods->xCheckReservedLock(real_of(f), out);
}
int c_control(sqlite3_file* f, int op, void* arg) {
  return real_of(f)->pMethods->xFileControl(real_of(f), op, arg);
}
int c_sector(sqlite3_file* f) { return real_of(f)->pMethods->xSectorSize(real_of(f)); }
int c_chars(sqlite3_file* f) { return real_of(f)->pMethods->xDeviceCharacteristics(real_of(f)); }
int c_shm_map(sqlite3_file* f, int pg, int sz, int ext, void volatile** pp) {
  return real_of(f)->pMethods->xShmMap(real_of(f), pg, sz, ext, pp);
}
int c_shm_lock(sqlite3_file* f, int off, int n, int flags) {
  return real_of(f)->pMethods->xShmLock(real_of(f), off, n, flags);
}
void c_shm_barrier(sqlite3_file* f) { real_of(f)->pMethods->xShmBarrier(real_of(f)); }
int c_shm_unmap(sqlite3_file* f, int del) {
  return real_of(f)->pMethods->xShmUnmap(real_of(f), del);
}
int c_fetch(sqlite3_file* f, sqlite3_int64 o, int n, void** pp) {
  return real_of(f)->pMethods->xFetch(real_of(f), o, n, pp);
}
int c_unfetch(sqlite3_file* f, sqlite3_int64 o, void* p) {
  return real_of(f)->pMethods->xUnfetch(real_of(f), o, p);
}

sqlite3_io_methods g_methods = {
    3,          c_close,       c_read,      c_write,   c_truncate, c_sync,  c_size,
    c_lock,     c_unlock,      c_check,     c_control, c_sector,   c_chars, c_shm_map,
    c_shm_lock, c_shm_barrier, c_shm_unmap, c_fetch,   c_unfetch};

int c_open(sqlite3_vfs*, sqlite3_filename name, sqlite3_file* f, int flags, int* out_flags) {
  auto* c = reinterpret_cast<CountingFile*>(f);
  c->real = reinterpret_cast<sqlite3_file*>(c + 1);
  c->wal = (flags & SQLITE_OPEN_WAL) != 0;
  const int r = g_real->xOpen(g_real, name, c->real, flags, out_flags);
  c->base.pMethods = c->real->pMethods != nullptr ? &g_methods : nullptr;
  return r;
}

sqlite3_vfs g_vfs{};

void install_counting_vfs() {
  if (g_real != nullptr) return;
  g_real = sqlite3_vfs_find(nullptr);
  g_vfs = *g_real;
  g_vfs.zName = "contourd-test-counting";
  g_vfs.szOsFile = static_cast<int>(sizeof(CountingFile)) + g_real->szOsFile;
  g_vfs.xOpen = c_open;
  sqlite3_vfs_register(&g_vfs, 1);  // the default from here on: Store opens through it
}

// ---- helpers

contourd::tracker::ContourPoint point(std::uint32_t seq) {
  contourd::tracker::ContourPoint p;
  p.seq = seq;
  p.t_s = 0.001 * seq;
  p.p_m = {0.01 + 1e-5 * seq, 0.02};
  p.p_raw_m = p.p_m;
  p.f_table_n = {3.0, 0.0};
  p.n_in = {-1.0, 0.0};
  p.q_rad.n = 3;
  p.q_rad[0] = 0.1;
  p.q_rad[1] = 0.2;
  p.q_rad[2] = 0.3 + 1e-6 * seq;
  return p;
}

std::vector<contourd::tracker::ContourPoint> points(std::uint32_t n, std::uint32_t from = 0) {
  std::vector<contourd::tracker::ContourPoint> out;
  for (std::uint32_t i = 0; i < n; ++i) out.push_back(point(from + i));
  return out;
}

std::int64_t contour(Store& s, const std::string& name, std::uint32_t n_points, bool end) {
  ContourMeta m;
  m.name = name;
  m.joint_count = 3;
  const auto id = s.create_contour(m);
  if (n_points > 0) s.append_points(id, points(n_points));
  if (end) s.finish_contour(id, true, true, 0, "", 1.0);
  return id;
}

// Waits for `done` with a bound far beyond any load (the writer's interval is 10 ms).
template <typename F>
bool eventually(F done) {
  const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(60);
  while (!done()) {
    if (std::chrono::steady_clock::now() > until) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  return true;
}

// Garbage over three pages in the middle of the file, where the points' pages are (the
// schema and the small tables' roots, made first, are at the start).
void damage(const fs::path& file) {
  const auto pages = fs::file_size(file) / 4096U;
  ASSERT_GT(pages, 40U) << "the test database is too small to damage in the middle";
  std::fstream f(file, std::ios::in | std::ios::out | std::ios::binary);
  f.seekp(static_cast<std::streamoff>(pages / 2 * 4096U));
  const std::string junk(3 * 4096, '\xa5');
  f.write(junk.data(), static_cast<std::streamsize>(junk.size()));
}

// A database of `n` closed contours of 400 points each, closed so its WAL is checkpointed.
void make_db(const fs::path& file, int n) {
  Store s(file.string());
  for (int i = 0; i < n; ++i) contour(s, "c" + std::to_string(i), 400, true);
}

}  // namespace

TEST(StoreDurability, EndingCommitsSyncTheWalAndPointBatchesDoNot) {
  install_counting_vfs();
  const auto dir = fresh_dir("sync");
  Store s((dir / "s.db").string());
  ContourMeta m;
  m.name = "synced";
  m.joint_count = 3;
  const auto id = s.create_contour(m);

  g_wal_syncs = 0;
  for (int b = 0; b < 5; ++b) s.append_points(id, points(100, static_cast<std::uint32_t>(100 * b)));
  EXPECT_EQ(g_wal_syncs.load(), 0) << "a point batch (synchronous=NORMAL) synced the WAL";

  const auto synced = [&](const char* what, auto&& op) {
    g_wal_syncs = 0;
    op();
    EXPECT_GE(g_wal_syncs.load(), 1) << what << " was not committed at synchronous=FULL";
  };
  synced("finish_contour", [&] { s.finish_contour(id, true, true, 0, "", 2.0); });
  LocationRecord l;
  l.reference_id = id;
  synced("add_location", [&] { l.id = s.add_location(l); });
  l.done = true;
  synced("update_location", [&] { EXPECT_TRUE(s.update_location(l)); });
  CalibrationRecord c;
  synced("create_calibration", [&] { c.id = s.create_calibration(c); });
  c.done = c.ok = true;
  synced("update_calibration", [&] { s.update_calibration(c); });
  synced("set_active_calibration", [&] { s.set_active_calibration(c.id); });
  const auto other = contour(s, "deleted", 10, true);
  synced("remove", [&] { EXPECT_TRUE(s.remove(other)); });

  // Back to NORMAL after each of them.
  g_wal_syncs = 0;
  const auto next = s.create_contour(m);
  s.append_points(next, points(100));
  EXPECT_EQ(g_wal_syncs.load(), 0) << "synchronous stayed FULL after an ending commit";
}

TEST(StoreDurability, FullDatabaseKeepsEveryPointInMemoryAndWritesThemOnceThereIsRoom) {
  const auto dir = fresh_dir("full");
  Store s((dir / "s.db").string());
  ContourMeta m;
  m.name = "on a full disk";
  m.joint_count = 3;
  const auto id = s.create_contour(m);
  s.append_points(id, points(50));  // some points before the disk fills

  // The database may not grow by one page from here on: every insert fails with SQLITE_FULL.
  s.set_max_page_count(1);
  try {
    s.append_points(id, points(2000, 50));
    FAIL() << "a batch beyond max_page_count was accepted";
  } catch (const StoreError& e) {
    EXPECT_TRUE(e.full()) << e.what();
    EXPECT_TRUE(e.transient());
  }
  EXPECT_EQ(s.points(id, 0, 100000).size(), 50U) << "the failed batch was half written";

  contourd::rt::SpscRing<StoreRecord> ring{8192};
  std::atomic<int> faults{0};
  std::atomic<std::int64_t> faulted{0};
  StoreWriter w(s, ring, 256, 0.010);
  w.set_fault_handler([&](std::int64_t cid, const std::string&) {
    faulted = cid;
    ++faults;
  });
  constexpr std::uint32_t kPoints = 3000;
  for (std::uint32_t i = 0; i < kPoints; ++i) {
    StoreRecord r;
    r.contour_id = id;
    r.point = point(50 + i);
    while (!ring.try_push(r)) std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  ASSERT_TRUE(eventually([&] { return faults.load() > 0 && w.held() == kPoints; }))
      << "held " << w.held() << ", faults " << faults.load();
  EXPECT_EQ(faulted.load(), id);
  EXPECT_NE(w.last_error().find("full"), std::string::npos) << w.last_error();
  StoreRecord end;
  end.kind = StoreRecord::Kind::kEnd;
  end.contour_id = id;
  end.fault = static_cast<int>(StoredFault::kStore);
  end.duration_s = 3.05;
  ASSERT_TRUE(ring.try_push(end));
  ASSERT_TRUE(eventually([&] { return w.held() == kPoints + 1; }));
  EXPECT_EQ(w.ended(), 0U);
  EXPECT_EQ(faults.load(), 1) << "the fault handler is called once per contour";

  s.set_max_page_count(1U << 30);  // space returns
  ASSERT_TRUE(eventually([&] { return w.held() == 0 && w.ended() == 1; }))
      << "held " << w.held() << ": " << w.last_error();
  EXPECT_EQ(w.last_error(), "");
  const auto stored = s.points(id, 0, 100000);
  ASSERT_EQ(stored.size(), 50U + kPoints);
  for (std::uint32_t i = 0; i < stored.size(); ++i) ASSERT_EQ(stored[i].seq, i);
  const auto meta = s.get(id);
  ASSERT_TRUE(meta);
  EXPECT_FALSE(meta->in_progress);
  EXPECT_EQ(meta->point_count, 50U + kPoints);
  EXPECT_EQ(meta->fault, static_cast<int>(StoredFault::kStore));
}

TEST(StoreDurability, DamagedFileIsNamedWithWhatToDoAtOpen) {
  const auto dir = fresh_dir("damaged");
  const auto good = dir / "good.db";
  make_db(good, 12);
  const auto bad = dir / "bad.db";
  fs::copy_file(good, bad);
  damage(bad);

  EXPECT_TRUE(Store::check(good.string()).ok) << Store::check(good.string()).detail;
  const StoreCheck c = Store::check(bad.string());
  EXPECT_FALSE(c.ok);
  EXPECT_NE(c.detail, "ok");
  try {
    Store s(bad.string());
    FAIL() << "a damaged database opened";
  } catch (const StoreError& e) {
    const std::string what = e.what();
    EXPECT_TRUE(e.damaged());
    EXPECT_NE(what.find(bad.string()), std::string::npos) << what;
    EXPECT_NE(what.find("quick_check"), std::string::npos) << what;
    EXPECT_NE(what.find("--db-recover"), std::string::npos) << what;
  }

  // Not a database at all.
  const auto junk = dir / "junk.db";
  std::ofstream(junk) << std::string(8192, 'x');
  try {
    Store s(junk.string());
    FAIL() << "a file of garbage opened as a store";
  } catch (const StoreError& e) {
    EXPECT_TRUE(e.damaged()) << e.what();
    EXPECT_NE(std::string(e.what()).find("not a database"), std::string::npos) << e.what();
  }
}

TEST(StoreDurability, RecoverCopiesWhatCanBeReadAndKeepsTheDamagedFile) {
  const auto dir = fresh_dir("recover");
  const auto db = dir / "s.db";
  make_db(db, 12);
  damage(db);
  const StoreRecovery r = Store::recover(db.string());
  EXPECT_TRUE(fs::exists(r.old_path)) << r.old_path;
  EXPECT_FALSE(Store::check(r.old_path).ok) << "the kept file is the damaged one";
  EXPECT_TRUE(Store::check(db.string()).ok) << Store::check(db.string()).detail;
  EXPECT_GT(r.unreadable_rows, 0U) << r.detail;
  EXPECT_LT(r.points, 12U * 400U) << "damaged pages cannot all have been read: " << r.detail;
  Store s(db.string());
  EXPECT_EQ(s.count(), r.contours);
  EXPECT_GE(r.contours, 1U) << r.detail;
  std::uint64_t total = 0;
  for (const auto& m : s.list(0, 100)) {
    const auto pts = s.points(m.id, 0, 100000);
    EXPECT_EQ(m.point_count, pts.size()) << "contour " << m.id << " was not recounted";
    total += pts.size();
  }
  EXPECT_EQ(total, r.points);
}

#ifdef CONTOURD_BIN
TEST(StoreDurability, DbCheckAndDbRecoverFromTheCommandLine) {
  const auto dir = fresh_dir("cli");
  const auto db = dir / "s.db";
  make_db(db, 12);
  const auto run = [&](const std::string& flag, std::string& out) {
    const std::string cmd =
        std::string(CONTOURD_BIN) + " " + flag + " --db " + db.string() + " --log-level off 2>&1";
    FILE* p = ::popen(cmd.c_str(), "r");
    out.clear();
    char buf[512];
    while (p != nullptr && std::fgets(buf, sizeof buf, p) != nullptr) out += buf;
    const int status = p != nullptr ? ::pclose(p) : -1;
    return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  };
  std::string out;
  EXPECT_EQ(run("--db-check", out), 0) << out;
  EXPECT_NE(out.find("ok"), std::string::npos) << out;
  damage(db);
  EXPECT_EQ(run("--db-check", out), 1) << out;
  EXPECT_NE(out.find("--db-recover"), std::string::npos) << out;
  EXPECT_EQ(run("--db-recover", out), 0) << out;
  EXPECT_NE(out.find("recovered"), std::string::npos) << out;
  EXPECT_EQ(run("--db-check", out), 0) << out;
}
#endif

TEST(StoreDurability, RetentionDeletesTheOldestEndedContoursButNeverOneInProgressOrAReference) {
  const auto dir = fresh_dir("retention");
  Store s((dir / "s.db").string());
  const auto in_progress = contour(s, "recording", 20, false);
  const auto reference = contour(s, "reference", 20, true);
  const auto old = contour(s, "old", 20, true);
  LocationRecord l;
  l.reference_id = reference;
  s.add_location(l);
  std::vector<std::int64_t> newest;
  for (int i = 0; i < 3; ++i) newest.push_back(contour(s, "new" + std::to_string(i), 20, true));

  EXPECT_EQ(s.apply_retention(0), 0) << "0 keeps all";
  EXPECT_EQ(s.apply_retention(3), 1);
  EXPECT_FALSE(s.get(old));
  EXPECT_TRUE(s.points(old, 0, 100).empty()) << "its points stayed";
  EXPECT_TRUE(s.get(in_progress));
  EXPECT_TRUE(s.get(reference));
  for (const auto id : newest) EXPECT_TRUE(s.get(id));
  EXPECT_EQ(s.apply_retention(1), 2) << "the two older of the newest three";
  EXPECT_TRUE(s.get(in_progress));
  EXPECT_TRUE(s.get(reference));
  EXPECT_TRUE(s.get(newest.back()));

  // The writer applies it after each contour it ends.
  contourd::rt::SpscRing<StoreRecord> ring{64};
  ContourMeta m;
  m.name = "latest";
  m.joint_count = 3;
  const auto latest = s.create_contour(m);
  StoreWriter w(s, ring, 256, 0.010, 1);
  StoreRecord end;
  end.kind = StoreRecord::Kind::kEnd;
  end.contour_id = latest;
  end.closed = end.complete = true;
  ASSERT_TRUE(ring.try_push(end));
  ASSERT_TRUE(eventually([&] { return w.ended() == 1; }));
  w.stop();
  EXPECT_FALSE(s.get(newest.back())) << "keep_contours = 1 kept an older ended contour";
  EXPECT_TRUE(s.get(latest));
  EXPECT_TRUE(s.get(reference));
  EXPECT_TRUE(s.get(in_progress));
}

TEST(StoreDurability, NamesWithControlCharactersAreRefusedWithTheirPosition) {
  EXPECT_EQ(control_character_position("part-7 left"), -1);
  EXPECT_EQ(control_character_position("ab\tc"), 2);
  EXPECT_EQ(control_character_position("\x1b[2J"), 0);
  EXPECT_EQ(control_character_position("t\xc3\xa9st\x7f"), 4) << "é is one character";
  EXPECT_EQ(control_character_position("x\xc2\x85y"), 1) << "U+0085 (NEL) is a C1 control";
  EXPECT_EQ(control_character_position("\xc2\xa0nbsp"), -1) << "U+00A0 is printable";
  const auto dir = fresh_dir("names");
  Store s((dir / "s.db").string());
  ContourMeta m;
  m.name = "line\nbreak";
  m.joint_count = 3;
  EXPECT_THROW(s.create_contour(m), std::invalid_argument);
  EXPECT_EQ(s.count(), 0U);
}
