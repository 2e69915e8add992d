"""A person's input never fails a run, a failed or stopped run resumes, recovery is quick: the pipeline
against a real store (SQLite and PostgreSQL) with fake core steps that check marks with the real core."""
from __future__ import annotations

import socket

import pytest

from iters.store import claims
from iters.store import iterations as its
from iters.store import runs as runs_repo
from iters.store.marks import add_mark
from iters.store.models import Mark, Run
from iters_worker import pipeline
from iters_worker import store_ops as ops

from .conftest import FakeSteps, new_run
from .test_pipeline import ctx_for, drive

BAD_RULE = {"kind": "rule", "rule": "COUNT(action == 0) > 2"}  # the fake's trajectories only turn


def _awaiting(factory, ctx, run_id: int) -> int:
    drive(ctx, [("start_run", {"run_id": run_id})])
    with factory() as s:
        it = its.get_iteration(s, run_id, 1)
        assert it.status == "awaiting_feedback"
        return it.id


def _mark(factory, it_id: int, rank: int, expl: dict, start: int = 2, end: int = 5) -> int:
    with factory() as s:
        traj = its.trajectories_of(s, it_id)[rank]
        m = add_mark(s, it_id, traj.id, start, end, expl, None)
        s.commit()
        return m.id


def _submit(factory, run_id: int, i: int = 1) -> None:
    with factory() as s:
        assert its.begin_feedback(s, run_id, i)


def test_unusable_mark_is_rejected_and_the_iteration_awaits_feedback_again(any_store, settings):
    _, factory = any_store
    steps = FakeSteps()
    ctx = ctx_for(factory, settings, steps)
    run_id = new_run(factory)
    it_id = _awaiting(factory, ctx, run_id)
    good = _mark(factory, it_id, 0, {"kind": "action"})
    # more rounds than max_attempts: a rejection is not a failed attempt
    for round_ in range(settings.max_attempts + 1):
        bad = _mark(factory, it_id, 1, BAD_RULE)
        _submit(factory, run_id)
        assert pipeline.apply_feedback(ctx, run_id, 1) == []  # no PhaseError, no retry
        with factory() as s:
            it = its.get_iteration(s, run_id, 1)
            run = s.get(Run, run_id)
            assert (it.status, run.status, run.error) == ("awaiting_feedback", "awaiting_feedback", None)
            assert it.claimed_by is None
            m = s.get(Mark, bad)
            assert m.status == "rejected" and "do not satisfy their rule" in m.reason
            assert s.get(Mark, good).status == "pending" and s.get(Mark, good).reason is None
    assert ("feedback", 1) not in steps.calls
    # resubmitted as it is: the rejected marks are left out, the others are learned from
    _submit(factory, run_id)
    assert pipeline.apply_feedback(ctx, run_id, 1) == [("train_iteration", {"run_id": run_id, "iteration": 2})]
    with factory() as s:
        it = its.get_iteration(s, run_id, 1)
        assert it.status == "done" and it.metrics["feedback"]["marks"] == 1
        assert s.get(Mark, good).status == "applied"
        statuses = [m.status for m in its.marks_for_iteration(s, run_id, 1)]
        assert statuses == ["applied"] + ["rejected"] * (settings.max_attempts + 1)


def test_auto_run_goes_on_without_the_simulated_users_unusable_mark(any_store, settings):
    """An auto run has nobody to fix a mark: the rejected one is left out and the feedback re-applied."""
    _, factory = any_store
    steps = FakeSteps()
    ctx = ctx_for(factory, settings, steps)
    run_id = new_run(factory, auto=True, n=1)
    pipeline.start_run(ctx, run_id)
    assert pipeline.train_iteration(ctx, run_id, 1)
    with factory() as s:
        it = its.get_iteration(s, run_id, 1)
        bad = add_mark(s, it.id, its.trajectories_of(s, it.id)[2].id, 0, 3, BAD_RULE, None).id
        s.commit()
    assert drive(ctx, [("apply_feedback", {"run_id": run_id, "iteration": 1})]) == [
        ("apply_feedback", 1), ("apply_feedback", 1)]
    with factory() as s:
        assert s.get(Run, run_id).status == "done"
        assert s.get(Mark, bad).status == "rejected"
        assert its.get_iteration(s, run_id, 1).metrics["feedback"]["marks"] == 1


