"""Running a sweep: locally (blocks in this process), in a process pool (OCP cases) or on a
Dask cluster (a task is a block, so the rows do not depend on where it ran)."""

from __future__ import annotations

import math
import os
import signal
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from ..cbuild import CacheError, cache_dir, find_compiler
from ..errors import InputError
from .batch import error_text, run_task
from .spec import Sweep
from .store import ResultStore, code_version
from .summary import summarize

#: written, a crash at a known point that a resume test can replay deterministically.
KILL_AFTER_ENV = "GOLFSWING_SWEEP_KILL_AFTER_TASKS"


@dataclass
class SweepReport:
    """What a run did: case counts, speed, where the rows are, the summary."""

    cases: int
    done: int
    failed: int
    missing: int
    ran: int
    elapsed_s: float
    swings_per_s: float
    out: Path
    summary: dict[str, Any]
    lost: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return self.missing == 0

    def as_dict(self) -> dict[str, Any]:
        return {"cases": self.cases, "done": self.done, "failed": self.failed, "missing": self.missing,
                "ran": self.ran, "elapsed_s": self.elapsed_s, "swings_per_s": self.swings_per_s,
                "out": str(self.out), "lost_tasks": self.lost, "warnings": self.warnings,
                "summary": self.summary}  # fmt: skip


class _Progress:
    """cases done, failed, rate and ETA on one line of stderr (redrawn on a terminal)."""

    def __init__(self, stream: TextIO | None, total: int, already: int, failed: int, unit: str):
        self.stream, self.total, self.done, self.failed, self.unit = stream, total, already, failed, unit
        self.ran, self.start, self.shown, self.drawn = 0, time.perf_counter(), 0.0, (-1, -1)
        self.tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())

    def update(self, rows: Sequence[dict[str, Any]]) -> None:
        self.ran += len(rows)
        self.done += len(rows)
        self.failed += sum(r["status"] == "failed" for r in rows)
        now = time.perf_counter()
        if self.tty or now - self.shown >= 1.0 or self.done == self.total:
            self.shown = now
            self._draw(final=False)

    def _draw(self, final: bool) -> None:
        if self.stream is None:
            return
        elapsed = time.perf_counter() - self.start
        rate = self.ran / elapsed if elapsed > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else float("inf")
        width = 30
        fill = int(width * self.done / max(self.total, 1))
        line = (f"[{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} cases, "
                f"{self.failed} failed, {rate:.3g} {self.unit}/s, ETA "
                f"{'--' if math.isinf(eta) else f'{eta:.1f} s'}")  # fmt: skip
        self.drawn = (self.done, self.failed)
        end = "\n" if final or not self.tty else ""
        print(("\r" if self.tty else "") + line, end=end, file=self.stream, flush=True)

    def close(self) -> None:
        """The last line: redrawn unless it is already on screen."""
        if self.tty or self.shown == 0.0 or self.drawn != (self.done, self.failed):
            self._draw(final=True)


def run_sweep(
    sweep: Sweep,
    out: str | Path,
    *,
    scheduler: str | Any | None = None,
    workers: int | None = None,
    progress: TextIO | None = None,
) -> SweepReport:
    """Run (or resume) ``sweep``, writing rows to ``out``; only cases without a row are run.

    Everything that can refuse the run (Dask missing or unreachable, Dask workers of another
    code version, a folder of another sweep, version or run) does so before a file is written.
    With :data:`KILL_AFTER_ENV` set to k, the process kills itself after the k-th task's rows
    are written (a test hook).

    Parameters
    ----------
    sweep : Sweep
        The sweep (:func:`load_sweep`).
    out : str or Path
        The results folder (created): ``results.csv``, the manifest ``sweep.json`` and a lock.
    scheduler : str or distributed.Client, optional
        A Dask scheduler address (``tcp://host:8786``) or a ``distributed.Client``; None runs
        locally.
    workers : int, optional
        Locally, the threads of a simulation block (lane kernel threads compiled, CasADi map
        threads on the VM; default 2, the cores) or the processes of the OCP pool; on Dask, the
        threads inside each task (default 1: Dask's workers are the parallelism).
    progress : TextIO, optional
        Stream for the progress line (stderr in the CLI), None for silence.

    Returns
    -------
    SweepReport
        The case counts (done, failed, missing, run now), the speed, the folder and the summary
        (:func:`summarize`). A failed case is a row with its error, never an exception.

    Raises
    ------
    InputError
        Dask missing or unreachable, Dask workers of another code version, ``out`` holding
        results of another sweep or code version or being written by another run, a malformed
        ``results.csv``, or :data:`KILL_AFTER_ENV` not a positive number.
    CacheError
        The build cache of the compiled kernels cannot be used (a compiled run).

    Examples
    --------
    A sweep of two shafts for H1, written into a temporary folder, then run again: the second
    run resumes, and finds every case done.

    >>> import tempfile
    >>> from pathlib import Path
    >>> from golfswing_ocp import load_sweep, run_sweep
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     file = Path(tmp) / "tiny.toml"
    ...     _ = file.write_text('''
    ... name = "tiny"
    ... description = "H1 on two shafts"
    ... subject = "H1"
    ... [job]
    ... kind = "simulate"
    ... [outputs]
    ... collect = ["head_speed_m_s"]
    ... [axes.shaft_ei_n_m2]
    ... values = [4.725, 10.0]
    ... [execution]
    ... backend = "vm"
    ... ''')
    ...     first = run_sweep(load_sweep(file), Path(tmp) / "out")
    ...     again = run_sweep(load_sweep(file), Path(tmp) / "out")
    >>> first.cases, first.done, first.failed, again.ran
    (2, 2, 0, 0)
    """
    kill_after = _kill_after()
    client = None if scheduler is None else dask_client(scheduler)  # before anything is written
    if scheduler is None and (sweep.job.kind == "ocp" or sweep.backend == "compiled") and find_compiler():
        cache_dir()  # an unusable build cache is one error before the folder is written, not per task
    store = ResultStore(out, sweep)
    try:
        if client is not None:
            check_workers(client)
        return _run(sweep, store, client, workers, progress, kill_after)
    finally:
        store.close()
        if client is not None and client is not scheduler:
            client.close()


