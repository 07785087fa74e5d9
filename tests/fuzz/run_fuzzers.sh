#!/usr/bin/env bash
# Runs every fuzz harness for SECONDS each, one after another; exits 1 if any found something.
#
#   tests/fuzz/run_fuzzers.sh SECONDS [HARNESS ...]
#
# Harnesses: ply text npy las (atheris, the fileio readers), c_api (libFuzzer: kNN and PCA
# through the C API) and ngl (libFuzzer: nglo_ngl_normals). Builds the C fuzzers and writes the
# seed corpora first (FUZZ_NO_BUILD=1 skips that). Corpora grow in build/fuzz/corpus/<harness>,
# findings go to build/fuzz/artifacts/, one log per harness to build/fuzz/logs/.
# Needs: clang, libclang-rt-dev, libnanoflann-dev (apt), atheris (pip), the nglo_rt package
# installed, laspy[lazrs].
set -uo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
out="$root/build/fuzz"
seconds="${1:?usage: run_fuzzers.sh SECONDS [HARNESS ...]}"
shift
harnesses=("$@")
[ ${#harnesses[@]} -gt 0 ] || harnesses=(ply text npy las c_api ngl)
PYTHON="${PYTHON:-python3}"

if [ "${FUZZ_NO_BUILD:-0}" != 1 ]; then
  "$here/build_c_api_fuzzer.sh" || exit 1
  "$PYTHON" "$here/make_seeds.py" "$out/seeds" || exit 1
fi
mkdir -p "$out/artifacts" "$out/logs"

# -timeout: one input taking longer is a hang; -rss_limit_mb: a small input must not need
# more (libFuzzer also reports a single malloc above it). NGL runs 1200 Adam steps per input.
# The timeouts are wall-clock: FUZZ_TIMEOUT_MULT=N scales them on a machine busy with other work.
mult="${FUZZ_TIMEOUT_MULT:-1}"
common=(-max_total_time="$seconds" -print_final_stats=1 -rss_limit_mb=1536)
# FUZZ_RUNS_PER_SECOND=R (CI): a fixed seed and R x SECONDS inputs per harness (scaled down for
# the slow ones) instead of a time limit, so that a run is the same on every machine and a pass
# here is a pass there; SECONDS x 5 stays as a bound on the time.
if [ -n "${FUZZ_RUNS_PER_SECOND:-}" ]; then
  common=(-seed=1 -max_total_time=$((5 * seconds)) -print_final_stats=1 -rss_limit_mb=1536)
fi
runs_for() {  # inputs for harness $1 under FUZZ_RUNS_PER_SECOND (relative speed of each harness)
  [ -n "${FUZZ_RUNS_PER_SECOND:-}" ] || return 0
  local per=$FUZZ_RUNS_PER_SECOND
  case "$1" in
    ngl) echo "-runs=$(( (per * seconds + 999) / 1000 ))" ;;  # seconds per input
    las) echo "-runs=$(( per * seconds / 20 ))" ;;
    *) echo "-runs=$(( per * seconds ))" ;;
  esac
}
failed=()
for h in "${harnesses[@]}"; do
  case "$h" in
    ply|text|npy|las) cmd=("$PYTHON" "$here/fuzz_readers.py" "$h" -timeout=$((10 * mult)) -max_len=8192)
                      seeds="$out/seeds/$h" ;;
    c_api) cmd=("$out/c_api_fuzzer" -timeout=$((10 * mult))); seeds="$out/seeds/c_api" ;;
    ngl) cmd=("$out/ngl_fuzzer" -timeout=$((120 * mult))); seeds="$out/seeds/c_api" ;;
    *) echo "unknown harness '$h'" >&2; exit 2 ;;
  esac
  corpus="$out/corpus/$h"
  mkdir -p "$corpus"
  log="$out/logs/$h.log"
  echo "== $h: ${seconds} s (log: $log)"
  "${cmd[@]}" "${common[@]}" $(runs_for "$h") -artifact_prefix="$out/artifacts/$h-" "$corpus" \
    "$seeds" >"$log" 2>&1
  rc=$?
  grep -E "^(stat::number_of_executed_units|#[0-9]+.*(DONE|pulse|NEW))" "$log" | tail -1
  if [ "$rc" != 0 ]; then
    echo "!! $h: finding (exit $rc); artifact and report in $log:" >&2
    grep -E "finding:|ERROR:|SUMMARY:|Uncaught|Error:|Test unit written" "$log" | head -8 >&2
    failed+=("$h")
  fi
done
if [ ${#failed[@]} -gt 0 ]; then
  echo "fuzzers with findings: ${failed[*]}" >&2
  exit 1
fi
echo "no findings"
