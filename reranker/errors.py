"""Project exceptions raised at public boundaries.

Hot loops (IK, feasibility, execution) return status enums and reports; the
public API validates its input and raises one of these with a message that
names what was wrong and what is valid.
"""

import sys
from pathlib import Path


class RerankerError(Exception):
    """Base class of every error this project raises on purpose."""


class InvalidTrajectoryError(RerankerError, ValueError):
    """A planned end-effector trajectory has the wrong shape, dtype or values."""


class InvalidInputError(RerankerError, ValueError):
    """An input other than a trajectory (image, text, configuration...) is invalid."""


class UnknownNameError(RerankerError, KeyError):
    """A name (robot, object, task family, encoder...) is not registered."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable.
        return str(self.args[0]) if self.args else ""


class UnknownKeyError(InvalidInputError, UnknownNameError):
    """A config holds a key its dataclass does not define (``reranker.config_io.from_dict``)."""


class AssetNotFoundError(RerankerError, FileNotFoundError):
    """A file that an installed package should provide could not be found."""


class CheckpointError(RerankerError, ValueError):
    """A checkpoint file is missing, corrupt, or does not match its config."""


class ScorerWorkerError(RerankerError, RuntimeError):
    """The scorer's worker process died, stopped answering, or could not be restarted."""


class ResumeError(RerankerError, ValueError):
    """A work folder holds a run made with another configuration or another version of the code."""


class EnvStateError(RerankerError, RuntimeError):
    """An environment was used out of order: stepped before ``reset`` or after its episode ended."""


class RerankerWarning(UserWarning):
    """Something the user should know that does not stop the call (a missing calibration, an input
    that looks like it follows another convention)."""


def config_error(error: RerankerError) -> BaseException:
    """``error`` itself in Python code; under a LeRobot command, a ``SystemExit`` that prints it as one line
    (``lerobot-eval: error: ...``, exit status 2) instead of draccus' traceback. ``raise config_error(E(...))``."""
    command = Path(sys.argv[0]).name.replace("_", "-") if sys.argv and sys.argv[0] else ""
    if command.startswith("lerobot-"):
        print(f"{command.removesuffix('.py')}: error: {error}", file=sys.stderr)
        return SystemExit(2)
    return error
