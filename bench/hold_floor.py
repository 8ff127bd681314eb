"""Where the sampled loop's deviation floor comes from: the tuned gains walk from the exact x* with a
zero-order hold of period dt, and the deviation ||x_k - x*|| at the start of each right stance is
printed per stride, for several dt; then, at 1 ms, once more with an extra controller sample at every
impact (the command of the old stance is then not held into the new one).

    python bench/hold_floor.py [--periods-ms 2 1 0.5 0.25] [--steps 12] [--gains ros2_ws/config/tuned.yaml]

A floor proportional to dt is the hold's own O(dt) error along the stance phases; if holding the old
command across the impact were the cause, the impact-sampled row would drop.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def section_deviations(steps, x_star) -> list[float]:
    from biped_core.layout import Stance

    return [float(np.linalg.norm(s.x_plus - x_star)) for s in steps if Stance(s.stance) is Stance.LEFT]


def impact_sampled_walk(model, controller, x0, n_steps: int, dt: float):
    """ZOH at ``dt`` plus one controller sample right after every impact; returns the impact records.

    Raises
    ------
    RuntimeError
        If the robot falls (with the simulator's reason).
    """
    from biped_core.layout import Stance
    from biped_core.simulate import HybridState, SimOptions, advance

    ws, opts = model.create_workspace(), SimOptions()
    state, k, records = HybridState(0.0, np.array(x0, float), Stance.RIGHT), 0, []
    while state.step_index < n_steps:
        t_next = (k + 1) * dt
        u = controller(state.t, state.x, state.stance)
        new, impacts, reason = advance(model, ws, state, u, t_next - state.t, opts)
        if impacts:
            # up to the impact (and 1 ps past it, so that the guard fires), then sample again
            new, impacts, reason = advance(model, ws, state, u, impacts[0].t_impact - state.t + 1e-12, opts)
            records += impacts
            if not reason:
                u = controller(new.t, new.x, new.stance)
                new, more, reason = advance(model, ws, new, u, t_next - new.t, opts)
                records += more
        if reason:
            raise RuntimeError(f"fell: {reason}")
        state, k = new, k + 1
    return records


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/hold_floor.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--periods-ms", type=float, nargs="+", default=[2.0, 1.0, 0.5, 0.25])
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--gains", default=str(REPO / "ros2_ws" / "config" / "tuned.yaml"))
    args = ap.parse_args(argv)

    from biped_core.closed_loop import decentralized_controller
    from biped_core.gait import Gait
    from biped_core.gains_io import load_gains_yaml
    from biped_core.model import build_model
    from biped_core.simulate import simulate_sampled

    model, gait = build_model(), Gait.load()
    ctrl = decentralized_controller(model, gait, *load_gains_yaml(args.gains))
    print(f"hold_floor: {args.gains}, {args.steps} steps from x*; ||x_k - x*|| at the start of strides 1, 2, ...")
    rows = []
    for p in args.periods_ms:
        t0 = time.perf_counter()
        res = simulate_sampled(model, gait.x_star, ctrl, args.steps, dt=p / 1e3)
        d = section_deviations(res.steps, gait.x_star)
        rows.append((p, d))
        print(f"  {f'ZOH {p:g} ms:':<33s}" + " ".join(f"{v:.2e}" for v in d) + f"   ({time.perf_counter() - t0:.0f} s)", flush=True)
    t0 = time.perf_counter()
    d = section_deviations(impact_sampled_walk(model, ctrl, gait.x_star, args.steps, 1e-3), gait.x_star)
    print(f"  {'ZOH 1 ms + a sample at impacts:':<33s}" + " ".join(f"{v:.2e}" for v in d) + f"   ({time.perf_counter() - t0:.0f} s)")
    if len(rows) > 1:
        last = [(p, dd[-1]) for p, dd in rows if dd]
        ratios = ", ".join(f"{a[1] / a[0]:.3g}" for a in last)
        print(f"hold_floor: last deviation / period, per ms: {ratios} (constant: the floor is O(dt))")
    return 0


if __name__ == "__main__":
    sys.exit(main())
