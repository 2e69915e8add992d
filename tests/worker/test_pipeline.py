"""The orchestration of a run's phases against a real SQLite store, with fake core steps."""
from __future__ import annotations

import pytest

from iters.store import iterations as its
from iters.store.marks import add_mark
from iters.store.models import Run, User
from iters_worker import pipeline
from iters_worker import store_ops as ops

from .conftest import FakeSteps, new_run


def ctx_for(factory, settings, steps, worker="w1"):
    return pipeline.Context(session_factory=factory, settings=settings, worker=worker, steps=steps)


def drive(ctx, first):
    """Run follow-ups in order until none is left (what the Celery adapter does via the broker)."""
    queue = list(first)
    done = []
    while queue:
        name, kw = queue.pop(0)
        done.append((name, kw.get("iteration", 0)))
        fn = getattr(pipeline, name)
        queue.extend(fn(ctx, *kw.values()))
    return done


def test_manual_run_two_iterations(any_store, settings):
    _, factory = any_store
    steps = FakeSteps()
    ctx = ctx_for(factory, settings, steps)
    run_id = new_run(factory, evaluate_baselines=True)
    assert drive(ctx, [("start_run", {"run_id": run_id})]) == [("start_run", 0), ("train_iteration", 1)]
    with factory() as s:
        it = its.get_iteration(s, run_id, 1)
        assert it.status == "awaiting_feedback" and it.progress == 1.0 and it.steps_done == 300
        assert it.metrics["env_return"] == -9.0 and "baselines" in it.metrics
        assert set(it.timings["train"]) >= {"train_s", "unroll_s", "evaluate_s", "store_summary_s", "train_sys_s", "train_gc_s", "train_gc_full_passes"}
        assert s.get(Run, run_id).status == "awaiting_feedback"
        rows = its.trajectories_of(s, it.id)
        assert len(rows) == 3
        add_mark(s, it.id, rows[1].id, 2, 5, {"kind": "action"}, None)
        s.commit()
    # apply_feedback before submit: nothing happens
    assert pipeline.apply_feedback(ctx, run_id, 1) == []
    with factory() as s:
        assert its.begin_feedback(s, run_id, 1)
    assert drive(ctx, [("apply_feedback", {"run_id": run_id, "iteration": 1})]) == [
        ("apply_feedback", 1), ("train_iteration", 2)]
    with factory() as s:
        it = its.get_iteration(s, run_id, 1)
        assert it.status == "done" and it.metrics["feedback"]["marks"] == 1
        assert it.metrics["feedback"]["rs_loss"] == 0.5 and "feedback_s" in it.timings["feedback"]
        assert its.get_iteration(s, run_id, 2).status == "awaiting_feedback"
        assert its.begin_feedback(s, run_id, 2)
    drive(ctx, [("apply_feedback", {"run_id": run_id, "iteration": 2})])
    with factory() as s:
        assert s.get(Run, run_id).status == "done"
        assert its.get_iteration(s, run_id, 3) is None
    assert steps.calls == [("init", 0), ("baselines", 0), ("train", 1), ("feedback", 1), ("train", 2),
                           ("feedback", 2)]
    # baselines are cached in the store: a second run with the same config does not train them
    run2 = new_run(factory, evaluate_baselines=True)
    pipeline.start_run(ctx, run2)
    assert steps.calls.count(("baselines", 0)) == 1


def test_duplicates_are_noops(any_store, settings):
    _, factory = any_store
    steps = FakeSteps()
    ctx = ctx_for(factory, settings, steps)
    run_id = new_run(factory)
    drive(ctx, [("start_run", {"run_id": run_id})])
    # redelivered messages of finished phases
    assert pipeline.start_run(ctx, run_id) == []
    assert pipeline.train_iteration(ctx, run_id, 1) == []
    assert steps.calls == [("init", 0), ("train", 1)]


def test_busy_claim_refused_and_stale_claim_taken_over(any_store, settings):
    _, factory = any_store
    ctx_a = ctx_for(factory, settings, FakeSteps(), worker="A")
    run_id = new_run(factory)
    pipeline.start_run(ctx_a, run_id)
    with factory() as s:
        c = ops.claim(s, run_id, 1, "train", "A", stale_after_s=60, max_attempts=3)
        assert isinstance(c, ops.Claim)
        # B sees a live claim
        r = ops.claim(s, run_id, 1, "train", "B", stale_after_s=60, max_attempts=3)
        assert isinstance(r, ops.ClaimRefused) and r.reason == "busy"
        # A died long ago: B takes over, and A's fenced writes fail
        c2 = ops.claim(s, run_id, 1, "train", "B", stale_after_s=0.0, max_attempts=3)
        assert isinstance(c2, ops.Claim) and c2.attempt == 2
        assert not ops.set_progress(s, c, 10, 100)
        with pytest.raises(ops.ClaimLost):
            ops.record(s, c, status="awaiting_feedback")


