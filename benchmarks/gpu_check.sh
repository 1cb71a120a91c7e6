#!/usr/bin/env bash
# The GPU check of issue 11: one prepared script, at most about 8 minutes, for the day a GPU is lent.
#
#   bash benchmarks/gpu_check.sh                       # from the repository root; writes $OUT/gpu_check.json
#   GPU_CHECK_SMOKE=1 OMP_NUM_THREADS=1 bash benchmarks/gpu_check.sh   # the same stages, smoke-sized, on CPU (< 1 min)
#
# Stages, each under its own `timeout` (so the JSON is always written, with what finished):
#   env           python, torch, the CUDA device, missing modules
#   latency_fp32  `causalvad profile --preset tiny --device cuda` : VAD beside CausalVAD, batch 1:
#   latency_bf16  the same with --amp bf16                          latency, FPS, peak memory
#   world         `causalvad generate --preset nano` with 2,000 train / 200 val samples
#   train_bf16    `causalvad train --preset nano --max-steps 200 train.amp=bf16` on it: samples/s
#   train_fp32    the same in fp32, for comparison
# Installs nothing from the network: python is .venv/bin/python if present, else python3 (which must
# hold torch); causalvad is `pip install -e . --no-index --no-deps --no-build-isolation`-ed if it does not
# import and that works offline, else put on PYTHONPATH; wheels in .whl/ (or $GPU_CHECK_WHEELS), e.g.
# shapely, which the world needs, are installed offline into a private folder when a module is missing.
# Output: $OUT/gpu_check.json (the numbers) and $OUT/gpu_check.log (each stage's command and output
# tail); $OUT defaults to ./gpu_check_out. Scratch (world, runs): $GPU_CHECK_WORK (default a temp dir).
set -u
cd "$(dirname "$0")/.." || exit 1
OUT="${OUT:-./gpu_check_out}"
SMOKE="${GPU_CHECK_SMOKE:-0}"
mkdir -p "$OUT"
OUT="$(cd "$OUT" && pwd)"
WORK="${GPU_CHECK_WORK:-$(mktemp -d /tmp/gpu_check.XXXXXX)}"
mkdir -p "$WORK"
LOG="$OUT/gpu_check.log"
JSON="$OUT/gpu_check.json"
: > "$LOG"
START=$(date +%s)
BUDGET="${GPU_CHECK_BUDGET_S:-450}"  # seconds for everything before the merge (the script: <= 8 min)
export PYTHONUNBUFFERED=1

if [ -x .venv/bin/python ]; then PY=.venv/bin/python; else PY=python3; fi

say() { echo "$*" | tee -a "$LOG" >&2; }

# stage NAME LIMIT_S COMMAND...: stdout -> WORK/NAME.out, stderr -> WORK/NAME.err, rc and seconds -> WORK/NAME.status
# A stage's limit is cut to what is left of GPU_CHECK_BUDGET_S; with under 15 s left it is skipped.
stage() {
    local name=$1 limit=$2
    shift 2
    local left=$(( BUDGET - ($(date +%s) - START) ))
    if [ "$left" -lt 15 ]; then
        say "=== $name: skipped, the ${BUDGET} s budget is spent"
        printf '{"rc": -1, "seconds": 0, "limit_s": 0, "skipped": "time budget"}\n' > "$WORK/$name.status"
        return 1
    fi
    [ "$limit" -gt "$left" ] && limit=$left
    say "=== $name (limit ${limit} s): $*"
    local t0 t1 rc
    t0=$(date +%s.%N)
    timeout --kill-after=10 "$limit" "$@" > "$WORK/$name.out" 2> "$WORK/$name.err"
    rc=$?
    t1=$(date +%s.%N)
    printf '{"rc": %d, "seconds": %s, "limit_s": %d, "command": "%s"}\n' "$rc" \
        "$(awk -v a="$t0" -v b="$t1" 'BEGIN{printf "%.2f", b-a}')" "$limit" "$(echo "$*" | sed 's/"/\\"/g')" > "$WORK/$name.status"
    tail -n 25 "$WORK/$name.err" >> "$LOG"
    say "--- $name: rc $rc"
    return $rc
}

