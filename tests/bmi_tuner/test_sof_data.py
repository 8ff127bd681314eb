"""The stored SOF benchmark problems (bench/data/sof): consistent shapes, named sources, open loop not Hurwitz."""

import json
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[2] / "bench" / "data" / "sof"
FILES = sorted(DATA.glob("*.json"))


def test_at_least_thirty_problems():
    assert len(FILES) >= 30


@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_problem_file(path):
    rec = json.loads(path.read_text())
    assert rec["name"] == path.stem
    assert rec["library"].startswith("COMPleib") and rec["original_source"] and rec["transcription"]
    A, B, C = (np.array(rec[k], dtype=float) for k in ("A", "B", "C"))
    n = rec["n"]
    assert A.shape == (n, n) and B.shape == (n, rec["m"]) and C.shape == (rec["p"], n) and n <= 20
    alpha = float(np.max(np.linalg.eigvals(A).real))
    assert alpha == pytest.approx(rec["open_loop_spectral_abscissa"], abs=1e-12)
    assert alpha >= 0  # open loop not asymptotically stable: there is something to do
