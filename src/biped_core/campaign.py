"""Campaigns of independent jobs (walks, bisections): run them on a local process pool or a dask.distributed
cluster, keep every finished result in the results file as it arrives, and resume an interrupted campaign.

A campaign is a list of jobs; each job has an *identity* (:func:`job_key`: a string made of the fields that
define it, never of its position in the list). Three guarantees follow:

* :class:`ResultsFile` rewrites the ``--json`` file atomically (``os.replace`` of a temporary file) after
  every finished job: a crash, a ``kill -9`` or a lost cluster loses only the jobs still running. The file is
  valid JSON at every moment, with ``meta.complete`` false until the campaign ends.
* ``--resume`` reads the file back and skips the jobs whose key is already there, so an interrupted
  campaign ends with the same results as an uninterrupted one.
* :func:`identity_seed` draws a job's random seed from its identity: a subset run (fewer conditions or
  components) draws the same noise for a walk as the full run.

Executors (:func:`run_jobs`):

* ``process`` (default): ``concurrent.futures.ProcessPoolExecutor`` with ``--workers`` forked processes and
  an initializer (the model is built once per process);
* ``dask``: a ``distributed.Client`` on ``--scheduler ADDRESS`` (``tcp://host:8786``; the workers need this
  checkout at the same path, with its virtual environment: ``dask worker ADDRESS`` started from
  ``source ros2_ws/bootstrap.sh``), or, without an address, a ``LocalCluster`` of ``--workers`` worker
  processes with one thread each. The job function is imported on each worker by module name from the
  ``bench/`` directory, and its initializer runs once per worker process (cached in the module).

Progress: one line per finished job with the count, the elapsed time and an ETA from the mean rate so far.
"""

from __future__ import annotations

import hashlib
import json
import math
import multiprocessing as mp
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

BENCH_DIR = Path(__file__).resolve().parent
EXECUTORS = ("process", "dask")


class CampaignError(ValueError):
    """A results file that cannot be resumed (not a campaign of this tool, other settings), or bad options."""


def job_key(fields: Sequence[Any]) -> str:
    """The identity of a job as a string: its defining fields joined by ``|`` (floats as ``%+g``, None as
    ``-``). Two jobs are the same walk exactly when their keys are equal."""

    def one(v: Any) -> str:
        if v is None:
            return "-"
        if isinstance(v, float):
            return format(v, "+g")
        return str(v)

    return "|".join(one(v) for v in fields)


def identity_seed(key: str) -> int:
    """A 32-bit seed from a job's identity (the first 4 bytes of SHA-256 of its key, little endian):
    independent of the job's position, stable across Python versions and machines (unlike ``hash``)."""
    return int.from_bytes(hashlib.sha256(key.encode("utf-8")).digest()[:4], "little")


def format_eta(done: int, total: int, elapsed_s: float) -> str:
    """``"ETA 12 s"`` from the mean time per finished job so far (``"ETA ?"`` before the first)."""
    if done <= 0 or total <= done:
        return "ETA 0 s" if total <= done else "ETA ?"
    left = elapsed_s / done * (total - done)
    if left >= 3600:
        return f"ETA {left / 3600:.1f} h"
    if left >= 120:
        return f"ETA {left / 60:.0f} min"
    return f"ETA {math.ceil(left):.0f} s"


class ResultsFile:
    """The campaign's ``--json`` file, rewritten atomically after every finished job.

    Parameters
    ----------
    path : path
    tool : str
        Name stored in ``meta.tool``; a resumed file must carry the same.
    settings : dict
        What every job of the campaign shares (steps, tuned-gains file, ...): stored in ``meta.settings``; a
        resumed file must have the same, or its results would not be comparable.
    key : callable
        ``result dict -> job key`` (:func:`job_key` of its identity fields).
    resume : bool
        Read the finished results of an existing file (else an existing file is replaced).

    Raises
    ------
    CampaignError
        On resume, if the file is not JSON, is another tool's, or was made with other settings.
    """

    def __init__(self, path: str | os.PathLike[str], tool: str, settings: dict, key: Callable[[dict], str], *, resume: bool):
        self.path = Path(path)
        self.tool = tool
        self.settings = dict(settings)
        self._key = key
        self.results: dict[str, dict] = {}
        if resume and self.path.exists():
            try:
                doc = json.loads(self.path.read_text())
            except (OSError, ValueError) as exc:
                raise CampaignError(f"--resume: cannot read {str(self.path)!r} as JSON ({exc}); start without --resume") from None
            meta = doc.get("meta", {}) if isinstance(doc, dict) else {}
            if meta.get("tool") != tool:
                raise CampaignError(f"--resume: {str(self.path)!r} is not a {tool} results file (meta.tool = {meta.get('tool')!r})")
            theirs = meta.get("settings", {})
            if theirs != json.loads(json.dumps(self.settings)):
                diff = sorted(k for k in set(theirs) | set(self.settings) if theirs.get(k) != self.settings.get(k))
                raise CampaignError(
                    f"--resume: {str(self.path)!r} was made with other settings ({', '.join(diff)}: "
                    f"{ {k: theirs.get(k) for k in diff} } there, { {k: self.settings.get(k) for k in diff} } now); "
                    "resume with the same options or write to another --json"
                )
            for r in doc.get("walks", doc.get("results", [])):
                self.results[key(r)] = r

    def __contains__(self, key: str) -> bool:
        return key in self.results

    def add(self, result: dict, extra_meta: dict | None = None) -> None:
        """Store one finished result and rewrite the file (``meta.complete`` false)."""
        self.results[self._key(result)] = result
        self.write({"complete": False, **(extra_meta or {})}, {"walks": list(self.results.values())})

    def write(self, meta: dict, body: dict) -> None:
        """Write ``{"meta": {tool, settings, **meta}, **body}`` atomically."""
        doc = {"meta": {"tool": self.tool, "settings": self.settings, **meta}, **body}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(json.dumps(doc, indent=1))
        os.replace(tmp, self.path)


