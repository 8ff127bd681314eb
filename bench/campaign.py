"""The benches' name for :mod:`biped_core.campaign` (results file, resume, identity seeds, process pool or dask).

The machinery moved to ``src/biped_core/campaign.py`` so that ``bmi-tune``'s basin bisections
(:mod:`bmi_tuner.basin`) run on it too. What stays here: the benches' job modules live in ``bench/``, so a
dask worker imports them from this directory (:data:`BENCH_DIR`, the default ``module_dir``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterator

from biped_core import campaign as _campaign
from biped_core.campaign import (  # noqa: F401 - re-exported for the benches
    EXECUTORS,
    CampaignError,
    JobRunner,
    ResultsFile,
    add_arguments,
    format_eta,
    identity_seed,
    job_key,
    pending,
    progress_line,
)

BENCH_DIR = Path(__file__).resolve().parent


def run_jobs(jobs, func, **kwargs: Any) -> Iterator[dict]:
    """:func:`biped_core.campaign.run_jobs` with the job module imported from ``bench/`` on dask workers."""
    kwargs.setdefault("module_dir", BENCH_DIR)
    return _campaign.run_jobs(jobs, func, **kwargs)
