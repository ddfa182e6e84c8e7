"""Issue 10's one-off freeze: bring-ups stopped the way it happened, in a loop.

Each trial starts the graph (the recorder as a process of its own + the lock-step pair,
``--layout`` composed or separate), lets the world run ``--run-s`` s of wall time, sends the
recorder SIGINT, watches the other processes for ``--watch-s`` s (alive, state, CPU time),
then stops them one at a time in reverse start order as :meth:`Graph.stop` does (SIGINT,
``--grace`` s, SIGTERM, 5 s, SIGKILL), taking a ``py-spy dump --native`` of any process still
alive after its SIGINT grace or its SIGTERM. It logs each process's exit status and time to
exit, whether the trial got ready (and how long that took), and the Fast DDS files in
``/dev/shm`` of this graph's domain before and after.

CPU placement (``--cpu``): ``pinned`` (the bring-up's default: the pair on CPU 0, the rest on
the others), ``taskset0`` (this script and every child on CPU 0 only, as ``taskset -c 0
primitive_wbc_bringup``), ``busy0`` / ``taskset0-busy`` (the same with a busy loop of this
script's own on CPU 0 all along).

Prints a table and writes ``results/bench/stop_trials.json``. Run (an idle machine helps):
``nice -n 5 .venv/bin/python bench/bench_stop_trials.py --trials 10 --layout composed
--cpu busy0``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from primitive_wbc.bringup import RECORDER, Graph, default_specs  # noqa: E402

CPU_MODES = ("pinned", "taskset0", "busy0", "taskset0-busy")


def _busy() -> None:  # a CPU hog: the other engineers' loops on CPU 0
    os.sched_setaffinity(0, {0})
    while True:
        pass


def domain_shm(domain: int) -> list[str]:
    """Fast DDS files in /dev/shm (every domain's: their port numbers are Fast DDS's own)."""
    return sorted(n for n in os.listdir("/dev/shm") if "fastrtps" in n)


def cpu_time_s(pid: int) -> float | None:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def proc_state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "-"


def pyspy(pid: int, out: Path) -> None:
    exe = shutil.which("py-spy") or str(Path(sys.executable).parent / "py-spy")
    try:
        res = subprocess.run(
            [exe, "dump", "--native", "--pid", str(pid)],
            capture_output=True,
            text=True,
            timeout=60,
        )
        out.write_text(res.stdout + res.stderr)
    except (OSError, subprocess.TimeoutExpired) as err:
        out.write_text(f"py-spy failed: {err}")


def stop_one(p, grace: float, dump_dir: Path, tag: str) -> dict:
    """SIGINT, grace, SIGTERM, 5 s, SIGKILL; dumps of a process that outlives a signal."""
    rec: dict = {"name": p.spec.name, "pid": p.popen.pid}
    t0 = time.monotonic()
    for sig, wait_s in ((signal.SIGINT, grace), (signal.SIGTERM, 5.0), (signal.SIGKILL, 10.0)):
        if p.popen.poll() is not None:
            break
        p.popen.send_signal(sig)
        try:
            p.popen.wait(wait_s)
        except subprocess.TimeoutExpired:
            if sig != signal.SIGKILL:
                dump = dump_dir / f"{tag}_{p.spec.name}_{signal.Signals(sig).name}.txt"
                pyspy(p.popen.pid, dump)
                rec.setdefault("dumps", []).append(str(dump))
                rec.setdefault("outlived", []).append(signal.Signals(sig).name)
    rec["exit"] = p.popen.poll()
    rec["exit_s"] = round(time.monotonic() - t0, 3)
    if p.log is not None:
        p.log.close()
    return rec


def trial(k: int, ns, work: Path) -> dict:
    tag = f"t{k:02d}"
    log_dir = work / tag
    # the recorder a process of its own (the freeze came when it was stopped first); the
    # composed layout's default keeps it in the loop's process, where there is none to stop
    specs = default_specs(
        work / "bags",
        tag,
        pin=ns.cpu in ("pinned", "busy0"),
        layout=ns.layout,
        recorder="process",
    )
    if ns.loop_cpu is not None and ns.cpu in ("pinned", "busy0"):  # a placement of one's own
        rest = tuple(c for c in sorted(os.sched_getaffinity(0)) if c != ns.loop_cpu)
        loop = {"loop", "sim_bridge", "torque_controller"}
        specs = [replace(s, cpus=(ns.loop_cpu,) if s.name in loop else rest) for s in specs]
    graph = Graph(specs=specs, bag_dir=work / "bags", bag_name=tag, log_dir=log_dir)
    graph.ready_timeout = ns.ready_timeout
    out: dict = {"trial": k, "domain": graph.domain_id, "shm_before": domain_shm(graph.domain_id)}
    out["loop_cpus"] = next(s.cpus for s in specs if s.name in ("loop", "sim_bridge"))
    t0 = time.monotonic()
    try:
        graph.start()
        out["ready"] = True
    except RuntimeError as err:
        out["ready"] = False
        out["error"] = str(err)[:500]
    out["ready_s"] = round(time.monotonic() - t0, 2)
    procs = {p.spec.name: p for p in graph.procs}
    stops = []
    if out["ready"] and ns.kill:  # a crash of the whole graph mid-stream: what it leaves
        time.sleep(ns.run_s)
        for p in graph.procs:
            p.popen.kill()
        for p in graph.procs:
            p.popen.wait()
            stops.append({"name": p.spec.name, "exit": p.popen.returncode, "exit_s": 0.0})
    elif out["ready"]:
        time.sleep(ns.run_s)
        stops.append(stop_one(procs[RECORDER], 30.0, work, tag))
        watch = {}
        others = [p for p in graph.procs if p.spec.name != RECORDER]
        c0 = {p.spec.name: cpu_time_s(p.popen.pid) for p in others}
        time.sleep(ns.watch_s)
        for p in others:
            c1 = cpu_time_s(p.popen.pid)
            before = c0[p.spec.name]
            watch[p.spec.name] = {
                "alive": p.popen.poll() is None,
                "state": proc_state(p.popen.pid),
                "cpu_s": None if c1 is None or before is None else round(c1 - before, 2),
            }
        out["after_recorder_stop"] = watch
        for p in others[::-1]:
            stops.append(stop_one(p, ns.grace, work, tag))
    else:
        for p in graph.procs[::-1]:
            stops.append(stop_one(p, ns.grace, work, tag))
    graph.procs = []
    out["stops"] = stops
    out["shm_after"] = domain_shm(graph.domain_id)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--layout", choices=("composed", "separate"), default="composed")
    ap.add_argument("--cpu", choices=CPU_MODES, default="pinned")
    ap.add_argument("--run-s", type=float, default=2.0, help="wall s of run before SIGINT")
    ap.add_argument("--watch-s", type=float, default=3.0, help="s watched after the recorder")
    ap.add_argument("--grace", type=float, default=10.0, help="s after SIGINT before SIGTERM")
    ap.add_argument("--ready-timeout", type=float, default=60.0)
    ap.add_argument("--hogs", type=int, default=1, help="busy loops on CPU 0 (busy0 modes)")
    ap.add_argument(
        "--loop-cpu",
        type=int,
        default=None,
        help="pinned modes: the lock-step pair on this CPU (0: the placement before issue 10's "
        "fix), the rest on the others; default: the bring-up's choice",
    )
    ap.add_argument("--kill", action="store_true", help="SIGKILL every process mid-run (no stop)")
    ap.add_argument("--keep", action="store_true", help="keep logs and bags")
    ns = ap.parse_args()
    if ns.cpu.startswith("taskset0"):
        os.sched_setaffinity(0, {0})  # children (and their threads) inherit it
    hogs = []
    if ns.cpu.endswith("busy0"):
        for _ in range(ns.hogs):
            hogs.append(multiprocessing.get_context("fork").Process(target=_busy, daemon=True))
            hogs[-1].start()
    work = Path(tempfile.mkdtemp(prefix="stop_trials_"))
    rows = []
    try:
        for k in range(ns.trials):
            r = trial(k, ns, work)
            rows.append(r)
            st = {s["name"]: (s["exit"], s["exit_s"], s.get("outlived")) for s in r["stops"]}
            print(
                f"{k:3d} dom {r['domain']:3d} ready {r['ready']!s:5} {r['ready_s']:6.1f} s "
                f"shm {len(r['shm_before'])}->{len(r['shm_after'])} "
                f"(+{len(set(r['shm_after']) - set(r['shm_before']))}) {st}",
                flush=True,
            )
    finally:
        for hog in hogs:
            hog.terminate()
            hog.join()
        if not ns.keep:
            shutil.rmtree(work, ignore_errors=True)
        else:
            print(f"kept {work}")
    summary = {
        "layout": ns.layout,
        "cpu": ns.cpu,
        "hogs": ns.hogs if ns.cpu.endswith("busy0") else 0,
        "loop_cpu": ns.loop_cpu,
        "trials": len(rows),
        "not_ready": sum(not r["ready"] for r in rows),
        "outlived_sigint": sum(bool(s.get("outlived")) for r in rows for s in r["stops"]),
        "killed": sum(s["exit"] == -9 for r in rows for s in r["stops"]) if not ns.kill else None,
        "max_exit_s": max((s["exit_s"] for r in rows for s in r["stops"]), default=0.0),
        "rows": rows,
    }
    ready = sorted(r["ready_s"] for r in rows if r["ready"])
    placed = sorted({str(r["loop_cpus"]) for r in rows})
    summary["loop_cpus"] = placed
    summary["ready_s_median"] = ready[len(ready) // 2] if ready else None
    summary["ready_s_max"] = ready[-1] if ready else None
    print(
        "| layout | cpu | hogs | loop CPU | trials | not ready | ready s median / max "
        "| outlived SIGINT | SIGKILLed | max exit s |\n"
        f"| {ns.layout} | {ns.cpu} | {summary['hogs']} | {placed} "
        f"| {summary['trials']} | {summary['not_ready']} | {summary['ready_s_median']} / "
        f"{summary['ready_s_max']} | {summary['outlived_sigint']} | {summary['killed']} "
        f"| {summary['max_exit_s']:.2f} |"
    )
    hog_tag = f"_h{ns.hogs}" if ns.cpu.endswith("busy0") and ns.hogs != 1 else ""
    kill_tag = "_kill" if ns.kill else ""
    cpu_tag = "" if ns.loop_cpu is None else f"_cpu{ns.loop_cpu}"
    name = f"stop_trials_{ns.layout}_{ns.cpu}{hog_tag}{cpu_tag}{kill_tag}.json"
    out = ROOT / "results" / "bench" / name
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
