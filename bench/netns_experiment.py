"""The prosthesis controller on its own "host": a network namespace linked to the simulator and the
human controller, in REALTIME mode, over a clean link, then with one-way delay and packet loss.

    python bench/netns_experiment.py [--steps 50] [--real-time-factor 0.25] [--delays-ms 0 1 2 5 10] [--losses-pct 1 5 20]
                                     [--perturb-deg-s -2] [--perturb-component torso_roll]
                                     [--gains ros2_ws/config/tuned.yaml] [--period 0.001]
                                     [--json ros2_ws/out/netns.json] [--markdown FILE] [--logs DIR]
    ./ros2_ws/netns_experiment.sh ...                # the same, after bootstrapping .venv (needs root)

Runs, one after the other (``biped-run --mode realtime --no-bag``; the walk starts at x*, so that the
link and the realtime hold are the only disturbance; ``--perturb-deg-s -2`` starts from the paper's
perturbation on the torso roll rate as the default run does, which is 94 % of the tuned walk's
measured basin radius, 2.125 deg/s, so little else may be added to it):

1. ``localhost``: all three nodes in the root namespace (the reference; localhost discovery);
2. ``veth``: the prosthesis controller in namespace NS (``ip netns add``), linked by a veth pair
   10.231.0.1/24 (root) -- 10.231.0.2/24 (NS): the kernel's clean link;
3. ``link D ms``: the same over a TAP pair relayed by ``bench/tap_netem.py`` with one-way delay D
   (both directions) and no loss, for each ``--delays-ms`` (D = 0 measures the relay itself);
4. ``link 0 ms, L % loss``: independent loss L per frame and direction, for each ``--losses-pct``,
   with the graph's reliable QoS and again with ``biped-run --best-effort`` (best-effort readers: a
   lost frame is skipped instead of retransmitted).

Pacing: on a 2-core machine the simulator alone needs ~1.1 ms of CPU per 1 kHz tick (measure, publish
seven topics, integrate), so at real time factor 1 it falls behind, applies commands tens of ms old
and the walk falls even with all nodes on localhost (the first run shows it). The runs are therefore
paced at ``--real-time-factor`` (default 0.25: one 1 ms tick per 4 ms of wall time) and each link
delay D (``--delays-ms``, in ms of SIM time, what the controllers see) is applied by the relay as D /
factor ms of wall time. Loss does not depend on the pacing.

Why a relay and not ``tc qdisc ... netem``: this kernel has ``# CONFIG_NET_SCH_NETEM is not set`` and
no module directory, so ``tc qdisc add dev X root netem delay 1ms`` fails with "Specified qdisc kind
is unknown" (checked at start and reported in the JSON).

DDS across the link (``biped-run --netns prosthesis_controller=NS``): every node gets
``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` and ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4`` (shared memory would
bypass the link); ``ROS_STATIC_PEERS=10.231.0.1;10.231.0.2`` (unicast discovery across the link), a
ROS_DOMAIN_ID of our own (``--domain``, default from the pid).

Measured per run: steps walked (and why it stopped), the realtime statistics the simulator prints
(wall seconds per simulated second, late ticks, command age p50/p90/p99/max per controller in ms of sim
time, ticks without a command), the controllers' safe/rejected ticks, the frames the link carried,
and convergence on the Poincare section (post-impact states of the summary): d_k = ||x_k - x*||,
s_k = ||x_{k+1} - x_k||, rho_s fitted as in ``bench/robustness.py`` (sampled rows: floor = median of the
last 10 s_k, factor 3, transient 2).

The namespace, the veth pair or the TAP relay are ALWAYS removed: after each run, on any exception,
on SIGINT/SIGTERM/SIGHUP, and at interpreter exit (the wrapper script adds a shell trap on top).
"""

from __future__ import annotations

import argparse
import atexit
import json
import os
import platform
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))
DEFAULT_JSON = REPO / "ros2_ws" / "out" / "netns.json"
TUNED_YAML = REPO / "ros2_ws" / "config" / "tuned.yaml"
ROOT_IP, NS_IP, PREFIX = "10.231.0.1", "10.231.0.2", 24
TAIL, TAIL_FLOOR_FACTOR, TRANSIENT = 10, 3.0, 2


