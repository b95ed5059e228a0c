#pragma once
/// @file
/// Test helpers for child processes: a temporary directory, spawning a program with its output
/// in files (the child dies with the test), waiting for its exit, running it to completion.

#include <fcntl.h>
#include <signal.h>
#include <stdlib.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

extern char** environ;

namespace contourd::test {

inline std::string read_file(const std::filesystem::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::ostringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

/// A fresh temporary directory, removed at destruction.
class TempDir {
 public:
  TempDir() {
    std::string t = (std::filesystem::temp_directory_path() / "contourd-test-XXXXXX").string();
    if (::mkdtemp(t.data()) == nullptr) throw std::runtime_error("mkdtemp failed");
    path_ = t;
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  [[nodiscard]] const std::filesystem::path& path() const { return path_; }

 private:
  std::filesystem::path path_;
};

/// The exit code in a waitpid() status: the exit status, 128 + signal, or -1.
inline int exit_code_of(int wait_status) {
  if (WIFEXITED(wait_status)) return WEXITSTATUS(wait_status);
  if (WIFSIGNALED(wait_status)) return 128 + WTERMSIG(wait_status);
  return -1;
}

/// In a child between fork() and exec: asks the kernel to SIGKILL it when the parent goes, so a
/// test process that a sanitizer or a crash ends takes its daemons and emulators with it. The
/// "parent" is the forking thread, so spawn from a thread that outlives the child (the test's
/// own). If the parent died before prctl(), the child was already reparented: it exits.
/// Async-signal-safe.
inline void die_with_parent(pid_t parent) {
  if (::prctl(PR_SET_PDEATHSIG, SIGKILL) != 0 || ::getppid() != parent) ::_exit(127);
}

/// Spawns `argv` (argv[0] a path) with stdin from /dev/null, stdout and stderr appended to
/// `out_file` and `err_file` (may be the same file), and the environment plus `env` ("K=V",
/// replacing a variable of the same name). The child dies with the calling thread
/// (die_with_parent). Throws if the program cannot be started, with the reason.
inline pid_t spawn(const std::vector<std::string>& argv, const std::filesystem::path& out_file,
                   const std::filesystem::path& err_file,
                   const std::vector<std::string>& env = {}) {
  std::vector<std::string> envs;
  for (char** e = environ; *e != nullptr; ++e) {
    const std::string kv(*e);
    bool overridden = false;
    for (const auto& o : env) overridden |= kv.substr(0, kv.find('=')) == o.substr(0, o.find('='));
    if (!overridden) envs.push_back(kv);
  }
  for (const auto& o : env) envs.push_back(o);
  std::vector<char*> cargv, cenv;
  for (const auto& a : argv) cargv.push_back(const_cast<char*>(a.c_str()));
  cargv.push_back(nullptr);
  for (const auto& e : envs) cenv.push_back(const_cast<char*>(e.c_str()));
  cenv.push_back(nullptr);
  // The child reports a failed open or exec as its errno through this pipe; exec closes it.
  int report[2];
  if (::pipe2(report, O_CLOEXEC) != 0) throw std::runtime_error("pipe2 failed");
  const pid_t parent = ::getpid();
  const pid_t pid = ::fork();
  if (pid < 0) {
    const int e = errno;
    ::close(report[0]);
    ::close(report[1]);
    throw std::runtime_error("cannot start " + argv[0] + ": fork: " + std::strerror(e));
  }
  if (pid == 0) {
    // Only async-signal-safe calls here: the test process may have other threads.
    die_with_parent(parent);
    constexpr int kAppend = O_WRONLY | O_CREAT | O_APPEND;
    const struct {
      const char* path;
      int flags;
      int fd;
    } opens[] = {{"/dev/null", O_RDONLY, STDIN_FILENO},
                 {out_file.c_str(), kAppend, STDOUT_FILENO},
                 {err_file.c_str(), kAppend, STDERR_FILENO}};
    for (const auto& o : opens) {
      const int fd = ::open(o.path, o.flags, 0644);
      if (fd < 0 || ::dup2(fd, o.fd) < 0) {
        const int e = errno;
        (void)!::write(report[1], &e, sizeof e);
        ::_exit(127);
      }
      ::close(fd);
    }
    ::execve(cargv[0], cargv.data(), cenv.data());
    const int e = errno;
    (void)!::write(report[1], &e, sizeof e);
    ::_exit(127);
  }
  ::close(report[1]);
  int child_errno = 0;
  ssize_t n = 0;
  do {
    n = ::read(report[0], &child_errno, sizeof child_errno);
  } while (n < 0 && errno == EINTR);
  ::close(report[0]);
  if (n > 0) {
    ::waitpid(pid, nullptr, 0);
    throw std::runtime_error("cannot start " + argv[0] + ": " + std::strerror(child_errno));
  }
  return pid;
}

/// Waits for `pid` up to `timeout`; kills it (SIGKILL) after that. Returns the exit code.
inline int wait_exit(pid_t pid, std::chrono::milliseconds timeout) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  int status = 0;
  for (;;) {
    const pid_t r = ::waitpid(pid, &status, WNOHANG);
    if (r == pid) break;
    if (std::chrono::steady_clock::now() >= deadline) {
      ::kill(pid, SIGKILL);
      ::waitpid(pid, &status, 0);
      return 128 + SIGKILL;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  return exit_code_of(status);
}

struct RunResult {
  int exit_code = -1;  // the exit status, or 128 + signal
  std::string out;
  std::string err;
};

/// Runs a program to completion (killed after `timeout`), its output in files in `dir`.
inline RunResult run(const std::vector<std::string>& argv, const std::filesystem::path& dir,
                     const std::vector<std::string>& env = {},
                     std::chrono::milliseconds timeout = std::chrono::seconds(120)) {
  static int counter = 0;
  const std::string tag = std::to_string(::getpid()) + "-" + std::to_string(++counter);
  const auto out = dir / ("run-" + tag + ".out");
  const auto err = dir / ("run-" + tag + ".err");
  RunResult r;
  r.exit_code = wait_exit(spawn(argv, out, err, env), timeout);
  r.out = read_file(out);
  r.err = read_file(err);
  return r;
}

}  // namespace contourd::test
