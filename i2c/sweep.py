"""Experiment sweeps: a grid of independent jobs, run serially or on ``dask.distributed``.

A **job** (:class:`Job`) is one point of a grid, tasks x algorithms x settings x seeds: the task, the planner
(or controller) and its keyword arguments (``settings``, e.g. ``{"inference": "cubature"}`` or
``{"about": "posterior"}``), the seed and the options of its kind (noisy trials, model variant, ...). A job is
a pure function of these parameters: every random number it draws comes from its own ``seed`` (planning
and evaluation), never from global state or from the order in which jobs run, so a grid gives the same
floating-point numbers whether it runs serially, on the two processes of a :class:`distributed.LocalCluster`
or on a cluster, as long as the workers run the same libraries on the same kind of machine. Jobs that differ
only in their settings share their seed, hence the same initial inputs and the same noise (a paired
comparison). Only the timings (a record's :attr:`timings` fields) differ from run to run.

What a job computes is its **kind**, an entry of :data:`JOB_KINDS`: a function
``function(task, algorithm, seed, settings, **options) -> record`` (a frozen dataclass), given as
``"module:name"`` so that it is imported where it runs (the scheduler's workers too) and that this module
depends on none of them, and an optional check of a job's parameters, run before any job starts:

* ``"plan"`` (:func:`i2c.table2.plan_job`): plan with I2C, iLQR or GPS, evaluate the controller under noise
  and record predicted and evaluated cost, swing-up success and seconds per iteration (Table 2's cells).

More kinds (closed-loop MPC) are added with :func:`register_job_kind` or one line in :data:`JOB_KINDS`.

Dask (``pip install 'fgraph[dask]'``) is imported only when a sweep runs on it: a well-kept library for
exactly this job (a scheduler, workers on one machine or many, futures as they complete), where a process
pool would cover one machine only.

Examples
--------
>>> jobs = grid(["pendulum"], ["i2c"], seeds=1, settings=settings_product({"about": ["filtered", "posterior"]}),
...             trials=2, iterations=2)
>>> [j.label() for j in jobs]
['pendulum/i2c about=filtered seed 0', 'pendulum/i2c about=posterior seed 0']
>>> result = run_sweep(jobs, progress=False)  # serially; workers=2: on a LocalCluster of two processes
>>> [row["about"] for row in result.rows()]
['filtered', 'posterior']
"""

from __future__ import annotations

import csv
import dataclasses
import importlib
import inspect
import itertools
import numbers
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from fgraph.exceptions import FGraphError, ParameterError

from i2c.progress import Progress

__all__ = ["JOB_KINDS", "Job", "JobKind", "MissingExtraError", "SweepResult", "grid", "job_kind",
           "register_job_kind", "run_sweep", "settings_product"]

#: Keyword arguments a job sets itself, refused in ``settings``.
RESERVED = frozenset({"env", "seed", "progress", "callback", "iterations"})


class MissingExtraError(FGraphError, ImportError):
    """An optional extra of the package is needed but not installed (the message says how to install it)."""


@dataclass(frozen=True)
class JobKind:
    """What a job computes: its function and the check of its parameters.

    Parameters
    ----------
    name : str
    function : str or callable
        ``function(task, algorithm, seed, settings, **options) -> record``, a frozen dataclass; as
        ``"module:name"``, imported when first needed (on the workers too).
    check : str or callable, optional
        ``check(task, algorithm, settings, options)``, raising a :class:`~fgraph.exceptions.ParameterError`
        for a job that cannot run; called for every job before the sweep starts.
    """

    name: str
    function: str | Callable
    check: str | Callable | None = None

    @staticmethod
    def _load(target):
        if not isinstance(target, str):
            return target
        module, _, name = target.partition(":")
        try:
            return getattr(importlib.import_module(module), name)
        except (ImportError, AttributeError) as exc:
            raise ParameterError(f"job kind: cannot load {target!r} ({exc})") from None

    def resolve(self) -> tuple[Callable, Callable | None]:
        """The job function and the check (or ``None``), imported."""
        return self._load(self.function), (None if self.check is None else self._load(self.check))


#: The job kinds by name.
JOB_KINDS: dict[str, JobKind] = {
    "plan": JobKind("plan", "i2c.table2:plan_job", "i2c.table2:check_plan_job"),
    "mpc": JobKind("mpc", "i2c.mpc_experiment:mpc_job", "i2c.mpc_experiment:check_mpc_job"),
}


