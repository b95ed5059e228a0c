# Every third-party dependency, found once. All come from Debian 12 packages
# (scripts/debian-packages.txt); README.md says what each one is for.

find_package(PkgConfig REQUIRED)
find_package(Threads REQUIRED)
find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(Boost 1.74 REQUIRED)                 # Asio is header-only: Boost::headers
find_package(Protobuf REQUIRED)                   # CMake's FindProtobuf (Debian ships no config)
find_package(SQLite3 REQUIRED)
find_package(OpenSSL REQUIRED)                    # TLS on TCP (Asio SSL): OpenSSL::SSL
find_package(spdlog REQUIRED)
find_package(fmt REQUIRED)
find_package(tomlplusplus REQUIRED)
find_package(nlohmann_json 3.11 REQUIRED)            # nlohmann_json::nlohmann_json
pkg_check_modules(ODE REQUIRED IMPORTED_TARGET ode)
pkg_check_modules(SYSTEMD REQUIRED IMPORTED_TARGET libsystemd)
pkg_check_modules(URDFDOM REQUIRED IMPORTED_TARGET urdfdom)
pkg_check_modules(TINYXML REQUIRED IMPORTED_TARGET tinyxml)   # urdfdom's XML parser; reads <contourd> extras
pkg_check_modules(DXFLIB REQUIRED IMPORTED_TARGET dxflib)
if(CONTOURD_BUILD_TESTS)
  find_package(GTest REQUIRED)
  find_package(benchmark REQUIRED)
endif()
