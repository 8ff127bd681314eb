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
  processes with one thread each. The job function is imported on each worker by module name (from the
  directory ``module_dir``, e.g. ``bench/``, or from the installed packages: ``bmi_tuner.basin``), and
  its initializer runs once per worker process (cached in the module).

A campaign whose next jobs depend on the results so far (the bisections of :mod:`bmi_tuner.basin`) submits
them one by one to a :class:`JobRunner` and takes the results as they finish; :func:`run_jobs` is the
fixed-list case.

Progress: one line per finished job with the count, the elapsed time and an ETA from the mean rate so far.

(This module was ``bench/campaign.py``; that name still works for the benches.)
"""

from __future__ import annotations

import hashlib
import json
import math
import multiprocessing as mp
import os
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor
from concurrent.futures import wait as futures_wait
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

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


def _remote_call(module_dir: str | None, module: str, func: str, init: str | None, init_args: tuple, job: Any) -> Any:
    """Run ``module.func(job)`` on a dask worker, after ``module.init(*init_args)`` once per worker process.

    Pickled by value (this module is registered with cloudpickle), so the worker needs only ``module_dir``
    on disk (None: ``module`` is importable there already, an installed package), not this module."""
    import importlib
    import sys as _sys

    if module_dir is not None and module_dir not in _sys.path:
        _sys.path.insert(0, module_dir)
    mod = importlib.import_module(module)
    done = getattr(mod, "_CAMPAIGN_INITIALIZED", None)
    if init is not None and done != init_args:
        getattr(mod, init)(*init_args)
        mod._CAMPAIGN_INITIALIZED = init_args
    return getattr(mod, func)(job)


class JobRunner:
    """Run jobs submitted one at a time on a local process pool or a dask cluster; take results as they finish.

    Parameters
    ----------
    func, initializer : callables
        Top-level functions of ``module``; ``initializer(*initargs)`` runs once per worker process. The
        ``initargs`` must compare with ``==`` (no numpy arrays: pass lists), as a dask worker compares
        them to know whether it is initialized already.
    executor : {"process", "dask"}
    workers : int
        Processes of the local pool, or of the LocalCluster.
    scheduler : str, optional
        dask scheduler address; None with ``executor="dask"`` starts a LocalCluster.
    module : str, optional
        Module name of ``func`` (dask only; default ``func.__module__``).
    module_dir : path, optional
        Directory the dask workers import ``module`` from (e.g. ``bench/``); None: an installed package.

    Use as a context manager: :meth:`submit` jobs, :meth:`next_done` blocks until one finishes and returns
    ``(job, result)``; :meth:`cancel` drops a job that has not started.

    Raises
    ------
    CampaignError
        For an unknown executor, ``--scheduler`` without dask, or a dask that is not installed.
    """

    def __init__(self, func: Callable[[Any], Any], *, executor: str = "process", workers: int = 2, scheduler: str | None = None,
                 initializer: Callable | None = None, initargs: tuple = (), module: str | None = None,
                 module_dir: str | os.PathLike[str] | None = None):
        if executor not in EXECUTORS:
            raise CampaignError(f"--executor must be one of {EXECUTORS}, got {executor!r}")
        if scheduler and executor != "dask":
            raise CampaignError("--scheduler needs --executor dask")
        if workers < 1:
            raise CampaignError(f"--workers must be >= 1, got {workers}")
        self._func, self._executor, self._workers, self._scheduler = func, executor, workers, scheduler
        self._initializer, self._initargs = initializer, tuple(initargs)
        self._module = module or func.__module__
        self._module_dir = str(module_dir) if module_dir is not None else None
        self._pool = self._client = self._cluster = None
        self._jobs: dict[Any, Any] = {}  # future -> job

    def __enter__(self) -> "JobRunner":
        if self._executor == "process":
            self._pool = ProcessPoolExecutor(max_workers=self._workers, mp_context=mp.get_context("fork"),
                                             initializer=self._initializer, initargs=self._initargs)
            return self
        try:
            import cloudpickle
            from distributed import Client, LocalCluster
        except ImportError as exc:
            raise CampaignError(f"--executor dask needs dask and distributed ({exc}); run ros2_ws/bootstrap.sh") from None
        cloudpickle.register_pickle_by_value(sys.modules[__name__])
        if self._scheduler:
            self._client = Client(self._scheduler)
        else:
            self._cluster = LocalCluster(n_workers=self._workers, threads_per_worker=1, processes=True, dashboard_address=None)
            self._client = Client(self._cluster)
        print(f"campaign: dask scheduler {self._client.scheduler.address}, "
              f"{len(self._client.scheduler_info().get('workers', {}))} worker(s)", flush=True)
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()

    def submit(self, job: Any) -> Any:
        """Start ``func(job)``; returns its handle (for :meth:`cancel`)."""
        if self._pool is not None:
            fut = self._pool.submit(self._func, job)
        elif self._client is not None:
            init = self._initializer.__name__ if self._initializer is not None else None
            fut = self._client.submit(_remote_call, self._module_dir, self._module, self._func.__name__, init,
                                      self._initargs, job, pure=False)
        else:
            raise CampaignError("JobRunner.submit outside its 'with' block")
        self._jobs[fut] = job
        return fut

    def cancel(self, handle: Any) -> bool:
        """Drop a submitted job: True if it will not deliver a result (a pool job that has not started, any
        dask job: dask cancels running tasks too), False if it runs on and its result still comes."""
        if handle not in self._jobs:
            return False
        if self._pool is not None and not handle.cancel():
            return False
        if self._pool is None:
            handle.cancel()
        del self._jobs[handle]
        return True

    def __len__(self) -> int:
        """Jobs submitted and not yet taken by :meth:`next_done`."""
        return len(self._jobs)

    def next_done(self) -> tuple[Any, Any]:
        """Block until a submitted job finishes; return ``(job, func(job))`` (a job's exception is raised)."""
        if not self._jobs:
            raise CampaignError("JobRunner.next_done with no job running")
        if self._pool is not None:
            done, _ = futures_wait(list(self._jobs), return_when=FIRST_COMPLETED)
        else:
            from distributed import wait as dask_wait

            done, _ = dask_wait(list(self._jobs), return_when="FIRST_COMPLETED")
        fut = next(iter(done))
        job = self._jobs.pop(fut)
        return job, fut.result()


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
    module_dir: str | os.PathLike[str] | None = None,
) -> Iterator[dict]:
    """Yield ``func(job)`` for every job, in the order they finish (a fixed list on a :class:`JobRunner`,
    whose parameters these are).

    Raises
    ------
    CampaignError
        For an unknown executor, ``--scheduler`` without dask, or a dask that is not installed.
    """
    runner = JobRunner(func, executor=executor, workers=workers, scheduler=scheduler, initializer=initializer,
                       initargs=initargs, module=module, module_dir=module_dir)  # checks the options even for no job
    if not jobs:
        return
    with runner:
        for j in jobs:
            runner.submit(j)
        while len(runner):
            yield runner.next_done()[1]


