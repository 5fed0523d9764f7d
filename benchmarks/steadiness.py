"""The real-time tests again and again under CPU hogs: do they stay green on a loaded machine?

Runs ``pytest -m realtime`` (the tests that fly the daemon, a link or the HIL rig on the wall clock;
``tests/conftest.py`` marks them) ``--runs`` times while ``--hogs`` busy processes compete for the cores, and writes
each run's outcome, its failures by name, its duration and the machine (CPU model, cores, load average) as JSON.
Other load on the machine (a training run) is recorded too, not stopped.

    python benchmarks/steadiness.py --runs 20 --hogs 2 --json docs/steadiness.json
    python benchmarks/steadiness.py --runs 3 --workers 2     # the way `make test` runs them (pytest-xdist)
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _hog(stop) -> None:
    x = 0
    while not stop.is_set():
        for _ in range(100_000):
            x = (x * 1103515245 + 12345) & 0x7FFFFFFF


def cpu_model() -> str:
    """The CPU's model with its family (``hypergnc.bench.cpu_info``, what every speed figure names)."""
    from hypergnc.bench import cpu_info

    return cpu_info()["cpu"]


def run_once(workers: int, extra: list[str]) -> dict:
    cmd = [sys.executable, "-m", "pytest", "-q", "-m", "realtime", "-p", "no:cacheprovider",
           *(["-n", str(workers)] if workers > 1 else []), *extra]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    seconds = time.monotonic() - t0
    out = proc.stdout + proc.stderr
    summary = re.findall(r"(\d+) (passed|failed|error|errors|skipped)", out.splitlines()[-1] if out else "")
    counts = {kind.rstrip("s") if kind != "passed" else kind: int(n) for n, kind in summary}
    failures = sorted(set(re.findall(r"^(?:FAILED|ERROR) (\S+)", out, re.M)))
    errors = [ln for ln in out.splitlines() if ln.startswith("E ")][:40]  # the failed assertions, as pytest shows
    return {"returncode": proc.returncode, "seconds": round(seconds, 1), "counts": counts, "failures": failures,
            "errors": errors, "tail": out[-2000:] if proc.returncode else ""}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--hogs", type=int, default=2, help="busy processes beside the tests")
    ap.add_argument("--workers", type=int, default=1, help="pytest-xdist workers (make test uses 2)")
    ap.add_argument("--json", type=Path)
    ap.add_argument("pytest_args", nargs="*", help="passed to pytest (after --)")
    a = ap.parse_args(argv)
    if a.runs < 1 or a.hogs < 0 or a.workers < 1:
        ap.error("--runs and --workers must be >= 1, --hogs >= 0")
    stop = multiprocessing.Event()
    hogs = [multiprocessing.Process(target=_hog, args=(stop,), daemon=True) for _ in range(a.hogs)]
    for h in hogs:
        h.start()
    machine = {"cpu": cpu_model(), "cores": os.cpu_count(), "load_before": os.getloadavg()[0], "hogs": a.hogs,
               "workers": a.workers}
    print(f"steadiness: {a.runs} runs of the realtime tests, {a.hogs} CPU hogs, {a.workers} worker(s); "
          f"{machine['cpu']}, {machine['cores']} cores, load {machine['load_before']:.1f}", flush=True)
    runs = []
    try:
        for i in range(a.runs):
            r = run_once(a.workers, a.pytest_args)
            r["load"] = round(os.getloadavg()[0], 2)
            runs.append(r)
            state = "ok" if r["returncode"] == 0 else "FAILED " + ", ".join(r["failures"] or ["(see tail)"])
            print(f"run {i + 1:2d}/{a.runs}: {r['counts'].get('passed', 0)} passed in {r['seconds']:.0f} s, "
                  f"load {r['load']:.1f}: {state}", flush=True)
            if a.json:  # after every run: a stopped benchmark keeps what it measured
                _write(a.json, machine, runs)
    finally:
        stop.set()
        for h in hogs:
            h.join(timeout=5)
    failed = [r for r in runs if r["returncode"] != 0]
    print(f"steadiness: {len(runs) - len(failed)} of {len(runs)} runs green", flush=True)
    return 1 if failed else 0


def _write(path: Path, machine: dict, runs: list[dict]) -> None:
    green = sum(r["returncode"] == 0 for r in runs)
    data = {"machine": machine, "runs_green": green, "runs": len(runs), "per_run": runs}
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    tmp.replace(path)


if __name__ == "__main__":
    raise SystemExit(main())
