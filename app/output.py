"""How CLI commands print their result."""
from __future__ import annotations

import json
from typing import Callable


def emit(result: dict, as_json: bool, human: Callable[[dict], str]) -> None:
    """Print a result on stdout: one JSON object with --json, else readable text."""
    print(json.dumps(result) if as_json else human(result))