def register_job_kind(name: str, function, check=None) -> JobKind:
    """Add (or replace) the job kind ``name`` in :data:`JOB_KINDS` (see :class:`JobKind`)."""
    if not (isinstance(name, str) and name):
        raise ParameterError(f"register_job_kind: name must be a non-empty string, got {name!r}")
    if not (isinstance(function, str) or callable(function)):
        raise ParameterError(f"register_job_kind: function must be 'module:name' or a callable, got {function!r}")
    kind = JobKind(name, function, check)
    JOB_KINDS[name] = kind
    return kind


def job_kind(name: str) -> JobKind:
    """The registered job kind ``name``."""
    if name not in JOB_KINDS:
        raise ParameterError(f"unknown job kind {name!r}; expected one of {sorted(JOB_KINDS)}")
    return JOB_KINDS[name]


def _pairs(mapping, what: str) -> tuple:
    """``mapping`` (a dict or pairs) as pairs sorted by key, keys checked to be identifiers."""
    items = tuple(dict(mapping).items()) if mapping is not None else ()
    for key, _ in items:
        if not (isinstance(key, str) and key.isidentifier()):
            raise ParameterError(f"{what}: keys must be keyword-argument names, got {key!r}")
    return tuple(sorted(items))


@dataclass(frozen=True)
class Job:
    """One job of a sweep: a pure function of these fields (see the module docstring).

    Parameters
    ----------
    kind : str
        An entry of :data:`JOB_KINDS`.
    task, algorithm : str
    seed : int
        The job's only source of randomness.
    settings : dict or tuple of (str, value) pairs
        Keyword arguments of the planner; kept as pairs sorted by key.
    options : dict or tuple of (str, value) pairs
        Keyword arguments of the job function (e.g. ``trials``); kept as pairs sorted by key.
    """

    kind: str
    task: str
    algorithm: str
    seed: int
    settings: tuple = ()
    options: tuple = ()

    def __post_init__(self):
        for name in ("kind", "task", "algorithm"):
            if not (isinstance(getattr(self, name), str) and getattr(self, name)):
                raise ParameterError(f"Job: {name} must be a non-empty string, got {getattr(self, name)!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, numbers.Integral) or self.seed < 0:
            raise ParameterError(f"Job: seed must be a non-negative integer, got {self.seed!r}")
        object.__setattr__(self, "seed", int(self.seed))
        object.__setattr__(self, "settings", _pairs(self.settings, "Job settings"))
        object.__setattr__(self, "options", _pairs(self.options, "Job options"))
        reserved = sorted(RESERVED & {k for k, _ in self.settings})
        if reserved:
            raise ParameterError(f"Job settings: {reserved} are set by the job itself (iterations and seed are "
                                 f"the job's own fields or options); settings are the planner's other keywords")

    def label(self) -> str:
        """``task/algorithm key=value ... seed S``, for progress and errors."""
        extra = " ".join(f"{k}={v}" for k, v in self.settings)
        return f"{self.task}/{self.algorithm}{' ' + extra if extra else ''} seed {self.seed}"

    def run(self, function=None):
        """Run the job here (with ``function``, default its kind's): its record."""
        fn = job_kind(self.kind).resolve()[0] if function is None else function
        return fn(self.task, self.algorithm, self.seed, dict(self.settings), **dict(self.options))


def _call(function, job: Job):
    """``job.run(function)``: the function a worker runs."""
    return job.run(function)


def settings_product(axes=None) -> tuple:
    """The settings of a grid, one dict per combination of the values of ``axes``.

    Parameters
    ----------
    axes : dict of str to sequence, optional
        The values of each planner keyword (a single value: that keyword fixed). Empty: one empty setting.

    Returns
    -------
    tuple of dict
        In the order of ``itertools.product`` over the keys as given.
    """
    axes = dict(axes or {})
    keys = list(axes)
    values = []
    for k in keys:
        v = axes[k]
        v = list(v) if isinstance(v, (list, tuple)) else [v]
        if not v:
            raise ParameterError(f"settings_product: the axis {k!r} has no values")
        values.append(v)
    return tuple(dict(zip(keys, combo)) for combo in itertools.product(*values))


def grid(tasks, algorithms, seeds, settings=None, *, kind: str = "plan", first_seed: int = 0, **options) -> tuple:
    """The jobs of a grid: tasks x algorithms x settings x seeds, seeds innermost.

    Parameters
    ----------
    tasks, algorithms : str or sequence of str
    seeds : int or sequence of int
        The number of seeds (``first_seed, first_seed + 1, ...``) or the seeds themselves.
    settings : sequence of dict, optional
        The planner's keyword arguments of each grid point (:func:`settings_product`); default one empty.
    kind : str
        The job kind (:data:`JOB_KINDS`).
    first_seed : int
    **options
        The job function's options, the same for every job (e.g. ``trials=30``).

    Returns
    -------
    tuple of Job
    """
    names = {}
    for what, given in (("tasks", tasks), ("algorithms", algorithms)):
        given = (given,) if isinstance(given, str) else tuple(given)
        if not given:
            raise ParameterError(f"grid: no {what} given")
        names[what] = given
    if isinstance(seeds, numbers.Integral) and not isinstance(seeds, bool):
        if seeds < 1:
            raise ParameterError(f"grid: seeds must be a positive number of seeds or a list of seeds, got {seeds!r}")
        seeds = range(first_seed, first_seed + int(seeds))
    seeds = tuple(seeds)
    if not seeds:
        raise ParameterError("grid: no seeds given")
    settings = ({},) if settings is None else tuple(settings)
    if not settings:
        raise ParameterError("grid: settings is empty; give None or [{}] for the planners' defaults")
    return tuple(Job(kind, t, a, s, settings=st, options=options)
                 for t in names["tasks"] for a in names["algorithms"] for st in settings for s in seeds)


def _check_jobs(jobs) -> dict:
    """Each kind's function, after checking every job (options against its signature, then its own check)."""
    functions = {}
    for job in jobs:
        if not isinstance(job, Job):
            raise ParameterError(f"run_sweep: expected Job records (i2c.sweep.grid), got {type(job).__name__}")
        if job.kind not in functions:
            functions[job.kind] = job_kind(job.kind).resolve()
        fn, check = functions[job.kind]
        params = inspect.signature(fn).parameters
        accepted = [p for p, v in params.items() if v.kind == v.KEYWORD_ONLY]
        bad = [k for k, _ in job.options if k not in accepted]
        if bad and not any(v.kind == v.VAR_KEYWORD for v in params.values()):
            raise ParameterError(f"job kind {job.kind!r}: unknown option(s) {bad}; options: {accepted}")
        if check is not None:
            check(job.task, job.algorithm, dict(job.settings), dict(job.options))
    return {k: fn for k, (fn, _) in functions.items()}


def _distributed():
    try:
        import distributed
    except ImportError:
        raise MissingExtraError(
            "a sweep on Dask needs the optional extra 'dask' (dask and distributed): pip install 'fgraph[dask]' "
            "(or run serially: --serial on the command line, workers=None and scheduler=None in Python)"
        ) from None
    return distributed


def _positive_workers(workers) -> int:
    if isinstance(workers, bool) or not isinstance(workers, numbers.Integral) or workers < 1:
        raise ParameterError(f"run_sweep: workers must be a positive integer, got {workers!r}")
    return int(workers)


@dataclass(frozen=True)
class SweepResult:
    """The records of a sweep, one per job, in the order of the jobs.

    Attributes
    ----------
    jobs : tuple of Job
    records : tuple
        What each job returned (frozen dataclasses; a record's class attribute ``timings`` names its fields
        that are measurements of time rather than functions of the job's parameters).
    where : str
        ``"serial"``, ``"LocalCluster of N workers"`` or the scheduler's address.
    wall_seconds : float
    """

    jobs: tuple
    records: tuple
    where: str
    wall_seconds: float = field(compare=False)

    def rows(self, timings: bool = True) -> list:
        """One dict per job: kind, task, algorithm, the settings, seed, options, then the record's fields
        (without its ``timings`` fields when ``timings`` is false)."""
        keys = _setting_keys(self.jobs)
        out = []
        for job, rec in zip(self.jobs, self.records):
            s = dict(job.settings)
            row = dict(kind=job.kind, task=job.task, algorithm=job.algorithm, **{k: s.get(k, "") for k in keys},
                       seed=job.seed, **dict(job.options))
            skip = () if timings else getattr(rec, "timings", ())
            row.update({f.name: getattr(rec, f.name) for f in dataclasses.fields(rec) if f.name not in skip})
            out.append(row)
        return out

    def write(self, out, name: str = "sweep") -> dict:
        """Write ``<name>.csv`` (every column) and ``<name>.md`` (the options common to all jobs above the
        table, the rest as columns) into the folder ``out``; their paths."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        rows = self.rows()
        columns = list(rows[0]) if rows else []
        paths = {"csv": out / f"{name}.csv", "md": out / f"{name}.md"}
        with open(paths["csv"], "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=columns)
            w.writeheader()
            for r in rows:
                w.writerow({k: _cell(v, exact=True) for k, v in r.items()})
        option_keys = [k for k, _ in self.jobs[0].options] if self.jobs else []
        common = {k: rows[0][k] for k in option_keys if all(r[k] == rows[0][k] for r in rows)}
        shown = [c for c in columns if c not in common and c != "kind"]
        kinds = sorted({j.kind for j in self.jobs})
        lines = [f"# Sweep: {len(rows)} {'/'.join(kinds)} job(s) ({self.where}, {self.wall_seconds:.1f} s)", ""]
        if common:
            lines += ["Options: " + ", ".join(f"{k}={_cell(v)}" for k, v in common.items()), ""]
        lines += ["| " + " | ".join(shown) + " |", "|" + "---|" * len(shown)]
        lines += ["| " + " | ".join(_cell(r[c]) for c in shown) + " |" for r in rows]
        paths["md"].write_text("\n".join(lines) + "\n")
        return paths


def _setting_keys(jobs) -> list:
    keys = []
    for job in jobs:
        keys += [k for k, _ in job.settings if k not in keys]
    return keys


def _cell(v, exact: bool = False) -> str:
    """A table cell: floats in full (``repr``, exact) or to 6 digits, the rest as ``str``."""
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or isinstance(v, numbers.Integral):
        return str(v)
    return repr(float(v)) if exact else f"{float(v):.6g}"


def run_sweep(jobs, *, workers: int | None = None, scheduler: str | None = None, progress: bool = True,
              stream=None) -> SweepResult:
    """Run jobs serially (the default), on a local Dask cluster or on a Dask scheduler.

    Parameters
    ----------
    jobs : sequence of Job
        Checked before any runs (:class:`JobKind` ``check``, options against the job function).
    workers : int, optional
        Run on a :class:`distributed.LocalCluster` of this many single-threaded worker processes, started
        and closed here.
    scheduler : str, optional
        Run on the cluster of the Dask scheduler at this address (``tcp://host:8786``); its workers need
        this package installed.
    progress : bool
        A progress bar of finished jobs on ``stream`` (default stderr).
    stream : file-like, optional

    Returns
    -------
    SweepResult
        The records in the order of ``jobs``, whatever the order in which they finished.

    Raises
    ------
    MissingExtraError
        ``workers`` or ``scheduler`` without the ``dask`` extra installed.
    ParameterError
        Both ``workers`` and ``scheduler``, a bad job, or a scheduler that cannot be reached.
    """
    jobs = tuple(jobs)
    if not jobs:
        raise ParameterError("run_sweep: no jobs given")
    if workers is not None and scheduler is not None:
        raise ParameterError("run_sweep: give workers (a local cluster) or scheduler (an existing one), not both")
    if workers is not None:
        workers = _positive_workers(workers)
    if scheduler is not None and not (isinstance(scheduler, str) and scheduler.strip()):
        raise ParameterError(f"run_sweep: scheduler must be an address such as 'tcp://host:8786', got {scheduler!r}")
    functions = _check_jobs(jobs)
    t0 = time.perf_counter()
    with Progress(len(jobs), "sweep", enabled=progress, stream=stream, unit="jobs") as bar:
        if workers is None and scheduler is None:
            records, where = [], "serial"
            for i, job in enumerate(jobs):
                records.append(_call(functions[job.kind], job))
                bar.update(i + 1, last=job.label())
        else:
            records, where = _run_dask(jobs, functions, workers, scheduler, bar)
    return SweepResult(jobs, tuple(records), where, time.perf_counter() - t0)


def _run_dask(jobs, functions, workers, scheduler, bar):
    distributed = _distributed()
    if scheduler is None:
        cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                           dashboard_address=None)
        where = f"LocalCluster of {workers} workers"
    else:
        cluster, where = None, scheduler
    try:
        try:
            client = distributed.Client(cluster if cluster is not None else scheduler, timeout="20s")
        except OSError as exc:
            raise ParameterError(f"run_sweep: cannot reach the Dask scheduler at {scheduler!r} ({exc}); start one "
                                 f"with `dask scheduler` and its workers with `dask worker {scheduler}`") from None
        with client:
            # pure jobs: a job's key is its function and parameters, so repeated jobs run once
            keys = [f"{job.kind}-{_token(functions[job.kind], job)}" for job in jobs]
            futures = {}
            for key, job in zip(keys, jobs):
                if key not in futures:
                    futures[key] = client.submit(_call, functions[job.kind], job, key=key)
            records, done = [None] * len(jobs), 0
            for fut in distributed.as_completed(list(futures.values())):
                record = fut.result()
                for i in (i for i, k in enumerate(keys) if k == fut.key):
                    records[i] = record
                    done += 1
                    last = jobs[i].label()
                bar.update(done, last=last)
    finally:
        if cluster is not None:
            cluster.close()
    return records, where


def _token(function, job: Job) -> str:
    from dask.base import tokenize

    return tokenize(getattr(function, "__module__", ""), getattr(function, "__qualname__", repr(function)), job)
