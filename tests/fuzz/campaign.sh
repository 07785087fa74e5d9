#!/usr/bin/env bash
# A long fuzz campaign: each harness (default: all) for MINUTES, two at a time at the lowest
# CPU priority, each restarted after a finding (the artifact is kept) until its time is used.
#
#   tests/fuzz/campaign.sh MINUTES [HARNESS ...]
#
# Builds first (as run_fuzzers.sh does). Per harness and run: build/fuzz/logs/<h>.<run>.log;
# summary lines (executions, coverage, corpus, findings) appended to build/fuzz/campaign.txt.
# Timeouts are scaled by 10 (FUZZ_TIMEOUT_MULT) as a niced run on a busy machine gets little CPU;
# re-run each timeout artifact alone to tell a hang from starvation.
set -uo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
out="$root/build/fuzz"
minutes="${1:?usage: campaign.sh MINUTES [HARNESS ...]}"
shift
harnesses=("$@")
[ ${#harnesses[@]} -gt 0 ] || harnesses=(c_api ngl ply text npy las)
export FUZZ_TIMEOUT_MULT="${FUZZ_TIMEOUT_MULT:-10}"
if [ "${FUZZ_NO_BUILD:-0}" != 1 ]; then
  "$here/build_c_api_fuzzer.sh" || exit 1
  "${PYTHON:-python3}" "$here/make_seeds.py" "$out/seeds" || exit 1
fi
mkdir -p "$out/logs"

one() {  # harness: runs until MINUTES are used, restarting after findings
  local h="$1" end=$(( $(date +%s) + minutes * 60 )) run=0 execs=0 finds=0 left
  while left=$(( end - $(date +%s) )); [ "$left" -gt 5 ] && [ "$run" -lt 200 ]; do
    run=$((run + 1))
    FUZZ_NO_BUILD=1 nice -n 19 "$here/run_fuzzers.sh" "$left" "$h" >/dev/null 2>&1 || finds=$((finds + 1))
    cp "$out/logs/$h.log" "$out/logs/$h.$run.log"
    local e
    e=$(grep -oE "stat::number_of_executed_units: [0-9]+" "$out/logs/$h.log" | grep -oE "[0-9]+$")
    execs=$((execs + ${e:-0}))
  done
  local last
  last=$(grep -E "^#[0-9]+" "$out/logs/$h.$run.log" | tail -1 | grep -oE "cov: [0-9]+ ft: [0-9]+ corp: [0-9]+/[0-9a-zA-Z]+")
  echo "$h: runs $run, executions $execs, runs ending in a finding $finds, last status: $last" \
    >>"$out/campaign.txt"
}

lane() { for h in "$@"; do one "$h"; done; }
a=() b=()
for i in "${!harnesses[@]}"; do
  if [ $((i % 2)) = 0 ]; then a+=("${harnesses[$i]}"); else b+=("${harnesses[$i]}"); fi
done
lane "${a[@]}" &
[ ${#b[@]} -gt 0 ] && lane "${b[@]}" &
wait
cat "$out/campaign.txt"
