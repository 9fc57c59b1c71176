#!/usr/bin/env bash
# Re-run the runs of benchmarks/gpu_train.sh whose weights did not come back (a call returns at most ~64 MB), with
# the step counts the first call planned (its plan.json files), one at a time (a lone process is not time-sliced
# with others), each exported to $OUT as soon as it is done (fp16, one file each, so a call cut short keeps what
# finished).  Usage: bash benchmarks/gpu_train_rest.sh TSHIRT_DATA PANTS_DATA
set -uo pipefail
tdata=$1; pdata=$2
export PYTHONPATH=$PWD:${PYTHONPATH:-} DEEPIRON_COMMIT=${DEEPIRON_COMMIT:-unknown}
nvidia-smi --query-gpu=name --format=csv,noheader > "$OUT/rest_logs.txt"
run() {  # name garment data stages steps exports...
  local name=$1 g=$2 d=$3 st=$4 steps=$5; shift 5
  local t0=$SECONDS
  python3 -m unwarp.train --garment "$g" --data "$d" --config gpu --stage "$st" --steps "$steps" --out "runs/$name" \
    --device cuda > "runs/$name.log" 2>&1
  echo "$name: $((SECONDS - t0)) s" >> "$OUT/rest_logs.txt"
  for s in "$@"; do
    python3 -c "
from unwarp.train import export_weights, load_checkpoint
ck = load_checkpoint('runs/$name/$s.pt')
print('$name', '$s', ck['step'], '/', ck['total_steps'], {k: round(v, 4) for k, v in ck['metrics'].items()})
export_weights('runs/$name/$s.pt', '$OUT/${name}_$s.pt', force=True)" >> "$OUT/rest_logs.txt" 2>&1
  done
}
mkdir -p runs
run pants_staged pants "$pdata" texture,image,mapper,finetune,hybrid \
  texture=416,image=424,mapper=663,finetune=186,hybrid=188 mapper finetune hybrid
run tshirt_unet tshirt "$tdata" unet texture=439,image=176,mapper=439,finetune=146 unet
run tshirt_e2e tshirt "$tdata" e2e texture=494,image=197,mapper=493,finetune=164 e2e
run tshirt_staged tshirt "$tdata" texture,image,mapper texture=417,image=410,mapper=616,finetune=182,hybrid=186 mapper
tail -n 1 runs/*.log | tr '\r' '\n' | grep -v "^$" | tail -12 >> "$OUT/rest_logs.txt"