def _remote_call(bench_dir: str, module: str, func: str, init: str | None, init_args: tuple, job: Any) -> Any:
    """Run ``module.func(job)`` on a dask worker, after ``module.init(*init_args)`` once per worker process.

    Pickled by value (this module is registered with cloudpickle), so the worker needs only ``bench_dir`` on
    disk, not this module on its path."""
    import importlib
    import sys as _sys

    if bench_dir not in _sys.path:
        _sys.path.insert(0, bench_dir)
    mod = importlib.import_module(module)
    done = getattr(mod, "_CAMPAIGN_INITIALIZED", None)
    if init is not None and done != init_args:
        getattr(mod, init)(*init_args)
        mod._CAMPAIGN_INITIALIZED = init_args
    return getattr(mod, func)(job)


def run_jobs(
    jobs: Sequence[Any],
    func: Callable[[Any], dict],
    *,
    executor: str = "process",
    workers: int = 2,
    scheduler: str | None = None,
    initializer: Callable | None = None,
    initargs: tuple = (),
    module: str | None = None,
) -> Iterator[dict]:
    """Yield ``func(job)`` for every job, in the order they finish.

    Parameters
    ----------
    jobs : sequence
    func, initializer : callables
        Top-level functions of ``module`` (a module of ``bench/``, imported by name on dask workers).
    executor : {"process", "dask"}
    workers : int
        Processes of the local pool, or of the LocalCluster.
    scheduler : str, optional
        dask scheduler address; None with ``executor="dask"`` starts a LocalCluster.
    module : str
        Module name of ``func`` under ``bench/`` (dask only; default ``func.__module__``).

    Raises
    ------
    CampaignError
        For an unknown executor, ``--scheduler`` without dask, or a dask that is not installed.
    """
    if executor not in EXECUTORS:
        raise CampaignError(f"--executor must be one of {EXECUTORS}, got {executor!r}")
    if scheduler and executor != "dask":
        raise CampaignError("--scheduler needs --executor dask")
    if not jobs:
        return
    if executor == "process":
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("fork"),
                                 initializer=initializer, initargs=initargs) as pool:
            futures = [pool.submit(func, j) for j in jobs]
            for fut in as_completed(futures):
                yield fut.result()
        return
    try:
        import cloudpickle
        from distributed import Client, LocalCluster, as_completed as dask_completed
    except ImportError as exc:
        raise CampaignError(f"--executor dask needs dask and distributed ({exc}); run ros2_ws/bootstrap.sh") from None
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    mod = module or func.__module__
    init = initializer.__name__ if initializer is not None else None
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    try:
        print(f"campaign: dask scheduler {client.scheduler.address}, "
              f"{len(client.scheduler_info().get('workers', {}))} worker(s)", flush=True)
        futures = [client.submit(_remote_call, str(BENCH_DIR), mod, func.__name__, init, tuple(initargs), j, pure=False)
                   for j in jobs]
        for fut in dask_completed(futures):
            yield fut.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def add_arguments(ap: Any, default_workers: int = 2) -> None:
    """The campaign options every campaign tool shares: ``--workers``, ``--executor``, ``--scheduler``, ``--resume``."""
    ap.add_argument("--workers", type=int, default=default_workers,
                    help=f"processes of the local pool, or workers of the dask LocalCluster ({default_workers})")
    ap.add_argument("--executor", choices=EXECUTORS, default="process",
                    help="process: a local process pool (default); dask: a dask.distributed cluster (--scheduler)")
    ap.add_argument("--scheduler", metavar="ADDRESS",
                    help="dask scheduler address, e.g. tcp://host:8786 (with --executor dask; "
                         "without it a LocalCluster of --workers processes is started)")
    ap.add_argument("--resume", action="store_true",
                    help="keep the finished walks of the --json file and run only the missing ones")


def progress_line(i: int, total: int, t0: float, text: str) -> str:
    """``"  [i/total  elapsed s, ETA] text"``."""
    el = time.perf_counter() - t0
    return f"  [{i}/{total} {el:6.0f} s, {format_eta(i, total, el)}] {text}"


def pending(jobs: Iterable[Any], keys: Callable[[Any], str], done: ResultsFile) -> list[Any]:
    """The jobs whose key is not yet in ``done``."""
    return [j for j in jobs if keys(j) not in done]
