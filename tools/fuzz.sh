#!/usr/bin/env bash
# Run the fuzz targets in fuzz/ for a bounded time each (docs/fuzzing.md).
#
#   tools/fuzz.sh [SECONDS] [TARGET...]
#
# SECONDS per target (default 60); no TARGET runs them all. Prints, per target, the executions
# per second, the total executions, the corpus (libFuzzer's in-memory count, and the files and
# bytes under fuzz/corpus/<target>) and the exit status; exits 1 if any target crashed, hung or
# ran out of memory (the input is then under fuzz/artifacts/<target>/).
#
# Environment:
#   FUZZ_TARGET_DIR  cargo target dir of the nightly build (default fuzz/target; always passed
#                    explicitly so a .cargo/config.toml target-dir never gets nightly artifacts)
#   FUZZ_PARALLEL    how many targets run at once (default 1)
#   FUZZ_NICE        nice level of the fuzzers and the build (default 10)
#   FUZZ_SANITIZER   cargo fuzz --sanitizer (default none: the readers are safe Rust)
#   FUZZ_NO_BUILD=1  skip `cargo fuzz build` (reuse the binaries already built)
#   FUZZ_ARGS        extra libFuzzer flags for every target
set -euo pipefail

root=$(cd "$(dirname "$0")/.." && pwd)
fuzz="$root/fuzz"
all_targets=(safetensors trc csv json c3d mot mjcf opensim image marker_map head video)

seconds=60
if [[ $# -gt 0 && $1 =~ ^[0-9]+$ ]]; then
    seconds=$1
    shift
fi
targets=("$@")
[[ ${#targets[@]} -gt 0 ]] || targets=("${all_targets[@]}")
for t in "${targets[@]}"; do
    [[ " ${all_targets[*]} " == *" $t "* ]] || { echo "fuzz.sh: unknown target '$t' (targets: ${all_targets[*]})" >&2; exit 2; }
done

target_dir=${FUZZ_TARGET_DIR:-$fuzz/target}
parallel=${FUZZ_PARALLEL:-1}
nice_level=${FUZZ_NICE:-10}
sanitizer=${FUZZ_SANITIZER:-none}
triple=$(rustc +nightly -vV | sed -n 's/^host: //p')
bin_dir="$target_dir/$triple/release"

if [[ ${FUZZ_NO_BUILD:-0} != 1 ]]; then
    # `cargo fuzz build` takes one target or none (= all).
    one=()
    [[ ${#targets[@]} -eq 1 ]] && one=("${targets[0]}")
    # --debug-assertions: arithmetic overflow panics instead of wrapping, as in the debug tests.
    if ! (cd "$fuzz" && CARGO_TARGET_DIR="$target_dir" nice -n "$nice_level" \
        cargo +nightly fuzz build --sanitizer "$sanitizer" --debug-assertions "${one[@]}" >"$fuzz/build.log" 2>&1); then
        tail -n 30 "$fuzz/build.log" >&2
        echo "fuzz.sh: build failed (log: fuzz/build.log)" >&2
        exit 2
    fi
fi

# Inputs the readers would meet: text files up to 64 KiB, binary ones up to 1 MiB.
max_len() { case $1 in safetensors | image | head | video | c3d) echo 1048576 ;; *) echo 65536 ;; esac; }
dict() {
    case $1 in
        trc | csv | json) echo "$fuzz/dict/markers.dict" ;;
        mjcf | opensim | mot | marker_map) echo "$fuzz/dict/$1.dict" ;;
    esac
}

run_one() {
    local t=$1 corpus="$fuzz/corpus/$1" art="$fuzz/artifacts/$1"
    mkdir -p "$corpus" "$art"
    touch "$art/started"
    cp -n "$fuzz/seeds/$t"/* "$corpus"/ 2>/dev/null || true
    local d args=()
    d=$(dict "$t")
    [[ -n $d ]] && args+=("-dict=$d")
    local rc=0
    # shellcheck disable=SC2086
    nice -n "$nice_level" "$bin_dir/$t" "$corpus" "${args[@]}" \
        -max_total_time="$seconds" -max_len="$(max_len "$t")" -timeout=10 -rss_limit_mb=2048 \
        -artifact_prefix="$art/" -print_final_stats=1 ${FUZZ_ARGS:-} >"$art/fuzz.log" 2>&1 || rc=$?
    echo "$rc" >"$art/rc"
}

report() {
    local t=$1 art="$fuzz/artifacts/$1" log rc execs eps corp files bytes
    log="$art/fuzz.log"
    rc=$(cat "$art/rc")
    execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -n 1)
    eps=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -n 1)
    corp=$(grep -oE 'corp: [0-9]+/[0-9]+[a-zA-Z]*' "$log" | tail -n 1 | cut -d' ' -f2)
    if [[ -z $execs ]]; then
        # -fork=N (FUZZ_ARGS) prints no final stats; its status lines read `#N: cov: … corp: C exec/s E …`.
        local last
        last=$(grep -E '^#[0-9]+: cov:' "$log" | tail -n 1)
        execs=$(sed -nE 's/^#([0-9]+):.*/\1/p' <<<"$last")
        [[ -n $execs ]] && eps=$((execs / seconds)) # the status lines give the last interval's rate
        corp=$(sed -nE 's/.*corp: ([0-9]+).*/\1/p' <<<"$last")
    fi
    files=$(find "$fuzz/corpus/$t" -type f | wc -l)
    bytes=$(find "$fuzz/corpus/$t" -type f -printf '%s\n' | awk '{s += $1} END {print s + 0}')
    local status=ok crashes
    crashes=$(find "$art" -maxdepth 1 -type f \( -name 'crash-*' -o -name 'oom-*' -o -name 'timeout-*' \) \
        -newer "$art/started" | wc -l)
    if [[ $rc != 0 ]]; then
        status="FAILED (exit $rc): $(grep -m1 -E 'panicked at|memory allocation|deadly signal|out-of-memory|timeout after' "$log" | cut -c1-160)"
        status+="; input: $(ls -t "$art" | grep -E '^(crash|oom|timeout|slow-unit|leak)-' | head -n 1); log: $log"
    elif [[ $crashes != 0 ]]; then
        # With -fork and -ignore_crashes libFuzzer goes on and exits 0; the inputs are still failures.
        status="FAILED: $crashes crash/oom/timeout input(s) in $art"
        rc=1
    fi
    printf '%-12s %8s exec/s %12s execs  corpus %-12s (%s files, %s bytes on disk)  %s\n' \
        "$t" "${eps:-?}" "${execs:-?}" "${corp:-?}" "$files" "$bytes" "$status"
    [[ $rc == 0 ]]
}

echo "fuzz.sh: ${#targets[@]} target(s), ${seconds} s each, $parallel at a time, sanitizer $sanitizer"
for ((i = 0; i < ${#targets[@]}; i += parallel)); do
    pids=()
    for t in "${targets[@]:i:parallel}"; do
        run_one "$t" &
        pids+=($!)
    done
    wait "${pids[@]}"
done

failed=0
for t in "${targets[@]}"; do
    report "$t" || failed=1
done
exit "$failed"
