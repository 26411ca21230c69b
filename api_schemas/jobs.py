"""Job resources: ``GET/DELETE /v1/jobs/{job_id}``."""

from __future__ import annotations

from datetime import datetime

from pydantic import ConfigDict, Field

from api_schemas._base import JobState, StrictModel
from api_schemas.problems import Problem

__all__ = ["JobOut"]


class JobOut(StrictModel):
    """A budget computation running (or done) in a worker process."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "job_id": "3f2a9c0e5b7d4e1f",
                    "state": "running",
                    "progress": 0.42,
                    "stage": "nights",
                    "message": "night 153/365",
                    "simulation_id": "a1b2c3d4e5f6a7b8",
                    "created_at": "2026-12-12T17:00:00Z",
                    "updated_at": "2026-12-12T17:00:09Z",
                    "result_url": None,
                    "simulation_url": None,
                    "problem": None,
                }
            ]
        }
    )

    job_id: str
    state: JobState
    progress: float = Field(ge=0.0, le=1.0, description="fraction done, 0..1")
    stage: str = Field(description="current stage of the computation")
    message: str = ""
    simulation_id: str = Field(description="content key of the simulation this job computes")
    created_at: datetime
    updated_at: datetime
    result_url: str | None = Field(default=None, description="the budget (GET) once the job is done")
    simulation_url: str | None = Field(default=None, description="the simulation once the job is done")
    problem: Problem | None = Field(default=None, description="why the job failed or was cancelled")
