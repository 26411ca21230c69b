"""Client exceptions: each carries the server's problem details or the job."""

from __future__ import annotations

from api_schemas import JobOut, Problem

__all__ = ["ApiError", "JobFailed", "JobTimeout"]


class ApiError(RuntimeError):
    """The service answered an error; ``problem`` holds its RFC 9457 body."""

    def __init__(self, status: int, problem: Problem) -> None:
        fields = ", ".join(f"{e.field}: {e.message}" for e in problem.errors or [])
        super().__init__(
            f"HTTP {status} {problem.title}: {problem.detail}" + (f" [{fields}]" if fields else "")
        )
        self.status = status
        self.problem = problem


class JobFailed(RuntimeError):
    """A budget job ended ``failed`` or ``cancelled``; ``job.problem`` says why."""

    def __init__(self, job: JobOut) -> None:
        why = job.problem.detail if job.problem else job.message
        super().__init__(f"job {job.job_id} {job.state.value}: {why}")
        self.job = job


class JobTimeout(TimeoutError):
    """A job did not finish within the timeout; it keeps running on the server (``job``)."""

    def __init__(self, job: JobOut, timeout_s: float) -> None:
        super().__init__(
            f"job {job.job_id} still {job.state.value} ({job.progress:.0%}, {job.stage}) "
            f"after {timeout_s:g} s; follow it with client.wait({job.job_id!r})"
        )
        self.job = job
        self.timeout_s = timeout_s
