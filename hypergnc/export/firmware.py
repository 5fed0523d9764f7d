"""firmware_ref/ on Cortex-M: build the images (``make -C firmware_ref mcu``), run them under ``qemu-system-arm``
with semihosting, and measure them (flash, RAM, stack, instructions per call). Tier 0: subprocess and the ELF
tools only. Used by the firmware tests and ``benchmarks/firmware_mcu.py``.

Targets are QEMU's MPS2 FPGA boards with the project's own startup and linker script (``firmware_ref/mcu/``):

- ``m4f``: Cortex-M4 with a single-precision FPU (fpv4-sp-d16), ``mps2-an386``;
- ``m7``: Cortex-M7 with a double-precision FPU (fpv5-d16), ``mps2-an500``;
- ``m3``: Cortex-M3, no FPU (soft-float), ``mps2-an385``;
- ``m0p``: Cortex-M0+ (ARMv6-M), no FPU, built with ``-mcpu=cortex-m0plus`` and run on ``mps2-an385``'s Cortex-M3
  model: QEMU 7.2 has no MPS2 board with an M0/M0+ (it refuses ``-cpu cortex-m0`` there), and ARMv6-M code is a
  subset of ARMv7-M, so the image runs unchanged and its instruction count is the M0+ image's own; the flash and
  RAM figures are exact. (An M0+ takes 1-2 cycles for most of them, so the time estimate is a lower bound there.)
"""

from __future__ import annotations

import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from hypergnc.errors import UserError

FIRMWARE = Path(__file__).resolve().parents[2] / "firmware_ref"
ARM_CC = "arm-none-eabi-gcc"
QEMU = "qemu-system-arm"
DEBIAN_PACKAGES = ("gcc-arm-none-eabi", "libnewlib-arm-none-eabi", "qemu-system-arm")


@dataclass(frozen=True)
class Target:
    name: str
    machine: str  # qemu -machine
    cpu: str  # qemu -cpu
    fpu: str  # what the image is built for (firmware_ref/Makefile MCU_CPU_<name>)


TARGETS = {
    "m4f": Target("m4f", "mps2-an386", "cortex-m4", "fpv4-sp-d16 (single precision)"),
    "m7": Target("m7", "mps2-an500", "cortex-m7", "fpv5-d16 (double precision)"),
    "m3": Target("m3", "mps2-an385", "cortex-m3", "none (soft-float)"),
    "m0p": Target("m0p", "mps2-an385", "cortex-m3", "none (soft-float; ARMv6-M image on the M3 model)"),
}
FPU_TARGETS = ("m4f", "m7")
SOFT_FLOAT_TARGETS = ("m3", "m0p")
SYSCLK_HZ = 25_000_000  # the MPS2 boards' SysTick processor clock in QEMU (the calibration loop measures it)


class FirmwareError(UserError, RuntimeError):
    pass


def toolchain_missing() -> list[str]:
    """The cross-compiler / emulator programs not on PATH (install: the Debian packages in DEBIAN_PACKAGES)."""
    return [p for p in (ARM_CC, "arm-none-eabi-nm", "arm-none-eabi-size", QEMU, "make") if shutil.which(p) is None]


PROGRAMS = ("policy_test", "board_test", "bench")


def build(bundle: str | Path, build_dir: str | Path, targets: tuple[str, ...] = FPU_TARGETS,
          extra_cflags: str = "", programs: tuple[str, ...] = PROGRAMS) -> Path:
    """``make mcu`` for ``bundle`` (its policy.h): ``build_dir/<target>/<program>.elf`` for each of ``programs``
    (policy_test, board_test, bench)."""
    for p in programs:
        if p not in PROGRAMS:
            raise FirmwareError(f"unknown program {p!r}; known: {', '.join(PROGRAMS)}")
    for t in targets:
        if t not in TARGETS:
            raise FirmwareError(f"unknown target {t!r}; known: {', '.join(TARGETS)}")
    bundle = Path(bundle).resolve()
    if not (bundle / "policy.h").is_file():
        raise FirmwareError(f"{bundle}: no policy.h (not an exported bundle?)")
    build_dir = Path(build_dir).resolve()
    cmd = ["make", "-s", "-C", str(FIRMWARE), "mcu", f"BUNDLE={bundle}", f"BUILD={build_dir}",
           f"MCU_TARGETS={' '.join(targets)}", f"MCU_PROGRAMS={' '.join(programs)}"]
    if extra_cflags:
        cmd.append(f"EXTRA_CFLAGS={extra_cflags}")
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise FirmwareError(f"make mcu failed for {bundle}:\n{proc.stdout}{proc.stderr}")
    return build_dir


def bench_embedding_cflag(embedding) -> str:
    """EXTRA_CFLAGS for bench.c's embedding (a compact bundle's must be one it baked)."""
    return "-DHGNC_BENCH_EMBEDDING=" + ",".join(f"{float(x)!r}f" for x in embedding)


