"""The baseline comparison table of docs/results.md from the eval JSONs in docs/baselines/ (one per method).

    python benchmarks/baseline_table.py
"""

from __future__ import annotations

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
METHODS = ("hypergnc", "mtrl", "mtrl_taskid", "pcgrad", "multicritic")
COLUMNS = (("docking", "e_p"), ("docking", "e_o"), ("track_velocities", "e_v"), ("track_velocities", "e_w"),
           ("inspection", "e_o"), ("inspection", "sr"), ("navigation_obstacles", "e_p"),
           ("docking_obstacles", "e_p"), ("stabilization", "e_v"), ("point_navigation", "e_p"))


def main() -> None:
    head = "| method | " + " | ".join(f"{t.replace('_', ' ')} {m}" for t, m in COLUMNS) + " |"
    print(head)
    print("|" + "---|" * (len(COLUMNS) + 1))
    for m in METHODS:
        path = ROOT / "docs" / "baselines" / f"{m}.json"
        if not path.exists():
            print(f"| {m} | " + " | ".join("–" for _ in COLUMNS) + " |")
            continue
        r = json.loads(path.read_text())
        cells = []
        for t, k in COLUMNS:
            v = r.get(t, {}).get(k)
            cells.append("–" if v is None else (f"{v:.1f}" if k == "sr" else f"{v:.3f}"))
        print(f"| {m} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
