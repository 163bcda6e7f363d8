#!/usr/bin/env bash
# GPU figures for BENCHMARKS.md on a machine lent with a real GPU (see the device tool's README).
#
#   scripts/gpu-bench.sh prepare   # here: build the binaries, fetch the Vulkan loader packages
#   scripts/gpu-bench.sh run       # there (carry .gl and .devbin): parity test, bench, table
#
# `run` writes bench.json, parity.log and table.txt under $OUT (or ./gpu-bench-out).
set -euo pipefail
cd "$(dirname "$0")/.."

case "${1:-}" in
prepare)
    grep -qx '/.gl/' .git/info/exclude 2>/dev/null || echo /.gl/ >> .git/info/exclude
    grep -qx '/.devbin/' .git/info/exclude 2>/dev/null || echo /.devbin/ >> .git/info/exclude
    cargo build --release --locked
    # The gpu tests live beside their code, in the library's unit-test binary.
    cargo test --release --locked --no-run --lib 2>&1 | tee /tmp/psicert-testbuild.log
    mkdir -p .devbin
    cp target/release/psicert .devbin/
    test_bin=$(grep -o 'target/release/deps/psicert-[0-9a-f]*' /tmp/psicert-testbuild.log | tail -n 1)
    cp "$test_bin" .devbin/unit_tests
    mkdir -p .gl /tmp/amd64/partial
    o='-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 -oDir::State::Lists=/tmp/amd64'
    # shellcheck disable=SC2086
    apt-get $o update -qq
    # shellcheck disable=SC2086
    (cd .gl && apt-get $o download libvulkan1 libegl1 libglvnd0 libopengl0 libgl1 libglx0 libgles2)
    du -sh .devbin .gl
    echo "now: run 'scripts/gpu-bench.sh run' on the device with carry [.gl, .devbin]"
    ;;
run)
    out="${OUT:-gpu-bench-out}"
    mkdir -p "$out"
    for f in .gl/*.deb; do dpkg -x "$f" /; done
    ldconfig
    if [ -f /usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json ]; then
        export VK_DRIVER_FILES=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
    fi
    export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}" PSICERT_REQUIRE_GPU=1
    nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
    .devbin/psicert adapters --check | tee "$out/adapters.txt"
    # Parity: the GPU against the f64 cpu backend (src/backend/gpu/tests.rs), on this adapter.
    (cd "$(pwd)" && .devbin/unit_tests backend::gpu --test-threads 1 --nocapture) 2>&1 | tee "$out/parity.log" | tail -n 15
    # Throughput: every backend on the same rollouts; the GPU at several sizes and batches.
    for p in 131072 1048576 8388608; do
        .devbin/psicert bench --rollouts "$p" --reps 3 --gpu-batch 1048576 --json > "$out/bench-$p.json"
    done
    .devbin/psicert bench --rollouts 8388608 --reps 3 --gpu-batch 1048576 | tee "$out/table.txt"
    # The gpu alone at a size where a fast card runs long enough to time (2^26 rollouts,
    # batches of 2^22: 192 MiB a buffer).
    .devbin/psicert bench --backend gpu --rollouts 67108864 --reps 3 --gpu-batch 4194304 | tee -a "$out/table.txt"
    # The general kernel (N > 3) beside the cpu backend, K = 50: the share of the rollouts
    # re-run on the cpu in f64 is the note under each table (cpu_fallback_share in the JSON).
    # ($OUT returns at most 8 files: JSON for N = 8 and 16, the table for every N.)
    .devbin/psicert bench --preset swarm --agents 4 --rollouts 65536 --reps 3 | tee -a "$out/table.txt"
    for n in 8 16; do
        .devbin/psicert bench --preset swarm --agents "$n" --rollouts 65536 --reps 3 --json > "$out/bench-swarm-$n.json"
        .devbin/psicert bench --preset swarm --agents "$n" --rollouts 65536 --reps 3 | tee -a "$out/table.txt"
    done
    # Parity beyond the tests' N = 4 and 5: a run at N = 8, 16 and 32 whose replay check holds
    # 256 of its rollouts to the f64 reference backend (disagreements, largest difference).
    for n in 8 16 32; do
        .devbin/psicert run --preset swarm --set agents="$n" --set groups=8 --set per_group=64 \
            --set calibration_rollouts=512 --set reference_rollouts=1024 --backend gpu 2>&1 |
            grep -E "^psicert [0-9]|replay check|rollouts [0-9]|rollouts had" | tee -a "$out/table.txt"
    done
    # A scene: the robotarium preset (walls, cubic class-K, ψ = 0) at N = 10, in the table only.
    .devbin/psicert bench --preset robotarium --agents 10 --rollouts 65536 --reps 3 | tee -a "$out/table.txt"
    # N = 32, smaller and last (37 KB of private arrays an invocation), and the steps a dispatch
    # at N = 16 (the default 64, the whole horizon, against 4 and 16), in the table only.
    .devbin/psicert bench --preset swarm --agents 32 --rollouts 8192 --reps 1 | tee -a "$out/table.txt"
    for k in 4 16; do
        .devbin/psicert bench --preset swarm --agents 16 --rollouts 65536 --reps 3 --backend gpu --gpu-steps "$k" |
            tee -a "$out/table.txt"
    done
    ;;
*)
    echo "usage: scripts/gpu-bench.sh prepare|run" >&2
    exit 2
    ;;
esac