def test_retries_capped_with_reason(any_store, settings):
    _, factory = any_store
    steps = FakeSteps()
    ctx = ctx_for(factory, settings, steps)
    run_id = new_run(factory)
    pipeline.start_run(ctx, run_id)
    steps.fail_next["train"] = 5
    for attempt in (1, 2, 3):
        with pytest.raises(pipeline.PhaseError) as e:
            pipeline.train_iteration(ctx, run_id, 1)
        assert e.value.final == (attempt == 3)
        with factory() as s:
            assert f"attempt {attempt}" in its.get_iteration(s, run_id, 1).last_error
    with factory() as s:
        it = its.get_iteration(s, run_id, 1)
        assert it.status == "failed" and "injected train failure" in it.last_error
        assert s.get(Run, run_id).status == "failed"
    assert pipeline.train_iteration(ctx, run_id, 1) == []


def test_retry_then_success(any_store, settings):
    _, factory = any_store
    steps = FakeSteps()
    ctx = ctx_for(factory, settings, steps)
    run_id = new_run(factory, auto=True, n=1)
    pipeline.start_run(ctx, run_id)
    steps.fail_next["feedback"] = 1
    assert pipeline.train_iteration(ctx, run_id, 1) == [("apply_feedback", {"run_id": run_id, "iteration": 1})]
    with pytest.raises(pipeline.PhaseError):
        pipeline.apply_feedback(ctx, run_id, 1)
    assert pipeline.apply_feedback(ctx, run_id, 1) == []
    with factory() as s:
        it = its.get_iteration(s, run_id, 1)
        assert it.status == "done" and s.get(Run, run_id).status == "done"
        claims = [c["phase"] for c in it.claims]
        assert claims == ["init", "train", "feedback", "feedback"]


def test_auto_run_marks_by_simulated_user(any_store, settings):
    _, factory = any_store
    ctx = ctx_for(factory, settings, FakeSteps())
    run_id = new_run(factory, auto=True, n=2)
    drive(ctx, [("start_run", {"run_id": run_id})])
    with factory() as s:
        assert s.get(Run, run_id).status == "done"
        marks = its.marks_for_iteration(s, run_id, 1)
        assert len(marks) == 1 and marks[0].explanation == {"kind": "action"}
        assert marks[0].end_step - marks[0].start_step == 3
        assert s.get(User, marks[0].author_id).name == "simulated-user"
        assert its.get_iteration(s, run_id, 2).metrics["feedback"]["marks"] == 1


def test_auto_run_asks_the_simulated_user_it_names(any_store, settings):
    """runs.simulated_user picks one of the task's user_variants instead of its default user."""
    import dataclasses

    from iters.core.envs import get_task

    _, factory = any_store
    asked: list[int] = []

    def quiet_user(trajectories, l):
        asked.append(len(trajectories))
        return []

    steps = FakeSteps()
    steps.task = lambda env: dataclasses.replace(get_task(env), user_variants={"quiet": quiet_user})
    ctx = ctx_for(factory, settings, steps)
    run_id = new_run(factory, auto=True, n=2, simulated_user="quiet")
    drive(ctx, [("start_run", {"run_id": run_id})])
    with factory() as s:
        assert s.get(Run, run_id).status == "done"
        assert its.marks_for_iteration(s, run_id, 1) == [] and len(asked) == 2


def test_stop_at_next_safe_point(any_store, settings):
    _, factory = any_store
    steps = FakeSteps()
    ctx = ctx_for(factory, settings, steps)
    run_id = new_run(factory)
    pipeline.start_run(ctx, run_id)

    def stop_now(i: int) -> None:
        with factory() as s:
            from iters.store.runs import stop_run

            stop_run(s, run_id)

    steps.on_train = stop_now
    with pytest.raises(pipeline.RunStopped):
        pipeline.train_iteration(ctx, run_id, 1)
    with factory() as s:
        it = its.get_iteration(s, run_id, 1)
        assert it.claimed_by is None and it.status == "training" and "stopped" in it.last_error
        assert s.get(Run, run_id).status == "stopped"
    assert pipeline.train_iteration(ctx, run_id, 1) == []


