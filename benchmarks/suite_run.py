# SPDX-License-Identifier: MIT
"""Wall time and memory of the test suite (or any command), summed over its whole process tree.

The README's test command runs pytest in several processes (the pytest-xdist controller, its
workers, the CLI subprocesses some tests start), so the peak resident memory of one process
(GNU ``time -v``) no longer says what the suite needs. This script starts the command and reads
``/proc/PID/smaps_rollup`` of every process in its tree every ``--interval`` seconds:

* **PSS** (proportional set size) counts a page shared by k processes as 1/k in each, so the
  summed PSS is the memory the suite holds (what a container's memory limit sees, up to the
  kernel's own use);
* **RSS** counts shared pages (JAX's and pinocchio's libraries) once per process, so the summed
  RSS overstates it; both are reported.

Linux only. Each command is run ``--repeats`` times in a row; the JSON keeps every run.

Usage: python benchmarks/suite_run.py [--repeats 1] [--out FILE] [-- COMMAND ...]
       (default command: ``python -m pytest -q -n 2``, run in the repository root)
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import threading
import time
from pathlib import Path

from _common import parser, write_json

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_COMMAND = [sys.executable, "-m", "pytest", "-q", "-n", "2"]


def _children() -> dict[int, list[int]]:
    kids: dict[int, list[int]] = {}
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat") as fh:
                ppid = int(fh.read().rsplit(")", 1)[1].split()[1])  # the name may contain spaces
        except (OSError, ValueError, IndexError):
            continue  # the process ended meanwhile
        kids.setdefault(ppid, []).append(int(name))
    return kids


def _tree(root: int) -> list[int]:
    kids, out, todo = _children(), [], [root]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo.extend(kids.get(pid, []))
    return out


def _memory_kb(pid: int) -> tuple[int, int]:
    """(RSS, PSS) of one process in kB; (0, 0) if it ended meanwhile."""
    rss = pss = 0
    try:
        with open(f"/proc/{pid}/smaps_rollup") as fh:
            for line in fh:
                if line.startswith("Rss:"):
                    rss = int(line.split()[1])
                elif line.startswith("Pss:"):
                    pss = int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return rss, pss


def measure(command: list[str], interval: float) -> dict:
    """Run ``command`` to its end; its wall time, exit status, summary line and memory peaks."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []

    def echo():  # the command's output as it comes, kept for its summary line
        for line in proc.stdout:
            sys.stdout.write(line)
            sys.stdout.flush()
            lines.append(line)

    reader = threading.Thread(target=echo, daemon=True)
    reader.start()
    peak = {"pss_kb": 0, "rss_kb": 0, "processes_at_pss_peak": 0, "t_pss_peak_s": 0.0}
    while proc.poll() is None:
        pids = _tree(proc.pid)
        rss = pss = 0
        for pid in pids:
            r, p = _memory_kb(pid)
            rss, pss = rss + r, pss + p
        if pss > peak["pss_kb"]:
            peak.update(pss_kb=pss, processes_at_pss_peak=len(pids), t_pss_peak_s=round(time.perf_counter() - t0, 1))
        peak["rss_kb"] = max(peak["rss_kb"], rss)
        time.sleep(interval)
    reader.join()
    wall = time.perf_counter() - t0
    summary = next((ln.strip() for ln in reversed(lines) if " in " in ln and ("passed" in ln or "failed" in ln)), "")
    return {
        "wall_s": round(wall, 1),
        "returncode": proc.returncode,
        "summary": summary,
        "peak_summed_pss_gb": round(peak["pss_kb"] / 1e6, 3),
        "peak_summed_rss_gb": round(peak["rss_kb"] / 1e6, 3),
        "processes_at_pss_peak": peak["processes_at_pss_peak"],
        "t_pss_peak_s": peak["t_pss_peak_s"],
    }


def main() -> int:
    ap = parser(__doc__, "benchmarks/results/suite_run.json")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--interval", type=float, default=0.5, help="sampling period [s] (default 0.5)")
    ap.add_argument("command", nargs="*", help="the command (after --); default: python -m pytest -q -n 2")
    args = ap.parse_args()
    if not Path("/proc/self/smaps_rollup").exists():
        print("suite_run.py reads /proc/PID/smaps_rollup: it needs Linux 4.14 or later", file=sys.stderr)
        return 2
    if args.repeats < 1 or args.interval <= 0:
        print(f"--repeats must be >= 1 and --interval > 0 (got {args.repeats}, {args.interval})", file=sys.stderr)
        return 2
    command = args.command or DEFAULT_COMMAND
    runs = []
    for i in range(args.repeats):
        r = measure(command, args.interval)
        runs.append(r)
        print(f"[suite_run] run {i + 1}: {r['wall_s']} s, {r['summary'] or 'exit ' + str(r['returncode'])}; "
              f"peak summed PSS {r['peak_summed_pss_gb']:.2f} GB, RSS {r['peak_summed_rss_gb']:.2f} GB "
              f"({r['processes_at_pss_peak']} processes)", flush=True)
    write_json({"command": command, "cpus": os.cpu_count(), "machine": platform.platform(),
                "date": time.strftime("%Y-%m-%d %H:%M"), "runs": runs}, args.out)
    return 0 if all(r["returncode"] == 0 for r in runs) else 1


if __name__ == "__main__":
    raise SystemExit(main())
