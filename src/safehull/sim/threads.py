"""How many threads a run uses (sim.crew): the caller's count, else ``$SAFEHULL_THREADS``, else
the automatic choice: the usable cores for a team large enough to share them (where their
loop is compiled), one below.

Every count gives the same result bit for bit; the choice is only about time. A thread pays
for itself where its block's laws outweigh the crew's meetings (two barriers a control
period, two a plant step) and the work that stays on the calling thread; below
:data:`FOLLOWERS_PER_THREAD` followers a thread it does not (measured: see the constant).
"""

from __future__ import annotations

import os

#: The environment variable that sets a run's threads where the caller does not.
THREADS_VARIABLE = "SAFEHULL_THREADS"
#: The value (of the option or the variable) that asks for the automatic choice.
AUTO = "auto"
#: The fewest followers per thread at which the automatic choice adds a thread.
FOLLOWERS_PER_THREAD = 250


def usable_cores() -> int:
    """The cores this process may run on (its affinity where the system has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def auto_threads(followers: int, cores: int | None = None) -> int:
    """The automatic choice for a team of ``followers``: one thread per
    :data:`FOLLOWERS_PER_THREAD` followers, at most the usable cores, at least one."""
    cores = usable_cores() if cores is None else cores
    return max(1, min(int(cores), int(followers) // FOLLOWERS_PER_THREAD))


def threaded_loop_compiled() -> bool:
    """Whether the loop of a run on several threads (sim.crew) is compiled on disk."""
    from safehull._numba_cache import has_cached_function

    return has_cached_function("crew", "run_steps_crewed")


def requested_threads(threads: int | str | None = None) -> int | str:
    """What was asked for: ``threads`` if given, else ``$SAFEHULL_THREADS`` (unless empty),
    else :data:`AUTO`; a whole number >= 1 or :data:`AUTO`. Anything else is a ValueError naming
    where it came from."""
    source, value = "threads", threads
    if value is None:
        # (set but empty, as ``SAFEHULL_THREADS= safehull run ...``, reads as unset)
        source, value = THREADS_VARIABLE, os.environ.get(THREADS_VARIABLE, "").strip() or AUTO
    if isinstance(value, str) and value.strip().lower() == AUTO:
        return AUTO
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    try:
        if isinstance(value, bool) or isinstance(value, float):
            raise ValueError
        count = int(str(value).strip())
    except ValueError:
        raise ValueError(
            f"{source} = {value!r} is not a whole number of threads (or {AUTO!r})"
        ) from None
    if count < 1:
        raise ValueError(f"{source} = {value!r}: a run needs at least one thread")
    return count


def run_threads(threads: int | str | None = None, followers: int = 1) -> int:
    """The threads a run of ``followers`` uses (:func:`requested_threads`, the automatic
    choice resolved by :func:`auto_threads`); at most one per follower.

    The automatic choice takes several threads only where their loop is compiled already
    (``safehull warmup threads``, or any run asked for several): it never starts a
    compilation of minutes for a run that one thread gives, bit for bit, the same. A count
    asked for is taken as it is."""
    count = requested_threads(threads)
    if count == AUTO:
        count = 1 if held_back(followers) else auto_threads(followers)
    return max(1, min(int(count), int(followers)))


def held_back(followers: int) -> int:
    """The threads the automatic choice would give a run of ``followers`` but holds back
    because their loop is not compiled yet (0 where it holds nothing back)."""
    count = auto_threads(followers)
    return count if count > 1 and not threaded_loop_compiled() else 0
