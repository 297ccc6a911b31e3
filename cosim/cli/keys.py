"""``cosim keys``: every configuration key with its default and meaning.
"""
from __future__ import annotations

import json

from ..config import SCHEMA


def register(subparsers) -> None:
    k = subparsers.add_parser("keys", help="list every configuration key")
    k.set_defaults(func=cmd_keys)


def cmd_keys(args) -> int:
    width = max(map(len, SCHEMA))
    for key, spec in SCHEMA.items():
        print(f"{key:{width}s}  {json.dumps(spec.default):28s}  {spec.help}")
    return 0
