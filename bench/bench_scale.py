"""Scale benchmark: the generic BMI tuner on planted problems at the follow-ups' sizes.

    python bench/bench_scale.py [--sizes 28:275 36:325] [--seeds 0] [--variants default bmi_target bmi_only]
        [--bmi-time-limit S] [--compare-sdp 18:312 28:275] [--json bench/results/scale.json] [--markdown PAGE.md]
    python bench/bench_scale.py --render bench/results/scale.json --markdown docs/results/scale.md

Each problem is a random decentralized static-output-feedback loop A(xi) = A0 + B K(xi) C with a
planted stabilizing xi* (:func:`bmi_tuner.examples.planted_sof`): two local controllers whose gain
blocks (m_i outputs x r_i measurements) give p = sum m_i r_i parameters, started from xi0 with
rho(A(xi0)) = rho0 > 1. The sizes are the follow-ups' (issue 14 item 4): the multi-contact humanoid
(n = 28 states, p = 275) and dynamic output controllers (n = 36, p = 325).

For every problem the bench prints one line per BMI (rho, mu, ||dxi||, inner SDPs, wall time and the
part inside the conic solver), then the total, and writes everything to a JSON document stamped with
the commit, the machine and its load average (timings on a shared machine vary: read the SDP share,
measured in the same run, and the CPU time, rather than absolute seconds). ``--compare-sdp`` also sets
up and solves one SDP per given size with the cvxpy reference and the direct conic form in the same
process. Asserts nothing; the goal (rho below the variant's target in <= 2 minutes) is printed per run
and in the table (exit status 1 if a run missed it).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

#: The follow-ups' sizes, n:p -> blocks ((m_1, r_1), (m_2, r_2)) of K with sum m_i r_i = p.
SIZES = {
    (28, 275): ((5, 28), (5, 27)),
    (36, 325): ((5, 33), (5, 32)),
}
#: Wall-time goal of one tuning (issue 14 item 4), s.
GOAL_S = 120.0


def blocks_for(n: int, p: int):
    """Two gain blocks of 5 outputs each whose sizes add up to p (p must be a multiple of 5 here)."""
    if (n, p) in SIZES:
        return SIZES[(n, p)]
    if p % 5:
        raise SystemExit(f"bench_scale: p = {p} is not a multiple of 5; give one of {sorted(SIZES)} or a multiple of 5")
    r = p // 5
    return ((5, (r + 1) // 2), (5, r // 2))


#: Variants run for every problem: the tuner's defaults (phase 0, the nonsmooth descent on the linearized
#: radius, then BMIs; on these affine problems phase 0 alone usually reaches the default target 0.999, so
#: no SDP is solved), the defaults with target 0.8 (phase 0 stops at rho 0.999, the BMIs' phase 2 does the
#: rest: the SDPs at this size doing the work), and the paper's BMI alone (``phase0=False``).
VARIANTS = {"default": {}, "bmi_target": {"target": 0.8}, "bmi_only": {"phase0": False}}


def run_one(n: int, p: int, seed: int, rho0: float, max_iter: int, time_limit: float, bmi_time_limit,
            variant: str = "default") -> dict:
    from bmi_tuner import tune
    from bmi_tuner.examples import planted_sof
    from bmi_tuner.linalg import spectral_radius

    t0 = time.perf_counter()
    prob = planted_sof(n, blocks_for(n, p), rho0=rho0, seed=seed)
    build_s = time.perf_counter() - t0
    assert prob.p == p and prob.n == n, (prob.n, prob.p)
    print(f"== n = {n}, p = {p}, seed {seed}, {variant}: rho(xi0) = {prob.rho0:.4f}, rho(xi*) = {prob.rho_star:.4f} "
          f"(problem built in {build_s:.1f} s)", flush=True)

    def line(r):
        print(f"  BMI {r.iteration}: rho {r.rho_start:.4f} -> {r.rho:.4f}, mu {r.mu:.3g}, ||dxi|| {r.step_norm:.3g}, "
              f"{r.inner_iterations} SDPs, {r.seconds:.2f} s (solver {r.sdp_seconds:.2f} s), {r.bmi_status}", flush=True)

    t0, c0 = time.perf_counter(), time.process_time()
    res = tune(prob.jacobian, prob.sensitivity, prob.xi0, max_iter=max_iter, time_limit=time_limit,
               bmi_time_limit=bmi_time_limit, progress=line, **VARIANTS[variant])
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    n_sdp = sum(r.inner_iterations for r in res.history)
    sdp_s = sum(r.sdp_seconds for r in res.history)
    bmi_s = [r.seconds for r in res.history]
    rho = spectral_radius(prob.jacobian(res.xi))
    met = wall <= GOAL_S and rho < res.target
    print(f"  {res.status}: rho {prob.rho0:.4f} -> {rho:.4f} in {res.iterations} BMIs, {wall:.1f} s "
          f"({np.mean(bmi_s) if bmi_s else 0:.1f} s per BMI, {n_sdp} SDPs, {sdp_s / max(n_sdp, 1):.2f} s per SDP, "
          f"{sdp_s / max(wall, 1e-9):.0%} in the solver, one-off SDP setup {res.setup_seconds:.2f} s; CPU {cpu:.1f} s); "
          f"goal (rho < target {res.target:g} in <= {GOAL_S:.0f} s): {'met' if met else 'NOT met'}", flush=True)
    return {
        "n": n, "p": p, "seed": seed, "variant": variant, "blocks": [list(b) for b in blocks_for(n, p)],
        "rho0": prob.rho0, "rho_star": prob.rho_star, "rho_final": rho, "status": res.status, "message": res.message,
        "iterations": res.iterations, "wall_s": wall, "cpu_s": cpu, "build_s": build_s, "sdp_s": sdp_s, "n_sdp": n_sdp,
        "setup_s": res.setup_seconds, "bmi_time_limit": bmi_time_limit,
        "seconds_per_bmi": bmi_s, "sdp_seconds_per_bmi": [r.sdp_seconds for r in res.history],
        "inner_per_bmi": [r.inner_iterations for r in res.history],
        "target": res.target, "goal_met": bool(met),
    }


def compare_sdp(n: int, p: int, seed: int = 0) -> dict:
    """One linearized SDP of size (n, p) (random factor, sensitivities and point, as in
    tests/bmi_tuner/test_sdp_direct.py) set up and solved with SCS both ways, in this process: the cvxpy
    reference (construction, DPP canonicalization, solve) and the direct conic form (pattern, solve)."""
    from bmi_tuner._sdp import CvxpyLinearizedSDP, LinearizedSDP
    from bmi_tuner.linalg import best_mu_cyclic, lyapunov_start_cyclic

    rng = np.random.default_rng(seed)
    F = [rng.normal(size=(n, n)) / np.sqrt(n) * 1.1]
    S = [rng.normal(size=(p, n, n)) / np.sqrt(n * p)]
    W, _ = lyapunov_start_cyclic(F, 1e4)
    d0 = 0.05 * rng.normal(size=p)
    mu0 = best_mu_cyclic([F[0] + np.tensordot(d0, S[0], axes=1)], W)
    kw = dict(r_dxi=0.3, r_W=0.5, w_mu=1.0, w_eta=0.05, mu_lb=mu0 - 10.0)
    out = {"n": n, "p": p}
    for name, cls in (("direct", LinearizedSDP), ("cvxpy", CvxpyLinearizedSDP)):
        t0, c0 = time.perf_counter(), time.process_time()
        sdp = cls(n, p, 1e-7)
        sdp.set_outer(F, S)
        sdp.set_point(d0, W, mu0, **kw)
        sdp.compile("SCS")
        setup, setup_cpu = time.perf_counter() - t0, time.process_time() - c0
        c1 = time.process_time()
        sol = sdp.solve("SCS")
        out[name] = {"setup_s": setup, "setup_cpu_s": setup_cpu, "solve_s": sol.seconds, "solve_cpu_s": time.process_time() - c1,
                     "status": sol.status, "objective": sol.objective}
        print(f"  SDP n = {n}, p = {p}, {name}: setup {setup:.2f} s (CPU {setup_cpu:.2f} s), first SCS solve {sol.seconds:.2f} s "
              f"(CPU {out[name]['solve_cpu_s']:.2f} s), {sol.status}, objective {sol.objective:.6g}", flush=True)
    return out


def render(doc: dict) -> str:
    """The results page (markdown) of a bench JSON document: stamp, then one row per tuning."""
    m = doc["machine"]
    la = m["load_average"]
    head = [f"# Scale benchmark (`bench/bench_scale.py`)", "",
            f"Generated from the bench's JSON by `python bench/bench_scale.py --render JSON --markdown MD`; run: "
            f"`{doc.get('command', 'python bench/bench_scale.py')}`, commit {doc['commit'][:12]}"
            f"{' (uncommitted changes)' if doc.get('dirty') else ''}, {m['processor']} with {m['cores']} cores, load average "
            f"{la[0]:.1f} {la[1]:.1f} {la[2]:.1f} at the start (a shared machine: CPU s is what the run would take with "
            f"a core to itself). Goal: rho < target within {doc['goal_s']:.0f} s wall.", ""]
    rows = ["| n | p | seed | variant | target | status | rho0 -> rho | BMIs | SDPs | s per BMI | s per SDP | total s | CPU s | solver share | goal |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    rows += [f"| {r['n']} | {r['p']} | {r['seed']} | {r['variant']} | {r.get('target', 0.999):g} | {r['status']} | {r['rho0']:.3f} -> {r['rho_final']:.3f} | "
             f"{r['iterations']} | {r['n_sdp']} | {np.mean(r['seconds_per_bmi']) if r['seconds_per_bmi'] else 0:.1f} | "
             f"{r['sdp_s'] / max(r['n_sdp'], 1):.2f} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | "
             f"{r['sdp_s'] / max(r['wall_s'], 1e-9):.0%} | {'met' if r['goal_met'] else 'not met'} |" for r in doc["runs"]]
    if doc.get("sdp_setup"):
        rows += ["", "One SDP set up and solved both ways in the same process (random data of the size; SCS):", "",
                 "| n | p | cvxpy setup s (CPU) | direct setup s (CPU) | cvxpy solve s | direct solve s | objectives |",
                 "|---|---|---|---|---|---|---|"]
        rows += [f"| {c['n']} | {c['p']} | {c['cvxpy']['setup_s']:.2f} ({c['cvxpy']['setup_cpu_s']:.2f}) | "
                 f"{c['direct']['setup_s']:.3f} ({c['direct']['setup_cpu_s']:.3f}) | {c['cvxpy']['solve_s']:.2f} | "
                 f"{c['direct']['solve_s']:.2f} | {c['cvxpy']['objective']:.6g} / {c['direct']['objective']:.6g} |" for c in doc["sdp_setup"]]
    return "\n".join(head + rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", nargs="+", default=[f"{n}:{p}" for n, p in SIZES], help="n:p pairs (default 28:275 36:325)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--variants", nargs="+", choices=sorted(VARIANTS), default=list(VARIANTS))
    ap.add_argument("--rho0", type=float, default=1.5, help="spectral radius at the start")
    ap.add_argument("--max-iter", type=int, default=30)
    ap.add_argument("--time-limit", type=float, default=2 * GOAL_S, help="cap of one tuning, s")
    ap.add_argument("--bmi-time-limit", type=float, default=None,
                    help="cap of one BMI's rounds, s (default none: deterministic iterates on a shared machine; the tuner's "
                         "own default is 5 s)")
    ap.add_argument("--json", default=str(REPO / "bench" / "results" / "scale.json"))
    ap.add_argument("--compare-sdp", nargs="*", default=[], metavar="N:P",
                    help="also set up and solve one SDP of each size with the cvxpy reference and the direct conic form")
    ap.add_argument("--markdown", default=None, help="also write the results page (markdown) here")
    ap.add_argument("--render", default=None, metavar="JSON", help="only render the page of an existing JSON (with --markdown)")
    args = ap.parse_args(argv)
    if args.render:
        import json

        page = render(json.loads(Path(args.render).read_text()))
        if args.markdown:
            Path(args.markdown).write_text(page + "\n")
        print(page)
        return 0
    sizes = []
    for item in args.sizes:
        try:
            n, p = (int(v) for v in item.split(":"))
        except ValueError:
            ap.error(f"--sizes takes n:p pairs such as 28:275, got {item!r}")
        sizes.append((n, p))
    sys.path.insert(0, str(REPO / "bench"))
    from results_io import write_results

    from biped_core.provenance import git_commit, git_dirty

    stamp = git_commit() or "unknown"  # at the start: the code that runs (a commit made during a long run is not it)
    dirty = git_dirty()
    load = os.getloadavg()
    machine = {"processor": platform.processor() or platform.machine(), "cores": os.cpu_count(),
               "load_average": list(load), "python": platform.python_version()}
    print(f"machine: {machine['processor']}, {machine['cores']} cores, load average {load[0]:.2f} {load[1]:.2f} "
          f"{load[2]:.2f} (shared: timings vary)", flush=True)
    compare = []
    for item in args.compare_sdp:
        n, p = (int(v) for v in item.split(":"))
        compare.append(compare_sdp(n, p))
    runs = [run_one(n, p, seed, args.rho0, args.max_iter, args.time_limit, args.bmi_time_limit, variant)
            for n, p in sizes for seed in args.seeds for variant in args.variants]
    doc = {"bench": "bench_scale", "commit": stamp, "dirty": dirty, "machine": machine, "goal_s": GOAL_S,
           "command": " ".join(["python bench/bench_scale.py", *(sys.argv[1:] if argv is None else argv)]), "runs": runs,
           "sdp_setup": compare}
    table = render(doc)
    print(table)
    write_results("bench_scale", doc, args.json, args.markdown, table)
    return 0 if all(r["goal_met"] for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
