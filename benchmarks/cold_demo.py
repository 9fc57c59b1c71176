"""``deepiron demo`` as a newcomer meets it: a fresh virtual environment, empty caches, then a second run.

Installs the checkout (or ``--ref``, a commit recreated with ``git worktree add``) the way the README says into a new
venv, empties ``~/.cache/deepiron``, anny's and Warp's kernel caches (each pointed at a scratch folder), runs
``deepiron demo`` twice and reports per run: the wall time, the longest gap between printed lines (tqdm's redraws
count as lines) and the line that ended it. One JSON line per run on stdout; ``--log`` keeps the stamped output.

    python benchmarks/cold_demo.py                    # this checkout
    python benchmarks/cold_demo.py --ref 7201787      # an older commit, same machine, same run
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def timed_run(cmd: list[str], env: dict, cwd: Path, log) -> dict:
    """Run ``cmd``; stamp every piece of output as it arrives (a tqdm redraw, ``\r``-led, counts as a line);
    return wall time and the longest gap between two pieces."""
    t0 = last = time.perf_counter()
    gap, gap_line = 0.0, ""
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, cwd=cwd)
    while True:
        chunk = p.stdout.read1(4096)
        if not chunk:
            break
        now = time.perf_counter()
        pieces = [x.decode(errors="replace").strip() for x in chunk.replace(b"\r", b"\n").split(b"\n")]
        pieces = [x for x in pieces if x]
        if not pieces:
            continue
        if now - last > gap:
            gap, gap_line = now - last, pieces[0][:120]
        if log:
            for text in pieces:
                log.write(f"[{now - t0:7.1f} +{now - last:5.1f}] {text}\n")
        last = now
    rc = p.wait()
    end = time.perf_counter()
    if end - last > gap:
        gap, gap_line = end - last, "(the end of the run)"
    return dict(rc=rc, seconds=round(end - t0, 1), longest_gap_s=round(gap, 1), gap_ended_by=gap_line)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ref", default=None, help="a commit to measure instead of the working tree")
    ap.add_argument("--torch", default="torch==2.13.0", help="the torch pin installed first (README)")
    ap.add_argument("--runs", type=int, default=2, help="demo runs: the first cold, the rest warm")
    ap.add_argument("--demo-args", default="", help="extra arguments of deepiron demo")
    ap.add_argument("--log", default=None, help="write the stamped output here")
    a = ap.parse_args(argv)
    scratch = Path(tempfile.mkdtemp(prefix="cold_demo_"))
    src = ROOT
    if a.ref:
        src = scratch / "tree"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(src), a.ref], check=True,
                       capture_output=True)
    venv = scratch / "venv"
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    pip = [str(venv / "bin" / "python"), "-m", "pip", "install", "-q"]
    subprocess.run(pip + [a.torch], check=True)
    t_torch = time.perf_counter() - t0
    subprocess.run(pip + [str(src)], check=True)
    t_install = time.perf_counter() - t0 - t_torch
    home = scratch / "home"
    env = dict(os.environ, HOME=str(home), PATH=f"{venv / 'bin'}:{os.environ['PATH']}",
               DEEPIRON_CACHE=str(home / ".cache" / "deepiron"), ANNY_CACHE_DIR=str(home / ".cache" / "anny"),
               WARP_CACHE_PATH=str(home / ".cache" / "warp"), PYTHONDONTWRITEBYTECODE="0")
    env.pop("PYTHONPATH", None)
    home.mkdir()
    commit = subprocess.run(["git", "-C", str(src), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    log = open(a.log, "w") if a.log else None  # noqa: SIM115
    try:
        for i in range(a.runs):
            work = scratch / f"run{i}"
            work.mkdir()
            if log:
                log.write(f"== run {i} ({'cold' if i == 0 else 'warm'})\n")
            r = timed_run(["deepiron", "demo", *a.demo_args.split()], env, work, log)
            r.update(run="cold" if i == 0 else "warm", commit=commit + ("" if a.ref else "+tree"),
                     pip_torch_s=round(t_torch, 1), pip_install_s=round(t_install, 1), cores=os.cpu_count(),
                     date=time.strftime("%Y-%m-%d"))
            print(json.dumps(r), flush=True)
    finally:
        if log:
            log.close()
        if a.ref:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(src)], capture_output=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