write_json() {
    if ! timeout 60 "$PY" benchmarks/gpu_check.py merge "$WORK" "$JSON" > "$WORK/merge.out" 2> "$WORK/merge.err"; then
        # the merge itself failed (no usable python?): still leave a JSON that says so
        printf '{"check": "benchmarks/gpu_check.sh", "error": "merge failed: %s"}\n' \
            "$(tail -n 3 "$WORK/merge.err" | tr '\n"\\' '   ')" > "$JSON"
    fi
    say "wrote $JSON and $LOG ($(( $(date +%s) - START )) s)"
    cat "$JSON"
}

# --- what to run with ---------------------------------------------------------------------------
if ! "$PY" -c "import torch" 2>> "$LOG"; then
    say "no torch for $PY: nothing can run"
    printf '{"check": "benchmarks/gpu_check.sh", "error": "%s cannot import torch"}\n' "$PY" > "$JSON"
    exit 1
fi
WHEELS="${GPU_CHECK_WHEELS:-.whl}"
if ! "$PY" -c "import shapely, scipy, yaml, tqdm, safetensors, sklearn" 2> /dev/null && ls "$WHEELS"/*.whl > /dev/null 2>&1; then
    say "a module is missing: installing the wheels in $WHEELS offline into $WORK/site"
    timeout 60 "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target "$WORK/site" "$WHEELS"/*.whl >> "$LOG" 2>&1 \
        && export PYTHONPATH="$WORK/site${PYTHONPATH:+:$PYTHONPATH}"
fi
if ! "$PY" -c "import causalvad" 2> /dev/null; then
    if timeout 60 "$PY" -m pip install -q -e . --no-deps --no-build-isolation --no-index >> "$LOG" 2>&1 \
        && "$PY" -c "import causalvad" 2> /dev/null; then
        say "installed causalvad (editable, offline)"
    else
        say "causalvad is not installable offline here: using PYTHONPATH=$PWD"
        export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
    fi
fi
CV=("$PY" -m causalvad)

if [ "$SMOKE" = "1" ]; then
    LAT_PRESET=smoke; REPEATS=2; WORLD=(--preset smoke --splits train val --workers 1); STEPS=10; TRAIN_PRESET=smoke
    TRAIN_EXTRA=(train.batch_size=2 train.checkpoint_every_steps=1000 train.log_every_steps=2)
    L_ENV=30; L_LAT=60; L_WORLD=60; L_TRAIN=60
else
    LAT_PRESET=tiny; REPEATS=20; WORLD=(--preset nano --splits train val num_train=2000 num_val=200); STEPS=200; TRAIN_PRESET=nano
    TRAIN_EXTRA=(train.checkpoint_every_steps=1000 train.log_every_steps=10 train.max_val_samples=200)
    L_ENV=30; L_LAT=80; L_WORLD=60; L_TRAIN=90
fi
DEVICE=$("$PY" -c "import torch; print('cuda' if torch.cuda.is_available() else 'cpu')" 2> /dev/null || echo cpu)
[ "$DEVICE" = cpu ] && [ "$SMOKE" != "1" ] && say "WARNING: no CUDA device: the stages run on CPU (tiny takes ~5 s per forward there)"
printf '{"smoke": %s, "device_used": "%s", "python": "%s", "work": "%s", "started": "%s"}\n' \
    "$([ "$SMOKE" = 1 ] && echo true || echo false)" "$DEVICE" "$PY" "$WORK" "$(date -Iseconds)" > "$WORK/meta.json"

# --- the stages -----------------------------------------------------------------------------------
stage env "$L_ENV" "$PY" benchmarks/gpu_check.py env
stage latency_fp32 "$L_LAT" "${CV[@]}" profile --preset "$LAT_PRESET" --device "$DEVICE" --amp none --repeats "$REPEATS" --json
stage latency_bf16 "$L_LAT" "${CV[@]}" profile --preset "$LAT_PRESET" --device "$DEVICE" --amp bf16 --repeats "$REPEATS" --json
if stage world "$L_WORLD" "${CV[@]}" generate --out "$WORK/world" "${WORLD[@]}"; then
    for amp in bf16 fp32; do
        amp_value=$amp; [ "$amp" = fp32 ] && amp_value=none
        rm -rf "$WORK/run-$amp"
        stage "train_$amp" "$L_TRAIN" "${CV[@]}" train --data "$WORK/world" --out "$WORK/run-$amp" --preset "$TRAIN_PRESET" \
            --max-steps "$STEPS" --quiet "train.device=$DEVICE" "train.amp=$amp_value" "${TRAIN_EXTRA[@]}"
    done
else
    say "no world: the training stages are skipped"
fi
write_json
