"""POSSELT_EXECUTOR=ray: a worker runs the job as a Ray task on a real local Ray (2 CPUs), and status,
progress and results still flow into the database."""

from __future__ import annotations

import pytest

from app.jobs.worker import Worker
from tests.jobs.helpers import job, queue_selftest, stored_counts

ray = pytest.importorskip("ray", reason="Ray is not installed (pip install '.[ray]'; `make test` installs it)")


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_a_job_runs_as_a_ray_task_and_its_progress_and_result_reach_the_database(local_ray, engine):
    from app.jobs.executors import RayExecutor

    job_id = queue_selftest(engine, steps=10, step_s=0.1, seed=5)
    worker = Worker(engine, executor=RayExecutor(), heartbeat_s=0.2, poll_s=0.05)
    assert worker.run(exit_when_idle=True) == 1
    done = job(engine, job_id)
    assert done.state == "succeeded", done.error
    assert done.progress["steps"] == 10 and done.progress["percent"] == 100.0
    assert stored_counts(engine, job_id) == (1, 1)


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_cancel_reaches_a_job_running_as_a_ray_task(local_ray, engine):
    import threading

    from app.jobs import queue
    from app.jobs.executors import RayExecutor
    from app.store.db import session_scope
    from tests.jobs.helpers import ADMIN, wait_for

    job_id = queue_selftest(engine, steps=400, step_s=0.05)
    worker = Worker(engine, executor=RayExecutor(), heartbeat_s=0.2, poll_s=0.05)
    thread = threading.Thread(target=worker.run, kwargs={"max_jobs": 1})
    thread.start()
    try:
        wait_for(lambda: (job(engine, job_id).progress or {}).get("steps", 0) >= 2, 30, "the Ray task to report")
        with session_scope(engine) as session:
            queue.request_cancel(session, ADMIN, job_id)
        wait_for(lambda: job(engine, job_id).state == "cancelled", 10, "the cancel to reach the task")
    finally:
        worker.stop()
        thread.join(timeout=30)
    assert stored_counts(engine, job_id) == (0, 0)
