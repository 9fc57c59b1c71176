#!/usr/bin/env bash
# Re-run the runs of benchmarks/gpu_train.sh whose weights did not come back (a call returns at most ~64 MB), with
# the step counts the first call planned (from its plan.json files), fewer at once, exporting only what is missing.
# Usage: bash benchmarks/gpu_train_rest.sh TSHIRT_DATA PANTS_DATA
set -uo pipefail
tdata=$1; pdata=$2
export PYTHONPATH=$PWD:${PYTHONPATH:-} DEEPIRON_COMMIT=${DEEPIRON_COMMIT:-unknown}
run() {  # name garment data stages steps
  python3 -m unwarp.train --garment "$2" --data "$3" --config gpu --stage "$4" --steps "$5" --out "runs/$1" \
    --device cuda > "runs/$1.log" 2>&1
}
mkdir -p runs exports
nvidia-smi --query-gpu=name --format=csv,noheader > "$OUT/train_logs.txt"
run tshirt_staged tshirt "$tdata" texture,image,mapper texture=417,image=410,mapper=616,finetune=182,hybrid=186 &
run tshirt_unet tshirt "$tdata" unet texture=439,image=176,mapper=439,finetune=146 &
run tshirt_e2e tshirt "$tdata" e2e texture=494,image=197,mapper=493,finetune=164 &
run pants_staged pants "$pdata" texture,image,mapper,finetune,hybrid \
  texture=416,image=424,mapper=663,finetune=186,hybrid=188 &
wait
python3 - >> "$OUT/train_logs.txt" 2>&1 <<'PY'
from pathlib import Path
from unwarp.train import export_weights, load_checkpoint
for run, stages in (("tshirt_staged", ("mapper",)), ("tshirt_unet", ("unet",)), ("tshirt_e2e", ("e2e",)),
                    ("pants_staged", ("mapper", "finetune", "hybrid"))):
    for s in stages:
        c = Path("runs") / run / f"{s}.pt"
        if c.is_file():
            ck = load_checkpoint(c)
            print(run, s, ck["step"], "/", ck["total_steps"], {k: round(v, 4) for k, v in ck["metrics"].items()})
            export_weights(c, Path("exports") / f"{run}_{s}.pt", force=True)
PY
tail -n 2 runs/*.log | tr '\r' '\n' | grep -v "^$" | tail -12 >> "$OUT/train_logs.txt"
tar -cf exports.tar exports && split -b 15M -d -a 1 exports.tar "$OUT/exports.tar." && rm exports.tar
ls -la "$OUT"
