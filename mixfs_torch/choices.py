"""The named choices of the configs, each one table, without torch.

They live apart from the code that uses them so that the process that composes configs and
launches jobs (a Hydra sweep's) starts without importing torch. The schema's rules
(``rules.one_of``) are made from these tables; nothing repeats their names.
"""

from __future__ import annotations

from enum import Enum


class PlanOrder(str, Enum):
    """``sequential``: Alg. 1's order, each predecessor's update seen by the next (the default,
    and the definition). ``parallel``: all predecessors of a popped feature from the same
    ``theta`` at once, an approximation with fewer sequential steps (on a CPU with 25 runs it is
    slower: it gathers every unit's column per pop; see docs/performance.md).
    ``reference``: Alg. 1's sequential order written out as the algorithm reads it (pop, then
    for each ``j`` in increasing order the backup and the queue put), the plain twin of
    ``sequential``: equal to it up to float round-off, slow, for reading and testing."""

    sequential = "sequential"
    parallel = "parallel"
    reference = "reference"


class UpdateRule(str, Enum):
    """How MixFS learns.

    ``two_step``: Alg. 2, the state part from the state error, then ``dF_a`` from the feature
    error. ``autograd``: one SGD step on the feature loss over all parameters together.
    """

    two_step = "two_step"
    autograd = "autograd"


class Optimizer(str, Enum):
    """The autograd rule's optimizer (torch.optim's rule, per slice: ``models.optim``)."""

    sgd = "sgd"
    adam = "adam"
    rmsprop = "rmsprop"


class OnNonFinite(str, Enum):
    """What a job does when a run's learned tensors become NaN or infinite."""

    stop = "stop"  # save metrics.json and a checkpoint, then stop with an error
    drop = "drop"  # leave that run out and go on with the others


class ResumeCode(str, Enum):
    """What ``resume`` does with a job whose own code changed since its checkpoint (a class
    from outside the package with another source digest, or another class: ``provenance``'s
    ``code``). ``refuse``: the clean exit, one line naming the part, the class and both
    digests. ``continue``: the job goes on with the new code, and its provenance keeps both."""

    refuse = "refuse"
    go_on = "continue"  # (continue is Python's word)


class KernelPath(str, Enum):
    """How a step is computed on the CPU (``mixfs_torch.kernels``). ``compiled``: the compiled
    kernels, built on first use (where no C compiler is found, or on a GPU, the torch path, said
    once). ``torch``: the torch methods alone, the definitions."""

    compiled = "compiled"
    torch = "torch"


class RewardSignal(str, Enum):
    """What the Gymnasium bridge's learner learns from (``env.reward``).

    ``gymnasium``: the env's own reward. ``failure``: the failure signal of Barto, Sutton and
    Anderson (1983), -1 on the step that terminates the episode and 0 on every other (a
    truncation included), for a task whose termination is a failure (CartPole's pole falling;
    not Acrobot's or Mountain Car's, where it is the goal). Either way an episode's score (its
    ``returns`` in ``metrics.json``) is the env's own return: CartPole's episode length."""

    gymnasium = "gymnasium"
    failure = "failure"


#: the names of torch's dtypes a config may ask for
DTYPES = ("float32", "float64")

#: the named maps of the 2-D maze (``env.map``), each a list of wall segments ``[x1, y1, x2, y2]``:
#: the maze (``envs.maze2d``) builds its walls from it, and the schema's rules check a map's
#: name and that no wall passes through the start or the goal from it, without importing the
#: tasks
MAPS: dict[str, list[list[float]]] = {
    "wall": [[-0.1, 1.0, 0.1, -0.2]],
    "open": [],
}
