"""A worker: claims queued jobs from the database and runs them, one at a time. More workers = more processes
(`posselt worker`, or `posselt serve --workers N`), on one machine or many sharing a PostgreSQL database.

While a job runs, a heartbeat thread writes its heartbeat and latest progress every `heartbeat_s` and reads
back the cancel flag, so cancel takes effect within a heartbeat or two. Every `heartbeat_s` an idle or busy
worker also requeues jobs whose worker has died (`queue.requeue_stale`); those resume from their checkpoint.
SIGTERM or SIGINT: the running job is asked to stop, checkpoints, and is handed back to the queue.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
import time
import traceback
from pathlib import Path

from sqlalchemy import Engine
from sqlalchemy.exc import SQLAlchemyError

from app import config
from app.jobs import queue
from app.jobs.executors import LocalExecutor, make_executor
from app.jobs.kinds import JobContext, JobError, get_kind, normalize_progress
from app.jobs.queue import ClaimedJob, LeaseLost
from app.store.audit import Actor
from app.store.db import get_engine, read_session

log = logging.getLogger("posselt.worker")


def checkpoint_dir(job_uid: str) -> Path:
    """Kept across attempts (a retried job resumes from it) under $POSSELT_HOME/jobs/<uid>/."""
    path = config.posselt_home() / "jobs" / job_uid / "checkpoints"
    path.mkdir(parents=True, exist_ok=True)
    return path


def new_worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}:{os.urandom(2).hex()}"


class _Heartbeat(threading.Thread):
    """Beats for one running job; records cancel requests and a lost lease for the job to see."""

    def __init__(self, engine: Engine, job: ClaimedJob, every_s: float):
        super().__init__(daemon=True, name=f"heartbeat-{job.id}")
        self.engine, self.job, self.every_s = engine, job, every_s
        self.cancelled = threading.Event()
        self.lost = threading.Event()
        self.done = threading.Event()
        self._progress: dict | None = None
        self._lock = threading.Lock()

    def set_progress(self, progress: dict) -> None:
        with self._lock:
            self._progress = progress

    def beat(self) -> None:
        with self._lock:
            progress, self._progress = self._progress, None
        try:
            if queue.heartbeat(self.engine, self.job, progress):
                self.cancelled.set()
        except LeaseLost:
            self.lost.set()
        except SQLAlchemyError as exc:  # the database blinked: keep the job, try again next beat
            with self._lock:
                self._progress = self._progress or progress
            log.warning("job %s: heartbeat failed (%s); retrying", self.job.id, exc)

    def run(self) -> None:
        while not self.done.wait(self.every_s):
            self.beat()
            if self.lost.is_set():
                return

    def stop(self) -> None:
        self.done.set()
        self.join(timeout=max(5.0, 2 * self.every_s))


class Worker:
    def __init__(
        self,
        engine: Engine | None = None,
        *,
        worker_id: str | None = None,
        executor=None,
        heartbeat_s: float | None = None,
        stale_after_s: float | None = None,
        poll_s: float | None = None,
        kinds: list[str] | None = None,
    ):
        self.engine = engine or get_engine()
        self.worker_id = worker_id or new_worker_id()
        self.executor = executor or LocalExecutor()
        self.heartbeat_s = heartbeat_s if heartbeat_s is not None else config.heartbeat_s()
        self.stale_after_s = stale_after_s if stale_after_s is not None else config.stale_after_s()
        self.poll_s = poll_s if poll_s is not None else config.poll_s()
        self.kinds = kinds
        self.stopping = threading.Event()
        self._last_reap = 0.0
        self.jobs_done = 0

    # -- the loop ---------------------------------------------------------------------------------------------
    def run(self, *, max_jobs: int | None = None, exit_when_idle: bool = False) -> int:
        """Work until stopped (or `max_jobs` jobs, or the queue is empty with `exit_when_idle`)."""
        log.info("worker %s started (executor %s)", self.worker_id, self.executor.name)
        while not self.stopping.is_set():
            try:
                worked = self.run_one()
            except SQLAlchemyError as exc:
                log.warning("worker %s: database error (%s); retrying in %.1f s", self.worker_id, exc, self.poll_s)
                worked = False
            if worked and max_jobs is not None and self.jobs_done >= max_jobs:
                break
            if not worked:
                if exit_when_idle:
                    break
                self.stopping.wait(self.poll_s)
        log.info("worker %s stopped after %d job(s)", self.worker_id, self.jobs_done)
        return self.jobs_done

    def reap(self, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._last_reap >= self.heartbeat_s:
            self._last_reap = now
            for job_id, state in queue.requeue_stale(
                self.engine, self.stale_after_s, reaper=f"worker:{self.worker_id}"
            ):
                log.warning("job %s lost its worker: now %s", job_id, state)

    def run_one(self) -> bool:
        """Claim and run one job; False when none was queued."""
        self.reap()
        if self.stopping.is_set():
            return False
        job = queue.claim(self.engine, self.worker_id, self.kinds)
        if job is None:
            return False
        self.execute(job)
        self.jobs_done += 1
        return True

    def stop(self) -> None:
        self.stopping.set()

    # -- one job ----------------------------------------------------------------------------------------------
    def execute(self, job: ClaimedJob) -> str:
        """Run a claimed job to its next state; returns it (succeeded, failed, queued, cancelled, lost)."""
        beat = _Heartbeat(self.engine, job, self.heartbeat_s)
        beat.start()

        def should_stop() -> bool:
            return beat.cancelled.is_set() or beat.lost.is_set() or self.stopping.is_set()

        def job_log(line: str) -> None:
            try:
                queue.log(self.engine, job.id, str(line))
            except SQLAlchemyError as exc:
                log.warning("job %s: could not write a log line (%s)", job.id, exc)

        ctx = JobContext(
            job_id=job.id,
            kind=job.kind,
            spec=job.spec,
            attempt=job.attempt,
            checkpoint_dir=checkpoint_dir(job.uid),
            progress=lambda p: beat.set_progress(normalize_progress(p)),
            should_stop=should_stop,
            log=job_log,
        )
        outcome, error, permanent = None, None, False
        try:
            kind = get_kind(job.kind)
            if kind.prepare is not None:
                with read_session(self.engine) as session:
                    ctx.spec = kind.prepare(session, dict(job.spec))
            outcome = self.executor.run(job.kind, ctx)
        except JobError as exc:
            error, permanent = str(exc), True
        except Exception as exc:  # any other failure costs an attempt; the traceback goes to the job's log
            error = f"{type(exc).__name__}: {exc}"
            job_log("".join(traceback.format_exception(exc))[-queue.MAX_LOG_CHARS :])
        finally:
            beat.stop()
        if not beat.lost.is_set():
            beat.beat()  # the last word on cancel before deciding
        try:
            if beat.lost.is_set():
                log.warning("job %s: lost to another worker; its outcome here is discarded", job.id)
                return "lost"
            if beat.cancelled.is_set():
                queue.mark_cancelled(self.engine, job)
                return "cancelled"
            if error is not None:
                return queue.fail(self.engine, job, error, permanent=permanent)
            if self.stopping.is_set():
                queue.release(self.engine, job)
                return "queued"
            actor = Actor.system(f"worker:{self.worker_id}")
            queue.finish(self.engine, job, lambda session, row: kind.store(session, actor, row, outcome))
            return "succeeded"
        except LeaseLost:
            log.warning("job %s: lost to another worker before its outcome was stored; discarded", job.id)
            return "lost"
        except Exception as exc:  # storing failed (e.g. a malformed result): an attempt, like any failure
            log.exception("job %s: storing its outcome failed", job.id)
            try:
                return queue.fail(self.engine, job, f"storing the result failed: {type(exc).__name__}: {exc}")
            except LeaseLost:
                return "lost"


def run_worker_process(
    *, max_jobs: int | None = None, exit_when_idle: bool = False, worker_id: str | None = None
) -> int:
    """`posselt worker`: one worker in this process, stopping cleanly on SIGTERM / SIGINT."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    worker = Worker(executor=make_executor(), worker_id=worker_id)

    def on_signal(signum, _frame):
        if worker.stopping.is_set():  # a second signal: stop now
            os._exit(128 + signum)
        log.info("worker %s: signal %d, stopping after handing back the current job", worker.worker_id, signum)
        worker.stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    worker.run(max_jobs=max_jobs, exit_when_idle=exit_when_idle)
    return 0
