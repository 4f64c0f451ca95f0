#!/usr/bin/env bash
# The CUDA tests and the benchmarks whose targets need a GPU, results into ${OUT:-benchmarks/results} (named
# after the card). Usage: gpu_run.sh [STEP...] with steps cuda-tests, independent, engine, optimize (default: all;
# a device call is limited to 10 minutes, so e.g. "cuda-tests independent" in one call, "engine optimize" in
# the next). Run from the repository root with warpvh importable
# (e.g. PYTHONPATH=/tmp/site after the install of ../shared/GPU.md). Each step has its own time limit, so one
# slow step does not lose the others' results; per-step logs go next to the JSON files.
set -u
out="${OUT:-benchmarks/results}"
card="$(nvidia-smi --query-gpu=name --format=csv,noheader | head -1 | tr 'A-Z ' 'a-z-' | tr -cd 'a-z0-9-')"
mkdir -p "$out"
steps=" ${*:-cuda-tests independent engine optimize} "
step() {  # step NAME SECONDS COMMAND...
    local name=$1 limit=$2
    shift 2
    [[ "$steps" == *" $name "* ]] || return 0
    echo "== $name (limit ${limit}s)"
    timeout "$limit" "$@" >"$out/$name-$card.log" 2>&1
    echo "   exit $? ; last lines:"
    grep -v '^Module' "$out/$name-$card.log" | tail -6
}
step cuda-tests 280 bash -c 'cd tests && python3 -m pytest -m cuda -q -p no:cacheprovider'
step independent 280 python3 benchmarks/bench_independent.py --device cuda:0 --parts targets --out "$out/independent-$card.json"
step engine 280 python3 benchmarks/bench_engine.py --device cuda:0 --out "$out/engine-$card.json"
step optimize 280 python3 benchmarks/bench_optimize.py --device cuda:0 --out "$out/optimize-$card.json"
