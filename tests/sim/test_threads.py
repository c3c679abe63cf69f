"""How many threads a run uses (sim.threads): the option, then ``$SAFEHULL_THREADS``, then the
automatic choice (the usable cores for a team large enough to share them)."""

from __future__ import annotations

import pytest

import safehull
import safehull.run
from safehull.cli.main import main
from safehull.sim import threads as thread_choice
from safehull.sim.threads import (
    AUTO,
    FOLLOWERS_PER_THREAD,
    THREADS_VARIABLE,
    auto_threads,
    requested_threads,
    run_threads,
)


def test_the_count_comes_from_the_option_then_the_environment_then_the_automatic_choice(
    monkeypatch,
):
    monkeypatch.delenv(THREADS_VARIABLE, raising=False)
    assert requested_threads() == AUTO
    monkeypatch.setenv(THREADS_VARIABLE, " 4 ")
    assert requested_threads() == 4 and requested_threads(2) == 2 and requested_threads(3.0) == 3
    assert requested_threads("Auto") == AUTO  # the option wins over the variable
    monkeypatch.setenv(THREADS_VARIABLE, " AUTO ")
    assert requested_threads() == AUTO and requested_threads(1) == 1
    monkeypatch.setenv(THREADS_VARIABLE, "  ")  # set but empty: as unset
    assert requested_threads() == AUTO
    monkeypatch.setenv(THREADS_VARIABLE, "many")
    with pytest.raises(ValueError, match=f"{THREADS_VARIABLE} = 'many'"):
        requested_threads()
    for bad in (0, True, 2.5, "automatic", -1):
        with pytest.raises(ValueError, match="threads = "):
            requested_threads(bad)


@pytest.mark.parametrize("cores", [1, 2, 3, 16])
def test_the_automatic_choice_adds_a_thread_per_block_of_followers_up_to_the_cores(cores):
    per = FOLLOWERS_PER_THREAD
    assert auto_threads(3, cores) == 1  # the paper's team: one thread
    assert auto_threads(per - 1, cores) == 1
    assert auto_threads(2 * per - 1, cores) == 1  # a second thread once each has a full block
    assert auto_threads(2 * per, cores) == min(2, cores)
    assert auto_threads(10_000, cores) == min(10_000 // per, cores)
    for n in range(0, 5 * per, 37):  # never more than the cores, never fewer than one
        assert 1 <= auto_threads(n, cores) <= cores
        assert auto_threads(n, cores) <= max(1, n // per)


def test_a_run_resolves_auto_with_its_team_and_never_has_more_threads_than_followers(
    monkeypatch,
):
    monkeypatch.setattr(thread_choice, "usable_cores", lambda: 8)
    monkeypatch.setattr(thread_choice, "threaded_loop_compiled", lambda: True)
    monkeypatch.delenv(THREADS_VARIABLE, raising=False)
    assert run_threads(None, 3) == 1
    assert run_threads(None, 2 * FOLLOWERS_PER_THREAD) == 2
    assert run_threads(AUTO, 100 * FOLLOWERS_PER_THREAD) == 8
    assert run_threads(64, 3) == 3 and run_threads(2, 3) == 2
    monkeypatch.setenv(THREADS_VARIABLE, "5")
    assert run_threads(None, 3) == 3 and run_threads(None, 1000) == 5


def test_the_automatic_choice_starts_no_compilation_a_count_asked_for_does(monkeypatch):
    """Where the threaded loop is not compiled, auto gives one thread (the same result, no
    minutes of compiling); a count asked for is taken as it is."""
    monkeypatch.setattr(thread_choice, "usable_cores", lambda: 8)
    monkeypatch.setattr(thread_choice, "threaded_loop_compiled", lambda: False)
    monkeypatch.delenv(THREADS_VARIABLE, raising=False)
    assert run_threads(None, 100 * FOLLOWERS_PER_THREAD) == 1
    assert run_threads(AUTO, 100 * FOLLOWERS_PER_THREAD) == 1
    assert run_threads(4, 100 * FOLLOWERS_PER_THREAD) == 4


def test_the_threaded_loop_is_looked_for_where_a_run_on_threads_compiles_it(cache_lookups):
    assert thread_choice.threaded_loop_compiled()
    # what sim.drive.run_engine checks before it compiles the crew (its on_compile notice)
    assert cache_lookups == [("crew", "run_steps_crewed")]


class _AskedError(Exception):
    pass


def test_simulate_hands_the_engine_the_count_resolved_for_its_team(monkeypatch):
    """The scenario's team size reaches the automatic choice (not a default of one)."""
    asked = []

    def engine(scenario, **kwargs):
        asked.append((scenario.n_followers, kwargs["threads"]))
        raise _AskedError

    monkeypatch.setattr(safehull.run, "run_engine", engine)
    monkeypatch.setattr(thread_choice, "usable_cores", lambda: 2)
    monkeypatch.setattr(thread_choice, "threaded_loop_compiled", lambda: True)
    monkeypatch.delenv(THREADS_VARIABLE, raising=False)
    for name in ("paper-ecbf", "swarm-1000"):
        with pytest.raises(_AskedError):
            safehull.simulate(safehull.load_scenario(name), stream=False)
    assert asked == [(3, 1), (1000, 2)]


def test_only_runs_whose_periods_threads_can_share_take_threads():
    """The RotorPy lock-step and the team's centralized QP run on one thread whatever is
    asked (their drivers take no count); the CLI then says nothing about threads."""
    from safehull.run import shares_periods

    assert shares_periods(safehull.load_scenario("swarm-1000"))
    assert not shares_periods(safehull.load_scenario("paper-ecbf-rotorpy"))
    central = safehull.load_scenario("swarm-100", {"safety.method": "centralized"})
    assert not shares_periods(central)


def test_the_command_line_takes_auto_and_a_sweep_runs_each_run_on_one_thread(
    monkeypatch, tmp_path, capsys
):
    asked = []
    monkeypatch.setattr(thread_choice, "usable_cores", lambda: 2)
    monkeypatch.setattr(thread_choice, "threaded_loop_compiled", lambda: False)

    def simulate(scenario, **kwargs):
        asked.append(kwargs.get("threads"))
        raise _AskedError

    monkeypatch.setattr(safehull.run, "simulate", simulate)
    monkeypatch.setenv(THREADS_VARIABLE, "7")
    # (the stand-in's exception is the command's internal error: exit 1)
    assert main(["run", "paper-ecbf", "--threads", "auto", "--out", str(tmp_path / "r")]) == 1
    assert "on one thread" not in capsys.readouterr().err  # three followers: one thread anyway
    monkeypatch.delenv(THREADS_VARIABLE)
    assert main(["run", "swarm-1000", "--out", str(tmp_path / "s")]) == 1
    # a team the automatic choice would share, its loop not compiled: said, one thread
    assert "on one thread: 2 would share this run" in capsys.readouterr().err
    # more threads asked for than the cores: said (they take turns), and taken
    assert main(["run", "swarm-1000", "--threads", "3", "--out", str(tmp_path / "t")]) == 1
    assert "3 threads on 2 usable core(s): they take turns" in capsys.readouterr().err
    assert main(["run", "paper-ecbf", "--threads", "64", "--out", str(tmp_path / "u")]) == 1
    assert "3 threads on 2 usable core(s)" in capsys.readouterr().err  # one per follower
    from safehull.sweep import run_one

    row = run_one("paper-ecbf", {}, {}, None)
    # the sweep's workers are one process per core already: each run on one thread
    assert asked == [AUTO, AUTO, 3, 64, 1]
    assert row["status"] == "error" and "_AskedError" in row["error"]
