"""Type aliases of the wrapper modules' arguments."""

from __future__ import annotations

import os
from typing import Any, Callable, Sequence, Tuple, Union

#: A path argument: a str or an ``os.PathLike`` (pathlib.Path).
StrPath = Union[str, "os.PathLike[str]"]
#: An image size: one side for a square, or (width, height).
Resolution = Union[int, Tuple[int, int], Sequence[int]]
#: ``env_factory(episode)``: called with the episodes file's entry (a dict), returns an env.
EnvFactory = Callable[[dict[str, Any]], Any]
