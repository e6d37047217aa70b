"""The exceptions of ``diffusion_edfs``.

Every error raised by the package is an :class:`EdfError`; its message is the whole chain of
context of the underlying Rust error (what was being done, then why it failed), naming the
file, field or argument involved.
"""

from __future__ import annotations

__all__ = [
    "EdfError",
    "InputError",
    "EdfIOError",
    "SamplingError",
    "TrainingError",
    "EvaluationError",
]


class EdfError(Exception):
    """Base class of every error of ``diffusion_edfs``."""


class InputError(EdfError, ValueError):
    """A bad argument: an array of the wrong shape or dtype, a non-finite or empty cloud, an
    unknown stage, task or schedule, a setting out of range. The message names the argument."""


class EdfIOError(EdfError, OSError):
    """A file that cannot be read or written, or that does not hold what it should (a missing
    or corrupt checkpoint, run description or dataset). The message names the file."""


class SamplingError(EdfError):
    """Sampling failed after its inputs were accepted (for example a cloud that is empty
    after the model's workspace crop, or a model failure)."""


class TrainingError(EdfError):
    """Training failed: a run directory made with other settings, a failing training step,
    a dataset of another task."""


class EvaluationError(EdfError):
    """An evaluation or a report merge failed or was refused: a report already in the output
    folder (pass ``resume`` or ``force``), a run of another task, shards that do not belong
    together or are unfinished (the message names the ``report.json`` and the field), a model
    or evaluator failure."""
