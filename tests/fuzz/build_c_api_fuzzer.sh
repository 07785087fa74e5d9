#!/usr/bin/env bash
# Builds the C API fuzzers: the core library from cpp/ with clang, coverage-instrumented and with
# ASan + UBSan, into build/fuzz/core, and the harness linked against it twice:
# build/fuzz/c_api_fuzzer (kNN, PCA) and build/fuzz/ngl_fuzzer (NGL).
# Needs clang and libFuzzer (Debian: apt-get install clang libclang-rt-dev), libnanoflann-dev and
# the onnxruntime headers (.ci/get-onnxruntime-headers).
# NGLO_RT_SRC=DIR builds the core from another checkout (e.g. a `git archive` of a commit);
# FUZZ_OUT=DIR builds into DIR instead of build/fuzz.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
src="${NGLO_RT_SRC:-$root}"
out="${FUZZ_OUT:-$root/build/fuzz}"
CXX="${CXX_FUZZ:-clang++}"
log="$out/build.log"
mkdir -p "$out"
# UB stops the run (no recover) so that libFuzzer records it. The ignore list leaves the MLP's
# arithmetic uninstrumented (see the file): NGL would be too slow to fuzz otherwise.
ignore="$here/sanitizer_ignorelist.txt"
san="-fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer -g -O2"
lib_flags="$san -fsanitize=fuzzer-no-link -fsanitize-ignorelist=$ignore"
lib_flags+=" -fsanitize-coverage-ignorelist=$ignore -Wno-psabi"
step() { "$@" >>"$log" 2>&1 || { tail -40 "$log" >&2; echo "build failed: $log" >&2; exit 1; }; }
: >"$log"
step "$root/.ci/get-onnxruntime-headers"
step cmake -S "$src" -B "$out/core" -DCMAKE_CXX_COMPILER="$CXX" -DCMAKE_BUILD_TYPE=None \
  -DNGLO_RT_ORT_INCLUDE_DIR="$root/build/deps/onnxruntime/usr/include/onnxruntime" \
  -DCMAKE_CXX_FLAGS="$lib_flags"
step cmake --build "$out/core" --target nglo_rt -j "${FUZZ_JOBS:-2}"
lib="$out/core/cpp"
for target in c_api_fuzzer ngl_fuzzer; do
  defs=""
  [ "$target" = ngl_fuzzer ] && defs="-DNGLO_FUZZ_NGL"
  step "$CXX" -std=c++17 $san -fsanitize=fuzzer $defs "$here/c_api_fuzzer.cpp" \
    -I "$src/cpp/include" -I "$lib/generated" -L "$lib" -lnglo_rt -Wl,-rpath,"$lib" \
    -o "$out/$target"
done
