"""The message types a bag's payloads are deserialized with.

ROS 2 Jazzy's types plus the definitions the bag carries (they win on conflict, so custom and
older message types read as recorded).  Service-event topics store the ``.srv`` text, from
which the request, response and event types are rebuilt.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from contextlib import suppress
from typing import Any

from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

from .bag_common import one_line

_MSG_SEPARATOR = "=" * 80 + "\n"


def _renamed(obj: Any, names: Mapping[str, str]) -> Any:
    """A rosbags field-definition tree with the type names in ``names`` replaced."""
    if isinstance(obj, str):
        return names.get(obj, obj)
    if isinstance(obj, tuple):
        return tuple(_renamed(x, names) for x in obj)
    if isinstance(obj, list):
        return [_renamed(x, names) for x in obj]
    return obj


def _service_event_types(text: str, msgtype: str) -> dict[str, Any]:
    """Types for a service-event topic (``pkg/srv/Name_Event``), whose stored definition is the
    ``.srv`` text (request ``---`` response), as rosbag2 records service introspection."""
    pkg, _, name = msgtype.split("/")
    base = name[: -len("_Event")]
    main, *deps = text.split("\n" + _MSG_SEPARATOR)
    parts = re.split(r"^---[ \t]*$", main, maxsplit=1, flags=re.MULTILINE)
    if len(parts) != 2:
        raise ValueError("service definition has no '---' between request and response")
    tail = "".join("\n" + _MSG_SEPARATOR + d for d in deps)
    tmp = {kind: f"{pkg}/msg/{base}_{kind}" for kind in ("Request", "Response", "Event")}
    typs: dict[str, Any] = {}
    typs.update(get_types_from_msg(parts[0].strip("\n") + "\n" + tail, tmp["Request"]))
    typs.update(get_types_from_msg(parts[1].strip("\n") + "\n" + tail, tmp["Response"]))
    typs.update(get_types_from_msg(
        f"service_msgs/msg/ServiceEventInfo info\n{tmp['Request']}[<=1] request\n"
        f"{tmp['Response']}[<=1] response\n", tmp["Event"]))
    rename = {v: f"{pkg}/srv/{base}_{k}" for k, v in tmp.items()}
    return {rename.get(k, k): _renamed(v, rename) for k, v in typs.items()}


def build_typestore(defs: Mapping[str, tuple[str, str]], notes: list[str]) -> Any:
    """Jazzy typestore with the bag's own definitions registered first (they win on conflict).

    ``defs`` maps a message type to (``ros2msg``/``ros2idl``, definition text) as the storage
    carries it; a definition that does not parse costs only its type, with a line in ``notes``."""
    bag_types: dict[str, Any] = {}
    for msgtype, (fmt, text) in sorted(defs.items()):
        try:
            if fmt == "ros2msg" and "/srv/" in msgtype and msgtype.endswith("_Event"):
                typs = _service_event_types(text, msgtype)
            elif fmt == "ros2msg":
                typs = get_types_from_msg(text, msgtype)
            else:
                typs = {}
                sep = "=" * 80 + "\n"
                chunks = text.split(sep)[1:] if text.startswith(sep + "IDL: ") else [text]
                for chunk in chunks:
                    typs.update(get_types_from_idl(chunk.split("\n", 1)[1] if chunk.startswith("IDL: ")
                                                   else chunk))
        except Exception as exc:  # noqa: BLE001 - a bad definition only costs that type
            notes.append(f"message definition of {msgtype} could not be parsed: {one_line(exc)[:160]}")
            continue
        for name, value in typs.items():
            bag_types.setdefault(name, value)
    store = get_typestore(Stores.EMPTY)
    if bag_types:
        try:
            store.register(bag_types)
        except Exception:  # noqa: BLE001 - fall back to type by type
            for name, value in bag_types.items():
                with suppress(Exception):
                    store.register({name: value})
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    store.register({k: v for k, v in jazzy.fielddefs.items() if k not in store.fielddefs})
    return store


__all__ = ["build_typestore"]
