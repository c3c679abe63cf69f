"""The simulator: the compiled lock-step loop of Sec. 4 and what it is built from.

Per plant step: every ``control_every`` steps the team tick (:mod:`safehull.control.team`)
runs every follower's law once on the broadcast bus (zero-order hold in between); the
recorder counts and logs (:mod:`.recorder`); the plant advances (:mod:`.plant_types`). The loop
(:mod:`.loop`) is one numba function over a range of steps, so Python only calls it once per
chunk (:mod:`.drive`: progress, Ctrl-C, streaming) and nothing runs in Python per step.

Its state has three owners (:mod:`.state`): the plant's true state, the controllers' state
and commands with the bus they broadcast, and the recorder. The parts are built once from a
Scenario's derived design (:mod:`.assemble`), never from its file configuration; the plant
is chosen there by its type, so the loop is compiled for that type with no per-step branch.
Between the followers sits the link model (:mod:`.comms`); RotorPy's lock-step loop is
:mod:`.rotorpy_peer`.
"""
