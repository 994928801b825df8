"""How CLI commands print their result."""
from __future__ import annotations

import json
import sys
from typing import Callable, Iterable


def emit(result: dict, as_json: bool, human: Callable[[dict], str]) -> None:
    """Print a result on stdout: one JSON object with --json, else readable text."""
    print(json.dumps(result) if as_json else human(result))


def warn(messages: Iterable[str]) -> list[str]:
    """Print each message as a "warning: ..." line on stderr; return them for the JSON result."""
    out = list(messages)
    for message in out:
        print(f"warning: {message}", file=sys.stderr)
    return out