def dask_client(scheduler: str | Any) -> Any:
    """A ``distributed.Client`` for ``scheduler`` (an address, or a client, returned as is);
    InputError if Dask is not installed or the scheduler cannot be reached."""
    try:
        from distributed import Client
    except ImportError as exc:
        raise InputError("--scheduler needs Dask: pip install '.[cluster]'") from exc
    if isinstance(scheduler, Client):
        return scheduler
    try:
        return Client(scheduler, timeout="10s")
    except OSError as exc:
        raise InputError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from exc


def check_workers(client: Any) -> None:
    """Refuse a cluster whose workers run another code version than this process: their rows
    would mix two versions in one results.csv (the resume check cannot see them)."""
    here = code_version()
    try:
        theirs = client.run(code_version)
    except Exception as exc:  # e.g. a worker without the package: nothing of it would run
        raise InputError(f"the Dask workers cannot run golfswing_ocp: {error_text(exc)}") from exc
    for worker, there in sorted(theirs.items()):
        if tuple(there) != here:
            raise InputError(
                f"Dask worker {worker} runs golfswing_ocp {there[0]} (code {there[1]}), this is "
                f"{here[0]} (code {here[1]}); its rows would mix two versions. Install the same "
                "version on every worker"
            )


def _kill_after() -> int | None:
    text = os.environ.get(KILL_AFTER_ENV, "")
    if not text:
        return None
    if not text.isdigit() or int(text) < 1:
        raise InputError(f"{KILL_AFTER_ENV} = {text!r}: must be a positive number of tasks")
    return int(text)


def _run(sweep: Sweep, store: ResultStore, client: Any, workers: int | None,
         progress: TextIO | None, kill_after: int | None) -> SweepReport:  # fmt: skip
    existing = store.open()
    cases = sweep.cases()
    pending = [c.case_id for c in cases if c.case_id not in existing]
    per_task = sweep.block if sweep.job.kind == "simulate" else 1
    tasks = [pending[i : i + per_task] for i in range(0, len(pending), per_task)]
    n_failed = sum(r["status"] == "failed" for r in existing.values())
    unit = "swings" if sweep.job.kind == "simulate" else "solves"
    bar = _Progress(progress, len(cases), len(existing), n_failed, unit)
    lost: list[str] = []
    t0 = time.perf_counter()

    written = 0

    def take(rows: Sequence[dict[str, Any]]) -> None:
        nonlocal written
        store.append(rows)
        bar.update(rows)
        written += 1
        if written == kill_after:
            os.kill(os.getpid(), signal.SIGKILL)

    try:
        if client is not None:
            _run_dask(sweep, tasks, client, workers or 1, take, lost)
        elif sweep.job.kind == "ocp":
            _run_pool(sweep, tasks, workers or 2, take, lost)
        else:
            _run_local(sweep, tasks, workers or 2, take, lost)
    finally:
        bar.close()
    elapsed = time.perf_counter() - t0
    rows = store.rows()
    return SweepReport(
        cases=len(cases), done=len(rows), failed=sum(r["status"] == "failed" for r in rows),
        missing=len(cases) - len(rows), ran=bar.ran, elapsed_s=elapsed,
        swings_per_s=bar.ran / elapsed if elapsed > 0 and bar.ran else 0.0, out=store.dir,
        summary=summarize(sweep, rows), lost=lost, warnings=store.warnings,
    )  # fmt: skip


def _lost(task: Sequence[int], exc: BaseException) -> str:
    return f"cases {task[0]}..{task[-1]}: {error_text(exc)}"  # type: ignore[arg-type]


def _run_local(sweep: Sweep, tasks, threads: int, take, lost: list[str]) -> None:
    for task in tasks:
        try:
            rows = run_task(sweep, task, threads)
        except CacheError:
            raise  # an unusable build cache fails every task alike: one error, not N lost tasks
        except Exception as exc:  # a broken task must not stop the others
            lost.append(_lost(task, exc))
            continue
        take(rows)


def _run_pool(sweep: Sweep, tasks, processes: int, take, lost: list[str]) -> None:
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(max_workers=processes) as pool:
        futures = {pool.submit(run_task, sweep, task, 1): task for task in tasks}
        for fut in as_completed(futures):
            try:
                take(fut.result())
            except CacheError:
                raise  # an unusable build cache fails every task alike: one error, not N lost tasks
            except Exception as exc:  # a lost worker costs only its task
                lost.append(_lost(futures[fut], exc))


def _run_dask(sweep: Sweep, tasks, client: Any, threads: int, take, lost: list[str]) -> None:
    from distributed import as_completed

    remote = client.scatter(sweep, broadcast=True)
    futures = {client.submit(run_task, remote, task, threads, pure=False): task for task in tasks}
    for fut in as_completed(futures):
        try:
            take(fut.result())
        except Exception as exc:  # a lost worker costs only its task
            lost.append(_lost(futures[fut], exc))

