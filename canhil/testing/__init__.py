"""HIL tests users write: a bench of a loop, a stimulus, expectations judged from the bus log.

The pytest plugin (:mod:`canhil.testing.plugin`, registered as the ``pytest11`` entry point
``canhil``) gives every test a ``hil`` fixture; ``hil.bench("etc")`` is a :class:`Bench`. The
vocabulary is in ``docs/writing-tests.md``.
"""

from canhil.testing.bench import Bench, Mark, RealBus, VerdictFailed
from canhil.testing.loops import Loop, get_loop, load_loops, register_loop
from canhil.testing.profiles import Profile, constant, from_csv, from_log, piecewise_linear, ramp, steps
from canhil.testing.replay import Replay, load_replay

__all__ = [
    "Bench", "Loop", "Mark", "Profile", "RealBus", "Replay", "VerdictFailed", "constant", "from_csv", "from_log",
    "get_loop", "load_loops", "load_replay", "piecewise_linear", "ramp", "register_loop", "steps",
]