def test_recover_finds_abandoned_work(any_store, settings):
    _, factory = any_store
    ctx = ctx_for(factory, settings, FakeSteps())
    run_id = new_run(factory)
    pipeline.start_run(ctx, run_id)
    with factory() as s:  # a worker claims chunk 1, then dies
        assert isinstance(ops.claim(s, run_id, 1, "train", "dead", stale_after_s=60, max_attempts=3),
                          ops.Claim)
    assert pipeline.recover(ctx) == []  # heartbeat still fresh
    settings.stale_after_s = 0.0
    assert pipeline.recover(ctx) == [("train_iteration", {"run_id": run_id, "iteration": 1})]
    assert pipeline.recover(ctx) == []  # re-enqueued once per requeue period, not on every sweep
    assert pipeline.train_iteration(ctx, run_id, 1) == []
    with factory() as s:
        it = its.get_iteration(s, run_id, 1)
        assert it.status == "awaiting_feedback"
        assert [c["attempt"] for c in it.claims if c["phase"] == "train"] == [1, 2]
    assert pipeline.recover(ctx) == []  # waiting for the user is not abandoned


def test_recover_lost_follow_up(any_store, settings):
    """A worker died between committing iteration 1's feedback and enqueueing chunk 2."""
    _, factory = any_store
    ctx = ctx_for(factory, settings, FakeSteps())
    run_id = new_run(factory, auto=True, n=2)
    pipeline.start_run(ctx, run_id)
    assert pipeline.train_iteration(ctx, run_id, 1)  # -> apply_feedback, which we "lose"
    pipeline.apply_feedback(ctx, run_id, 1)  # its follow-up train_iteration(2) is "lost" too
    assert pipeline.recover(ctx) == []  # not quiet for requeue_after_s yet
    settings.requeue_after_s = 0.0
    assert pipeline.recover(ctx) == [("train_iteration", {"run_id": run_id, "iteration": 2})]
    # a run created whose start_run message was lost
    run2 = new_run(factory)
    assert ("start_run", {"run_id": run2}) in pipeline.recover(ctx)


@pytest.mark.parametrize("bad", [-5, 1e300])
def test_env_kwargs_the_environment_rejects_stop_the_run_with_what_to_fix_without_attempts(any_store, settings,
                                                                                            bad):
    """Stored past the API's check (whose process may lack the environment's package): the worker's check
    before the run starts stops it, once, saying what to fix; nothing is trained, no attempt is spent."""
    _, factory = any_store
    steps = FakeSteps()
    ctx = ctx_for(factory, settings, steps)
    run_id = new_run(factory, env="inventory", l=7, env_kwargs={"demand_mean": bad})
    assert pipeline.start_run(ctx, run_id) == []
    with factory() as s:
        run = s.get(Run, run_id)
        assert run.status == "stopped" and "demand_mean" in run.error and "Start a new run" in run.error
        assert "Traceback" not in run.error and "/" not in run.error.split("env_kwargs")[0]
        it = its.get_iteration(s, run_id, 1)
        assert it.claimed_by is None and it.status != "failed"
    assert steps.calls == []
    assert pipeline.start_run(ctx, run_id) == []  # a redelivered task: the run is stopped, nothing runs
    assert steps.calls == []
    # a good run next to it starts as before
    ok = new_run(factory, env="inventory", l=7, env_kwargs={"demand_mean": 30.0})
    assert drive(ctx, [("start_run", {"run_id": ok})]) == [("start_run", 0), ("train_iteration", 1)]


def test_each_phase_reports_what_it_is_doing(any_store, settings):
    """The core's progress reports land in the iteration's activity, one phase after another, with the
    claim that wrote them; a stopped run ends a phase at its next report."""
    _, factory = any_store
    seen: list[tuple[str, int, int]] = []

    class Watching(FakeSteps):
        def evaluate(self, cfg, i, progress=None):
            def spy(phase, done, total):
                with factory() as s:
                    before = (its.get_iteration(s, cfg["run"], i).timings or {}).get("activity")
                seen.append((before["phase"], before["done"], before["total"]))  # training's last figure
                return progress(phase, done, total)
            return super().evaluate(cfg, i, spy)

    ctx = ctx_for(factory, settings, Watching())
    run_id = new_run(factory)
    drive(ctx, [("start_run", {"run_id": run_id})])
    with factory() as s:
        act = its.get_iteration(s, run_id, 1).timings["activity"]
    assert seen == [("training", 300, 300)]
    assert (act["phase"], act["done"], act["total"], act["claim"]) == ("evaluating", 5, 5, 1)

    class StopsWhileBuilding(FakeSteps):
        def init_run(self, cfg, progress=None):
            with factory() as s:
                s.get(Run, cfg["run"]).status = "stopped"
                s.commit()
            progress("b0", 1, 3)

    ctx = ctx_for(factory, settings, StopsWhileBuilding())
    stopped = new_run(factory)
    with pytest.raises(pipeline.RunStopped):
        pipeline.start_run(ctx, stopped)