def test_errors_shown_to_users_carry_no_traceback_path_or_worker(any_store, settings):
    _, factory = any_store
    steps = FakeSteps()
    host = socket.gethostname()
    worker = f"{host}:4242"
    ctx = ctx_for(factory, settings, steps, worker=worker)
    run_id = new_run(factory)
    pipeline.start_run(ctx, run_id)
    steps.fail_next["train"] = 9
    steps.fail_message = (f" writing /srv/iters/artifacts/run_{run_id}/ckpt/iter_1/model.zip on {worker} "
                          f"(redis://user:secret@10.1.2.3:6379/0)\nsecond line")
    for _ in range(settings.max_attempts):
        with pytest.raises(pipeline.PhaseError):
            pipeline.train_iteration(ctx, run_id, 1)
    with factory() as s:
        run = s.get(Run, run_id)
        it = its.get_iteration(s, run_id, 1)
    assert run.status == "failed"
    for text in (run.error, it.last_error):
        assert "RuntimeError: injected train failure writing …/model.zip" in text
        for leak in ("Traceback", "/srv", "artifacts", worker, host, "secret", "10.1.2.3", "second line", ".py"):
            assert leak not in text, (leak, text)
    assert "train attempt 3 of 3" in run.error and f"POST /runs/{run_id}/resume" in run.error


def test_failed_run_resumes_once_the_cause_is_fixed(any_store, settings):
    _, factory = any_store
    steps = FakeSteps()
    ctx = ctx_for(factory, settings, steps)
    run_id = new_run(factory, n=2)
    pipeline.start_run(ctx, run_id)
    steps.fail_next["train"] = settings.max_attempts
    for _ in range(settings.max_attempts):
        with pytest.raises(pipeline.PhaseError):
            pipeline.train_iteration(ctx, run_id, 1)
    assert pipeline.train_iteration(ctx, run_id, 1) == []  # failed for good: nothing claims it
    with factory() as s:
        assert runs_repo.resume_run(s, run_id) == ("train_iteration", 1)
        run = s.get(Run, run_id)
        assert (run.status, run.error) == ("running", None)
        assert its.get_iteration(s, run_id, 1).status == "training"
        assert runs_repo.resume_run(s, run_id) is None  # idempotent: already going on
    assert pipeline.train_iteration(ctx, run_id, 1) == []
    with factory() as s:
        assert its.get_iteration(s, run_id, 1).status == "awaiting_feedback"
        assert s.get(Run, run_id).status == "awaiting_feedback"
        it_id = its.get_iteration(s, run_id, 1).id
    # a feedback phase that failed for good resumes at the feedback, with its marks
    _mark(factory, it_id, 0, {"kind": "action"})
    _submit(factory, run_id)
    steps.fail_next["feedback"] = settings.max_attempts
    for _ in range(settings.max_attempts):
        with pytest.raises(pipeline.PhaseError):
            pipeline.apply_feedback(ctx, run_id, 1)
    with factory() as s:
        assert s.get(Run, run_id).status == "failed"
        assert runs_repo.resume_run(s, run_id) == ("apply_feedback", 1)
        assert its.get_iteration(s, run_id, 1).status == "shaping"
    assert drive(ctx, [("apply_feedback", {"run_id": run_id, "iteration": 1})]) == [
        ("apply_feedback", 1), ("train_iteration", 2)]
    with factory() as s:
        assert its.get_iteration(s, run_id, 1).metrics["feedback"]["marks"] == 1
    _submit(factory, run_id, 2)
    drive(ctx, [("apply_feedback", {"run_id": run_id, "iteration": 2})])
    with factory() as s:
        assert s.get(Run, run_id).status == "done"
        with pytest.raises(runs_repo.RunNotResumable) as e:
            runs_repo.resume_run(s, run_id)
        assert e.value.reason == "done"


