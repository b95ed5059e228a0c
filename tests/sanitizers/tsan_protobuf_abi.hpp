// Force-included into every C++ file of the tsan preset (CMakePresets.json, -include).
//
// protobuf 3.21's map_field.h gives MapFieldBase two extra members (seq1_, seq2_: a
// const/mutable race check) when __SANITIZE_THREAD__ is defined. Debian's libprotobuf, and our
// api.pb.cc, which is built without sanitizers, are compiled without them; an instrumented file
// that includes api.pb.h would see every message with a map field (StartTrace.params, ...) at
// other offsets than the library and the generated code that built it, and its inline map code
// then reads the wrong words (a SEGV in Map<std::string, double>). Including map_field.h here
// first, with the macro hidden, fixes MapFieldBase at the library's layout for the whole file;
// its include guard makes every later inclusion a no-op. libstdc++'s configuration is read
// before, with the macro visible, so that it still knows it runs under TSan (_GLIBCXX_TSAN).
// Files built without the sanitizer (api.pb.cc) already agree with the library.
#pragma once
#if defined(__SANITIZE_THREAD__)
#include <cstddef>

#pragma push_macro("__SANITIZE_THREAD__")
#undef __SANITIZE_THREAD__
#include <google/protobuf/map_field.h>
#pragma pop_macro("__SANITIZE_THREAD__")

#if !defined(__SANITIZE_THREAD__) || !defined(_GLIBCXX_TSAN)
#error "tsan_protobuf_abi.hpp: __SANITIZE_THREAD__ must be restored and _GLIBCXX_TSAN kept"
#endif
#endif
