"""What the live view costs a lockstep run: ``biped-run`` with and without ``--foxglove``, alternated in pairs.

    python bench/bench_live_view.py [--pairs 3] [--steps 6] [--port 8799] [--json ros2_ws/out/live_view.json]

Each pair runs the same walk twice, in random order: once plain, once with ``--foxglove PORT`` and a real
client connected (``websockets`` speaking the Foxglove protocol: it subscribes to every advertised channel
and drains the messages, as a Foxglove window would). The figure is the ratio of the loop's wall seconds
per sim second (``RunSummary.wall_per_sim``, discovery excluded) with / without, per pair (the two runs of a
pair see about the same machine load), and its median; and, steadier on a shared machine, the ratio of the
CPU seconds the whole run used (biped-run and every node, ``RUSAGE_CHILDREN``) per sim second: the work the
bridge adds, whatever the other load. The client (a thread of this process) is not counted. ``--no-bag`` in
both, so only the live view differs.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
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
    """A Foxglove WebSocket client that subscribes to every channel it is offered and counts the messages."""

    def __init__(self, port: int, stop: threading.Event):
        super().__init__(daemon=True)
        self.port, self.stop, self.messages, self.channels, self.error = port, stop, 0, 0, None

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
                        subs = [{"id": ch["id"], "channelId": ch["id"]} for ch in msg["channels"]]
                        self.channels += len(subs)
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                else:
                    self.messages += 1


def one_run(steps: int, port: int | None, domain: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        summary = Path(tmp) / "summary.json"
        argv = [sys.executable, "-m", "biped_ros.run_walking", "--steps", str(steps), "--no-bag", "--summary", str(summary)]
        stop = threading.Event()
        client = None
        if port is not None:
            argv += ["--foxglove", str(port)]
            client = Client(port, stop)
            client.start()
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        t0 = time.perf_counter()
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        r = subprocess.run(argv, cwd=REPO, env=env, capture_output=True, text=True, timeout=1800)
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        total = time.perf_counter() - t0
        cpu = (ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)  # biped-run and every node it reaped
        stop.set()
        if client is not None:
            client.join(10)
        if r.returncode not in (0, 1):
            raise RuntimeError(f"biped-run failed ({r.returncode}):\n{r.stdout}\n{r.stderr}")
        s = json.loads(summary.read_text())
    out = {"foxglove": port is not None, "ticks": s["ticks"], "sim_time_s": s["sim_time"], "wall_time_s": s["wall_time"],
           "wall_per_sim": s["wall_time"] / s["sim_time"], "process_wall_s": total, "cpu_s": cpu,
           "cpu_per_sim": cpu / s["sim_time"]}
    if client is not None:
        out.update(client_messages=client.messages, client_channels=client.channels, client_error=client.error)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/bench_live_view.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--pairs", type=int, default=3, help="pairs of runs, with and without the live view (3)")
    ap.add_argument("--steps", type=int, default=6, help="steps per run (6)")
    ap.add_argument("--port", type=int, default=8799, help="port of the live view (8799)")
    ap.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "34")), help="ROS_DOMAIN_ID ($ROS_DOMAIN_ID or 34)")
    ap.add_argument("--json", metavar="PATH", default=str(DEFAULT_JSON), help=f"results file ({DEFAULT_JSON.relative_to(REPO)})")
    args = ap.parse_args(argv)
    rng = random.Random(0)
    pairs = []
    for i in range(args.pairs):
        order = [None, args.port]
        rng.shuffle(order)
        runs = {}
        for port in order:
            r = one_run(args.steps, port, args.domain)
            runs["with" if port else "without"] = r
            extra = f", client got {r['client_messages']} messages on {r['client_channels']} channels" if port else ""
            print(f"  pair {i + 1}: {'with' if port else 'without'} live view: {r['wall_per_sim']:.2f} wall s per sim s{extra}", flush=True)
        runs["ratio"] = runs["with"]["wall_per_sim"] / runs["without"]["wall_per_sim"]
        runs["cpu_ratio"] = runs["with"]["cpu_per_sim"] / runs["without"]["cpu_per_sim"]
        pairs.append(runs)
        print(f"  pair {i + 1}: wall ratio {runs['ratio']:.3f}, CPU ratio {runs['cpu_ratio']:.3f} "
              f"({runs['without']['cpu_per_sim']:.2f} -> {runs['with']['cpu_per_sim']:.2f} CPU s per sim s)", flush=True)
    ratios = [p["ratio"] for p in pairs]
    cpu_ratios = [p["cpu_ratio"] for p in pairs]
    doc = {"meta": {"command": " ".join(["python", "bench/bench_live_view.py", *(argv if argv is not None else sys.argv[1:])]),
                    "git_commit": subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip(),
                    "host": platform.node(), "cpus": os.cpu_count(), "load_avg": os.getloadavg(), "steps": args.steps},
           "pairs": pairs, "ratio_median": statistics.median(ratios), "ratio_min": min(ratios), "ratio_max": max(ratios),
           "cpu_ratio_median": statistics.median(cpu_ratios)}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(doc, indent=1))
    print(f"live view: wall s per sim s with / without = {statistics.median(ratios):.3f} (median of {len(ratios)} pairs; "
          f"{min(ratios):.3f}..{max(ratios):.3f}); CPU s per sim s with / without = {statistics.median(cpu_ratios):.3f}; "
          f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
