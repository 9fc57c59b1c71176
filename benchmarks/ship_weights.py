"""Ship trained weights into the package: copy fp16 inference files into ``unwarp/weights/`` and write
``manifest.json`` (file, sha256, size, run, steps, device, commit, and the eval numbers of ``deepiron eval`` result
files), ranking each garment's methods by their procedural-row SSIM.

    python benchmarks/ship_weights.py --weights tshirt:unet=runs/gpu2/tshirt_unet_unet.pt \
        tshirt:hybrid=runs/gpu2/tshirt_staged_hybrid.pt pants:unet=runs/gpu2/pants_unet_unet.pt \
        pants:unwarper=runs/gpu2/pants_staged_mapper.pt --also tshirt:unwarper=hybrid \
        --results tshirt:unet=results/tshirt_gpu2/tshirt_results.json#unet ... --note "..."

(the whole command of the shipped files is in docs/results.md).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
from pathlib import Path

import torch

from patterns.io_utils import atomic_write_text
from unwarp.predict import WEIGHTS_DIR
from unwarp.train import load_checkpoint, save_checkpoint

MAX_FILE, MAX_TOTAL = 10e6, 40 * 2**20


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", nargs="+", required=True, help="GARMENT:METHOD=FILE.pt (exported fp16 weights)")
    ap.add_argument("--results", nargs="*", default=[], help="GARMENT:METHOD=RESULTS.json#ROW_NAME")
    ap.add_argument("--also", nargs="*", default=[], help="GARMENT:METHOD=SHIPPED_METHOD (served by another file)")
    ap.add_argument("--note", default="")
    ap.add_argument("--gate", nargs="*", default=[], metavar="GARMENT:METHOD=C",
                    help="a dense file's min_confidence, written into the shipped copy (benchmarks/bare_bodies.py "
                         "--min-confidence 0 says where it belongs); a file shipped without one has no gate")
    ap.add_argument("--update", action="store_true",
                    help="keep the shipped files and their manifest entries; add or replace the ones given")
    ap.add_argument("--default", nargs="*", default=[], metavar="GARMENT:METHOD",
                    help="put this method first (the default of unwarp.load) whatever its SSIM rank; the reason "
                         "belongs in --note")
    a = ap.parse_args()
    WEIGHTS_DIR.mkdir(exist_ok=True)
    man = {"note": a.note, "files": {}, "methods": {}, "ranking": {}}
    if a.update and (WEIGHTS_DIR / "manifest.json").is_file():
        man = json.loads((WEIGHTS_DIR / "manifest.json").read_text())
        # the note is a history of ' | '-separated entries: a new one is added once (a --note that repeats the
        # earlier history, as one update did, adds nothing twice)
        parts = [p.strip() for p in (man.get("note", "") + " | " + a.note).split(" | ") if p.strip()]
        man["note"] = " | ".join(dict.fromkeys(parts))
    gates = {k: float(v) for k, _, v in (g.partition("=") for g in a.gate)}
    for item in a.weights:
        key, _, path = item.partition("=")
        garment, method = key.split(":")
        ck = load_checkpoint(path)
        assert ck["garment"] == garment, (path, ck["garment"])
        assert all(v.dtype in (torch.float16, torch.int64, torch.long) for v in ck["model"].values()), "fp16 only"
        dst = WEIGHTS_DIR / f"{garment}_{method}.pt"
        if key in gates:  # the gate travels in the file: DensePredictor reads it
            assert ck["kind"] == "DenseUnwarper" and 0 <= gates[key] < 1, (key, gates[key])
            ck["min_confidence"] = gates[key]
            save_checkpoint(dst, ck)
        elif Path(path).resolve() != dst.resolve():
            shutil.copyfile(path, dst)
        size = dst.stat().st_size
        assert size <= MAX_FILE, f"{dst}: {size / 1e6:.1f} MB > 10 MB"
        man["files"][dst.name] = dict(garment=garment, method=method, kind=ck["kind"], stage=ck["stage"],
                                      step=ck["step"], config=ck["config"], device=ck["device"],
                                      commit=ck["code_version"], n_views=ck["n_views"], bytes=size,
                                      pattern_hash=ck.get("pattern_hash"),
                                      sha256=hashlib.sha256(dst.read_bytes()).hexdigest(), source=str(path))
        man["methods"].setdefault(garment, {})[method] = {"file": dst.name}
        # a dense file's two stages, its warm start and its gate
        for extra in ("steps", "planned_steps", "init", "min_confidence"):
            if extra in ck:
                man["files"][dst.name][extra] = ck[extra]
    for item in a.also:
        key, _, other = item.partition("=")
        garment, method = key.split(":")
        man["methods"][garment][method] = {"file": man["methods"][garment][other]["file"], "part": "unwarper"}
    given = set()  # a method named in several --results (rows from several runs) gets all their rows
    for item in a.results:
        key, _, ref = item.partition("=")
        garment, method = key.split(":")
        path, _, row = ref.partition("#")
        d = json.loads(Path(path).read_text())
        rows = {r: {k: round(v, 6) for k, v in m.items()} for r, m in d["results"][row].items()}
        entry = man["methods"][garment][method]
        if (garment, method) in given:
            entry["eval"]["command"] += " ; " + d["command"]
            entry["eval"]["rows"].update(rows)
        else:
            entry["eval"] = {"command": d["command"], "rows": rows}
        given.add((garment, method))
    for garment, ms in man["methods"].items():
        man["ranking"][garment] = sorted(ms, key=lambda m: -ms[m].get("eval", {}).get("rows", {})
                                         .get("procedural", {}).get("ssim_all", 0))
    for item in a.default:
        garment, method = item.split(":")
        assert method in man["ranking"][garment], (item, man["ranking"][garment])
        man["ranking"][garment] = [method] + [m for m in man["ranking"][garment] if m != method]
    total = sum(f.stat().st_size for f in WEIGHTS_DIR.glob("*.pt"))
    assert total <= MAX_TOTAL, f"{total / 1e6:.1f} MB > {MAX_TOTAL / 1e6:.0f} MB"
    atomic_write_text(WEIGHTS_DIR / "manifest.json", json.dumps(man, indent=1))
    print(f"shipped {len(man['files'])} files, {total / 1e6:.1f} MB; ranking {man['ranking']}")


if __name__ == "__main__":
    main()