class Interrupted(Exception):
    pass


def sh(*cmd, check=True, ns: str | None = None) -> subprocess.CompletedProcess:
    argv = (["ip", "netns", "exec", ns] if ns else []) + [str(c) for c in cmd]
    res = subprocess.run(argv, capture_output=True, text=True)
    if check and res.returncode != 0:
        raise RuntimeError(f"`{' '.join(argv)}` failed ({res.returncode}): {res.stderr.strip()}")
    return res


# --- the link --------------------------------------------------------------------------------------


class Link:
    """A namespace NS and its link to the root namespace; :meth:`teardown` is idempotent."""

    def __init__(self, ns: str, kind: str, delay_ms: float = 0.0, loss: float = 0.0, stats_path: str | None = None):
        self.ns, self.kind, self.delay_ms, self.loss = ns, kind, delay_ms, loss
        tag = str(os.getpid() % 10000)
        self.dev0, self.dev1 = f"bpr{tag}a", f"bpr{tag}b"
        self.relay = None
        self.stats_path = stats_path
        self.relay_stats = None
        self._up = False

    def setup(self) -> None:
        self._up = True
        sh("ip", "netns", "add", self.ns)
        sh("ip", "link", "set", "lo", "up", ns=self.ns)
        if self.kind == "veth":
            sh("ip", "link", "add", self.dev0, "type", "veth", "peer", "name", self.dev1, "netns", self.ns)
        else:
            self.relay = subprocess.Popen(
                preexec_fn=_die_with_parent,
                args=[sys.executable, str(REPO / "bench" / "tap_netem.py"), "--netns", self.ns, "--dev0", self.dev0,
                 "--dev1", self.dev1, "--delay-ms", str(self.delay_ms), "--loss", str(self.loss),
                 *(["--stats", self.stats_path] if self.stats_path else [])],
                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            line = self.relay.stdout.readline()
            if not line.startswith("ready"):
                raise RuntimeError(f"tap_netem did not start: {line.strip()} {self.relay.stdout.read()}")
            self.relay_line = line.strip()
        sh("ip", "addr", "add", f"{ROOT_IP}/{PREFIX}", "dev", self.dev0)
        sh("ip", "link", "set", self.dev0, "up")
        sh("ip", "addr", "add", f"{NS_IP}/{PREFIX}", "dev", self.dev1, ns=self.ns)
        sh("ip", "link", "set", self.dev1, "up", ns=self.ns)
        sh("ip", "route", "add", "default", "dev", self.dev1, ns=self.ns)  # multicast discovery has a way out

    def counters(self) -> dict:
        base = Path("/sys/class/net") / self.dev0 / "statistics"
        try:
            return {k: int((base / k).read_text()) for k in ("rx_packets", "tx_packets", "rx_bytes", "tx_bytes")}
        except OSError:
            return {}

    def teardown(self) -> None:
        if not self._up:
            return
        self._up = False
        if self.relay is not None and self.relay.poll() is None:
            self.relay.send_signal(signal.SIGTERM)
            try:
                out, _ = self.relay.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                self.relay.kill()
                out, _ = self.relay.communicate()
            for line in out.splitlines():
                if line.startswith("tap_netem: "):
                    self.relay_stats = json.loads(line[len("tap_netem: "):])
        sh("ip", "link", "del", self.dev0, check=False)  # a veth takes its peer with it
        sh("ip", "netns", "del", self.ns, check=False)


_LIVE: list[Link] = []


def _die_with_parent():
    """In the relay, between fork and exec: SIGTERM when this script dies (even by SIGKILL), so no relay
    is left holding the TAP devices."""
    import ctypes

    ctypes.CDLL("libc.so.6").prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG


def _teardown_all() -> None:
    while _LIVE:
        _LIVE.pop().teardown()


def _on_signal(signum, _frame):
    raise Interrupted(signal.Signals(signum).name)


# --- one run ---------------------------------------------------------------------------------------


def netem_available() -> dict:
    """Whether ``tc qdisc ... netem`` works here (on a throwaway veth), with the error when not."""
    probe = f"bpq{os.getpid() % 10000}"
    out = {"tc": bool(subprocess.run(["which", "tc"], capture_output=True).returncode == 0)}
    try:
        sh("ip", "link", "add", probe, "type", "veth", "peer", "name", probe + "p")
        res = sh("tc", "qdisc", "add", "dev", probe, "root", "netem", "delay", "1ms", check=False)
        out.update(netem=res.returncode == 0, error=res.stderr.strip())
    except RuntimeError as err:
        out.update(netem=False, error=str(err))
    finally:
        sh("ip", "link", "del", probe, check=False)
    try:
        cfg = subprocess.run(["sh", "-c", "zcat /proc/config.gz | grep NET_SCH_NETEM"], capture_output=True, text=True).stdout.strip()
        out["kernel_config"] = cfg
    except OSError:
        pass
    return out


def section_metrics(summary: dict, x_star: np.ndarray) -> dict:
    from biped_core.perturbations import stride_differences
    from biped_core.stride_analysis import fit_contraction

    from biped_ros.summary import RunSummary

    x0 = RunSummary(**summary).start_state  # the perturbed start, not the reference x*
    states = [x0] + [np.asarray(i["x_plus"], float) for i in summary["impacts"] if i["stance"] == "left"]
    states = np.array(states)
    d = np.linalg.norm(states - x_star, axis=1)
    s = stride_differences(states)
    out = {"deviation": d.tolist(), "stride_difference": s.tolist(), "final_deviation": float(d[-1]),
           "final_stride_difference_median": float(np.median(s[-TAIL:])) if s.size else None}
    if s.size >= TAIL:
        floor = float(np.median(s[-TAIL:]))
        fit = fit_contraction(s, np.full(s.shape, floor), transient=TRANSIENT, floor_factor=TAIL_FLOOR_FACTOR)
        out["fit_s"] = fit.as_dict()
        out["rate"] = fit.rate
    else:
        out["fit_s"], out["rate"] = None, None
    return out


def run_once(label: str, args, link: Link | None, logs: Path, domain: int, x_star, rtf: float, best_effort: bool = False) -> dict:
    logdir = logs / label.replace(" ", "_").replace("%", "pct").replace(",", "")
    logdir.mkdir(parents=True, exist_ok=True)
    summary_path = logdir / "summary.json"
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
    cmd = [sys.executable, "-m", "biped_ros.run_walking", "--mode", "realtime", "--no-bag", "--steps", str(args.steps),
           "--gains", str(args.gains), "--period", str(args.period), "--summary", str(summary_path),
           "--real-time-factor", repr(float(rtf)), *(["--best-effort"] if best_effort else []),
           "--log-dir", str(logdir), "--startup-timeout", "90",
           "--perturb-deg-s", str(args.perturb_deg_s), "--perturb-component", args.perturb_component]
    if link is not None:
        env["ROS_STATIC_PEERS"] = f"{ROOT_IP};{NS_IP}"
        cmd += ["--netns", f"prosthesis_controller={link.ns}"]
    before = link.counters() if link else {}
    t0 = time.monotonic()
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=REPO, timeout=args.steps * 10 + 300)
    wall = time.monotonic() - t0
    after = link.counters() if link else {}
    (logdir / "biped-run.out").write_text(res.stdout + "\n--- stderr ---\n" + res.stderr)
    row = {"label": label, "link": link.kind if link else "localhost", "delay_ms": link.delay_ms if link else 0.0,
           "loss": link.loss if link else 0.0, "exit_code": res.returncode, "wall_s": wall, "logs": str(logdir)}
    if summary_path.is_file():
        sm = json.loads(summary_path.read_text())
        row.update({k: sm[k] for k in ("status", "reason", "steps_walked", "steps_requested", "ticks", "sim_time", "wall_time",
                                       "command_age_ms", "ticks_without_command", "late_ticks", "tick_compute")})
        row["wall_per_sim"] = sm["wall_time"] / sm["sim_time"] if sm["sim_time"] else None
        row.update(section_metrics(sm, x_star))
    else:
        row.update(status="no summary", reason=res.stderr.strip().splitlines()[-1] if res.stderr.strip() else "", steps_walked=0)
    for node in ("human_controller", "prosthesis_controller"):
        p = logdir / f"{node}.stats.json"
        if p.is_file():
            st = json.loads(p.read_text())
            row[node] = {k: st.get(k) for k in ("answered", "safe_ticks", "rejected", "stale_events", "controller_failures")}
    if before and after:
        row["link_packets"] = {"root_to_ns": after["tx_packets"] - before["tx_packets"], "ns_to_root": after["rx_packets"] - before["rx_packets"]}
    return row


