"""ros2msg schema text and type hashes as rosbag2 stores them in MCAP, from installed .msg files.

Mirrors rosbag2_cpp's LocalMessageDefinitionSource (Jazzy): the top-level .msg text, then for
each dependency not yet seen, "\\n" + 80 '=' + "\\nMSG: pkg/Type\\n" + its text, recursively;
the dependencies of one file are taken in sorted order (a std::set), named as written in the
field ("std_msgs/Header"), a bare name being resolved in the package of the file.
"""
from __future__ import annotations

import json
import os
import re
import sys
from functools import lru_cache
from pathlib import Path

SEPARATOR = "=" * 80
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 string".split()
)


def share_dirs() -> list[Path]:
    """Candidate share/ directories: AMENT_PREFIX_PATH entries, then sys.prefix."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    return [Path(p) / "share" for p in dict.fromkeys(prefixes)]


def _split(type_name: str) -> tuple[str, str, str]:
    parts = type_name.split("/")
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise ValueError(f"not a ROS type name: {type_name!r}")


def _find(type_name: str, ext: str) -> Path:
    pkg, sub, name = _split(type_name)
    for share in share_dirs():
        path = share / pkg / sub / f"{name}.{ext}"
        if path.is_file():
            return path
    raise FileNotFoundError(f"no {name}.{ext} for {type_name} under {share_dirs()}")


@lru_cache(maxsize=None)
def msg_text(type_name: str) -> str:
    """The installed .msg text, byte for byte."""
    return _find(type_name, "msg").read_bytes().decode("utf-8")


def dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a .msg text, as rosbag2 finds them (sorted, unique)."""
    deps = set()
    for found in _FIELD_TYPE.findall(text):
        if found in _PRIMITIVES:
            continue
        deps.add(found if "/" in found else f"{package}/{found}")
    return sorted(deps)


@lru_cache(maxsize=None)
def schema_text(type_name: str) -> str:
    """Full ros2msg definition of `type_name` with its dependencies, as rosbag2 writes it."""
    seen: set[str] = set()

    def expand(name: str) -> str:
        text = msg_text(name)
        out = text
        for dep in dependencies(text, _split(name)[0]):
            if dep not in seen:
                seen.add(dep)
                out += f"\n{SEPARATOR}\nMSG: {dep}\n" + expand(dep)
        return out

    return expand(type_name)


def type_hash(type_name: str) -> str | None:
    """The RIHS01 type hash from the installed .json, or None if there is none."""
    pkg, sub, name = _split(type_name)
    try:
        data = json.loads(_find(type_name, "json").read_text("utf-8"))
    except FileNotFoundError:
        return None
    full = f"{pkg}/{sub}/{name}"
    for entry in data.get("type_hashes", []):
        if entry.get("type_name") == full:
            return entry.get("hash_string")
    return None
