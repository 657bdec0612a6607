"""The LiteRT interpreter and the packaged model files, found without importing their packages."""
from __future__ import annotations

import contextlib
import importlib.metadata
import os
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

from ..errors import CliError
from ..models import INSTALL_COMMAND

try:
    from ai_edge_litert.interpreter import Interpreter
except ImportError:  # an older environment with the standalone TFLite runtime
    from tflite_runtime.interpreter import Interpreter  # type: ignore[no-redef]

__all__ = ["Interpreter", "packaged_file", "load_interpreter"]


class ModelMissing(CliError, RuntimeError):
    """A model file that should ship inside an installed wheel is not there (a one-line CliError naming the fix)."""


def packaged_file(distribution: str, relative_path: str) -> Path:
    """The path of a data file inside an installed distribution (the package is not imported)."""
    try:
        dist = importlib.metadata.distribution(distribution)
    except importlib.metadata.PackageNotFoundError:
        raise ModelMissing(f"the model package {distribution!r} is not installed: run {INSTALL_COMMAND} "
                           "(in a checkout make setup does)") from None
    path = Path(str(dist.locate_file(relative_path)))
    if not path.is_file():
        raise ModelMissing(f"{relative_path} is missing from the installed {distribution} package "
                           f"(looked at {path}): run {INSTALL_COMMAND}")
    return path


# LiteRT's C++ runtime prints this to file descriptor 2 when it applies its CPU delegate (allocate_tensors).
_DELEGATE_INFO = "INFO: Created TensorFlow Lite XNNPACK delegate for CPU."


@contextlib.contextmanager
def _without_delegate_info() -> Iterator[None]:
    """What the runtime writes to file descriptor 2 meanwhile goes on to stderr, all but its delegate's INFO line."""
    sys.stderr.flush()
    try:
        saved = os.dup(2)
    except OSError:  # no fd 2 at all: nothing to keep clean
        yield
        return
    with tempfile.TemporaryFile() as caught:
        os.dup2(caught.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            caught.seek(0)
            rest = [line for line in caught.read().decode("utf-8", "replace").splitlines() if line != _DELEGATE_INFO]
            if rest:
                print("\n".join(rest), file=sys.stderr, flush=True)


def load_interpreter(path: Path, num_threads: int = 1) -> Interpreter:
    """A LiteRT interpreter for the model at path, tensors allocated (its delegate's INFO line kept off stderr)."""
    with _without_delegate_info():
        interpreter = Interpreter(model_path=str(path), num_threads=num_threads)
        interpreter.allocate_tensors()
    return interpreter
