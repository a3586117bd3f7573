"""Real-time figures of the rig: Case 1 in real time, plant and TCM as two processes.

    python bench/realtime.py                       # udp_multicast (private netns), vcan0 if native
    python bench/realtime.py --fifo 20             # the same with SCHED_FIFO 20 for both nodes
    python bench/realtime.py --fifo 20 --idle-poll # and the CPUs polling instead of idling (VM wake-ups)
    DCT_HIL_PLANT_CPU=0 DCT_HIL_TCM_CPU=0 python bench/realtime.py --fifo 20   # pinned
    python bench/realtime.py --where udp,uml       # also on vcan0 inside User-mode Linux (report only)
    python bench/realtime.py --scenario path.toml --where virtual

For each run: frame period error per message (send time minus the ideal absolute schedule:
median, p99, p99.9, max), overruns (and those longer than one physics step), skipped ticks, lost
frames (bus monitor), CPU per process, the machine's load average (sampled every second during
the run, on the host), and whether the shift table agrees with the lockstep run (10 %). The goals
of the issue are printed against the figures: p99 < 0.2 ms, p99.9 < 1 ms, no frame lost, no
overrun above one physics step -- on an otherwise idle machine, which a shared one is not: read
the load average beside them. udp_multicast runs only inside a private network namespace
(``unshare -n``), never on the machine's network. Results as JSON in --out.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hil.rig.buses import DEFAULT_UDP_GROUP, netns_argv, netns_available  # noqa: E402
from hil.testing.summary import run_summary  # noqa: E402
from hil.rig.realtime import shift_agreement  # noqa: E402
from hil.rig.rt_clock import LEAD_S  # noqa: E402
from hil.rig.runner import run_lockstep  # noqa: E402
from hil.rig.scenario import load_scenario  # noqa: E402
from plant.params import load_params  # noqa: E402

VCAN_RUN = Path(os.environ.get("DCT_HIL_SHARED") or ROOT.parent / "shared") / "tools" / "vcan-run"
GOALS = "goals: p99 < 0.2 ms, p99.9 < 1 ms, no frame lost, no overrun above one physics step (idle machine)"


class LoadSampler(threading.Thread):
    def __init__(self):
        super().__init__(daemon=True)
        self.samples = []
        self.stop = threading.Event()

    def run(self):
        while not self.stop.wait(1.0):
            self.samples.append(os.getloadavg()[0])

    def summary(self):
        s = self.samples or [os.getloadavg()[0]]
        return {"mean_1min": round(sum(s) / len(s), 2), "max_1min": round(max(s), 2), "n": len(s)}


def run_one(where: str, scenario: str, out: Path, fifo: int, idle_poll: bool, lead_ms: float | None = None) -> dict:
    argv = [sys.executable, "-m", "hil", "run", scenario, "--realtime", "--out", str(out)]
    if lead_ms is not None:
        argv += ["--lead-ms", str(lead_ms)]
    env = dict(os.environ)
    env["DCT_HIL_RT_PRIORITY"] = str(fifo)
    env["DCT_HIL_IDLE_POLL"] = "1" if idle_poll else "0"
    if where == "udp":
        argv = netns_argv(argv + ["--interface", "udp_multicast", "--channel", DEFAULT_UDP_GROUP])
    elif where == "vcan0":
        argv = argv + ["--interface", "socketcan", "--channel", "vcan0"]
    elif where == "uml":
        argv = [str(VCAN_RUN)] + argv + ["--interface", "socketcan", "--channel", "vcan0"]
    elif where == "virtual":
        argv = argv + ["--interface", "virtual", "--channel", "bench"]
    else:
        raise SystemExit(f"unknown --where {where}")
    load = LoadSampler()
    load_before = [round(x, 2) for x in os.getloadavg()]
    load.start()
    t = time.monotonic()
    r = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, env=env, timeout=900)
    wall = time.monotonic() - t
    load.stop.set()
    load.join()
    if r.returncode != 0:
        return {"where": where, "error": f"exit {r.returncode}", "stderr": r.stderr[-3000:]}
    s = json.loads((out / "summary.json").read_text())
    return {"where": where, "wall_s": round(wall, 1), "load_before": load_before, "load_during": load.summary(),
            "load_after": [round(x, 2) for x in os.getloadavg()], "summary": s}


def report(res: dict, ref_shifts) -> list[str]:
    where = res["where"]
    if "error" in res:
        return [f"== {where}: FAILED {res['error']}", res["stderr"]]
    s, rt = res["summary"], res["summary"]["realtime"]
    pe = rt["period_error_ms"]
    lines = [f"== {where}: {rt['interface']} {rt['channel']}, {rt['processes']} processes, TCM {rt['tcm']}; "
             f"host load average before {res['load_before']}, during {res['load_during']}, "
             f"after {res['load_after']}; sched {rt['sched']}"]
    lines.append(f"   all periodic messages: p50 {pe['p50']} ms, p99 {pe['p99']} ms, p99.9 {pe['p999']} ms, "
                 f"max {pe['max']} ms over {pe['n']} frames")
    lines.append(f"   {'message':21s} {'p50':>7s} {'p99':>7s} {'p99.9':>7s} {'max':>8s} {'late':>5s} {'lost':>5s}  measured by")
    for name, d in rt["per_message"].items():
        lost = rt["bus"].get(name, {}).get("lost")
        lines.append(f"   {name:21s} {d['p50']:7.3f} {d['p99']:7.3f} {d['p999']:7.3f} {d['max']:8.3f} "
                     f"{d['late'] if d['late'] is not None else '-':>5} {lost if lost is not None else '-':>5}  "
                     f"{d['measured_by']}")
    for node, t in rt["ticks"].items():
        lines.append(f"   {node}: {t['ticks']} ticks, overruns {t['overruns']} ({t['overruns_over_physics_step']} "
                     f"> one physics step), max overrun {t['overrun_max_ms']} ms, skipped ticks {t['skipped_ticks']} "
                     f"(worst {t['max_behind_ms']} ms behind), wake latency p99 {t['wake_latency_ms']['p99']} ms "
                     f"max {t['wake_latency_ms']['max']} ms, step p50 {t['step_ms']['p50']} ms max {t['step_ms']['max']} ms, "
                     f"descheduled max {t['descheduled_max_ms']} ms ({t['descheduled_over_timeout']} tick(s) over "
                     f"{rt['descheduled']['limit_ms']:.0f} ms: the machine, not the step)")
    lines.append(f"   lost frames {rt['lost_frames']} (send errors {rt['send_errors']}), late frames "
                 f"{rt['late_frames']}, CPU {rt['cpu_pct']} %, frame errors {s['frames']['errors']}")
    diff = shift_agreement(s["shifts"], ref_shifts)
    lines.append("   shifts: same sequence as lockstep, times within 10 %" if not diff else
                 "   shifts differ from lockstep: " + "; ".join(diff))
    met = {"p99 < 0.2 ms": pe["p99"] < 0.2, "p99.9 < 1 ms": pe["p999"] < 1.0, "no frame lost": rt["lost_frames"] == 0,
           "no overrun > one physics step": rt["overruns_over_physics_step"] == 0}
    lines.append("   goals: " + ", ".join(f"{k}: {'met' if v else 'NOT met'}" for k, v in met.items()))
    events = [e for e in rt["events"] if e["t_s"] >= 0]
    if events:
        lines.append(f"   events during the drive: {[(e['t_s'], e['node'], e['kind']) for e in events][:12]}")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--scenario", default="case1")
    ap.add_argument("--where", help="comma list of udp, vcan0, uml, virtual (default udp, and vcan0 where native)")
    ap.add_argument("--fifo", type=int, default=0, help="SCHED_FIFO priority of both nodes (0: SCHED_OTHER)")
    ap.add_argument("--lead-ms", type=float, default=None,
                    help=f"each node's step starts this long before its release (dct-hil run's default: {LEAD_S * 1e3:g} ms)")
    ap.add_argument("--idle-poll", action="store_true",
                    help="hold cpu_dma_latency at 0 in both nodes (CPUs poll instead of idling; burns the cores)")
    ap.add_argument("--out", default=str(ROOT / "runs" / "bench-realtime"))
    a = ap.parse_args(argv)
    where = a.where.split(",") if a.where else ["udp"] + (["vcan0"] if os.path.exists("/sys/class/net/vcan0") else [])
    if "udp" in where and netns_available():
        print(f"udp: skipped, {netns_available()}")
        where.remove("udp")
    ref = run_summary(run_lockstep(load_scenario(a.scenario)), load_params())
    print(f"real-time bench, scenario {a.scenario}, {os.cpu_count()} CPUs, SCHED_FIFO {a.fifo or 'off'}, "
          f"idle polling {'on' if a.idle_poll else 'off'}, CPU pinning plant {os.environ.get('DCT_HIL_PLANT_CPU', 'none')} "
          f"tcm {os.environ.get('DCT_HIL_TCM_CPU', 'none')}, lead {a.lead_ms if a.lead_ms is not None else LEAD_S * 1e3:g} ms; {GOALS}")
    out = Path(a.out)
    results = []
    for w in where:
        d = out / f"{w}-fifo{a.fifo}{'-poll' if a.idle_poll else ''}{f'-lead{a.lead_ms:g}' if a.lead_ms is not None else ''}"
        d.mkdir(parents=True, exist_ok=True)
        res = run_one(w, a.scenario, d, a.fifo, a.idle_poll, a.lead_ms)
        results.append(res)
        print("\n".join(report(res, ref["shifts"])), flush=True)
        if w == "uml":
            print("   (UML: one CPU, slow system calls: reported, not judged)")
    (out / f"results-fifo{a.fifo}{'-poll' if a.idle_poll else ''}.json").write_text(json.dumps(results, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
