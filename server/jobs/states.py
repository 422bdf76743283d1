"""The job state machine: ``queued -> running <-> needs_attention -> succeeded | failed | aborted``."""

from __future__ import annotations

from enum import StrEnum


class JobState(StrEnum):
    queued = "queued"
    running = "running"
    needs_attention = "needs_attention"
    succeeded = "succeeded"
    failed = "failed"
    aborted = "aborted"


TERMINAL = frozenset({JobState.succeeded, JobState.failed, JobState.aborted})
ACTIVE = frozenset({JobState.running, JobState.needs_attention})

TRANSITIONS: dict[JobState, frozenset[JobState]] = {
    JobState.queued: frozenset({JobState.running, JobState.failed, JobState.aborted}),
    # running -> queued: a claim whose worker never started, given back by the next supervisor.
    JobState.running: frozenset({JobState.queued, JobState.needs_attention, *TERMINAL}),
    JobState.needs_attention: frozenset({JobState.running, *TERMINAL}),
    JobState.succeeded: frozenset(),
    JobState.failed: frozenset(),
    JobState.aborted: frozenset(),
}


class IllegalTransition(Exception):
    """A request the job's state does not allow (HTTP 409)."""


def check_transition(current: JobState, new: JobState) -> None:
    if new not in TRANSITIONS[current]:
        raise IllegalTransition(f"a {current.value} job cannot become {new.value}")