def test_stopped_run_resumes_where_it_stood(any_store, settings):
    _, factory = any_store
    steps = FakeSteps()
    ctx = ctx_for(factory, settings, steps)
    run_id = new_run(factory)
    pipeline.start_run(ctx, run_id)

    def stop_now(i: int) -> None:
        with factory() as s:
            runs_repo.stop_run(s, run_id)

    steps.on_train = stop_now
    for _ in range(settings.max_attempts + 1):  # stop and resume more often than max_attempts
        with pytest.raises(pipeline.RunStopped):
            pipeline.train_iteration(ctx, run_id, 1)
        with factory() as s:
            assert s.get(Run, run_id).status == "stopped"
            assert runs_repo.resume_run(s, run_id) == ("train_iteration", 1)
            assert s.get(Run, run_id).status == "running"
    steps.on_train = None
    assert pipeline.train_iteration(ctx, run_id, 1) == []
    with factory() as s:
        assert its.get_iteration(s, run_id, 1).status == "awaiting_feedback"
        runs_repo.stop_run(s, run_id)
        assert runs_repo.resume_run(s, run_id) is None  # nothing to enqueue: it awaits feedback
        assert s.get(Run, run_id).status == "awaiting_feedback"
        # a stopped run's worker still finishing its chunk holds a live claim: retry later
        it = its.get_iteration(s, run_id, 1)
        it.status = "training"
        s.commit()
        assert claims.claim_iteration(s, run_id, 1, "train", "busy-worker")
        runs_repo.stop_run(s, run_id)
        with pytest.raises(runs_repo.RunNotResumable) as e:
            runs_repo.resume_run(s, run_id, stale_after_s=60)
        assert e.value.reason == "claimed"
        assert runs_repo.resume_run(s, run_id, stale_after_s=0) == ("train_iteration", 1)


def test_a_second_death_in_another_phase_is_recovered_at_once(any_store, settings):
    """The re-enqueue throttle is per (iteration, task, claim), not per iteration."""
    _, factory = any_store
    settings.requeue_after_s = 600.0
    ctx = ctx_for(factory, settings, FakeSteps())
    run_id = new_run(factory)
    pipeline.start_run(ctx, run_id)
    with factory() as s:  # a worker dies mid-chunk
        assert isinstance(ops.claim(s, run_id, 1, "train", "dead1", stale_after_s=60, max_attempts=3), ops.Claim)
    settings.stale_after_s = 0.0
    assert pipeline.recover(ctx) == [("train_iteration", {"run_id": run_id, "iteration": 1})]
    assert pipeline.recover(ctx) == []  # once per claim and period
    with factory() as s:  # the re-enqueued chunk's worker dies too
        assert isinstance(ops.claim(s, run_id, 1, "train", "dead2", stale_after_s=0, max_attempts=3), ops.Claim)
    assert pipeline.recover(ctx) == [("train_iteration", {"run_id": run_id, "iteration": 1})]
    assert pipeline.train_iteration(ctx, run_id, 1) == []  # a third worker takes dead2's claim over
    _submit(factory, run_id)
    with factory() as s:  # a worker dies during shaping
        assert isinstance(ops.claim(s, run_id, 1, "feedback", "dead3", stale_after_s=60, max_attempts=3), ops.Claim)
    assert pipeline.recover(ctx) == [("apply_feedback", {"run_id": run_id, "iteration": 1})]


def test_an_unsent_follow_up_is_sent_by_the_next_sweep(any_store, settings):
    """A follow-up the broker did not take is noted; the sweep sends it without waiting for the work to
    look abandoned, and keeps trying while the broker stays down."""
    _, factory = any_store
    settings.requeue_after_s = 600.0
    ctx = ctx_for(factory, settings, FakeSteps())
    run_id = new_run(factory, auto=True, n=2)
    pipeline.start_run(ctx, run_id)
    follow = pipeline.train_iteration(ctx, run_id, 1)
    assert follow == [("apply_feedback", {"run_id": run_id, "iteration": 1})]
    assert pipeline.recover(ctx) == []  # not abandoned yet (and nothing noted)
    with factory() as s:
        its.note_enqueue_failed(s, run_id, 1)
    down = lambda tasks: list(tasks)  # noqa: E731 - the broker is still down: nothing sent
    assert pipeline.recover(ctx, send=down) == []
    up = lambda tasks: []  # noqa: E731
    assert pipeline.recover(ctx, send=up) == follow
    assert pipeline.recover(ctx, send=up) == []  # sent: throttled again
    assert pipeline.apply_feedback(ctx, run_id, 1) == [("train_iteration", {"run_id": run_id, "iteration": 2})]
