#!/usr/bin/env bash
# Alternate YAO's closed loop and curvao's bench in the same minutes, then two of each at
# once, and print curvao's speed as a multiple of YAO's. Needs a built YAO (README.md).
#   YAO_SRC=/path/to/yao analyses/yao/compare.sh [ROUNDS] [ITERATIONS]
# Run from the curvao checkout, with its environment's python first on PATH.
set -euo pipefail

rounds="${1:-3}"
iterations="${2:-1000}"
: "${YAO_SRC:?set YAO_SRC to the directory holding the built YAO (yao.so and the .i files)}"
kit="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
work="$(mktemp -d)"
export YAO_RUN="$work/screens"
mkdir -p "$YAO_RUN"
(cd "$YAO_RUN" && yorick -batch "$kit/make_screens.i" > make_screens.log 2>&1)

yao_rate() {  # run YAO in directory $1, print its loop's it/s
    mkdir -p "$1"
    (cd "$1" && yorick -batch "$kit/time_loop.i" "$kit/curvature80.par" "$iterations" > log.txt 2>&1)
    sed -n 's/.*it_per_s=\([0-9.]*\).*/\1/p' "$1/log.txt"
}

echo "round  YAO it/s  curvao one loop it/s (x YAO)  curvao sweep task loop-it/s (x YAO)"
for r in $(seq 1 "$rounds"); do
    yao=$(yao_rate "$work/yao_$r")
    python -m curvao.bench --json --iterations "$iterations" --sweep-iterations 0 \
        --baseline-iterations 0 --output "$work/curvao_$r.json" > /dev/null
    python - "$work/curvao_$r.json" "$yao" "$r" <<'EOF'
import json, sys
d = json.load(open(sys.argv[1]))
yao, r = float(sys.argv[2]), sys.argv[3]
one, task = d["iter_per_s"], d["lockstep_loop_iter_per_s"]
print(f"{r:>5}  {yao:8.1f}  {one:12.1f} ({one / yao:4.1f}x)  {task:20.1f} ({task / yao:4.1f}x)")
EOF
done

yao_rate "$work/pair_a" > "$work/pair_a.rate" &
yao_rate "$work/pair_b" > "$work/pair_b.rate" &
wait
python -m curvao.bench --json --iterations 200 --baseline-iterations 0 \
    --output "$work/curvao_sweep.json" > /dev/null
python - "$work/curvao_sweep.json" "$(cat "$work/pair_a.rate")" "$(cat "$work/pair_b.rate")" <<'EOF'
import json, sys
d = json.load(open(sys.argv[1]))
yao = float(sys.argv[2]) + float(sys.argv[3])
sweep = d["sweep_loop_iter_per_s"]
print(f"two at once: YAO {sys.argv[2]} + {sys.argv[3]} = {yao:.1f} it/s; curvao's sweep on "
      f"{d['sweep_workers']} workers {sweep:.1f} loop-it/s ({sweep / yao:.1f}x)")
EOF
echo "logs in $work"
