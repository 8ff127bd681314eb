"""What the live view costs a lockstep run: ``biped-run`` plain, with ``--foxglove`` and no viewer, and with
``--foxglove`` and a viewer, alternated in rounds.

    python bench/bench_live_view.py [--pairs 3] [--steps 6] [--port 8799] [--topics /biped/state /biped/markers]
                                    [--path recorder|bridge] [--json ros2_ws/out/live_view.json]

Each round (``--pairs``) runs the same walk three times, in random order: plain; with ``--foxglove PORT`` and
no client ("idle"); with ``--foxglove PORT`` and a real client (``websockets`` speaking the Foxglove protocol,
a thread of this process) subscribed to ``--topics`` (default ``/biped/state`` and ``/biped/markers``, what
the shipped Foxglove layout's 3D panel and plots need; ``all``: every advertised channel) and draining the
messages. ``--path`` says which live view is measured:

* ``recorder`` (the default; what ``biped-run --foxglove`` does when it records a bag): every run records a
  bag (into a temporary directory), and with ``--foxglove`` the recorder serves the live view itself
  (:class:`biped_bag.live_view.LiveFeed`): no process and no DDS reader is added.
* ``bridge``: every run ``--no-bag``, and ``--foxglove`` starts the separate bridge process
  (``python -m biped_bag.live_view``, subscribing on demand; what ``--foxglove --no-bag`` does).

So in both only the live view differs between the three runs of a round. The figures are, per round and
against that round's plain run (the runs of a round see about the same machine load), the ratio of the
loop's wall seconds per sim second (``RunSummary.wall_per_sim``, discovery excluded) and, steadier on a
shared machine, of the CPU seconds the whole run used (biped-run and every node, ``RUSAGE_CHILDREN``) per
sim second; then their medians over the rounds. The client is not counted. The JSON records the load
average before and after every run. On a shared machine the lockstep graph's own CPU per sim second moves
with the load (contention costs spinning and switching), so the bench also samples the CPU time of the
process that serves the view (``/proc``, every 0.2 s until it exits): the bridge's, as a share of the plain
run's CPU; or the recorder's, in every run, and what the live view adds to it (its CPU per sim second minus
the plain run's recorder's), as a share of the plain run's CPU. What it does not count: for the bridge, the
extra DDS send in the publishers for a subscribed topic (in the "client" run's total, not in the bridge's
share).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import resource
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_JSON = REPO / "ros2_ws" / "out" / "live_view.json"
SUBPROTOCOL = "foxglove.sdk.v1"


class Client(threading.Thread):
    """A Foxglove WebSocket client that subscribes to the channels of ``topics`` (None: every channel it is
    offered) and counts the messages."""

    def __init__(self, port: int, stop: threading.Event, topics: list[str] | None):
        super().__init__(daemon=True)
        self.port, self.stop, self.topics = port, stop, set(topics) if topics is not None else None
        self.messages, self.channels, self.error = 0, 0, None

    def run(self) -> None:
        try:
            asyncio.run(self._run())
        except Exception as exc:  # noqa: BLE001 - reported in the results
            self.error = repr(exc)

    async def _run(self) -> None:
        import websockets

        ws = None
        while ws is None and not self.stop.is_set():
            try:
                ws = await websockets.connect(f"ws://127.0.0.1:{self.port}", subprotocols=[SUBPROTOCOL], max_size=None)
            except OSError:
                await asyncio.sleep(0.2)
        if ws is None:
            return
        async with ws:
            while not self.stop.is_set():
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.5)
                except asyncio.TimeoutError:
                    continue
                except websockets.ConnectionClosed:
                    return
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg.get("op") == "advertise":
                        subs = [{"id": ch["id"], "channelId": ch["id"]} for ch in msg["channels"]
                                if self.topics is None or ch["topic"] in self.topics]
                        self.channels += len(subs)
                        if subs:
                            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                else:
                    self.messages += 1


_TICK = os.sysconf("SC_CLK_TCK")


def _children_matching(ppid: int, needle: str) -> list[int]:
    """Pids of the children of ``ppid`` whose command line contains ``needle``."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            if int(stat[stat.rindex(")") + 2:].split()[1]) != ppid:
                continue
            if needle in (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"):
                out.append(int(d.name))
        except (OSError, ValueError):
            continue
    return out


def _cpu_s(pid: int) -> float | None:
    """utime + stime of a live process, s (None once it is gone)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()
    return (int(fields[11]) + int(fields[12])) / _TICK


#: ``--path``: the module of the process that serves the live view (whose CPU is sampled).
VIEW_MODULES = {"recorder": "biped_bag.recorder", "bridge": "biped_bag.live_view"}


class ViewCpu(threading.Thread):
    """Samples the CPU time of biped-run's child running ``module`` every 0.2 s until it exits: its last
    sample is that process's own CPU (short by at most its last 0.2 s, the shutdown)."""

    def __init__(self, parent: int, stop: threading.Event, module: str):
        super().__init__(daemon=True)
        self.parent, self.stop, self.module, self.cpu_s = parent, stop, module, None

    def run(self) -> None:
        pid = None
        while not self.stop.is_set():
            if pid is None:
                found = _children_matching(self.parent, self.module)
                pid = found[0] if found else None
            if pid is not None:
                c = _cpu_s(pid)
                if c is None:
                    return
                self.cpu_s = c
            self.stop.wait(0.2)


#: The three configurations of a round: (name, live view on, client connected).
CONFIGS = (("plain", False, False), ("idle", True, False), ("client", True, True))


def one_run(steps: int, port: int | None, domain: int, topics: list[str] | None = None, client_on: bool = False,
            path: str = "recorder") -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        summary = Path(tmp) / "summary.json"
        bag = ["--bag", str(Path(tmp) / "bag")] if path == "recorder" else ["--no-bag"]
        argv = [sys.executable, "-m", "biped_ros.run_walking", "--steps", str(steps), *bag, "--summary", str(summary)]
        sampled = path == "recorder" or port is not None  # the recorder runs in every run, the bridge with --foxglove
        stop = threading.Event()
        client = None
        if port is not None:
            argv += ["--foxglove", str(port)]
            if client_on:
                client = Client(port, stop, topics)
                client.start()
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        load0 = os.getloadavg()[0]
        t0 = time.perf_counter()
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        for attempt in range(3):  # a run killed by a signal from outside (another session's cleanup) is run again
            proc = subprocess.Popen(argv, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            sampler = ViewCpu(proc.pid, threading.Event(), VIEW_MODULES[path])
            if sampled:
                sampler.start()
            stdout, stderr = proc.communicate(timeout=1800)
            sampler.stop.set()
            if sampled:
                sampler.join(5)
            r = subprocess.CompletedProcess(argv, proc.returncode, stdout, stderr)
            if r.returncode >= 0:
                break
            print(f"  (biped-run killed by signal {-r.returncode} from outside: run again)", flush=True)
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        total = time.perf_counter() - t0
        cpu = (ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)  # biped-run and every node it reaped
        stop.set()
        if client is not None:
            client.join(10)
        if r.returncode not in (0, 1):
            raise RuntimeError(f"biped-run failed ({r.returncode}):\n{r.stdout}\n{r.stderr}")
        s = json.loads(summary.read_text())
    out = {"foxglove": port is not None, "client": client is not None, "ticks": s["ticks"], "sim_time_s": s["sim_time"],
           "wall_time_s": s["wall_time"], "wall_per_sim": s["wall_time"] / s["sim_time"], "process_wall_s": total,
           "cpu_s": cpu, "cpu_per_sim": cpu / s["sim_time"], "load_avg_1min": [load0, os.getloadavg()[0]]}
    if sampled:
        out.update(view_process=VIEW_MODULES[path], view_cpu_s=sampler.cpu_s, view_cpu_per_sim=(sampler.cpu_s or 0.0) / s["sim_time"])
    if client is not None:
        out.update(client_messages=client.messages, client_channels=client.channels, client_error=client.error)
    return out


# --- --feed-cost: the recorder's per-message cost of the live view, in-process ---------------------------------

#: Messages written per configuration of ``--feed-cost`` (5 s of /biped/state at 1 kHz).
FEED_COST_MESSAGES = 5_000


def _client_process(port: int, topics: list[str], stop, got) -> None:
    """A :class:`Client` in a process of its own until ``stop`` is set; ``got.value`` = its message count."""
    done = threading.Event()
    client = Client(port, done, topics)
    client.start()
    stop.wait()
    done.set()
    client.join(5)
    got.value = client.messages


def feed_cost(n: int, repeats: int) -> dict:
    """CPU time of the recorder's executor thread per message (``time.thread_time``, so the load of other
    processes and the bag's own writer thread are not counted), for the 18-coordinate ``/biped/state``
    message written ``n`` times: to the bag writer alone (``BagWriter.write``, what the recorder without
    ``--foxglove`` calls), through a :class:`biped_bag.live_view.LiveFeed` nobody watches, and through one a
    real client (a :class:`Client` thread) is subscribed to. Also the whole process's CPU per message (the
    feed's sending thread and the server's threads; the client runs in a process of its own). Best of
    ``repeats`` each."""
    from biped_bag.live_view import FoxgloveSink, LiveFeed
    from biped_bag.writer import BagWriter
    from biped_core.layout import NQ, Stance
    from biped_ros.conversions import state_to_cdr, state_writer

    w = state_writer()
    payloads = [state_to_cdr(w, [0.001 * k] * (2 * NQ), Stance.LEFT, stamp_ns=k * 1_000_000) for k in range(64)]

    def run(tmp: Path, how: str) -> tuple[float, float]:
        bag = BagWriter(tmp / how)
        sink = feed = client = None
        stop = threading.Event()
        if how == "bag":
            key, write = bag.add_topic("/biped/state", "sensor_msgs/msg/JointState"), bag.write
        else:
            sink = FoxgloveSink(port=0, max_rate=0.0)
            feed = LiveFeed(bag, sink)
            key, write = feed.add_topic("/biped/state", "sensor_msgs/msg/JointState"), feed.write
            if how == "client":  # in a process of its own, so that its CPU is not counted
                import multiprocessing

                ctx = multiprocessing.get_context("spawn")
                stop, got = ctx.Event(), ctx.Value("l", 0)
                client = ctx.Process(target=_client_process, args=(sink.port, ["/biped/state"], stop, got), daemon=True)
                client.start()
                deadline = time.monotonic() + 30
                while key not in sink.watched:
                    if time.monotonic() > deadline:
                        raise RuntimeError("the client did not subscribe within 30 s")
                    time.sleep(0.01)
        period = 1e-3  # 1 kHz, the rate of the graph's topics: the sending thread works as often per message as in a run
        t0, c0, p0 = time.monotonic(), time.thread_time(), time.process_time()
        for k in range(n):
            write(key, k * 1_000_000, payloads[k % 64], None, k, None)
            lag = t0 + (k + 1) * period - time.monotonic()
            if lag > 0:
                time.sleep(lag)
        thread_s, process_s = time.thread_time() - c0, time.process_time() - p0
        if feed is not None:
            feed.close()
        stop.set()
        if client is not None:
            client.join(10)
        bag.close()
        return thread_s / n, process_s / n, (got.value if client is not None else 0)

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for how in ("bag", "idle", "client"):
            best = None
            for r in range(repeats):
                got = run(Path(tmp) / f"{r}", how)
                best = got if best is None or got[0] < best[0] else best
            out[how] = {"thread_us_per_message": best[0] * 1e6, "process_us_per_message": best[1] * 1e6,
                        "client_messages": best[2]}
            print(f"  {how:6s}: recorder thread {best[0] * 1e6:.2f} us per message, whole process {best[1] * 1e6:.2f} us"
                  + (f", the client got {best[2]} of {n}" if how == "client" else ""), flush=True)
    return out


def _spread(values: list[float]) -> dict:
    return {"median": statistics.median(values), "min": min(values), "max": max(values)}


def main(argv=None) -> int:
    from biped_core.provenance import run_meta

    ap = argparse.ArgumentParser(prog="bench/bench_live_view.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--pairs", type=int, default=3, help="rounds of the three runs (plain, idle live view, live view with a client) (3)")
    ap.add_argument("--steps", type=int, default=6, help="steps per run (6)")
    ap.add_argument("--port", type=int, default=8799, help="port of the live view (8799)")
    ap.add_argument("--topics", nargs="+", default=["/biped/state", "/biped/markers"], metavar="TOPIC",
                    help="topics the client subscribes to ('all': every channel; default /biped/state /biped/markers)")
    ap.add_argument("--path", choices=sorted(VIEW_MODULES), default="recorder",
                    help="which live view: 'recorder' (runs record a bag, the recorder serves the view; default) or "
                         "'bridge' (runs --no-bag, the separate bridge process serves it)")
    ap.add_argument("--feed-cost", action="store_true",
                    help=f"instead of walks: the recorder's CPU per message for the bag alone, with a live view nobody watches "
                         f"and with a client ({FEED_COST_MESSAGES} messages at 1 kHz each, in this process; see feed_cost)")
    ap.add_argument("--repeats", type=int, default=3, help="--feed-cost: runs per configuration, the best kept (3)")
    ap.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "34")), help="ROS_DOMAIN_ID ($ROS_DOMAIN_ID or 34)")
    ap.add_argument("--json", metavar="PATH", default=str(DEFAULT_JSON), help=f"results file ({DEFAULT_JSON.relative_to(REPO)})")
    args = ap.parse_args(argv)
    if args.pairs < 1 or args.steps < 1:
        ap.error("--pairs and --steps must be >= 1")
    topics = None if args.topics == ["all"] else args.topics
    rng = random.Random(0)
    load_start = os.getloadavg()
    if args.feed_cost:
        meta = run_meta(command=" ".join(["python", "bench/bench_live_view.py", *(argv if argv is not None else sys.argv[1:])]),
                        load_avg_start=load_start, messages=FEED_COST_MESSAGES, repeats=args.repeats)
        print(f"the recorder's CPU per /biped/state message, best of {args.repeats} (load {load_start[0]:.1f}):", flush=True)
        cost = feed_cost(FEED_COST_MESSAGES, args.repeats)
        for how in ("idle", "client"):
            cost[f"{how}_extra_thread_us"] = cost[how]["thread_us_per_message"] - cost["bag"]["thread_us_per_message"]
            cost[f"{how}_extra_process_us"] = cost[how]["process_us_per_message"] - cost["bag"]["process_us_per_message"]
            print(f"  {how}: + {cost[f'{how}_extra_thread_us']:.2f} us on the recorder's thread, "
                  f"+ {cost[f'{how}_extra_process_us']:.2f} us in the whole process per message", flush=True)
        doc = {"meta": {**meta, "load_avg_end": os.getloadavg()}, **cost}
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote {args.json}")
        return 0
    meta = run_meta(command=" ".join(["python", "bench/bench_live_view.py", *(argv if argv is not None else sys.argv[1:])]),
                    load_avg_start=load_start, steps=args.steps, client_topics=topics or "all", path=args.path)  # the code that runs: at the start
    rounds = []
    for i in range(args.pairs):
        order = list(CONFIGS)
        rng.shuffle(order)
        runs = {}
        for name, live, client_on in order:
            r = one_run(args.steps, args.port if live else None, args.domain, topics, client_on, args.path)
            runs[name] = r
            extra = f", client got {r['client_messages']} messages on {r['client_channels']} channels" if client_on else ""
            print(f"  round {i + 1}: {name:6s}: {r['wall_per_sim']:.2f} wall s, {r['cpu_per_sim']:.2f} CPU s per sim s "
                  f"(load {r['load_avg_1min'][0]:.1f}){extra}", flush=True)
        for name in ("idle", "client"):
            runs[f"{name}_ratio"] = runs[name]["wall_per_sim"] / runs["plain"]["wall_per_sim"]
            runs[f"{name}_cpu_ratio"] = runs[name]["cpu_per_sim"] / runs["plain"]["cpu_per_sim"]
            # the serving process's own CPU (bridge: all of it; recorder: what the view adds to it) against the
            # plain run's total: what the view costs whatever the load does to the graph
            base = runs["plain"]["view_cpu_per_sim"] if args.path == "recorder" else 0.0
            runs[f"{name}_view_cpu_share"] = (runs[name]["view_cpu_per_sim"] - base) / runs["plain"]["cpu_per_sim"]
        rounds.append(runs)
        print(f"  round {i + 1}: idle wall ratio {runs['idle_ratio']:.3f}, CPU {runs['idle_cpu_ratio']:.3f}, {args.path} "
              f"{runs['idle']['view_cpu_per_sim']:.3f} CPU s per sim s; client wall ratio {runs['client_ratio']:.3f}, "
              f"CPU {runs['client_cpu_ratio']:.3f}, {args.path} {runs['client']['view_cpu_per_sim']:.3f} CPU s per sim s"
              + (f" (plain: {runs['plain']['view_cpu_per_sim']:.3f})" if args.path == "recorder" else ""), flush=True)
    doc = {"meta": {**meta, "load_avg_end": os.getloadavg()}, "rounds": rounds}
    for key in ("idle_ratio", "idle_cpu_ratio", "idle_view_cpu_share", "client_ratio", "client_cpu_ratio", "client_view_cpu_share"):
        doc[key] = _spread([r[key] for r in rounds])
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(doc, indent=1) + "\n")
    print(f"live view, with / without, median of {len(rounds)} rounds (min..max), load average {load_start[0]:.1f} -> "
          f"{os.getloadavg()[0]:.1f}:")
    what = "the bridge's own CPU" if args.path == "bridge" else "what the view adds to the recorder's CPU"
    for name in ("idle", "client"):
        w, c, b = doc[f"{name}_ratio"], doc[f"{name}_cpu_ratio"], doc[f"{name}_view_cpu_share"]
        print(f"  {name:6s}: wall {w['median']:.3f} ({w['min']:.3f}..{w['max']:.3f}), CPU {c['median']:.3f} ({c['min']:.3f}..{c['max']:.3f}); "
              f"{what} {100 * b['median']:.1f} % of the plain run's ({100 * b['min']:.1f}..{100 * b['max']:.1f})")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