def qemu_command(target: str, elf: str | Path, icount: bool = False) -> list[str]:
    """The emulator command line: semihosting console on QEMU's stdin/stdout, no display, serial or monitor.
    ``icount``: one virtual nanosecond per instruction (``-icount shift=0``), so SysTick counts instructions."""
    t = TARGETS[target]
    cmd = [QEMU, "-machine", t.machine, "-cpu", t.cpu, "-display", "none", "-monitor", "none", "-serial", "none",
           "-semihosting-config", "enable=on,target=native", "-kernel", str(elf)]
    if icount:
        cmd[1:1] = ["-icount", "shift=0"]
    return cmd


def run(target: str, elf: str | Path, stdin: str = "", icount: bool = False, timeout: float = 120.0,
        console: bool = False) -> str:
    """Run an image to its exit; its stdout (newlib's semihosted stdout), or with ``console`` the semihosting
    console's output (SYS_WRITE0, which QEMU writes to its stderr: the benchmark image). A non-zero exit (main's
    status, or a fault) is an error."""
    proc = subprocess.run(qemu_command(target, elf, icount), input=stdin, capture_output=True, text=True,
                          timeout=timeout)
    if proc.returncode != 0:
        raise FirmwareError(f"{elf} on {target} exited {proc.returncode}: {proc.stderr.strip()}"
                            f"{proc.stdout[-500:]}")
    return proc.stderr if console else proc.stdout


def double_precision_symbols(elf: str | Path) -> list[str]:
    """Soft-float double routines in a linked image (libgcc's ``__aeabi_d*``, ``__aeabi_*2d``, ``__*df*``)."""
    out = subprocess.run(["arm-none-eabi-nm", str(elf)], capture_output=True, text=True, check=True).stdout
    pattern = re.compile(r"^(__aeabi_d\w*|__aeabi_\w+2d\w*|__\w*df[23]\w*|__\w*sfdf2|__\w*dfsf2)$")
    return sorted({s for s in (line.split()[-1] for line in out.splitlines() if line.split()) if pattern.match(s)})


def section_sizes(elf: str | Path) -> dict[str, int]:
    """Bytes per allocated section (``arm-none-eabi-size -A``)."""
    out = subprocess.run(["arm-none-eabi-size", "-A", str(elf)], capture_output=True, text=True, check=True).stdout
    sizes = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0].startswith(".") and parts[1].isdigit():
            sizes[parts[0]] = int(parts[1])
    return sizes


def measure(target: str, build_dir: str | Path, clock_hz: float = 168e6) -> dict:
    """Run ``bench.elf`` under ``-icount shift=0``: flash, RAM, stack, instructions per call. The time at
    ``clock_hz`` is an estimate from the instruction count (one instruction per cycle), not a cycle count."""
    elf = Path(build_dir) / target / "bench.elf"
    values = {}
    for line in run(target, elf, icount=True, console=True).splitlines():
        key, _, value = line.partition(" ")
        if value.strip().isdigit():
            values[key] = int(value)
    need = ("calib_instructions", "calib_ticks", "set_embedding_ticks", "act_ticks", "act_calls")
    if any(k not in values for k in need):
        raise FirmwareError(f"{elf}: benchmark output incomplete: {values}")
    per_tick = values["calib_instructions"] / values["calib_ticks"]
    sizes = section_sizes(elf)
    text = sizes.get(".text", 0) + sizes.get(".ARM.exidx", 0)
    data, bss = sizes.get(".data", 0), sizes.get(".bss", 0)
    stack = max(values["set_embedding_stack"], values["act_stack"])
    policy_o = section_sizes(Path(build_dir) / target / "hgnc_policy.o")
    set_instr = values["set_embedding_ticks"] * per_tick
    act_instr = values["act_ticks"] * per_tick / values["act_calls"]
    return {
        "target": target, "machine": TARGETS[target].machine, "cpu": TARGETS[target].cpu,
        "fpu": TARGETS[target].fpu, "compact": bool(values.get("compact", 0)), "int8": bool(values.get("int8", 0)),
        "flash_bytes": text + data,  # .text + .rodata (one output section here) + .data's initial values
        "flash_policy_object_bytes": sum(v for k, v in policy_o.items() if k.startswith((".text", ".rodata"))),
        "ram_bytes": data + bss + stack, "data_bss_bytes": data + bss, "ctx_bytes": values.get("ctx_bytes"),
        "stack_set_embedding_bytes": values["set_embedding_stack"], "stack_act_bytes": values["act_stack"],
        "instructions_per_tick": per_tick,
        "instructions_set_embedding": round(set_instr), "instructions_act": round(act_instr),
        "clock_hz_assumed": clock_hz,
        "est_set_embedding_us": set_instr / clock_hz * 1e6, "est_act_us": act_instr / clock_hz * 1e6,
        "resolution_instructions": per_tick,  # one SysTick tick
    }
