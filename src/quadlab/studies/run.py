"""Running a study: in process in blocks on the cores, or on a Dask cluster, checkpointed
and resumable.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .._extras import install_hint
from ..config.scenarios import Scenario
from ..controllers.cascade import LOOPS as LOOP_NAMES
from ..errors import InputError, SchedulerError, StudyError
from ..faults import run_faults
from ..metrics import METRIC_NAMES
from ..simulation import BatchMember, outcome_message, simulate_batch, status_of
from ..vehicle import VehicleError
from .members import apply_member, member_values
from .results import StudyResult
from .schema import (
    BLOCK,
    DASK_CONNECT_TIMEOUT,
    DASK_NO_WORKER_TIMEOUT,
    SCHEDULER_SCHEMES,
    Study,
    check_study_size,
    member_seeds,
)


def _run_chunk(members: list[BatchMember], frame: str, config: Any) -> dict[str, Any]:
    """Simulate one chunk (also what a Dask worker runs); returns plain arrays."""
    res = simulate_batch(members, frame=frame, config=config)
    out = {"status": res.status, "t_end": res.t_end, "sat": res.saturation_fraction,
           "peak": res.peak_commands, "xf": res.final_state, "metrics": res.metrics}
    if res.estimation is not None:  # per member: NEES, RMS and coverage per state
        out.update(_estimation_arrays(res.estimation))
    return out


#: the per-member estimation arrays of a chunk's output (and of its checkpoint)
_EST_KEYS = ("est_nees", "est_rms", "est_cover")


def _estimation_arrays(est: dict[str, Any]) -> dict[str, np.ndarray]:
    """``BatchResult.estimation`` as plain arrays: the mean NEES (N,), the RMS error and
    the two-sigma coverage per state (N, 12, thesis order).
    """
    from ..frames import STATE_NAMES

    return {"est_nees": np.asarray(est["nees_mean"], dtype=float),
            "est_rms": np.column_stack([est["rms"][s] for s in STATE_NAMES]),
            "est_cover": np.column_stack([est["coverage_2sigma"][s] for s in STATE_NAMES])}




def run_study(
    study: Study,
    kind: str = "montecarlo",
    *,
    scheduler: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    checkpoint: str | Path | None = None,
    resume: bool = False,
) -> StudyResult:
    """Run a Monte Carlo study or a sweep.

    Parameters
    ----------
    study : Study
    kind : {"montecarlo", "sweep"}
    scheduler : str, optional
        None for in-process (all cores via numba), ``"local"`` for a Dask LocalCluster
        started here, or a Dask scheduler address ``tcp://HOST:PORT`` (needs
        ``pip install 'dask[distributed]'``).
    progress : callable, optional
        ``progress(done, total)`` after each chunk.
    checkpoint : path, optional
        A folder where each finished chunk is saved as it ends (``chunk-K.npz``, written
        atomically, beside ``study.json``, the study's fingerprint).
    resume : bool
        Load the chunks already in ``checkpoint`` (of the same study: same file, base
        scenario, samples, seed, chunk size and kind) instead of running them again;
        without it, an existing checkpoint is cleared first.

    Raises
    ------
    StudyError
        ``resume`` with a checkpoint of another study.
    """
    if kind not in ("montecarlo", "sweep"):
        raise InputError(f"kind must be 'montecarlo' or 'sweep', got {kind!r}")
    t0 = time.perf_counter()
    check_study_size(study, kind)
    names, values = member_values(study, kind)
    n = values.shape[0]
    seeds = member_seeds(study.seed, n)
    status = ["invalid"] * n
    messages = [""] * n
    members: list[BatchMember] = []
    index: list[int] = []
    for i in range(n):
        try:
            mb = apply_member(study.base, dict(zip(names, values[i])), int(seeds[i]))
        except (VehicleError, ValueError) as exc:
            messages[i] = str(exc)
            continue
        members.append(mb)
        index.append(i)
    t_end = np.full(n, np.nan)
    sat = np.full(n, np.nan)
    peak = np.full((n, 4), np.nan)
    xf = np.full((n, 12), np.nan)
    metrics = {loop: {m: np.full(n, np.nan) for m in METRIC_NAMES} for loop in LOOP_NAMES}
    est: dict[str, np.ndarray] = {}
    chunks = [list(range(s, min(s + study.chunk, len(members))))
              for s in range(0, len(members), study.chunk)]
    frame, config = study.base.frame, study.base.config
    executor = "in-process"

    def store(chunk: list[int], out: dict[str, Any]) -> None:
        for j, m in enumerate(chunk):
            i = index[m]
            code = int(out["status"][j])
            status[i] = status_of(code).value
            messages[i] = outcome_message(code, out["t_end"][j] + config.dt, out["xf"][j],
                                          config, run_faults(members[m].disturbances,
                                                             members[m].estimation))
            t_end[i] = out["t_end"][j]
            sat[i] = out["sat"][j]
            peak[i] = out["peak"][j]
            xf[i] = out["xf"][j]
            for loop in LOOP_NAMES:
                for mname in METRIC_NAMES:
                    metrics[loop][mname][i] = out["metrics"][loop][mname][j]
            for key in _EST_KEYS:
                if key in out:
                    if key not in est:
                        est[key] = np.full((n, *np.shape(out[key])[1:]), np.nan)
                    est[key][i] = out[key][j]

    done = 0
    saved: dict[int, dict[str, Any]] = {}
    store_one = store
    if checkpoint is not None:
        ck = _Checkpoint(Path(checkpoint), _fingerprint(study, kind))
        saved = ck.open(resume)
        starts = {chunk[0]: k for k, chunk in enumerate(chunks) if chunk}

        def store_one(chunk: list[int], out: dict[str, Any]) -> None:
            k = starts[chunk[0]]
            if k not in saved:
                ck.save(k, out)
            store(chunk, out)

        for k, out in saved.items():
            if k < len(chunks):
                store(chunks[k], out)
                done += len(chunks[k])
        if saved and progress:
            progress(done, len(members))
    todo = [chunk for k, chunk in enumerate(chunks) if k not in saved]
    if scheduler is None:
        for chunk in todo:
            store_one(chunk, _run_chunk([members[m] for m in chunk], frame, config))
            done += len(chunk)
            if progress:
                progress(done, len(members))
    else:
        executor = _run_dask(scheduler, todo, members, frame, config, store_one, progress,
                             done)
    res = StudyResult(study, kind, names, values, status, messages, t_end, sat, peak, xf,
                      metrics, time.perf_counter() - t0, executor)
    res.stepped_loops = _stepped(study.base)
    if est:
        res.estimation = {"nees_mean": est["est_nees"], "rms": est["est_rms"],
                          "coverage_2sigma": est["est_cover"]}
    return res


def _fingerprint(study: Study, kind: str) -> dict[str, Any]:
    """What makes two runs of a study the same (for ``--resume``)."""
    import hashlib

    def digest(source: str) -> str | None:
        try:
            return hashlib.sha256(Path(source).read_bytes()).hexdigest()
        except (OSError, ValueError):
            return None

    from .._version import __version__

    # everything the members are built from, as loaded (a vehicle or gains file the scenario
    # points to included): the files' bytes alone would miss an edited vehicle file
    b = study.base
    resolved = repr((b.vehicle, b.controller, b.config, b.references, np.asarray(b.x0).tolist(),
                     b.disturbances, b.controller_type, sorted(b.controller_options.items()),
                     b.trajectory, sorted(study.parameters.items()),
                     {k: np.asarray(v).tolist() for k, v in study.sweep.items()}))
    return {"study": study.source, "study_sha256": digest(study.source),
            "base_sha256": hashlib.sha256(resolved.encode()).hexdigest(),
            "scenario": study.base.source, "scenario_sha256": digest(study.base.source),
            "experiment": study.base.name, "kind": kind, "samples": study.samples,
            "seed": study.seed, "chunk": study.chunk, "quadlab": __version__,
            "sampling": f"blocks of {BLOCK}"}


class _Checkpoint:
    """Finished chunks of a study saved as they end, for ``--resume``."""

    def __init__(self, folder: Path, fingerprint: dict[str, Any]) -> None:
        self.folder, self.fingerprint = folder, fingerprint

    def open(self, resume: bool) -> dict[int, dict[str, Any]]:
        import json
        import shutil

        meta = self.folder / "study.json"
        if self.folder.exists() and resume:
            try:
                old = json.loads(meta.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                old = None
            if old != self.fingerprint:
                raise StudyError(f"--resume: the partial results in {self.folder} are of "
                                 "another study (its file, scenario, samples, seed, chunk "
                                 "size or quadlab changed); run without --resume to start "
                                 "again")
            return self._load()
        if self.folder.exists():
            shutil.rmtree(self.folder, ignore_errors=True)
        try:
            self.folder.mkdir(parents=True)
            meta.write_text(json.dumps(self.fingerprint, indent=2), encoding="utf-8")
        except OSError as exc:
            from ..errors import OutputError

            raise OutputError(f"cannot write the study's checkpoint {self.folder}: "
                              f"{exc.strerror or exc}") from None
        return {}

    def _load(self) -> dict[int, dict[str, Any]]:
        out = {}
        for f in sorted(self.folder.glob("chunk-*.npz")):
            try:
                k = int(f.stem.split("-")[1])
                with np.load(f, allow_pickle=False) as z:
                    d: dict[str, Any] = {key: z[key] for key in
                                         ("status", "t_end", "sat", "peak", "xf")}
                    d["metrics"] = {loop: {m: z[f"m.{loop}.{m}"] for m in METRIC_NAMES}
                                    for loop in LOOP_NAMES}
                    d.update({key: z[key] for key in _EST_KEYS if key in z.files})
            except (OSError, ValueError, KeyError, IndexError):
                continue  # a chunk cut short by the interruption: run it again
            out[k] = d
        return out

    def save(self, k: int, out: dict[str, Any]) -> None:
        arrays: dict[str, Any] = {key: np.asarray(out[key])
                                  for key in ("status", "t_end", "sat", "peak", "xf")}
        for loop in LOOP_NAMES:
            for m in METRIC_NAMES:
                arrays[f"m.{loop}.{m}"] = np.asarray(out["metrics"][loop][m])
        arrays.update({key: np.asarray(out[key]) for key in _EST_KEYS if key in out})
        tmp = self.folder / f".chunk-{k}.tmp.npz"
        try:
            np.savez(tmp, **arrays)
            os.replace(tmp, self.folder / f"chunk-{k}.npz")
        except OSError as exc:
            from ..errors import OutputError

            raise OutputError(f"cannot write the study's checkpoint {self.folder}: "
                              f"{exc.strerror or exc}") from None


def _stepped(base: Scenario) -> list[str]:
    chans = {"x": "x", "y": "y", "z": "z", "roll": "phi", "pitch": "theta", "yaw": "psi"}
    cols = {"x": 0, "y": 2, "z": 4, "roll": 6, "pitch": 8, "yaw": 10}
    out = []
    for loop, ch in chans.items():
        steps = base.references.steps.get(ch)
        if steps and any(v != base.x0[cols[loop]] for _, v in steps):
            if loop in ("roll", "pitch") and "x" in base.controller.loops:
                continue
            out.append(loop)
    return out


def check_scheduler(scheduler: Any) -> None:
    """Refuse a ``--scheduler`` that is neither None, ``"local"`` nor an address.

    Raises
    ------
    StudyError
    """
    if scheduler is None or not isinstance(scheduler, str):
        return  # in-process, or a cluster object
    if scheduler == "local" or (scheduler.startswith(SCHEDULER_SCHEMES)
                                and len(scheduler) > scheduler.index("://") + 3):
        return
    raise StudyError(f"--scheduler: 'local' or the address of a Dask scheduler "
                     f"({', '.join(s + 'HOST:PORT' for s in SCHEDULER_SCHEMES[:2])}), got "
                     f"{scheduler!r}")


def _dask_timeout(default: float) -> float:
    text = os.environ.get("QUADLAB_DASK_TIMEOUT")
    if not text:
        return default
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise StudyError(f"QUADLAB_DASK_TIMEOUT must be a number of seconds > 0, got {text!r}")
    return value


#: The loggers whose reports of a lost scheduler (a reconnect's traceback) would print
#: before quadlab's own message: quiet while a study runs on Dask.
_DASK_LOGGERS = ("distributed", "tornado", "asyncio")


def _run_dask(scheduler: Any, chunks: list[list[int]], members: list[BatchMember], frame: str,
              config: Any, store: Callable[[list[int], dict[str, Any]], None],
              progress: Callable[[int, int], None] | None, done: int = 0) -> str:
    """Run the chunks on Dask; a lost worker's chunks are recomputed by Dask, a cluster
    with no worker for :data:`DASK_NO_WORKER_TIMEOUT` s, or a scheduler that does not answer
    within :data:`DASK_CONNECT_TIMEOUT` s, is a :class:`~quadlab.errors.SchedulerError`
    (with Dask's own logging quiet meanwhile: the error says what happened).
    """
    import contextlib
    import logging

    with contextlib.suppress(ImportError):  # its loggers exist (and have their levels) now
        import distributed  # noqa: F401
    names = [n for n in logging.root.manager.loggerDict
             if n.split(".")[0] in _DASK_LOGGERS] + list(_DASK_LOGGERS)
    saved = {n: logging.getLogger(n).level for n in names}
    for n in names:
        logging.getLogger(n).setLevel(logging.CRITICAL + 1)
    try:
        return _run_dask_quiet(scheduler, chunks, members, frame, config, store, progress,
                               done)
    finally:
        for n, level in saved.items():
            logging.getLogger(n).setLevel(level)


def _run_dask_quiet(scheduler: Any, chunks: list[list[int]], members: list[BatchMember],
                    frame: str, config: Any,
                    store: Callable[[list[int], dict[str, Any]], None],
                    progress: Callable[[int, int], None] | None, done: int = 0) -> str:
    check_scheduler(scheduler)
    try:
        from dask.distributed import Client, LocalCluster, wait
    except ImportError:
        raise StudyError("a Dask scheduler needs the distributed extra: "
                         + install_hint("distributed")) from None
    connect = _dask_timeout(DASK_CONNECT_TIMEOUT)
    no_worker = _dask_timeout(DASK_NO_WORKER_TIMEOUT)
    cluster = None
    try:
        if scheduler == "local":
            cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster, timeout=connect)
            label = "dask LocalCluster (2 workers)"
        elif isinstance(scheduler, str):
            client = _connect(Client, scheduler, connect)
            label = f"dask {scheduler}"
        else:
            client = Client(scheduler, timeout=connect)  # an existing cluster object (tests)
            label = "dask cluster"
    except (OSError, TimeoutError) as exc:
        if cluster is not None:
            cluster.close()
        raise SchedulerError(f"--scheduler {scheduler}: no Dask scheduler answered within "
                             f"{connect:g} s ({type(exc).__name__}: {exc})") from None
    try:
        futures = {client.submit(_run_chunk, [members[m] for m in chunk], frame, config,
                                 pure=False): chunk for chunk in chunks}
        pending = set(futures)
        idle_since: float | None = None
        while pending:
            finished, pending = _wait_some(wait, pending, 1.0)
            for fut in finished:
                if fut.status == "error":
                    err = fut.exception()
                    if type(err).__name__ == "KilledWorker":
                        raise SchedulerError(f"{label}: a chunk of the study killed its "
                                             f"workers repeatedly ({err})")
                    raise err
                if fut.status == "cancelled":
                    raise SchedulerError(f"{label}: the scheduler cancelled the study's work "
                                         "(it lost its connection or restarted)")
                chunk = futures[fut]
                try:
                    out = fut.result()
                except Exception as exc:  # noqa: BLE001 - distributed's cancellations
                    if "Cancelled" in type(exc).__name__:
                        raise SchedulerError(f"{label}: the scheduler cancelled the study's "
                                             "work (it lost its connection or restarted)"
                                             ) from None
                    if isinstance(exc, OSError):  # CommClosedError: the scheduler is gone
                        raise SchedulerError(f"{label}: lost the connection to the scheduler "
                                             f"({done} of {len(members)} members done; "
                                             f"{type(exc).__name__})") from None
                    raise
                store(chunk, out)
                done += len(chunk)
                if progress:
                    progress(done, len(members))
            if finished:
                idle_since = None
                continue
            if client.status not in ("running", "connecting"):
                raise SchedulerError(f"{label}: lost the connection to the scheduler "
                                     f"(client {client.status})")
            try:
                workers = client.scheduler_info().get("workers", {})
            except (OSError, TimeoutError) as exc:
                raise SchedulerError(f"{label}: the scheduler stopped answering ({done} of "
                                     f"{len(members)} members done): {exc}") from None
            if workers:
                idle_since = None
            else:
                idle_since = idle_since or time.monotonic()
                if time.monotonic() - idle_since > no_worker:
                    raise SchedulerError(
                        f"{label}: the cluster has had no worker for {no_worker:g} s "
                        f"({done} of {len(members)} members done); start workers or run "
                        "without --scheduler")
    finally:
        try:
            client.close(timeout=connect)
        except Exception:  # noqa: BLE001 - closing a broken client must not hide the error
            pass
        if cluster is not None:
            try:
                cluster.close(timeout=connect)
            except Exception:  # noqa: BLE001
                pass
    return label


def _connect(Client: Any, address: str, timeout: float) -> Any:  # noqa: N803 (a class)
    """A Dask client of ``address``, or SchedulerError within about ``timeout`` s.

    The connection runs in a daemon thread with a deadline: something that accepts TCP but
    does not speak Dask's protocol (an HTTP server, a silent listener) makes ``Client``
    wait past its own timeout, or fail with a strange error (a 3 EiB allocation from a
    garbled handshake), which must not look like the user's run.
    """
    import threading

    box: dict[str, Any] = {}

    def run() -> None:
        try:
            box["client"] = Client(address, timeout=timeout)
        except BaseException as exc:  # reported below, in the caller's thread
            box["error"] = exc

    worker = threading.Thread(target=run, name="quadlab-dask-connect", daemon=True)
    worker.start()
    worker.join(timeout + 5.0)
    if worker.is_alive():
        raise SchedulerError(f"--scheduler {address}: no Dask scheduler answered within "
                             f"{timeout + 5.0:g} s (something accepts connections there but "
                             "does not answer as a Dask scheduler)")
    exc = box.get("error")
    if exc is None:
        return box["client"]
    if isinstance(exc, (OSError, TimeoutError)):
        raise exc
    raise SchedulerError(f"--scheduler {address}: not a Dask scheduler (the handshake failed: "
                         f"{type(exc).__name__}: {str(exc)[:200]})") from None


def _wait_some(wait: Any, pending: set, timeout: float) -> tuple[set, set]:
    """Futures finished within ``timeout`` s (maybe none), and those still pending."""
    import asyncio

    try:
        res = wait(pending, timeout=timeout, return_when="FIRST_COMPLETED")
    except (TimeoutError, asyncio.TimeoutError):
        return set(), pending
    except Exception as exc:  # noqa: BLE001 - distributed's cancellations, by name
        if "Cancelled" in type(exc).__name__:
            raise SchedulerError("lost the connection to the Dask scheduler: it cancelled the "
                                 f"study's work ({type(exc).__name__})") from None
        raise
    return set(res.done), set(res.not_done)


