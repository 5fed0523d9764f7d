"""firmware_ref on the microcontroller: flash, RAM, stack and instructions per call, per bundle and Cortex-M target.

Builds ``firmware_ref/mcu/bench.c`` (no libc I/O: the image is the policy, its libm routines, a 100-byte startup
and the driver) for each target, runs it under ``qemu-system-arm -icount shift=0`` (one virtual nanosecond per
instruction, so SysTick counts instructions; a calibration loop of known length gives the ratio) and reports:

- flash: the image's .text + .rodata + .ARM.exidx + the initial values of .data; the policy object's own share;
- RAM: .data + .bss (the context with the dynamic weights included) + the measured stack high-water mark of
  set_embedding and act (stack painted before each call, deepest overwritten word after it);
- instructions per hgnc_set_embedding and per hgnc_act (mean of 64 calls), and a time *estimated* at a stated
  clock assuming one instruction per cycle: not a cycle-accurate figure (QEMU models no pipeline, caches or flash
  wait states).

    python benchmarks/firmware_mcu.py                       # the shipped bundles: full, compact and int8
    python benchmarks/firmware_mcu.py --bundle DIR --targets m4f --json out.json

Default rows: full and compact bundles on the FPU targets (M4F, M7), the compact one also on the soft-float M3 and
M0+ (the float baseline there), and the int8 bundle of the validated tasks on all four.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from hypergnc.export import firmware as mcu
from hypergnc.spec import PolicySpec

ROOT = Path(__file__).resolve().parent.parent
CLOCK_HZ = {"m4f": 168e6, "m7": 216e6, "m3": 72e6, "m0p": 48e6}  # STM32F4/F7/F1/L0-class parts


def default_bundles(tmp: Path) -> list[tuple[Path, str, tuple[str, ...]]]:
    """(bundle, label, targets): each shipped bundle, its compact and its int8 bundle for the validated tasks (made
    in ``tmp``)."""
    from hypergnc.export.compact import compact_bundle
    from hypergnc.export.quantize import int8_bundle

    out = []
    for robot in ("floating_platform", "intball2"):
        full = ROOT / "models" / robot / "bundle"
        compact_bundle(full, tmp / robot)
        int8_bundle(full, tmp / f"{robot}-int8", tasks="validated")
        out += [(full, f"{robot} full", mcu.FPU_TARGETS),
                (tmp / robot, f"{robot} compact (validated tasks)", tuple(mcu.TARGETS)),
                (tmp / f"{robot}-int8", f"{robot} int8 (validated tasks)", tuple(mcu.TARGETS))]
    return out


def bench_embedding(bundle: Path) -> tuple[float, ...]:
    """The first validated task's embedding (one a compact or int8 bundle baked)."""
    spec = PolicySpec.from_json((bundle / "spec.json").read_text())
    return next((t for t in spec.tasks if t.validated), spec.tasks[0]).embedding_mean()


def measure_bundle(bundle: Path, label: str, targets: tuple[str, ...]) -> list[dict]:
    with tempfile.TemporaryDirectory() as tmp:
        build = mcu.build(bundle, tmp, targets, programs=("bench",),
                          extra_cflags=mcu.bench_embedding_cflag(bench_embedding(bundle)))
        rows = []
        for t in targets:
            r = mcu.measure(t, build, CLOCK_HZ[t])
            r["bundle"] = label
            rows.append(r)
        return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bundle", action="append", type=Path, help="bundle folder (repeatable; default: shipped)")
    ap.add_argument("--targets", nargs="+", choices=list(mcu.TARGETS),
                    help="default: per bundle kind (see above); with --bundle: the FPU targets")
    ap.add_argument("--json", type=Path, default=ROOT / "docs" / "bench" / "firmware_mcu.json")
    args = ap.parse_args()
    missing = mcu.toolchain_missing()
    if missing:
        raise SystemExit(f"needs {', '.join(missing)} (Debian: apt-get install {' '.join(mcu.DEBIAN_PACKAGES)})")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        bundles = ([(b.resolve(), str(b), mcu.FPU_TARGETS) for b in args.bundle] if args.bundle
                   else default_bundles(Path(tmp)))
        for bundle, label, targets in bundles:
            chosen = tuple(t for t in targets if t in args.targets) if args.targets else targets
            rows += measure_bundle(bundle, label, chosen)
    print("| bundle | target | flash (policy object) | RAM = data+bss + stack | set_embedding | act |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        mhz = r["clock_hz_assumed"] / 1e6
        stack = max(r["stack_set_embedding_bytes"], r["stack_act_bytes"])
        print(f"| {r['bundle']} | {r['target']} ({r['cpu']}) | {r['flash_bytes']:,} B "
              f"({r['flash_policy_object_bytes']:,}) | {r['ram_bytes']:,} B = {r['data_bss_bytes']:,} + {stack:,}"
              f" | {r['instructions_set_embedding']:,} instr (~{r['est_set_embedding_us']:,.0f} µs at {mhz:g} MHz)"
              f" | {r['instructions_act']:,} instr (~{r['est_act_us']:,.1f} µs) |")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"note": "instructions from qemu -icount shift=0; times are estimates at one "
                                             "instruction per cycle, not cycle-accurate", "results": rows},
                                    indent=2) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
