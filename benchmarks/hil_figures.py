"""The stored HIL figures of docs/hil/, regenerated: the shipped platform bundle flown by the daemon over each real
link at real time, against the simulator or the MuJoCo twin, with and without faults, and the link benchmark.

Each file is what `hypergnc hil --json` (or `hypergnc bench link --json`) writes, with the machine added (CPU model,
cores, the load average before and after: the latency figures mean something only with it). Real time: about
eight minutes, two runs at a time (they mostly wait for the wall clock).

    python benchmarks/hil_figures.py                 # every file of docs/hil/
    python benchmarks/hil_figures.py --only main_can_sim --out /tmp/hil
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from hypergnc.bench import cpu_info

ROOT = Path(__file__).resolve().parent.parent


def cpu_model() -> str:
    return cpu_info()["cpu"]

FAULTS = ["link_drop:10:2", "corrupt:20:2", "delay:50:2:1.0", "stuck_thruster:75:3:2"]
BUNDLE = "models/floating_platform/bundle"
RUNS = {
    "main_can_sim": ["hil", "--link", "can", "--plant", "sim"],
    "main_mavlink_twin": ["hil", "--link", "mavlink", "--plant", "twin"],
    "faults_can_twin": ["hil", "--link", "can", "--plant", "twin", *[a for f in FAULTS for a in ("--fault", f)]],
    "faults_mavlink_twin": ["hil", "--link", "mavlink", "--plant", "twin",
                            *[a for f in FAULTS for a in ("--fault", f)]],
    "bench_link_mavlink": ["bench", "link", "--link", "mavlink", "--seconds", "30"],
    "bench_link_can": ["bench", "link", "--link", "can", "--seconds", "30"],
}


def run(name: str, out_dir: Path) -> tuple[str, int, float]:
    args = RUNS[name]
    extra = ["--model", BUNDLE] + (["--allow-unvalidated", "--no-events"] if args[0] == "hil" else [])
    out = out_dir / f"{name}.json"
    tmp = out.with_suffix(".json.tmp")
    load_before = os.getloadavg()[0]
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "hypergnc.cli", *args, *extra, "--json", str(tmp)], cwd=ROOT,
                          capture_output=True, text=True)
    seconds = time.monotonic() - t0
    if proc.returncode != 0 or not tmp.exists():
        print(proc.stdout[-2000:], proc.stderr[-2000:], sep="\n", file=sys.stderr)
        return name, proc.returncode or 1, seconds
    data = json.loads(tmp.read_text())
    data["machine"] = {"cpu": cpu_model(), "cores": os.cpu_count(), "load_before": round(load_before, 2),
                       "load_after": round(os.getloadavg()[0], 2), "command": "hypergnc " + " ".join(args + extra)}
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(out)
    return name, 0, seconds


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", nargs="+", choices=sorted(RUNS))
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "hil")
    ap.add_argument("--parallel", type=int, default=2)
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    names = a.only or list(RUNS)
    print(f"hil figures: {len(names)} runs, {cpu_model()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}",
          flush=True)
    failed = 0
    with ThreadPoolExecutor(max_workers=max(1, a.parallel)) as pool:
        for name, rc, seconds in pool.map(lambda n: run(n, a.out), names):
            failed += rc != 0
            if rc == 0:
                d = json.loads((a.out / f"{name}.json").read_text())
                lat = d.get("latency_us") or {}
                print(f"{name:22s} {seconds:5.0f} s  latency p50 {lat.get('p50', float('nan')) / 1e3:.2f} ms  "
                      f"p99 {lat.get('p99', float('nan')) / 1e3:.2f} ms"
                      + (f"  mission_ok {d.get('mission_ok')}" if "mission_ok" in d else ""), flush=True)
            else:
                print(f"{name:22s} FAILED (exit {rc})", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
