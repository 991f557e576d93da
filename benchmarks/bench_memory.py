"""Peak memory of ``busenergy profile build``, ``replay`` and ``evaluate`` at 1x and 10x the demo.

Run: ``make bench`` (or ``python benchmarks/bench_memory.py [--scales 1,10] [--commands
profile,replay,evaluate] [--before-src PATH]``).

The demo's data (Makefile ``demo``: route 401, 3 buses, 4 days, seed 7) is simulated once
per scale and cached under ``out/bench_memory/`` (10x: 10 buses, 12 days, seed 7); every
command then runs as its own subprocess and its peak resident memory is read from the
kernel (``os.wait4``: the child's ``ru_maxrss``). Printed per scale and command: samples,
peak RSS, bytes per input sample, wall time; then a table with each command's peak and
bytes per input sample at every scale side by side and the ratio of the peaks 10x / 1x
(aim: near 1, memory bounded by the fleet, not the data; 10x has 10 buses against 3, so
what the engine holds per bus grows). ``--commands profile`` alone builds route 401-A only.

``--before-src`` runs the same commands a second time with another checkout's ``src`` first
on ``PYTHONPATH`` (e.g. main's code, "before") and prints the after/before ratio. The
before code holds the whole table in memory (~750 B per sample): run it at 1x only unless
the machine has the memory (``--before-scales``).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / "out" / "bench_memory"

#: Scale -> (buses, days) of route 401 at seed 7; 10x the demo's bus-days at 10x.
SCALES: dict[int, tuple[int, int]] = {1: (3, 4), 2: (6, 4), 3: (3, 12), 10: (10, 12)}


def simulate(scale: int) -> Path:
    """The telemetry folder of ``scale``, simulated once and cached."""
    buses, days = SCALES[scale]
    folder = CACHE / f"x{scale}"
    if (folder / "telemetry.parquet").exists() and (folder / "routes.toml").exists():
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "busenergy.cli", "simulate", "--out", str(folder), "--route",
           "401", "--buses", str(buses), "--days", str(days), "--seed", "7", "--format",
           "parquet"]  # fmt: skip
    print(f"simulating {scale}x ({buses} buses, {days} days) into {folder} ...", flush=True)
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, cwd=ROOT)
    return folder


def samples(folder: Path) -> int:
    import pyarrow.parquet as pq

    return int(pq.ParquetFile(folder / "telemetry.parquet").metadata.num_rows)


def measure(cmd: list[str], src: Path | None, log: Path) -> tuple[float, float, int]:
    """Run ``cmd``; returns (peak RSS [MB], wall time [s], exit status)."""
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = str(src) + os.pathsep + env.get("PYTHONPATH", "")
    t0 = time.perf_counter()
    with log.open("w") as fh:
        proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
        _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    return usage.ru_maxrss / 1024.0, wall, os.waitstatus_to_exitcode(status)


def run_scale(
    scale: int, commands: list[str], src: Path | None, label: str
) -> dict[str, tuple[float, float, int]]:
    data = simulate(scale)
    n = samples(data)
    work = CACHE / f"run-{label}-{'-'.join(commands)}-x{scale}"  # runs may overlap
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    store = work / "store.sqlite"
    tel = str(data / "telemetry.parquet")
    routes = str(data / "routes.toml")
    cli = [sys.executable, "-m", "busenergy.cli"]
    out: dict[str, tuple[float, float, int]] = {}
    steps: list[tuple[str, list[str]]] = []
    # the replay and the evaluation need both profiles; "profile" alone builds 401-A only
    built = ("401-A", "401-B") if {"replay", "evaluate"} & set(commands) else ("401-A",)
    for route in built if "profile" in commands or "replay" in commands else ():
        build = [*cli, "profile", "build", "--routes", routes, "--route", route]
        steps.append((f"profile build {route}", [*build, "--store", str(store), "--report",
                      str(work), tel]))  # fmt: skip
    if "replay" in commands:
        steps.append(("replay", [*cli, "replay", "--routes", routes, "--store", str(store),
                      "--out", str(work / "predictions.csv"), "--trips", str(work / "trips.csv"),
                      tel]))  # fmt: skip
    if "evaluate" in commands:
        steps.append(("evaluate", [*cli, "evaluate", "--routes", routes, "--truth",
                      str(data / "truth.csv"), "--validation-days", "1", "--out",
                      str(work / "report"), tel]))  # fmt: skip
    for name, cmd in steps:
        rss_mb, wall, code = measure(cmd, src, work / f"{name.replace(' ', '_')}.log")
        out[name] = (rss_mb, wall, code)
        flag = "" if code == 0 else f"  FAILED (exit {code}, see {work})"
        print(
            f"  {label:6s} {scale:3d}x {name:22s} {n:>11,} samples  peak {rss_mb:8.1f} MB  "
            f"{rss_mb * 2**20 / n:7.1f} B/sample  {wall:7.1f} s{flag}",
            flush=True,
        )
    return out


def side_by_side(results: dict[int, dict[str, tuple[float, float, int]]], label: str) -> None:
    """One line per command: peak RSS and bytes per input sample at each scale, and the ratio
    of the peaks largest / smallest scale."""
    scales = sorted(results)
    n = {s: samples(simulate(s)) for s in scales}
    lo, hi = scales[0], scales[-1]
    head = "".join(f" {f'peak {s}x':>11s} {f'B/smp {s}x':>10s}" for s in scales)
    ratio = f"  ratio {hi}x/{lo}x" if len(scales) > 1 else ""
    print(f"{label}: peak RSS [MB] and bytes per input sample, side by side")
    print(f"  {'command':22s}{head}{ratio}")
    names = [k for k in results[lo] if all(k in results[s] for s in scales)]
    for name in names:
        cells = "".join(
            f" {results[s][name][0]:11.1f} {results[s][name][0] * 2**20 / n[s]:10.1f}"
            for s in scales
        )
        r = f"  {results[hi][name][0] / results[lo][name][0]:11.2f}" if len(scales) > 1 else ""
        print(f"  {name:22s}{cells}{r}")
    print("  input samples:" + "".join(f" {s}x {n[s]:,}" for s in scales))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scales", default="1,10", help="comma-separated: 1, 2, 3, 10")
    ap.add_argument("--commands", default="profile,replay,evaluate")
    ap.add_argument("--before-src", type=Path, default=None, help="src of the 'before' code")
    ap.add_argument("--before-scales", default="1")
    ap.add_argument(
        "--after-src", type=Path, default=None, help="src of the 'after' code (default: this)"
    )
    args = ap.parse_args()
    scales = [int(s) for s in args.scales.split(",") if s.strip()]
    commands = [c.strip() for c in args.commands.split(",") if c.strip()]
    print("peak resident memory per command (os.wait4 ru_maxrss of the subprocess)")
    after_src = None if args.after_src is None else args.after_src.resolve()
    after = {s: run_scale(s, commands, after_src, "after") for s in scales}
    side_by_side(after, "after")
    if args.before_src is not None:
        before = {
            s: run_scale(s, commands, args.before_src.resolve(), "before")
            for s in [int(x) for x in args.before_scales.split(",") if x.strip()]
        }
        side_by_side(before, "before")
        for s, runs in before.items():
            if s in after:
                print(f"ratio of peaks after / before at {s}x:")
                for name, (rss_mb, _, _) in runs.items():
                    if name in after[s]:
                        print(f"  {name:22s} {after[s][name][0] / rss_mb:6.2f}")


if __name__ == "__main__":
    main()