def _f(v, fmt=".2f"):
    return "—" if v is None else format(v, fmt)


def markdown(rows: list[dict], steps: int) -> str:
    out = [f"| link (delay in sim time) | real time factor | steps of {steps} | wall s / sim s | late ticks | prosthesis cmd age p50 / p99 / max (ms) | "
           "human cmd age p50 / p99 (ms) | prosthesis safe ticks | rho_s | d_K | relay lateness p99 (wall ms) |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        age = r.get("command_age_ms", {})
        pa, ha = age.get("prosthesis", {}), age.get("human", {})
        steps_cell = f"{r.get('steps_walked', 0)}" if r.get("status") == "completed" else f"**{r.get('steps_walked', 0)}** ({r.get('status')})"
        relay = r.get("relay") or {}
        late = [relay.get(k, {}).get("late_ms", {}).get("p99") for k in ("root->ns", "ns->root")] if relay else []
        late = [v for v in late if v is not None]
        pst = r.get("prosthesis_controller") or {}
        out.append("| " + " | ".join([
            r["label"], _f(r.get("real_time_factor"), "g"), steps_cell, _f(r.get("wall_per_sim")), str(r.get("late_ticks", "—")),
            f"{_f(pa.get('p50'))} / {_f(pa.get('p99'))} / {_f(pa.get('max'))}" if pa.get("n") else "—",
            f"{_f(ha.get('p50'))} / {_f(ha.get('p99'))}" if ha.get("n") else "—",
            str(pst.get("safe_ticks", "—")), _f(r.get("rate")), _f(r.get("final_deviation"), ".1e"),
            _f(max(late)) if late else "—",
        ]) + " |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/netns_experiment.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--gains", default=str(TUNED_YAML))
    ap.add_argument("--period", type=float, default=1e-3)
    ap.add_argument("--perturb-deg-s", type=float, default=0.0,
                    help="initial perturbation, as biped-run (0: start at x*; -2: the paper's)")
    ap.add_argument("--perturb-component", default="torso_roll", help="as biped-run (torso_roll)")
    ap.add_argument("--real-time-factor", type=float, default=0.25,
                    help="sim s per wall s of the runs (0.25); the delays are scaled so that the controllers see them in sim time")
    ap.add_argument("--no-rtf1-reference", action="store_true",
                    help="skip the all-localhost run at real time factor 1 (on a 2-core machine: the simulator cannot hold 1 kHz)")
    ap.add_argument("--delays-ms", type=float, nargs="*", default=[0.0, 1.0, 2.0, 5.0, 10.0],
                    help="one-way link delays, ms of SIM time (the relay holds each frame delay / real_time_factor ms of wall time)")
    ap.add_argument("--losses-pct", type=float, nargs="*", default=[1.0, 5.0, 20.0],
                    help="independent loss per frame and direction, %%, with reliable QoS (the default) and again with --best-effort")
    ap.add_argument("--no-best-effort", action="store_true", help="skip the best-effort repetitions of the loss runs")
    ap.add_argument("--no-localhost", action="store_true", help="skip the all-localhost reference run")
    ap.add_argument("--no-veth", action="store_true", help="skip the clean veth run")
    ap.add_argument("--domain", type=int, default=60 + os.getpid() % 40, help="ROS_DOMAIN_ID (60..99 from the pid)")
    ap.add_argument("--json", default=str(DEFAULT_JSON))
    ap.add_argument("--markdown")
    ap.add_argument("--logs", default=str(REPO / "ros2_ws" / "out" / "netns_logs"))
    args = ap.parse_args(argv)
    if os.geteuid() != 0:
        print("netns_experiment: needs root (ip netns, veth, TAP devices)", file=sys.stderr)
        return 2
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _on_signal)
    atexit.register(_teardown_all)

    from biped_core.gait import Gait

    x_star = Gait.load().x_star
    ns = f"biped_pros_{os.getpid()}"
    logs = Path(args.logs)
    probe = netem_available()
    print(f"netns_experiment: tc netem: {'available' if probe.get('netem') else 'NOT available: ' + probe.get('error', '')} "
          f"({probe.get('kernel_config', '')}); delays and losses come from bench/tap_netem.py", flush=True)
    rtf = float(args.real_time_factor)
    if not 0.0 < rtf <= 1.0:
        print(f"netns_experiment: --real-time-factor must be in (0, 1], got {rtf}", file=sys.stderr)
        return 2
    plan = []  # (label, link spec or None, real time factor, best effort); a spec's delay is in ms of WALL time
    if not args.no_rtf1_reference and rtf != 1.0:
        plan.append(("localhost, real time factor 1", None, 1.0, False))
    if not args.no_localhost:
        plan.append(("localhost", None, rtf, False))
    if not args.no_veth:
        plan.append(("veth (kernel)", ("veth", 0.0, 0.0), rtf, False))
    for d in args.delays_ms:
        plan.append((f"relay {d:g} ms" + (f" ({d / rtf:g} ms wall)" if d and rtf != 1.0 else ""), ("relay", d / rtf, 0.0), rtf, False))
    for l in args.losses_pct:
        plan.append((f"relay 0 ms, {l:g} % loss", ("relay", 0.0, l / 100), rtf, False))
    if not args.no_best_effort:
        for l in args.losses_pct:
            plan.append((f"relay 0 ms, {l:g} % loss, best effort", ("relay", 0.0, l / 100), rtf, True))
    rows = []
    t_all = time.monotonic()
    try:
        for label, spec, run_rtf, best_effort in plan:
            link = None
            if spec is not None:
                kind, d, l = spec
                stats = str(logs / f"relay_{d:g}ms_{l:g}.json") if kind == "relay" else None
                logs.mkdir(parents=True, exist_ok=True)
                link = Link(ns, kind, d, l, stats)
                _LIVE.append(link)
                link.setup()
            try:
                print(f"netns_experiment: {label} ...", flush=True)
                row = run_once(label, args, link, logs, args.domain, x_star, run_rtf, best_effort)
                row["best_effort"] = best_effort
                row["real_time_factor"] = run_rtf
                row["delay_sim_ms"] = (link.delay_ms * run_rtf) if link is not None else 0.0
            finally:
                if link is not None:
                    link.teardown()
                    _LIVE.remove(link)
                    row_relay = link.relay_stats
            if link is not None and link.kind == "relay":
                row["relay"] = row_relay
            rows.append(row)
            age = row.get("command_age_ms", {}).get("prosthesis", {})
            print(f"  -> {row.get('status')}: {row.get('steps_walked')} steps, wall/sim {_f(row.get('wall_per_sim'))}, "
                  f"prosthesis command age p50 {_f(age.get('p50'))} p99 {_f(age.get('p99'))} ms, rho_s {_f(row.get('rate'))}, "
                  f"d_K {_f(row.get('final_deviation'), '.1e')} ({row['wall_s']:.0f} s)", flush=True)
    except Interrupted as sig:
        print(f"netns_experiment: {sig} received; tearing down", file=sys.stderr)
        _teardown_all()
        return 130
    finally:
        _teardown_all()
    left = sh("ip", "netns", "list").stdout
    assert ns not in left, f"namespace {ns} still exists"
    table = markdown(rows, args.steps)
    print(table)
    total = time.monotonic() - t_all
    print(f"netns_experiment: {len(rows)} runs in {total:.0f} s")
    doc = {"meta": {"command": " ".join(["python", "bench/netns_experiment.py", *(argv if argv is not None else sys.argv[1:])]),
                    "host": platform.node(), "cpus": os.cpu_count(), "load_avg_at_end": os.getloadavg(),
                    "netem_probe": probe, "domain": args.domain, "wall_s": total, "steps": args.steps,
                    "gains": os.path.relpath(args.gains, REPO), "period": args.period, "real_time_factor": rtf,
                    "perturb_deg_s": args.perturb_deg_s, "perturb_component": args.perturb_component},
           "runs": rows, "markdown": table}
    from results_io import write_results

    write_results("netns_experiment", doc, args.json, args.markdown, table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
