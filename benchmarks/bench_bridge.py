"""Bridge deadline benchmark: `cosim bridge` against `cosim emulate` on loopback UDP.

    python benchmarks/bench_bridge.py --duration 300 [--priority 50] [--out DIR] [--start-mode 1]

Runs the emulator (plant near upright, alpha0 = 0.05) and the bridge (controller in balance mode)
as separate processes for ``--duration`` seconds, then prints the deadline statistics the bridge
measured (cycles, misses = voltage written later than the next deadline, latency deadline ->
voltage written p50/p99/max, sampling jitter p99 = |period - 2 ms|, the controller FMU's doStep
p50/p99/max), against the targets (<= 1 miss per 1e4 cycles, jitter p99 <= 100 us, doStep p99 <= 50 us),
and writes them to DIR/bench_bridge.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=300.0, help="seconds of bridge (default 300)")
    ap.add_argument("--priority", type=int, default=50,
                    help="SCHED_FIFO priority for the bridge, +10 for the emulator, if permitted (0 = off)")
    ap.add_argument("--out", default="results/bench_bridge", help="output folder")
    ap.add_argument("--fmu-dir", default="build", help="folder of the FMUs (built if missing)")
    ap.add_argument("--start-mode", type=int, default=1, choices=(0, 1), help="controller start mode")
    ap.add_argument("--timeout", type=float, default=0.1, help="bridge read timeout (s)")
    ap.add_argument("--spin", type=float, default=600.0, help="bridge busy-wait before each deadline (us)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fmu_dir = Path(args.fmu_dir)
    if not ((fmu_dir / "RotaryPendulum.fmu").is_file() and (fmu_dir / "IHMPCController.fmu").is_file()):
        subprocess.run([sys.executable, "-m", "cosim", "build", "--out", str(fmu_dir)], check=True, cwd=ROOT)
    prio_b = ["--priority", str(args.priority)] if args.priority else []
    prio_e = ["--priority", str(min(99, args.priority + 10))] if args.priority else []
    alpha0 = "0.05" if args.start_mode == 1 else "3.141592653589793"
    emu = subprocess.Popen([sys.executable, "-m", "cosim", "emulate", "--listen", "udp://127.0.0.1:0",
                            "--fmu", str(fmu_dir / "RotaryPendulum.fmu"), "--set", f"alpha0={alpha0}",
                            "--status", str(out / "emulator_status.json"), *prio_e],
                           cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = emu.stdout.readline()
        if "listening on" not in line:
            print(f"emulator did not start: {line}{emu.stderr.read()}", file=sys.stderr)
            return 1
        uri = line.strip().rsplit(" ", 1)[-1]
        t0 = time.perf_counter()
        br = subprocess.run([sys.executable, "-m", "cosim", "bridge", "--hardware", uri,
                             "--fmu", str(fmu_dir / "IHMPCController.fmu"), "--duration", str(args.duration),
                             "--out", str(out), "--set", f"controller.start_mode={args.start_mode}",
                             "--timeout", str(args.timeout), "--watchdog", str(2 * args.timeout),
                             "--spin", str(args.spin), *prio_b],
                            cwd=ROOT, capture_output=True, text=True)
        wall = time.perf_counter() - t0
    finally:
        emu.terminate()
        emu_out, _ = emu.communicate(timeout=10)
    sys.stdout.write(br.stdout)
    sys.stderr.write(br.stderr)
    summary = json.loads((out / "bridge_summary.json").read_text())
    s = summary["deadline"]
    cycles = max(1, s["cycles"])
    result = {
        "duration_s": args.duration, "wall_s": wall, "exit_code": br.returncode, "priority": args.priority,
        "cpus": os.cpu_count(), "realtime_notes": summary.get("realtime_notes", []),
        "cycles": s["cycles"], "misses": s["misses"], "miss_rate": s["misses"] / cycles,
        "late_starts": s["late_starts"],
        "latency_p50_us": s["latency_p50_us"], "latency_p99_us": s["latency_p99_us"],
        "latency_max_us": s["latency_max_us"], "jitter_p99_us": s["jitter_p99_us"],
        "jitter_max_us": s["jitter_max_us"], "wake_late_p99_us": s["wake_late_p99_us"],
        "read_p50_us": s["read_p50_us"], "read_p99_us": s["read_p99_us"],
        "controller_p50_us": s["controller_p50_us"], "controller_p99_us": s["controller_p99_us"],
        "controller_max_us": s["controller_max_us"],
        "targets": {"miss_rate_max": 1e-4, "jitter_p99_us_max": 100.0, "controller_p99_us_max": 50.0},
        "emulator": emu_out.strip().splitlines()[-1] if emu_out.strip() else "",
    }
    result["meets_miss_target"] = result["miss_rate"] <= 1e-4
    result["meets_jitter_target"] = result["jitter_p99_us"] <= 100.0
    result["meets_controller_target"] = result["controller_p99_us"] <= 50.0
    (out / "bench_bridge.json").write_text(json.dumps(result, indent=1))
    print(f"bench_bridge: {result['cycles']} cycles in {wall:.0f} s wall: {result['misses']} misses "
          f"({result['miss_rate']:.1e}/cycle, target <= 1e-4: {'met' if result['meets_miss_target'] else 'MISSED'}); "
          f"latency p50 {result['latency_p50_us']:.0f} us, p99 {result['latency_p99_us']:.0f} us, "
          f"max {result['latency_max_us']:.0f} us; sampling jitter p99 {result['jitter_p99_us']:.1f} us "
          f"(target <= 100 us: {'met' if result['meets_jitter_target'] else 'MISSED'}); "
          f"read p50/p99 {result['read_p50_us']:.0f}/{result['read_p99_us']:.0f} us; controller doStep p50/p99/max "
          f"{result['controller_p50_us']:.0f}/{result['controller_p99_us']:.0f}/{result['controller_max_us']:.0f} us "
          f"(target p99 <= 50 us: {'met' if result['meets_controller_target'] else 'MISSED'}); "
          f"wrote {out}/bench_bridge.json")
    return 0 if br.returncode == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