def add_arguments(ap: Any, default_workers: int | None = 2, what: str = "walks") -> None:
    """The campaign options every campaign tool shares: ``--workers`` (unless ``default_workers`` is None:
    the tool has its own), ``--executor``, ``--scheduler``, ``--resume``."""
    if default_workers is not None:
        ap.add_argument("--workers", type=int, default=default_workers,
                        help=f"processes of the local pool, or workers of the dask LocalCluster ({default_workers})")
    ap.add_argument("--executor", choices=EXECUTORS, default="process",
                    help="process: a local process pool (default); dask: a dask.distributed cluster (--scheduler)")
    ap.add_argument("--scheduler", metavar="ADDRESS",
                    help="dask scheduler address, e.g. tcp://host:8786 (with --executor dask; "
                         "without it a LocalCluster of --workers processes is started)")
    ap.add_argument("--resume", action="store_true",
                    help=f"keep the finished {what} of the results file and run only the missing ones")


def progress_line(i: int, total: int, t0: float, text: str) -> str:
    """``"  [i/total  elapsed s, ETA] text"``."""
    el = time.perf_counter() - t0
    return f"  [{i}/{total} {el:6.0f} s, {format_eta(i, total, el)}] {text}"


def pending(jobs: Iterable[Any], keys: Callable[[Any], str], done: ResultsFile) -> list[Any]:
    """The jobs whose key is not yet in ``done``."""
    return [j for j in jobs if keys(j) not in done]
